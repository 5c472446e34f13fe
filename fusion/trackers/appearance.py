"""Appearance vectors for the DeepSORT family, in the issue's order of preference:

1. embeddings carried by the recording — ``std_msgs/msg/Float32MultiArray``, an ``N × D``
   matrix in the order of the frame's detections (``layout.dim[0]`` the detections,
   ``dim[1]`` the embedding), or an ``(N, D)`` array;
2. a built-in crop embedding of the camera image (``sensor_msgs`` ``CompressedImage`` or
   ``Image``), no weights: an HSV colour histogram (8 × 4 × 4 bins) and a HOG descriptor of the
   crop resized to 32 × 64 pixels (9 orientations, 8-pixel cells, 16-pixel blocks), each scaled
   to unit length, concatenated (884 values);
3. a user's TorchScript re-identification model (``torch.jit.load``): crops resized to
   ``input_hw`` (default 256 × 128), RGB, ImageNet mean/std, batch in, one row per crop out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fusion.errors import FusionError, ModelError

__all__ = ["CropEmbedder", "TorchScriptEmbedder", "embeddings_of", "hog_descriptor", "image_of"]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]


def embeddings_of(value: Any) -> F32:
    """``(N, D)`` float32 from a ``Float32MultiArray`` message or an array."""
    data = getattr(value, "data", value)
    if hasattr(data, "layout"):
        dims = list(data.layout.dim)
        flat = np.asarray(data.data, dtype=np.float32).reshape(-1)
        if len(dims) != 2:
            raise FusionError(f"embeddings: expected a 2-D layout (detections × embedding), "
                              f"got {len(dims)} dimensions")
        n, d = int(dims[0].size), int(dims[1].size)
        offset = int(getattr(data.layout, "data_offset", 0))
        if flat.size - offset != n * d:
            raise FusionError(f"embeddings: layout says {n} × {d} but holds {flat.size - offset} "
                              "values")
        return flat[offset:offset + n * d].reshape(n, d)
    arr = np.asarray(data, dtype=np.float32)
    if arr.ndim != 2:
        raise FusionError(f"embeddings: expected an (N, D) array, got shape {arr.shape}")
    return arr


def image_of(value: Any) -> U8:
    """An RGB ``(H, W, 3)`` uint8 image from a ``CompressedImage`` or ``Image`` message."""
    import cv2

    data = getattr(value, "data", value)
    msgtype = str(getattr(value, "msgtype", ""))
    if msgtype.endswith("CompressedImage") or hasattr(data, "format"):
        buf = np.frombuffer(bytes(data.data), dtype=np.uint8)
        bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if bgr is None:
            raise FusionError(f"image: cannot decode the {getattr(data, 'format', '?')} image")
        return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)
    enc = str(getattr(data, "encoding", "")).lower()
    h, w = int(data.height), int(data.width)
    raw = np.frombuffer(bytes(data.data), dtype=np.uint8)
    step = int(getattr(data, "step", 0)) or raw.size // max(1, h)
    rows = raw[: h * step].reshape(h, step)
    if enc in ("rgb8", "bgr8"):
        img = rows[:, : w * 3].reshape(h, w, 3)
        return np.ascontiguousarray(img[..., ::-1] if enc == "bgr8" else img)
    if enc in ("mono8", "8uc1"):
        g = rows[:, :w]
        return np.repeat(g[:, :, np.newaxis], 3, axis=2)
    raise FusionError(f"image: unsupported encoding {enc!r} (rgb8, bgr8, mono8)")


def _crops(image: U8, boxes_xyxy: F64) -> list[U8 | None]:
    h, w = image.shape[:2]
    out: list[U8 | None] = []
    for x1, y1, x2, y2 in np.asarray(boxes_xyxy, dtype=np.float64):
        a, b = max(0, int(np.floor(x1))), max(0, int(np.floor(y1)))
        c, d = min(w, int(np.ceil(x2))), min(h, int(np.ceil(y2)))
        out.append(image[b:d, a:c] if c - a >= 2 and d - b >= 2 else None)
    return out


def hog_descriptor(grey: npt.NDArray[np.float32], *, cell: int = 8, bins: int = 9) -> F32:
    """Dalal–Triggs HOG of a grey image: unsigned gradient orientations in ``bins`` bins per
    ``cell × cell`` cell (magnitude-weighted), blocks of 2 × 2 cells at a one-cell stride,
    L2-Hys normalised (clipped at 0.2). 756 values for 32 × 64 pixels."""
    gy, gx = np.gradient(grey)
    mag = np.hypot(gx, gy)
    ang = np.mod(np.arctan2(gy, gx), np.pi)
    b = np.minimum((ang / np.pi * bins).astype(np.int64), bins - 1)
    h, w = grey.shape
    ch, cw = h // cell, w // cell
    cell_idx = (np.arange(ch * cell)[:, np.newaxis] // cell) * cw + (
        np.arange(cw * cell)[np.newaxis, :] // cell)
    flat = cell_idx * bins + b[: ch * cell, : cw * cell]
    hist = np.bincount(flat.reshape(-1), weights=mag[: ch * cell, : cw * cell].reshape(-1),
                       minlength=ch * cw * bins).reshape(ch, cw, bins)
    blocks = np.concatenate([hist[:-1, :-1], hist[1:, :-1], hist[:-1, 1:], hist[1:, 1:]],
                            axis=2).reshape(-1, 4 * bins)
    blocks = blocks / np.sqrt(np.sum(blocks**2, axis=1, keepdims=True) + 1e-6)
    blocks = np.minimum(blocks, 0.2)
    blocks = blocks / np.sqrt(np.sum(blocks**2, axis=1, keepdims=True) + 1e-6)
    return np.asarray(blocks.reshape(-1), dtype=np.float32)


class CropEmbedder:
    """The built-in colour-histogram + HOG embedding of each box's crop (884 values)."""

    dim = 128 + 756

    def __call__(self, image: U8, boxes_xyxy: F64) -> F32:
        import cv2

        out = np.zeros((boxes_xyxy.shape[0], self.dim), np.float32)
        for i, crop in enumerate(_crops(image, boxes_xyxy)):
            if crop is None:
                continue
            hsv = cv2.cvtColor(np.ascontiguousarray(crop), cv2.COLOR_RGB2HSV)
            hist = cv2.calcHist([hsv], [0, 1, 2], None, [8, 4, 4], [0, 180, 0, 256, 0, 256])
            grey = cv2.cvtColor(cv2.resize(crop, (32, 64)), cv2.COLOR_RGB2GRAY)
            hog = hog_descriptor(grey.astype(np.float32))
            parts = [np.asarray(hist, np.float32).reshape(-1), np.asarray(hog, np.float32)]
            out[i] = np.concatenate([p / max(float(np.linalg.norm(p)), 1e-12) for p in parts])
        return out / np.float32(np.sqrt(2.0))


