"""Image crops of the regions for the reasoner, and a small dependency-free PNG encoder."""

from __future__ import annotations

import struct
import zlib

import numpy as np

#: Brightness kept outside the region inside its crop, so the region stands out.
DIM_OUTSIDE = 0.4


def encode_png(rgb: np.ndarray, level: int = 6) -> bytes:
    """``rgb`` (H, W, 3) uint8 -> PNG bytes (8-bit RGB, no filtering, zlib ``level``)."""
    h, w, _ = rgb.shape
    raw = np.zeros((h, 1 + 3 * w), dtype=np.uint8)
    raw[:, 1:] = np.ascontiguousarray(rgb, dtype=np.uint8).reshape(h, 3 * w)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw.tobytes(), level))
            + chunk(b"IEND", b""))


def crop_box(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int], pad_frac: float = 0.25,
             min_size_px: int = 48) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)`` around the pixels ``rows``/``cols``, padded by ``pad_frac`` of its size
    and grown to at least ``min_size_px`` a side, clipped to the image ``shape`` (H, W)."""
    h, w = shape
    y0, y1, x0, x1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    half_w = max((x1 - x0) * (1 + 2 * pad_frac), min_size_px) / 2
    half_h = max((y1 - y0) * (1 + 2 * pad_frac), min_size_px) / 2
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return (max(0, int(cx - half_w)), max(0, int(cy - half_h)), min(w, int(np.ceil(cx + half_w))),
            min(h, int(np.ceil(cy + half_h))))


def region_crop(rgb: np.ndarray, pixel_index: np.ndarray) -> np.ndarray:
    """The crop (h, w, 3) uint8 of ``rgb`` around the region's pixels ``pixel_index`` (M,) (flat),
    with the pixels outside the region dimmed to :data:`DIM_OUTSIDE`."""
    h, w = rgb.shape[:2]
    rows, cols = np.divmod(pixel_index, w)
    x0, y0, x1, y1 = crop_box(rows, cols, (h, w))
    inside = np.zeros((h, w), dtype=bool)
    inside[rows, cols] = True
    crop = rgb[y0:y1, x0:x1].astype(np.float32)
    crop[~inside[y0:y1, x0:x1]] *= DIM_OUTSIDE
    return crop.astype(np.uint8)
