"""Per-beam neural scan fusion: the study's feed-forward networks, trained and run as a module.

Per-beam neural scan fusion (the study's feed-forward networks): inputs and features, the
network, training, saving, inference, and the ``scan_nn`` pipeline module.

The parts: :mod:`~fusion.scan_nn.config` (:class:`NNConfig`, the presets),
:mod:`~fusion.scan_nn.features` (the per-beam inputs — :class:`BeamInputs`, derived from raw
:class:`ScanReadings` — and their features; the inputs are documented there),
:mod:`~fusion.scan_nn.network` (the MLP, :class:`TrainedModel`), :mod:`~fusion.scan_nn.training`
(:func:`train`) and :mod:`~fusion.scan_nn.module` (:class:`ScanNNModule`).

torch is imported inside the functions that need it, so importing this package is cheap.
"""

from __future__ import annotations

from fusion.scan_nn.config import (
    CONTEXT_SENSORS,
    DERIVED,
    FORMAT,
    FORMAT_VERSION,
    PRESETS,
    SENSORS,
    NNConfig,
    context_sensors,
    feature_names,
)
from fusion.scan_nn.features import (
    BeamDataset,
    BeamInputs,
    ScanReadings,
    beam_dataset,
    cone_min_ranges,
    make_features,
    neighbour_ranges,
    ratio_ranges,
    scan_inputs,
    target_from_truth,
)
from fusion.scan_nn.module import ScanNNModule, ScanNNParams
from fusion.scan_nn.network import NumpyMLP, TrainedModel, build_model, training_recordings
from fusion.scan_nn.training import train

__all__ = [
    "CONTEXT_SENSORS",
    "DERIVED",
    "FORMAT",
    "FORMAT_VERSION",
    "PRESETS",
    "SENSORS",
    "BeamDataset",
    "BeamInputs",
    "NNConfig",
    "NumpyMLP",
    "ScanNNModule",
    "ScanNNParams",
    "ScanReadings",
    "TrainedModel",
    "beam_dataset",
    "build_model",
    "cone_min_ranges",
    "context_sensors",
    "feature_names",
    "make_features",
    "neighbour_ranges",
    "ratio_ranges",
    "scan_inputs",
    "target_from_truth",
    "train",
    "training_recordings",
]