class TorchScriptEmbedder:
    """A user's TorchScript re-identification model (CPU)."""

    def __init__(self, path: str | Path, *, module: str,
                 input_hw: tuple[int, int] = (256, 128)) -> None:
        p = Path(path)
        if not p.is_file():
            raise ModelError(f"module {module!r}: re-identification model {p} does not exist")
        try:
            import torch
        except ImportError as err:
            raise ModelError(f"module {module!r}: a TorchScript model needs torch "
                             f"({err})") from err
        try:
            self.model = torch.jit.load(str(p), map_location="cpu").eval()  # type: ignore[no-untyped-call]
        except (RuntimeError, ValueError) as err:
            raise ModelError(f"module {module!r}: {p} is not a TorchScript model "
                             f"({err})") from err
        self.input_hw = input_hw
        self.module = module

    def __call__(self, image: U8, boxes_xyxy: F64) -> F32:
        import cv2
        import torch

        h, w = self.input_hw
        mean = np.array([0.485, 0.456, 0.406], np.float32)
        std = np.array([0.229, 0.224, 0.225], np.float32)
        batch = np.zeros((boxes_xyxy.shape[0], 3, h, w), np.float32)
        for i, crop in enumerate(_crops(image, boxes_xyxy)):
            if crop is None:
                continue
            x = cv2.resize(crop, (w, h)).astype(np.float32) / 255.0
            batch[i] = ((x - mean) / std).transpose(2, 0, 1)
        if batch.shape[0] == 0:
            return np.zeros((0, 0), np.float32)
        try:
            with torch.no_grad():
                out = self.model(torch.from_numpy(batch))
        except RuntimeError as err:
            raise ModelError(f"module {self.module!r}: the re-identification model failed on "
                             f"a {tuple(batch.shape)} batch ({err})") from err
        return np.asarray(out.detach().cpu().numpy(), np.float32).reshape(batch.shape[0], -1)
