"""Detector models of the driving simulator: a camera 2D detector and a LiDAR 3D detector, each
with class score vectors, box noise, misses and false positives, and appearance embeddings for
the camera's detections.

The base rates come from the LiDAR–camera D–S study's detection table (precision / FP rate /
miss rate, %): day car 92.73 / 0.83 / 1.04, day pedestrian 91.24 / 1.48 / 2.97, night car
89.54 / 3.06 / 3.18, night pedestrian 86.38 / 7.83 / 4.26. Its precision and FP rate do not add
up to 100 %, so they are read as three separate quantities:

* **miss rate** m: the share of objects without a detection;
* **FP rate** r: the share of detections where there is no object (spurious);
* **precision** p: the share of detections with the right class, so a detection of a real object
  has the right class with probability ``a = p / (1 - r)`` (day car: 93.5 %).

These hold at the *reference conditions* — camera: an image box at least 30 px tall with at
least 70 % of the object visible (not occluded, not truncated); LiDAR: at least 25 returns on a
car, 10 on a pedestrian or cyclist, within 80 m. Worse conditions scale the detection
probability by a quality ``q`` in [0, 1] (our assumptions; the study gives none): camera
``q = clip((h - 10) / 20) · clip((f - 0.1) / 0.6)`` (h the box height in px, f the visible
share × (1 - truncation)); LiDAR ``q = clip((n - 3) / (n_ref - 3))`` (n the returns on the
object; nothing beyond 80 m). Then P(detect) = (1 - m) · q, P(wrong class) =
(1 - a) + 0.25 (1 - q), and box noise grows as 1/√q. False positives of class c in a frame:
Poisson with mean ``r / (1 - r)`` × the frame's true detections of c, so that r is their share.
The study has no cyclist row: cyclists take the pedestrian row (our assumption).

Class score vectors (car, pedestrian, cyclist; the mass left over is the uncertainty Θ): a
Dirichlet draw around the study's D–S mass rows (probabilities pedestrian / car / uncertainty),
camera day car 0.061 / 0.903 / 0.036, LiDAR day car 0.048 / 0.925 / 0.024, and so on
(:data:`STUDY_MASSES`). Rows that sum to more than 1 are scaled to 1, the shortfall of the others
goes to Θ; 0.005 of Θ goes to the class the study does not list (cyclist). Concentration
``400 · (0.15 + 0.85 q)``; false positives 25 (less sure). A misclassified detection swaps the
true class's mass with a wrong class chosen in proportion to the row's confusion masses.

None of these parameters is fitted to make a fusion or tracker print a paper's number.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "CLASSES",
    "STUDY_DETECTION",
    "STUDY_MASSES",
    "ClassProfile",
    "DetectorProfile",
    "detector_profile",
    "score_means",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

CLASSES = ("Car", "Pedestrian", "Cyclist")

STUDY_DETECTION: dict[tuple[str, str], tuple[float, float, float]] = {
    ("day", "Car"): (92.73, 0.83, 1.04),
    ("day", "Pedestrian"): (91.24, 1.48, 2.97),
    ("night", "Car"): (89.54, 3.06, 3.18),
    ("night", "Pedestrian"): (86.38, 7.83, 4.26),
}
"""Precision, FP rate, miss rate (%) per scene and class, as the study prints them."""

STUDY_MASSES: dict[tuple[str, str, str], tuple[float, float, float]] = {
    ("camera", "day", "Car"): (0.061, 0.903, 0.036),
    ("lidar", "day", "Car"): (0.048, 0.925, 0.024),
    ("camera", "day", "Pedestrian"): (0.934, 0.042, 0.021),
    ("lidar", "day", "Pedestrian"): (0.837, 0.117, 0.047),
    ("camera", "night", "Car"): (0.126, 0.832, 0.038),
    ("lidar", "night", "Car"): (0.062, 0.915, 0.025),
    ("camera", "night", "Pedestrian"): (0.893, 0.042, 0.031),
    ("lidar", "night", "Pedestrian"): (0.834, 0.123, 0.051),
}
"""Mass on pedestrian, car, uncertainty per sensor, scene and true class (the D–S table)."""

KAPPA_REF = 400.0
KAPPA_FP = 25.0
EXTRA_CLASS_MASS = 0.005
CYCLIST_AS_PEDESTRIAN = 0.10
"""A cyclist's mass on "pedestrian" (its rider); the rest of the pedestrian row's mass is its."""


@dataclass(frozen=True, slots=True, kw_only=True)
class ClassProfile:
    miss_rate: float
    fp_rate: float
    class_accuracy: float
    score_mean: F64
    """``(4,)`` car, pedestrian, cyclist, Θ."""


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class DetectorProfile:
    """One sensor's detector in one scene; the quality and noise parameters are ours."""

    sensor: str
    scene: str
    classes: dict[str, ClassProfile]
    min_height_px: float = 10.0
    ref_height_px: float = 30.0
    min_visible: float = 0.1
    ref_visible: float = 0.7
    min_points: int = 3
    ref_points: dict[str, int] | None = None
    max_range_m: float = 80.0
    wrong_class_at_q0: float = 0.25
    box_sigma_rel: float = 0.03
    """Camera: centre σ as a share of the box size; size σ is 5/3 of it."""
    lidar_sigma_m: tuple[float, float] = (0.04, 0.003)
    """LiDAR centre σ = a + b · range."""
    embedding_noise: float = 0.25

    def reference_points(self, cls: str) -> int:
        ref = self.ref_points or {"Car": 25, "Pedestrian": 10, "Cyclist": 10}
        return ref[cls]


