"""Ultrasonic range filtering (median window + 1-D Kalman) and the sonar-cone-to-beams model.

What the filter does with each reading (``SonarFilter.update``), following REP 117:

* a finite reading inside ``[min_range, max_range]`` (and not 0) is a *valid echo*: it enters
  the median window;
* ``+inf`` means *no echo* (nothing within ``max_range``). With ``inf_policy="no_obstacle"``
  (the default) it enters the window as ``+inf``; with ``inf_policy="invalid"`` it is dropped;
* ``nan``, ``-inf``, ``0``, anything below ``min_range`` or above ``max_range`` is *invalid* and
  never enters the window.

The window holds the last ``window`` accepted samples that are younger than ``max_age_s``. Its
median (``+inf`` sorts last, so a few no-echo spikes are rejected like any outlier) is then:

* finite: fed to the Kalman filter (F = H = 1, B = 0, noise ``q``/``r``); the output is the
  filter's state;
* ``+inf``: most recent readings were "no echo": the output is ``+inf`` ("no obstacle within
  ``max_range``") and the Kalman filter is restarted, so the next echo is not pulled towards
  a stale range;
* an empty window (no usable sample yet, or all samples expired): the output is ``nan``
  ("unknown") and the Kalman filter is restarted.

A sensor that only ever reports ``inf`` therefore yields ``+inf`` for every reading: "no
obstacle", never a crash nor a made-up distance.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
import numpy.typing as npt

from fusion.errors import FusionError, ModuleConfigError
from replay.module import ModuleFrame
from replay.products import Product, RangeReading

__all__ = [
    "SonarFilter",
    "SonarFilterModule",
    "SonarFilterParams",
    "combine_beams",
    "sonar_to_beams",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

InfPolicy = Literal["no_obstacle", "invalid"]


@dataclass(frozen=True, slots=True, kw_only=True)
class SonarFilterParams:
    """Parameters of :class:`SonarFilter` (defaults: the study's values)."""

    window: int = 15
    """Median window length, in accepted samples."""
    q: float = 0.1
    """Kalman process noise variance (m²)."""
    r: float = 0.4
    """Kalman measurement noise variance (m²)."""
    p0: float = 0.4
    """Initial state variance when the Kalman filter (re)starts."""
    min_range_m: float | None = None
    """Lower bound of a valid echo; ``None`` takes the message's ``min_range``."""
    max_range_m: float | None = None
    """Upper bound of a valid echo; ``None`` takes the message's ``max_range``."""
    inf_policy: InfPolicy = "no_obstacle"
    max_age_s: float | None = 2.0
    """Samples older than this (relative to the newest stamp) leave the window; ``None``: never."""

    def validate(self, module: str = "sonar_filter") -> None:
        if self.window < 1:
            raise ModuleConfigError(module, "window", f"must be >= 1, got {self.window}")
        for key in ("q", "r", "p0"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0.0):
                raise ModuleConfigError(module, key, f"must be a finite value >= 0, got {value}")
        if self.r <= 0.0:
            raise ModuleConfigError(module, "r", "must be > 0")
        if self.inf_policy not in ("no_obstacle", "invalid"):
            raise ModuleConfigError(
                module, "inf_policy", f"must be 'no_obstacle' or 'invalid', got {self.inf_policy!r}"
            )
        if self.max_age_s is not None and not self.max_age_s > 0.0:
            raise ModuleConfigError(module, "max_age_s", "must be > 0 or None")


class SonarFilter:
    """Median + Kalman filter of one ultrasonic sensor. Stateful: one instance per sensor."""

    def __init__(self, params: SonarFilterParams | None = None) -> None:
        self.params = params if params is not None else SonarFilterParams()
        self.params.validate()
        self._window: deque[tuple[int, float]] = deque(maxlen=self.params.window)
        self._kf: _Kalman1D | None = None

    def reset(self) -> None:
        self._window.clear()
        self._kf = None

    def accept(self, range_m: float, *, min_range_m: float, max_range_m: float) -> float | None:
        """The sample a reading puts into the window (``+inf`` for no echo), ``None`` if invalid."""
        lo = self.params.min_range_m if self.params.min_range_m is not None else min_range_m
        hi = self.params.max_range_m if self.params.max_range_m is not None else max_range_m
        if math.isnan(range_m):
            return None
        if range_m == math.inf:
            return math.inf if self.params.inf_policy == "no_obstacle" else None
        if range_m == -math.inf or range_m <= 0.0:
            return None
        if (math.isfinite(lo) and range_m < lo) or (math.isfinite(hi) and range_m > hi):
            return None
        return float(range_m)

    def update(
        self,
        range_m: float,
        stamp_ns: int,
        *,
        min_range_m: float = 0.0,
        max_range_m: float = math.inf,
    ) -> float:
        """Filter one reading: the filtered range (m), ``+inf`` for no obstacle, ``nan`` unknown."""
        sample = self.accept(float(range_m), min_range_m=min_range_m, max_range_m=max_range_m)
        if sample is not None:
            self._window.append((int(stamp_ns), sample))
        if self.params.max_age_s is not None:
            oldest_ns = int(stamp_ns) - int(self.params.max_age_s * 1e9)
            while self._window and self._window[0][0] < oldest_ns:
                self._window.popleft()
        if not self._window:
            self._kf = None
            return math.nan
        median = float(np.median(np.array([v for _, v in self._window], dtype=np.float64)))
        if not math.isfinite(median):
            self._kf = None
            return math.inf
        if sample is None:
            # Nothing new was measured: report the current estimate without another update.
            return self._kf.x if self._kf is not None else median
        return self._kalman(median)

    def _kalman(self, z_m: float) -> float:
        if self._kf is None:
            self._kf = _Kalman1D(x=z_m, p=self.params.p0, q=self.params.q, r=self.params.r)
            return z_m
        return self._kf.step(z_m)


class _Kalman1D:
    """filterpy's ``KalmanFilter(dim_x=1, dim_z=1)`` with F = H = 1 (predict, then the Joseph
    form update), in scalars: the same operations in the same order, so the same floats
    (``tests/fusion/test_sonar.py`` checks it against filterpy), without importing filterpy
    (its package import pulls scipy.stats and matplotlib: seconds of a demo run)."""

    __slots__ = ("p", "q", "r", "x")

    def __init__(self, *, x: float, p: float, q: float, r: float) -> None:
        self.x, self.p, self.q, self.r = x, p, q, r

    def step(self, z: float) -> float:
        p = self.p + self.q  # predict: x = F x, P = F P F' + Q
        s = p + self.r  # S = H P H' + R
        k = p * (1.0 / s)  # K = P H' S^-1 (filterpy inverts S)
        self.x = self.x + k * (z - self.x)
        i_kh = 1.0 - k
        self.p = i_kh * p * i_kh + k * self.r * k
        return self.x


class SonarFilterModule:
    """Filters one ``sensor_msgs/msg/Range`` stream.

    Input ``range``: a message whose ``data`` has ``range``, ``min_range``, ``max_range``,
    ``field_of_view`` and ``header.frame_id``. Outputs ``filtered`` and ``raw``
    (:class:`~replay.products.RangeReading`; ``range_m`` is ``nan`` unknown, ``inf`` no obstacle).
    """

    name: ClassVar[str] = "sonar_filter"
    inputs: ClassVar[tuple[str, ...]] = ("range",)
    outputs: ClassVar[tuple[str, ...]] = ("filtered", "raw")
    Params = SonarFilterParams

    def __init__(self, params: SonarFilterParams | None = None) -> None:
        self.params = params if params is not None else SonarFilterParams()
        self._filter = SonarFilter(self.params)

    def reset(self) -> None:
        self._filter.reset()

    def step(self, frame: ModuleFrame) -> Mapping[str, Product]:
        """Filter the frame's reading — or, bound to an ``every = true`` stream, every reading
        since the previous frame in order — and output the newest."""
        given = frame.get("range")
        if given is None:
            return {}
        messages = given if isinstance(given, tuple | list) else (given,)
        out: Mapping[str, Product] = {}
        for message in messages:
            out = self._update(message, frame.stamp_ns)
        return out

    def _update(self, message: Any, default_stamp_ns: int) -> Mapping[str, Product]:
        msg = message.data
        stamp_ns = int(getattr(message, "stamp_ns", default_stamp_ns))
        raw_m = float(msg.range)
        lo = float(msg.min_range)
        hi = float(msg.max_range)
        filtered = self._filter.update(raw_m, stamp_ns, min_range_m=lo, max_range_m=hi)
        common: dict[str, Any] = {
            "stamp_ns": stamp_ns,
            "frame_id": str(msg.header.frame_id),
            "field_of_view_rad": float(msg.field_of_view),
            "min_range_m": lo,
            "max_range_m": hi,
        }
        return {
            "filtered": RangeReading(range_m=filtered, **common),
            "raw": RangeReading(range_m=raw_m, **common),
        }


def sonar_to_beams(
    range_m: float,
    *,
    angles_rad: npt.ArrayLike,
    sonar_xy_in_lidar_m: tuple[float, float] = (0.0, 0.0),
    sonar_yaw_in_lidar_rad: float = 0.0,
    fov_rad: float,
) -> F32:
    """Spread a cone sensor's range onto LiDAR beams: ``(B,) float32``, ``nan`` outside the cone.

    Geometric model: the echo is somewhere on the arc of radius ``range_m`` centred on the sonar,
    within ``±fov_rad / 2`` of its axis. A beam from the LiDAR origin along ``angles_rad[i]`` gets
    the distance at which it meets that arc (the nearest crossing in front of the LiDAR), or
    ``nan`` when it does not cross it. ``range_m = +inf`` ("no obstacle") gives ``+inf`` on the
    beams whose direction lies inside the cone; ``nan`` gives ``nan`` everywhere.
    """
    a = np.asarray(angles_rad, dtype=np.float64)
    out = np.full(a.shape, np.nan, dtype=np.float32)
    half = 0.5 * float(fov_rad)
    if math.isnan(range_m) or range_m < 0.0:
        return out
    sx, sy = float(sonar_xy_in_lidar_m[0]), float(sonar_xy_in_lidar_m[1])
    if math.isinf(range_m):
        if range_m > 0:
            d = np.angle(np.exp(1j * (a - sonar_yaw_in_lidar_rad)))
            out[np.abs(d) <= half + 1e-9] = np.inf
        return out
    ux, uy = np.cos(a), np.sin(a)
    b = ux * sx + uy * sy
    c = sx * sx + sy * sy - range_m * range_m
    disc = b * b - c
    best = np.full(a.shape, np.inf)
    with np.errstate(invalid="ignore"):
        root = np.sqrt(disc)
    for t in (b - root, b + root):
        px, py = t * ux - sx, t * uy - sy
        d = np.angle(np.exp(1j * (np.arctan2(py, px) - sonar_yaw_in_lidar_rad)))
        ok = (disc >= 0) & (t > 0) & (np.abs(d) <= half + 1e-9) & (t < best)
        best = np.where(ok, t, best)
    hit = np.isfinite(best)
    out[hit] = best[hit]
    return out


def combine_beams(per_sensor: Sequence[npt.ArrayLike]) -> F32:
    """Merge sensors' per-beam ranges: the nearest finite one, else ``inf``, else ``nan``."""
    if not per_sensor:
        raise FusionError("combine_beams needs at least one array")
    stack = np.stack([np.asarray(x, dtype=np.float32) for x in per_sensor])
    with np.errstate(invalid="ignore"):
        finite = np.where(np.isfinite(stack), stack, np.inf).min(axis=0)
    any_inf = np.isposinf(stack).any(axis=0)
    out = np.where(np.isfinite(finite), finite, np.where(any_inf, np.inf, np.nan))
    return out.astype(np.float32)
