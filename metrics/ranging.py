"""Per-beam range errors of scans against a ground-truth scan.

Conventions, as a user of range scans expects them:

* truth ``inf`` (or beyond ``range_max_m``) is "no obstacle in range" and counts as
  ``range_max_m``; truth ``nan`` beams are not scored;
* a prediction ``inf``, ``nan`` or beyond ``range_max_m`` is "no return": it counts as
  ``range_max_m``, so a missed obstacle costs its full distance to the range limit;
* a *true obstacle* is a truth beam below ``range_max_m``; it is *detected* when the prediction
  is within ``tolerance_m`` of it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from metrics.errors import MetricsError

__all__ = ["RangeErrorSummary", "cone_surface_masks", "range_errors"]

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True, kw_only=True)
class RangeErrorSummary:
    rmse_m: float
    mae_m: float
    p50_m: float
    p90_m: float
    p95_m: float
    p99_m: float
    max_m: float
    per_beam_rmse_m: F64
    """``(B,)``, ``nan`` for beams never scored."""
    detection_rate: float
    """Share of true obstacles predicted within the tolerance (``nan`` when there are none)."""
    n_obstacles: int
    n_beams: int
    tolerance_m: float


def range_errors(
    pred_m: npt.ArrayLike,
    truth_m: npt.ArrayLike,
    *,
    mask: npt.ArrayLike | None = None,
    tolerance_m: float = 0.05,
    range_max_m: float = 3.5,
) -> RangeErrorSummary:
    """Score ``pred_m`` against ``truth_m`` (both ``(S, B)`` or ``(B,)``) over ``mask`` beams.

    ``mask`` is ``(B,)`` or ``(S, B)`` bool (e.g. the fusion FoV); ``None`` scores all beams.
    """
    pred = np.atleast_2d(np.asarray(pred_m, dtype=np.float64))
    truth = np.atleast_2d(np.asarray(truth_m, dtype=np.float64))
    if pred.shape != truth.shape:
        raise MetricsError(f"prediction shape {pred.shape} != truth shape {truth.shape}")
    if not range_max_m > 0 or not tolerance_m >= 0:
        raise MetricsError("range_max_m must be > 0 and tolerance_m >= 0")
    sel = ~np.isnan(truth)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        try:
            sel &= np.broadcast_to(m, truth.shape)
        except ValueError as err:
            raise MetricsError(f"mask shape {m.shape} does not fit {truth.shape}") from err
    t = np.minimum(np.nan_to_num(truth, posinf=range_max_m), range_max_m)
    p = np.where(np.isfinite(pred), np.minimum(pred, range_max_m), range_max_m)
    abs_err = np.abs(p - t)
    e = abs_err[sel]
    obstacles = sel & (truth < range_max_m)
    n_obs = int(obstacles.sum())
    detected = float((abs_err[obstacles] <= tolerance_m).mean()) if n_obs else math.nan
    sq = np.where(sel, abs_err * abs_err, 0.0)
    count = sel.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_beam = np.where(count > 0, np.sqrt(sq.sum(axis=0) / np.maximum(count, 1)), np.nan)
    if e.size == 0:
        nan = math.nan
        return RangeErrorSummary(
            rmse_m=nan, mae_m=nan, p50_m=nan, p90_m=nan, p95_m=nan, p99_m=nan, max_m=nan,
            per_beam_rmse_m=per_beam, detection_rate=detected, n_obstacles=n_obs, n_beams=0,
            tolerance_m=tolerance_m,
        )  # fmt: skip
    q = np.percentile(e, [50, 90, 95, 99])
    return RangeErrorSummary(
        rmse_m=float(np.sqrt(np.mean(e * e))),
        mae_m=float(np.mean(e)),
        p50_m=float(q[0]),
        p90_m=float(q[1]),
        p95_m=float(q[2]),
        p99_m=float(q[3]),
        max_m=float(e.max()),
        per_beam_rmse_m=per_beam,
        detection_rate=detected,
        n_obstacles=n_obs,
        n_beams=int(e.size),
        tolerance_m=tolerance_m,
    )


def cone_surface_masks(
    truth_m: npt.ArrayLike,
    cones: npt.ArrayLike,
    *,
    rel_tol: float = 0.05,
    range_max_m: float = 3.5,
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Split the beams inside wide-beam sensors' cones (sonars) by what fills each cone.

    A sensor that reports one range for a whole cone (a sonar) can at best tell every beam of the
    cone that range. A cone is *single-surface* in a scan when its true ranges (clipped to
    ``range_max_m`` as :func:`range_errors` scores them) span at most ``rel_tol`` of the nearest
    one: one range then describes every beam of it to within ``rel_tol`` (a flat surface square
    to a 30° cone spans 3.5 %). Otherwise it is *mixed* (a box beside a far wall, a panel's edge).

    Args:
        truth_m: ``(S, B)`` ground-truth ranges (``nan`` beams belong to neither mask).
        cones: ``(K, B)`` bool, the beams inside each of the ``K`` cones.

    Returns:
        ``(single, mixed)``, both ``(S, B)`` bool: a beam is ``single`` when every cone that holds
        it is single-surface in that scan, ``mixed`` when it lies in a cone and is not single.
    """
    truth = np.atleast_2d(np.asarray(truth_m, dtype=np.float64))
    cone = np.atleast_2d(np.asarray(cones, dtype=bool))
    if cone.shape[-1] != truth.shape[-1]:
        raise MetricsError(f"cones have {cone.shape[-1]} beams, truth {truth.shape[-1]}")
    if not rel_tol >= 0 or not range_max_m > 0:
        raise MetricsError("rel_tol must be >= 0 and range_max_m > 0")
    t = np.minimum(np.nan_to_num(truth, nan=np.nan, posinf=range_max_m), range_max_m)
    known = ~np.isnan(t)
    single = np.ones(t.shape, dtype=bool)
    inside = np.zeros(t.shape, dtype=bool)
    for c in cone:
        if not c.any():
            continue
        vals = np.where(c[None, :] & known, t, np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-nan rows: no truth that scan
            lo, hi = np.nanmin(vals, axis=1), np.nanmax(vals, axis=1)
        ok = np.isfinite(lo) & (hi - lo <= rel_tol * np.maximum(lo, 1e-9))
        single &= ~c[None, :] | ok[:, None]
        inside |= c[None, :]
    inside &= known
    return single & inside, inside & ~single
