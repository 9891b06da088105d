"""Image files read from the user: size checked from the header before anything is decoded.

A 20000 x 20000 PNG is a few kilobytes on disk and 1.2 GB as RGB (several GB while decoding),
so every image mapweave reads from a user's file goes through :func:`read_image_rgb`, which
refuses more than :data:`MAX_IMAGE_PIXELS` from the file's header alone (Pillow's lazy open
reads the size without decoding), then decodes with OpenCV as before.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import BinaryIO

import numpy as np

from mapweave.errors import InputError

#: Largest image read from a file: 50 megapixels (about 150 MB as 8-bit RGB; an 8K frame is
#: 33). Larger images are refused, not downscaled: text and markers would silently shrink.
MAX_IMAGE_PIXELS = 50_000_000


#: Pillow's decompression-bomb limit is switched off while reading a header only (the size
#: is what is wanted, and :func:`check_pixels` applies mapweave's own, lower limit).
_PIL_LIMIT_LOCK = threading.Lock()


def image_size(path: str | Path | BinaryIO) -> tuple[int, int] | None:
    """(width, height) from the header of a file (or of encoded bytes in a file object),
    without decoding the pixels.

    None when Pillow does not know the format or cannot parse the header (OpenCV may still
    read it).
    """
    from PIL import Image, UnidentifiedImageError

    with _PIL_LIMIT_LOCK:
        limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None
        try:
            with Image.open(path) as im:
                return int(im.size[0]), int(im.size[1])
        except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
            return None
        finally:
            Image.MAX_IMAGE_PIXELS = limit


def check_pixels(width: int, height: int, path: str | Path, max_pixels: int) -> None:
    """InputError naming ``path`` when ``width * height`` is above ``max_pixels``."""
    if width * height > max_pixels:
        raise InputError(
            f"image is {width}x{height} = {width * height / 1e6:.1f} megapixels, above "
            f"mapweave's limit of {max_pixels / 1e6:g} megapixels; downscale it first",
            path=path,
            field="size",
        )


def read_image_rgb(path: str | Path, *, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB.

    Guarantees: an InputError naming the file when it is missing, a folder, larger than
    ``max_pixels`` (checked from the header before decoding when Pillow knows the format,
    else right after OpenCV decoded it) or not decodable.
    """
    import cv2

    path = Path(path)
    if path.is_dir():
        raise InputError(
            "is a folder; expected an image file (jpg, png, ...): pass the images, "
            "e.g. FOLDER/*.png",
            path=path,
        )
    if not path.is_file():
        raise InputError("image file not found", path=path)
    size = image_size(path)
    if size is not None:
        check_pixels(*size, path, max_pixels)
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError("not an image OpenCV can read", path=path)
    check_pixels(img.shape[1], img.shape[0], path, max_pixels)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
