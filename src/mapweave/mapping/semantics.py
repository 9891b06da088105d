"""Per-voxel class probabilities: the recursive Bayes update of paper 004, eq. (9), in log space.

Two models, both additive in log space (so a voxel stores one row of C numbers):

``categorical`` (default): the class of a voxel is one categorical variable; an observation
with class likelihoods z gives ``p_t(k) ∝ p_{t-1}(k) z(k)`` (uniform prior 1/C). The row holds
``log p(k)`` up to a constant, shifted so that its maximum is 0 after every update, and clamped
below at ``floor`` (a class can never become impossible, which keeps the map able to change
its mind, like the occupancy clamping of eq. (8)).

``binary``: eq. (9) as printed: each class is its own binary variable updated in odds form,
``l_t(k) = l_{t-1}(k) + logit z(k) - logit(1/C)``, clamped to [-floor, floor]; readout
normalises ``sigmoid(l(k))`` over the classes.

Rows are stored as int16 fixed point (``SEM_SCALE`` steps per nat: 2 bytes per class, a
rounding error below 5e-4 nats per update).

Several points of one scan in one voxel are one observation: their likelihoods are averaged
(``point_fusion="mean"``, the default, since points of one scan that share a voxel mostly
share image pixels and are not independent), or multiplied (``"product"``: each point an
independent observation, as a literal per-point reading of eq. (9)).
"""

from __future__ import annotations

import numba
import numpy as np

from mapweave.mapping.hashgrid import find

SEM_SCALE = 1024.0
CATEGORICAL, BINARY = 0, 1
MODELS = {"categorical": CATEGORICAL, "binary": BINARY}


def scan_deltas(
    keys: np.ndarray, probs: np.ndarray, *, model: int, point_fusion: str, eps: float
) -> tuple[np.ndarray, np.ndarray]:
    """Distinct voxel keys (U,) of labelled points and their log-space increments (U, C)."""
    order = np.argsort(keys, kind="stable")
    k = keys[order]
    starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    deltas = _group_deltas(
        order,
        starts,
        np.ascontiguousarray(probs, dtype=np.float32),
        model,
        point_fusion == "mean",
        eps,
    )
    return k[starts], deltas


@numba.njit(cache=True)
def _group_delta(g, order, starts, probs, model, mean, eps, prior, acc, out):
    N, C = probs.shape
    a = starts[g]
    b = starts[g + 1] if g + 1 < len(starts) else N
    acc[:] = 0.0
    for i in range(a, b):
        for c in range(C):
            p = min(max(np.float64(probs[order[i], c]), eps), 1.0 - eps)
            if mean:
                acc[c] += p
            elif model == 0:
                out[g, c] += np.log(p)
            else:
                out[g, c] += np.log(p) - np.log(1.0 - p) - prior
    if mean:
        for c in range(C):
            z = acc[c] / (b - a)
            out[g, c] = np.log(z) if model == 0 else np.log(z) - np.log(1.0 - z) - prior


@numba.njit(cache=True, parallel=True)
def _group_deltas(order, starts, probs, model, mean, eps):
    N, C = probs.shape
    U = len(starts)
    out = np.zeros((U, C))
    prior = np.log(1.0 / C) - np.log(1.0 - 1.0 / C)
    for blk in numba.prange((U + 255) // 256):  # independent groups: threaded, same result
        acc = np.empty(C)
        for g in range(blk * 256, min(U, blk * 256 + 256)):
            _group_delta(g, order, starts, probs, model, mean, eps, prior, acc, out)
    return out


@numba.njit(cache=True)
def apply_deltas(tkey, tslot, sem_idx, sem, n_sem, vkeys, deltas, model, floor):
    """Add ``deltas`` to the rows of voxels ``vkeys`` (allocating rows), normalise and clamp.

    ``sem`` must have room for ``len(vkeys)`` new rows beyond ``n_sem[0]``.
    """
    C = sem.shape[1]
    init = 0.0
    if model == 1:
        init = np.log(1.0 / C) - np.log(1.0 - 1.0 / C)
    row = np.empty(C)
    for i in range(len(vkeys)):
        h = find(tkey, vkeys[i])
        if tkey[h] < 0:
            continue
        s = tslot[h]
        r = sem_idx[s]
        if r < 0:
            r = n_sem[0]
            n_sem[0] = r + 1
            sem_idx[s] = r
            for c in range(C):
                sem[r, c] = np.int16(np.round(init * 1024.0))
        hi = -np.inf
        for c in range(C):
            row[c] = sem[r, c] / 1024.0 + deltas[i, c]
            hi = max(hi, row[c])
        shift = hi if model == 0 else 0.0
        lo = -floor
        up = 0.0 if model == 0 else floor
        for c in range(C):
            v = min(max(row[c] - shift, lo), up)
            sem[r, c] = np.int16(np.round(v * 1024.0))


def readout(rows: np.ndarray, model: int) -> np.ndarray:
    """Class probabilities (M, C) float32 of stored int16 rows (M, C)."""
    v = rows.astype(np.float64) / SEM_SCALE
    if model == CATEGORICAL:
        e = np.exp(v - v.max(axis=1, keepdims=True))
    else:
        e = 1.0 / (1.0 + np.exp(-v))
    return (e / e.sum(axis=1, keepdims=True)).astype(np.float32)
