"""Training the indoor networks: rows from recordings and the ``train scan-nn`` spec.

Training the indoor networks: rows from recordings (:func:`indoor_dataset`) and the ``train
scan-nn`` configuration (:class:`TrainSpec`).
"""

from __future__ import annotations

import tempfile
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from fusion.errors import FusionError
from fusion.indoor.frames import IndoorFrames, load_indoor
from fusion.indoor.strategies import network_mask, scan_readings
from fusion.scan_nn import (
    PRESETS,
    BeamDataset,
    NNConfig,
    TrainedModel,
    beam_dataset,
    cone_min_ranges,
    scan_inputs,
    train,
)
from replay.hashing import content_sha256
from replay.simulate.indoor import simulate_indoor

__all__ = [
    "TrainSpec",
    "indoor_dataset",
    "load_train_spec",
    "train_from_spec",
    "train_spec_from_dict",
]


def indoor_dataset(
    frames: Sequence[IndoorFrames], config: NNConfig, *, fov_only: bool = True
) -> BeamDataset:
    """Training rows of several recordings (scan indices made unique across them).

    Every input the network takes is computed as :meth:`TrainedModel.fuse` computes it
    (:func:`fusion.scan_nn.scan_inputs`: the derived ``cone_min``/``ratio`` inputs, neighbour
    context); the other inputs of the rows are ``None`` (derived) or ``nan`` (sensors)."""
    parts: list[BeamDataset] = []
    offset = 0
    for f in frames:
        inp = scan_inputs(config, scan_readings(f))
        cone_min = inp.cone_min_m
        if cone_min is None:  # kept for inspection whether or not the network takes it
            cam_in = f.camera_m if "camera" in config.inputs else None
            cone_min = cone_min_ranges(f.sonar_beams_m, f.lidar_m, cam_in)
        ds = beam_dataset(
            replace(inp, lidar_m=f.lidar_m, sonar_m=f.sonar_m, camera_m=f.camera_m,
                    angles_rad=f.angles_rad, cone_min_m=cone_min),
            truth_m=f.truth_m,
            mask=network_mask(f, config) if fov_only else None,
        )  # fmt: skip
        parts.append(replace(ds, scan_index=ds.scan_index + offset))
        offset += f.n_scans
    if not parts:
        raise FusionError("no recordings to build a training set from")
    return BeamDataset.concat(parts)


@dataclass(frozen=True, slots=True, kw_only=True)
class TrainSpec:
    """A ``train scan-nn`` configuration (TOML ``[train]``, ``recordings``, ``[[simulate]]``).

    Each ``[[simulate]]`` table (``layout``, ``duration_s``, ``seed``, ``count``) is a run of the
    simulator generated into a temporary folder; ``count = N`` stands for N runs with the seeds
    ``seed … seed + N - 1`` (with ``layout = "random"`` each seed is another room). The ``test``
    layout is refused: it is held out for evaluation. The validation split is the last
    ``val_fraction`` of the scans, in the order recordings first, then the simulated runs."""

    preset: str
    overrides: Mapping[str, Any]
    recordings: tuple[Path, ...]
    simulate: tuple[Mapping[str, Any], ...]
    out: Path
    threads: int = 2
    source: str = "<dict>"

    def config(self) -> NNConfig:
        base = PRESETS.get(self.preset)
        if base is None:
            raise FusionError(
                f"{self.source}: train.preset: unknown preset {self.preset!r} "
                f"(known: {', '.join(PRESETS)})"
            )
        return NNConfig.from_dict({**base.to_dict(), **dict(self.overrides)})