def score_means(sensor: str, scene: str, cls: str) -> F64:
    """The ``(4,)`` mean score vector (car, pedestrian, cyclist, Θ) from the study's rows."""
    row_cls = "Pedestrian" if cls == "Cyclist" else cls
    ped, car, theta = STUDY_MASSES[(sensor, scene, row_cls)]
    total = ped + car + theta
    if total > 1.0:
        ped, car, theta = ped / total, car / total, theta / total
    else:
        theta += 1.0 - total
    cyc = EXTRA_CLASS_MASS
    theta -= EXTRA_CLASS_MASS
    if cls == "Cyclist":
        cyc, ped = ped - CYCLIST_AS_PEDESTRIAN + EXTRA_CLASS_MASS, CYCLIST_AS_PEDESTRIAN
    return np.array([car, ped, cyc, theta])


def detector_profile(sensor: str, scene: str) -> DetectorProfile:
    """The profile of ``sensor`` (camera, lidar) in ``scene`` (day, night)."""
    classes = {}
    for cls in CLASSES:
        precision, fp_rate, miss = STUDY_DETECTION[(scene, "Pedestrian" if cls == "Cyclist"
                                                    else cls)]
        classes[cls] = ClassProfile(miss_rate=miss / 100, fp_rate=fp_rate / 100,
                                    class_accuracy=(precision / 100) / (1 - fp_rate / 100),
                                    score_mean=score_means(sensor, scene, cls))
    noise = 0.25 if scene == "day" else 0.40
    return DetectorProfile(sensor=sensor, scene=scene, classes=classes,
                           box_sigma_rel=0.03 if scene == "day" else 0.04,
                           embedding_noise=noise)


# ---------------------------------------------------------------------------------------------
# Drawing detections.


def _dirichlet(rng: np.random.Generator, means: F64, kappa: F64) -> F64:
    """Rows of ``(N, 4)`` Dirichlet draws around ``means`` with concentrations ``kappa``;
    returns the first three components (the class scores; the rest is Θ)."""
    g = rng.gamma(np.maximum(means, 1e-3) * kappa[:, None])
    out: F64 = (g / g.sum(axis=1, keepdims=True))[:, :3]
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class Drawn:
    """Detections of one frame: ``source`` = the object index each came from (a false
    positive of class k has ``-1 - k``), ``scores (N, 3)``, and the quality ``q`` of each (1
    for false positives)."""

    source: I64
    scores: F64
    quality: F64


@functools.cache
def _tables(profile: DetectorProfile) -> tuple[F64, F64, F64, F64]:
    """Per class (in :data:`CLASSES` order): miss rate, class accuracy, FP rate, score means."""
    prof = [profile.classes[c] for c in CLASSES]
    return (np.array([p.miss_rate for p in prof]), np.array([p.class_accuracy for p in prof]),
            np.array([p.fp_rate for p in prof]), np.stack([p.score_mean for p in prof]))


