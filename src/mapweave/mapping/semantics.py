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

Fusion (``mapweave.fusion.em_fusion``, eq. 19) combines the local maps in the same model
(``fusion.class_fusion: model``), so two agents' maps fuse into what one agent making both
sets of observations would hold (exactly for ``categorical``; approximately for ``binary``,
whose maps carry renormalised distributions). ``categorical`` is the default: it is the Bayes
update of one class per voxel, where the printed per-class form treats the C classes as
independent binary variables that the readout then renormalises, and it fused more accurately
and with a lower true-class log loss on maps with known labels; on the demo the two differ on
one or two voxels (docs/fusion.md, "Class model of eqs. (9) and (19)").

Rows are stored as int16 fixed point (``SEM_SCALE`` steps per nat: 2 bytes per class, a
rounding error below 5e-4 nats per update).

Several points of one scan in one voxel are one observation: their likelihoods are averaged
(``point_fusion="mean"``, the default, since points of one scan that share a voxel mostly
share image pixels and are not independent), or multiplied (``"product"``: each point an
independent observation, as a literal per-point reading of eq. (9)).

Viewpoint diversity (``view_angle`` > 0; ours, not the paper's): eq. (9) multiplies the
likelihoods as if the observations of a voxel were independent given its class. Views from
nearly the same viewpoint are not: consecutive scans see the voxel in nearly the same pixels,
so a segmenter's mistake there repeats and a run of scans saturates the row with it, after
which nothing (not another agent's fused map either) can turn it. Each voxel therefore keeps
the viewpoint (sensor origin) of its last class update, and a new update's log-likelihood is
weighted by ``w = min(1, angle / view_angle)``, the angle at the voxel centre between the two
viewpoints (the first update gets ``w = 1``): the tempered likelihood ``z^w``, so the evidence
an agent collects grows with the angle it swept around the voxel rather than with its frame
rate, and an agent hovering in place adds nothing after its first view. Approximation: only the
last viewpoint is kept (12 bytes a labelled voxel, transient: not saved with the map, so a
loaded map starts afresh), not the whole set of views.
"""

from __future__ import annotations

import numba
import numpy as np

SEM_SCALE = 1024.0
CATEGORICAL, BINARY = 0, 1
MODELS = {"categorical": CATEGORICAL, "binary": BINARY}


def scan_update(
    sem_idx: np.ndarray,
    sem: np.ndarray,
    n_sem: np.ndarray,
    hit: np.ndarray,
    mask: np.ndarray,
    probs: np.ndarray,
    hit_voxel: np.ndarray,
    slots: np.ndarray,
    keys: np.ndarray,
    *,
    model: int,
    point_fusion: str,
    eps: float,
    floor: float,
    views: np.ndarray | None = None,
    origin: np.ndarray | None = None,
    centers: np.ndarray | None = None,
    view_angle: float = 0.0,
) -> None:
    """The eq. (9) update of one scan's hit voxels.

    ``hit`` and ``mask`` (N,) mark the scan's points that are hits and that carry class
    probabilities, ``probs`` holds the rows of the masked points (in point order),
    ``hit_voxel`` (H,) the index of each hit's voxel among the distinct hit voxels, whose
    ``slots`` and ``keys`` (U,) are given. Voxels get their rows in ascending key order;
    ``sem`` must have room for ``U`` new rows beyond ``n_sem[0]``.

    Viewpoint weighting (``view_angle`` > 0, radians; see the module docstring): ``views``
    (rows of ``sem``, 3) float32 holds each row's last viewpoint (NaN: none yet), ``origin``
    (3,) the scan's sensor position and ``centers`` (U, 3) the distinct hit voxels' centres,
    all in the map frame.
    """
    starts, rows, vox = _group_rows(hit, mask, hit_voxel, len(slots))
    deltas = _group_deltas(
        rows,
        starts,
        np.ascontiguousarray(probs, dtype=np.float32),
        model,
        point_fusion == "mean",
        eps,
    )
    order = np.argsort(keys[vox])  # distinct keys: any sort gives this order (numpy's: fast)
    if view_angle > 0:
        _apply_deltas_viewed(
            sem_idx, sem, n_sem, slots[vox], deltas, order, model, floor,
            views, np.asarray(origin, np.float64), centers[vox], float(view_angle),
        )  # fmt: skip
        return
    _apply_deltas(sem_idx, sem, n_sem, slots[vox], deltas, order, model, floor)


@numba.njit(cache=True)
def _group_rows(hit, mask, hit_voxel, n_voxels):
    """Class rows grouped by hit voxel, each group in point order: ``starts`` (G + 1,),
    ``rows`` (Q,) and the voxel index (G,) of each group (voxels with a labelled hit)."""
    count = np.zeros(n_voxels, dtype=np.int64)
    h = 0
    for i in range(len(hit)):
        if hit[i]:
            if mask[i]:
                count[hit_voxel[h]] += 1
            h += 1
    group = np.full(n_voxels, -1, dtype=np.int64)
    vox = np.empty(n_voxels, dtype=np.int64)
    starts = np.empty(n_voxels + 1, dtype=np.int64)
    g, q = 0, 0
    for v in range(n_voxels):
        if count[v]:
            group[v], vox[g], starts[g] = g, v, q
            q += count[v]
            g += 1
    starts[g] = q
    fill = starts[:g].copy()
    rows = np.empty(q, dtype=np.int64)
    h, r = 0, 0
    for i in range(len(hit)):
        if hit[i]:
            if mask[i]:
                gi = group[hit_voxel[h]]
                rows[fill[gi]] = r
                fill[gi] += 1
            h += 1
        if mask[i]:
            r += 1
    return starts[: g + 1], rows, vox[:g]


@numba.njit(cache=True, inline="always")
def _clamp(p, lo, hi):
    """``min(max(p, lo), hi)`` as two selects (vectorises better; NaN stays NaN likewise)."""
    x = np.float64(p)
    x = lo if x < lo else x
    return hi if x > hi else x


@numba.njit(cache=True)
def _group_mean(g, rows, starts, probs, eps, acc, out):
    """Mean likelihoods of group ``g`` into ``out[g]``: each clamped to [eps, 1 - eps], summed
    over the group's points in order (in ``acc``, a branch-free inner loop: vectorised),
    divided by their number."""
    C = probs.shape[1]
    a, b = starts[g], starts[g + 1]
    hi = 1.0 - eps
    r = rows[a]
    for c in range(C):
        acc[c] = _clamp(probs[r, c], eps, hi)
    for i in range(a + 1, b):
        r = rows[i]
        for c in range(C):
            acc[c] += _clamp(probs[r, c], eps, hi)
    for c in range(C):
        out[g, c] = acc[c] / (b - a)


@numba.njit(cache=True)
def _group_sum(g, rows, starts, terms, out):
    """Sum of the per-point terms (rows of ``terms``) of group ``g`` into ``out[g]``, in order."""
    C = terms.shape[1]
    for i in range(starts[g], starts[g + 1]):
        for c in range(C):
            out[g, c] += terms[rows[i], c]


@numba.njit(cache=True, parallel=True)
def _group_reduce(rows, starts, values, mean, eps):
    """Per group ``rows[starts[g]:starts[g + 1]]`` (G, C): the mean clamped likelihood
    (``mean``) or the sum of the per-point log terms ``values``."""
    U = len(starts) - 1
    out = np.zeros((U, values.shape[1]))
    for blk in numba.prange((U + 255) // 256):  # independent groups: threaded, same result
        acc = np.empty(values.shape[1])
        for g in range(blk * 256, min(U, blk * 256 + 256)):
            if mean:
                _group_mean(g, rows, starts, values, eps, acc, out)
            else:
                _group_sum(g, rows, starts, values, out)
    return out


def _log_terms(z: np.ndarray, model: int, prior: float) -> np.ndarray:
    """The log-space increment of likelihoods ``z``: ``log z`` (categorical) or
    ``logit z - logit(1 / C)`` (binary); numpy's vectorised log."""
    if model == CATEGORICAL:
        return np.log(z)
    return np.log(z) - np.log(1.0 - z) - prior


def _group_deltas(rows, starts, probs, model, mean, eps):
    """Log-space increments (G, C) of the groups ``rows[starts[g]:starts[g + 1]]``:
    likelihoods clamped to [eps, 1 - eps], averaged over the group's points (``mean``) or
    multiplied, in log space (``model`` 0) or log-odds minus the prior's (1)."""
    C = probs.shape[1]
    prior = np.log(1.0 / C) - np.log(1.0 - 1.0 / C)
    if mean:
        return _log_terms(_group_reduce(rows, starts, probs, True, eps), model, prior)
    p = np.clip(probs.astype(np.float64), eps, 1.0 - eps)
    return _group_reduce(rows, starts, _log_terms(p, model, prior), False, eps)


@numba.njit(cache=True)
def _apply_deltas(sem_idx, sem, n_sem, slots, deltas, order, model, floor):
    """Add ``deltas[g]`` to the row of the voxel at ``slots[g]``, ``g`` in ``order``
    (allocating rows in that order), normalise and clamp."""
    C = sem.shape[1]
    init = 0.0
    if model == 1:
        init = np.log(1.0 / C) - np.log(1.0 - 1.0 / C)
    row = np.empty(C)
    for g in order:
        s = slots[g]
        r = sem_idx[s]
        if r < 0:
            r = n_sem[0]
            n_sem[0] = r + 1
            sem_idx[s] = r
            for c in range(C):
                sem[r, c] = np.int16(np.round(init * 1024.0))
        hi = -np.inf
        for c in range(C):
            row[c] = sem[r, c] / 1024.0 + deltas[g, c]
            hi = max(hi, row[c])
        shift = hi if model == 0 else 0.0
        lo = -floor
        up = 0.0 if model == 0 else floor
        for c in range(C):
            v = min(max(row[c] - shift, lo), up)
            sem[r, c] = np.int16(np.round(v * 1024.0))


@numba.njit(cache=True)
def _view_weight(views, r, origin, c, view_angle):
    """``min(1, angle / view_angle)`` between row ``r``'s last viewpoint and ``origin`` seen
    from the voxel centre ``c`` (1 for a row without one), and the row's viewpoint updated."""
    w = 1.0
    if not np.isnan(views[r, 0]):
        a0, a1, a2 = origin[0] - c[0], origin[1] - c[1], origin[2] - c[2]
        b0, b1, b2 = views[r, 0] - c[0], views[r, 1] - c[1], views[r, 2] - c[2]
        na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        nb = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        if na > 0 and nb > 0:
            cos = min(1.0, max(-1.0, (a0 * b0 + a1 * b1 + a2 * b2) / (na * nb)))
            w = min(1.0, np.arccos(cos) / view_angle)
    views[r, 0], views[r, 1], views[r, 2] = origin[0], origin[1], origin[2]
    return w


@numba.njit(cache=True)
def _apply_deltas_viewed(
    sem_idx, sem, n_sem, slots, deltas, order, model, floor, views, origin, centers, view_angle
):
    """:func:`_apply_deltas` with each voxel's increment weighted by :func:`_view_weight`."""
    w = np.empty(len(slots))
    for g in order:  # rows allocated in the same order as _apply_deltas does
        r = sem_idx[slots[g]]
        w[g] = 1.0 if r < 0 else _view_weight(views, r, origin, centers[g], view_angle)
    scaled = deltas * w[:, None]
    start = n_sem[0]
    _apply_deltas(sem_idx, sem, n_sem, slots, scaled, order, model, floor)
    for r in range(start, n_sem[0]):  # the new rows: their first viewpoint
        views[r, 0], views[r, 1], views[r, 2] = origin[0], origin[1], origin[2]


def readout(rows: np.ndarray, model: int) -> np.ndarray:
    """Class probabilities (M, C) float32 of stored int16 rows (M, C)."""
    v = rows.astype(np.float64) / SEM_SCALE
    if model == CATEGORICAL:
        e = np.exp(v - v.max(axis=1, keepdims=True))
    else:
        e = 1.0 / (1.0 + np.exp(-v))
    return (e / e.sum(axis=1, keepdims=True)).astype(np.float32)
