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
