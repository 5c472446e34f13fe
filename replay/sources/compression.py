"""Decompression for every reader, in one place: zstd, lz4 (frame format) and bz2.

Chunks of ROS1 bags and MCAP files, message-compressed ROS2 bags and file-compressed storage
all come through here, so a damaged stream fails the same way everywhere: strict reading
(:func:`decompress`) raises :class:`~replay.errors.RecordingError` naming the file and the byte
offset, whatever the library raised (``ZstdError``, lz4's ``RuntimeError``, bz2's ``OSError``);
salvage (:func:`decompress_prefix`) keeps whatever the decompressor gives before the damage.

Memory is bounded by the data, not by what a header claims: a size field (the container's or
the compressed frame's own) is trusted for a one-shot allocation only when both agree and the
ratio is possible; anything else streams, stopping once the output passes the declared size.
"""

from __future__ import annotations

import bz2
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from replay.errors import RecordingError, brief

__all__ = ["KINDS", "Prefix", "decompress", "decompress_file", "decompress_prefix"]

Buffer = bytes | memoryview

KINDS = ("none", "zstd", "lz4", "bz2")
"""Compression names (``""`` is read as ``none``, as MCAP writes it)."""

_FEED = 1 << 14
"""Compressed bytes fed at a time when streaming (output arrives block by block)."""
_MAX_RATIO = 1 << 12
"""The most a one-shot allocation may exceed its compressed input (plus 1 MiB). Real chunks
compress far less; a size beyond this streams instead of being allocated up front."""


class _DamagedError(Exception):
    """The stream stops being decodable (internal; carries the library's message)."""


def _library_errors() -> tuple[type[BaseException], ...]:
    import zstandard

    return (zstandard.ZstdError, RuntimeError, OSError, ValueError, EOFError, LookupError)


def _plausible(size: int, compressed: int) -> bool:
    return 0 <= size <= compressed * _MAX_RATIO + (1 << 20)


def _one_shot(kind: str, data: Buffer, size: int | None) -> bytes | None:
    """The whole output in one call when the frame's and the caller's sizes agree."""
    if kind == "zstd":
        import zstandard

        claimed = zstandard.frame_content_size(data)
        if claimed < 0 or (size is not None and claimed != size):
            return None
        if not _plausible(claimed, len(data)):
            return None
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=claimed)
    if kind == "lz4":
        import lz4.frame

        claimed = int(lz4.frame.get_frame_info(data)["content_size"])
        if claimed <= 0 or (size is not None and claimed != size):
            return None
        if not _plausible(claimed, len(data)):
            return None
        return bytes(lz4.frame.decompress(data))
    return None


def _pieces(kind: str, data: Buffer) -> Iterator[bytes]:
    """Output block by block, feeding the input in small pieces; raises ``_DamagedError``."""
    errors = _library_errors()
    view = memoryview(data)
    feed: Callable[[Buffer], bytes]
    done: Callable[[], bool]
    if kind == "zstd":
        import zstandard

        zobj = zstandard.ZstdDecompressor().decompressobj()
        feed, done = zobj.decompress, lambda: bool(zobj.eof)
    elif kind == "lz4":
        import lz4.frame

        lobj = lz4.frame.LZ4FrameDecompressor()
        feed, done = lobj.decompress, lambda: bool(lobj.eof)
    elif kind == "bz2":
        bobj = bz2.BZ2Decompressor()
        feed, done = bobj.decompress, lambda: bool(bobj.eof)
    else:
        raise _DamagedError(f"unsupported compression {kind!r} (known: {', '.join(KINDS)})")
    try:
        for at in range(0, len(view), _FEED):
            if done():
                return
            out = feed(view[at : at + _FEED])
            if out:
                yield bytes(out)
    except errors as err:
        raise _DamagedError(brief(err)) from err
    if not done():
        raise _DamagedError("the compressed stream ends early")


