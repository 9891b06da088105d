"""The frames the app edits: per-frame clouds in the sensor frame, initial poses, ground truth.

A :class:`FrameSet` is built from a session folder (its keyframes) or directly from a reader
input (PCD/PLY folder, KITTI sequence) plus a poses file — the app then works on every scan.
Clouds stay in the sensor frame; the world view is always ``pose @ points``, so any pose
correction moves every point (and its label) with its frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.labels import LabelSet, builtin
from mapweave.types import Trajectory

log = logging.getLogger(__name__)


@dataclass
class FrameSet:
    """Frames of one agent: ``points[i]`` (N_i, 3) float32 in the sensor frame at ``poses[i]``."""

    agent: str
    stamps: np.ndarray
    poses: np.ndarray
    points: list[np.ndarray]
    intensity: list[np.ndarray]
    labels: list[np.ndarray] | None = None
    labelset: str | None = None
    ground_truth: Trajectory | None = None
    source: Path | None = None
    kind: str = "session"
    extra: dict = field(default_factory=dict)
    frame_agent: list[str] | None = None
    ground_truths: dict[str, Trajectory] = field(default_factory=dict)
    instances: list[np.ndarray] | None = None
    #: The raw ids the labels were read with, when the input's label set maps raw ids
    #: (SemanticKITTI): ``labels`` then holds ``raw_labelset``'s training ids.
    raw_labels: list[np.ndarray] | None = None
    raw_labelset: LabelSet | None = None

    def __post_init__(self) -> None:
        self.stamps = np.asarray(self.stamps, dtype=np.float64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        n = len(self.stamps)
        if len(self.poses) != n or len(self.points) != n or len(self.intensity) != n:
            raise InputError(
                f"frame set: {n} stamps, {len(self.poses)} poses, "
                f"{len(self.points)} clouds (must be equal)",
                field="frames",
            )
        if n == 0:
            raise InputError("frame set has no frames", field="frames")
        if self.frame_agent is None:
            self.frame_agent = [self.agent] * n
        if self.ground_truth is not None and not self.ground_truths:
            self.ground_truths = {self.agent: self.ground_truth}
        names = np.array(self.frame_agent)
        self.local_index = np.zeros(n, dtype=np.int64)
        for a in self.agents:
            sel = np.flatnonzero(names == a)
            self.local_index[sel] = np.arange(len(sel))

    def __len__(self) -> int:
        return len(self.stamps)

    @property
    def agents(self) -> list[str]:
        """Agent names in order of first appearance."""
        return list(dict.fromkeys(self.frame_agent))

    def frames_of(self, agent: str) -> np.ndarray:
        return np.flatnonzero(np.array(self.frame_agent) == agent)

    def frame_of_node(self, node: tuple[str, int]) -> int:
        return int(self.frames_of(node[0])[node[1]])

    @property
    def sizes(self) -> np.ndarray:
        return np.array([len(p) for p in self.points], dtype=np.int64)

    def read_raw_ids(self, ls: LabelSet) -> None:
        """Labels read as raw ids (SemanticKITTI's 10, 40, ...) become ``ls``'s training ids
        through its ``learning_map``; the raw ids are kept for the export
        (:func:`mapweave.io.semantickitti.export_semantickitti` writes them back). Called
        again with another set, it maps the kept raw ids anew."""
        if not ls.learning_map:
            raise InputError(
                f"the input's labels are raw ids; label set {ls.name!r} has no learning_map "
                "to read them (use semantickitti or a set with a learning_map)",
                field="--labelset",
            )
        if self.raw_labels is None:
            if self.labels is None:
                return
            self.raw_labels = self.labels
        self.labels = [ls.map_raw(r).astype(np.int32) for r in self.raw_labels]
        self.raw_labelset, self.labelset = ls, ls.name


def merge_frame_sets(sets: list[FrameSet]) -> FrameSet:
    """Several agents' frames as one set (each keeps its agent name; names must differ)."""
    if len(sets) == 1:
        return sets[0]
    names = [a for s in sets for a in s.agents]
    if len(set(names)) != len(names):
        raise InputError(f"agent names repeat across inputs ({', '.join(names)})", field="agent")
    gts = {a: t for s in sets for a, t in s.ground_truths.items()}

    def joined(attr: str) -> list | None:
        parts = [getattr(s, attr) for s in sets]
        return None if any(p is None for p in parts) else [x for p in parts for x in p]

    raw_set = sets[0].raw_labelset
    same_raw = all(s.raw_labelset == raw_set for s in sets)
    return FrameSet(
        sets[0].agent,
        np.concatenate([s.stamps for s in sets]),
        np.concatenate([s.poses for s in sets]),
        [p for s in sets for p in s.points],
        [i for s in sets for i in s.intensity],
        labels=joined("labels"),
        labelset=sets[0].labelset,
        source=sets[0].source,
        kind=sets[0].kind,
        frame_agent=[a for s in sets for a in s.frame_agent],
        ground_truths=gts,
        instances=joined("instances"),
        raw_labels=joined("raw_labels") if same_raw else None,
        raw_labelset=raw_set if same_raw else None,
    )


def load_frames(
    path: str | Path,
    *,
    poses: str | Path | None = None,
    every: int = 1,
    max_frames: int | None = None,
) -> FrameSet:
    """A session folder, or any reader input with poses (``poses`` file or the reader's own).

    ``every``: every n-th scan of a reader input (n >= 1, else an InputError naming it).
    """
    from mapweave.pipeline.session import is_session

    if every < 1:
        raise InputError(f"must be 1 or more (every n-th scan), got {every}", field="--every")
    path = Path(path)
    if is_session(path):
        return from_session(path)
    return from_reader(path, poses=poses, every=every, max_frames=max_frames)


def from_session(path: str | Path) -> FrameSet:
    """The keyframes of a session folder (docs/session_format.md) with their anchor poses."""
    from mapweave.pipeline.session import Session

    s = Session.load(path)
    pts, inten, stamps, poses = [], [], [], []
    for i, kf in enumerate(s.keyframes):
        c = s.keyframe_cloud(i)
        pts.append(np.asarray(c["points"], np.float32).reshape(-1, 3))
        inten.append(np.asarray(c.get("intensity", np.zeros(len(pts[-1]))), np.float32))
        stamps.append(float(kf["stamp"]))
        poses.append(np.asarray(kf["anchor"], float))
    gt = _session_gt(Path(path), s.agent)
    return FrameSet(
        s.agent,
        np.array(stamps),
        np.array(poses),
        pts,
        inten,
        labelset=s.manifest.get("labelset"),
        ground_truth=gt,
        source=Path(path),
    )


def _session_gt(path: Path, agent: str) -> Trajectory | None:
    from mapweave.io.trajectory import read_tum

    f = path / "agents" / agent / "gt.tum"
    return read_tum(f) if f.is_file() and f.stat().st_size else None


def from_reader(
    path: str | Path,
    *,
    poses: str | Path | None = None,
    every: int = 1,
    max_frames: int | None = None,
) -> FrameSet:
    """Scans of a reader input; poses from ``poses`` (TUM/KITTI) or the reader's ground truth.

    A KITTI poses file has one pose per scan (matched by index); a TUM file is matched by
    stamp to the nearest scan within 10 ms. Labels in the raw ids of the reader's label set
    (``point_labelset`` with a ``learning_map``: a SemanticKITTI sequence) are read through
    it (:meth:`FrameSet.read_raw_ids`).
    """
    from mapweave.io.registry import open_input

    reader = open_input(path)
    point_labelset = reader.point_labelset
    try:
        scans = [s for k, s in enumerate(reader.scans()) if k % max(every, 1) == 0]
        traj = _poses_for(reader, poses, path)
    finally:
        reader.close()
    if max_frames:
        scans = scans[:max_frames]
    T = _match_poses(scans, traj, Path(poses) if poses else Path(path))
    labels = instances = None
    if all(s.labels is not None for s in scans):
        labels = [np.asarray(s.labels, np.int32) for s in scans]
    if all(s.instances is not None for s in scans):
        instances = [np.asarray(s.instances, np.int32) for s in scans]
    frames = FrameSet(
        Path(path).name,
        np.array([s.stamp for s in scans]),
        T,
        [np.asarray(s.points, np.float32) for s in scans],
        [s.intensity if s.intensity is not None else np.zeros(len(s), np.float32) for s in scans],
        labels=labels,
        labelset=point_labelset if labels else None,
        ground_truth=None,
        source=Path(path),
        kind=reader.kind,
        instances=instances,
    )
    ls = _builtin_or_none(frames.labelset)
    if labels and ls is not None and ls.learning_map:
        frames.read_raw_ids(ls)
    return frames


def _builtin_or_none(name: str | None) -> LabelSet | None:
    """The built-in label set ``name`` (None for None or a name that is not built in: a
    mapweave export labelled with a user's YAML set, which ``--labelset`` can name)."""
    try:
        return builtin(name) if name else None
    except InputError:
        return None


def _poses_for(reader, poses, path) -> Trajectory:
    if poses is not None:
        from mapweave.io.trajectory import read_trajectory

        return read_trajectory(poses)
    gt = reader.ground_truth()
    if gt is None:
        raise InputError("no poses: pass a TUM/KITTI poses file (--poses)", path=path)
    return gt


def _match_poses(scans, traj: Trajectory, path: Path) -> np.ndarray:
    if (
        traj.child_frame_id == "lidar"
        and len(traj) >= max(s.index for s in scans) + 1
        and all(s.index >= 0 for s in scans)
        and not _is_tum(path)
    ):
        return traj.poses[[s.index for s in scans]]
    out = []
    for s in scans:
        j = int(np.argmin(np.abs(traj.stamps - s.stamp)))
        if abs(traj.stamps[j] - s.stamp) > 0.01:
            raise InputError(f"no pose within 10 ms of scan stamp {s.stamp:.3f}", path=path)
        out.append(traj.poses[j])
    return np.array(out)


def _is_tum(path: Path) -> bool:
    if not path.is_file():
        return False
    from mapweave.io.trajectory import detect_format

    return detect_format(path) == "tum"
