"""Image files read from the user: size checked from the header before anything is decoded.

A 20000 x 20000 PNG is a few kilobytes on disk and 1.2 GB as RGB (several GB while decoding),
so every image mapweave reads from a user's file goes through :func:`read_image_rgb`, which
refuses more than :data:`MAX_IMAGE_PIXELS` from the file's header alone (Pillow's lazy open
reads the size without decoding), then decodes with OpenCV as before.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from mapweave.errors import InputError

#: Largest image read from a file: 50 megapixels (about 150 MB as 8-bit RGB; an 8K frame is
#: 33). Larger images are refused, not downscaled: text and markers would silently shrink.
MAX_IMAGE_PIXELS = 50_000_000


def image_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) from the file's header, without decoding the pixels.

    None when Pillow does not know the format (OpenCV may still read it). An image beyond
    Pillow's decompression-bomb limit (about 179 megapixels, above any limit mapweave uses)
    is an InputError naming the file.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as im:
                return int(im.size[0]), int(im.size[1])
    except Image.DecompressionBombError as e:
        pixels = re.search(r"\((\d+) pixels\)", str(e))
        what = f"{int(pixels.group(1)) / 1e6:.1f} megapixels" if pixels else "too many pixels"
        raise InputError(
            f"image is {what}, above mapweave's limit of {MAX_IMAGE_PIXELS / 1e6:g} "
            "megapixels; downscale it first (nothing was decoded)",
            path=path,
            field="size",
        ) from None
    except (UnidentifiedImageError, OSError, ValueError):
        return None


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
