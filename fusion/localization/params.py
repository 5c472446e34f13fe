"""robot_localization parameter files → :class:`LocalizationConfig`.

Three layouts are read: ROS1 flat keys, ROS1 keys under a node name, and ROS2
``node: {ros__parameters: {...}}``. A file may hold several nodes (the reference's test files
hold the filter and its pose checker): the node with filter keys is used, the others are named
as ignored. Keys robot_localization knows but this replay does not reproduce are reported as
ignored; keys it does not know, vectors of the wrong length, non-finite covariances and values of
the wrong type are errors naming the file and the key.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fusion.errors import FusionError

__all__ = [
    "DEFAULT_PROCESS_NOISE",
    "LocalizationConfig",
    "LocalizationParamsError",
    "ParamsFile",
    "SensorConfig",
    "config_from_mapping",
    "read_params_file",
]


class LocalizationParamsError(FusionError):
    """A robot_localization parameter file that cannot be used."""


_DIAG_Q = (0.05, 0.05, 0.06, 0.03, 0.03, 0.06, 0.025, 0.025, 0.04, 0.01, 0.01, 0.02, 0.01,
           0.01, 0.015)
DEFAULT_PROCESS_NOISE: tuple[float, ...] = tuple(
    _DIAG_Q[i] if i == j else 0.0 for i in range(15) for j in range(15)
)
DEFAULT_INITIAL_COVARIANCE: tuple[float, ...] = tuple(
    1e-9 if i == j else 0.0 for i in range(15) for j in range(15)
)

SENSOR_KINDS = ("odom", "pose", "twist", "imu")


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorConfig:
    """One input (``odom0``, ``imu1``, ...): its topic, 15-boolean mask and options."""

    kind: str
    name: str
    topic: str
    config: tuple[bool, ...]
    differential: bool = False
    relative: bool = False
    queue_size: int = 1
    pose_rejection_threshold: float = math.inf
    twist_rejection_threshold: float = math.inf
    linear_acceleration_rejection_threshold: float = math.inf
    remove_gravitational_acceleration: bool = False
    pose_use_child_frame: bool = False


@dataclass(frozen=True, slots=True, kw_only=True)
class LocalizationConfig:
    """The filter's settings, robot_localization's names and defaults."""

    filter_type: str = "ekf"
    frequency_hz: float = 30.0
    sensor_timeout_s: float | None = None
    two_d_mode: bool = False
    map_frame: str = "map"
    odom_frame: str = "odom"
    base_link_frame: str = "base_link"
    base_link_frame_output: str = ""
    world_frame: str = ""
    publish_tf: bool = True
    predict_to_current_time: bool = False
    gravitational_acceleration: float = 9.80665
    dynamic_process_noise_covariance: bool = False
    process_noise_covariance: tuple[float, ...] = DEFAULT_PROCESS_NOISE
    initial_estimate_covariance: tuple[float, ...] = DEFAULT_INITIAL_COVARIANCE
    alpha: float = 0.001
    kappa: float = 0.0
    beta: float = 2.0
    sensors: tuple[SensorConfig, ...] = ()

    @property
    def timeout_s(self) -> float:
        if self.sensor_timeout_s is not None:
            return self.sensor_timeout_s
        return 1.0 / self.frequency_hz

    @property
    def world(self) -> str:
        return self.world_frame or self.odom_frame

    @property
    def child_frame(self) -> str:
        return self.base_link_frame_output or self.base_link_frame


@dataclass(frozen=True, slots=True, kw_only=True)
class ParamsFile:
    """A parameter file read: the config, the node used, and what was ignored (and why)."""

    config: LocalizationConfig
    node: str
    ignored_keys: tuple[str, ...] = ()
    ignored_nodes: tuple[str, ...] = ()
    notes: tuple[str, ...] = field(default=())


_GLOBAL_KEYS: dict[str, str] = {
    "filter_type": "str", "frequency": "float", "sensor_timeout": "float",
    "two_d_mode": "bool", "map_frame": "str", "odom_frame": "str", "base_link_frame": "str",
    "base_link_frame_output": "str", "world_frame": "str", "publish_tf": "bool",
    "predict_to_current_time": "bool", "gravitational_acceleration": "float",
    "dynamic_process_noise_covariance": "bool", "process_noise_covariance": "matrix",
    "initial_estimate_covariance": "matrix", "alpha": "float", "kappa": "float", "beta": "float",
}
# Known to robot_localization, accepted, not reproduced by an offline replay.
_IGNORED_KEYS = frozenset({
    "use_sim_time", "clear_params", "print_diagnostics", "debug", "debug_out_file",
    "transform_time_offset", "transform_timeout", "smooth_lagged_data", "history_length",
    "use_control", "stamped_control", "control_timeout", "control_config",
    "acceleration_limits", "acceleration_gains", "deceleration_limits", "deceleration_gains",
    "disabled_at_startup", "reset_on_time_jump", "publish_acceleration",
    "permit_corrected_publication", "initial_state", "invert_tf", "tf_prefix",
    "diagnostic_updater", "qos_overrides",
})
_SENSOR_OPTIONS: dict[str, tuple[tuple[str, ...], str]] = {
    # option: (kinds it applies to, type)
    "config": (SENSOR_KINDS, "mask"),
    "differential": (("odom", "pose", "imu"), "bool"),
    "relative": (("odom", "pose", "imu"), "bool"),
    "queue_size": (SENSOR_KINDS, "int"),
    "pose_rejection_threshold": (("odom", "imu"), "float"),
    "twist_rejection_threshold": (("odom", "imu"), "float"),
    "linear_acceleration_rejection_threshold": (("imu",), "float"),
    "rejection_threshold": (("pose", "twist"), "float"),
    "remove_gravitational_acceleration": (("imu",), "bool"),
    "pose_use_child_frame": (("odom",), "bool"),
    "nodelay": (SENSOR_KINDS, "ignored"),
}
_SENSOR_KEY = re.compile(r"^(odom|pose|twist|imu)(\d+)(?:_(.+))?$")
_FILTER_HINTS = frozenset({"frequency", "process_noise_covariance", "two_d_mode", "world_frame",
                           "base_link_frame", "initial_estimate_covariance"})


def _is_filter_node(params: Mapping[str, Any]) -> bool:
    return any(k in _FILTER_HINTS or _SENSOR_KEY.match(str(k)) for k in params)


def _number(value: Any) -> float | None:
    """A number, also as YAML 1.1 leaves ``1e-9`` (a string; ROS's YAML reads it as a float)."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return None
    return None


def _typed(source: str, key: str, value: Any, kind: str) -> Any:
    where = f"{source}: {key}"
    if kind == "bool":
        if isinstance(value, bool):
            return value
        raise LocalizationParamsError(f"{where} must be true or false, got {value!r}")
    if kind == "str":
        if isinstance(value, str):
            return value
        raise LocalizationParamsError(f"{where} must be a string, got {value!r}")
    if kind == "int":
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise LocalizationParamsError(f"{where} must be an integer, got {value!r}")
    if kind == "float":
        f = _number(value)
        if f is not None:
            if math.isnan(f):
                raise LocalizationParamsError(f"{where} is NaN")
            return f
        raise LocalizationParamsError(f"{where} must be a number, got {value!r}")
    if kind == "mask":
        if not isinstance(value, list):
            raise LocalizationParamsError(f"{where} must be a list of 15 booleans, got {value!r}")
        if len(value) != 15:
            raise LocalizationParamsError(
                f"{where} has {len(value)} entries, expected 15 (x y z roll pitch yaw, their "
                "velocities, ax ay az)"
            )
        out = []
        for i, v in enumerate(value):
            if not isinstance(v, bool):
                raise LocalizationParamsError(f"{where}[{i}] must be true or false, got {v!r}")
            out.append(v)
        return tuple(out)
    if kind == "matrix":
        if not isinstance(value, list):
            raise LocalizationParamsError(f"{where} must be a list of 225 numbers (15×15)")
        if len(value) != 225:
            raise LocalizationParamsError(
                f"{where} has {len(value)} entries, expected 225 (a 15×15 matrix, row by row)"
            )
        nums = []
        for i, v in enumerate(value):
            f = _number(v)
            if f is None:
                raise LocalizationParamsError(f"{where}[{i}] must be a number, got {v!r}")
            if not math.isfinite(f):
                raise LocalizationParamsError(
                    f"{where}[{i}] (row {i // 15}, column {i % 15}) is {v!r}: a covariance must "
                    "be finite"
                )
            nums.append(f)
        for i in range(15):
            if nums[i * 15 + i] < 0.0:
                raise LocalizationParamsError(
                    f"{where}: diagonal entry {i} is negative ({nums[i * 15 + i]})"
                )
        return tuple(nums)
    raise AssertionError(kind)  # pragma: no cover - the tables above name every kind


def config_from_mapping(
    params: Mapping[str, Any], *, source: str
) -> tuple[LocalizationConfig, tuple[str, ...]]:
    """A :class:`LocalizationConfig` from one node's parameters; returns the ignored keys too."""
    values: dict[str, Any] = {}
    ignored: list[str] = []
    sensors: dict[str, dict[str, Any]] = {}
    for raw_key, value in params.items():
        key = str(raw_key)
        match = _SENSOR_KEY.match(key)
        if match:
            kind, num, option = match.group(1), match.group(2), match.group(3)
            name = f"{kind}{num}"
            entry = sensors.setdefault(name, {"kind": kind, "name": name})
            if option is None:
                entry["topic"] = _typed(source, key, value, "str")
                continue
            spec = _SENSOR_OPTIONS.get(option)
            if spec is None or kind not in spec[0]:
                raise LocalizationParamsError(
                    f"{source}: unknown key {key!r} (a {kind} input takes "
                    + ", ".join(f"{name}_{o}" for o, s in _SENSOR_OPTIONS.items() if kind in s[0])
                    + ")"
                )
            if spec[1] == "ignored":
                ignored.append(key)
                continue
            typed = _typed(source, key, value, spec[1])
            if option == "rejection_threshold":
                option = "pose_rejection_threshold" if kind == "pose" else (
                    "twist_rejection_threshold")
            entry[option] = typed
            continue
        if key in _GLOBAL_KEYS:
            values[key] = _typed(source, key, value, _GLOBAL_KEYS[key])
        elif key in _IGNORED_KEYS:
            ignored.append(key)
        else:
            raise LocalizationParamsError(
                f"{source}: unknown key {key!r} (not a robot_localization filter parameter)"
            )
    built: list[SensorConfig] = []
    for name in sorted(sensors, key=lambda n: (SENSOR_KINDS.index(sensors[n]["kind"]),
                                                int(n.lstrip("odmpsetwiu")))):
        entry = sensors[name]
        if "topic" not in entry:
            raise LocalizationParamsError(
                f"{source}: {name}_... options given but no {name} (the topic) is set"
            )
        if "config" not in entry:
            raise LocalizationParamsError(
                f"{source}: {name} ({entry['topic']}) has no {name}_config (15 booleans)"
            )
        if entry.get("differential") and entry.get("relative"):
            entry["relative"] = False  # the reference: differential wins
        built.append(SensorConfig(**entry))
    filter_type = values.pop("filter_type", "ekf")
    if filter_type not in ("ekf", "ukf"):
        raise LocalizationParamsError(f"{source}: filter_type must be 'ekf' or 'ukf', got "
                                      f"{filter_type!r}")
    frequency = values.pop("frequency", 30.0)
    if frequency <= 0.0:
        raise LocalizationParamsError(f"{source}: frequency must be positive, got {frequency}")
    timeout = values.pop("sensor_timeout", None)
    config = LocalizationConfig(
        filter_type=filter_type,
        frequency_hz=frequency,
        sensor_timeout_s=timeout,
        sensors=tuple(built),
        **values,
    )
    frames = {"map_frame": config.map_frame, "odom_frame": config.odom_frame,
              "base_link_frame": config.base_link_frame}
    if len(set(frames.values())) != 3:
        raise LocalizationParamsError(
            f"{source}: map_frame, odom_frame and base_link_frame must differ, got {frames}"
        )
    if config.world not in (config.map_frame, config.odom_frame):
        raise LocalizationParamsError(
            f"{source}: world_frame must be map_frame or odom_frame, got {config.world!r}"
        )
    if not built:
        raise LocalizationParamsError(
            f"{source}: no inputs (odom0, imu0, pose0 or twist0) are configured"
        )
    return config, tuple(ignored)


def read_params_file(path: Path, *, node: str | None = None) -> ParamsFile:
    """Read a robot_localization YAML parameter file (any of the three layouts)."""
    import yaml

    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise LocalizationParamsError(f"{path}: cannot read ({err.strerror or err})") from err
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or "not valid YAML"
        raise LocalizationParamsError(f"{path}:{line} {problem}") from err
    if not isinstance(doc, dict) or not doc:
        raise LocalizationParamsError(f"{path}: expected a mapping of parameters or nodes")
    nodes: dict[str, Mapping[str, Any]] = {}
    if _is_filter_node(doc) and node is None:
        nodes[""] = doc
    else:
        for name, body in doc.items():
            if isinstance(body, dict):
                inner = body.get("ros__parameters", body)
                if isinstance(inner, dict):
                    nodes[str(name).lstrip("/")] = inner
    if node is not None:
        if node not in nodes:
            raise LocalizationParamsError(
                f"{path}: no node {node!r} (nodes: {', '.join(sorted(nodes)) or 'none'})"
            )
        chosen = node
    else:
        candidates = [n for n, p in nodes.items() if _is_filter_node(p)]
        if not candidates:
            raise LocalizationParamsError(
                f"{path}: no filter parameters found (no odom0/imu0/pose0/twist0, frequency or "
                "process_noise_covariance at the top level or under a node)"
            )
        if len(candidates) > 1:
            raise LocalizationParamsError(
                f"{path}: several filter nodes ({', '.join(candidates)}); choose one with --node"
            )
        chosen = candidates[0]
    label = f"{path}" + (f" [{chosen}]" if chosen else "")
    config, ignored = config_from_mapping(nodes[chosen], source=label)
    others = tuple(n for n in nodes if n != chosen)
    return ParamsFile(config=config, node=chosen, ignored_keys=ignored, ignored_nodes=others)
