"""Where per-pixel class probabilities come from: a pluggable SegmentationSource.

A source turns a :class:`~mapweave.types.CameraFrame` into an (H, W, C) float32 map whose
pixels sum to one; the projection (:mod:`.projection`) reads it. :class:`LabelImageSource`
makes one from a ground-truth label image through a confusion model (tests, the simulator);
the ONNX segmenter (:class:`.image_segmenter.OnnxImageSegmenter`: the shipped ``urban`` model
or a user model with a label map) implements the same interface (``num_classes`` +
``probabilities``). Both are registered by name in :mod:`.source_registry`, whose
``source_from_config`` picks the one ``mapping.segmentation.source`` names.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod

import numpy as np

from mapweave.errors import InputError
from mapweave.types import CameraFrame

log = logging.getLogger(__name__)


class SegmentationSource(ABC):
    """Per-pixel class probabilities of a camera frame."""

    num_classes: int

    @abstractmethod
    def probabilities(self, frame: CameraFrame) -> np.ndarray:
        """(H, W, C) float32, each pixel's row summing to one. May be at a lower resolution
        than the image (the projection scales pixel positions)."""


class LabelImageSource(SegmentationSource):
    """A label image (H, W) of class ids turned into probabilities, with simulated errors.

    With probability ``error_rate`` a pixel's class is replaced by one drawn uniformly from the
    other classes; the reported class then gets ``confidence`` and the rest share
    ``1 - confidence`` equally. Pixels whose id is outside [0, C) (unlabelled, ignore ids) get
    uniform probabilities (no information). Noise is independent per pixel (optimistic: real
    segmentation errors come in blobs) and reproducible: frame ``i`` uses the seed
    ``(seed, i)`` (a running counter for frames without an index).
    """

    def __init__(
        self, num_classes: int, *, error_rate: float = 0.0, confidence: float = 0.7, seed: int = 0
    ):
        if num_classes < 2:
            raise InputError(f"need at least 2 classes, got {num_classes}", field="num_classes")
        if not 0 <= error_rate <= 1 or not 1.0 / num_classes <= confidence <= 1:
            raise InputError(
                f"error_rate must be in [0, 1] and confidence in [1/C, 1] (got "
                f"{error_rate}, {confidence})",
                field="segmentation",
            )
        self.num_classes = int(num_classes)
        self.error_rate, self.confidence, self.seed = float(error_rate), float(confidence), seed
        self._counter = 0
        C = self.num_classes
        table = np.full((C + 1, C), (1.0 - confidence) / (C - 1), dtype=np.float32)
        table[np.arange(C), np.arange(C)] = confidence
        table[C] = 1.0 / C
        self._table = table

    def reported_labels(self, labels: np.ndarray, index: int) -> np.ndarray:
        """The class each pixel reports after the confusion model (C = unknown)."""
        C = self.num_classes
        lab = np.asarray(labels).astype(np.int64)
        valid = (lab >= 0) & (lab < C)
        out = np.where(valid, lab, C)
        if self.error_rate > 0:
            rng = np.random.default_rng([self.seed & 0xFFFFFFFF, index & 0xFFFFFFFF])
            flip = valid & (rng.random(lab.shape) < self.error_rate)
            shift = rng.integers(1, C, size=int(flip.sum()))
            out[flip] = (lab[flip] + shift) % C
        return out

    def probabilities(self, frame: CameraFrame) -> np.ndarray:
        if frame.labels is None:
            raise InputError("camera frame has no label image", field="labels")
        labels = np.asarray(frame.labels)
        if labels.ndim != 2:
            raise InputError(
                f"label image must be (H, W), got shape {labels.shape}", field="labels"
            )
        index = frame.index if frame.index >= 0 else self._counter
        self._counter += 1
        return self._table[self.reported_labels(labels, index)]
