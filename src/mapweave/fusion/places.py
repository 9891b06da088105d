"""Place descriptors: which keyframes of two agents are worth registering.

A keyframe's place descriptor (paper 000 §3.4's candidate selection for keyframes without
shared landmarks) is a yaw-invariant ring key of its cloud, as in Scan Context, concatenated
with the class histogram of its submap. The cloud around the sensor is cut into
:data:`RINGS` range rings of :data:`SECTORS` sectors each, out to :data:`MAX_RANGE_M`; each
cell keeps the highest point (heights counted from :data:`HEIGHT_OFFSET_M` below the sensor,
so an empty cell, 0, is below every point); averaging each ring over its sectors drops the
yaw. Both halves are unit vectors and the row is scaled by 1/sqrt(2), so the dot product of
two descriptors is a similarity in [-1, 1] (in [0, 1] here: every entry is >= 0).

Plain arrays in, arrays out: the caller (:class:`mapweave.pipeline.mission.MissionPipeline`)
passes each keyframe's cloud (in the keyframe frame) and its submap's occupied-voxel labels.

:func:`candidate_pairs` joins the semantic matcher's pairs and the place-descriptor pairs under
a gate (``mission.place_gate``, paper 000 §3.4: "only keyframes with matching semantic
information proceed" to registration): ``"none"`` registers the semantic pairs only (the
paper), ``"without_landmarks"`` adds a place pair only where one of its keyframes holds no
landmark (the semantic matcher cannot pair it), ``"all"`` adds the place pairs of every
keyframe.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

#: Range rings of the ring key (20 rings of 2 m out to 40 m, Scan Context's layout).
RINGS = 20
#: Sectors per ring (6 degrees each); the ring key averages over them, so only its
#: resolution of the highest point per cell depends on this.
SECTORS = 60
#: Points beyond this horizontal range (m) are left out (the LiDARs' useful range).
MAX_RANGE_M = 40.0
#: Heights are counted from this far (m) below the sensor and clipped at 0, so that ground and
#: low structure add to the key and an empty cell (0) stays below every point.
HEIGHT_OFFSET_M = 5.0


def place_descriptors(
    clouds: Iterable[np.ndarray],
    labels: Iterable[np.ndarray | None],
    num_classes: int,
    *,
    rings: int = RINGS,
    sectors: int = SECTORS,
    max_range: float = MAX_RANGE_M,
) -> np.ndarray:
    """(K, rings + num_classes) unit-scaled rows, one per keyframe: the ring key of the max
    height per (ring, sector) cell averaged over sectors (yaw-invariant), then the class
    histogram of the keyframe's submap.

    ``clouds``: each keyframe's points (N, 3) in its own frame; ``labels``: the class ids of its
    submap's occupied voxels (negative = unlabelled), None for a keyframe without a submap (a
    zero histogram); both in keyframe order."""
    rows = []
    for p, lab in zip(clouds, labels, strict=True):
        r = np.hypot(p[:, 0], p[:, 1])
        ok = r < max_range
        ri = np.minimum((r[ok] / max_range * rings).astype(int), rings - 1)
        si = ((np.arctan2(p[ok, 1], p[ok, 0]) + np.pi) / (2 * np.pi) * sectors).astype(
            int
        ) % sectors
        h = np.full(rings * sectors, 0.0)
        np.maximum.at(h, ri * sectors + si, np.clip(p[ok, 2] + HEIGHT_OFFSET_M, 0, None))
        ring = h.reshape(rings, sectors).mean(axis=1)
        hist = np.zeros(num_classes)
        if lab is not None:
            hist = np.bincount(lab[lab >= 0], minlength=num_classes)[:num_classes]
        rows.append(np.concatenate([unit(ring), unit(hist.astype(float))]) / np.sqrt(2))
    return np.array(rows)


PLACE_GATES = ("all", "without_landmarks", "none")


def candidate_pairs(
    semantic: np.ndarray,
    sim: np.ndarray,
    has_a: np.ndarray,
    has_b: np.ndarray,
    *,
    gate: str = "all",
    per_keyframe: int = 2,
    min_similarity: float = 0.9,
    limit: int | None = None,
) -> np.ndarray:
    """(M, 2) keyframe pairs (i of agent a, j of agent b) to register: the semantic pairs in
    their order, then the place pairs the ``gate`` lets through, most similar first, without
    repeats, at most ``limit``.

    ``semantic``: the landmark matcher's (S, 2) pairs, best first; ``sim``: (Ka, Kb) place
    descriptor similarities; ``has_a`` / ``has_b``: whether each keyframe holds a landmark.
    A place pair is each keyframe i's ``per_keyframe`` most similar partners j with similarity
    >= ``min_similarity``; ``gate`` (one of :data:`PLACE_GATES`) keeps all of them, only those
    with ``not has_a[i] or not has_b[j]``, or none."""
    if gate not in PLACE_GATES:
        raise ValueError(f"place gate {gate!r} is not one of {PLACE_GATES}")
    semantic = np.asarray(semantic, int).reshape(-1, 2)
    place = np.zeros((0, 2), int)
    k = min(per_keyframe, sim.shape[1]) if gate != "none" else 0
    if k > 0 and sim.shape[0] > 0:
        top = np.argsort(-sim, axis=1, kind="stable")[:, :k]
        place = np.column_stack([np.repeat(np.arange(sim.shape[0]), k), top.ravel()])
        place = place[sim[place[:, 0], place[:, 1]] >= min_similarity]
        if gate == "without_landmarks":
            has_a, has_b = np.asarray(has_a, bool), np.asarray(has_b, bool)
            place = place[~has_a[place[:, 0]] | ~has_b[place[:, 1]]]
        place = place[np.argsort(-sim[place[:, 0], place[:, 1]], kind="stable")]
    allp = np.concatenate([semantic, place]).astype(int)
    _, first = np.unique(allp, axis=0, return_index=True)
    return allp[np.sort(first)][:limit]


def unit(v: np.ndarray) -> np.ndarray:
    """``v`` scaled to unit length; a zero vector stays zero."""
    n = np.linalg.norm(v)
    return v / n if n > 0 else v
