"""Collaborative semantic map fusion of paper 004 §IV-C over plain voxel arrays.

A local map is voxel centres (N, 3) in its own frame, occupancy probabilities (N,) and class
probabilities (N, C). :meth:`EMVoxelFusion.fuse` fuses one incoming map into the current
global map; :meth:`EMVoxelFusion.fuse_sequence` does it pairwise in arrival order (eq. 10).

The global map lives on a voxel lattice of edge ``voxel`` in the global frame (the paper's
global octomap at a fixed resolution): one voxel per cell, centres at (k + 0.5) * voxel.

1. Φ: incoming centres are mapped into the global frame with ``T_global_incoming``.
2. E-step (eq. 14): for each incoming voxel j, the candidates are the global voxels at the 8
   lattice centres surrounding it (the cube that always contains its nearest centre; an
   approximation of a radius search, exact for radius <= voxel / 2) that lie within
   ``radius``; the 5D descriptor cost is
   D_ij = |c_i - c_j|^2 / s_x^2 + (v_i - v_j)^2 / s_v^2 + label_penalty * [o_i != o_j]
   (the label term of eq. 14 compares integer labels, whose difference means nothing, so a
   mismatch indicator is used instead; it counts only when both voxels carry class evidence,
   see "Unlabelled voxels" below). Soft responsibilities are exp(-D/2), normalised
   together with an outlier term exp(-D_out/2), D_out = (radius / s_x)^2 (no match).
3. Alignment (``align``, ``fusion.em_align``; a step of this project, not of the paper): a
   weighted Umeyama step moves each incoming voxel towards its most responsible candidate,
   weighted by that responsibility (classification/hard EM; the soft mean over the 8 lattice
   neighbours is biased because they are not symmetric about the voxel), repeated
   ``iterations`` times on a random subsample of at most ``sample`` voxels. This absorbs
   registration errors below about half a voxel; larger ones alias to the wrong cell, so the
   registration must be that good.
4. Association (``association``, ``fusion.em_association``), on the (aligned) centres. One
   rule each, and no incoming voxel is dropped: it is fused with the global voxel the rule
   picks, or it is a new voxel of its own lattice cell.

   * ``"em"``, eq. (14) as the paper means it (nearest neighbour in the 5D descriptor): the
     lowest-cost candidate of the E-step. "No match" costs ``d_out`` and means a new voxel in
     the incoming voxel's own cell, so it is an option only while that cell is free; a taken
     own cell is itself a candidate (its centre is within sqrt(3)/2 voxel, inside ``radius``)
     and stands for it. This reaches into the 26 neighbouring cells.
   * ``"cell"``: the global voxel of its own lattice cell when there is one, else new.

   Several incoming voxels of one target are all fused into it, one after another (labelled
   ones first, then by cost): eqs. (18)-(19) are products of odds, so this is the Bayes update
   by each of them; several new ones in one free cell make one new voxel. Occupancy by eq.
   (18), class probabilities by eq. (19) and the label by eq. (20). Which association is the
   default, and why, is measured in docs/fusion.md.

Eq. (19) uses the class model of the local maps' eq. (9) (``class_model``, from
``mapping.semantic_model`` unless ``fusion.class_fusion`` names another; issue 24 item 6), so
that fusing two maps is the same Bayes update as the one that built each of them:
``categorical``, one categorical variable per voxel, fuses by the normalised product
``q_a q_b / (1/C)``; ``binary``, eq. (19) as printed, fuses per class as a binary Bayes filter
with prior 1/C and renormalises the C results to a distribution (the paper leaves that
implicit). Approximation of the binary form: the maps carry renormalised distributions (the
messages' top-k), not the per-class posteriors, so fusing two binary maps is not exactly the
map one agent would have built from both maps' observations; under ``categorical`` it is
(up to the eps clipping and the messages' quantisation). Two agents at 0.6 for one of 19
classes give 0.976 categorically and 0.855 by the binary form; which one is the default, and
why, is measured in docs/fusion.md ("Class model of eqs. (9) and (19)").

Unlabelled voxels (a refinement of the paper, issue 6): most occupied voxels of a mission map
were never seen by the camera; their class distribution is uniform, or nearly so after the top-k
quantisation of the map messages (the quantised top-3 fall just below 1/C, so the argmax is the
4th class, a label nobody observed). :func:`informative` tells them apart (max - min class
probability above ``UNLABELLED_MARGIN``); they take no part in the label term of the E-step,
they are the prior in eq. (19) (the other side is kept as it is; two of them give the exact
uniform), and :meth:`EMVoxelFusion.to_lattice` keeps, of equally occupied voxels sharing a
cell, the most confident one. Measured on ``mapweave demo --quick``'s maps, this and the cell
gate (the association ``"cell"``) turn fused overlap accuracy from below each local map's to
at or above it.

Cost: sorting keys and ``searchsorted`` lookups, O(N log N); see bench/bench_fusion.py.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from mapweave.errors import InputError
from mapweave.fusion.lattice import (
    KeyTable,
    cell_index,
    centers_of,
    check_on_lattice,
    encode,
    offset_key,
)
from mapweave.geometry import transform_points, umeyama

log = logging.getLogger(__name__)


@dataclass
class VoxelMapArrays:
    """Voxel centres (N, 3) float64, occupancy (N,) float32, class probabilities (N, C) float32."""

    centers: np.ndarray
    occupancy: np.ndarray
    class_probs: np.ndarray

    def __post_init__(self) -> None:
        self.centers = np.asarray(self.centers, dtype=np.float64)
        n = len(self.centers)
        if self.centers.ndim != 2 or self.centers.shape[1] != 3:
            raise InputError(
                f"expected (N, 3) voxel centres, got {self.centers.shape}", field="centers"
            )
        self.occupancy = np.asarray(self.occupancy, dtype=np.float32).reshape(-1)
        self.class_probs = np.asarray(self.class_probs, dtype=np.float32)
        if len(self.occupancy) != n:
            raise InputError(f"{len(self.occupancy)} occupancies for {n} voxels", field="occupancy")
        if self.class_probs.ndim != 2 or len(self.class_probs) != n:
            raise InputError(
                f"expected ({n}, C) class probabilities, got {self.class_probs.shape}",
                field="class_probs",
            )
        for name in ("centers", "occupancy", "class_probs"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise InputError("contains NaN or infinite values", field=name)

    def __len__(self) -> int:
        return len(self.centers)

    @property
    def labels(self) -> np.ndarray:
        """Most likely class per voxel (eq. 20)."""
        return np.argmax(self.class_probs, axis=1)

    @classmethod
    def from_voxels(cls, voxels) -> VoxelMapArrays:
        """From any object with ``centers``, ``occupancy`` and ``probabilities`` (e.g. the
        ``VoxelQuery`` of :class:`mapweave.mapping.voxel_map.SemanticVoxelMap`)."""
        return cls(voxels.centers, voxels.occupancy, voxels.probabilities)

    def transformed(self, T: np.ndarray) -> VoxelMapArrays:
        return VoxelMapArrays(transform_points(T, self.centers), self.occupancy, self.class_probs)


@dataclass
class FusionStats:
    """What one pairwise fusion did: ``matched`` incoming voxels fused into existing global
    voxels (``pairs``: (global index, incoming index), a global voxel may appear more than
    once), ``added`` new voxels, ``duplicates`` further incoming voxels fused into a new voxel
    of the same cell; ``matched + added + duplicates`` is the incoming voxel count."""

    matched: int
    added: int
    duplicates: int
    T_correction: np.ndarray
    pairs: np.ndarray = field(repr=False)
    label_changed: int = 0


UNLABELLED_MARGIN = 0.01  # max - min class probability below which a voxel has no label


def _odds(p: np.ndarray, eps: float) -> np.ndarray:
    """p / (1 - p) in float32 with p clipped to [eps, 1 - eps]."""
    p = np.maximum(np.asarray(p, dtype=np.float32), np.float32(eps))
    np.minimum(p, np.float32(1.0 - eps), out=p)
    return p / (np.float32(1.0) - p)


def fuse_occupancy(
    p_a: np.ndarray, p_b: np.ndarray, prior: float = 0.5, eps: float = 1e-3
) -> np.ndarray:
    """Eq. (18): odds(fused) = odds(a) * odds(b) / odds(prior)."""
    o = _odds(p_a, eps) * _odds(p_b, eps) * np.float32((1.0 - prior) / prior)
    return (o / (1.0 + o)).astype(np.float32)


def informative(q: np.ndarray, margin: float = UNLABELLED_MARGIN) -> np.ndarray:
    """(N,) bool: the voxel carries class evidence (its distribution is not flat within
    ``margin``). Voxels that were never labelled are uniform, or nearly so after the top-k
    quantisation of :mod:`mapweave.fusion.messages`, and their argmax is an artefact."""
    q = np.asarray(q)
    return (q.max(axis=1) - q.min(axis=1)) > margin


CLASS_MODELS = ("categorical", "binary")


def class_terms(q: np.ndarray, model: str, eps: float = 1e-3) -> np.ndarray:
    """Per-voxel log-space evidence (N, C) float32 of class distributions ``q`` clipped to
    [eps, 1 - eps], in which independent observations add: ``log q`` (``categorical``, up to a
    per-voxel constant) or ``logit q - logit(1/C)`` (``binary``: each class its own binary
    variable with prior 1/C, the odds form of eqs. (9) and (19))."""
    C = q.shape[1]
    p = np.clip(np.asarray(q, dtype=np.float32), np.float32(eps), np.float32(1.0 - eps))
    if model == "categorical":
        return np.log(p)
    return np.log(p / (np.float32(1.0) - p)) + np.float32(np.log(C - 1.0))


def class_readout(s: np.ndarray, model: str) -> np.ndarray:
    """Class distributions (N, C) float32 of summed :func:`class_terms` ``s``: the softmax
    (``categorical``) or the per-class posteriors ``sigmoid(s + logit(1/C))`` renormalised over
    the classes (``binary``; the paper leaves the renormalisation implicit)."""
    s = np.asarray(s, dtype=np.float32)
    if model == "categorical":
        e = np.exp(s - s.max(axis=1, keepdims=True))
    else:
        e = np.float32(1.0) / (np.float32(1.0) + np.exp(np.float32(np.log(s.shape[1] - 1.0)) - s))
    return (e / e.sum(axis=1, keepdims=True)).astype(np.float32)


def fuse_class_probs(
    q_a: np.ndarray, q_b: np.ndarray, eps: float = 1e-3, model: str = "categorical"
) -> np.ndarray:
    """Eq. (19), prior 1/C, in the class model of the local maps (``model``, issue 24 item 6).

    ``binary``: eq. (19) as printed, per class in odds form, then renormalised over the classes
    (two agents at 0.6 for one of 19 classes, the rest spread evenly: 0.855). ``categorical``:
    the same Bayes update for one categorical variable per voxel, the normalised product
    ``q_a q_b / (1/C)`` (0.976 there), which is what one map would hold had it made both maps'
    observations under the categorical eq. (9). Inputs clipped to [eps, 1 - eps].

    A side without class evidence (:func:`informative` false) is the prior: the other side is
    kept unchanged, and two such sides give the exact uniform distribution (eq. (19) would give
    nearly the same, but the quantisation residue of the messages would pick a spurious label).
    """
    C = q_a.shape[1]
    o = class_readout(class_terms(q_a, model, eps) + class_terms(q_b, model, eps), model)
    ia, ib = informative(q_a), informative(q_b)
    o[ia & ~ib] = q_a[ia & ~ib]
    o[~ia & ib] = q_b[~ia & ib]
    o[~ia & ~ib] = np.float32(1.0 / C)
    return o


_CUBE = [(dx, dy, dz) for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]


class EMVoxelFusion:
    """EM voxel association and Bayesian fusion on a lattice; see the module docstring."""

    def __init__(
        self,
        *,
        voxel: float = 0.2,
        radius: float = 0.3,
        sigma_pos: float = 0.1,
        sigma_occ: float = 0.3,
        label_penalty: float = 1.0,
        iterations: int = 3,
        sample: int = 50_000,
        seed: int = 0,
        association: str = "cell",
        align: bool = True,
        class_model: str = "categorical",
    ) -> None:
        if association not in ("cell", "em"):
            raise InputError(
                f"association must be 'cell' or 'em', got {association!r}", field="association"
            )
        if class_model not in CLASS_MODELS:
            raise InputError(
                f"class_model must be one of {CLASS_MODELS}, got {class_model!r}",
                field="class_model",
            )
        self.voxel, self.radius = voxel, radius
        self.sigma_pos, self.sigma_occ = sigma_pos, sigma_occ
        self.label_penalty, self.iterations = label_penalty, iterations
        self.sample, self.seed = sample, seed
        self.association, self.align = association, align
        self.class_model = class_model
        self.d_out = (radius / sigma_pos) ** 2

    @classmethod
    def from_config(
        cls, cfg, voxel: float = 0.2, semantic_model: str = "categorical"
    ) -> EMVoxelFusion:
        """From a :class:`mapweave.config.FusionConfig`, the maps' voxel size and the class
        model of the local maps (``mapping.semantic_model``), which eq. (19) follows unless
        ``cfg.class_fusion`` names another."""
        return cls(
            voxel=voxel,
            radius=cfg.em_radius_m,
            sigma_pos=cfg.em_sigma_m,
            sigma_occ=cfg.em_sigma_occ,
            label_penalty=cfg.em_label_penalty,
            iterations=cfg.em_iterations,
            seed=cfg.seed,
            association=cfg.em_association,
            align=cfg.em_align,
            class_model=semantic_model if cfg.class_fusion == "model" else cfg.class_fusion,
        )

    def to_lattice(self, m: VoxelMapArrays, T: np.ndarray, combine: bool = False) -> VoxelMapArrays:
        """Φ(m) snapped to the global lattice; of voxels sharing a cell the most occupied stays,
        and of equally occupied ones the most confident (a labelled voxel over an unlabelled).

        ``combine``: the class probabilities of the voxels sharing a cell are combined instead
        by the Bayes update of eq. (9) in ``class_model`` (one factor per voxel: the normalised
        product, or per-class odds), for voxels that are independent observations of one cell,
        e.g. the submaps of one agent (``MissionPipeline._render``); unlabelled ones contribute
        nothing.
        """
        ijk = cell_index(transform_points(np.asarray(T, dtype=np.float64), m.centers), self.voxel)
        keys = encode(ijk)
        order = np.lexsort((-m.class_probs.max(axis=1), -m.occupancy, keys))
        _, first = np.unique(keys[order], return_index=True)
        keep = order[first]
        probs = m.class_probs[keep]
        if combine:
            probs = _combine_in_cells(m.class_probs[order], first, self.class_model)
        return VoxelMapArrays(centers_of(ijk[keep], self.voxel), m.occupancy[keep], probs)

    def fuse_sequence(
        self, maps: list[tuple[VoxelMapArrays, np.ndarray]]
    ) -> tuple[VoxelMapArrays, list[FusionStats]]:
        """Eq. (10): start from the first map and fuse the others one by one in this order."""
        if not maps:
            raise InputError("no maps to fuse", field="maps")
        fused, stats = self.to_lattice(*maps[0]), []
        for m, T in maps[1:]:
            fused, s = self.fuse(fused, m, T)
            stats.append(s)
        return fused, stats

    def fuse(
        self, global_map: VoxelMapArrays, incoming: VoxelMapArrays, T_global_incoming: np.ndarray
    ) -> tuple[VoxelMapArrays, FusionStats]:
        """Fuse ``incoming`` (in its own frame) into ``global_map`` (on the lattice)."""
        if global_map.class_probs.shape[1] != incoming.class_probs.shape[1]:
            raise InputError(
                f"class counts differ: {global_map.class_probs.shape[1]} vs "
                f"{incoming.class_probs.shape[1]}",
                field="class_probs",
            )
        check_on_lattice(global_map.centers, self.voxel, "global_map.centers")
        table = KeyTable(encode(cell_index(global_map.centers, self.voxel)))
        # global attributes in key order, so the lookups below gather nearly sequentially
        ctx = (
            table,
            global_map.occupancy[table.order] / np.float32(self.sigma_occ),
            _evidence_labels(global_map.class_probs)[table.order],
        )
        in_labels = _evidence_labels(incoming.class_probs)
        T = np.asarray(T_global_incoming, dtype=np.float64)
        T_corr = (
            self.refine_alignment(ctx, global_map, incoming, in_labels, T)
            if self.align
            else np.eye(4)
        )
        centers = transform_points(T_corr @ T, incoming.centers)
        best_cost, best_row, _ = self._e_step(ctx, centers, incoming.occupancy, in_labels)
        return self._m_step(table, global_map, incoming, centers, best_cost, best_row, T_corr)

    def _e_step(self, ctx, centers, occ, labels):
        """Per incoming voxel: the lowest eq. (14) cost among its candidates (inf when none),
        that candidate's global row (-1 when none) and its responsibility against the others
        and the no-match term."""
        table, g_occ, g_labels = ctx
        v = self.voxel
        base = np.floor(centers / v - 0.5).astype(np.int64)
        base_key = encode(base)
        order = np.argsort(base_key)  # work in key order: sorted lookups, then scatter back
        key = base_key[order]
        frac = (centers[order] / v - 0.5 - base[order]).astype(np.float32)  # in [0, 1)^3
        sq = [np.stack([f * f, (1 - f) * (1 - f)]) for f in frac.T]  # per axis, offset 0 / 1
        occ_s = occ[order] / np.float32(self.sigma_occ)
        lab_s = labels[order]
        scale = np.float32((v / self.sigma_pos) ** 2)
        r2 = np.float32((self.radius / v) ** 2)
        best = np.full(len(key), np.inf, dtype=np.float32)
        best_pos = np.full(len(key), -1, dtype=np.int64)
        total = np.zeros(len(key), dtype=np.float32)
        for d in _CUBE:
            pos = table.find_sorted(key + offset_key(d))
            d2 = sq[0][d[0]] + sq[1][d[1]] + sq[2][d[2]]  # squared distance in voxel units
            h = np.maximum(pos, 0)
            col = (
                d2 * scale
                + (g_occ[h] - occ_s) ** 2
                + np.float32(self.label_penalty)
                * ((g_labels[h] != lab_s) & (g_labels[h] >= 0) & (lab_s >= 0))
            )
            col[(pos < 0) | (d2 > r2)] = np.inf
            total += np.exp(np.float32(-0.5) * col)
            better = col < best
            best[better], best_pos[better] = col[better], pos[better]
        resp = np.exp(np.float32(-0.5) * best) / (total + np.float32(np.exp(-0.5 * self.d_out)))
        n = len(key)
        out_cost, out_row, out_resp = (
            np.empty(n, np.float32),
            np.empty(n, np.int64),
            np.empty(n, np.float32),
        )
        out_cost[order], out_resp[order] = best, resp
        out_row[order] = np.where(best_pos >= 0, table.order[np.maximum(best_pos, 0)], -1)
        return out_cost, out_row, out_resp

    def refine_alignment(self, ctx, gmap, inc, in_labels, T) -> np.ndarray:
        """The alignment step (``align``, not in the paper): a hard-EM rigid correction (4x4,
        global frame) on a subsample; see the module docstring."""
        T_corr = np.eye(4)
        n = len(inc)
        if self.iterations == 0 or n < 3:
            return T_corr
        rng = np.random.default_rng(self.seed)
        sub = rng.choice(n, self.sample, replace=False) if n > self.sample else np.arange(n)
        for _ in range(self.iterations):
            c = transform_points(T_corr @ T, inc.centers[sub])
            _, row, w = self._e_step(ctx, c, inc.occupancy[sub], in_labels[sub])
            ok = (row >= 0) & (w > 1e-6)
            if ok.sum() < 3:
                break
            step, _ = umeyama(c[ok], gmap.centers[row[ok]], w[ok])
            T_corr = step @ T_corr
            if np.linalg.norm(step[:3, 3]) < 1e-4 and np.allclose(
                step[:3, :3], np.eye(3), atol=1e-6
            ):
                break
        log.debug("EM alignment correction: %s", T_corr[:3, 3])
        return T_corr

    def _m_step(self, table, gmap, inc, centers, best_cost, best_row, T_corr):
        """Association (``cell`` or ``em``, see the module docstring), then eqs. (18)-(20) on
        every pair and the rest appended; no incoming voxel is dropped."""
        ijk = cell_index(centers, self.voxel)
        keys = encode(ijk)
        own = table.find(keys)  # global row of the incoming voxel's own cell, -1 when free
        if self.association == "cell":
            target = own
        else:  # eq. (14): the cheapest candidate; "no match" (cost d_out) only in a free cell
            target = np.where(
                own >= 0,
                np.where(best_row >= 0, best_row, own),
                np.where(best_cost < self.d_out, best_row, -1),
            )
        return self.fuse_targets(gmap, inc, ijk, keys, target, best_cost, T_corr)

    def fuse_targets(self, gmap, inc, ijk, keys, target, best_cost, T_corr):
        """Eqs. (18)-(20) of each incoming voxel into its ``target`` row of ``gmap`` (-1: a new
        voxel of its own cell, ``ijk`` / ``keys``); the fused map and the stats. The second half
        of the M-step, also run per spatial tile (:mod:`mapweave.fusion.tiles`)."""
        n_g = len(gmap)
        new_mask = target < 0
        new_keys, first, inv_new = np.unique(keys[new_mask], return_index=True, return_inverse=True)
        target = target.copy()
        target[new_mask] = n_g + inv_new.reshape(-1)
        new_ijk = ijk[np.flatnonzero(new_mask)[first]]
        occ = np.concatenate([gmap.occupancy, np.zeros(len(new_keys), np.float32)])
        probs = np.concatenate(
            [gmap.class_probs, np.zeros((len(new_keys), gmap.class_probs.shape[1]), np.float32)]
        )
        # several incoming voxels of one target are fused one after another (eq. 18-19 are
        # products of odds), labelled ones first, then by eq. (14) cost; the first one of a new
        # cell becomes that voxel
        unlab = ~informative(inc.class_probs)
        order = np.lexsort((best_cost, unlab, target))
        t_sorted = target[order]
        starts = np.r_[0, np.flatnonzero(np.diff(t_sorted)) + 1]
        rank = np.arange(len(order)) - np.repeat(starts, np.diff(np.r_[starts, len(order)]))
        rows0 = probs[:n_g].argmax(axis=1)
        for r in range(int(rank.max()) + 1 if len(rank) else 0):
            sel = order[rank == r]
            t = target[sel]
            if r == 0:
                init = t >= n_g
                occ[t[init]] = inc.occupancy[sel[init]]
                probs[t[init]] = inc.class_probs[sel[init]]
                sel, t = sel[~init], t[~init]
            occ[t] = fuse_occupancy(occ[t], inc.occupancy[sel])  # eq. (18)
            # eq. (19) in the local maps' class model
            probs[t] = fuse_class_probs(probs[t], inc.class_probs[sel], model=self.class_model)
        fused = VoxelMapArrays(
            np.concatenate([gmap.centers, centers_of(new_ijk, self.voxel)]), occ, probs
        )
        into_global = target < n_g
        j = np.flatnonzero(into_global)
        i = target[j]
        touched = np.unique(i)
        changed = int(np.sum(rows0[touched] != probs[touched].argmax(axis=1)))  # eq. (20)
        stats = FusionStats(
            matched=len(j),
            added=len(new_keys),
            duplicates=int(new_mask.sum()) - len(new_keys),
            T_correction=T_corr,
            pairs=np.column_stack([i, j]),
            label_changed=changed,
        )
        return fused, stats


def _combine_in_cells(
    q_sorted: np.ndarray, starts: np.ndarray, model: str, eps: float = 1e-3
) -> np.ndarray:
    """Per group of rows (``starts`` of each group in ``q_sorted``): the Bayes update by every
    row of the group in the class model ``model`` (the normalised product, or per-class odds)."""
    return class_readout(np.add.reduceat(class_terms(q_sorted, model, eps), starts, axis=0), model)


def _evidence_labels(q: np.ndarray) -> np.ndarray:
    """Eq. (20) labels for association, -1 where the voxel has no class evidence."""
    return np.where(informative(q), q.argmax(axis=1), -1)


def label_effects(
    q_global: np.ndarray, q_incoming: np.ndarray, q_fused: np.ndarray, true_labels: np.ndarray
) -> dict[str, int]:
    """Counts over fused pairs (rows aligned) given ground-truth labels (Tables I-II of 004).

    ``corrected``: at least one input had a false label and the fused label is true;
    ``strengthened``: both inputs were true and the fused probability of the true class exceeds
    both inputs'; ``kept_false``: exactly one input was true and the fused label is false;
    ``corrupted``: both inputs were true and the fused label is false.
    """
    la, lb, lf = q_global.argmax(1), q_incoming.argmax(1), q_fused.argmax(1)
    ta, tb, tf = la == true_labels, lb == true_labels, lf == true_labels
    rows = np.arange(len(true_labels))
    p_true = [q[rows, true_labels] for q in (q_global, q_incoming, q_fused)]
    return {
        "pairs": int(len(true_labels)),
        "corrected": int(np.sum(~(ta & tb) & tf)),
        "strengthened": int(np.sum(ta & tb & (p_true[2] > np.maximum(p_true[0], p_true[1])))),
        "kept_false": int(np.sum((ta ^ tb) & ~tf)),
        "corrupted": int(np.sum(ta & tb & ~tf)),
    }