def train_spec_from_dict(
    doc: Mapping[str, Any], *, source: str = "<dict>", base_dir: Path | None = None
) -> TrainSpec:
    """Validate a training document; relative paths are relative to ``base_dir``."""
    base = base_dir if base_dir is not None else Path.cwd()
    known = {"train", "recordings", "simulate"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise FusionError(f"{source}: unknown top-level keys {unknown} (known: {sorted(known)})")
    train_doc = doc.get("train")
    if not isinstance(train_doc, Mapping):
        raise FusionError(f"{source}: a [train] table is required")
    keys = {"preset", "out", "seed", "threads", "overrides"}
    bad = sorted(set(train_doc) - keys)
    if bad:
        raise FusionError(f"{source}: train: unknown keys {bad} (known: {sorted(keys)})")
    overrides = dict(train_doc.get("overrides", {}))
    if "seed" in train_doc:
        overrides["seed"] = int(train_doc["seed"])
    recs = doc.get("recordings", [])
    sims = doc.get("simulate", [])
    if not isinstance(recs, list) or not isinstance(sims, list):
        raise FusionError(f"{source}: recordings and simulate must be arrays")
    if not recs and not sims:
        raise FusionError(f"{source}: recordings: give at least one recording or [[simulate]]")
    paths = tuple((base / str(r)).resolve() for r in recs)
    for p in paths:
        if not p.exists():
            raise FusionError(f"{source}: recordings: {p} does not exist")
    expanded: list[dict[str, Any]] = []
    for sim in sims:
        extra = sorted(set(sim) - {"layout", "duration_s", "seed", "count"})
        if extra:
            raise FusionError(f"{source}: simulate: unknown keys {extra}")
        if str(sim.get("layout", "train")) == "test":
            raise FusionError(f"{source}: simulate: the test layout is held out of training")
        count = int(sim.get("count", 1))
        if count < 1:
            raise FusionError(f"{source}: simulate: count must be >= 1, got {count}")
        first = int(sim.get("seed", 0))
        for k in range(count):
            run = {key: v for key, v in sim.items() if key != "count"}
            run["seed"] = first + k
            expanded.append(run)
    if "out" not in train_doc:
        raise FusionError(f"{source}: train.out: the model path is required")
    spec = TrainSpec(
        preset=str(train_doc.get("preset", "lidar-sonar")),
        overrides=overrides,
        recordings=paths,
        simulate=tuple(expanded),
        out=(base / str(train_doc["out"])).resolve(),
        threads=int(train_doc.get("threads", 2)),
        source=source,
    )
    spec.config()
    return spec


def load_train_spec(path: str | Path) -> TrainSpec:
    """Read a training TOML file."""
    src = Path(path)
    try:
        doc = tomllib.loads(src.read_text(encoding="utf-8"))
    except OSError as err:
        raise FusionError(f"{src}: {err}") from err
    except tomllib.TOMLDecodeError as err:
        raise FusionError(f"{src}: invalid TOML ({err})") from err
    return train_spec_from_dict(doc, source=str(src), base_dir=src.parent)


def train_from_spec(spec: TrainSpec, *, progress: bool = False) -> TrainedModel:
    """Load (or simulate) the recordings, train, save to ``spec.out`` (atomically)."""
    config = spec.config()
    frames = [load_indoor(p, keep_points=False) for p in spec.recordings]
    with tempfile.TemporaryDirectory(prefix="fusion-replay-train-") as tmp:
        for k, sim in enumerate(spec.simulate):
            out = Path(tmp) / f"sim{k}.mcap"
            simulate_indoor(
                layout=str(sim.get("layout", "train")),
                duration_s=float(sim.get("duration_s", 60.0)),
                seed=int(sim.get("seed", 0)),
                out=out,
            )
            frames.append(load_indoor(out, keep_points=False))
    for f in frames:
        if np.isnan(f.truth_m).all():
            raise FusionError(f"{f.source}: no /ground_truth/scan to train on")
    model = train(indoor_dataset(frames, config), config, progress=progress, threads=spec.threads)
    model.meta = {
        "preset": spec.preset,
        "recordings": [Path(p).name for p in spec.recordings],
        # what an experiment checks before it scores a recording as test (roles)
        "recording_sha256": {Path(p).name: content_sha256(Path(p)) for p in spec.recordings},
        "simulate": [
            f"{s.get('layout', 'train')}:{s.get('duration_s', 60.0)}s:seed{s.get('seed', 0)}"
            for s in spec.simulate
        ],
        "seed": config.seed,
    }
    model.save(spec.out)
    return model
