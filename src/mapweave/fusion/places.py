"""Place descriptors: which keyframes of two agents are worth registering.

A keyframe's place descriptor (paper 000 §3.4's candidate selection for keyframes without
shared landmarks) describes its cloud (the mission passes the keyframe's local submap: its
scan merged with its neighbours', which evens out a sparse or non-repetitive scan pattern)
by geometry alone, with the class histogram of its submap beside it when there are classes:

1. the cloud is thinned to one point per ``voxel`` (so point density, beam count and scan
   pattern weigh little: a cell counts surface, not returns) and cut into ``rings`` range
   rings of ``sectors`` sectors around the sensor, out to ``max_range`` horizontally;
2. each (ring, sector) cell keeps its height above its *local ground*: the highest minus the
   lowest point in the cell (0 for an empty cell), so nothing depends on the sensor's height
   above the ground or on where the frame's origin sits; a tilt of a few degrees (a frame not
   levelled by an IMU) shifts a 2 m cell's span by a few centimetres only (approximation:
   larger tilts are not levelled first);
3. three parts, each unit-normalised on its own: the ring key of heights (each ring averaged
   over its sectors, yaw-invariant, as Scan Context's ring key), the ring key of occupancy
   (the fraction of each ring's sectors holding a point) and the full (ring x sector) height
   matrix, compared at the best circular sector shift (Scan Context; yaw-invariant up to half a
   sector);
4. the class histogram of the keyframe's submap (unit-normalised; zero without classes).

Two similarities in [0, 1] come out of :meth:`PlaceDescriptors.similarity`: ``geometry``, the
mean of the three geometric parts' cosines, and ``semantics``, the mean of ``geometry`` and the
histogram cosine, only where both keyframes carry classes (NaN elsewhere). Because every part is
normalised on its own, a missing histogram cannot cap the geometric similarity (before issue
22 the halves shared one unit vector, so a class-less pair scored at most 0.5 against a 0.9
threshold: nothing matched).

:func:`ranked_candidates` turns the similarities into candidate pairs, ranked, with the source
that proposed each (``landmarks``: the semantic keyframe matcher, ``semantics``, ``geometry``),
under a gate (``mission.place_gate``, paper 000 §3.4: "only keyframes with matching semantic
information proceed" to registration): ``"none"`` registers the landmark pairs only (the
paper), ``"without_landmarks"`` adds a place pair only where one of its keyframes holds no
landmark (the landmark matcher cannot pair it), ``"all"`` adds the place pairs of every
keyframe. The count per agent pair is bounded by ``limit`` (``mission.max_registrations``).

Plain arrays in, arrays out: the caller (:class:`mapweave.pipeline.mission.MissionPipeline`)
passes each keyframe's cloud (in the keyframe frame) and its submap's occupied-voxel labels.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

#: Range rings (20 rings of 2 m out to 40 m, Scan Context's layout).
RINGS = 20
#: Sectors per ring (6 degrees each).
SECTORS = 60
#: Points beyond this horizontal range (m) are left out (the LiDARs' useful range).
MAX_RANGE_M = 40.0
#: The cloud is thinned to one point per voxel of this size (m) before the cells are filled.
VOXEL_M = 0.4
#: Where the candidates come from, in the order they are listed and attributed.
SOURCES = ("landmarks", "semantics", "geometry")
PLACE_GATES = ("all", "without_landmarks", "none")


@dataclass
class PlaceDescriptors:
    """The place descriptors of one agent's keyframes (see the module docstring); every row of
    each part is unit length (a zero row: an empty cloud, or no classes)."""

    ring_height: np.ndarray  # (K, rings)
    ring_occupancy: np.ndarray  # (K, rings)
    context: np.ndarray  # (K, rings, sectors), unit Frobenius norm
    classes: np.ndarray  # (K, C) class histogram

    def __len__(self) -> int:
        return len(self.ring_height)

    @property
    def has_classes(self) -> np.ndarray:
        """(K,) whether each keyframe's submap carries class evidence."""
        return np.linalg.norm(self.classes, axis=1) > 0

    def similarity(self, other: PlaceDescriptors) -> dict[str, np.ndarray]:
        """``{"semantics": (K, K'), "geometry": (K, K')}`` similarities in [0, 1] with
        ``other``'s keyframes; ``semantics`` is NaN where either keyframe has no classes."""
        geo = (
            self.ring_height @ other.ring_height.T
            + self.ring_occupancy @ other.ring_occupancy.T
            + context_similarity(self.context, other.context)
        ) / 3.0
        both = self.has_classes[:, None] & other.has_classes[None, :]
        sem = np.where(both, 0.5 * (geo + self.classes @ other.classes.T), np.nan)
        return {"semantics": sem, "geometry": geo}


