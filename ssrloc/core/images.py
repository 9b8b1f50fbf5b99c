"""Reading image files the same careful way everywhere (dataset frames, map crops, place-recognition images):
the size is checked before the pixels are decoded, and every failure names the file."""

from __future__ import annotations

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