def _stream(kind: str, data: Buffer, cap: int | None) -> tuple[bytes, str]:
    """Output until the damage, the end of the data or ``cap`` bytes; and why it stopped
    (``""`` when the stream ended cleanly)."""
    parts: list[bytes] = []
    total = 0
    reason = ""
    try:
        for piece in _pieces(kind, data):
            parts.append(piece)
            total += len(piece)
            if cap is not None and total > cap:
                reason = f"decompresses to more than the {cap} bytes its header gives"
                break
    except _DamagedError as err:
        reason = str(err)
    out = b"".join(parts)
    return (out[:cap] if cap is not None else out), reason


def _normal(kind: str) -> str:
    return "none" if kind in ("", "none") else kind


def decompress(
    kind: str, data: Buffer, *, size: int | None, path: str, offset: int | None,
    what: str = "chunk",
) -> Buffer:
    """All of ``data`` decompressed (``kind`` ``none`` returns it as it is).

    ``size`` is the decompressed size the container declares (``None`` where it declares
    none); output of another size is an error. Raises :class:`RecordingError` naming ``path``
    and ``offset`` (the record's byte offset) for any damage.
    """
    kind = _normal(kind)
    if kind not in KINDS:
        raise RecordingError(path, f"{what}: unsupported compression {kind!r} "
                                   f"(known: {', '.join(KINDS)})", offset=offset)
    if kind == "none":
        out: Buffer = data
    else:
        try:
            one = _one_shot(kind, data, size)
        except _library_errors() as err:
            raise RecordingError(path, f"{what}: damaged {kind} data ({brief(err)})",
                                 offset=offset) from err
        if one is None:
            one, reason = _stream(kind, data, size)
            if reason:
                raise RecordingError(path, f"{what}: damaged {kind} data ({reason})",
                                     offset=offset)
        out = one
    if size is not None and len(out) != size:
        raise RecordingError(
            path, f"{what}: {len(out)} bytes where its header gives {size} "
                  f"({'cut short' if len(out) < size else 'too long'})",
            offset=offset,
        )
    return out


@dataclass(frozen=True, slots=True)
class Prefix:
    """What salvage gets of a damaged stream."""

    data: Buffer
    reason: str
    """What stopped it; ``""`` when all of it decoded to the declared size."""
    ended: bool
    """True when the compressed stream itself is whole (only a size disagrees): the output
    is all there is, and ``size`` is what is damaged."""


def decompress_prefix(kind: str, data: Buffer, *, size: int | None) -> Prefix:
    """Salvage: as much of the output as decodes before the damage (uncompressed data: what
    is present, up to ``size``)."""
    kind = _normal(kind)
    if kind == "none":
        out: Buffer = data if size is None else data[:size]
        short = size is not None and len(out) < size
        return Prefix(out, f"{len(out)} of {size} bytes present" if short else "", False)
    if kind not in KINDS:
        return Prefix(b"", f"unsupported compression {kind!r}", False)
    out, reason = _stream(kind, data, size)
    if not reason and size is not None and len(out) != size:
        return Prefix(out, f"{len(out)} of {size} bytes decompress", True)
    return Prefix(out, reason, not reason)



def decompress_file(src: Path, dst: Path, *, salvage: bool) -> str:
    """A zstd-compressed file (a ROS2 bag's ``.zstd`` storage) decompressed into ``dst``;
    returns ``""``, or, salvaging, why the output stops early (what came before is kept)."""
    import zstandard

    try:
        with src.open("rb") as fin, dst.open("wb") as fout:
            reader = zstandard.ZstdDecompressor().stream_reader(fin, read_across_frames=True)
            while True:
                try:
                    piece = reader.read(1 << 20)
                except zstandard.ZstdError as err:
                    if not salvage:
                        raise RecordingError(src, f"damaged zstd data ({brief(err)})") from err
                    return f"damaged zstd data ({brief(err)})"
                if not piece:
                    return ""
                fout.write(piece)
    except OSError as err:
        raise RecordingError(src, f"cannot decompress ({err.strerror or err})") from err
