"""Text sign textures rendered with OpenCV (real glyphs, so OCR can read them in the images)."""

from __future__ import annotations

import cv2
import numpy as np

# (background RGB, text RGB, border RGB) per sign kind
STYLES: dict[str, tuple[tuple[int, int, int], ...]] = {
    "street_name": ((20, 110, 60), (255, 255, 255), (255, 255, 255)),
    "house_number": ((25, 60, 150), (255, 255, 255), (255, 255, 255)),
    "shop": ((240, 230, 200), (30, 30, 30), (120, 40, 20)),
    "stop": ((200, 20, 25), (255, 255, 255), (255, 255, 255)),
    "speed": ((250, 250, 250), (10, 10, 10), (210, 20, 25)),
    "notice": ((250, 250, 250), (20, 20, 20), (20, 20, 20)),
}
PX_PER_M = 200


def text_texture(text: str, kind: str, width_m: float, height_m: float) -> np.ndarray:
    """An RGB uint8 image of ``text`` on a plate of ``width_m`` x ``height_m`` metres.

    The text is fitted to ~80 % of the plate (Hershey simplex, bold), centred, with a border.
    """
    bg, fg, border = STYLES.get(kind, STYLES["notice"])
    w = max(16, int(round(width_m * PX_PER_M)))
    h = max(16, int(round(height_m * PX_PER_M)))
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[:] = bg
    bw = max(2, h // 14)
    cv2.rectangle(img, (bw // 2, bw // 2), (w - 1 - bw // 2, h - 1 - bw // 2), border, bw)
    font = cv2.FONT_HERSHEY_SIMPLEX
    thick = max(2, h // 12)
    (tw, th), _ = cv2.getTextSize(text, font, 1.0, thick)
    scale = min(0.8 * w / max(tw, 1), 0.62 * h / max(th, 1))
    thick = max(2, int(round(thick * scale * 0.6)))
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    org = ((w - tw) // 2, (h + th) // 2)
    cv2.putText(img, text, org, font, scale, fg, thick, cv2.LINE_AA)
    return img