def draw_detections(rng: np.random.Generator, profile: DetectorProfile, *,
                    classes: list[str], quality: F64) -> Drawn:
    """Which objects are detected, with which score vectors, plus false positives."""
    n = len(classes)
    k_true = np.array([CLASSES.index(c) for c in classes], dtype=np.int64)
    miss, accuracy, fp_rate, means_by_class = _tables(profile)
    hit = np.flatnonzero(rng.random(n) < (1 - miss[k_true]) * quality) if n else k_true
    k = k_true[hit]
    q = quality[hit]
    wrong = rng.random(hit.size) < (1 - accuracy[k]) + profile.wrong_class_at_q0 * (1 - q)
    means = means_by_class[k].copy()
    rows = np.flatnonzero(wrong)
    if rows.size:
        # swap the true class's mass with a wrong class, chosen in proportion to its mass
        others = np.array([[1, 2], [0, 2], [0, 1]])[k[rows]]
        w1 = means[rows, others[:, 0]]
        w2 = means[rows, others[:, 1]]
        pick = np.where(rng.random(rows.size) < w1 / (w1 + w2), others[:, 0], others[:, 1])
        true_mass = means[rows, k[rows]].copy()
        means[rows, k[rows]] = means[rows, pick]
        means[rows, pick] = true_mass
    scores = _dirichlet(rng, means, KAPPA_REF * (0.15 + 0.85 * q))
    counts = np.bincount(k, minlength=3)
    n_fp = rng.poisson(fp_rate / (1 - fp_rate) * counts)
    fp_k = np.repeat(np.arange(3), n_fp)
    fp_scores = _dirichlet(rng, means_by_class[fp_k], np.full(fp_k.size, KAPPA_FP))
    return Drawn(source=np.concatenate([hit, -1 - fp_k]).astype(np.int64),
                 scores=np.concatenate([scores, fp_scores]).reshape(-1, 3),
                 quality=np.concatenate([q, np.ones(fp_k.size)]))


def camera_quality(profile: DetectorProfile, *, height_px: F64, visible: F64) -> F64:
    qh = np.clip((height_px - profile.min_height_px)
                 / (profile.ref_height_px - profile.min_height_px), 0.0, 1.0)
    qv = np.clip((visible - profile.min_visible) / (profile.ref_visible - profile.min_visible),
                 0.0, 1.0)
    out: F64 = qh * qv
    return out


def lidar_quality(profile: DetectorProfile, *, classes: list[str], points: I64,
                  range_m: F64) -> F64:
    ref = np.array([profile.reference_points(c) for c in classes], dtype=np.float64)
    q = np.clip((points - profile.min_points) / (ref - profile.min_points), 0.0, 1.0)
    out: F64 = np.where(range_m <= profile.max_range_m, q, 0.0)
    return out


def noisy_boxes_2d(rng: np.random.Generator, profile: DetectorProfile, xyxy: F64,
                   quality: F64, *, width: int, height: int) -> F64:
    """Box noise on ``(N, 4)`` image boxes: centre σ = rel · size / √q, size σ = 5/3 of it."""
    if xyxy.shape[0] == 0:
        return xyxy
    wh = xyxy[:, 2:] - xyxy[:, :2]
    centre = (xyxy[:, 2:] + xyxy[:, :2]) / 2
    s = profile.box_sigma_rel / np.sqrt(np.maximum(quality, 0.2))[:, None]
    centre = centre + rng.normal(size=centre.shape) * s * wh
    wh = wh * np.exp(rng.normal(size=wh.shape) * s * 5 / 3)
    out = np.concatenate([centre - wh / 2, centre + wh / 2], axis=1)
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0.0, width)
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0.0, height)
    return out


def noisy_boxes_3d(rng: np.random.Generator, profile: DetectorProfile, centres: F64,
                   sizes: F64, yaw: F64, quality: F64) -> tuple[F64, F64, F64]:
    """Centre σ = (a + b · range) / √q per axis, size σ 4 % / √q, yaw σ 0.03 rad / √q."""
    q = np.sqrt(np.maximum(quality, 0.2))
    rng_m = np.linalg.norm(centres[:, :2], axis=1)
    sigma = (profile.lidar_sigma_m[0] + profile.lidar_sigma_m[1] * rng_m) / q
    c = centres + rng.normal(size=centres.shape) * sigma[:, None]
    s = sizes * np.exp(rng.normal(size=sizes.shape) * (0.04 / q)[:, None])
    y = yaw + rng.normal(size=yaw.shape) * 0.03 / q
    return c, s, y


def embeddings(rng: np.random.Generator, profile: DetectorProfile, *, appearance: F32,
               source: I64, visible: F64, occluder: I64, quality: F64) -> F32:
    """``(N, D)`` unit vectors: the actor's appearance (``source`` = actor index, -1 for a
    false positive), mixed with its occluder's by half the hidden share, plus noise of norm
    ``embedding_noise / √q``; false positives random."""
    dim = appearance.shape[1]
    real = source >= 0
    src = np.maximum(source, 0)
    base = appearance[src].astype(np.float64)
    occ = occluder[src]
    mixed = real & (occ >= 0)
    w = np.where(mixed, 0.5 * (1.0 - visible[src]), 0.0)[:, None]
    base = (1 - w) * base + w * appearance[np.maximum(occ, 0)]
    noise = rng.normal(size=(source.size, dim)) / np.sqrt(dim)
    scale = profile.embedding_noise / np.sqrt(np.maximum(quality, 0.2))
    v = np.where(real[:, None], base + noise * scale[:, None], noise)
    out: F32 = (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)
    return out
