"""Submaps anchored at keyframes: a later pose correction moves them without re-integration.

Each submap is a :class:`SemanticVoxelMap` in its keyframe's frame; a scan is integrated into
the submap of its keyframe with the pose of the sensor relative to that keyframe (from the
odometry at integration time). The whole map under any set of keyframe poses is then just a
transform of each submap's voxels (:meth:`SubmapCollection.render`), or a fusion of them into
one world-frame grid (:meth:`SubmapCollection.merge`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

import mapweave.mapping.semantics as semantics
from mapweave.errors import InputError
from mapweave.geometry import inv, transform_points
from mapweave.mapping.voxel_map import SemanticVoxelMap, map_kwargs

log = logging.getLogger(__name__)


@dataclass
class RenderedMap:
    """Occupied voxels of all submaps in the world frame: points (M, 3) float64 (voxel
    centres), labels (M,) int32 (-1 = no class observation), probabilities (M, C) float32,
    occupancy probability (M,) and the keyframe id of each voxel's submap (M,)."""

    points: np.ndarray
    labels: np.ndarray
    probabilities: np.ndarray
    occupancy: np.ndarray
    submap_ids: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


class SubmapCollection:
    """Keyframe id -> (anchor pose ``T_world_keyframe``, SemanticVoxelMap in that frame).

    ``map_kwargs`` are the :class:`SemanticVoxelMap` arguments every submap is built with.
    """

    def __init__(self, **map_kwargs):
        self.map_kwargs = dict(map_kwargs)
        self.submaps: dict[int, SemanticVoxelMap] = {}
        self.anchors: dict[int, np.ndarray] = {}
        self._template = SemanticVoxelMap(**self.map_kwargs, initial_capacity=16)

    @classmethod
    def from_config(cls, cfg) -> SubmapCollection:
        """Built from a MappingConfig (or a MapweaveConfig)."""
        return cls(**map_kwargs(cfg))

    @property
    def num_classes(self) -> int:
        return self._template.num_classes

    @property
    def voxel_size(self) -> float:
        return self._template.voxel_size

    @property
    def semantic_model(self) -> str:
        """The class model of eq. (9) the submaps are built with (categorical | binary)."""
        return self._template.semantic_model

    def __len__(self) -> int:
        return len(self.submaps)

    def __contains__(self, keyframe_id: int) -> bool:
        return int(keyframe_id) in self.submaps

    def add(self, keyframe_id: int, T_world_keyframe: np.ndarray) -> SemanticVoxelMap:
        """Start the submap of a keyframe (its anchor is the keyframe pose now)."""
        kf = int(keyframe_id)
        if kf in self.submaps:
            raise InputError(f"keyframe {kf} already has a submap", field="keyframe_id")
        self.anchors[kf] = np.asarray(T_world_keyframe, dtype=np.float64).reshape(4, 4).copy()
        self.submaps[kf] = SemanticVoxelMap(**self.map_kwargs)
        return self.submaps[kf]

    def integrate(
        self,
        keyframe_id: int,
        points: np.ndarray,
        T_world_sensor: np.ndarray,
        probabilities: np.ndarray | None = None,
        mask: np.ndarray | None = None,
    ) -> None:
        """Integrate a scan with world pose ``T_world_sensor`` into a keyframe's submap."""
        sub, T_kf_sensor = self._in_submap(keyframe_id, T_world_sensor)
        sub.integrate(points, T_kf_sensor, probabilities, mask)

    def label(
        self,
        keyframe_id: int,
        points: np.ndarray,
        T_world_sensor: np.ndarray,
        probabilities: np.ndarray | None,
        mask: np.ndarray | None = None,
    ) -> None:
        """Class evidence of a scan for the voxels a keyframe's submap already holds
        (:meth:`SemanticVoxelMap.label`: no occupancy update, no new voxel)."""
        sub, T_kf_sensor = self._in_submap(keyframe_id, T_world_sensor)
        sub.label(points, T_kf_sensor, probabilities, mask)

    def _in_submap(self, keyframe_id: int, T_world_sensor: np.ndarray):
        """(the keyframe's submap, the sensor pose in its anchor frame)."""
        kf = int(keyframe_id)
        if kf not in self.submaps:
            raise InputError(f"no submap for keyframe {kf} (call add first)", field="keyframe_id")
        T_kf_sensor = inv(self.anchors[kf]) @ np.asarray(T_world_sensor, dtype=np.float64)
        return self.submaps[kf], T_kf_sensor

    def _poses(self, poses: dict[int, np.ndarray] | None) -> dict[int, np.ndarray]:
        """Anchors overridden by ``poses`` (keyframes missing from it keep their anchor)."""
        out = dict(self.anchors)
        for kf, T in (poses or {}).items():
            if int(kf) in out:
                out[int(kf)] = np.asarray(T, dtype=np.float64).reshape(4, 4)
        return out

    def render(
        self, poses: dict[int, np.ndarray] | None = None, min_occupancy: float = 0.5
    ) -> RenderedMap:
        """Occupied voxels of every submap under the keyframe poses ``poses``."""
        parts = []
        for kf, T in self._poses(poses).items():
            q = self.submaps[kf].occupied(min_occupancy)
            parts.append(
                (
                    transform_points(T, q.centers),
                    q.labels,
                    q.probabilities,
                    q.occupancy,
                    np.full(len(q), kf, dtype=np.int64),
                )
            )
        if not parts:
            C = self.num_classes
            return RenderedMap(
                np.zeros((0, 3)),
                np.zeros(0, np.int32),
                np.zeros((0, C), np.float32),
                np.zeros(0),
                np.zeros(0, np.int64),
            )
        return RenderedMap(*(np.concatenate(cols) for cols in zip(*parts, strict=True)))

    def merge(
        self, poses: dict[int, np.ndarray] | None = None, voxel_size: float | None = None
    ) -> SemanticVoxelMap:
        """All submaps fused into one world-frame map (see :func:`merge_maps`)."""
        T = self._poses(poses)
        kfs = list(self.submaps)
        return merge_maps([self.submaps[k] for k in kfs], [T[k] for k in kfs], voxel_size)


