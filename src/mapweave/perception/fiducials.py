"""Fiducial markers (ArUco, AprilTag) through OpenCV's ``cv2.aruco``.

A marker found is a :class:`~mapweave.perception.detection.Detection` whose ``class_name`` is
``"<family>:<id>"`` (e.g. ``"tag36h11:7"``), ``class_id`` the marker id, ``polygon`` its four
corners (OpenCV order: top-left, top-right, bottom-right, bottom-left of the marker) and
``score`` 1.0 (OpenCV's decoder has no confidence: a marker either decodes with its bit-error
budget or is rejected).
"""

from __future__ import annotations

import logging

import numpy as np

from mapweave.errors import MapweaveError
from mapweave.perception.detection import Detection, Detector
from mapweave.perception.preprocess import to_gray

log = logging.getLogger(__name__)


def _family(dictionary: str) -> str:
    name = dictionary.removeprefix("DICT_").lower()
    return name.removeprefix("apriltag_").replace("_", "")


def get_dictionary(name: str):
    """The OpenCV predefined dictionary ``name`` (e.g. DICT_4X4_50, DICT_APRILTAG_36h11)."""
    import cv2

    key = name if name.startswith("DICT_") else f"DICT_{name}"
    known = {k.upper(): k for k in dir(cv2.aruco) if k.startswith("DICT_")}
    attr = known.get(key.upper())
    if attr is None:
        raise MapweaveError(
            f"unknown marker dictionary {name!r}; expected one of "
            f"{', '.join(sorted(known.values()))}"
        )
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, attr)), attr


class FiducialDetector(Detector):
    """ArUco / AprilTag markers of one dictionary; ``refine`` adds sub-pixel corner refinement."""

    def __init__(self, dictionary: str = "DICT_APRILTAG_36h11", *, refine: bool = True):
        import cv2

        self._dict, self.dictionary = get_dictionary(dictionary)
        self.family = _family(self.dictionary)
        params = cv2.aruco.DetectorParameters()
        if refine:
            params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(self._dict, params)

    @classmethod
    def from_config(cls, cfg) -> FiducialDetector:
        """From a :class:`mapweave.config.DetectorConfig` whose ``fiducials`` is set."""
        if not cfg.fiducials:
            raise MapweaveError("no fiducial dictionary configured (detector.fiducials)")
        return cls(cfg.fiducials)

    def detect(self, image: np.ndarray) -> list[Detection]:
        corners, ids, _rejected = self._detector.detectMarkers(to_gray(image))
        if ids is None:
            return []
        out = []
        for c, i in zip(corners, ids.ravel(), strict=True):
            poly = np.asarray(c, dtype=np.float32).reshape(4, 2)
            box = (
                float(poly[:, 0].min()),
                float(poly[:, 1].min()),
                float(poly[:, 0].max()),
                float(poly[:, 1].max()),
            )
            out.append(Detection(f"{self.family}:{int(i)}", 1.0, box, int(i), poly))
        log.debug("%d %s markers", len(out), self.family)
        return out