def context_similarity(a: np.ndarray, b: np.ndarray, chunk: int = 64) -> np.ndarray:
    """(Ka, Kb) cosine of two sets of unit (rings, sectors) matrices at the best circular
    sector shift: the circular cross-correlation along the sectors (by FFT), maximised."""
    sectors = a.shape[2]
    fb = np.fft.rfft(b, axis=2)
    out = np.zeros((len(a), len(b)))
    for s in range(0, len(a), chunk):
        fa = np.fft.rfft(a[s : s + chunk], axis=2)
        corr = np.fft.irfft(np.einsum("irf,jrf->ijf", np.conj(fa), fb), n=sectors, axis=2)
        out[s : s + chunk] = corr.max(axis=2) if sectors else 0.0
    return np.clip(out, 0.0, 1.0)


def place_descriptors(
    clouds: Iterable[np.ndarray],
    labels: Iterable[np.ndarray | None],
    num_classes: int,
    *,
    rings: int = RINGS,
    sectors: int = SECTORS,
    max_range: float = MAX_RANGE_M,
    voxel: float = VOXEL_M,
) -> PlaceDescriptors:
    """The descriptors of a list of keyframes (see the module docstring).

    ``clouds``: each keyframe's points (N, 3) in its own frame; ``labels``: the class ids of its
    submap's occupied voxels (negative = unlabelled), None for a keyframe without a submap (a
    zero histogram); both in keyframe order."""
    rh, ro, ctx, hist = [], [], [], []
    for p, lab in zip(clouds, labels, strict=True):
        h = _cell_heights(np.asarray(p, float).reshape(-1, 3), rings, sectors, max_range, voxel)
        rh.append(unit(h.mean(axis=1)))
        ro.append(unit((h > 0).mean(axis=1)))
        ctx.append(unit(h))
        counts = np.zeros(num_classes)
        if lab is not None and num_classes > 0:
            lab = np.asarray(lab, int)
            counts = np.bincount(lab[(lab >= 0) & (lab < num_classes)], minlength=num_classes)
        hist.append(unit(counts.astype(float)))
    k = len(rh)
    return PlaceDescriptors(
        np.array(rh).reshape(k, rings),
        np.array(ro).reshape(k, rings),
        np.array(ctx).reshape(k, rings, sectors),
        np.array(hist).reshape(k, num_classes),
    )


def _cell_heights(p, rings, sectors, max_range, voxel) -> np.ndarray:
    """(rings, sectors) height of each cell's highest point above its lowest, after thinning
    the cloud to one point per ``voxel``."""
    r = np.hypot(p[:, 0], p[:, 1])
    p = p[r < max_range]
    if len(p):
        _, first = np.unique(np.floor(p / voxel).astype(np.int64), axis=0, return_index=True)
        p = p[first]
    r = np.hypot(p[:, 0], p[:, 1])
    ri = np.minimum((r / max_range * rings).astype(int), rings - 1)
    ang = (np.arctan2(p[:, 1], p[:, 0]) + np.pi) / (2 * np.pi)
    cell = ri * sectors + (ang * sectors).astype(int) % sectors
    hi = np.full(rings * sectors, -np.inf)
    lo = np.full(rings * sectors, np.inf)
    np.maximum.at(hi, cell, p[:, 2])
    np.minimum.at(lo, cell, p[:, 2])
    h = np.where(np.isfinite(hi), hi - lo, 0.0)
    return h.reshape(rings, sectors)


@dataclass
class Candidates:
    """Candidate keyframe pairs (i of agent a, j of agent b), in registration order, and the
    source (one of :data:`SOURCES`) that proposed each."""

    pairs: np.ndarray  # (M, 2)
    sources: np.ndarray  # (M,) str

    def by_source(self) -> dict[str, int]:
        """``{"landmarks": n, "semantics": n, "geometry": n}``."""
        return {s: int(np.sum(self.sources == s)) for s in SOURCES}


