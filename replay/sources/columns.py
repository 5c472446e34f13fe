"""Columnar decoding: many serialised messages of one type into numpy arrays in one pass.

A :class:`Plan` is built once per type from the recording's own definitions (rosbags
fielddefs, the same the per-message decoder uses) and runs over a whole batch of payloads at
once: every field is read for all messages with one numpy gather, so the cost per message is a
few array elements, not Python objects. Both wire formats are read: ROS1 (packed) and CDR
(little- or big-endian, each primitive aligned to its size relative to the payload after its
4-byte encapsulation header).

The result is :class:`Columns`: ``log_time_ns`` and ``stamp_ns`` (``(N,) int64``), and one
column per leaf field under its dotted ROS path (``header.frame_id``,
``pose.pose.position.x``):

* a primitive is ``(N,)``, a fixed array ``(N, k)``, of the ROS type's dtype;
* a string is :class:`Strings` (UTF-8 bytes + ``offsets``, Arrow style);
* a sequence of primitives is :class:`Ragged` (``values`` + ``offsets``);
* a sequence (or array) of messages, e.g. ``transforms`` of a TFMessage, has its own
  ``offsets`` in :attr:`Columns.lists` and its fields are flat columns over all elements of all
  messages (``transforms.child_frame_id``), nested as deep as the type is.

Fixed fields that lie at a constant stride in the buffer (messages of equal size one after
another) are strided views over the buffer itself: no byte is copied.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from replay.errors import ReplayError

__all__ = [
    "Batch",
    "Coalescer",
    "ColumnDecodeError",
    "Columns",
    "Plan",
    "Ragged",
    "Strings",
    "concat_columns",
    "empty_columns",
    "plan_for",
]

I64 = npt.NDArray[np.int64]
U8 = npt.NDArray[np.uint8]

_PRIMITIVES: dict[str, str] = {
    "bool": "u1", "byte": "i1", "char": "u1", "uint8": "u1", "int8": "i1",
    "uint16": "u2", "int16": "i2", "uint32": "u4", "int32": "i4",
    "uint64": "u8", "int64": "i8", "float32": "f4", "float64": "f8",
    "octet": "i1",
}
"""ROS primitive → dtype code, as rosbags' deserialisers give them (``byte`` is int8)."""
_BOOL = "bool"


class ColumnDecodeError(ReplayError):
    """A type that cannot be read as columns, or a payload that does not hold its fields
    (``message``: the index in the batch of the first such message)."""

    def __init__(self, reason: str, *, message: int | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.message = message


# --------------------------------------------------------------------------------------------
# Column types


@dataclass(frozen=True, slots=True, kw_only=True)
class Strings:
    """``N`` strings as UTF-8 ``values`` and ``offsets`` (``(N + 1,) int64``), Arrow style."""

    values: U8
    offsets: I64

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, i: int) -> str:
        return bytes(self.values[self.offsets[i] : self.offsets[i + 1]]).decode()

    def to_list(self) -> list[str]:
        raw = self.values.tobytes()
        bounds = self.offsets.tolist()
        if not raw or self.values.max() < 0x80:
            text = raw.decode("ascii")  # byte offsets are character offsets
            return [text[a:b] for a, b in itertools.pairwise(bounds)]
        return [raw[a:b].decode() for a, b in itertools.pairwise(bounds)]

    def unique(self) -> list[str]:
        """The distinct strings, in order of first appearance."""
        return list(dict.fromkeys(self.to_list()))


