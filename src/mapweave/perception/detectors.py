"""The configured detectors of an agent: its object-detection model and its fiducial markers.

A factory above both kinds (:mod:`mapweave.perception.detection`'s ONNX/builtin models and
:mod:`mapweave.perception.fiducials`, which builds on the detection interface), so that neither
module needs the other's implementation: the two would otherwise import each other.
"""

from __future__ import annotations

from mapweave.perception.detection import Detector, make_detector
from mapweave.perception.fiducials import FiducialDetector


def detectors_from_config(d) -> list[tuple[str, Detector]]:
    """The configured detectors as (stage name, detector): the ONNX/builtin model when
    ``d.model`` is set, then fiducials when ``d.fiducials`` is set (a ``DetectorConfig``)."""
    out: list[tuple[str, Detector]] = []
    if d.model:
        detector = make_detector(
            d.model,
            d.classes,
            min_score=d.min_score,
            nms_iou=d.nms_iou,
            layout=d.layout,
            input_size=d.input_size,
            threads=d.threads,
        )
        out.append(("detector", detector))
    if d.fiducials:
        out.append(("fiducials", FiducialDetector.from_config(d)))
    return out
