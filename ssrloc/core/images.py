"""Reading image files the same careful way everywhere (dataset frames, map crops, place-recognition images):
the size is checked before the pixels are decoded, and every failure names the file."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from .errors import DatasetError

MAX_IMAGE_PIXELS = 50_000_000  # larger images are refused before decoding (decompression bombs)


def read_image(path: Path, what: str = "image", shape: tuple[int, int] | None = None, sixteen_bit: bool = False,
               rgb: bool = False, error=DatasetError) -> np.ndarray:
    """Decode one image file. shape: the (H, W) it must have; sixteen_bit: it must be a 16-bit unsigned PNG;
    rgb: converted to (H, W, 3) uint8. `error`: the exception class to raise (naming the file)."""
    from PIL import Image

    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {what} file not found")
    try:
        with Image.open(path) as im:
            w, h = im.size
            if w * h > MAX_IMAGE_PIXELS:
                raise error(f"{path}: {w}x{h} pixels is more than the {MAX_IMAGE_PIXELS} an image may have")
            if shape is not None and (h, w) != tuple(shape):
                raise error(f"{path}: {what} image is {w}x{h}, the camera says {shape[1]}x{shape[0]}")
            if sixteen_bit and (im.mode not in ("I;16", "I;16B", "I;16L") or im.format != "PNG"):
                raise error(f"{path}: {what} must be a 16-bit unsigned PNG, got {im.format} mode {im.mode!r}")
            return np.asarray(im.convert("RGB") if rgb else im)
    except error:
        raise
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as e:
        raise error(f"{path}: unreadable {what} image ({type(e).__name__}: {str(e)[:80]})") from None


_PNG_COLOUR = {1: 0, 3: 2, 4: 6}  # channels -> PNG colour type (grey, RGB, RGBA)


def png_bytes(image: np.ndarray, level: int = 1) -> bytes:
    """A lossless PNG of an (H, W) or (H, W, 3|4) uint8 or uint16 image: every row filtered "Up" (the byte above
    subtracted), one zlib stream at `level`. Any PNG reader decodes the same pixels; on rendered frames it is as
    small as Pillow's adaptive per-row filter choice at level 1 (within 5 %) and 2.2-2.6x faster to write
    (benchmarks/bench_render.py): choosing the filter was most of Pillow's time."""
    a = np.asarray(image)
    if a.dtype.kind != "u" or a.dtype.itemsize > 2 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in _PNG_COLOUR) \
            or a.size == 0:
        raise ValueError(f"png_bytes: an (H, W) or (H, W, 3|4) uint8/uint16 image, got {a.dtype} {a.shape}")
    h, w = a.shape[:2]
    rows = np.ascontiguousarray(a.astype(a.dtype.newbyteorder(">"), copy=False)).view(np.uint8).reshape(h, -1)
    body = np.empty((h, rows.shape[1] + 1), np.uint8)
    body[:, 0] = 2  # filter type Up
    body[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=body[1:, 1:])  # modulo 256, as PNG's filter arithmetic

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    header = struct.pack(">IIBBBBB", w, h, 8 * a.dtype.itemsize, _PNG_COLOUR[1 if a.ndim == 2 else a.shape[2]], 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(body.tobytes(), level)) \
        + chunk(b"IEND", b"")
