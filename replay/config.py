"""Pipelines described in TOML: recordings, streams and clocks, sync policy, TF, modules, outputs.

Example (paths are relative to the file)::

    [pipeline]
    name = "scan-clip"
    recordings = ["../recordings/indoor_test.mcap"]
    driver = "scan"                 # the stream whose ticks make frames

    [sync]
    policy = "nearest"              # exact | nearest | latest | approximate
    max_diff_ms = 50                # nearest; approximate: max_interval_ms; latest: max_age_ms
    window_ms = 1000

    [streams.scan]
    topic = "/scan"
    clock = "header"                # header | log
    offset_ms = 0                   # latency correction added to the chosen clock

    [inputs.dets]                   # a stream whose messages become boxes or tracks through a
    topic = "/detections"           # field mapping (replay.field_map; docs/field_runs.md); a
    boxes = "objects_vector"        # type with a shipped mapping needs only the topic
    x = "roi.x_offset"
    y = "roi.y_offset"
    w = "roi.width"
    h = "roi.height"
    label = "object.object_name"

    [streams.sonar]
    topic = "/sonar/left"
    every = true                    # hand modules every message since the previous frame
                                    # (a tuple, possibly empty), not one synchronised message

    [tf]
    topics = ["/tf", "/tf_static"]
    lookahead_ms = 1000             # dynamic TF is read this far past each frame
    [[tf.static]]
    parent = "base_link"
    child = "laser"
    translation_m = [0.1, 0.0, 0.2]
    rotation_xyzw = [0, 0, 0, 1]    # or rpy_rad = [0, 0, 1.57]
    calibration = "calib/"          # a `calibrate solve` folder: its transforms replace the
                                    # recording's for the frames it calibrates

    [[modules]]
    name = "clip"                   # instance name: products are "clip.<output>"
    type = "range_clip"             # registry name (fusion-replay modules lists them)
    inputs = { scan = "scan" }      # logical input -> stream name or "<module>.<output>"
    params = { max_range_m = 3.0 }

    [ground_truth]
    scan = "/ground_truth/scan"     # names for metrics: topic in the recordings

    [outputs]
    rrd = "out/run.rrd"             # optional, relative to the file
    dir = "out/run"
    log_raw = true                  # log every raw message of the bound topics

Every error names the file and the key at fault and, where there is a choice, the allowed values.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from replay.errors import ConfigError
from replay.params import describe, non_finite_key
from replay.sync import ApproximateTime, Exact, LatestBefore, Nearest, StreamSpec
from replay.tf import StaticTransform

__all__ = [
    "ModuleConfig",
    "OutputsConfig",
    "PipelineConfig",
    "load_pipeline",
    "pipeline_from_dict",
]

Policy = Exact | Nearest | LatestBefore | ApproximateTime
POLICIES = ("exact", "nearest", "latest", "approximate")
MS = 1_000_000


@dataclass(frozen=True, slots=True, kw_only=True)
class ModuleConfig:
    """One module instance of a pipeline."""

    name: str
    type: str
    inputs: Mapping[str, str]
    params: Mapping[str, Any]


@dataclass(frozen=True, slots=True, kw_only=True)
class OutputsConfig:
    rrd: Path | None = None
    dir: Path | None = None
    log_raw: bool = True


@dataclass(frozen=True, slots=True, kw_only=True)
class PipelineConfig:
    """A validated pipeline (paths resolved against the file's folder)."""

    source: str
    name: str
    recordings: tuple[Path, ...]
    streams: tuple[StreamSpec, ...]
    """Synchronised streams (one message per frame, chosen by the sync policy)."""
    every_streams: tuple[StreamSpec, ...]
    """Streams whose every message since the previous frame is handed to the modules."""
    driver: str
    policy: Policy
    window_ns: int
    tf_topics: tuple[str, ...]
    tf_lookahead_ns: int
    static_transforms: tuple[StaticTransform, ...]
    modules: tuple[ModuleConfig, ...]
    ground_truth: Mapping[str, str] = field(default_factory=dict)
    outputs: OutputsConfig = field(default_factory=OutputsConfig)
    calibration_transforms: tuple[StaticTransform, ...] = ()
    """From ``[tf] calibration``: fed after the recording's static TF, so they win."""
    field_maps: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """Stream name → its field mapping table (``[inputs.NAME]`` or ``streams.NAME.map``);
    resolved against the recording's message type by the runner (:mod:`replay.field_map`)."""
    msg_paths: tuple[Path, ...] = ()
    """``[pipeline] msg_path``: folders of .msg/.idl definitions for types a recording lacks."""

    def stream(self, name: str) -> StreamSpec:
        for spec in (*self.streams, *self.every_streams):
            if spec.name == name:
                return spec
        raise ConfigError(self.source, "streams", f"no stream named {name!r}")


class _Table:
    """A TOML table with the path of keys that led to it, for error messages."""

    def __init__(self, source: str, path: str, doc: Any) -> None:
        if not isinstance(doc, dict):
            raise ConfigError(source, path or "<top>", f"must be a table, not {_kind(doc)}")
        self.source, self.path, self.doc = source, path, doc
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def get(self, name: str, kind: type | tuple[type, ...], default: Any = ...) -> Any:
        self.used.add(name)
        if name not in self.doc:
            if default is ...:
                raise ConfigError(self.source, self.key(name), "is required")
            return default
        value = self.doc[name]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
            names = " or ".join(k.__name__ for k in kinds)
            raise ConfigError(self.source, self.key(name), f"must be {names}, not {_kind(value)}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(self.source, self.key(name), f"must be a finite number, not {value}")
        return value

    def strings(self, name: str, default: Any = ...) -> list[str]:
        """An array of strings (each element checked)."""
        value = self.get(name, list, default)
        for i, item in enumerate(value):
            if not isinstance(item, str):
                raise ConfigError(self.source, f"{self.key(name)}[{i}]",
                                  f"must be a string, not {_kind(item)}")
        return list(value)

    def table(self, name: str, *, required: bool = False) -> _Table:
        value = self.get(name, dict, ... if required else {})
        return _Table(self.source, self.key(name), value)

    def finish(self, allowed: tuple[str, ...] | None = None) -> None:
        allowed = allowed if allowed is not None else tuple(sorted(self.used))
        for name in self.doc:
            if name not in allowed:
                raise ConfigError(
                    self.source, self.key(name),
                    f"unknown key (allowed: {', '.join(sorted(allowed))})",
                )


def _kind(value: Any) -> str:
    return describe(value)


def _ms(table: _Table, name: str, default: float | None) -> int | None:
    value = table.get(name, (int, float), default)
    if value is None:
        return None
    if not math.isfinite(value) or value < 0:
        raise ConfigError(table.source, table.key(name), "must be a finite number ≥ 0")
    return round(float(value) * MS)


def _policy(sync: _Table) -> tuple[Policy, int]:
    name = sync.get("policy", str, "nearest")
    window_ns = _ms(sync, "window_ms", 1000.0)
    if window_ns is None or window_ns <= 0:
        raise ConfigError(sync.source, sync.key("window_ms"), "must be > 0")
    policy: Policy
    if name == "exact":
        policy = Exact()
    elif name == "nearest":
        policy = Nearest(max_diff_ns=_ms(sync, "max_diff_ms", 50.0) or 0)
    elif name == "latest":
        policy = LatestBefore(max_age_ns=_ms(sync, "max_age_ms", None))
    elif name == "approximate":
        policy = ApproximateTime(
            max_interval_ns=_ms(sync, "max_interval_ms", None),
            queue_size=sync.get("queue_size", int, 10),
        )
    else:
        raise ConfigError(sync.source, sync.key("policy"),
                          f"unknown policy {name!r} (allowed: {', '.join(POLICIES)})")
    sync.finish()
    return policy, window_ns


def _vector(table: _Table, name: str, n: int, default: Any = ...) -> tuple[float, ...] | None:
    value = table.get(name, list, default)
    if value is None:
        return None
    if len(value) != n or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        for v in value
    ):
        raise ConfigError(table.source, table.key(name),
                          f"must be an array of {n} finite numbers")
    return tuple(float(v) for v in value)


def _quat_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def _static(source: str, key: str, doc: Any) -> StaticTransform:
    t = _Table(source, key, doc)
    parent = t.get("parent", str)
    child = t.get("child", str)
    translation = _vector(t, "translation_m", 3, [0.0, 0.0, 0.0])
    rotation = _vector(t, "rotation_xyzw", 4, None)
    rpy = _vector(t, "rpy_rad", 3, None)
    if rotation is not None and rpy is not None:
        raise ConfigError(source, t.key("rpy_rad"), "give rotation_xyzw or rpy_rad, not both")
    quat = rotation if rotation is not None else _quat_from_rpy(*(rpy or (0.0, 0.0, 0.0)))
    t.finish()
    tx, ty, tz = translation or (0.0, 0.0, 0.0)
    qx, qy, qz, qw = quat
    return StaticTransform(
        parent=parent, child=child, translation_m=(tx, ty, tz), rotation_xyzw=(qx, qy, qz, qw)
    )


def _module_class(source: str, key: str, mtype: str) -> type[Any]:
    from replay import registry
    from replay.errors import UnknownModuleError

    try:
        return registry.get(mtype)
    except UnknownModuleError as err:
        raise ConfigError(source, key, str(err)) from None


def _check_inputs(
    source: str, key: str, cls: type[Any], inputs: Mapping[str, Any], stream_names: list[str],
    earlier: Mapping[str, type[Any]],
) -> None:
    """Every input the module needs is bound, every bound name is one of its inputs, and each
    binding names a stream or an output of an earlier module."""
    declared = tuple(getattr(cls, "inputs", ()))
    optional = set(getattr(cls, "optional_inputs", ()))
    for logical, bound in inputs.items():
        where = f"{key}.{logical}"
        if logical not in declared:
            raise ConfigError(source, where, f"module type {cls.name!r} has no input "
                                             f"{logical!r} (inputs: {', '.join(declared)})")
        if not isinstance(bound, str):
            raise ConfigError(source, where, f"must be a string, not {_kind(bound)}")
        target, dot, output = bound.partition(".")
        if dot and target in earlier:
            outputs = tuple(getattr(earlier[target], "outputs", ()))
            if output not in outputs:
                raise ConfigError(source, where, f"module {target!r} has no output {output!r} "
                                                 f"(outputs: {', '.join(outputs)})")
            continue
        if bound not in stream_names:
            raise ConfigError(
                source, where,
                f"{bound!r} is neither a stream ({', '.join(stream_names)}) nor an output "
                "of an earlier module (<module>.<output>)",
            )
    unbound = [name for name in declared if name not in inputs and name not in optional]
    if unbound:
        raise ConfigError(source, key, f"input {unbound[0]!r} of module type {cls.name!r} is "
                                       "bound to nothing (bind it to a stream or to "
                                       "<module>.<output>)")


def _check_params(
    source: str, key: str, cls: type[Any], params: Mapping[str, Any], label: str
) -> None:
    from replay.errors import ModuleConfigError
    from replay.params import check_params
    from replay.registry import params_of

    params_cls = params_of(cls)
    if params_cls is None:
        if params:
            raise ConfigError(source, f"{key}.{next(iter(params))}",
                              f"module type {cls.name!r} takes no parameters")
        return
    try:
        check_params(params_cls, params, label)
    except ModuleConfigError as err:
        raise ConfigError(source, f"{key}.{err.key}", err.reason) from None


def pipeline_from_dict(
    doc: Mapping[str, Any], *, source: str = "<dict>", base_dir: Path | None = None
) -> PipelineConfig:
    """A validated pipeline from a parsed TOML document."""
    base = base_dir or Path.cwd()
    bad = non_finite_key(doc)
    if bad is not None:
        raise ConfigError(source, bad, "must be a finite number")
    top = _Table(source, "", dict(doc))
    pipe = top.table("pipeline", required=True)
    name = pipe.get("name", str, Path(source).stem)
    recs = pipe.get("recordings", list)
    if not recs or not all(isinstance(r, str) and r and "\x00" not in r for r in recs):
        raise ConfigError(source, pipe.key("recordings"), "must be a non-empty array of paths")
    recordings = tuple((base / r).resolve() if not Path(r).is_absolute() else Path(r)
                       for r in recs)
    driver = pipe.get("driver", str)
    msg_path = pipe.get("msg_path", (str, list), [])
    msg_items = [msg_path] if isinstance(msg_path, str) else msg_path
    if not all(isinstance(m, str) and m for m in msg_items):
        raise ConfigError(source, pipe.key("msg_path"), "must be a folder or an array of folders")
    msg_paths = tuple((base / m).resolve() for m in msg_items)
    pipe.finish()

    policy, window_ns = _policy(top.table("sync"))

    streams_doc = dict(top.get("streams", dict, {}))
    field_maps: dict[str, Mapping[str, Any]] = {}
    for iname, item in top.table("inputs").doc.items():
        it = _Table(source, f"inputs.{iname}", item)
        if iname in streams_doc:
            raise ConfigError(source, it.path, f"{iname!r} is already a stream name")
        streams_doc[iname] = {"topic": it.get("topic", str), "map": {
            k: v for k, v in item.items() if k not in ("topic", "clock", "offset_ms")},
            **{k: item[k] for k in ("clock", "offset_ms") if k in item}}
    if not streams_doc:
        raise ConfigError(source, "streams", "is required")
    streams_table = _Table(source, "streams", streams_doc)
    streams: list[StreamSpec] = []
    every_streams: list[StreamSpec] = []
    for sname in streams_table.doc:
        st = streams_table.table(sname)
        where = f"inputs.{sname}" if sname not in doc.get("streams", {}) else st.path
        mapping = st.get("map", dict, None)
        if mapping is not None:
            field_maps[sname] = _field_map_table(source, where, mapping)
        clock = st.get("clock", str, "header")
        if clock not in ("header", "log"):
            raise ConfigError(source, st.key("clock"),
                              f"unknown clock {clock!r} (allowed: header, log)")
        offset = st.get("offset_ms", (int, float), 0.0)
        spec = StreamSpec(name=sname, topic=st.get("topic", str), clock=clock,
                          offset_ns=round(offset * MS))
        every = st.get("every", bool, False)
        if every and mapping is not None:
            raise ConfigError(source, st.key("every"), "a mapped stream is synchronised (one "
                                                        "message per frame)")
        (every_streams if every else streams).append(spec)
        st.finish()
    if not streams:
        raise ConfigError(source, "streams", "needs at least one synchronised stream")
    stream_names = [s.name for s in (*streams, *every_streams)]
    if driver not in [s.name for s in streams]:
        raise ConfigError(source, "pipeline.driver",
                          f"{driver!r} is not a synchronised stream "
                          f"(streams: {', '.join(s.name for s in streams)})")

    tf = top.table("tf")
    tf_topics = tf.strings("topics", ["/tf", "/tf_static"])
    tf_lookahead_ns = _ms(tf, "lookahead_ms", 1000.0) or 0
    statics = tuple(
        _static(source, f"tf.static[{i}]", item)
        for i, item in enumerate(tf.get("static", list, []))
    )
    calibration = tf.get("calibration", str, None)
    calibrated: tuple[StaticTransform, ...] = ()
    if calibration is not None:
        from replay.calibration import load_calibration

        calibrated = load_calibration(base / calibration)
    tf.finish()

    modules = []
    classes: dict[str, type[Any]] = {}
    for i, item in enumerate(top.get("modules", list, [])):
        mt = _Table(source, f"modules[{i}]", item)
        mname = mt.get("name", str)
        if mname in classes or mname in stream_names:
            raise ConfigError(source, mt.key("name"),
                              f"{mname!r} is already a module or stream name")
        mtype = mt.get("type", str)
        inputs = mt.get("inputs", dict, {})
        params = mt.get("params", dict, {})
        cls = _module_class(source, mt.key("type"), mtype)
        _check_inputs(source, mt.key("inputs"), cls, inputs, stream_names, classes)
        _check_params(source, mt.key("params"), cls, params, mname)
        classes[mname] = cls
        modules.append(ModuleConfig(name=mname, type=mtype, inputs=dict(inputs),
                                    params=dict(params)))
        mt.finish()

    gt = top.table("ground_truth")
    ground_truth = {k: gt.get(k, str) for k in list(gt.doc)}
    outs = top.table("outputs")
    rrd = outs.get("rrd", str, None)
    out_dir = outs.get("dir", str, None)
    outputs = OutputsConfig(
        rrd=(base / rrd) if rrd else None,
        dir=(base / out_dir) if out_dir else None,
        log_raw=outs.get("log_raw", bool, True),
    )
    outs.finish()
    top.finish(("pipeline", "sync", "streams", "inputs", "tf", "modules", "ground_truth",
                "outputs"))
    return PipelineConfig(
        source=source, name=name, recordings=recordings, streams=tuple(streams),
        every_streams=tuple(every_streams), driver=driver,
        policy=policy, window_ns=window_ns, tf_topics=tuple(str(t) for t in tf_topics),
        tf_lookahead_ns=tf_lookahead_ns,
        static_transforms=statics, modules=tuple(modules), ground_truth=ground_truth,
        outputs=outputs, calibration_transforms=calibrated, field_maps=field_maps,
        msg_paths=msg_paths,
    )


def _field_map_table(source: str, where: str, table: Mapping[str, Any]) -> Mapping[str, Any]:
    """A stream's mapping table, checked as far as it can be without the recording: the keys,
    and the whole mapping when it gives its boxes (or its type has a shipped mapping)."""
    from replay.field_map import FieldMapError, field_map_from_table, shipped_for

    full = {**(shipped_for(str(table.get("type", ""))) or {}), **table}
    try:
        if set(full) & {"x", "x1", "center", "min"}:
            field_map_from_table(full, where=where)
        else:
            field_map_from_table({**full, "x": "x", "y": "y", "w": "w", "h": "h"}, where=where)
    except FieldMapError as err:
        key, _, reason = str(err).partition(": ")
        raise ConfigError(source, key, reason) from None
    return {"__where__": f"{source}: {where}", **table}


def load_pipeline(path: Path | str) -> PipelineConfig:
    """Read and validate a pipeline TOML file."""
    file = Path(path)
    try:
        text = file.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(file, "<file>", "no such file") from None
    except UnicodeDecodeError as err:
        raise ConfigError(file, "<file>", f"not a TOML text file (byte {err.start} is not "
                                          "UTF-8)") from None
    except OSError as err:
        raise ConfigError(file, "<file>", f"cannot read ({err.strerror})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(file, "<toml>", str(err)) from None
    return pipeline_from_dict(doc, source=str(file), base_dir=file.resolve().parent)