class Ragged:
    """``N`` variable-length arrays as one ``values`` array and ``offsets`` (``(N + 1,)``).

    Read from a batch, the arrays stay where they lie in the batch's buffer until ``values``
    is first asked for (then they are copied together once): one array (``r[i]``) and
    :meth:`as_2d` of evenly spaced rows of one length are views, no byte copied.
    """

    __slots__ = ("_dtype", "_source", "_values", "offsets")

    def __init__(self, *, values: npt.NDArray[Any], offsets: I64) -> None:
        self._values: npt.NDArray[Any] | None = values
        self._dtype = values.dtype
        self.offsets = offsets
        self._source: tuple[U8, I64, I64] | None = None
        """(buffer, row starts, row bytes) until the values are copied together."""

    @classmethod
    def over(cls, u8: U8, starts: I64, counts: I64, dtype: np.dtype[Any]) -> Ragged:
        """The rows ``u8[starts[i]:]`` of ``counts[i]`` elements each, not yet copied."""
        out = cls.__new__(cls)
        out._values = None
        out._dtype = dtype
        offsets = np.zeros(len(counts) + 1, np.int64)
        np.cumsum(counts, out=offsets[1:])
        out.offsets = offsets
        out._source = (u8, starts, counts * dtype.itemsize)
        return out

    def __len__(self) -> int:
        return len(self.offsets) - 1

    @property
    def dtype(self) -> np.dtype[Any]:
        return self._dtype

    @property
    def values(self) -> npt.NDArray[Any]:
        values = self._values
        if values is None:
            source = self._source
            values = (np.zeros(0, self._dtype) if source is None
                      else _gather(*source).view(self._dtype))
            self._values = values
        return values

    def __getitem__(self, i: int) -> npt.NDArray[Any]:
        source = self._source
        if self._values is None and source is not None:
            start = int(source[1][i])
            count = int(self.offsets[i + 1] - self.offsets[i])
            return source[0][start : start + count * self._dtype.itemsize].view(self._dtype)
        return self.values[self.offsets[i] : self.offsets[i + 1]]

    @property
    def lengths(self) -> I64:
        return np.diff(self.offsets)

    def as_2d(self) -> npt.NDArray[Any] | None:
        """``(N, k)`` when every array has the same length ``k`` (a view of the buffer where
        the rows are evenly spaced), else ``None``."""
        n = len(self)
        if n == 0:
            return np.zeros((0, 0), self._dtype)
        k = int(self.offsets[1] - self.offsets[0])
        if int(self.offsets[-1]) != n * k or not (np.diff(self.offsets) == k).all():
            return None
        source = self._source
        if self._values is None and source is not None:
            u8, starts, _nbytes = source
            size = k * self._dtype.itemsize
            if _evenly_spaced(starts, size):
                step = int(starts[1] - starts[0]) if n > 1 else size
                view: npt.NDArray[Any] = np.ndarray(
                    (n, k), self._dtype, buffer=u8, offset=int(starts[0]),
                    strides=(step, self._dtype.itemsize))
                return view
        return self.values.reshape(n, k)


def _evenly_spaced(pos: I64, nbytes: int) -> bool:
    """Positions one step apart, rows of ``nbytes`` not overlapping."""
    if len(pos) < 2:
        return True
    step = int(pos[1] - pos[0])
    return step >= nbytes and bool((np.diff(pos) == step).all())


def _gather(u8: U8, starts: I64, lengths: I64) -> U8:
    """The bytes ``u8[starts[i] : starts[i] + lengths[i]]`` of every row, concatenated."""
    m = len(starts)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.uint8)
    if m == 1:
        return u8[int(starts[0]) : int(starts[0]) + total]
    if total <= 64 * m:
        index = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths)
        index += np.arange(total)
        picked: U8 = u8[index]
        return picked
    k = int(lengths[0])
    if (lengths == k).all() and _evenly_spaced(starts, k):
        step = int(starts[1] - starts[0])
        rows: U8 = np.ndarray((m, k), np.uint8, buffer=u8, offset=int(starts[0]),
                              strides=(step, 1))
        return np.ascontiguousarray(rows).reshape(-1)
    joined: U8 = np.concatenate([u8[a : a + n] for a, n in zip(starts.tolist(),
                                                               lengths.tolist(), strict=True)])
    return joined


@dataclass(frozen=True, slots=True, kw_only=True)
class Columns:
    """The messages of one topic (a batch, or a whole range) as columns; see the module doc."""

    topic: str
    msgtype: str
    log_time_ns: I64
    stamp_ns: I64
    """The header stamp where the type has one, else the log time (as ``Message.stamp_ns``)."""
    fields: Mapping[str, Any]
    """Dotted ROS path → ``ndarray`` / :class:`Strings` / :class:`Ragged`."""
    lists: Mapping[str, I64] = field(default_factory=dict)
    """Dotted path of a sequence of messages → its ``offsets`` over its parent's rows."""

    def __len__(self) -> int:
        return len(self.log_time_ns)

    def __getitem__(self, path: str) -> Any:
        try:
            return self.fields[path]
        except KeyError:
            raise KeyError(f"{self.msgtype} has no field {path!r} (fields: "
                           f"{', '.join(self.fields)})") from None


