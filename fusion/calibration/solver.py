"""Joint extrinsic calibration from board detections: MCPE, FCPE and PSE (Domhof et al., ICRA
2019), solved with ``scipy.optimize.least_squares``.

* **MCPE** (minimally connected): each sensor to the reference alone, from the locations both
  saw: the reference's centres mapped into the sensor against its detections.
* **FCPE** (fully connected): every sensor pair's residuals at once, poses parametrised against
  the reference so every loop closes by construction (the tool's loop constraints).
* **PSE** (pose and structure): the sensors' poses and every board's pose together, each
  detection against the board model, Mahalanobis-weighted: ``pse-known`` with given standard
  deviations, ``pse`` estimating a diagonal covariance per sensor by alternating solves and
  variance estimates until they change by less than 1 % (the tool's scheme).

Parameters are the transforms ``T_s`` mapping reference points into sensor ``s`` (rotation
vector, translation); the result is each sensor's pose in the reference, ``T_s⁻¹``. A 2D radar's
elevation is lost, so its height, roll and pitch rest on weak range effects; as in the tool, the
board reflectors must stay inside its elevation field of view (a penalty here).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from fusion.calibration.detections import DetectionSet, SensorDetections
from fusion.calibration.errors import DetectionError, SolveError
from fusion.calibration.geometry import kabsch, radar_targets, rotvec_of_matrix
from fusion.calibration.jacobian import pse_jacobian
from fusion.calibration.model import (
    apply,
    board_points,
    observe,
    poses_of,
    predict_pair,
    targets_of_poses,
)

__all__ = ["METHODS", "Method", "Solution", "SolveOptions", "solve_extrinsics"]

F64 = npt.NDArray[np.float64]
Method = Literal["mcpe", "fcpe", "pse", "pse-known"]
METHODS: tuple[Method, ...] = ("mcpe", "fcpe", "pse", "pse-known")
DEFAULT_SIGMA = {"lidar": 0.02, "depth": 0.01, "camera": 0.01, "radar": 0.02, "radar3d": 0.02,
                 "pixels": 0.5}
"""``pse-known`` standard deviations per axis when none are given (m; ``pixels``: px)."""
FD_STEP = 1e-6


@dataclass(frozen=True, slots=True, kw_only=True)
class SolveOptions:
    method: Method = "pse"
    reference: str = "lidar1"
    sigmas: Mapping[str, float] = field(default_factory=dict)
    """``pse-known``: standard deviation per axis by sensor name (m, px for pixel detections)."""
    use_pixels: bool = True
    """PSE: cameras with intrinsics and image centres contribute reprojection residuals (px)."""
    loss: Literal["linear", "huber", "soft_l1", "cauchy", "arctan"] = "linear"
    loss_scale: float | None = None
    """Where a robust loss starts to bend, in residual units: m for MCPE and FCPE (default
    0.01), σ for PSE, whose residuals are weighted (default 3)."""
    radar_elevation_fov_deg: float | None = 9.0
    min_sensors: int = 2
    max_nfev: int = 400
    covariance_estimate: Literal["redundancy", "ml"] = "redundancy"
    """``pse``: each sensor axis's variance from its residuals over their redundancy
    (unbiased), or ``ml``: ``np.var`` of the residuals, as Domhof et al.'s tool."""
    covariance_tolerance: float = 0.01
    covariance_iterations: int = 20
    min_off_plane_m: float = 0.03
    """Below this RMS distance of all a sensor's centres from one plane, its locations are
    degenerate (all coplanar)."""
    min_spread_m: float = 0.12
    """Below this spread of the board locations they are degenerate (all at one spot)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Solution:
    """Raw solver output: ``transforms[s]`` maps reference points into sensor ``s``."""

    method: Method
    reference: str
    transforms: Mapping[str, tuple[F64, F64]]
    covariance: Mapping[str, F64]
    """Per non-reference sensor, the ``(6, 6)`` covariance of its (rotvec, t) parameters."""
    boards: tuple[F64, F64] | None
    """PSE: board poses in the reference ``(L, 3, 3)``, ``(L, 3)`` (nan where not used)."""
    sigmas: Mapping[str, F64]
    """Per sensor, the standard deviation per axis used as weight (1 for MCPE/FCPE)."""
    locations: tuple[int, ...]
    cost: float
    nfev: int
    wall_s: float
    message: str


# -- validation -------------------------------------------------------------------------------


def _sources(dets: DetectionSet) -> str:
    return ", ".join(dict.fromkeys(s.source or s.name for s in dets.sensors))


def validate(dets: DetectionSet, options: SolveOptions) -> tuple[int, ...]:
    """The locations to solve from (seen by anyone); raises on bad input."""
    if options.reference not in dets.names:
        raise DetectionError(_sources(dets), f"reference sensor {options.reference!r} is not "
                                             f"among the sensors ({', '.join(dets.names)})")
    if len(dets.sensors) < 2:
        raise DetectionError(_sources(dets), "calibration needs at least two sensors")
    for s in dets.sensors:
        if s.kind == "camera" and s.pixels is not None and s.intrinsics is None:
            raise DetectionError(s.source or s.name, f"{s.name} has image centres but no "
                                 "intrinsics (give its CameraInfo)")
    seen = np.stack([s.seen for s in dets.sensors])
    counts = seen.sum(axis=0)
    for loc in np.flatnonzero((counts > 0) & (counts < options.min_sensors)):
        who = [s.name for s in dets.sensors if s.seen[loc]]
        raise DetectionError(_sources(dets), f"seen by {counts[loc]} sensor(s) ({', '.join(who)}); "
                             f"a board location needs at least {options.min_sensors}",
                             location=int(loc))
    solid = np.stack([s.seen for s in dets.sensors if not s.is_radar]).any(axis=0) \
        if any(not s.is_radar for s in dets.sensors) else np.zeros(dets.n_locations, bool)
    for loc in np.flatnonzero((counts > 0) & ~solid):
        raise DetectionError(_sources(dets), "seen by radars only; a board location needs a "
                             "LiDAR, camera or depth detection", location=int(loc))
    for s in dets.sensors:
        _check_spread(s, dets, options)
    return tuple(int(i) for i in np.flatnonzero(counts > 0))


def _span(locs: npt.NDArray[np.intp]) -> str:
    if locs.size > 1 and locs[-1] - locs[0] == locs.size - 1:
        return f"{locs[0]}–{locs[-1]}"
    shown = ", ".join(str(i) for i in locs[:8])
    return shown + (", …" if locs.size > 8 else "") if locs.size else "none"


def _check_spread(s: SensorDetections, dets: DetectionSet, options: SolveOptions) -> None:
    locs = np.flatnonzero(s.seen)
    src = s.source or s.name
    if locs.size == 0:
        raise DetectionError(src, f"{s.name} saw the board at no location")
    pts = s.points[locs]
    if s.is_radar:
        xy = pts[:, 0, :2]
        sv = np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False) / math.sqrt(len(xy))
        if len(xy) < 3 or sv[-1] < options.min_off_plane_m:
            raise DetectionError(src, f"{s.name}: the reflectors of all {len(xy)} locations lie "
                                 "on one line (rank-deficient: move the board sideways and in "
                                 "depth)", location=_span(locs))
        return
    centroids = pts.mean(axis=1)
    spread = float(np.linalg.norm(centroids - centroids.mean(axis=0), axis=1).max())
    if spread < options.min_spread_m:
        raise DetectionError(src, f"{s.name}: all board locations lie within {spread:.3f} m of "
                             "one spot (rank-deficient: move the board between locations)",
                             location=_span(locs))
    flat = pts.reshape(-1, 3)
    off = np.linalg.svd(flat - flat.mean(axis=0), compute_uv=False)[2] / math.sqrt(len(flat))
    if off < options.min_off_plane_m:
        raise DetectionError(src, f"{s.name}: all board centres lie in one plane (RMS "
                             f"{off:.3f} m off it; rank-deficient: move the board in depth and "
                             "tilt it)", location=_span(locs))


# -- least squares with a grouped finite-difference Jacobian ---------------------------------


@dataclass(slots=True)
class _Problem:
    """Residuals ``data(x)`` and inequality constraints ``cons(x) ≤ 0`` (a 2D radar's field of
    view), the latter as augmented-Lagrangian rows ``√ρ·max(0, g + λ/ρ)``."""

    data: Callable[[F64], F64]
    n: int
    groups: list[tuple[F64, npt.NDArray[np.intp] | None]]
    """Columns perturbed together and, per residual row, the column it depends on (-1: none);
    ``None``: one column whose perturbation is written to the whole column."""
    cons: Callable[[F64], F64] | None = None
    rho: float = 100.0
    lam: F64 = field(default_factory=lambda: np.zeros(0))
    analytic: Callable[[F64], F64] | None = None
    """The Jacobian in closed form (PSE without a field-of-view constraint)."""

    def fun(self, x: F64) -> F64:
        r = self.data(x)
        if self.cons is None:
            return r
        g = self.cons(x)
        if self.lam.shape != g.shape:
            self.lam = np.zeros_like(g)
        return np.concatenate([r, math.sqrt(self.rho) * np.maximum(0.0, g + self.lam / self.rho)])

    def jac(self, x: F64) -> F64:
        if self.analytic is not None:
            return self.analytic(x)
        out: F64 | None = None
        rows = np.zeros(0, np.intp)
        for cols, owner in self.groups:
            step = np.zeros(self.n)
            step[cols.astype(np.intp)] = FD_STEP
            diff = (self.fun(x + step) - self.fun(x - step)) / (2 * FD_STEP)
            if out is None:
                out = np.zeros((diff.shape[0], self.n))
                rows = np.arange(diff.shape[0])
            if owner is None:
                out[:, int(cols[0])] = diff
            else:
                ok = owner >= 0
                out[rows[ok], owner[ok]] = diff[ok]
        return out if out is not None else np.zeros((self.fun(x).shape[0], 0))


def _dense(data: Callable[[F64], F64], n: int, cons: Callable[[F64], F64] | None = None) \
        -> _Problem:
    return _Problem(data=data, n=n, groups=[(np.array([float(i)]), None) for i in range(n)],
                    cons=cons)


def _loss_scale(options: SolveOptions) -> float:
    if options.loss_scale is not None:
        return options.loss_scale
    return 3.0 if options.method.startswith("pse") else 0.01


def _run(problem: _Problem, x0: F64, options: SolveOptions, what: str,
         loose: bool = False) -> tuple[F64, Any]:
    """Least squares; with constraints, the method of multipliers around it (λ kept in the
    problem, so a later solve starts from them)."""
    from scipy.optimize import least_squares

    constrained = problem.cons is not None and problem.cons(x0).size > 0
    tol = 1e-10 if constrained else 1e-6 if loose else 1e-12
    x = x_prev = x0
    nfev = 0
    prev = violation = math.inf
    for _outer in range(60 if constrained else 1):
        try:
            res = least_squares(problem.fun, x, jac=problem.jac, loss=options.loss,
                                method="lm" if options.loss == "linear" else "trf",
                                f_scale=_loss_scale(options), x_scale="jac", ftol=tol,
                                xtol=tol,
                                gtol=tol, max_nfev=options.max_nfev)
        except (ValueError, np.linalg.LinAlgError) as err:
            raise SolveError(options.method, f"{what}: {err}") from err
        nfev += int(res.nfev)
        if res.status <= 0 or not np.isfinite(res.x).all():
            raise SolveError(options.method, f"{what}: did not converge after {res.nfev} "
                             f"evaluations (cost {res.cost:.4g}: {res.message}); nothing written")
        x = np.asarray(res.x, dtype=np.float64)
        if not constrained or problem.cons is None:
            break
        g = problem.cons(x)
        problem.lam = np.maximum(0.0, problem.lam + problem.rho * g)
        violation = max(0.0, float(np.max(g)))
        moved = float(np.max(np.abs(x - x_prev)))
        x_prev = x
        if violation < 1e-8 and moved < 1e-8:
            break
        if violation > 1e-8 and violation > 0.25 * prev and problem.rho < 1e8:
            problem.rho *= 2.0
        prev = violation
    else:
        raise SolveError(options.method, f"{what}: the radar field-of-view constraint is still "
                         f"violated by {violation:.2g} rad after 60 rounds; nothing written")
    res.nfev = nfev
    return x, res


def _covariance(jac: F64, resid: F64, n_keep: int, options: SolveOptions, what: str) -> F64:
    """Parameter covariance from the Jacobian at the solution, scaled by the residual variance;
    raises when the problem is rank-deficient."""
    m, n = jac.shape
    jtj = jac.T @ jac
    scale = np.sqrt(np.clip(np.diag(jtj), 1e-300, None))
    normed = jtj / np.outer(scale, scale)
    w = np.linalg.eigvalsh(normed)
    if w[0] <= 1e-12 * max(w[-1], 1e-300):
        raise SolveError(options.method, f"{what}: rank-deficient at the solution (condition "
                         f"{w[-1] / max(w[0], 1e-300):.2g}); the locations do not determine "
                         "every pose; nothing written")
    s2 = float(resid @ resid) / max(m - n, 1)
    cov = np.linalg.inv(normed) / np.outer(scale, scale) * s2
    return np.asarray(cov[:n_keep, :n_keep], dtype=np.float64)


# -- initial values ---------------------------------------------------------------------------


def _kabsch_pair(a: SensorDetections, b: SensorDetections, locs: Sequence[int],
                 dets: DetectionSet) -> tuple[F64, F64]:
    """``T_ab`` (a's frame into b's) from the locations both saw; a is not a radar."""
    common = [i for i in locs if a.seen[i] and b.seen[i]]
    src = a.points[common]
    if b.is_radar:
        tgt = radar_targets(src, dets.board.radar_offset_m)
        dst = b.points[common][:, 0, :]
        if dst.shape[1] == 2:
            dst = np.hstack([dst, np.zeros((len(dst), 1))])
        return kabsch(tgt, dst)
    return kabsch(src.reshape(-1, 3), b.points[common].reshape(-1, 3))


def _inverse(r: F64, t: F64) -> tuple[F64, F64]:
    return r.T, -r.T @ t


def _initial(dets: DetectionSet, ref: str, locs: Sequence[int], method: str) \
        -> dict[str, tuple[F64, F64]]:
    """Kabsch poses (reference → sensor), reached through the sensors that share most
    locations with one already placed (the reference first)."""
    known: dict[str, tuple[F64, F64]] = {ref: (np.eye(3), np.zeros(3))}
    loc_set = set(locs)
    todo = [s for s in dets.sensors if s.name != ref]
    while todo:
        best: tuple[int, SensorDetections, SensorDetections] | None = None
        for s in todo:
            for k_name in known:
                k = dets.sensor(k_name)
                if k.is_radar and s.is_radar:
                    continue
                n = sum(1 for i in loc_set if k.seen[i] and s.seen[i])
                if n and (best is None or n > best[0]):
                    best = (n, s, k)
        if best is None:
            names = ", ".join(s.name for s in todo)
            raise DetectionError(_sources(dets), f"{names} share(s) no board location with "
                                 f"{ref} or a sensor linked to it ({method})")
        _n, s, k = best
        rk, tk = known[k.name]
        if k.is_radar:
            r_sk, t_sk = _kabsch_pair(s, k, locs, dets)
            r_ks, t_ks = _inverse(r_sk, t_sk)
        else:
            r_ks, t_ks = _kabsch_pair(k, s, locs, dets)
        known[s.name] = (r_ks @ rk, r_ks @ tk + t_ks)
        todo.remove(s)
    return known


def _pack(rt: Sequence[tuple[F64, F64]]) -> F64:
    return np.concatenate([np.concatenate([rotvec_of_matrix(r), t]) for r, t in rt]) \
        if rt else np.zeros(0)


# -- the methods ------------------------------------------------------------------------------


def _elevation_excess(points_in_radar: F64, options: SolveOptions) -> F64:
    """How far each point is outside a 2D radar's elevation field of view (≤ 0 inside), rad."""
    if options.radar_elevation_fov_deg is None:
        return np.zeros(0)
    r = np.linalg.norm(points_in_radar, axis=-1)
    e = np.arcsin(np.clip(points_in_radar[..., 2] / r, -1, 1))
    out: F64 = np.abs(e) - math.radians(options.radar_elevation_fov_deg)
    return out


