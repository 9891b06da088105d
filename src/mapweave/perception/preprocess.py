"""Image preprocessing before OCR and detection: Gaussian smoothing and histogram equalisation.

Paper 000 §3.2 applies "histogram equalization and Gaussian smoothing to enhance feature
visibility under varying environmental conditions". Here smoothing comes first (it removes the
sensor noise that equalisation would otherwise amplify in dark frames), then the lightness is
equalised: on colour images only the L channel of CIE LAB is changed, so hues are kept.

``clahe`` (contrast-limited adaptive equalisation) lifts dim or unevenly lit regions without
blowing out bright ones; ``global`` stretches the whole histogram at once (cheaper, but a bright
sky can leave a dark sign dark). Neither helps a well-exposed, sharp image: there equalisation
mostly changes nothing and smoothing slightly blurs small text, so the CLI offers
``--no-preprocess`` and the bench measures both ways.

**Smoothing is off by default** (``blur_sigma`` 0). On the simulated mission, whose sign
textures are area-sampled (anti-aliased, as a real lens and sensor do), the 0.8 px blur smeared
the ~10 px text of signs at 10-15 m: bench/bench_landmarks.py measured text-landmark recall
1/3 -> 2/3 (quick) and 1/7 -> 2/7 (full mission) and precision 4/6 -> 5/8 when it was turned
off, with the same keyframes. No bench here showed smoothing raising recall; it can only pay
where sensor noise is large against the stroke contrast of large text (set ``blur_sigma``
0.5-1.0 there and measure). CLAHE stays on.

Measured with the earlier default (CLAHE + sigma 0.8; bench/bench_perception.py, rapidocr
PP-OCRv6): on the real sign photos the defaults
read 19/19 of the obvious words against 18/19 without; on the ten ICDAR street photos text
detection recall is unchanged overall (11/21 regions either way: one gained, one lost); on
simulator-like dim frames (indoor light, capped auto-exposure, read noise) OCR already reads
every sign without it, so preprocessing adds nothing there but its cost (0.1 s per 1280x720
frame measured on the loaded 2-core machine). Global equalisation *hurts* on
dim, noisy frames (it stretches the noise with the text: 4/16 signs read vs 16/16 in a trial on
14 px text), which is why CLAHE is the default.
"""

from __future__ import annotations

import logging
from enum import StrEnum

import numpy as np

from mapweave.errors import InputError

log = logging.getLogger(__name__)


class Equalize(StrEnum):
    NONE = "none"
    CLAHE = "clahe"
    GLOBAL = "global"


def check_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """A uint8 HxW or HxWx3 array (RGB), or an InputError naming what is wrong."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise InputError(f"expected an HxW or HxWx3 image, got shape {img.shape}", field=name)
    if img.size == 0:
        raise InputError("image is empty", field=name)
    if img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.floating) and img.max(initial=0) <= 1.0:
            img = img * 255.0
        img = np.clip(img, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def to_gray(image: np.ndarray) -> np.ndarray:
    """HxW uint8 grey of an RGB (or already grey) image."""
    import cv2

    img = check_image(image)
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


class Preprocessor:
    """Smoothing then equalisation of the lightness; ``__call__`` maps an image to a new one.

    ``blur_sigma`` is the Gaussian sigma in pixels (0 turns smoothing off; the kernel spans
    +-3 sigma). ``clahe_clip`` and ``clahe_tiles`` are OpenCV's clip limit and tile grid size.
    The output has the input's shape and uint8 dtype.
    """

    def __init__(
        self,
        *,
        equalize: Equalize | str = Equalize.CLAHE,
        clahe_clip: float = 2.0,
        clahe_tiles: int = 8,
        blur_sigma: float = 0.0,
    ):
        self.equalize = Equalize(equalize)
        if clahe_clip <= 0 or clahe_tiles < 1 or blur_sigma < 0:
            raise InputError(
                "clahe_clip > 0, clahe_tiles >= 1 and blur_sigma >= 0 expected", field="preprocess"
            )
        self.clahe_clip = float(clahe_clip)
        self.clahe_tiles = int(clahe_tiles)
        self.blur_sigma = float(blur_sigma)
        self._clahe = None

    @classmethod
    def from_config(cls, cfg) -> Preprocessor:
        """From a :class:`mapweave.config.PreprocessConfig`."""
        return cls(
            equalize=cfg.equalize,
            clahe_clip=cfg.clahe_clip,
            clahe_tiles=cfg.clahe_tiles,
            blur_sigma=cfg.blur_sigma,
        )

    @property
    def is_identity(self) -> bool:
        return self.equalize is Equalize.NONE and self.blur_sigma == 0

    def __call__(self, image: np.ndarray) -> np.ndarray:
        img = check_image(image)
        img = self._smooth(img)
        if self.equalize is Equalize.NONE:
            return img
        if img.ndim == 2:
            return self._equalize_channel(img)
        return self._equalize_lightness(img)

    def _smooth(self, img: np.ndarray) -> np.ndarray:
        import cv2

        if self.blur_sigma <= 0:
            return img
        k = 2 * int(np.ceil(3 * self.blur_sigma)) + 1
        return cv2.GaussianBlur(img, (k, k), self.blur_sigma)

    def _equalize_lightness(self, rgb: np.ndarray) -> np.ndarray:
        import cv2

        lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB)
        lab[:, :, 0] = self._equalize_channel(np.ascontiguousarray(lab[:, :, 0]))
        return cv2.cvtColor(lab, cv2.COLOR_LAB2RGB)

    def _equalize_channel(self, channel: np.ndarray) -> np.ndarray:
        import cv2

        if self.equalize is Equalize.GLOBAL:
            return cv2.equalizeHist(channel)
        if self._clahe is None:
            self._clahe = cv2.createCLAHE(
                clipLimit=self.clahe_clip, tileGridSize=(self.clahe_tiles, self.clahe_tiles)
            )
        return self._clahe.apply(channel)
