"""The reader interface every input format implements, and what ``mapweave info`` prints.

A reader is opened on a path and streams time-ordered :class:`~mapweave.types.Scan`,
:class:`~mapweave.types.ImuBatch` and :class:`~mapweave.types.CameraFrame` objects; it never
loads a whole recording into memory. Readers of indexable formats (folders of files) also
support ``len()`` and ``reader[i]`` for scans.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from mapweave.io.sidecar import LabelImages, PointLabels, find_label_images, find_point_labels
from mapweave.types import CameraFrame, CameraModel, ImuBatch, Scan, Trajectory

Message = Scan | ImuBatch | CameraFrame


@dataclass
class StreamInfo:
    """One stream (a bag topic, or a folder of files) as ``mapweave info`` shows it."""

    name: str
    kind: str  # "lidar" | "imu" | "camera" | "camera_info" | "tf" | "labels" | "poses" | "other"
    msgtype: str = ""
    count: int = 0
    start: float | None = None
    end: float | None = None
    frame_id: str = ""
    fields: list[str] = field(default_factory=list)
    usable: bool = True
    note: str = ""

    @property
    def duration(self) -> float:
        if self.start is None or self.end is None:
            return 0.0
        return self.end - self.start

    @property
    def rate(self) -> float:
        d = self.duration
        return (self.count - 1) / d if d > 0 and self.count > 1 else 0.0


@dataclass
class InputInfo:
    """What an input holds."""

    path: Path
    kind: str
    streams: list[StreamInfo] = field(default_factory=list)
    calibration: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def duration(self) -> float:
        starts = [s.start for s in self.streams if s.start is not None]
        ends = [s.end for s in self.streams if s.end is not None]
        return (max(ends) - min(starts)) if starts and ends else 0.0

    def to_dict(self) -> dict:
        return {
            "path": str(self.path),
            "kind": self.kind,
            "duration": self.duration,
            "streams": [
                {**{k: v for k, v in s.__dict__.items()}, "rate": s.rate, "duration": s.duration}
                for s in self.streams
            ],
            "calibration": self.calibration,
            "notes": self.notes,
        }


class Reader:
    """Base class of all readers. Subclasses set ``kind`` and implement ``messages``.

    The methods below are everything :class:`mapweave.pipeline.agent.AgentPipeline` asks of
    a reader; each has a default for the formats that lack it (no stream, no calibration, no
    ground truth), so the pipeline calls them on any reader without probing for them.
    """

    kind: ClassVar[str] = "abstract"
    #: The label set of the per-point labels the scans carry (``Scan.labels``), when the
    #: format fixes it (a SemanticKITTI sequence: raw ``semantickitti`` ids); None = unknown.
    point_labelset: str | None = None
    #: Whether the reader takes the topic options (``lidar_topic``, ``imu_topic``,
    #: ``camera_topic``, ``camera_info_topic``): only bags have topics to choose.
    takes_topics: ClassVar[bool] = False
    #: Whether the reader takes the stamp options (``rate``: scans per second, ``poses``: a
    #: poses file whose stamps the scans take): only point-file folders lack stamps of their own.
    takes_stamps: ClassVar[bool] = False

    def __init__(self, path: str | Path):
        self.path = Path(path)

    # -- streaming -----------------------------------------------------------------------
    def messages(self, kinds: tuple[str, ...] | None = None) -> Iterator[Message]:
        """All messages in time order. ``kinds`` (``"lidar"``, ``"imu"``, ``"camera"``) names
        the streams wanted; a reader that reads all streams at once may ignore it (its
        consumer drops what it does not use), a bag reads only those topics."""
        raise NotImplementedError

    def __iter__(self) -> Iterator[Message]:
        return self.messages()

    def scans(self) -> Iterator[Scan]:
        for m in self.messages():
            if isinstance(m, Scan):
                yield m

    def frame_count(self) -> int | None:
        """The number of scans when the format knows it without reading (a folder of
        files), else None (a bag: known only once streamed)."""
        return None

    def require_lidar(self) -> None:
        """Raise InputError naming the input when it holds no usable LiDAR stream; readers of
        formats that are LiDAR scans by construction have nothing to check."""

    # -- metadata ------------------------------------------------------------------------
    def info(self) -> InputInfo:
        raise NotImplementedError

    def ground_truth(self) -> Trajectory | None:
        """Ground-truth LiDAR poses when the input carries them (KITTI poses.txt, ...)."""
        return None

    def camera_model(self) -> CameraModel | None:
        """Camera intrinsics and T_cam_lidar when the input carries them."""
        return None

    def image_topic(self) -> str | None:
        """The name of the camera stream the pipeline maps with (a bag's image topic), None
        when there is none or the choice is ambiguous; see :meth:`has_camera`."""
        return None

    def has_camera(self) -> bool:
        """Whether the input has a camera stream for semantics and landmarks (a bag with one
        image topic). Formats whose images are not a stream synchronised with the scans
        (KITTI object frames) say False: their maps are built without camera classes."""
        return bool(self.image_topic())

    def label_images(self) -> LabelImages | None:
        """Class images per camera frame shipped with the input (the simulator's
        ``label_images.npz`` in or beside it: :mod:`mapweave.io.sidecar`), or None; the
        ``labels`` segmentation source reads them."""
        return find_label_images(self.path)

    def point_labels(self) -> PointLabels | None:
        """Per-point class ids of every scan shipped beside the input (the simulator's
        ``labels.npz``: its PointCloud2 has no ``label`` field, as a real LiDAR's), or None;
        the ``labels`` point source reads them for scans without labels of their own."""
        return find_point_labels(self.path)

    def static_transform(self, parent: str, child: str) -> np.ndarray | None:
        """4x4 ``T_parent_child`` from the input's static calibration (a bag's tf_static), or
        None when the input has none or lacks one of the frames."""
        return None

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
