"""Object distance scores of driving strategies (pure functions; the experiment kind calls them).

A strategy gives camera boxes an estimated distance (``Boxes2D.ranges_m``: the norm of the
estimated position in the camera frame, ``nan`` for "no distance"). The truth of a ground-truth
object is the distance from the sensor (the camera's origin) to the **nearest point of its 3D
box** — the surface a sensor can see — and, as a second view, to the box's centre.

Per frame, :func:`frame_distance_sums` turns the estimates, the truth and the association of
estimated boxes to ground-truth objects into sums (counts, absolute and squared errors, overall
and per distance band of the true nearest distance, and class agreement); sums of any number of
frames pool by addition (:func:`pool_sums`) and :func:`distance_stats` turns pooled sums into
the statistics of the long table:

* ``distance/mae_m``, ``distance/rmse_m`` — against the nearest box point, over the ground-truth
  objects that got a distance;
* ``distance_centre/mae_m``, ``distance_centre/rmse_m`` — the same against the box centre;
* ``distance/coverage`` — the share of ground-truth objects that got a distance;
* each of those ``@<lo>-<hi>m`` per band (``@40-infm`` for the last open band);
* ``class/accuracy`` — the share of matched objects whose estimated class is the true one
  (case-insensitive), over matched objects that carry a class.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import numpy.typing as npt

from fusion.box_match import iou_matrix, nearest_box_points
from metrics.errors import MetricsError

__all__ = [
    "DEFAULT_BANDS_M",
    "band_name",
    "distance_samples",
    "distance_stats",
    "frame_distance_sums",
    "match_to_truth",
    "pool_sums",
    "truth_distances",
]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

DEFAULT_BANDS_M: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0, 40.0, math.inf)
"""Edges of the distance bands (the true nearest distance), metres."""


def band_name(lo: float, hi: float) -> str:
    """``0-10m``, …, ``40-infm``."""
    def fmt(v: float) -> str:
        return "inf" if math.isinf(v) else f"{v:g}"

    return f"{fmt(lo)}-{fmt(hi)}m"


def truth_distances(centers_m: npt.ArrayLike, sizes_m: npt.ArrayLike, yaw_rad: npt.ArrayLike,
                    sensor_origin_m: npt.ArrayLike) -> tuple[F64, F64]:
    """Distances from the sensor to each ground-truth box's nearest point and to its centre.

    Boxes ``(G, 3)`` centres and ``(l, w, h)`` sizes with yaw about z, and the sensor origin
    ``(3,)``, all in one frame (the LiDAR frame for ``/ground_truth/detections_3d``)."""
    c = np.asarray(centers_m, dtype=np.float64).reshape(-1, 3)
    o = np.asarray(sensor_origin_m, dtype=np.float64).reshape(3)
    nearest = nearest_box_points(c, sizes_m, yaw_rad, o)
    return np.linalg.norm(nearest - o, axis=1), np.linalg.norm(c - o, axis=1)


def match_to_truth(estimated_xyxy: npt.ArrayLike, truth_xyxy: npt.ArrayLike, *,
                   min_iou: float = 0.5) -> I64:
    """Pairs ``(K, 2)`` (estimated index, truth index) of a maximum-IoU assignment of image
    boxes over the pairs with IoU ≥ ``min_iou``: pairs below the threshold are removed before
    the assignment (as :mod:`metrics.detection` does), so a sub-threshold pair never takes a
    box away from a good one."""
    from replay.lsap import linear_sum_assignment

    iou = iou_matrix(estimated_xyxy, truth_xyxy)
    if iou.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    gated = np.where(iou >= min_iou, iou, 0.0)
    rows, cols = linear_sum_assignment(gated, maximize=True)
    keep = (gated[rows, cols] > 0.0) & (iou[rows, cols] >= min_iou)
    return np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)


def _check_pairs(pairs: npt.ArrayLike, n_est: int, n_truth: int) -> I64:
    p = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if p.size and (p[:, 0].max() >= n_est or p[:, 1].max() >= n_truth or p.min() < 0):
        raise MetricsError(f"distance: pairs index {n_est} estimates and {n_truth} truths out of "
                           f"range (max pair {p.max(axis=0).tolist()})")
    if np.unique(p[:, 1]).size != p.shape[0] or np.unique(p[:, 0]).size != p.shape[0]:
        raise MetricsError("distance: a box is paired twice (pairs must be one-to-one)")
    return p


def frame_distance_sums(*, estimated_m: npt.ArrayLike, truth_nearest_m: npt.ArrayLike,
                        truth_centre_m: npt.ArrayLike, pairs: npt.ArrayLike,
                        estimated_labels: Sequence[str] = (),
                        truth_labels: Sequence[str] = (),
                        bands_m: Sequence[float] = DEFAULT_BANDS_M) -> dict[str, float]:
    """One frame's sums (see the module docstring); ``pairs`` ``(K, 2)`` link estimated boxes to
    ground-truth objects. An object counts as covered when its estimate is finite."""
    est = np.asarray(estimated_m, dtype=np.float64).reshape(-1)
    near = np.asarray(truth_nearest_m, dtype=np.float64).reshape(-1)
    centre = np.asarray(truth_centre_m, dtype=np.float64).reshape(-1)
    if near.shape != centre.shape:
        raise MetricsError(f"distance: {near.size} nearest and {centre.size} centre truths")
    p = _check_pairs(pairs, est.size, near.size)
    got = np.full(near.size, np.nan)
    got[p[:, 1]] = est[p[:, 0]]
    covered = np.isfinite(got)
    err = np.abs(got - near)
    err_c = np.abs(got - centre)
    out: dict[str, float] = {}

    def add(suffix: str, sel: npt.NDArray[np.bool_]) -> None:
        ok = sel & covered
        out[f"n_truth{suffix}"] = float(sel.sum())
        out[f"n_covered{suffix}"] = float(ok.sum())
        out[f"abs_sum{suffix}"] = float(err[ok].sum())
        out[f"sq_sum{suffix}"] = float((err[ok] ** 2).sum())
        out[f"centre_abs_sum{suffix}"] = float(err_c[ok].sum())
        out[f"centre_sq_sum{suffix}"] = float((err_c[ok] ** 2).sum())

    add("", np.ones(near.size, dtype=bool))
    for lo, hi in itertools.pairwise(bands_m):
        add(f"@{band_name(lo, hi)}", (near >= lo) & (near < hi))
    n_class = correct = 0
    if estimated_labels and truth_labels:
        for i, j in p:
            a = estimated_labels[int(i)] if int(i) < len(estimated_labels) else ""
            b = truth_labels[int(j)] if int(j) < len(truth_labels) else ""
            if a and b:
                n_class += 1
                correct += int(a.lower() == b.lower())
    out["n_class"] = float(n_class)
    out["n_class_correct"] = float(correct)
    return out


def pool_sums(frames: Iterable[Mapping[str, float]]) -> dict[str, float]:
    """Per-frame sums added up (keys absent from a frame count as 0)."""
    total: dict[str, float] = {}
    for sums in frames:
        for k, v in sums.items():
            total[k] = total.get(k, 0.0) + float(v)
    return total


def _stats(sums: Mapping[str, float], suffix: str) -> dict[str, float]:
    n = sums.get(f"n_covered{suffix}", 0.0)
    n_truth = sums.get(f"n_truth{suffix}", 0.0)
    nan = math.nan
    return {
        f"distance/mae_m{suffix}": sums.get(f"abs_sum{suffix}", 0.0) / n if n else nan,
        f"distance/rmse_m{suffix}": math.sqrt(sums.get(f"sq_sum{suffix}", 0.0) / n) if n else nan,
        f"distance_centre/mae_m{suffix}": (sums.get(f"centre_abs_sum{suffix}", 0.0) / n
                                           if n else nan),
        f"distance_centre/rmse_m{suffix}": (math.sqrt(sums.get(f"centre_sq_sum{suffix}", 0.0) / n)
                                            if n else nan),
        f"distance/coverage{suffix}": n / n_truth if n_truth else nan,
    }


def distance_stats(sums: Mapping[str, float],
                   bands_m: Sequence[float] = DEFAULT_BANDS_M) -> dict[str, float]:
    """The statistics of pooled sums (``nan`` where there is nothing to average)."""
    out = _stats(sums, "")
    for lo, hi in itertools.pairwise(bands_m):
        out.update(_stats(sums, f"@{band_name(lo, hi)}"))
    n_class = sums.get("n_class", 0.0)
    out["class/accuracy"] = sums.get("n_class_correct", 0.0) / n_class if n_class else math.nan
    return out


def distance_samples(*, estimated_m: npt.ArrayLike, truth_nearest_m: npt.ArrayLike,
                     truth_centre_m: npt.ArrayLike, pairs: npt.ArrayLike) -> F64:
    """Rows ``(truth index, true nearest, true centre, estimate)`` for every ground-truth object
    (``nan`` estimate where it got none): the points of an error-against-distance figure."""
    est = np.asarray(estimated_m, dtype=np.float64).reshape(-1)
    near = np.asarray(truth_nearest_m, dtype=np.float64).reshape(-1)
    centre = np.asarray(truth_centre_m, dtype=np.float64).reshape(-1)
    p = _check_pairs(pairs, est.size, near.size)
    got = np.full(near.size, np.nan)
    got[p[:, 1]] = est[p[:, 0]]
    return np.stack([np.arange(near.size, dtype=np.float64), near, centre, got], axis=1)

