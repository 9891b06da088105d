"""Class model of eqs. (9) and (19) of paper 004 on maps with known labels (issue 24 item 6).

Two agents map one wall of voxels (10 m ahead, ``n_side`` x ``n_side`` voxels of 0.2 m, 19
classes, every voxel a random true class) with :class:`mapweave.mapping.SemanticVoxelMap`:
one scan for occupancy, then 1-5 labelled views per voxel (1 + Poisson(1)) from a noisy
classifier whose top class is the truth with probability 0.7 (else a random other class), its
peak uniform in [0.3, 0.9] and the rest spread at random over the other classes. Each map goes
through a map message (top-3 classes, 1/255 steps) and :class:`EMVoxelFusion` fuses them on
the exact transform (no alignment step), so only the class model differs between variants:

* ``mixed``: categorical local maps, binary eq. (19) (mapweave before issue 24);
* ``categorical``: categorical eq. (9) and the normalised product in fusion;
* ``binary``: eq. (9) and eq. (19) as printed, per-class odds.

Scores against the truth: voxel label accuracy and the mean negative log-probability of the
true class (log loss), of the local maps (mean of both agents) and of the fused map; corrected
/ broken count, over both agents, the voxels whose local label was wrong / right and whose
fused label is right / wrong.
"""

from __future__ import annotations

import numpy as np

C = 19
VOXEL = 0.2
VARIANTS = {
    "mixed": ("categorical", "binary"),
    "categorical": ("categorical", "categorical"),
    "binary": ("binary", "binary"),
}


def _wall(n_side: int) -> np.ndarray:
    y, z = np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij")
    ijk = np.column_stack([np.full(y.size, 50), y.ravel() - n_side // 2, z.ravel() - n_side // 2])
    return (ijk + 0.5) * VOXEL


def _likelihoods(truth: np.ndarray, rng, accuracy: float = 0.7) -> np.ndarray:
    n = len(truth)
    top = np.where(rng.random(n) > accuracy, (truth + rng.integers(1, C, n)) % C, truth)
    peak = rng.uniform(0.3, 0.9, n).astype(np.float32)
    rest = rng.dirichlet(np.ones(C - 1), n).astype(np.float32) * (1 - peak)[:, None]
    cols = (top[:, None] + 1 + np.arange(C - 1)) % C  # the other classes of each row
    z = np.empty((n, C), np.float32)
    z[np.arange(n)[:, None], cols] = rest
    z[np.arange(n), top] = peak
    return z


def _agent_map(centers, truth, model: str, rng):
    from mapweave.fusion.em_fusion import VoxelMapArrays
    from mapweave.fusion.messages import MapMessage, decode_message, encode_message
    from mapweave.mapping import SemanticVoxelMap

    m = SemanticVoxelMap(VOXEL, C, semantic_model=model)
    m.integrate(centers, np.eye(4))  # occupancy only
    views = 1 + rng.poisson(1.0, len(centers)).clip(0, 4)
    for r in range(int(views.max())):
        mask = views > r
        m.label(centers, np.eye(4), _likelihoods(truth[mask], rng), mask)
    _, q = m.lookup(centers)
    msg = MapMessage("agent", 0, VOXEL, VoxelMapArrays(q.centers, q.occupancy, q.probabilities))
    return decode_message(encode_message(msg)).voxels


def _probs_at(m, centers) -> np.ndarray:
    from mapweave.fusion.lattice import cell_index, encode

    k = encode(cell_index(m.centers, VOXEL))
    order = np.argsort(k)
    return m.class_probs[order[np.searchsorted(k[order], encode(cell_index(centers, VOXEL)))]]


def scores(variant: str, n_side: int = 100, seed: int = 0) -> dict[str, float]:
    """Accuracy and log loss, local (mean of both agents) and fused, corrected and broken."""
    from mapweave.fusion.em_fusion import EMVoxelFusion

    local_model, fusion_model = VARIANTS[variant]
    rng = np.random.default_rng(seed)
    centers = _wall(n_side)
    truth = rng.integers(0, C, len(centers))
    maps = [_agent_map(centers, truth, local_model, rng) for _ in range(2)]
    fusion = EMVoxelFusion(voxel=VOXEL, align=False, class_model=fusion_model)
    fused, _ = fusion.fuse(maps[0], maps[1], np.eye(4))
    rows = np.arange(len(truth))
    q = [_probs_at(m, centers) for m in (*maps, fused)]
    right = [p.argmax(axis=1) == truth for p in q]
    loss = [float(-np.log(np.clip(p[rows, truth], 1e-6, 1)).mean()) for p in q]
    return {
        "local_accuracy": float((right[0].mean() + right[1].mean()) / 2),
        "fused_accuracy": float(right[2].mean()),
        "local_log_loss": (loss[0] + loss[1]) / 2,
        "fused_log_loss": loss[2],
        "corrected": int(sum(np.sum(~r & right[2]) for r in right[:2])),
        "broken": int(sum(np.sum(r & ~right[2]) for r in right[:2])),
    }