_PairFun = Callable[[F64, F64], tuple[F64, F64]]


def _pair_fun(a: SensorDetections, b: SensorDetections, common: Sequence[int],
              dets: DetectionSet, options: SolveOptions) -> _PairFun:
    """``(R_ab, t_ab) → (residuals, field-of-view excess)`` of one sensor pair."""
    a_pts = a.points[list(common)]
    b_pts = b.points[list(common)]
    tgt = radar_targets(a_pts, dets.board.radar_offset_m) if b.kind == "radar" else None

    def fun(r: F64, t: F64) -> tuple[F64, F64]:
        pred = predict_pair(r, t, a_pts, b, dets.board)
        excess = _elevation_excess(apply(r, t, tgt), options) if tgt is not None \
            else np.zeros(0)
        return (pred - b_pts).ravel(), excess

    return fun


def _mcpe(dets: DetectionSet, locs: Sequence[int], options: SolveOptions,
          init: Mapping[str, tuple[F64, F64]]) -> tuple[dict[str, tuple[F64, F64]],
                                                       dict[str, F64], float, int]:
    ref = dets.sensor(options.reference)
    out = {ref.name: (np.eye(3), np.zeros(3))}
    covs: dict[str, F64] = {}
    cost, nfev = 0.0, 0
    for s in dets.sensors:
        if s is ref:
            continue
        common = [i for i in locs if ref.seen[i] and s.seen[i]]
        if not common:
            raise DetectionError(_sources(dets), f"{s.name} shares no board location with the "
                                 f"reference {ref.name} (MCPE needs them; try fcpe or pse)")
        if ref.is_radar and s.is_radar:
            raise SolveError(options.method, f"{s.name} and the reference {ref.name} are both "
                             "radars; MCPE needs a LiDAR or camera on one side")
        flip = ref.is_radar
        a, b = (s, ref) if flip else (ref, s)
        r0, t0 = init[s.name]
        if flip:
            r0, t0 = _inverse(r0, t0)
        pair = _pair_fun(a, b, common, dets, options)

        def data(x: F64, pair: _PairFun = pair) -> F64:
            r, t = poses_of(x)
            return pair(r[0], t[0])[0]

        def cons(x: F64, pair: _PairFun = pair) -> F64:
            r, t = poses_of(x)
            return pair(r[0], t[0])[1]

        problem = _dense(data, 6, cons)
        x, res = _run(problem, _pack([(r0, t0)]), options, f"{a.name} → {b.name}")
        cov = _covariance(problem.jac(x), problem.fun(x), 6, options, f"{a.name} → {b.name}")
        cost += 0.5 * float(np.sum(data(x) ** 2))
        r, t = poses_of(x)
        rt = (r[0], t[0])
        if flip:
            rt = _inverse(*rt)
            cov = _invert_cov(x, cov)
        out[s.name] = rt
        covs[s.name] = cov
        nfev += int(res.nfev)
    return out, covs, cost, nfev


