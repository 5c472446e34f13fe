"""``fusion-replay export``: one topic as a table (Parquet or CSV), from its columns.

The table has one row per message: ``log_time_ns``, ``stamp_ns`` and every field of the type
under its dotted ROS path (``pose.pose.position.x``). Fixed arrays are fixed-size lists,
strings are text, variable-length arrays and sequences of messages (``transforms.*`` of a
TFMessage) are lists per message. CSV holds flat values only: fixed arrays become one column
per element (``pose.covariance[0]`` …); lists are left out, and named in one warning line.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import click
import numpy as np

from replay.commands import _parse_time
from replay.errors import WARNING_PREFIX, OutputError
from replay.outputs import finish, prepare_file
from replay.sources import Recording, open_recording
from replay.sources.columns import Columns, Ragged, Strings

if TYPE_CHECKING:
    import polars as pl

__all__ = ["export", "topic_frame"]

FORMATS = {".parquet": "parquet", ".csv": "csv"}


def _enclosing(path: str, lists: Sequence[str]) -> list[str]:
    """The sequences of messages ``path`` lies in, innermost first."""
    return sorted((p for p in lists if path.startswith(p + ".") or path == p),
                  key=len, reverse=True)


def _arrow(value: Any) -> Any:
    import pyarrow as pa  # type: ignore[import-untyped]

    if isinstance(value, Strings):
        return pa.LargeStringArray.from_buffers(
            len(value), pa.py_buffer(value.offsets.astype(np.int64)),
            pa.py_buffer(np.ascontiguousarray(value.values)))
    if isinstance(value, Ragged):
        return pa.LargeListArray.from_arrays(pa.array(value.offsets),
                                             pa.array(np.ascontiguousarray(value.values)))
    array = np.ascontiguousarray(value)
    if array.dtype.byteorder == ">":
        array = array.astype(array.dtype.newbyteorder("="))
    if array.ndim == 2:
        return pa.FixedSizeListArray.from_arrays(pa.array(array.reshape(-1)), array.shape[1])
    return pa.array(array)


def topic_frame(columns: Columns) -> pl.DataFrame:
    """The columns of one topic as a polars DataFrame, one row per message."""
    import polars as pl
    import pyarrow as pa

    arrays: dict[str, Any] = {
        "log_time_ns": pa.array(columns.log_time_ns),
        "stamp_ns": pa.array(columns.stamp_ns),
    }
    lists = list(columns.lists)
    for path, value in columns.fields.items():
        array = _arrow(value)
        for level in _enclosing(path, lists):
            offsets = columns.lists[level]
            array = pa.LargeListArray.from_arrays(pa.array(offsets), array)
        arrays[path] = array
    return cast("pl.DataFrame", pl.from_arrow(pa.table(arrays)))


def _flat(frame: pl.DataFrame) -> tuple[pl.DataFrame, list[str]]:
    """The frame as CSV can hold it: fixed-size lists one column per element, lists out."""
    import polars as pl

    keep: list[pl.Expr] = []
    dropped: list[str] = []
    for name, dtype in frame.schema.items():
        if isinstance(dtype, pl.Array):
            keep.extend(pl.col(name).arr.get(i).alias(f"{name}[{i}]")
                        for i in range(dtype.size))
        elif isinstance(dtype, pl.List):
            dropped.append(name)
        else:
            keep.append(pl.col(name))
    return frame.select(keep), dropped


def export_topic(rec: Recording, topic: str, out: Path, *, start_ns: int | None = None,
                 end_ns: int | None = None) -> tuple[int, list[str]]:
    """Write ``topic`` to ``out`` (``.parquet`` or ``.csv``); returns the rows written and,
    for CSV, the list columns left out."""
    fmt = FORMATS.get(out.suffix.lower())
    if fmt is None:
        raise OutputError(out, f"unknown table format {out.suffix or '(none)'!r} (expected "
                               f"{' or '.join(FORMATS)})")
    columns = rec.columns(topic, start_ns, end_ns)
    frame = topic_frame(columns)
    dropped: list[str] = []
    partial = prepare_file(out)
    try:
        if fmt == "parquet":
            frame.write_parquet(partial)
        else:
            flat, dropped = _flat(frame)
            flat.write_csv(partial)
        finish(partial, out)
    except OSError as err:
        raise OutputError(out, f"cannot write ({err.strerror or err})") from err
    finally:
        partial.unlink(missing_ok=True)
    return frame.height, dropped


@click.command()
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--topic", required=True, help="The topic to export.")
@click.option("--out", required=True, type=click.Path(path_type=Path),
              help="The table to write: .parquet or .csv.")
@click.option("--start", default=None, help="Start: seconds from the beginning, or @UNIX_SECONDS.")
@click.option("--end", default=None,
              help="End (exclusive): seconds from the beginning, or @UNIX_SECONDS.")
def export(paths: Sequence[Path], topic: str, out: Path, start: str | None,
           end: str | None) -> None:
    """Write one topic as a table (Parquet or CSV), one row per message, for pandas/polars.

    Columns: log_time_ns, stamp_ns and every field under its ROS path
    (pose.pose.position.x); CSV leaves variable-length fields out (named in a warning)."""
    if out.suffix.lower() not in FORMATS:
        raise click.UsageError(f"--out {out}: expected a .parquet or .csv file")
    resolved = {p.resolve() for p in paths}
    if out.resolve() in resolved:
        raise click.UsageError(f"--out {out} is an input; choose another name")
    with open_recording(list(paths)) as rec:
        rows, dropped = export_topic(rec, topic, out, start_ns=_parse_time(start, rec),
                                     end_ns=_parse_time(end, rec))
    if dropped:
        click.echo(f"{WARNING_PREFIX}CSV holds no lists: left out {', '.join(dropped)} "
                   "(write .parquet to keep them)", err=True)
    click.echo(f"wrote {rows} rows of {topic} into {out}", err=True)