# --------------------------------------------------------------------------------------------
# Plans


@dataclass(frozen=True, slots=True)
class _Fixed:
    path: str
    dtype: str  # "f8", "u1", ... (byte order added when run); "bool" for bool
    count: int  # 0: a scalar, else a fixed array of this length
    size: int = 0
    """Bytes of one element (set from ``dtype``)."""
    nbytes: int = 0
    """Bytes of the field (set from ``dtype`` and ``count``)."""

    def __post_init__(self) -> None:
        size = int(np.dtype("u1" if self.dtype == _BOOL else self.dtype).itemsize)
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "nbytes", size * max(self.count, 1))


@dataclass(frozen=True, slots=True)
class _Block:
    """Consecutive fixed fields: one gather for all."""

    items: tuple[_Fixed, ...]


@dataclass(frozen=True, slots=True)
class _String:
    path: str


@dataclass(frozen=True, slots=True)
class _Seq:
    """A sequence of primitives."""

    path: str
    dtype: str


@dataclass(frozen=True, slots=True)
class _Msgs:
    """A sequence (``count`` 0) or fixed array of messages."""

    path: str
    count: int
    plan: Plan


_Op = _Block | _String | _Seq | _Msgs


@dataclass(frozen=True, slots=True)
class Plan:
    """How to read one message type, field by field (see :func:`plan_for`)."""

    msgtype: str
    ops: tuple[_Op, ...]
    empty: bool
    """The type has no fields (CDR then holds one padding byte)."""

    def paths(self) -> list[str]:
        """Every column path, in wire order."""
        out: list[str] = []
        for op in self.ops:
            if isinstance(op, _Block):
                out.extend(f.path for f in op.items)
            elif isinstance(op, _Msgs):
                out.extend(op.plan.paths())
            else:
                out.append(op.path)
        return out

    def list_paths(self) -> list[str]:
        out: list[str] = []
        for op in self.ops:
            if isinstance(op, _Msgs):
                out.append(op.path)
                out.extend(op.plan.list_paths())
        return out


def plan_for(msgtype: str, fielddefs: Mapping[str, Any]) -> Plan:
    """The plan of ``msgtype`` from rosbags ``fielddefs``; raises :class:`ColumnDecodeError`
    for a type with fields columns cannot hold (arrays of strings, wide strings)."""
    return _plan(msgtype, fielddefs, "")


def _plan(msgtype: str, fielddefs: Mapping[str, Any], prefix: str) -> Plan:
    if msgtype not in fielddefs:
        raise ColumnDecodeError(f"no definition of {msgtype}")
    ops: list[_Op] = []
    pending: list[_Fixed] = []

    def flush() -> None:
        if pending:
            ops.append(_Block(tuple(pending)))
            pending.clear()

    def emit(op: _Op) -> None:
        flush()
        ops.append(op)

    def add(name: str, kind: int, spec: Any) -> None:
        # rosbags Nodetype: BASE=1 (name, bound), NAME=2 (type), ARRAY=3, SEQUENCE=4.
        path = prefix + name
        if kind == 1:
            base = spec[0]
            if base == "string":
                emit(_String(path))
            elif base in _PRIMITIVES:
                pending.append(_Fixed(path, _BOOL if base == "bool" else _PRIMITIVES[base], 0))
            else:
                raise ColumnDecodeError(f"{msgtype}.{name}: type {base} is not read as columns")
        elif kind == 2:
            sub = _plan(spec, fielddefs, path + ".")
            if sub.empty:
                raise ColumnDecodeError(f"{msgtype}.{name}: an empty message type")
            for op in sub.ops:
                if isinstance(op, _Block):
                    pending.extend(op.items)
                else:
                    emit(op)
        else:
            (subkind, subspec), length = spec
            if subkind == 1 and subspec[0] in _PRIMITIVES:
                dtype = _BOOL if subspec[0] == "bool" else _PRIMITIVES[subspec[0]]
                if kind == 3:
                    pending.append(_Fixed(path, dtype, int(length)))
                else:
                    emit(_Seq(path, dtype))
            elif subkind == 1 and subspec[0] == "string":
                # Strings of all elements in one column, with the sequence's offsets.
                element = Plan("string", (_String(path),), empty=False)
                emit(_Msgs(path, int(length) if kind == 3 else 0, element))
            elif subkind == 2:
                emit(_Msgs(path, int(length) if kind == 3 else 0,
                           _plan(subspec, fielddefs, path + ".")))
            else:
                raise ColumnDecodeError(f"{msgtype}.{name}: arrays of {subspec[0]} are not read "
                                        "as columns")

    fields = fielddefs[msgtype][1]
    for name, (kind, spec) in fields:
        add(name, int(kind), spec)
    flush()
    return Plan(msgtype, tuple(ops), not fields)


