"""EM voxel fusion on a dask cluster, tile by tile (``mapweave fuse --scheduler dask``).

:class:`DaskFusion` is an :class:`~mapweave.fusion.em_fusion.EMVoxelFusion` whose
:meth:`~DaskFusion.to_lattice` and :meth:`~DaskFusion.fuse` run the per-tile steps of
:mod:`mapweave.fusion.tiles` on the workers of a ``distributed.Client``. The global map stays
on the workers between fusion steps, one future per tile (:class:`TiledVoxels`; only a tile's
one-cell border travels to its neighbours as their halo); the driver keeps the incoming map,
runs the alignment's weighted Umeyama on the gathered subsample candidates and gathers the
map when someone reads its arrays (:meth:`TiledVoxels.local`, e.g. to save it). So a
:class:`~mapweave.fusion.global_map.GlobalMap` built with it fuses, rebuilds and saves as
before, and the map equals the one-process fusion bit for bit (the argument is in
:mod:`mapweave.fusion.tiles`; tests/test_fuse_dask.py checks it).

:func:`dask_client` opens the scheduler: an existing cluster at ``address`` (the workers must
have the same mapweave installed; docs/dask.md) or a ``distributed.LocalCluster`` of worker
processes on this machine, one thread each. dask is the ``cluster`` extra, imported only here.
"""

from __future__ import annotations

import logging
import operator
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from mapweave.errors import InputError
from mapweave.fusion import tiles
from mapweave.fusion.em_fusion import EMVoxelFusion, FusionStats, VoxelMapArrays
from mapweave.fusion.lattice import cell_index, encode
from mapweave.geometry import transform_points, umeyama

log = logging.getLogger(__name__)

#: tile edge (m) of the default tiling: a few tiles per worker on a city block's map
TILE_M = 51.2


@contextmanager
def dask_client(address: str | None = None, n_workers: int | None = None) -> Iterator:
    """A ``distributed.Client`` of the cluster at ``address`` (``tcp://host:8786``), or of a
    ``LocalCluster`` of ``n_workers`` processes (default: the CPU count), closed on exit."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError(
            "--scheduler dask needs dask.distributed: pip install 'mapweave[cluster]'",
            field="scheduler",
        ) from None
    if address:
        try:
            client = Client(address, timeout=10)
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError(
                f"cannot reach the dask scheduler at {address!r} ({e})", field="address"
            ) from None
        with client:
            yield client
        return
    n = n_workers or os.cpu_count() or 1
    with (
        LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def wrapper(client, tile_m: float = TILE_M) -> Callable[[EMVoxelFusion], EMVoxelFusion]:
    """``fusion -> DaskFusion(fusion, client)``: what ``MissionPipeline(fusion_wrapper=...)``
    takes to fuse the mission's global map on ``client``."""
    return lambda fusion: DaskFusion(fusion, client, tile_m=tile_m)


def run_each(client) -> Callable:
    """``run_each(fn, jobs)``: one dask task per job, the results in job order (what
    ``MissionPipeline(run_each=...)`` takes to re-render the agents' maps on ``client``)."""

    def run(fn, jobs):
        # scattered first: an agent's submaps are 100 MB or more, too big for a task graph
        futures = [client.submit(fn, *client.scatter(list(job)), pure=False) for job in jobs]
        return client.gather(futures)

    return run


class TiledVoxels:
    """A global map's voxels held by the workers: one future per tile (a
    :class:`~mapweave.fusion.tiles.TileVoxels`, or an M-step's (tile, stats) pair).

    ``len`` is known without gathering; the arrays (``centers``, ``occupancy``,
    ``class_probs``, ``labels``) gather the tiles once, in the one-process row order."""

    def __init__(
        self, fusion: DaskFusion, cores: dict, n: int, next_tag: int, n_classes: int
    ) -> None:
        self.fusion, self.cores, self.n, self.next_tag = fusion, cores, n, next_tag
        self.n_classes = n_classes
        self._local: VoxelMapArrays | None = None

    def __len__(self) -> int:
        return self.n

    def local(self) -> VoxelMapArrays:
        """The voxels as plain arrays (gathered once)."""
        if self._local is None:
            got = self.fusion.client.gather(list(self.cores.values()))
            self._local = tiles.assemble([_core(c) for c in got], self.fusion.voxel)
        return self._local

    @property
    def centers(self) -> np.ndarray:
        return self.local().centers

    @property
    def occupancy(self) -> np.ndarray:
        return self.local().occupancy

    @property
    def class_probs(self) -> np.ndarray:
        return self.local().class_probs

    @property
    def labels(self) -> np.ndarray:
        return self.local().labels

    def transformed(self, T: np.ndarray) -> VoxelMapArrays:
        return self.local().transformed(T)


