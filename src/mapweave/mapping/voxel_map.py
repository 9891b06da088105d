"""SemanticVoxelMap: Bayesian occupancy (paper 004 eq. (8)) and class probabilities (eq. (9)).

Occupancy is kept in log-odds, ``l = log(p / (1 - p))``: eq. (8) with the prior p(v) = 0.5 is
``l_t = l_{t-1} + l_meas``, with ``l_meas = logit(p_hit)`` for a voxel holding a point of the
scan and ``logit(p_miss)`` for a voxel a ray passes through; ``l`` is clamped to
``[logit(p_min), logit(p_max)]`` (OctoMap's defaults 0.7 / 0.4 / 0.12 / 0.97). Each voxel gets
at most one occupancy update per scan, occupied winning over free (see :mod:`.raycast`).

Storage per observed voxel: log-odds (float32, 4 B), scan stamp (int32, 4 B), index of its
class row (int32, 4 B), hash-table share (int64 key + int32 slot at load 1/4..1/2: 24-48 B); only
voxels that received a labelled point also hold a class row (int16 x C, 38 B for C = 19), and,
while ``semantic_view_angle_deg`` > 0, its last viewpoint (3 x float32, not saved).
:meth:`SemanticVoxelMap.memory_bytes` reports the allocated total.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, fields
from typing import get_args

import numpy as np

import mapweave.mapping.hashgrid as hashgrid
import mapweave.mapping.semantics as semantics
from mapweave.config import PointFusion, SemanticModel
from mapweave.errors import InputError
from mapweave.mapping.integrate import integrate_scan, label_scan

log = logging.getLogger(__name__)


def logit(p: float) -> float:
    return float(np.log(p / (1.0 - p)))


@dataclass
class VoxelQuery:
    """Voxels of a map: centres (M, 3) float64, occupancy probability (M,), label (M,) int32
    (-1 = no class observation), class probabilities (M, C) float32 (uniform when unlabelled)
    and the packed keys (M,) int64."""

    centers: np.ndarray
    occupancy: np.ndarray
    labels: np.ndarray
    probabilities: np.ndarray
    keys: np.ndarray

    def __len__(self) -> int:
        return len(self.keys)


@dataclass(frozen=True)
class VoxelMapParams:
    """The knobs of a :class:`SemanticVoxelMap` beside its voxel size and class count: the one
    declaration of their names, order and the constructor's defaults.

    ``SemanticVoxelMap(voxel_size, num_classes, **params)`` takes them by name, keeps them as
    ``SemanticVoxelMap.params`` (saved with the map by :mod:`.storage`, passed on by
    :func:`.submaps.merge_maps`), and :func:`map_kwargs` reads the fields of these names from
    the configuration's ``mapping`` section, whose defaults are those of a run (``max_range``
    50 m there, unlimited here); test_voxel_map checks that the section declares every one.
    """

    p_hit: float = 0.7
    p_miss: float = 0.4
    p_min: float = 0.12
    p_max: float = 0.97
    max_range: float = 0.0
    min_range: float = 0.0
    discretize: bool = False
    max_ray_collisions: int = 0
    semantic_model: SemanticModel = "categorical"
    point_fusion: PointFusion = "mean"
    semantic_floor: float = 20.0
    likelihood_eps: float = 1e-3
    semantic_view_angle_deg: float = 0.0


def map_kwargs(cfg) -> dict:
    """SemanticVoxelMap arguments of a MappingConfig (or of a MapweaveConfig's ``mapping``):
    voxel size, class count and the :class:`VoxelMapParams` fields."""
    section = getattr(cfg, "mapping", cfg)
    names = ("voxel_size", "num_classes", *(f.name for f in fields(VoxelMapParams)))
    return {name: getattr(section, name) for name in names}


class SemanticVoxelMap:
    """A sparse voxel grid with occupancy log-odds and per-class probabilities.

    Points are integrated in the map's own frame (``integrate`` takes the sensor pose in it).
    ``max_range`` (0 = unlimited) truncates rays: a point beyond it is no hit, and its ray frees
    space only up to ``max_range``. Two approximations speed up free-space casting, both off by
    default (exact): ``discretize`` casts one ray per distinct end voxel (OctoMap's option of
    the same name), ``max_ray_collisions`` > 0 stops a ray after that many consecutive voxels
    already freed in the scan (see :mod:`.raycast`). ``params``: the :class:`VoxelMapParams`
    fields by name (an unknown name is a TypeError).
    """

    def __init__(
        self,
        voxel_size: float = 0.2,
        num_classes: int = 19,
        *,
        initial_capacity: int = 4096,
        **params,
    ):
        p = VoxelMapParams(**params)
        self._check_params(voxel_size, num_classes, p)
        self.voxel_size = float(voxel_size)
        self.num_classes = int(num_classes)
        self.params = asdict(p)
        self.l_hit, self.l_miss = logit(p.p_hit), logit(p.p_miss)
        self.l_min, self.l_max = logit(p.p_min), logit(p.p_max)
        self.max_range, self.min_range = float(p.max_range), float(p.min_range)
        self.discretize = bool(p.discretize)
        self.max_ray_collisions = int(p.max_ray_collisions)
        self.semantic_model = p.semantic_model
        self.point_fusion = p.point_fusion
        self.semantic_floor = float(p.semantic_floor)
        self.likelihood_eps = float(p.likelihood_eps)
        self.semantic_view_angle_deg = float(p.semantic_view_angle_deg)
        self.scans = 0
        self._alloc(int(initial_capacity), 0)

    @staticmethod
    def _check_params(vs, C, p: VoxelMapParams) -> None:
        if not vs > 0 or C < 1:
            raise InputError(
                f"voxel_size must be > 0 and num_classes >= 1 (got {vs}, {C})", field="mapping"
            )
        if not (0 < p.p_min < p.p_miss < 0.5 < p.p_hit < p.p_max < 1):
            raise InputError(
                "need 0 < p_min < p_miss < 0.5 < p_hit < p_max < 1 "
                f"(got {p.p_min}, {p.p_miss}, {p.p_hit}, {p.p_max})",
                field="mapping",
            )
        models, fusions = get_args(SemanticModel), get_args(PointFusion)
        if p.semantic_model not in models or p.point_fusion not in fusions:
            raise InputError(
                f"semantic_model must be one of {sorted(models)} and point_fusion one of "
                f"{sorted(fusions)} (got {p.semantic_model!r}, {p.point_fusion!r})",
                field="mapping",
            )
        if not 0 <= p.semantic_view_angle_deg <= 180:
            raise InputError(
                f"semantic_view_angle_deg must be in [0, 180], got {p.semantic_view_angle_deg}",
                field="mapping.semantic_view_angle_deg",
            )
        if not 0 < p.semantic_floor <= 31:
            raise InputError(
                f"semantic_floor must be in (0, 31] nats, got {p.semantic_floor}",
                field="mapping.semantic_floor",
            )

    @classmethod
    def from_config(cls, cfg) -> SemanticVoxelMap:
        """Built from a MappingConfig (or a MapweaveConfig)."""
        return cls(**map_kwargs(cfg))

    # ---------------------------------------------------------------- storage
    def _alloc(self, cap: int, sem_cap: int) -> None:
        cap = max(cap, 16)
        self._n = np.zeros(1, dtype=np.int64)
        self._n_sem = np.zeros(1, dtype=np.int64)
        self._logodds = np.zeros(cap, dtype=np.float32)
        self._stamp = np.zeros(cap, dtype=np.int32)
        self._sem_idx = np.full(cap, -1, dtype=np.int32)
        self._sem = np.zeros((max(sem_cap, 16), self.num_classes), dtype=np.int16)
        self._sem_view = np.full((len(self._sem), 3), np.nan, np.float32)  # (.semantics)
        self._tkey, self._tslot = hashgrid.empty_table(hashgrid.table_size_for(cap))

    def _reserve(self, extra: int) -> None:
        """Room for ``extra`` more voxels in the dense arrays and the table."""
        n = len(self)
        need = n + extra
        if need > len(self._logodds):
            cap = max(need, int(len(self._logodds) * 1.5))
            for name in ("_logodds", "_stamp", "_sem_idx"):
                old = getattr(self, name)
                new = np.empty(cap, dtype=old.dtype)
                new[:n] = old[:n]
                setattr(self, name, new)
        if need > len(self._tkey) * hashgrid.MAX_LOAD:
            self._tkey, self._tslot = hashgrid.grown_table(
                self._tkey, self._tslot, hashgrid.table_size_for(need)
            )

    def _reserve_sem(self, extra: int) -> None:
        need = self.num_semantic + extra
        if need > len(self._sem):
            new = np.empty((max(need, int(len(self._sem) * 1.5)), self.num_classes), np.int16)
            new[: self.num_semantic] = self._sem[: self.num_semantic]
            self._sem = new
            view = np.full((len(new), 3), np.nan, np.float32)
            view[: self.num_semantic] = self._sem_view[: self.num_semantic]
            self._sem_view = view

    def __len__(self) -> int:
        return int(self._n[0])

    @property
    def num_semantic(self) -> int:
        """Voxels holding a class row (those that received a labelled point)."""
        return int(self._n_sem[0])

    def memory_bytes(self) -> int:
        """Bytes allocated for voxel storage (dense arrays, class rows and hash table)."""
        return sum(
            a.nbytes
            for a in (self._logodds, self._stamp, self._sem_idx, self._sem, self._tkey, self._tslot)
        ) + (self._sem_view.nbytes if self.semantic_view_angle_deg > 0 else 0)

    def compact(self) -> None:
        """Shrink the arrays to their contents (after mapping, before saving or fusing)."""
        self._set_contents(
            self.keys(),
            self._logodds[: len(self)].copy(),
            self._sem_idx[: len(self)].copy(),
            self._sem[: self.num_semantic],
        )

    def _set_contents(self, keys, logodds, sem_idx, sem) -> None:
        """Replace the contents: per-voxel keys, log-odds, class-row index (-1) and rows."""
        n = len(keys)
        self._alloc(n, len(sem))
        self._tkey, self._tslot = hashgrid.table_from_keys(keys)
        self._logodds[:n] = logodds
        self._sem_idx[:n] = sem_idx
        self._sem[: len(sem)] = sem
        self._n[0], self._n_sem[0] = n, len(sem)

    def keys(self) -> np.ndarray:
        """Packed keys (n,) of the observed voxels, in storage order."""
        return hashgrid.keys_by_slot(self._tkey, self._tslot, len(self))

    # ---------------------------------------------------------------- update
    # one scan with its free-space rays, or the class evidence alone (:mod:`.integrate`):
    # ``m.integrate(points, T_map_sensor, probabilities, mask)``, ``m.label(...)``
    integrate = integrate_scan
    label = label_scan

    # ---------------------------------------------------------------- queries
    def keys_of(self, points: np.ndarray) -> np.ndarray:
        ijk = np.floor(np.asarray(points, dtype=np.float64) / self.voxel_size)
        return hashgrid.pack_keys(ijk.astype(np.int64))

    def centers_of(self, keys: np.ndarray) -> np.ndarray:
        return (hashgrid.unpack_keys(keys) + 0.5) * self.voxel_size

    def _query_slots(self, slots: np.ndarray, keys: np.ndarray | None = None) -> VoxelQuery:
        keys = self.keys()[slots] if keys is None else keys
        occ = 1.0 / (1.0 + np.exp(-self._logodds[slots].astype(np.float64)))
        rows = self._sem_idx[slots]
        has = rows >= 0
        probs = np.full((len(slots), self.num_classes), 1.0 / self.num_classes, np.float32)
        model = semantics.MODELS[self.semantic_model]
        probs[has] = semantics.readout(self._sem[rows[has]], model)
        labels = np.where(has, probs.argmax(axis=1), -1).astype(np.int32)
        return VoxelQuery(self.centers_of(keys), occ, labels, probs, keys)

    def voxels(self) -> VoxelQuery:
        """Every observed voxel (hit or passed through)."""
        return self._query_slots(np.arange(len(self)))

    def occupied(self, threshold: float = 0.5) -> VoxelQuery:
        """Voxels with occupancy probability above ``threshold``."""
        lo = self._logodds[: len(self)]
        return self._query_slots(np.flatnonzero(lo > logit(threshold)))

    def lookup(self, points: np.ndarray) -> tuple[np.ndarray, VoxelQuery]:
        """For points (N, 3) in the map frame: a mask of those in observed voxels, and the
        query of those voxels (rows in the order of the masked points)."""
        keys = self.keys_of(points)
        slots = hashgrid.lookup(self._tkey, self._tslot, keys)
        known = slots >= 0
        return known, self._query_slots(slots[known], keys[known])

    def state(self) -> dict[str, np.ndarray]:
        """The map's contents as plain arrays (what :mod:`.storage` saves and fusion reads):
        keys (n,), log_odds (n,), sem_index (n,) (-1 = no class row), sem_rows (m, C) int16
        (log-probabilities or per-class log-odds, ``semantics.SEM_SCALE`` steps per nat)."""
        n, k = len(self), self.num_semantic
        return {
            "keys": self.keys(),
            "log_odds": self._logodds[:n].copy(),
            "sem_index": self._sem_idx[:n].copy(),
            "sem_rows": self._sem[:k].copy(),
        }

    def load_state(self, keys, log_odds, sem_index, sem_rows) -> None:
        """Replace the contents by arrays of the :meth:`state` layout (validated)."""
        keys = np.asarray(keys, dtype=np.int64)
        n = len(keys)
        sem_rows = np.asarray(sem_rows, dtype=np.int16).reshape(-1, self.num_classes)
        sem_index = np.asarray(sem_index, dtype=np.int32)
        if (
            len(log_odds) != n
            or len(sem_index) != n
            or (n and (sem_index.max() >= len(sem_rows) or sem_index.min() < -1))
        ):
            raise InputError(
                "inconsistent voxel arrays (keys, log_odds, sem_index, sem_rows)", field="voxels"
            )
        if len(np.unique(keys)) != n:
            raise InputError("duplicate voxel keys", field="voxels.keys")
        self._set_contents(keys, np.asarray(log_odds, dtype=np.float32), sem_index, sem_rows)

    def occupancy_of(self, points: np.ndarray) -> np.ndarray:
        """Occupancy probability per point; 0.5 (the prior) in unobserved voxels."""
        known, q = self.lookup(points)
        out = np.full(len(known), 0.5)
        out[known] = q.occupancy
        return out
