"""Robust rigid estimation from putative correspondences: RANSAC and pairwise consistency.

``ransac_rigid`` draws minimal 3-point samples (with probability proportional to the
correspondence weights), rejects samples whose pairwise distances disagree between the two
sides (a rigid motion preserves them), scores all hypotheses at once with a batched Kabsch
solve, and refits the best one by weighted Umeyama on its inliers. ``consistent_subset`` is the
TEASER-style pruning: it keeps the correspondences whose pairwise distances agree with many
others (a greedy approximation of the maximum consistent clique). ``batch_kabsch`` solves many
small rigid fits at once.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist

from mapweave.geometry import transform_points, umeyama


def ransac_rigid(
    src: np.ndarray,
    tgt: np.ndarray,
    weights: np.ndarray,
    threshold: float,
    iterations: int,
    rng: np.random.Generator,
    batch: int = 256,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Best ``T_tgt_src`` by weighted inlier score and its inlier mask (None when < 3 pairs)."""
    n = len(src)
    if n < 3:
        return None, np.zeros(n, dtype=bool)
    p = weights / weights.sum()
    best_T, best_score = None, -1.0
    done = 0
    while done < iterations:
        k = min(batch, iterations - done)
        done += k
        idx = _draw_samples(n, k, p, rng)
        P, Q = src[idx], tgt[idx]
        keep = _rigid_consistent(P, Q, threshold)
        if not keep.any():
            continue
        Ts = batch_kabsch(P[keep], Q[keep])
        res = np.einsum("kij,nj->kni", Ts[:, :3, :3], src) + Ts[:, None, :3, 3] - tgt[None]
        inl = np.einsum("kni,kni->kn", res, res) < threshold**2
        scores = inl.astype(np.float64) @ weights
        j = int(np.argmax(scores))
        if scores[j] > best_score:
            best_score, best_T = float(scores[j]), Ts[j]
    if best_T is None:
        return None, np.zeros(n, dtype=bool)
    return refit(src, tgt, weights, best_T, threshold)


def refit(
    src: np.ndarray,
    tgt: np.ndarray,
    weights: np.ndarray,
    T: np.ndarray,
    threshold: float,
    rounds: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted Umeyama on the inliers of ``T``, repeated a few times; returns (T, inliers)."""
    inliers = _inliers(src, tgt, T, threshold)
    for _ in range(rounds):
        if inliers.sum() < 3:
            break
        T_new, _ = umeyama(src[inliers], tgt[inliers], weights[inliers])
        new_inliers = _inliers(src, tgt, T_new, threshold)
        if new_inliers.sum() < inliers.sum():
            break
        T, inliers = T_new, new_inliers
    return T, inliers


def consistent_subset(
    src: np.ndarray, tgt: np.ndarray, epsilon: float, min_keep: int = 3, max_pairs: int = 3000
) -> np.ndarray:
    """Indices of correspondences whose pairwise distances agree (TEASER-like max-clique proxy).

    Builds the consistency graph (|d_src(i,j) - d_tgt(i,j)| < epsilon), then greedily grows a
    clique from the highest-degree node, visiting candidates by decreasing degree. Approximate:
    greedy, not the exact maximum clique. Inputs above ``max_pairs`` are truncated by the caller.
    """
    n = min(len(src), max_pairs)
    if n < min_keep:
        return np.arange(n)
    adj = np.abs(cdist(src[:n], src[:n]) - cdist(tgt[:n], tgt[:n])) < epsilon
    np.fill_diagonal(adj, False)
    degree = adj.sum(axis=1)
    order = np.argsort(-degree)
    clique = np.zeros(n, dtype=bool)
    clique[order[0]] = True
    candidates = adj[order[0]].copy()
    for i in order[1:]:
        if degree[i] < clique.sum():
            break
        if candidates[i]:
            clique[i] = True
            candidates &= adj[i]
    picked = np.flatnonzero(clique)
    return picked if len(picked) >= min_keep else order[: max(min_keep, 1)]


def _inliers(src, tgt, T, threshold) -> np.ndarray:
    return np.linalg.norm(transform_points(T, src) - tgt, axis=1) < threshold


def _draw_samples(n: int, k: int, p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(k, 3) index triples without repeats inside a triple."""
    idx = rng.choice(n, size=(k, 3), p=p)
    for attempt in range(20):
        bad = (idx[:, 0] == idx[:, 1]) | (idx[:, 0] == idx[:, 2]) | (idx[:, 1] == idx[:, 2])
        if not bad.any():
            return idx
        if attempt < 10:
            idx[bad] = rng.choice(n, size=(int(bad.sum()), 3), p=p)
        else:  # the weights concentrate on fewer than 3 pairs: fall back to uniform triples
            idx[bad] = np.stack([rng.choice(n, 3, replace=False) for _ in range(int(bad.sum()))])
    return idx


def _rigid_consistent(P: np.ndarray, Q: np.ndarray, threshold: float) -> np.ndarray:
    """Samples whose three pairwise distances agree and whose triangle is not degenerate."""
    pairs = ((0, 1), (0, 2), (1, 2))
    dp = np.stack([np.linalg.norm(P[:, a] - P[:, b], axis=1) for a, b in pairs], axis=1)
    dq = np.stack([np.linalg.norm(Q[:, a] - Q[:, b], axis=1) for a, b in pairs], axis=1)
    area = np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
    return np.all(np.abs(dp - dq) < 2 * threshold, axis=1) & (area > threshold**2)


def batch_kabsch(P: np.ndarray, Q: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Rigid transforms (K, 4, 4) with ``Q[k] ~ R P[k] + t`` for K sample sets (K, m, 3).

    The vectorised (optionally weighted) Kabsch/Umeyama solution, used to score many RANSAC
    hypotheses at once; :func:`mapweave.geometry.umeyama` is the single-set version.
    """
    K, m, _ = P.shape
    w = np.ones((K, m)) if w is None else w
    w = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    mp = np.einsum("km,kmi->ki", w, P)
    mq = np.einsum("km,kmi->ki", w, Q)
    H = np.einsum("km,kmi,kmj->kij", w, Q - mq[:, None], P - mp[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U @ Vt))
    S = np.tile(np.eye(3), (K, 1, 1))
    S[:, 2, 2] = d
    R = U @ S @ Vt
    T = np.tile(np.eye(4), (K, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = mq - np.einsum("kij,kj->ki", R, mp)
    return T