class DaskFusion(EMVoxelFusion):
    """``base``'s EM fusion with the same settings, run tile by tile on ``client``'s workers
    (tiles of ``tile_m`` metres in x and y); see the module docstring."""

    def __init__(self, base: EMVoxelFusion, client, *, tile_m: float = TILE_M) -> None:
        if isinstance(base, DaskFusion):
            base = base.base
        self.__dict__.update(base.__dict__)
        self.base = EMVoxelFusion.__new__(EMVoxelFusion)
        self.base.__dict__.update(base.__dict__)  # what the workers get: plain, picklable
        self.client = client
        self.tile_cells = max(1, int(round(tile_m / self.voxel)))

    def __getstate__(self):
        raise TypeError("DaskFusion holds a dask client; send its .base to workers instead")

    # ----------------------------------------------------------------- the two entry points
    def to_lattice(self, m: VoxelMapArrays, T: np.ndarray, combine: bool = False):
        """As :meth:`EMVoxelFusion.to_lattice`, tile by tile on the workers (a
        :class:`TiledVoxels`); ``combine`` runs here, in one process."""
        if combine:
            return super().to_lattice(m, T, combine=True)
        centers = transform_points(np.asarray(T, dtype=np.float64), m.centers)
        ijk = cell_index(centers, self.voxel)
        placed = VoxelMapArrays(centers, m.occupancy, m.class_probs)
        cores = {
            t: self._submit(tiles.snap, self.base, tiles.subset(placed, rows))
            for t, rows in tiles.split(ijk, self.tile_cells).items()
        }
        n_classes = m.class_probs.shape[1]
        return TiledVoxels(self, cores, len(np.unique(encode(ijk))), 1, n_classes)

    def fuse(self, global_map, incoming: VoxelMapArrays, T_global_incoming: np.ndarray):
        """As :meth:`EMVoxelFusion.fuse`; ``global_map`` a :class:`TiledVoxels` (or plain
        arrays, distributed first). Returns the new :class:`TiledVoxels` and the counts
        (``pairs`` empty: tiles do not know global row indices)."""
        tv = global_map if isinstance(global_map, TiledVoxels) else self._distribute(global_map)
        if tv.n_classes != incoming.class_probs.shape[1]:
            raise InputError(
                f"class counts differ: {tv.n_classes} vs {incoming.class_probs.shape[1]}",
                field="class_probs",
            )
        if not tv.cores:
            return self.to_lattice(incoming, T_global_incoming), FusionStats(
                0, 0, 0, np.eye(4), np.zeros((0, 2), np.int64)
            )
        T = np.asarray(T_global_incoming, dtype=np.float64)
        step = _Step(self, tv)
        T_corr = self._alignment(step, incoming, T) if self.align else np.eye(4)
        centers = transform_points(T_corr @ T, incoming.centers)
        groups = tiles.split(cell_index(centers, self.voxel), self.tile_cells)
        e_out = {
            t: self._submit(
                tiles.e_step,
                self.base,
                step.context(t),
                t,
                self.tile_cells,
                (rows, centers[rows], incoming.occupancy[rows], incoming.class_probs[rows]),
            )
            for t, rows in groups.items()
        }
        dests = set(groups)
        if self.association == "em":  # targets may lie in a neighbour tile
            dests |= {n for t in groups for n in tiles.neighbours(t) if n in tv.cores}
        tag = tv.next_tag
        cores = dict(tv.cores)
        stats = []
        for t in dests:
            senders = [e_out[s] for s in [t, *tiles.neighbours(t)] if s in e_out]
            if self.association == "cell":
                senders = senders[:1] if t in e_out else []
            out = self._submit(_m_step, self.base, step.core(t), t, tag, *senders)
            cores[t] = out
            stats.append(self._submit(operator.getitem, out, 1))
        counts = self.client.gather(stats)
        s = FusionStats(
            matched=sum(c.matched for c in counts),
            added=sum(c.added for c in counts),
            duplicates=sum(c.duplicates for c in counts),
            T_correction=T_corr,
            pairs=np.zeros((0, 2), np.int64),
            label_changed=sum(c.label_changed for c in counts),
        )
        return TiledVoxels(self, cores, tv.n + s.added, tag + 1, tv.n_classes), s

    # ----------------------------------------------------------------- the steps
    def _submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    def _distribute(self, m: VoxelMapArrays) -> TiledVoxels:
        """Plain global-map arrays onto the workers, each row tagged with its index (so the
        gathered map keeps their order)."""
        ijk = cell_index(m.centers, self.voxel)
        cores = {
            t: self.client.scatter(tiles.TileVoxels(tiles.subset(m, rows), rows.astype(np.int64)))
            for t, rows in tiles.split(ijk, self.tile_cells).items()
        }
        return TiledVoxels(self, cores, len(m), len(m), m.class_probs.shape[1])

    def _alignment(self, step: _Step, inc: VoxelMapArrays, T: np.ndarray) -> np.ndarray:
        """:meth:`EMVoxelFusion.refine_alignment`, its E-steps per tile, the Umeyama here."""
        T_corr = np.eye(4)
        n = len(inc)
        if self.iterations == 0 or n < 3:
            return T_corr
        rng = np.random.default_rng(self.seed)
        sub = rng.choice(n, self.sample, replace=False) if n > self.sample else np.arange(n)
        occ, probs = inc.occupancy[sub], inc.class_probs[sub]
        for _ in range(self.iterations):
            c = transform_points(T_corr @ T, inc.centers[sub])
            groups = tiles.split(cell_index(c, self.voxel), self.tile_cells)
            futs = [
                self._submit(
                    tiles.align_candidates, self.base, step.context(t), c[r], occ[r], probs[r]
                )
                for t, r in groups.items()
            ]
            cand, w, found = np.zeros_like(c), np.zeros(len(c), np.float32), np.zeros(len(c), bool)
            for (_, r), (cc, ww, ff) in zip(groups.items(), self.client.gather(futs), strict=True):
                cand[r], w[r], found[r] = cc, ww, ff
            ok = found & (w > 1e-6)
            if ok.sum() < 3:
                break
            step_T, _ = umeyama(c[ok], cand[ok], w[ok])
            T_corr = step_T @ T_corr
            if np.linalg.norm(step_T[:3, 3]) < 1e-4 and np.allclose(
                step_T[:3, :3], np.eye(3), atol=1e-6
            ):
                break
        return T_corr