# --------------------------------------------------------------------------------------------
# Running a plan


@dataclass(frozen=True, slots=True, kw_only=True)
class Batch:
    """Serialised messages of one channel: ``buf[starts[i]:ends[i]]`` is message ``i``."""

    buf: bytes | memoryview
    starts: I64
    ends: I64
    log_time_ns: I64


@dataclass(slots=True)
class _Level:
    """Rows being read: their read positions, the start of their message's payload data (CDR
    aligns relative to it), the end of their message, and the message each belongs to."""

    pos: I64
    base: I64
    end: I64
    owner: I64


class _Run:
    def __init__(self, buf: bytes | memoryview, *, cdr: bool, little: bool) -> None:
        self.u8: U8 = np.frombuffer(buf, np.uint8)
        self.cdr = cdr
        self.order = "<" if little else ">"

    def dtype(self, code: str) -> np.dtype[Any]:
        return np.dtype(self.order + ("u1" if code == _BOOL else code))

    # -- bounds --------------------------------------------------------------------------------

    def check(self, level: _Level, need: I64 | int) -> None:
        bad = level.pos + need > level.end
        if bad.any():
            first = int(np.argmax(bad))
            raise ColumnDecodeError(
                f"message runs short: {int(level.end[first] - level.pos[first])} bytes left "
                f"where {int(need if isinstance(need, int) else need[first])} are read",
                message=int(level.owner[first]))

    def align(self, level: _Level, n: int) -> None:
        if self.cdr and n > 1:
            level.pos = level.pos + (-(level.pos - level.base) % n)

    # -- gathers -------------------------------------------------------------------------------

    def rows(self, pos: I64, nbytes: int) -> U8:
        """``(M, nbytes)`` bytes at each position: a strided view of the buffer when the
        positions are evenly spaced, else one gather."""
        m = len(pos)
        if m == 0 or nbytes == 0:
            return np.zeros((m, nbytes), np.uint8)
        if m == 1:
            p = int(pos[0])
            return self.u8[p : p + nbytes].reshape(1, nbytes)
        step = int(pos[1] - pos[0])
        if step >= nbytes and (m == 2 or (np.diff(pos) == step).all()):
            view: U8 = np.lib.stride_tricks.as_strided(
                self.u8[int(pos[0]):], shape=(m, nbytes), strides=(step, 1), writeable=False)
            return view
        gathered: U8 = self.u8[pos[:, None] + np.arange(nbytes)]
        return gathered

    def records(self, pos: I64, record: np.dtype[Any]) -> npt.NDArray[Any]:
        """One record at each position: a strided view of the buffer when the positions are
        evenly spaced (no copy), else gathered."""
        size = record.itemsize
        m = len(pos)
        if m and _evenly_spaced(pos, size):
            step = int(pos[1] - pos[0]) if m > 1 else size
            return np.ndarray((m,), record, buffer=self.u8, offset=int(pos[0]),
                              strides=(step,))
        return self.rows(pos, size).view(record).reshape(-1)

    def u32(self, level: _Level) -> I64:
        self.align(level, 4)
        self.check(level, 4)
        raw = self.rows(level.pos, 4)
        values = np.ascontiguousarray(raw).view(self.dtype("u4")).reshape(-1).astype(np.int64)
        level.pos = level.pos + 4
        return values

    # -- ops -----------------------------------------------------------------------------------

    def run(self, plan: Plan, level: _Level, out: dict[str, Any] | None,
            lists: dict[str, I64] | None) -> None:
        """Read ``plan`` at every row of ``level`` (advancing it); ``out`` ``None``: skip."""
        if plan.empty:
            if self.cdr:
                self.check(level, 1)
                level.pos = level.pos + 1
            return
        for op in plan.ops:
            if isinstance(op, _Block):
                self.block(op, level, out)
            elif isinstance(op, _String):
                n = self.u32(level)
                self.check(level, n)
                if out is not None:
                    length = np.maximum(n - 1, 0) if self.cdr else n
                    values = _gather(self.u8, level.pos, length)
                    offsets = np.zeros(len(n) + 1, np.int64)
                    np.cumsum(length, out=offsets[1:])
                    out[op.path] = Strings(values=values, offsets=offsets)
                level.pos = level.pos + n
            elif isinstance(op, _Seq):
                count = self.u32(level)
                dt = self.dtype(op.dtype)
                self.align(level, dt.itemsize)
                nbytes = count * dt.itemsize
                self.check(level, nbytes)
                if out is not None:
                    out[op.path] = Ragged.over(self.u8, level.pos, count,
                                               np.dtype(bool) if op.dtype == _BOOL else dt)
                level.pos = level.pos + nbytes
            else:
                self.messages(op, level, out, lists)

    def block(self, op: _Block, level: _Level, out: dict[str, Any] | None) -> None:
        m = len(level.pos)
        if not self.cdr:
            self._block_at(op, level, np.arange(m), 0, out)
            return
        # Alignment of every field follows from the row's position relative to its base
        # modulo the largest alignment: one layout per residue (usually one for all rows).
        widest = max(f.size for f in op.items)
        residue = (level.pos - level.base) % widest
        first = int(residue[0]) if m else 0
        if m == 0 or (residue == first).all():
            self._block_at(op, level, np.arange(m), first, out)
            return
        if out is not None:
            for item in op.items:
                shape = (m,) if item.count == 0 else (m, item.count)
                out[item.path] = np.empty(shape, self.dtype(item.dtype) if item.dtype != _BOOL
                                          else np.dtype(bool))
        for r in np.unique(residue).tolist():
            rows = np.flatnonzero(residue == r)
            self._block_at(op, level, rows, int(r), out, scatter=True)

    def _block_at(self, op: _Block, level: _Level, rows: I64, residue: int,
                  out: dict[str, Any] | None, *, scatter: bool = False) -> None:
        offsets = []
        at = residue
        for item in op.items:
            if self.cdr:
                at += -at % item.size
            offsets.append(at - residue)
            at += item.nbytes
        size = at - residue
        pos = level.pos[rows] if scatter else level.pos
        sub = _Level(pos, level.base[rows] if scatter else level.base,
                     level.end[rows] if scatter else level.end,
                     level.owner[rows] if scatter else level.owner)
        self.check(sub, size)
        if out is not None:
            formats = [self.dtype(item.dtype) if item.count == 0
                       else (self.dtype(item.dtype), (item.count,)) for item in op.items]
            names = [f"f{i}" for i in range(len(op.items))]
            record = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                               "itemsize": size})
            table = self.records(pos, record)
            for name, item in zip(names, op.items, strict=True):
                column = table[name]
                if item.dtype == _BOOL:
                    column = column.astype(bool)
                if scatter:
                    out[item.path][rows] = column
                else:
                    out[item.path] = column
        new = pos + size
        if scatter:
            level.pos = level.pos.copy()
            level.pos[rows] = new
        else:
            level.pos = new

    def messages(self, op: _Msgs, level: _Level, out: dict[str, Any] | None,
                 lists: dict[str, I64] | None) -> None:
        counts = (np.full(len(level.pos), op.count, np.int64) if op.count
                  else self.u32(level))
        offsets = np.zeros(len(counts) + 1, np.int64)
        np.cumsum(counts, out=offsets[1:])
        total = int(offsets[-1])
        if total > int((level.end - level.pos).sum()) + len(counts):
            bad = counts > level.end - level.pos
            raise ColumnDecodeError(f"{op.path}: a count of {int(counts.max())} elements runs "
                                    "past the message",
                                    message=int(level.owner[int(np.argmax(bad))]))
        # Where each element starts: one pass over the k-th elements of every row that has
        # one (skipping their fields), then the fields of all elements at once.
        starts = np.zeros(total, np.int64)
        cur = _Level(level.pos.copy(), level.base, level.end, level.owner)
        top = int(counts.max()) if len(counts) else 0
        uniform = bool(len(counts)) and bool((counts == top).all())
        firsts = offsets[:-1]
        for k in range(top):
            if uniform:  # every row has a k-th element: no subset to take
                self.align_struct(op.plan, cur)
                starts[firsts + k] = cur.pos
                self.run(op.plan, cur, None, None)
                continue
            rows = np.flatnonzero(counts > k)
            sub = _Level(cur.pos[rows], cur.base[rows], cur.end[rows], cur.owner[rows])
            self.align_struct(op.plan, sub)
            starts[offsets[rows] + k] = sub.pos
            self.run(op.plan, sub, None, None)
            cur.pos[rows] = sub.pos
        if out is not None and lists is not None:
            lists[op.path] = offsets
            owner_rows = np.repeat(np.arange(len(counts)), counts)
            elements = _Level(starts, level.base[owner_rows], level.end[owner_rows],
                              level.owner[owner_rows])
            self.run(op.plan, elements, out, lists)
        level.pos = cur.pos

    def align_struct(self, plan: Plan, level: _Level) -> None:
        """Elements start aligned as their first field (CDR); nothing to do in ROS1."""
        if not self.cdr:
            return
        for op in plan.ops:
            if isinstance(op, _Block):
                self.align(level, op.items[0].size)
            elif isinstance(op, _String | _Seq) or op.count == 0:
                self.align(level, 4)
            else:
                self.align_struct(op.plan, level)
            return