def ranked_candidates(
    landmark_pairs: np.ndarray,
    sims: dict[str, np.ndarray],
    has_a: np.ndarray,
    has_b: np.ndarray,
    *,
    gate: str = "all",
    per_keyframe: int = 2,
    min_similarity: float = 0.0,
    limit: int | None = None,
) -> Candidates:
    """The landmark matcher's pairs in their order, then the place pairs the ``gate`` lets
    through, ranked, without repeats, at most ``limit``.

    ``sims``: per place source (``semantics``, ``geometry``) a (Ka, Kb) similarity (NaN: the
    source has no opinion). Each keyframe of the agent with more keyframes (a on a tie) gets
    its ``per_keyframe`` most similar partners per source with similarity >=
    ``min_similarity``; the place pairs are listed by their rank (every keyframe's best
    partner first), then by similarity, the sources interleaved in :data:`SOURCES` order, so a
    bound ``limit`` keeps each keyframe's best guesses from every source. A pair proposed by
    several sources is attributed to the first. ``has_a`` / ``has_b``: whether each keyframe
    holds a landmark (``gate`` ``without_landmarks`` keeps a place pair only if one does not).
    """
    if gate not in PLACE_GATES:
        raise ValueError(f"place gate {gate!r} is not one of {PLACE_GATES}")
    lm = np.asarray(landmark_pairs, int).reshape(-1, 2)
    rows = [(-1, -1.0, 0, int(i), int(j)) for i, j in lm]  # (rank, -sim, source, i, j)
    if gate != "none":
        for s, name in enumerate(SOURCES[1:], start=1):
            if name in sims:
                rows += _place_rows(sims[name], s, per_keyframe, min_similarity)
    if gate == "without_landmarks":
        has_a, has_b = np.asarray(has_a, bool), np.asarray(has_b, bool)
        rows = [r for r in rows if r[2] == 0 or not (has_a[r[3]] and has_b[r[4]])]
    rows.sort(key=lambda r: r[:3])
    seen, pairs, srcs = set(), [], []
    for _, _, s, i, j in rows:
        if (i, j) in seen:
            continue
        seen.add((i, j))
        pairs.append((i, j))
        srcs.append(SOURCES[s])
    pairs, srcs = pairs[:limit], srcs[:limit]
    return Candidates(np.array(pairs, int).reshape(-1, 2), np.array(srcs, dtype=object))


def _place_rows(sim: np.ndarray, source: int, k: int, min_similarity: float) -> list[tuple]:
    """(rank, -similarity, source, i, j) of each keyframe's ``k`` best partners (rows of
    the longer side of ``sim``)."""
    sim = np.asarray(sim, float)
    if sim.size == 0 or k <= 0:
        return []
    flip = sim.shape[1] > sim.shape[0]
    s = sim.T if flip else sim
    filled = np.where(np.isnan(s), -np.inf, s)
    top = np.argsort(-filled, axis=1, kind="stable")[:, : min(k, s.shape[1])]
    out = []
    for i in range(s.shape[0]):
        for rank, j in enumerate(top[i]):
            v = filled[i, j]
            if np.isfinite(v) and v >= min_similarity:
                a, b = (int(j), i) if flip else (i, int(j))
                out.append((rank, -float(v), source, a, b))
    return out


def candidate_pairs(
    semantic: np.ndarray,
    sim: np.ndarray,
    has_a: np.ndarray,
    has_b: np.ndarray,
    *,
    gate: str = "all",
    per_keyframe: int = 2,
    min_similarity: float = 0.0,
    limit: int | None = None,
) -> np.ndarray:
    """(M, 2) pairs of :func:`ranked_candidates` with one place similarity ``sim``."""
    return ranked_candidates(
        semantic,
        {"geometry": sim},
        has_a,
        has_b,
        gate=gate,
        per_keyframe=per_keyframe,
        min_similarity=min_similarity,
        limit=limit,
    ).pairs


def unit(v: np.ndarray) -> np.ndarray:
    """``v`` scaled to unit length (over all its entries); a zero vector stays zero."""
    n = np.linalg.norm(v)
    return v / n if n > 0 else v
