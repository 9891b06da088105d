"""Map accuracy from reflective tape markers (paper 000, section 4.3, eq. 5-6, Table 1).

Reflective tape returns far more laser intensity than its surroundings, so markers are the
clusters of points above an intensity threshold; a marker's position is its cluster centroid.
Detected markers get names by matching them to known markers (simulator ground truth, or rough
positions a user gives), optionally after aligning the map to those positions. The map's pair
distances ``D_map`` are then compared to the true distances ``D_truth`` (measured with a laser
rangefinder on a real site, or computed from simulator positions):

    absolute error = |D_map - D_truth|                       (eq. 5)
    relative error = |D_map - D_truth| / D_truth * 100 %      (eq. 6)

The signed difference ``D_map - D_truth`` is kept as well (paper 000's Table 1 prints signs in
its absolute-error column).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from mapweave.errors import InputError, ProcessingError
from mapweave.eval import check_number
from mapweave.geometry import transform_points, umeyama

log = logging.getLogger(__name__)


@dataclass
class DetectedMarkers:
    """Clusters of bright points: centroid (K, 3), point count and mean intensity per cluster."""

    centroids: np.ndarray
    sizes: np.ndarray
    intensity: np.ndarray

    def __len__(self) -> int:
        return len(self.centroids)


def detect_markers(
    points: np.ndarray,
    intensity: np.ndarray,
    *,
    threshold: float,
    cluster_radius: float = 0.1,
    min_points: int = 5,
) -> DetectedMarkers:
    """Cluster points with ``intensity >= threshold`` (single linkage within ``cluster_radius``).

    Clusters with fewer than ``min_points`` points are dropped as speckle.
    """
    check_number(threshold, "threshold")
    check_number(cluster_radius, "cluster_radius", gt=0)
    check_number(min_points, "min_points", ge=1)
    pts = np.asarray(points, dtype=np.float64)
    inten = np.asarray(intensity, dtype=np.float64).reshape(-1)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(inten) != len(pts):
        raise InputError(
            f"need (N, 3) points and N intensities, got {pts.shape} and {inten.shape}",
            field="intensity",
        )
    bright = inten >= threshold
    p, w = pts[bright], inten[bright]
    empty = DetectedMarkers(np.zeros((0, 3)), np.zeros(0, int), np.zeros(0))
    if len(p) == 0:
        return empty
    pairs = cKDTree(p).query_pairs(cluster_radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(p),) * 2)
    _, comp = connected_components(graph, directed=False)
    sizes = np.bincount(comp)
    keep = np.nonzero(sizes >= min_points)[0]
    if len(keep) == 0:
        return empty
    cent = np.stack([np.bincount(comp, weights=p[:, k]) for k in range(3)], axis=1) / sizes[:, None]
    mean_i = np.bincount(comp, weights=w) / sizes
    order = keep[np.lexsort(cent[keep].T[::-1])]  # deterministic order: by x, then y, then z
    log.debug("%d bright points -> %d markers", len(p), len(order))
    return DetectedMarkers(cent[order], sizes[order], mean_i[order])


@dataclass
class MarkerMatch:
    """Detected markers named after known ones; ``T_known_map`` maps map points to known frame."""

    names: list[str]
    positions: np.ndarray  # (M, 3) detected centroids in the map frame, one per name
    residuals: np.ndarray  # distance to the known position after alignment
    T_known_map: np.ndarray
    unmatched: list[str]

    def as_dict(self) -> dict[str, np.ndarray]:
        return {n: p for n, p in zip(self.names, self.positions, strict=True)}


def match_markers(
    detected: np.ndarray,
    known: Mapping[str, Sequence[float]],
    *,
    max_distance: float = 0.5,
    align: bool = False,
    T_init: np.ndarray | None = None,
    iterations: int = 10,
) -> MarkerMatch:
    """One-to-one assignment (Hungarian) of detected centroids to named known positions.

    With ``align``, alternates assignment and a rigid Umeyama fit of the matched pairs (ICP on
    markers), starting from ``T_init`` (identity by default): it converges when the map is
    roughly in the known frame already, as an agent's map is in the simulator's world.
    """
    check_number(max_distance, "max_distance", gt=0)
    names = list(known)
    K = np.asarray([known[n] for n in names], dtype=np.float64).reshape(-1, 3)
    D = np.asarray(detected, dtype=np.float64).reshape(-1, 3)
    T = np.eye(4) if T_init is None else np.asarray(T_init, dtype=np.float64)
    rows = cols = np.zeros(0, int)
    for _ in range(iterations if align else 1):
        rows, cols = _assign(transform_points(T, D), K, max_distance)
        if not align:
            break
        if len(rows) < 3:
            raise ProcessingError(
                f"only {len(rows)} markers within {max_distance} m of a known "
                "marker: cannot align (give a better initial pose)"
            )
        T_new, _ = umeyama(D[rows], K[cols])
        if np.allclose(T_new, T, atol=1e-10):
            break
        T = T_new
    moved = transform_points(T, D)
    res = np.linalg.norm(moved[rows] - K[cols], axis=1)
    matched = {int(c) for c in cols}
    return MarkerMatch(
        [names[c] for c in cols],
        D[rows],
        res,
        T,
        [n for k, n in enumerate(names) if k not in matched],
    )


def _assign(src: np.ndarray, dst: np.ndarray, max_distance: float):
    if len(src) == 0 or len(dst) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    cost = np.linalg.norm(src[:, None, :] - dst[None, :, :], axis=2)
    big = cost.max() * 10 + 1e6
    r, c = linear_sum_assignment(np.where(cost <= max_distance, cost, big))
    ok = cost[r, c] <= max_distance
    return r[ok], c[ok]


@dataclass(frozen=True)
class PairError:
    """One row of paper 000's Table 1."""

    a: str
    b: str
    truth: float
    measured: float

    @property
    def signed(self) -> float:
        return self.measured - self.truth

    @property
    def absolute(self) -> float:  # eq. 5
        return abs(self.measured - self.truth)

    @property
    def relative(self) -> float:  # eq. 6, percent
        return self.absolute / self.truth * 100.0

    def as_dict(self) -> dict:
        return {
            "a": self.a,
            "b": self.b,
            "truth_m": self.truth,
            "measured_m": self.measured,
            "signed_error_m": self.signed,
            "absolute_error_m": self.absolute,
            "relative_error_pct": self.relative,
        }


