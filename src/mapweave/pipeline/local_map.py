"""One agent's local map: what :class:`~mapweave.pipeline.agent.AgentPipeline` produces, a
session folder stores (:mod:`mapweave.pipeline.session`) and the mission fuses.

A :class:`LocalMap` is plain data: the trajectory of every scan, the keyframes (pose, cloud,
landmarks), the keyframes' semantic submaps, the merged landmarks, the odometry's per-frame
diagnostics and what the run counted and timed. A map just built holds everything in memory;
one loaded from a session (:func:`mapweave.pipeline.session.load_local_map`) keeps its session
(:class:`MapStore`) and reads the keyframe clouds and the diagnostics from it when asked:
its keyframes carry their poses only (``scan`` None, no per-keyframe landmarks) and its
``diagnostics`` list is empty (:meth:`LocalMap.diagnostic_rows` reads the file).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from mapweave.errors import InputError
from mapweave.geometry import inv, transform_points
from mapweave.odometry.result import flagged_frames
from mapweave.types import Keyframe, Landmark, Trajectory

log = logging.getLogger(__name__)

#: The per-frame odometry diagnostics a session stores (diagnostics.json ``frames``), in order;
#: each row also gets ``weak_direction`` (a list, or None).
DIAGNOSTIC_KEYS = (
    "index",
    "stamp",
    "mode",
    "n_points",
    "n_far",
    "inliers",
    "iterations",
    "degenerate",
    "trans_ratio",
    "rot_ratio",
    "imu_gap",
    "lost",
    "fitness_before",
    "fitness",
    "failed",
    "recovered",
    "recovery_method",
    "recovery_tries",
    "jump_deg",
    "time_s",
    "notes",
)


class MapStore(Protocol):
    """Where a loaded local map reads its big parts on demand (a session folder)."""

    path: Path

    def keyframe_cloud(self, i: int) -> dict[str, np.ndarray]:
        """The ``i``-th keyframe's stored arrays (``points``, ``intensity``, ...)."""
        ...

    def diagnostics(self) -> list[dict] | None:
        """The per-frame diagnostics rows, None when the store has none."""
        ...


