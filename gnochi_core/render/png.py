"""PNG writing with zlib and struct: no PIL needed."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from gnochi_core.util.files import atomic_write_bytes

SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return (
        struct.pack(">I", len(data))
        + kind
        + data
        + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    )


def png_bytes(image: np.ndarray, level: int = 6) -> bytes:
    """Encode an (H, W, 3) RGB or (H, W, 4) RGBA or (H, W) grey uint8 image as PNG bytes.

    Float images in 0..1 are scaled to 0..255."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        if not np.issubdtype(img.dtype, np.floating):
            raise ValueError(f"image must be uint8 or float 0..1, got {img.dtype}")
        img = np.round(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3 or img.shape[2] not in (1, 3, 4) or img.shape[0] < 1 or img.shape[1] < 1:
        raise ValueError(f"image must be (H, W), (H, W, 3) or (H, W, 4), got {img.shape}")
    h, w, c = img.shape
    color_type = {1: 0, 3: 2, 4: 6}[c]
    rows = np.empty((h, 1 + w * c), dtype=np.uint8)
    rows[:, 0] = 1  # filter "Sub": each byte minus the one a pixel to the left
    flat = img.reshape(h, w * c).astype(np.int16)
    diff = flat.copy()
    diff[:, c:] -= flat[:, :-c]
    rows[:, 1:] = (diff & 0xFF).astype(np.uint8)
    header = struct.pack(">IIBBBBB", w, h, 8, color_type, 0, 0, 0)
    return b"".join(
        [
            SIGNATURE,
            _chunk(b"IHDR", header),
            _chunk(b"IDAT", zlib.compress(rows.tobytes(), level)),
            _chunk(b"IEND", b""),
        ]
    )


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write `image` ((H, W, 3) uint8 RGB, see `png_bytes`) to `path` atomically."""
    return atomic_write_bytes(path, png_bytes(image))