def decode_batch(plan: Plan, batch: Batch, *, cdr: bool, topic: str) -> Columns:
    """The columns of every message of ``batch``; a message that does not hold its fields
    raises :class:`ColumnDecodeError` with its index."""
    starts, ends = batch.starts, batch.ends
    m = len(starts)
    little = True
    if cdr:
        if m and int((ends - starts).min()) < 4:
            first = int(np.argmax(ends - starts < 4))
            raise ColumnDecodeError("a CDR message shorter than its 4-byte header",
                                    message=first)
        u8 = np.frombuffer(batch.buf, np.uint8)
        flags = u8[starts + 1] if m else np.zeros(0, np.uint8)
        bad = (u8[starts] != 0) | (flags > 1) if m else np.zeros(0, bool)
        if bad.any():
            raise ColumnDecodeError("not a CDR encapsulation header",
                                    message=int(np.argmax(bad)))
        little = bool(flags[0] & 1) if m else True
        if m and not ((flags & 1) == (flags[0] & 1)).all():
            first = int(np.argmax((flags & 1) != (flags[0] & 1)))
            raise ColumnDecodeError("CDR messages of both byte orders in one batch",
                                    message=first)
        base = starts + 4
    else:
        base = starts
    run = _Run(batch.buf, cdr=cdr, little=little)
    level = _Level(base.copy(), base, ends, np.arange(m))
    out: dict[str, Any] = {}
    lists: dict[str, I64] = {}
    run.run(plan, level, out, lists)
    left = ends - level.pos
    extra = left > 3 if cdr else left != 0  # rosbags' own checks: the definition must fit
    if m and extra.any():
        first = int(np.argmax(extra))
        raise ColumnDecodeError(f"{int(left[first])} bytes left after the last field of "
                                f"{plan.msgtype} (the definition does not fit the message)",
                                message=first)
    stamp = _stamps(out, batch.log_time_ns)
    return Columns(topic=topic, msgtype=plan.msgtype, log_time_ns=batch.log_time_ns,
                   stamp_ns=stamp, fields=out, lists=lists)