def _group_starts(*sorted_keys: np.ndarray) -> np.ndarray:
    change = np.zeros(len(sorted_keys[0]), dtype=bool)
    change[0] = True
    for k in sorted_keys:
        change[1:] |= k[1:] != k[:-1]
    return np.flatnonzero(change)


def merge_maps(
    maps: list[SemanticVoxelMap], poses: list[np.ndarray], voxel_size: float | None = None
) -> SemanticVoxelMap:
    """Fuse maps given their poses ``T_world_map`` into one world-frame map.

    Every voxel centre is moved into the world and falls into one world voxel (nearest-centre
    resampling: approximate by up to half a voxel under rotation). Within one map, voxels
    that land in the same world voxel are averaged (log-odds and class rows); across maps,
    evidence adds as in eqs. (8)/(9): log-odds sum (clamped) and class log-rows sum (then
    normalised / clamped as in a single update).
    """
    if not maps:
        raise InputError("no maps to merge", field="maps")
    ref = maps[0]
    out = SemanticVoxelMap(voxel_size or ref.voxel_size, ref.num_classes, **ref.params)
    model = semantics.MODELS[ref.semantic_model]
    C = ref.num_classes
    neutral = 0.0 if model == semantics.CATEGORICAL else float(np.log(1 / (C - 1)))
    wk, src, lo, rows, has = [], [], [], [], []
    for i, (m, T) in enumerate(zip(maps, poses, strict=True)):
        st = m.state()
        wk.append(out.keys_of(transform_points(np.asarray(T, float), m.centers_of(st["keys"]))))
        src.append(np.full(len(st["keys"]), i))
        lo.append(st["log_odds"].astype(np.float64))
        r = np.full((len(st["keys"]), C), neutral)
        ok = st["sem_index"] >= 0
        r[ok] = st["sem_rows"][st["sem_index"][ok]] / semantics.SEM_SCALE
        rows.append(r)
        has.append(ok)
    wk, src, lo, rows, has = (np.concatenate(a) for a in (wk, src, lo, rows, has))
    if not len(wk):
        return out
    order = np.lexsort((src, wk))
    wk, src, lo, rows, has = wk[order], src[order], lo[order], rows[order], has[order]
    # average within one source map, then sum evidence across maps
    g = _group_starts(wk, src)
    cnt = np.diff(np.r_[g, len(wk)])
    lo = np.add.reduceat(lo, g) / cnt
    rows = np.add.reduceat(rows - neutral, g, axis=0) / cnt[:, None]
    has = np.logical_or.reduceat(has, g)
    wk = wk[g]
    g = _group_starts(wk)
    lo = np.clip(np.add.reduceat(lo, g), out.l_min, out.l_max)
    rows = np.add.reduceat(rows, g, axis=0) + neutral
    has = np.logical_or.reduceat(has, g)
    wk = wk[g]
    if model == semantics.CATEGORICAL:
        rows = np.maximum(rows - rows.max(axis=1, keepdims=True), -out.semantic_floor)
    else:
        rows = np.clip(rows, -out.semantic_floor, out.semantic_floor)
    sem_index = np.full(len(wk), -1, dtype=np.int32)
    sem_index[has] = np.arange(has.sum(), dtype=np.int32)
    q = np.round(rows[has] * semantics.SEM_SCALE).astype(np.int16)
    out.load_state(wk, lo.astype(np.float32), sem_index, q)
    return out
