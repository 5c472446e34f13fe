"""The tracker core shared by every tracker: the track table, the association solvers and the
box geometry.

:class:`TrackTable` keeps the tracks as columns (numpy arrays with one row per track: id,
label, score, age, hits, hit streak, frames since the last update, state, the motion model's
``x``/``P`` and whatever a tracker adds), so one frame costs a few vectorised operations
whatever the number of tracks. Life-cycle rules (birth, confirmation, death, which tracks are
reported) are the trackers' own, written with the table's counters.

The solvers are the reference implementations' own matching rules:

* :func:`match_hungarian` — SORT, OC-SORT and AB3DMOT: the Hungarian algorithm on the
  similarity, then pairs below the threshold dropped (SORT/OC-SORT first take the pairs directly
  when every row and column has at most one candidate above the threshold);
* :func:`match_limit` — ByteTrack: ``lap.lapjv(cost, extend_cost=True, cost_limit=thresh)``,
  i.e. the optimal assignment in which leaving a pair unmatched costs ``thresh`` (the same
  optimum, solved as a maximum-weight matching on ``thresh - cost``);
* :func:`match_min_cost` — DeepSORT's ``min_cost_matching``: costs above ``max_distance`` are
  clipped to ``max_distance + 1e-5`` before the Hungarian algorithm, then dropped;
* :func:`match_greedy` — AB3DMOT's greedy matching (lowest cost first).

Each returns ``(pairs, unmatched_rows, unmatched_cols)`` with ``pairs`` ``(K, 2)`` of
``(row, col)`` indices into the matrix it was given.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "CONFIRMED",
    "LOST",
    "STATE_NAMES",
    "TENTATIVE",
    "Detections",
    "Matches",
    "Report",
    "TrackTable",
    "iou_matrix",
    "match_greedy",
    "match_hungarian",
    "match_limit",
    "match_min_cost",
    "xyxy_to_xyah",
]

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]

TENTATIVE = 0
"""Born, not yet confirmed (SORT: hit streak below ``min_hits``; DeepSORT: fewer than
``n_init`` hits; ByteTrack: not activated)."""
CONFIRMED = 1
LOST = 2
"""Confirmed, then unmatched (ByteTrack's lost tracks, kept for re-identification)."""
STATE_NAMES = ("tentative", "confirmed", "lost")


@dataclass(frozen=True, slots=True, kw_only=True)
class Detections:
    """One frame's detections as a tracker takes them: ``boxes`` ``(N, 4)`` image boxes
    ``x1, y1, x2, y2`` or ``(N, 7)`` 3D boxes ``x, y, z, l, w, h, yaw`` (centre), ``scores``
    ``(N,)``, ``labels`` the class names, ``embeddings`` ``(N, D)`` appearance vectors or
    ``None``."""

    boxes: F64
    scores: F64
    labels: tuple[str, ...]
    embeddings: npt.NDArray[np.float32] | None = None

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    def select(self, idx: I64) -> Detections:
        if idx.size == len(self.labels) and (idx == np.arange(idx.size)).all():
            return self
        return Detections(boxes=self.boxes[idx], scores=self.scores[idx],
                          labels=tuple(self.labels[i] for i in idx.tolist()),
                          embeddings=None if self.embeddings is None else self.embeddings[idx])


@dataclass(frozen=True, slots=True, kw_only=True)
class Report:
    """What a tracker reports for a frame: rows of its :class:`TrackTable`, the box it reports
    for each (the filter's box, or OC-SORT's last observation), and each one's state."""

    rows: I64
    boxes: F64
    states: npt.NDArray[np.int8]


@dataclass(frozen=True, slots=True)
class Matches:
    """Pairs ``(row, col)`` of an association and the rows and columns left unmatched."""

    pairs: I64
    rows: I64
    cols: I64


def _empty_pairs() -> I64:
    return np.zeros((0, 2), dtype=np.int64)


def _rest(n: int, used: I64) -> I64:
    taken = np.zeros(n, dtype=bool)
    taken[used] = True
    return (~taken).nonzero()[0]


def _result(pairs: I64, shape: tuple[int, int]) -> Matches:
    return Matches(pairs=pairs, rows=_rest(shape[0], pairs[:, 0]),
                   cols=_rest(shape[1], pairs[:, 1]))


def _pairs(rows: I64, cols: I64) -> I64:
    """``(K, 2)`` pairs from their row and column indices."""
    return np.array((rows, cols), dtype=np.int64).T


def _lsa(cost: F64) -> I64:
    from replay.lsap import linear_sum_assignment

    return _pairs(*linear_sum_assignment(cost))


def _lsa_sub(score: F64, rows: npt.NDArray[np.bool_], cols: npt.NDArray[np.bool_]) -> I64:
    """Maximum-``score`` assignment restricted to the given rows and columns (entries outside
    them are all zero, so they change no optimum), as ``(row, col)`` of the full matrix."""
    r, c = np.nonzero(rows)[0], np.nonzero(cols)[0]
    if r.size == 0 or c.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    sub = _lsa(-score[r[:, np.newaxis], c])
    return _pairs(r[sub[:, 0]], c[sub[:, 1]])


def _candidates(cand: npt.NDArray[np.bool_], gain: F64) -> I64:
    """The maximum-weight matching over the candidate pairs (``gain > 0`` on them): the pairs
    themselves when no row or column has two, else the assignment on their rows and columns."""
    if not cand.any():
        return np.zeros((0, 2), dtype=np.int64)
    row_n, col_n = cand.sum(axis=1), cand.sum(axis=0)
    if row_n.max() <= 1 and col_n.max() <= 1:
        return _pairs(*np.nonzero(cand))
    pairs = _lsa_sub(np.where(cand, gain, 0.0), row_n > 0, col_n > 0)
    return pairs[cand[pairs[:, 0], pairs[:, 1]]]


def match_hungarian(sim: F64, threshold: float, *, shortcut: bool = True,
                    score: F64 | None = None) -> Matches:
    """Maximise ``score`` (default ``sim``), keep pairs with ``sim >= threshold``.

    ``shortcut``: when every row and column has at most one ``sim > threshold``, those pairs
    are the matches (SORT, OC-SORT); AB3DMOT always runs the Hungarian algorithm. Rows and
    columns whose score is zero everywhere are left out of the assignment (they change no
    optimum).
    """
    n, m = sim.shape
    if n == 0 or m == 0:
        return _result(_empty_pairs(), (n, m))
    above = sim > threshold
    if shortcut and above.sum(1).max() <= 1 and above.sum(0).max() <= 1:
        pairs = _pairs(*np.nonzero(above))
    else:
        sc = sim if score is None else score
        nz = sc != 0
        pairs = _lsa_sub(sc, nz.any(axis=1), nz.any(axis=0)) if (nz.sum() < sc.size) else \
            _lsa(-sc)
    ok = sim[pairs[:, 0], pairs[:, 1]] >= threshold
    return _result(pairs[ok], (n, m))


def match_limit(cost: F64, limit: float) -> Matches:
    """The optimal assignment where an unmatched row or column costs ``limit / 2`` (lapjv's
    ``cost_limit``): pairs with ``cost < limit`` may match."""
    n, m = cost.shape
    if n == 0 or m == 0:
        return _result(_empty_pairs(), (n, m))
    gain = limit - cost
    return _result(_candidates(gain > 0, gain), (n, m))


def match_min_cost(cost: F64, max_distance: float) -> Matches:
    """DeepSORT ``min_cost_matching`` on a cost matrix (rows tracks, columns detections):
    costs above ``max_distance`` count ``max_distance + 1e-5`` and are dropped afterwards, i.e.
    the maximum-weight matching of ``max_distance + 1e-5 - cost`` over the pairs within it."""
    n, m = cost.shape
    if n == 0 or m == 0:
        return _result(_empty_pairs(), (n, m))
    cand = cost <= max_distance
    return _result(_candidates(cand, max_distance + 1e-5 - cost), (n, m))


def match_greedy(cost: F64, max_cost: float) -> Matches:
    """AB3DMOT ``greedy_matching``: pairs by ascending cost, first come first served; pairs
    with ``cost > max_cost`` are dropped afterwards."""
    n, m = cost.shape
    if n == 0 or m == 0:
        return _result(_empty_pairs(), (n, m))
    order = np.argsort(cost.reshape(-1))
    row_used = np.zeros(n, dtype=bool)
    col_used = np.zeros(m, dtype=bool)
    pairs = []
    for flat in order.tolist():
        r, c = divmod(flat, m)
        if not row_used[r] and not col_used[c]:
            row_used[r] = col_used[c] = True
            pairs.append((r, c))
            if len(pairs) == min(n, m):
                break
    arr = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    ok = cost[arr[:, 0], arr[:, 1]] <= max_cost
    return _result(arr[ok], (n, m))


# ---------------------------------------------------------------------------------------------
# Box geometry


def iou_matrix(a_xyxy: F64, b_xyxy: F64) -> F64:
    """``(len(a), len(b))`` IoU of image boxes ``x1, y1, x2, y2`` (SORT's ``iou_batch``;
    0 where the union is empty)."""
    n, m = a_xyxy.shape[0], b_xyxy.shape[0]
    if n == 0 or m == 0:
        return np.zeros((n, m))
    a, b = a_xyxy[:, np.newaxis, :], b_xyxy[np.newaxis, :, :]
    wh = np.minimum(a[..., 2:], b[..., 2:])
    wh -= np.maximum(a[..., :2], b[..., :2])
    np.maximum(wh, 0.0, out=wh)
    inter = wh[..., 0] * wh[..., 1]
    union = _area(b_xyxy) - inter
    union += _area(a_xyxy)[:, np.newaxis]
    if (union > 0).all():
        return np.asarray(np.divide(inter, union, out=inter), dtype=np.float64)
    out = np.zeros((n, m))
    np.divide(inter, union, out=out, where=union > 0)
    return out


def _area(xyxy: F64) -> F64:
    return np.asarray((xyxy[:, 2] - xyxy[:, 0]) * (xyxy[:, 3] - xyxy[:, 1]), dtype=np.float64)


def xyxy_to_xyah(xyxy: F64) -> F64:
    """Centre, aspect ratio ``w / h`` and height (DeepSORT's measurement)."""
    w = xyxy[:, 2] - xyxy[:, 0]
    h = xyxy[:, 3] - xyxy[:, 1]
    out = np.empty((xyxy.shape[0], 4))
    out[:, 0] = xyxy[:, 0] + w / 2
    out[:, 1] = xyxy[:, 1] + h / 2
    np.divide(w, h, out=out[:, 2])
    out[:, 3] = h
    return out


# ---------------------------------------------------------------------------------------------
# The track table


_COUNTERS = ("ids", "scores", "hits", "streak", "since_update", "state", "born")
_BUILT_IN = frozenset((*_COUNTERS, "label", "trail", "trail_n"))


class TrackTable:
    """Tracks as columns. Row ``i`` of every column is track ``i``; ``table[name]`` is a view of
    the live rows (writes go to the table). The columns are preallocated with spare rows:
    :meth:`add` writes new tracks after the last row, :meth:`keep` moves the surviving rows up
    — no column is rebuilt per frame. Ids count up from ``first_id``, or from ``counter[0]``
    when several tables share one counter."""

    def __init__(self, *, trail_length: int, trail_dim: int, first_id: int = 1,
                 counter: list[int] | None = None) -> None:
        self.trail_length = trail_length
        self.trail_dim = trail_dim
        self._counter = counter if counter is not None else [first_id]
        self._n = 0
        self._store: dict[str, np.ndarray[Any, Any]] = {}
        self.declare(ids=np.zeros(0, np.int64), scores=np.zeros(0),
                     hits=np.zeros(0, np.int64), streak=np.zeros(0, np.int64),
                     since_update=np.zeros(0, np.int64), state=np.zeros(0, np.int8),
                     born=np.zeros(0, np.int64), label=np.zeros(0, object),
                     trail=np.zeros((0, trail_length, trail_dim)), trail_n=np.zeros(0, np.int64))

    def declare(self, **empty: np.ndarray[Any, Any]) -> None:
        """Add columns, each given as an empty ``(0, ...)`` array of its shape and type (rows
        already in the table get zeros)."""
        cap = self._capacity()
        for key, value in empty.items():
            self._store[key] = np.zeros((cap, *value.shape[1:]), value.dtype)

    def _capacity(self) -> int:
        return int(next(iter(self._store.values())).shape[0]) if self._store else 0

    @property
    def labels(self) -> npt.NDArray[np.object_]:
        """Each track's class name (the ``label`` column)."""
        return self["label"]

    @property
    def columns(self) -> dict[str, np.ndarray[Any, Any]]:
        return {key: value[: self._n] for key, value in self._store.items()}

    def __contains__(self, name: str) -> bool:
        return name in self._store

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, name: str) -> np.ndarray[Any, Any]:
        return self._store[name][: self._n]

    def __setitem__(self, name: str, value: np.ndarray[Any, Any]) -> None:
        self._store[name][: self._n] = value

    def add(self, *, labels: Sequence[str], scores: F64, frame: int, state: int,
            hits: int = 1, extra: Mapping[str, npt.ArrayLike]) -> I64:
        """Append ``len(labels)`` tracks with new ids (``born`` = ``frame``); ``extra`` gives
        every other column (the motion model's state and the tracker's own). Returns the new
        rows' indices."""
        n = len(labels)
        start = self._n
        if n == 0:
            return np.zeros(0, np.int64)
        missing = self._store.keys() - _BUILT_IN - extra.keys()
        if missing:
            raise KeyError(f"add() needs the columns {sorted(missing)}")
        end = start + n
        if end > self._capacity():
            self._grow(end)
        first = self._counter[0]
        self._counter[0] = first + n
        new = slice(start, end)
        col = self._store
        col["ids"][new] = np.arange(first, first + n)
        col["scores"][new] = scores
        col["hits"][new] = hits
        col["streak"][new] = hits
        col["since_update"][new] = 0
        col["state"][new] = state
        col["born"][new] = frame
        col["label"][new] = labels
        col["trail_n"][new] = 0
        for key, value in extra.items():
            col[key][new] = value
        self._n = end
        return np.arange(start, end, dtype=np.int64)

    def _grow(self, rows: int) -> None:
        cap = max(rows, 2 * self._capacity(), 16)
        for key, value in self._store.items():
            bigger = np.zeros((cap, *value.shape[1:]), value.dtype)
            bigger[: self._n] = value[: self._n]
            self._store[key] = bigger

    def keep(self, mask: B) -> None:
        """Drop the rows where ``mask`` is false (dead tracks) from every column; the rows
        before the first dead one stay where they are."""
        if mask.all():
            return
        first = int(np.argmin(mask))
        src = first + np.nonzero(mask[first:])[0]
        end = first + src.size
        for value in self._store.values():
            value[first:end] = value[src]
        self._n = end

    def push_trail(self, centres: F64) -> None:
        """Append each track's current centre to its trail (a ring of ``trail_length``)."""
        n = self._n
        if n == 0 or self.trail_length == 0:
            return
        count = self["trail_n"]
        self._store["trail"][np.arange(n), count % self.trail_length] = \
            centres[:, : self.trail_dim]
        count += 1

    def trails(self, rows: I64) -> tuple[F64, ...]:
        """Trails of the given rows, oldest point first."""
        out = []
        trail = self["trail"]
        for r in rows.tolist():
            n = int(self["trail_n"][r])
            k = min(n, self.trail_length)
            start = n % self.trail_length if n > self.trail_length else 0
            idx = (start + np.arange(k)) % max(1, self.trail_length)
            out.append(np.asarray(trail[r, idx], dtype=np.float64))
        return tuple(out)

    def set_labels(self, rows: I64, dets: Detections, cols: I64) -> None:
        """The rows take the class names of the detections ``cols``."""
        if rows.size:
            self["label"][rows] = np.asarray(dets.labels, dtype=object)[cols]

    def counters(self) -> dict[str, np.ndarray[Any, Any]]:
        return {k: self[k] for k in _COUNTERS}