class _Step:
    """One fusion step's per-tile futures: cores (an empty one where a tile has none yet),
    borders and E-step contexts, each submitted once, when first needed."""

    def __init__(self, fusion: DaskFusion, tv: TiledVoxels) -> None:
        self.f, self.tv = fusion, tv
        self._borders: dict = {}
        self._contexts: dict = {}
        self._empty = None

    def core(self, t):
        if t in self.tv.cores:
            return self.tv.cores[t]
        if self._empty is None:
            self._empty = self.f._submit(_empty_core, self.tv.cores[next(iter(self.tv.cores))])
        return self._empty

    def border(self, t):
        if t not in self._borders:
            self._borders[t] = self.f._submit(
                _border, self.tv.cores[t], t, self.f.tile_cells, self.f.voxel
            )
        return self._borders[t]

    def context(self, t):
        if t not in self._contexts:
            near = [self.border(n) for n in tiles.neighbours(t) if n in self.tv.cores]
            self._contexts[t] = self.f._submit(_context, self.f.base, self.core(t), t, *near)
        return self._contexts[t]


# ----------------------------------------------------------------- worker-side functions
def _core(x) -> tiles.TileVoxels:
    """A tile's core from a future's value: a TileVoxels or an M-step's (core, stats)."""
    return x[0] if isinstance(x, tuple) else x


def _empty_core(like) -> tiles.TileVoxels:
    c = _core(like).voxels.class_probs.shape[1]
    return tiles.TileVoxels(
        VoxelMapArrays(np.zeros((0, 3)), np.zeros(0), np.zeros((0, c))), np.zeros(0, np.int64)
    )


def _border(core, t, tile_cells: int, voxel: float) -> dict:
    return tiles.border(_core(core), t, tile_cells, voxel)


def _context(fusion, core, t, *borders):
    return tiles.context(fusion, _core(core), t, list(borders))


def _m_step(fusion, core, t, tag: int, *e_outputs):
    parts = [e[t] for e in e_outputs if t in e]
    return tiles.m_step(fusion, _core(core), parts, tag)


def gathered(result):
    """``result`` (a :class:`~mapweave.pipeline.mission.MissionResult`) with its global map's
    voxels gathered from the workers and its fusion back to the plain one-process fusion, so
    it outlives the client."""
    gmap = result.global_map
    if isinstance(gmap.voxels, TiledVoxels):
        gmap.voxels = gmap.voxels.local()
    if isinstance(gmap.fusion, DaskFusion):
        gmap.fusion = gmap.fusion.base
    return result
