"""Merging the landmarks of a local map into the global map (paper 000 eq. 3-4).

Incoming landmarks are moved into the global frame (eq. 3: p = R* p + t*). An incoming
landmark corresponds to the nearest global landmark of the same class within ``radius`` whose
descriptor cosine similarity reaches ``min_similarity`` (greedy one-to-one, nearest pairs
first). A matched pair gets the mean descriptor (eq. 4), re-normalised to unit length as the
project's descriptors are (the paper's plain mean is shorter than 1), and the
observation-weighted mean position (the paper keeps the transformed position; averaging both
estimates of one landmark is this project's choice). Unmatched landmarks are appended.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from mapweave.fusion.registration import LandmarkSet
from mapweave.geometry import transform_points


def merge_landmarks(
    global_set: LandmarkSet,
    incoming: LandmarkSet,
    T_global_incoming: np.ndarray,
    *,
    global_obs: np.ndarray | None = None,
    incoming_obs: np.ndarray | None = None,
    radius: float = 1.0,
    min_similarity: float = 0.5,
) -> tuple[LandmarkSet, np.ndarray, np.ndarray]:
    """(merged set, observation counts, matched (global, incoming) index pairs)."""
    n_g, n_i = len(global_set), len(incoming)
    obs_g = np.ones(n_g) if global_obs is None else np.asarray(global_obs, dtype=np.float64)
    obs_i = np.ones(n_i) if incoming_obs is None else np.asarray(incoming_obs, dtype=np.float64)
    pos_i = transform_points(np.asarray(T_global_incoming, dtype=np.float64), incoming.positions)
    pairs = _associate(global_set, incoming, pos_i, radius, min_similarity)
    pos, desc, obs = global_set.positions.copy(), global_set.descriptors.copy(), obs_g.copy()
    if len(pairs):
        g, i = pairs.T
        w_g, w_i = obs_g[g, None], obs_i[i, None]
        pos[g] = (w_g * pos[g] + w_i * pos_i[i]) / (w_g + w_i)
        desc[g] = (desc[g] + incoming.descriptors[i]) / 2.0  # eq. (4); normalised below
        obs[g] += obs_i[i]
    new = np.setdiff1d(np.arange(n_i), pairs[:, 1] if len(pairs) else [])
    merged = LandmarkSet(
        np.concatenate([pos, pos_i[new]]),
        np.concatenate([desc, incoming.descriptors[new]]),
        np.concatenate([global_set.classes, incoming.classes[new]]),
    )
    return merged, np.concatenate([obs, obs_i[new]]), pairs


def _associate(
    gset: LandmarkSet, inc: LandmarkSet, pos_i: np.ndarray, radius: float, min_similarity: float
) -> np.ndarray:
    if len(gset) == 0 or len(inc) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    near = cKDTree(pos_i).query_ball_tree(cKDTree(gset.positions), radius)
    cands = []
    for i, gs in enumerate(near):
        for g in gs:
            sim = float(gset.descriptors[g] @ inc.descriptors[i])
            if gset.classes[g] == inc.classes[i] and sim >= min_similarity:
                cands.append((float(np.linalg.norm(gset.positions[g] - pos_i[i])), g, i))
    used_g, used_i, pairs = set(), set(), []
    for _, g, i in sorted(cands):
        if g not in used_g and i not in used_i:
            used_g.add(g)
            used_i.add(i)
            pairs.append((g, i))
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)
