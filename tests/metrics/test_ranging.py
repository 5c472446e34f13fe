from __future__ import annotations

import math

import numpy as np
import pytest

from metrics.ranging import range_errors


def test_hand_computed() -> None:
    truth = np.array([[1.0, 2.0, np.inf, np.nan]])
    pred = np.array([[1.1, np.nan, 3.0, 1.0]])
    r = range_errors(pred, truth, range_max_m=3.5, tolerance_m=0.15)
    # errors: 0.1, |3.5 - 2| = 1.5 (no return counts as range_max), |3 - 3.5| = 0.5
    assert r.n_beams == 3
    assert r.rmse_m == pytest.approx(math.sqrt((0.01 + 2.25 + 0.25) / 3))
    assert r.mae_m == pytest.approx((0.1 + 1.5 + 0.5) / 3)
    assert r.detection_rate == pytest.approx(1 / 2) and r.n_obstacles == 2
    assert r.max_m == pytest.approx(1.5)
    assert r.per_beam_rmse_m[0] == pytest.approx(0.1) and math.isnan(r.per_beam_rmse_m[3])
    m = range_errors(pred, truth, mask=np.array([True, False, False, False]))
    assert m.n_beams == 1 and m.rmse_m == pytest.approx(0.1)


def test_cone_surface_masks_hand_computed() -> None:
    from metrics.errors import MetricsError
    from metrics.ranging import cone_surface_masks

    truth = np.array([[1.0, 1.02, 1.04, 2.0, 3.0], [1.0, 2.0, 1.0, 1.0, np.nan]])
    cones = np.array([[1, 1, 1, 0, 0], [0, 0, 1, 1, 0]], dtype=bool)
    single, mixed = cone_surface_masks(truth, cones)
    # scan 0: cone 0 spans 4 % (one surface), cone 1 spans 1.04 → 2.0 (mixed); beam 2 lies in
    # both, so it is mixed; beam 4 is in no cone
    assert single[0].tolist() == [True, True, False, False, False]
    assert mixed[0].tolist() == [False, False, True, True, False]
    # scan 1: cone 0 is mixed, cone 1 (1.0, 1.0) is one surface; the nan beam is in neither
    assert single[1].tolist() == [False, False, False, True, False]
    assert mixed[1].tolist() == [True, True, True, False, False]
    # beyond the range limit every range counts as range_max: "nothing in range" is one surface
    far_single, _ = cone_surface_masks(np.array([[5.0, 9.0, np.inf]]), np.ones((1, 3), bool))
    assert far_single.all()
    loose, _ = cone_surface_masks(truth, cones, rel_tol=1.5)
    assert loose[0, :4].all()
    with pytest.raises(MetricsError, match="beams"):
        cone_surface_masks(truth, cones[:, :3])
