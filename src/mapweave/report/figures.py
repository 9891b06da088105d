"""Report figures as PNG bytes (matplotlib's object API with the Agg canvas; no pyplot state)."""

from __future__ import annotations

import io

import numpy as np

from mapweave.labels import LabelSet
from mapweave.types import Trajectory

MAX_MAP_POINTS = 200_000  # the top-down image draws at most this many (a uniform subsample)


def _figure(width: float = 6.4, height: float = 4.8):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def trajectory_plot(
    name: str,
    estimate: Trajectory | None,
    ground_truth: Trajectory | None,
    aligned: np.ndarray | None = None,
) -> bytes:
    """Top-down (x, y) plot of an agent's estimate (aligned when given) against ground truth."""
    fig = _figure()
    ax = fig.add_subplot()
    if ground_truth is not None:
        p = ground_truth.positions
        ax.plot(p[:, 0], p[:, 1], "-", color="0.3", lw=2, label="ground truth")
    if estimate is not None:
        p = aligned if aligned is not None else estimate.positions
        ax.plot(
            p[:, 0],
            p[:, 1],
            "-",
            color="tab:red",
            lw=1.2,
            label="estimate (aligned)" if aligned is not None else "estimate",
        )
        ax.plot(p[:1, 0], p[:1, 1], "o", color="tab:red", ms=5)
    ax.set_title(f"{name}: trajectory (top view)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    return _png(fig)


def map_topdown(
    points: np.ndarray, labels: np.ndarray | None, labelset: LabelSet | None, seed: int = 0
) -> bytes:
    """Top-down scatter of the map coloured by class (by height when there are no labels)."""
    pts = np.asarray(points)
    idx = np.arange(len(pts))
    if len(pts) > MAX_MAP_POINTS:
        idx = np.sort(np.random.default_rng(seed).choice(len(pts), MAX_MAP_POINTS, replace=False))
    p = pts[idx]
    order = np.argsort(p[:, 2])  # higher points drawn last, as seen from above
    p = p[order]
    fig = _figure(7.5, 6.0)
    ax = fig.add_subplot()
    size = float(np.clip(6e4 / max(len(p), 1), 0.3, 6.0))  # denser maps, smaller dots
    if labels is not None and labelset is not None:
        lab = np.asarray(labels)[idx][order]
        lut = labelset.color_lut(max(int(lab.max(initial=0)) + 1, max(labelset.ids) + 1))
        ax.scatter(p[:, 0], p[:, 1], c=lut[lab] / 255.0, s=size, marker=".", linewidths=0)
        _legend(ax, np.unique(lab), labelset)
    else:
        sc = ax.scatter(
            p[:, 0], p[:, 1], c=p[:, 2], s=size, marker=".", linewidths=0, cmap="viridis"
        )
        fig.colorbar(sc, ax=ax, label="z (m)")
    ax.set_title(f"map, top view ({len(pts):,} points)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    return _png(fig)


def _legend(ax, present: np.ndarray, labelset: LabelSet) -> None:
    from matplotlib.patches import Patch

    handles = [
        Patch(
            color=np.asarray(labelset.colors[labelset.ids.index(int(c))]) / 255.0,
            label=labelset.name_of(int(c)),
        )
        for c in present
        if int(c) in labelset.ids
    ]
    if handles:
        ax.legend(
            handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False
        )


def timings_bar(stages: list[dict]) -> bytes:
    """Horizontal bars of per-stage wall time (summed over agents)."""
    totals: dict[str, float] = {}
    for s in stages:
        totals[str(s.get("name"))] = totals.get(str(s.get("name")), 0.0) + float(s["seconds"])
    names = list(totals)
    fig = _figure(6.4, 0.45 * len(names) + 1.2)
    ax = fig.add_subplot()
    ax.barh(names, [totals[n] for n in names], color="tab:blue")
    ax.invert_yaxis()
    ax.set_xlabel("wall time (s)")
    ax.set_title("time per stage")
    ax.grid(True, axis="x", alpha=0.3)
    return _png(fig)
