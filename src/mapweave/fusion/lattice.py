"""Integer voxel keys and a sorted-array lookup table for a voxel lattice.

Cell k of a lattice of edge ``v`` spans [k v, (k + 1) v) with its centre at (k + 0.5) v. Keys
pack the three cell indices into one int64 (21 bits each, +-2^20 cells: +-200 km at 0.2 m), a
linear encoding, so adding a neighbour offset to sorted keys keeps them sorted and every
lookup below is a ``searchsorted`` over sorted queries (cache friendly, O(N log N)).
"""

from __future__ import annotations

import numpy as np

from mapweave.errors import InputError

BITS = 21
OFFSET = 1 << (BITS - 1)
MASK = (1 << BITS) - 1


def cell_index(points: np.ndarray, voxel: float) -> np.ndarray:
    """Integer cell indices (N, 3) of points."""
    return np.floor(np.asarray(points, dtype=np.float64) / voxel).astype(np.int64)


def encode(ijk: np.ndarray) -> np.ndarray:
    """Pack (N, 3) cell indices into int64 keys; raises InputError outside the key range."""
    ijk = np.asarray(ijk, dtype=np.int64)
    if ijk.size and (ijk.min() < -OFFSET or ijk.max() >= OFFSET):
        raise InputError(f"voxel indices exceed +-2^{BITS - 1} cells", field="centers")
    u = ijk + OFFSET
    return (u[:, 0] << (2 * BITS)) | (u[:, 1] << BITS) | u[:, 2]


def decode(keys: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode`."""
    keys = np.asarray(keys, dtype=np.int64)
    return (
        np.column_stack([(keys >> (2 * BITS)) & MASK, (keys >> BITS) & MASK, keys & MASK]) - OFFSET
    )


def offset_key(d: tuple[int, int, int]) -> int:
    return (d[0] << (2 * BITS)) + (d[1] << BITS) + d[2]


def centers_of(ijk: np.ndarray, voxel: float) -> np.ndarray:
    return (np.asarray(ijk, dtype=np.float64) + 0.5) * voxel


def check_on_lattice(
    centers: np.ndarray,
    voxel: float,
    field: str = "centers",
    tol: float = 1e-3,
    max_checked: int = 100_000,
) -> None:
    """Raise InputError unless the centres are lattice cell centres (within tol * voxel).

    Checks an evenly strided sample of at most ``max_checked`` rows (a sanity check against
    maps from another lattice, not a proof for every row).
    """
    if len(centers) == 0:
        return
    step = max(1, len(centers) // max_checked)
    f = np.asarray(centers[::step], dtype=np.float64) / voxel - 0.5
    worst = float(np.abs(f - np.round(f)).max())
    if worst > tol:
        raise InputError(
            f"voxel centres are not on the {voxel} m lattice (off by {worst:.3f} "
            "voxel); snap them first (EMVoxelFusion.to_lattice)",
            field=field,
        )


class KeyTable:
    """Lookup from cell keys to row indices (one row per key)."""

    def __init__(self, keys: np.ndarray) -> None:
        self.order = np.argsort(keys, kind="stable")
        self.sorted = keys[self.order]
        if len(self.sorted) > 1 and np.any(self.sorted[1:] == self.sorted[:-1]):
            raise InputError("two voxels share one lattice cell", field="centers")

    def find_sorted(self, queries: np.ndarray) -> np.ndarray:
        """Position of each query key in the sorted keys (``order[pos]`` is the row), -1 where
        absent; fastest with sorted queries."""
        if len(self.sorted) == 0:
            return np.full(len(queries), -1, dtype=np.int64)
        pos = np.searchsorted(self.sorted, queries)
        np.minimum(pos, len(self.sorted) - 1, out=pos)
        return np.where(self.sorted[pos] == queries, pos, -1)

    def find(self, queries: np.ndarray) -> np.ndarray:
        """Row index of each query key, -1 where absent."""
        pos = self.find_sorted(queries)
        return np.where(pos >= 0, self.order[np.maximum(pos, 0)], -1)