@dataclass
class LocalMap:
    """One agent's run (see the module doc). ``keyframes[i].index == i``; ``keyframe_frames[i]``
    is keyframe ``i``'s index into ``trajectory``; ``submaps`` is the
    :class:`~mapweave.mapping.submaps.SubmapCollection` (None when the run did not map)."""

    agent: str
    input_path: Path
    kind: str
    trajectory: Trajectory
    keyframes: list[Keyframe]
    keyframe_frames: list[int]
    submaps: object | None  # mapping.submaps.SubmapCollection
    landmarks: list[Landmark]
    diagnostics: list  # odometry FrameDiagnostics per frame (empty when loaded)
    timings: dict[str, float]
    notes: list[str] = field(default_factory=list)
    ground_truth: Trajectory | None = None
    labelset: str | None = None
    image_topic: str | None = None
    integrated_frames: int = 0
    label_only_frames: int = 0  # scans that added class evidence only (label_every)
    labelled_points: int = 0
    wall_s: float = 0.0
    ate: dict | None = None
    #: Where the classes came from (``metrics.semantics``: image, lidar, oracle); None when
    #: the run did not map or its session predates the record.
    semantics: dict | None = None
    #: The session folder this map was loaded from (None for a map just built).
    session: MapStore | None = None
    #: Bytes of the recorded input (file or folder) when loaded and found, else None.
    raw_bytes: int | None = None
    _clouds: dict = field(default_factory=dict, repr=False, compare=False)

    # ----------------------------------------------------------------- run figures
    @property
    def frames(self) -> int:
        return len(self.trajectory)

    @property
    def duration(self) -> float:
        s = self.trajectory.stamps
        return float(s[-1] - s[0]) if len(s) > 1 else 0.0

    @property
    def realtime_factor(self) -> float:
        """Sensor time per wall-clock second (> 1 = faster than the sensor)."""
        return self.duration / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def degenerate_frames(self) -> list[int]:
        return flagged_frames(self.diagnostics, "degenerate")

    @property
    def failed_frames(self) -> list[int]:
        """Scans whose first registration failed the odometry's acceptance test."""
        return flagged_frames(self.diagnostics, "failed")

    @property
    def recovered_frames(self) -> list[int]:
        """Failed scans the odometry's recovery brought back."""
        return flagged_frames(self.diagnostics, "recovered")

    def note(self, msg: str, once: bool = False) -> None:
        """Log ``msg`` as a warning and keep it in ``notes`` (the manifest's); ``once``: not
        again when ``notes`` holds it already."""
        if once and msg in self.notes:
            return
        log.warning("pipeline: %s", msg)
        self.notes.append(msg)

    # ----------------------------------------------------------------- keyframes
    @property
    def poses(self) -> np.ndarray:
        """(K, 4, 4) ``T_origin_kf`` of the keyframes (the submap anchors), by keyframe id."""
        return np.array([kf.T_world_lidar for kf in self.keyframes], float).reshape(-1, 4, 4)

    def cloud(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(points (N, 3) float64 in keyframe ``k``'s frame, intensity (N,)) of keyframe ``k``:
        its scan, or for a loaded map its stored cloud (read once)."""
        if k not in self._clouds:
            scan = self.keyframes[k].scan
            if scan is not None:
                inten = scan.intensity
                if inten is None:  # as stored: a session writes zeros
                    inten = np.zeros(len(scan), np.float32)
                self._clouds[k] = (np.asarray(scan.points, float), np.asarray(inten))
            elif self.session is not None:
                c = self.session.keyframe_cloud(k)
                self._clouds[k] = (np.asarray(c["points"], float), np.asarray(c["intensity"]))
            else:
                raise InputError(f"keyframe {k} has no cloud", field="keyframes")
        return self._clouds[k]

    def local_cloud(self, k: int, neighbours: int, *, cache: bool = True) -> np.ndarray:
        """Keyframe ``k``'s cloud merged with the clouds of up to ``neighbours`` keyframes on
        each side, placed in ``k``'s frame by this agent's odometry poses (so only as exact as
        the odometry over that stretch: millimetres to a few centimetres on the simulator).
        ``cache=False``: not kept (a pass over every keyframe, e.g. the place descriptors).

        Keyframe 0 is never merged with the others: the odometry's first pose carries its
        start-up levelling, measured 0.3-0.4 degrees off the following poses on the simulator
        (against 0.01 degrees between later keyframes), which would tilt the merged cloud."""
        key = ("local", k, neighbours)
        if key in self._clouds:
            return self._clouds[key]
        poses = self.poses
        lo, hi = max(1, k - neighbours), min(len(poses), k + neighbours + 1)
        if k == 0:
            lo, hi = 0, 1
        T_k = inv(poses[k])
        merged = np.concatenate(
            [transform_points(T_k @ poses[j], self.cloud(j)[0]) for j in range(lo, hi)]
        )
        if cache:
            self._clouds[key] = merged
        return merged

    # ----------------------------------------------------------------- diagnostics
    def diagnostic_rows(self) -> list[dict] | None:
        """The per-frame diagnostics as a session stores them (:func:`diagnostics_rows`): from
        the run's diagnostics, or a loaded map's session file (None without one)."""
        if self.session is not None and not self.diagnostics:
            return self.session.diagnostics()
        return diagnostics_rows(self.diagnostics)

    def degeneracy(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray] | None:
        """Per scan: (degenerate flags (F,), weak axes (F, 3) in the odometry frame, NaN where
        none was computed, or None for sessions that did not store them, start-up flags (F,):
        the odometry's ``init`` frames); None without diagnostics."""
        frames = self.diagnostic_rows()
        if frames is None:
            return None
        try:
            flags = np.array([bool(d["degenerate"]) for d in frames], dtype=bool)
            init = np.array([d.get("mode") == "init" for d in frames], dtype=bool)
            if not all("weak_direction" in d for d in frames):
                return flags, None, init
            weak = np.array(
                [d["weak_direction"] or [np.nan] * 3 for d in frames], dtype=np.float64
            ).reshape(len(frames), 3)
        except (KeyError, TypeError, ValueError) as err:
            where = None if self.session is None else Path(self.session.path) / "diagnostics.json"
            raise InputError(f"malformed diagnostics ({err})", path=where, field="frames") from None
        return flags, weak, init


def diagnostics_rows(diagnostics: list) -> list[dict]:
    """Odometry ``FrameDiagnostics`` as the rows of diagnostics.json: :data:`DIAGNOSTIC_KEYS`
    and ``weak_direction`` (a list of floats, or None)."""
    return [
        {k: getattr(d, k) for k in DIAGNOSTIC_KEYS} | {"weak_direction": _listed(d.weak_direction)}
        for d in diagnostics
    ]


def _listed(v) -> list[float] | None:
    return None if v is None else [float(x) for x in np.asarray(v).ravel()]


def size_of(p: Path) -> int | None:
    """Bytes of a file, or of every file under a folder; None when ``p`` does not exist."""
    if p.is_file():
        return p.stat().st_size
    if p.is_dir():
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    return None
