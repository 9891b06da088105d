"""EM voxel fusion split by spatial tiles, with halos, equal to the one-process fusion.

The global lattice is cut into square columns of ``tile_cells`` x ``tile_cells`` cells in x
and y (z is not cut): tile (ti, tj) owns the cells with floor(i / tile_cells) = ti and
floor(j / tile_cells) = tj. Each tile holds its own voxels (its *core*) and a row-order tag
per voxel; the functions here are the steps of :meth:`EMVoxelFusion.fuse` restricted to one
tile, run by a scheduler one tile at a time (:mod:`mapweave.pipeline.dask_fusion`).

Why it equals the one-process fusion, exactly (not within a tolerance):

* Every incoming voxel goes to the tile of its own cell (after the transform); its E-step
  (eq. 14) reads the global voxels of the 8 lattice centres around it, at most one cell away
  in each axis, so a tile's context is its core plus a **halo** one cell wide taken from its
  8 neighbours (:func:`border`). Per voxel the E-step is the same arithmetic on the same
  candidates in the same order, so costs and responsibilities are bit-identical.
* The association target of a voxel (its own cell, or with ``association="em"`` the cheapest
  candidate, possibly a halo cell) decides which tile fuses it (:func:`e_step`); all incoming
  voxels of one target reach that tile, in the incoming map's order, so the M-step
  (eqs. 18-20, :meth:`EMVoxelFusion.fuse_targets`) fuses them in the same order with the same
  elementwise float32 operations. New cells are unique per tile.
* The alignment step (``align``) is global: each of its iterations runs the E-step of the
  subsample per tile (:func:`align_candidates`) and the weighted Umeyama on the whole
  subsample, in the same order as :meth:`EMVoxelFusion.refine_alignment`.
* Row order: the one-process map keeps its rows and appends each step's new voxels sorted by
  cell key (the first map too is key sorted), so ordering all tiles' voxels by (step added,
  key) (:func:`assemble`) gives the same array.

``FusionStats.pairs`` of a tiled fusion are not global row indices (no tile knows them); the
tiled runner reports the counts only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapweave.fusion.em_fusion import EMVoxelFusion, FusionStats, VoxelMapArrays, informative
from mapweave.fusion.lattice import KeyTable, cell_index, decode, encode

TileId = tuple[int, int]
_AROUND = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)]


@dataclass
class TileVoxels:
    """A tile's core: its voxels (on the lattice) and the fusion step that added each row."""

    voxels: VoxelMapArrays
    step: np.ndarray  # (N,) int64

    def __len__(self) -> int:
        return len(self.voxels)


def tile_of(ijk: np.ndarray, tile_cells: int) -> np.ndarray:
    """(N, 2) tile indices of lattice cells (N, 3)."""
    return np.floor_divide(np.asarray(ijk)[:, :2], tile_cells)


def split(ijk: np.ndarray, tile_cells: int) -> dict[TileId, np.ndarray]:
    """Row indices (ascending) of each tile's cells."""
    return group(tile_of(ijk, tile_cells))


def group(t: np.ndarray) -> dict[TileId, np.ndarray]:
    """Row indices (ascending) of each tile id of ``t`` (N, 2)."""
    if not len(t):
        return {}
    uniq, inv = np.unique(t, axis=0, return_inverse=True)
    order = np.argsort(inv.reshape(-1), kind="stable")
    bounds = np.searchsorted(inv.reshape(-1)[order], np.arange(len(uniq) + 1))
    return {(int(u[0]), int(u[1])): order[bounds[k] : bounds[k + 1]] for k, u in enumerate(uniq)}


def neighbours(tile: TileId) -> list[TileId]:
    return [(tile[0] + di, tile[1] + dj) for di, dj in _AROUND]


def subset(m: VoxelMapArrays, rows: np.ndarray) -> VoxelMapArrays:
    return VoxelMapArrays(m.centers[rows], m.occupancy[rows], m.class_probs[rows])


def border(core: TileVoxels, tile: TileId, tile_cells: int, voxel: float) -> dict:
    """The voxels of ``core`` that neighbouring tiles need as halo (cells within one cell of
    theirs), per neighbour tile."""
    ijk = cell_index(core.voxels.centers, voxel)
    out = {}
    for di, dj in _AROUND:
        t = tile_of(ijk + np.array([di, dj, 0]), tile_cells)
        near = np.flatnonzero((t[:, 0] == tile[0] + di) & (t[:, 1] == tile[1] + dj))
        if len(near):
            out[(tile[0] + di, tile[1] + dj)] = subset(core.voxels, near)
    return out


@dataclass
class TileContext:
    """What the E-step of :meth:`EMVoxelFusion.fuse` reads, over a tile's core + halo."""

    ctx: tuple  # (KeyTable, occupancy / sigma_occ in key order, evidence labels in key order)
    centers: np.ndarray  # core + halo centres (rows of the table)
    keys: np.ndarray  # their cell keys
    n_core: int


def context(fusion: EMVoxelFusion, core: TileVoxels, tile: TileId, borders: list[dict]):
    """The E-step context of ``tile``: its core and the halo its neighbours' :func:`border`
    outputs hold for it (an exact copy of those global voxels)."""
    parts = [core.voxels] + [b[tile] for b in borders if tile in b]
    centers = np.concatenate([p.centers for p in parts])
    occ = np.concatenate([p.occupancy for p in parts])
    probs = np.concatenate([p.class_probs for p in parts])
    keys = encode(cell_index(centers, fusion.voxel))
    table = KeyTable(keys)
    labels = np.where(informative(probs), probs.argmax(axis=1), -1)
    ctx = (table, occ[table.order] / np.float32(fusion.sigma_occ), labels[table.order])
    return TileContext(ctx, centers, keys, len(core))