def _stamps(out: Mapping[str, Any], log_time_ns: I64) -> I64:
    sec = out.get("header.stamp.sec")
    nsec = out.get("header.stamp.nanosec")
    if isinstance(sec, np.ndarray) and isinstance(nsec, np.ndarray) and sec.ndim == 1:
        return sec.astype(np.int64) * 1_000_000_000 + nsec.astype(np.int64)
    return log_time_ns


# --------------------------------------------------------------------------------------------
# Joining batches


def empty_columns(plan: Plan, *, topic: str, cdr: bool) -> Columns:
    """Columns of no message: every field there, of its type, empty."""
    none = np.zeros(0, np.int64)
    return decode_batch(plan, Batch(buf=b"", starts=none, ends=none, log_time_ns=none),
                        cdr=cdr, topic=topic)


def concat_columns(parts: Sequence[Columns]) -> Columns:
    """One :class:`Columns` of several batches (of the same plan, at least one), in order."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    topic, msgtype = first.topic, first.msgtype
    fields: dict[str, Any] = {}
    for path, sample in first.fields.items():
        values = [p.fields[path] for p in parts]
        if isinstance(sample, Strings | Ragged):
            joined = np.concatenate([v.values for v in values])
            offsets = _join_offsets([v.offsets for v in values])
            fields[path] = (Strings(values=joined, offsets=offsets) if isinstance(sample, Strings)
                            else Ragged(values=joined, offsets=offsets))
        else:
            fields[path] = np.concatenate(values)
    lists = {path: _join_offsets([p.lists[path] for p in parts]) for path in first.lists}
    return Columns(topic=topic, msgtype=msgtype,
                   log_time_ns=np.concatenate([p.log_time_ns for p in parts]),
                   stamp_ns=np.concatenate([p.stamp_ns for p in parts]), fields=fields,
                   lists=lists)


def _join_offsets(parts: Sequence[I64]) -> I64:
    out = [parts[0]]
    shift = int(parts[0][-1])
    for offsets in parts[1:]:
        out.append(offsets[1:] + shift)
        shift += int(offsets[-1])
    return np.concatenate(out)


def batches_of(items: Iterator[tuple[int, bytes | memoryview]], *, max_messages: int = 4096,
               max_bytes: int = 16 << 20) -> Iterator[Batch]:
    """(log time, payload) pairs gathered into batches (one copy of each payload)."""
    times: list[int] = []
    payloads: list[bytes | memoryview] = []
    size = 0
    for log_ns, payload in items:
        times.append(log_ns)
        payloads.append(payload)
        size += len(payload)
        if len(times) >= max_messages or size >= max_bytes:
            yield _joined(times, payloads)
            times, payloads, size = [], [], 0
    if times:
        yield _joined(times, payloads)


COALESCE_MESSAGES = 256
"""Batches of fewer messages and bytes (a topic with few messages in each chunk: sonars,
odometry beside camera clouds) are joined with the next ones, up to this many messages or
:data:`COALESCE_BYTES`: every batch costs the same few dozen array operations, however few
messages it holds. Batches of large messages are left alone (copying them costs more)."""
COALESCE_BYTES = 1 << 20


class Coalescer:
    """Joins runs of small batches of one stream (see :data:`COALESCE_MESSAGES`)."""

    def __init__(self) -> None:
        self._times: list[int] = []
        self._payloads: list[bytes | memoryview] = []
        self._size = 0

    def add(self, batch: Batch) -> list[Batch]:
        """The batches ready after ``batch``, in order."""
        m = len(batch.starts)
        nbytes = int((batch.ends - batch.starts).sum())
        if m >= COALESCE_MESSAGES or nbytes >= COALESCE_BYTES:
            return [*self.flush(), batch]
        view = memoryview(batch.buf)
        self._times.extend(batch.log_time_ns.tolist())
        # Copies: a view would keep the whole chunk alive until the run is joined.
        self._payloads.extend(bytes(view[a:b]) for a, b in zip(batch.starts.tolist(),
                                                               batch.ends.tolist(),
                                                               strict=True))
        self._size += nbytes
        if len(self._times) >= COALESCE_MESSAGES or self._size >= COALESCE_BYTES:
            return self.flush()
        return []

    def flush(self) -> list[Batch]:
        if not self._payloads:
            return []
        joined = _joined(self._times, self._payloads)
        self._times, self._payloads, self._size = [], [], 0
        return [joined]


def coalesced(batches: Iterable[Batch]) -> Iterator[Batch]:
    """``batches`` with runs of small ones joined (their payloads copied into one buffer)."""
    joiner = Coalescer()
    for batch in batches:
        yield from joiner.add(batch)
    yield from joiner.flush()


def _joined(times: list[int], payloads: list[bytes | memoryview]) -> Batch:
    lengths = np.fromiter((len(p) for p in payloads), np.int64, len(payloads))
    ends = np.cumsum(lengths)
    return Batch(buf=b"".join(payloads), starts=ends - lengths, ends=ends,
                 log_time_ns=np.array(times, np.int64))
