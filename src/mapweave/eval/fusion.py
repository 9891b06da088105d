"""Fusion statistics: voxel label accuracy before/after, corrected and strengthened labels.

Paper 004 (Tables I-II) shows fused voxels whose wrong local label is corrected (robot 1 says
Road, robot 2 Car, the global map Car) and whose right label gains probability (Road 0.695 and
0.773 locally, 0.784 globally). These functions measure both over whole maps. They work on plain
per-voxel arrays that the caller has put into correspondence (``match_voxels`` does it from
integer voxel keys), so they do not depend on the fusion stage's classes.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError


def match_voxels(keys_a: np.ndarray, keys_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of the voxels present in both (K, 3) integer key arrays."""
    a = np.ascontiguousarray(np.asarray(keys_a, dtype=np.int64).reshape(-1, 3))
    b = np.ascontiguousarray(np.asarray(keys_b, dtype=np.int64).reshape(-1, 3))
    view = np.dtype((np.void, 24))
    _, ia, ib = np.intersect1d(a.view(view).ravel(), b.view(view).ravel(), return_indices=True)
    return ia, ib


def label_accuracy(labels: np.ndarray, gt: np.ndarray, ignore: Iterable[int] = ()) -> float:
    """Fraction of voxels whose label equals the ground truth (voxels with ignored gt left out)."""
    lab, g = np.asarray(labels).reshape(-1), np.asarray(gt).reshape(-1)
    if lab.shape != g.shape:
        raise InputError(f"{lab.size} labels but {g.size} ground-truth labels", field="labels")
    valid = ~np.isin(g, list(ignore))
    return float(np.mean(lab[valid] == g[valid])) if valid.any() else float("nan")


@dataclass(frozen=True)
class FusionStats:
    """How fusion changed the labels of voxels seen before and after it."""

    voxels: int
    accuracy_before: float
    accuracy_after: float
    corrected: int  # wrong before, right after (paper 004 Table I)
    broken: int  # right before, wrong after
    strengthened: int  # right before and after, probability up by more than the tolerance
    weakened: int  # right before and after, probability down by more than the tolerance
    mean_gain_true: float  # mean probability change of voxels right before and after

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def fusion_stats(
    labels_before: np.ndarray,
    prob_before: np.ndarray,
    labels_after: np.ndarray,
    prob_after: np.ndarray,
    gt: np.ndarray,
    ignore: Iterable[int] = (),
    tolerance: float = 0.0,
) -> FusionStats:
    """Compare a local map's voxels (before) with the same voxels of the fused map (after).

    ``prob_*`` is the probability of the voxel's winning label. A voxel right before and after
    whose probability moved by at most ``tolerance`` is neither strengthened nor weakened (pass
    the quantisation step of the maps' transport, e.g.
    :data:`mapweave.fusion.messages.PROB_STEP`, so that rounding is not counted as an effect).
    """
    if not tolerance >= 0:
        raise InputError(f"tolerance must be >= 0, got {tolerance}", field="tolerance")
    arrays = [
        np.asarray(a).reshape(-1)
        for a in (labels_before, prob_before, labels_after, prob_after, gt)
    ]
    if len({a.size for a in arrays}) != 1:
        raise InputError(
            f"all per-voxel arrays must have one length, got {[a.size for a in arrays]}",
            field="voxels",
        )
    lb, pb, la, pa, g = arrays
    valid = ~np.isin(g, list(ignore))
    lb, pb, la, pa, g = (a[valid] for a in (lb, pb, la, pa, g))
    right_b, right_a = lb == g, la == g
    both = right_b & right_a
    gain = pa[both].astype(np.float64) - pb[both]
    return FusionStats(
        voxels=int(valid.sum()),
        accuracy_before=float(right_b.mean()) if len(g) else float("nan"),
        accuracy_after=float(right_a.mean()) if len(g) else float("nan"),
        corrected=int(np.count_nonzero(~right_b & right_a)),
        broken=int(np.count_nonzero(right_b & ~right_a)),
        strengthened=int(np.count_nonzero(gain > tolerance)),
        weakened=int(np.count_nonzero(gain < -tolerance)),
        mean_gain_true=float(gain.mean()) if gain.size else float("nan"),
    )


def example_rows(
    local: list[tuple[np.ndarray, np.ndarray]],
    fused: tuple[np.ndarray, np.ndarray],
    gt: np.ndarray,
    kind: str = "corrected",
    k: int = 3,
) -> list[dict]:
    """Rows shaped like paper 004's Tables I-II for ``k`` voxels (sorted by fused probability).

    ``local`` holds one (labels, probs) pair per robot and ``fused`` the global map's, all over
    the same corresponding voxels. ``kind="corrected"``: some robot is wrong, the fused label is
    right (Table I); ``"strengthened"``: all right and the fused probability above every local one
    (Table II).
    """
    g = np.asarray(gt).reshape(-1)
    fl, fp = (np.asarray(a).reshape(-1) for a in fused)
    loc = [(np.asarray(lab).reshape(-1), np.asarray(p).reshape(-1)) for lab, p in local]
    right = np.stack([lab == g for lab, _ in loc])
    if kind == "corrected":
        sel = (fl == g) & ~right.all(axis=0)
    elif kind == "strengthened":
        top = np.max(np.stack([p for _, p in loc]), axis=0)
        sel = (fl == g) & right.all(axis=0) & (fp > top)
    else:
        raise InputError(f"kind must be 'corrected' or 'strengthened', got {kind!r}")
    idx = np.nonzero(sel)[0]
    idx = idx[np.argsort(fp[idx], kind="stable")][:k]
    rows = []
    for n, v in enumerate(idx, start=1):
        row = {"no": n, "voxel": int(v), "truth": int(g[v])}
        for r, (lab, p) in enumerate(loc, start=1):
            row[f"robot{r}"] = (int(lab[v]), float(p[v]))
        row["global"] = (int(fl[v]), float(fp[v]))
        rows.append(row)
    return rows


def exchange_summary(
    sent_bytes: Mapping[str, int], raw_bytes: Mapping[str, int] | None = None
) -> dict:
    """Bytes each agent sent for fusion, the total, and the ratio to its raw sensor data."""
    out = {
        "per_agent": {k: int(v) for k, v in sent_bytes.items()},
        "total_bytes": int(sum(sent_bytes.values())),
    }
    if raw_bytes:
        raw = int(sum(raw_bytes.values()))
        out["raw_bytes"] = raw
        out["ratio_to_raw"] = out["total_bytes"] / raw if raw else float("nan")
    return out
