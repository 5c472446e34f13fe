"""The network: the MLP in torch and in numpy, inference, saving and loading.

The network: the MLP (torch, and the same as plain numpy), a trained model's inference, saving
and loading. torch is imported inside the functions that need it.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from fusion.errors import FusionError, ModelError
from fusion.scan_nn.config import FORMAT, FORMAT_VERSION, NNConfig, feature_names
from fusion.scan_nn.features import BeamInputs, ScanReadings, make_features, scan_inputs

if TYPE_CHECKING:
    import torch

__all__ = ["NumpyMLP", "TrainedModel", "build_model", "training_recordings"]

F32 = npt.NDArray[np.float32]


def build_model(config: NNConfig, seed: int | None = None) -> torch.nn.Module:
    """The MLP: Linear+ReLU per hidden width, a linear output; He-uniform weights, zero biases."""
    import torch
    from torch import nn

    if seed is not None:
        torch.manual_seed(seed)
    layers: list[nn.Module] = []
    width = len(feature_names(config))
    for h in config.hidden:
        lin = nn.Linear(width, h)
        nn.init.kaiming_uniform_(lin.weight, nonlinearity="relu")
        nn.init.zeros_(lin.bias)
        layers += [lin, nn.ReLU()]
        width = h
    out = nn.Linear(width, 1)
    nn.init.kaiming_uniform_(out.weight, nonlinearity="linear")
    nn.init.zeros_(out.bias)
    if config.residual:
        nn.init.zeros_(out.weight)
    layers.append(out)
    return nn.Sequential(*layers)


@dataclass(slots=True, kw_only=True)
class NumpyMLP:
    """The same network as plain numpy matrices (fast for single scans, no torch needed)."""

    weights: list[F32]
    biases: list[F32]
    residual_index: int | None

    def __call__(self, x: F32) -> F32:
        h = x
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + b
            if i < last:
                np.maximum(h, 0.0, out=h)
        y = h[..., 0]
        if self.residual_index is not None:
            y = y + x[..., self.residual_index]
        return y.astype(np.float32)


@dataclass(slots=True, kw_only=True)
class TrainedModel:
    """A network with its config; ``history`` holds per-epoch ``train_loss`` and ``val_loss``."""

    config: NNConfig
    model: Any
    history: dict[str, list[float]] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    """Free-form provenance saved with the model (preset, recordings, seed); strings and numbers."""

    @property
    def features(self) -> tuple[str, ...]:
        return feature_names(self.config)

    def _residual_index(self) -> int | None:
        return self.features.index("lidar_range") if self.config.residual else None

    def predict(
        self, inputs: BeamInputs | None = None, /, **arrays: npt.ArrayLike | None
    ) -> F32:
        """Fused ranges in metres, same shape as the inputs (``(B,)`` or ``(S, B)``), batched;
        ``inputs`` or the same as keyword arrays (:meth:`BeamInputs.of`)."""
        import torch

        x = make_features(self.config, inputs if inputs is not None else BeamInputs.of(**arrays))
        self.model.eval()
        with torch.inference_mode():
            y = self.forward_normalised(torch.from_numpy(x.reshape(-1, x.shape[-1])))
        out: F32 = np.clip(y.numpy(), 0.0, 1.0) * np.float32(self.config.range_max_m)
        return out.reshape(x.shape[:-1]).astype(np.float32)

    def fuse(
        self,
        readings: ScanReadings | None = None,
        /,
        *,
        fov_mask: npt.ArrayLike | None = None,
        **arrays: npt.ArrayLike | None,
    ) -> F32:
        """Fused scans ``(..., B)`` from raw readings (``readings``, or the same as keyword
        arrays: :class:`ScanReadings`), evaluating only ``fov_mask`` beams.

        The network's inputs are derived from the readings (:func:`scan_inputs`). Beams outside
        ``fov_mask`` (``(B,)`` bool; ``None``: all) are not evaluated: there only the LiDAR sees,
        so its valid ranges pass through (``nan`` where it has no return).
        This is what makes the big network fast: the fusion FoV is about a quarter of the scan.
        """
        r = readings if readings is not None else ScanReadings.of(**arrays)
        lidar = np.asarray(r.lidar_m, dtype=np.float32)
        b = lidar.shape[-1]
        fov = np.ones(b, dtype=bool) if fov_mask is None else np.asarray(fov_mask, dtype=bool)
        if fov.shape != (b,):
            raise FusionError(f"fov_mask has shape {fov.shape}, expected ({b},)")
        out = np.where(
            (lidar > 0) & np.isfinite(lidar) & (lidar <= self.config.range_max_m), lidar, np.nan
        ).astype(np.float32)
        if fov.any():
            inputs = scan_inputs(self.config, replace(r, lidar_m=lidar))
            out[..., fov] = self.predict(inputs.select(fov))
        return out

    def forward_normalised(self, x: torch.Tensor) -> torch.Tensor:
        y: torch.Tensor = self.model(x)[:, 0]
        idx = self._residual_index()
        return y + x[:, idx] if idx is not None else y

    def to_numpy(self) -> NumpyMLP:
        import torch

        ws: list[F32] = []
        bs: list[F32] = []
        for m in self.model:
            if isinstance(m, torch.nn.Linear):
                ws.append(m.weight.detach().numpy().T.astype(np.float32).copy())
                bs.append(m.bias.detach().numpy().astype(np.float32).copy())
        return NumpyMLP(weights=ws, biases=bs, residual_index=self._residual_index())

    def save(self, path: str | Path) -> Path:
        """Weights, config, feature list, normalisation and format version in one file."""
        import torch

        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        blob = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "config": self.config.to_dict(),
            "features": list(self.features),
            "normalisation": {"range_max_m": self.config.range_max_m},
            "history": {k: list(v) for k, v in self.history.items()},
            "meta": dict(self.meta),
            "state_dict": self.model.state_dict(),
        }
        partial = out.with_name(out.name + ".partial")
        torch.save(blob, partial)
        partial.replace(out)
        return out

    @classmethod
    def load(cls, path: str | Path, *, inputs: tuple[str, ...] | None = None) -> TrainedModel:
        """Load a saved model; raises :class:`ModelError` when it does not fit (or ``inputs``)."""
        import torch

        src = Path(path)
        try:
            blob = torch.load(src, map_location="cpu", weights_only=True)
        except FileNotFoundError as err:
            raise ModelError(f"{src}: no such model file") from err
        except (pickle.UnpicklingError, RuntimeError, EOFError, OSError) as err:
            raise ModelError(f"{src}: not a fusion-replay scan-nn model ({err})") from err
        if not isinstance(blob, dict) or blob.get("format") != FORMAT:
            raise ModelError(f"{src}: not a {FORMAT} file")
        if blob.get("version") != FORMAT_VERSION:
            raise ModelError(
                f"{src}: format version {blob.get('version')}, this build reads {FORMAT_VERSION}"
            )
        config = NNConfig.from_dict(blob["config"])
        if tuple(blob.get("features", ())) != feature_names(config):
            raise ModelError(
                f"{src}: saved features {blob.get('features')} do not match "
                f"this build's {list(feature_names(config))}"
            )
        norm = blob.get("normalisation", {})
        if norm.get("range_max_m") != config.range_max_m:
            raise ModelError(f"{src}: normalisation {norm} does not match the config")
        if inputs is not None and tuple(inputs) != config.inputs:
            raise ModelError(
                f"{src}: the model takes inputs {list(config.inputs)}, expected {list(inputs)}"
            )
        model = build_model(config)
        try:
            model.load_state_dict(blob["state_dict"])
        except (RuntimeError, KeyError) as err:
            raise ModelError(f"{src}: weights do not fit the saved config ({err})") from err
        model.eval()
        history = {str(k): [float(x) for x in v] for k, v in blob.get("history", {}).items()}
        meta = blob.get("meta", {})
        return cls(
            config=config, model=model, history=history,
            meta=dict(meta) if isinstance(meta, dict) else {},
        )  # fmt: skip


def training_recordings(path: str | Path) -> dict[str, str | None] | None:
    """The recordings a saved model was trained on, from its manifest (``meta``): file name →
    sha256 (``None`` where the model predates input hashes: then only the name is known).
    ``None`` when ``path`` is not a scan-nn model file."""
    import torch

    src = Path(path)
    try:
        blob = torch.load(src, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError):
        return None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        return None
    meta = blob.get("meta", {})
    if not isinstance(meta, dict):
        return {}
    hashes = meta.get("recording_sha256", {})
    hashes = hashes if isinstance(hashes, dict) else {}
    names = [str(n) for n in meta.get("recordings", [])]
    return {n: (str(hashes[n]) if n in hashes else None) for n in names}