def _invert_cov(x: F64, cov: F64) -> F64:
    """Covariance of the inverse transform's (rotvec, t), by a numerical Jacobian."""
    def inv(v: F64) -> F64:
        r, t = poses_of(v)
        ri, ti = _inverse(r[0], t[0])
        return _pack([(ri, ti)])

    jac = np.zeros((6, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = FD_STEP
        jac[:, j] = (inv(x + d) - inv(x - d)) / (2 * FD_STEP)
    return np.asarray(jac @ cov @ jac.T, dtype=np.float64)


def _pairs(dets: DetectionSet) -> list[tuple[int, int]]:
    """Sensor pairs as Domhof et al.'s FCPE orders them: i < j, a radar always second; two
    radars have no residual (no 3D information on either side)."""
    out = []
    n = len(dets.sensors)
    for i in range(n):
        for j in range(i + 1, n):
            a, b = dets.sensors[i], dets.sensors[j]
            if a.is_radar and b.is_radar:
                continue
            out.append((j, i) if a.is_radar else (i, j))
    return out


def _fcpe(dets: DetectionSet, locs: Sequence[int], options: SolveOptions,
          init: Mapping[str, tuple[F64, F64]]) -> tuple[dict[str, tuple[F64, F64]],
                                                       dict[str, F64], float, int]:
    names = [s.name for s in dets.sensors if s.name != options.reference]
    index = {n: k for k, n in enumerate(names)}
    terms = []
    for i, j in _pairs(dets):
        a, b = dets.sensors[i], dets.sensors[j]
        common = [x for x in locs if a.seen[x] and b.seen[x]]
        if common:
            terms.append((a.name, b.name, _pair_fun(a, b, common, dets, options)))

    def both(x: F64) -> tuple[F64, F64]:
        r, t = poses_of(x)
        pose = {n: (r[k], t[k]) for n, k in index.items()}
        pose[options.reference] = (np.eye(3), np.zeros(3))
        parts, excess = [], [np.zeros(0)]
        for an, bn, pair in terms:
            ra, ta = pose[an]
            rb, tb = pose[bn]
            r_ab = rb @ ra.T
            res, exc = pair(r_ab, tb - r_ab @ ta)
            parts.append(res)
            excess.append(exc)
        return np.concatenate(parts), np.concatenate(excess)

    problem = _dense(lambda x: both(x)[0], 6 * len(names), lambda x: both(x)[1])
    x, res = _run(problem, _pack([init[n] for n in names]), options, "all pairs")
    cov = _covariance(problem.jac(x), problem.fun(x), len(x), options, "all pairs")
    cost = 0.5 * float(np.sum(both(x)[0] ** 2))
    r, t = poses_of(x)
    out = {options.reference: (np.eye(3), np.zeros(3))}
    covs = {}
    for n, k in index.items():
        out[n] = (r[k], t[k])
        covs[n] = cov[6 * k:6 * k + 6, 6 * k:6 * k + 6]
    return out, covs, cost, int(res.nfev)


def _sigma_default(s: SensorDetections, pixels: bool) -> float:
    return DEFAULT_SIGMA["pixels" if pixels else s.kind]


def _uses_pixels(s: SensorDetections, options: SolveOptions) -> bool:
    return (options.use_pixels and s.kind == "camera" and s.pixels is not None
            and s.intrinsics is not None)


@dataclass(slots=True)
class _Pse:
    """The PSE problem: non-reference sensor transforms, then one board pose per location."""

    dets: DetectionSet
    options: SolveOptions
    locs: tuple[int, ...]
    names: list[str] = field(default_factory=list)
    board_of: dict[int, int] = field(default_factory=dict)
    blocks: list[tuple[SensorDetections, int, npt.NDArray[np.intp], F64, bool]] = \
        field(default_factory=list)
    """(sensor, parameter block or -1, board indices, detections, pixels?)."""

    def __post_init__(self) -> None:
        self.names = [s.name for s in self.dets.sensors if s.name != self.options.reference]
        self.board_of = {loc: b for b, loc in enumerate(self.locs)}
        for s in self.dets.sensors:
            ls = [loc for loc in self.locs if s.seen[loc]]
            px = _uses_pixels(s, self.options)
            y = (s.pixels if px and s.pixels is not None else s.points)[ls]
            k = self.names.index(s.name) if s.name in self.names else -1
            self.blocks.append((s, k, np.array([self.board_of[i] for i in ls], np.intp), y, px))

    @property
    def n_sensor_params(self) -> int:
        return 6 * len(self.names)

    def predictions(self, x: F64) -> list[F64]:
        """What each sensor would report (in :attr:`blocks` order) at parameters ``x``."""
        return [pred for pred, _ in self._predict(x)]

    def _predict(self, x: F64) -> list[tuple[F64, F64 | None]]:
        rs, ts = poses_of(x[:self.n_sensor_params])
        rb, tb = poses_of(x[self.n_sensor_params:])
        board = self.dets.board
        centres = board_points(rb, tb, board)
        targets = targets_of_poses(rb, tb, board)
        out: list[tuple[F64, F64 | None]] = []
        for s, k, idx, _y, px in self.blocks:
            pts = targets[idx][:, None, :] if s.is_radar else centres[idx]
            if k >= 0:
                pts = apply(rs[k], ts[k], pts)
            fov = pts[:, 0, :] if s.kind == "radar" else None
            out.append((observe(s, pts, pixels=px), fov))
        return out

    def data(self, x: F64, sigmas: Mapping[str, F64]) -> F64:
        parts = [((pred - y) / sigmas[s.name]).ravel() for (pred, _fov), (s, _k, _i, y, _p)
                 in zip(self._predict(x), self.blocks, strict=True)]
        return np.concatenate(parts)

    def cons(self, x: F64) -> F64:
        parts = [_elevation_excess(fov, self.options) for _pred, fov in self._predict(x)
                 if fov is not None]
        return np.concatenate([np.zeros(0), *parts])

    def problem(self, sigmas: Mapping[str, F64]) -> _Problem:
        owner_s: list[npt.NDArray[np.intp]] = []
        owner_b: list[npt.NDArray[np.intp]] = []
        fov_s, fov_b = [], []
        for s, k, idx, y, _px in self.blocks:
            per = int(np.prod(y.shape[1:]))
            owner_b.append(np.repeat(idx, per))
            owner_s.append(np.full(len(idx) * per, k, np.intp))
            if s.kind == "radar" and self.options.radar_elevation_fov_deg is not None:
                fov_b.append(idx)
                fov_s.append(np.full(len(idx), k, np.intp))
        row_s = np.concatenate(owner_s + fov_s)
        row_b = np.concatenate(owner_b + fov_b)
        ns = self.n_sensor_params
        groups: list[tuple[F64, npt.NDArray[np.intp] | None]] = []
        for j in range(6):
            if self.names:
                cols = np.arange(j, ns, 6, dtype=np.float64)
                groups.append((cols, np.where(row_s >= 0, 6 * row_s + j, -1)))
            cols_b = ns + np.arange(j, 6 * len(self.locs), 6, dtype=np.float64)
            groups.append((cols_b, ns + 6 * row_b + j))
        constrained = self.options.radar_elevation_fov_deg is not None and any(
            blk[0].kind == "radar" for blk in self.blocks)
        return _Problem(data=lambda x: self.data(x, sigmas), n=ns + 6 * len(self.locs),
                        groups=groups, cons=self.cons if constrained else None,
                        analytic=None if constrained else lambda x: pse_jacobian(
                            x, self.blocks, sigmas, n_sensors=len(self.names),
                            board=self.dets.board))

    def initial(self, init: Mapping[str, tuple[F64, F64]]) -> F64:
        """Sensor poses from ``init``; each board fitted (Kabsch) to the reference's centres
        where it saw the board, else to the mean of the other sensors' centres mapped into the
        reference frame."""
        model = self.dets.board.centres_in_board
        ref = self.dets.sensor(self.options.reference)
        boards = []
        for loc in self.locs:
            if not ref.is_radar and ref.seen[loc]:
                pts = ref.points[loc]
            else:
                mapped = []
                for s in self.dets.sensors:
                    if s.is_radar or not s.seen[loc]:
                        continue
                    r, t = init[s.name]
                    mapped.append((s.points[loc] - t) @ r)
                pts = np.mean(mapped, axis=0)
            boards.append(kabsch(model, pts))
        return np.concatenate([_pack([init[n] for n in self.names]), _pack(boards)])


MIN_REDUNDANCY = 4.0
"""A sensor whose residuals have less redundancy keeps its standard deviations (a camera that
saw two locations fits them almost exactly: its variance would collapse to zero)."""


def _raw_sigmas(pse: _Pse, x: F64, problem: _Problem | None = None,
                previous: Mapping[str, F64] | None = None) -> dict[str, F64]:
    """Per sensor and axis, the residuals' standard deviation: ``np.var`` of them (the tool's
    maximum-likelihood estimate) or, given the weighted problem, the sum of squares over the
    redundancy ``Σ(1 − h_ii)`` of those residuals (variance components: unbiased, where the
    boards' freedom would otherwise shrink the variances of the sensors they follow), never
    below 1 % of the sensor kind's default."""
    preds = pse.predictions(x)
    redundancy = None
    if problem is not None:
        jac = problem.jac(x)
        jtj_inv = np.linalg.pinv(jac.T @ jac)
        hat = np.sum((jac @ jtj_inv) * jac, axis=1)
        redundancy = 1.0 - hat
    out = {}
    row = 0
    for pred, (s, _k, _idx, y, px) in zip(preds, pse.blocks, strict=True):
        d = (pred - y).reshape(-1, y.shape[-1])
        floor = (0.01 * _sigma_default(s, px)) ** 2
        if redundancy is None:
            var = d.var(axis=0)
        else:
            red = redundancy[row:row + d.size].reshape(d.shape).sum(axis=0)
            row += d.size
            if previous is not None and float(red.sum()) < MIN_REDUNDANCY:
                out[s.name] = previous[s.name]
                continue
            ss = (d * d).sum(axis=0)
            pooled = float(ss.sum() / max(float(red.sum()), 1e-9))
            # An axis the boards absorb (a LiDAR's centres along the board normal are fitted
            # to one plane: no redundancy, no residual) has no variance of its own: it takes
            # the sensor's pooled one, and no axis is weighted above 16× (σ / 4) of it.
            var = np.where(red > 0.5, ss / np.maximum(red, 1e-9), pooled)
            var = np.maximum(var, pooled / 16.0)
        out[s.name] = np.sqrt(np.maximum(var, floor))
    return out


def _pse(dets: DetectionSet, locs: Sequence[int], options: SolveOptions,
         init: Mapping[str, tuple[F64, F64]]) -> tuple[dict[str, tuple[F64, F64]],
                                                      dict[str, F64], tuple[F64, F64],
                                                      dict[str, F64], float, int]:
    pse = _Pse(dets=dets, options=options, locs=tuple(locs))
    x = pse.initial(init)
    nfev = 0
    if options.method == "pse-known":
        sigmas = {}
        for s, _k, _idx, y, px in pse.blocks:
            sigma = options.sigmas.get(s.name, _sigma_default(s, px))
            sigmas[s.name] = np.full(y.shape[-1], float(sigma))
    else:
        if options.covariance_estimate == "ml":  # the tool's scheme: from unit weights
            sigmas = {s.name: np.ones(y.shape[-1]) for s, _k, _i, y, _p in pse.blocks}
        else:  # warm start: the default standard deviations of pse-known
            sigmas = {s.name: np.full(y.shape[-1], options.sigmas.get(
                s.name, _sigma_default(s, px))) for s, _k, _i, y, px in pse.blocks}
        lam, rho = np.zeros(0), 100.0
        names = list(sigmas)
        sizes = [sigmas[n].size for n in names]

        def update(sig: Mapping[str, F64], x: F64) -> tuple[dict[str, F64], F64, float]:
            """One round of the tool's scheme: solve with these weights, re-estimate them."""
            nonlocal lam, rho, nfev
            problem = pse.problem(sig)
            problem.lam, problem.rho = lam, rho
            x, res = _run(problem, x, options, "poses and boards", loose=True)
            lam, rho = problem.lam, problem.rho
            nfev += int(res.nfev)
            new = _raw_sigmas(pse, x, problem if options.covariance_estimate == "redundancy"
                              else None, previous=sig)
            change = max(float(np.max(np.abs(1 - (new[n] / sig[n]) ** 2))) for n in new)
            return new, x, change

        def log_of(sig: Mapping[str, F64]) -> F64:
            out: F64 = np.log(np.concatenate([sig[n] for n in names]))
            return out

        def sig_of(theta: F64) -> dict[str, F64]:
            parts = np.split(np.exp(theta), np.cumsum(sizes)[:-1])
            return dict(zip(names, parts, strict=True))

        rounds = 0
        while rounds < options.covariance_iterations:
            # SQUAREM (Varadhan & Roland 2008) over the log-variances: two rounds of the
            # fixed-point scheme, then a step along their extrapolation (the plain scheme
            # converges linearly, at rates near 0.9 when a LiDAR's plane takes up one axis)
            s1, x, change = update(sigmas, x)
            rounds += 1
            if change < options.covariance_tolerance:
                sigmas = s1
                break
            s2, x, change = update(s1, x)
            rounds += 1
            if change < options.covariance_tolerance:
                sigmas = s2
                break
            t0, t1, t2 = log_of(sigmas), log_of(s1), log_of(s2)
            r, v = t1 - t0, t2 - 2 * t1 + t0
            alpha = min(-1.0, -float(np.linalg.norm(r)) / max(float(np.linalg.norm(v)), 1e-12))
            sigmas = sig_of(np.clip(t0 - 2 * alpha * r + alpha * alpha * v, t2 - 3.0, t2 + 3.0))
    problem = pse.problem(sigmas)
    if options.method == "pse":
        problem.lam, problem.rho = lam, rho
    x, res = _run(problem, x, options, "poses and boards")
    nfev += int(res.nfev)
    cost = 0.5 * float(np.sum(problem.data(x) ** 2))
    ns = pse.n_sensor_params
    cov = _covariance(problem.jac(x), problem.fun(x), ns, options, "poses and boards")
    r, t = poses_of(x[:ns])
    out = {options.reference: (np.eye(3), np.zeros(3))}
    covs = {}
    for k, n in enumerate(pse.names):
        out[n] = (r[k], t[k])
        covs[n] = cov[6 * k:6 * k + 6, 6 * k:6 * k + 6]
    rb, tb = poses_of(x[ns:])
    boards_r = np.full((dets.n_locations, 3, 3), np.nan)
    boards_t = np.full((dets.n_locations, 3), np.nan)
    boards_r[list(locs)] = rb
    boards_t[list(locs)] = tb
    return out, covs, (boards_r, boards_t), sigmas, cost, nfev


def solve_extrinsics(dets: DetectionSet, options: SolveOptions,
                     locations: Sequence[int] | None = None,
                     initial: Mapping[str, tuple[F64, F64]] | None = None) -> Solution:
    """Every sensor's transform from the reference by ``options.method`` (see the module
    docstring); ``locations`` restricts the board locations used (RANSAC's inliers);
    ``initial`` gives starting poses ``{name: (R, t)}`` of sensors in the reference (default:
    Kabsch from the detections)."""
    import scipy.optimize  # noqa: F401  (loads its BLAS before the limit is set)
    from threadpoolctl import threadpool_limits

    # Small dense problems: threaded BLAS only contends (25× slower SVDs on a busy machine).
    with threadpool_limits(limits=1):
        return _solve(dets, options, locations, initial)


def _solve(dets: DetectionSet, options: SolveOptions, locations: Sequence[int] | None,
           initial: Mapping[str, tuple[F64, F64]] | None) -> Solution:
    started = time.perf_counter()
    if options.method not in METHODS:
        raise SolveError(str(options.method), f"unknown method (allowed: {', '.join(METHODS)})")
    valid = validate(dets, options)
    locs = tuple(valid if locations is None else [i for i in locations if i in set(valid)])
    init = _initial(dets, options.reference, locs, options.method)
    for name, (r, t) in (initial or {}).items():
        if name in init and name != options.reference:
            init[name] = _inverse(np.asarray(r, np.float64), np.asarray(t, np.float64))
    boards = None
    ones = {s.name: np.ones(s.points.shape[-1]) for s in dets.sensors}
    if options.method == "mcpe":
        poses, covs, cost, nfev = _mcpe(dets, locs, options, init)
        sigmas = ones
    elif options.method == "fcpe":
        poses, covs, cost, nfev = _fcpe(dets, locs, options, init)
        sigmas = ones
    else:
        poses, covs, boards, sigmas, cost, nfev = _pse(dets, locs, options, init)
    return Solution(method=options.method, reference=options.reference, transforms=poses,
                    covariance=covs, boards=boards, sigmas=sigmas, locations=locs, cost=cost,
                    nfev=nfev, wall_s=time.perf_counter() - started, message="converged")