def truth_from_positions(
    positions: Mapping[str, Sequence[float]], pairs: Sequence[tuple[str, str]] | None = None
) -> dict[tuple[str, str], float]:
    """True pair distances from known positions (all pairs when ``pairs`` is None)."""
    names = list(positions)
    if pairs is None:
        pairs = [(a, b) for k, a in enumerate(names) for b in names[k + 1 :]]
    out = {}
    for a, b in pairs:
        for n in (a, b):
            if n not in positions:
                raise InputError(f"pair ({a}, {b}) names unknown marker {n!r}", field="pairs")
        out[(a, b)] = float(np.linalg.norm(np.subtract(positions[a], positions[b])))
    return out


def pair_errors(
    measured: Mapping[str, Sequence[float]], truth: Mapping[tuple[str, str], float]
) -> list[PairError]:
    """Table rows for every true pair whose two markers were found in the map."""
    rows = []
    for (a, b), d_true in truth.items():
        if d_true <= 0:
            raise InputError(
                f"true distance of ({a}, {b}) must be positive, got {d_true}", field="distance_m"
            )
        if a in measured and b in measured:
            d_map = float(np.linalg.norm(np.subtract(measured[a], measured[b])))
            rows.append(PairError(a, b, float(d_true), d_map))
        else:
            log.warning("pair (%s, %s): marker not found in the map", a, b)
    return rows


def summarize(rows: Sequence[PairError]) -> dict[str, float]:
    """Mean / max absolute error, mean relative error and RMSE over the rows."""
    if not rows:
        return {"pairs": 0}
    ab = np.array([r.absolute for r in rows])
    rel = np.array([r.relative for r in rows])
    return {
        "pairs": len(rows),
        "mean_abs_m": float(ab.mean()),
        "max_abs_m": float(ab.max()),
        "rmse_m": float(np.sqrt((ab**2).mean())),
        "mean_rel_pct": float(rel.mean()),
        "max_rel_pct": float(rel.max()),
    }


def table1_rows(experiments: Mapping[str, Sequence[PairError]]) -> list[dict]:
    """Paper 000's Table 1 layout: Experiment | Truth | Measured | Absolute | Relative error.

    The experiment name is printed on its first row only, as in the paper; the absolute error
    column carries the sign of ``D_map - D_truth`` (the paper's table prints signed values).
    """
    out = []
    for name, rows in experiments.items():
        for k, r in enumerate(rows):
            out.append(
                {
                    "Experiment": name if k == 0 else "",
                    "Truth(m)": round(r.truth, 2),
                    "Measured Value(m)": round(r.measured, 2),
                    "Absolute Error(m)": round(r.signed, 2),
                    "Relative Error(%)": round(r.relative, 2),
                }
            )
    return out