def _labels(q: np.ndarray) -> np.ndarray:
    return np.where(informative(q), q.argmax(axis=1), -1)


def _e(fusion: EMVoxelFusion, tc: TileContext, centers, occ, probs):
    """:meth:`EMVoxelFusion._e_step` on the tile's context; with no global voxel in reach
    what it gives a voxel without candidates (cost inf, row -1, responsibility 0)."""
    if len(tc.centers) == 0:
        n = len(centers)
        return np.full(n, np.inf, np.float32), np.full(n, -1, np.int64), np.zeros(n, np.float32)
    return fusion._e_step(tc.ctx, centers, occ, _labels(probs))


def align_candidates(fusion: EMVoxelFusion, tc: TileContext, centers, occ, probs):
    """One alignment E-step on the subsample voxels of this tile: (most responsible
    candidate's centre (n, 3), its responsibility (n,), found (n,) bool)."""
    _, row, w = _e(fusion, tc, centers, occ, probs)
    found = row >= 0
    cand = np.zeros((len(row), 3))
    cand[found] = tc.centers[row[found]]
    return cand, w, found


def _find(table: KeyTable, keys: np.ndarray) -> np.ndarray:
    """``table.find`` that also answers -1 from an empty table."""
    return table.find(keys) if len(table.sorted) else np.full(len(keys), -1, np.int64)


@dataclass
class IncomingPart:
    """Incoming voxels (global frame, after the alignment) bound for one tile's M-step."""

    index: np.ndarray  # rows in the incoming map (ascending within a part)
    centers: np.ndarray
    occupancy: np.ndarray
    class_probs: np.ndarray
    best_cost: np.ndarray
    target_key: np.ndarray  # cell key of the global voxel to fuse into, -1: a new voxel


def e_step(fusion: EMVoxelFusion, tc: TileContext, tile: TileId, tile_cells: int, part):
    """The E-step and association of the incoming voxels whose own cell is in ``tile``
    (``part``: (rows, centres, occupancy, class probabilities)): :class:`IncomingPart` per
    tile that owns their targets (this tile, or with ``association="em"`` a neighbour)."""
    index, centers, occ, probs = part
    best_cost, best_row, _ = _e(fusion, tc, centers, occ, probs)
    own = _find(tc.ctx[0], encode(cell_index(centers, fusion.voxel)))
    if fusion.association == "cell":
        target = own
    else:  # the rule of EMVoxelFusion._m_step
        target = np.where(
            own >= 0,
            np.where(best_row >= 0, best_row, own),
            np.where(best_cost < fusion.d_out, best_row, -1),
        )
    key = np.full(len(target), -1, np.int64)
    key[target >= 0] = tc.keys[target[target >= 0]]
    dest = np.full((len(key), 2), tile, dtype=np.int64)
    moved = (target >= tc.n_core) & (target >= 0)  # a halo voxel: its own tile fuses
    if moved.any():
        dest[moved] = tile_of(decode(key[moved]), tile_cells)
    out = {}
    for t, rows in group(dest).items():
        out[t] = IncomingPart(
            index[rows], centers[rows], occ[rows], probs[rows], best_cost[rows], key[rows]
        )
    return out


def m_step(fusion: EMVoxelFusion, core: TileVoxels, parts: list[IncomingPart], step: int):
    """Eqs. (18)-(20) of every incoming voxel bound for this tile, in incoming-map order;
    the new core (new voxels tagged ``step``) and the counts (pairs in tile rows)."""
    parts = [p for p in parts if len(p.index)]
    if not parts:
        return core, FusionStats(0, 0, 0, np.eye(4), np.zeros((0, 2), np.int64))
    index = np.concatenate([p.index for p in parts])
    order = np.argsort(index, kind="stable")
    centers = np.concatenate([p.centers for p in parts])[order]
    occ = np.concatenate([p.occupancy for p in parts])[order]
    probs = np.concatenate([p.class_probs for p in parts])[order]
    cost = np.concatenate([p.best_cost for p in parts])[order]
    tkey = np.concatenate([p.target_key for p in parts])[order]
    table = KeyTable(encode(cell_index(core.voxels.centers, fusion.voxel)))
    target = np.where(tkey >= 0, _find(table, tkey), -1)
    if np.any((tkey >= 0) & (target < 0)):
        raise RuntimeError("tiled fusion: a target voxel is not in its tile (halo mismatch)")
    ijk = cell_index(centers, fusion.voxel)
    inc = VoxelMapArrays(centers, occ, probs)
    fused, stats = fusion.fuse_targets(core.voxels, inc, ijk, encode(ijk), target, cost, np.eye(4))
    step_tags = np.concatenate([core.step, np.full(stats.added, step, np.int64)])
    return TileVoxels(fused, step_tags), stats


def snap(fusion: EMVoxelFusion, part: VoxelMapArrays, step: int = 0) -> TileVoxels:
    """:meth:`EMVoxelFusion.to_lattice` of one tile's voxels (already in the global frame)."""
    v = fusion.to_lattice(part, np.eye(4))
    return TileVoxels(v, np.full(len(v), step, np.int64))


def assemble(cores: list[TileVoxels], voxel: float) -> VoxelMapArrays:
    """All tiles' voxels in the one-process fusion's row order: by step added, then key."""
    cores = [c for c in cores if len(c)]
    if not cores:
        return VoxelMapArrays(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 1)))
    centers = np.concatenate([c.voxels.centers for c in cores])
    step = np.concatenate([c.step for c in cores])
    order = np.lexsort((encode(cell_index(centers, voxel)), step))
    return VoxelMapArrays(
        centers[order],
        np.concatenate([c.voxels.occupancy for c in cores])[order],
        np.concatenate([c.voxels.class_probs for c in cores])[order],
    )
