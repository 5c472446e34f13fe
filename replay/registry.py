"""The module registry: names → module classes.

Built-in modules are listed here by import path (imported on first use, so naming a module never
pays for torch). Third-party packages register theirs through the entry-point group
``fusion_replay.modules`` (``name = "package.module:Class"``); entry points never override a
built-in name.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping
from functools import cache
from typing import Any

from replay.errors import ModuleConfigError, UnknownModuleError
from replay.module import Module
from replay.params import check_params

__all__ = ["BUILTIN", "ENTRY_POINT_GROUP", "create", "get", "names", "params_of"]

ENTRY_POINT_GROUP = "fusion_replay.modules"

BUILTIN: Mapping[str, str] = {
    "range_clip": "fusion.basic:RangeClipModule",
    "rate_monitor": "fusion.basic:RateMonitorModule",
    "sonar_filter": "fusion.sonar:SonarFilterModule",
    "depth_to_scan": "fusion.depth:DepthToScanModule",
    "rule_fusion": "fusion.rule:RuleFusionModule",
    "scan_nn": "fusion.scan_nn:ScanNNModule",
    "grid_mapper": "fusion.grid:GridMapperModule",
    "detections_2d": "fusion.detections:Detections2DModule",
    "detections_3d": "fusion.detections:Detections3DModule",
    "project_points": "fusion.projection:ProjectPointsModule",
    "depth_in_box": "fusion.low_level:DepthInBoxModule",
    "ground_removal": "fusion.clusters:GroundRemovalModule",
    "clusters": "fusion.clusters:ClustersModule",
    "box_match": "fusion.box_match:BoxMatchModule",
    "ds_fusion": "fusion.ds_fusion:DSFusionModule",
    "detector": "fusion.detector:DetectorModule",
    "sort": "fusion.trackers.modules:SortModule",
    "ocsort": "fusion.trackers.modules:OcSortModule",
    "bytetrack": "fusion.trackers.modules:ByteTrackModule",
    "deepsort": "fusion.trackers.modules:DeepSortModule",
    "ukf_deepsort": "fusion.trackers.modules:UkfDeepSortModule",
    "ab3dmot": "fusion.trackers.modules:Ab3dmotModule",
    "board_camera": "fusion.calibration.modules:BoardCameraModule",
    "board_stereo": "fusion.calibration.modules:BoardStereoModule",
    "board_cloud": "fusion.calibration.modules:BoardCloudModule",
    "board_radar": "fusion.calibration.modules:BoardRadarModule",
    "ekf_localization": "fusion.localization.modules:EkfLocalizationModule",
    "ukf_localization": "fusion.localization.modules:UkfLocalizationModule",
}


@cache
def _entry_points() -> dict[str, str]:
    from importlib.metadata import entry_points

    found: dict[str, str] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in BUILTIN:
            found[ep.name] = ep.value
    return found


def names() -> list[str]:
    """Every registered module name (built-in and from entry points)."""
    return sorted({*BUILTIN, *_entry_points()})


def get(name: str) -> type[Module]:
    """The module class registered as ``name``."""
    target = BUILTIN.get(name) or _entry_points().get(name)
    if target is None:
        raise UnknownModuleError(name, names())
    module_name, _, attr = target.partition(":")
    try:
        cls = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as err:
        raise UnknownModuleError(f"{name} ({target}: {err})", names()) from err
    if not isinstance(cls, type):
        raise UnknownModuleError(f"{name} ({target} is not a class)", names())
    return cls


def params_of(cls: type[Any]) -> type[Any] | None:
    """The module's ``Params`` dataclass, ``None`` for a module without parameters."""
    params: Any = getattr(cls, "Params", None)
    if isinstance(params, type) and dataclasses.is_dataclass(params):
        return params
    return None


def create(name: str, params: Mapping[str, Any] | None = None, *, instance: str = "") -> Module:
    """A new module of type ``name`` built from plain parameters (a TOML table).

    Unknown keys, wrong types and non-finite numbers are errors that name the key
    (:func:`replay.params.check_params`); lists become tuples where the field is a tuple.
    """
    cls: Any = get(name)
    label = instance or name
    given = dict(params or {})
    params_cls = params_of(cls)
    if params_cls is None:
        if given:
            raise ModuleConfigError(label, next(iter(given)), f"{name} takes no parameters")
        module: Module = cls()
        return module
    values = check_params(params_cls, given, label)
    try:
        built = params_cls(**values)
    except (TypeError, ValueError) as err:
        raise ModuleConfigError(label, "params", str(err)) from err
    created: Module = cls(built)
    return created
