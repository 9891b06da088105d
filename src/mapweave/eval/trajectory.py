"""Trajectory errors: absolute (ATE/APE) and relative (RPE) pose errors with evo's semantics.

The definitions follow evo (Grupp, github.com/MichaelGrupp/evo) so that figures agree with it to
numerical precision: timestamps are associated nearest-neighbour within ``max_diff`` (iterating
the shorter trajectory), the estimate is aligned to the reference by Umeyama's method on the
positions (SE(3), or Sim(3) with scale, or by the first pose), APE compares ``inv(P_i) Q_i`` and
RPE compares ``inv(Q_i^-1 Q_j) (P_i^-1 P_j)`` over index pairs chosen on the estimate.
The code is vectorised over poses (no Python loop per pose except for path-based pair search).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from mapweave.errors import InputError
from mapweave.geometry import inv, rotation_angle, umeyama
from mapweave.types import Trajectory

log = logging.getLogger(__name__)


class PoseRelation(Enum):
    """Which part of an error pose is measured (names as in evo)."""

    translation_part = "translation part"
    rotation_angle_deg = "rotation angle in degrees"
    rotation_angle_rad = "rotation angle in radians"
    rotation_part = "rotation part"
    full_transformation = "full transformation"
    point_distance = "point distance"

    @property
    def unit(self) -> str:
        return {
            PoseRelation.translation_part: "m",
            PoseRelation.point_distance: "m",
            PoseRelation.rotation_angle_deg: "deg",
            PoseRelation.rotation_angle_rad: "rad",
        }.get(self, "")


class Alignment(Enum):
    """How the estimate is aligned to the reference before errors are taken."""

    none = "none"
    se3 = "se3"  # Umeyama, rotation + translation
    sim3 = "sim3"  # Umeyama with scale
    origin = "origin"  # first estimated pose onto the first reference pose


class DeltaUnit(Enum):
    """Unit of the RPE pair spacing."""

    frames = "frames"
    meters = "m"


@dataclass(frozen=True)
class ErrorStats:
    """Summary statistics of an error array (the set evo reports)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    count: int

    @staticmethod
    def of(errors: np.ndarray) -> ErrorStats:
        e = np.asarray(errors, dtype=np.float64)
        if e.size == 0:
            raise InputError("no errors to summarise (no matched poses or pairs)")
        sq = e * e
        return ErrorStats(
            rmse=float(np.sqrt(sq.mean())),
            mean=float(e.mean()),
            median=float(np.median(e)),
            std=float(e.std()),
            min=float(e.min()),
            max=float(e.max()),
            sse=float(sq.sum()),
            count=int(e.size),
        )

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


@dataclass
class PoseErrorResult:
    """Per-pose (ATE) or per-pair (RPE) errors with their statistics and the alignment used."""

    metric: str  # "ate" | "rpe"
    relation: PoseRelation
    errors: np.ndarray
    stats: ErrorStats
    stamps: np.ndarray  # reference stamps of the poses (ATE) or pair ends (RPE)
    T_align: np.ndarray = field(default_factory=lambda: np.eye(4))
    scale: float = 1.0
    alignment: Alignment = Alignment.none
    pairs: np.ndarray | None = None  # (M, 2) index pairs (RPE)
    matched: int = 0

    @property
    def unit(self) -> str:
        return self.relation.unit

    def to_dict(self) -> dict:
        return {
            "metric": self.metric,
            "relation": self.relation.value,
            "unit": self.unit,
            "alignment": self.alignment.value,
            "scale": self.scale,
            "matched": self.matched,
            "T_align": self.T_align.tolist(),
            **self.stats.as_dict(),
        }


def associate(
    stamps_a: np.ndarray, stamps_b: np.ndarray, max_diff: float = 0.01, offset_b: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of nearest-in-time pairs, ``|t_a - (t_b + offset_b)| <= max_diff``.

    As evo does it: every stamp of the shorter list looks for its nearest stamp in the longer
    one (which must be sorted), so a stamp of the longer list may be matched twice.
    """
    a = np.asarray(stamps_a, dtype=np.float64)
    b = np.asarray(stamps_b, dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    if len(b) > len(a):
        ia, ib = _match_into(a, b + offset_b, max_diff)
        return ia, ib
    ib, ia = _match_into(b, a - offset_b, max_diff)
    return ia, ib


def _match_into(short: np.ndarray, long: np.ndarray, max_diff: float):
    if np.any(np.diff(long) < 0):
        raise InputError("timestamps are not sorted", field="stamps")
    inside = (short >= long[0] - max_diff) & (short <= long[-1] + max_diff)
    idx = np.minimum(np.searchsorted(long, short, side="right"), len(long) - 1)
    diff_ub = long[idx] - short
    diff_lb = np.where(idx > 0, short - long[np.maximum(idx - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    ok = inside & (take_ub | take_lb)
    best = np.where(take_ub, idx, idx - 1)
    return np.nonzero(ok)[0], best[ok]


def matched_pair(
    ref: Trajectory, est: Trajectory, max_diff: float = 0.01, offset: float = 0.0
) -> tuple[Trajectory, Trajectory]:
    """Reference and estimate reduced to their associated poses (same length, same order)."""
    ir, ie = associate(ref.stamps, est.stamps, max_diff, offset)
    if len(ir) == 0:
        raise InputError(
            f"no matching timestamps between reference ({len(ref)} poses) and estimate "
            f"({len(est)} poses) with max time difference {max_diff} s and offset {offset} s",
            field="stamps",
        )
    log.debug("associated %d of %d poses", len(ir), min(len(ref), len(est)))
    return (Trajectory(ref.stamps[ir], ref.poses[ir]), Trajectory(est.stamps[ie], est.poses[ie]))


def too_few_matched(ref: Trajectory, est: Trajectory, matched: int) -> str:
    """Why fewer than 3 poses matched, naming the side that is short (the reference when it
    holds fewer poses than the estimate, e.g. a ground-truth file cut short)."""
    short = "reference" if len(ref) < len(est) else "estimate"
    return (
        f"cannot align: only {matched} poses match between the reference ({len(ref)} poses) "
        f"and the estimate ({len(est)} poses); the {short} is too short (alignment needs at "
        "least 3 matched poses)"
    )


def alignment_transform(
    ref_poses: np.ndarray, est_poses: np.ndarray, mode: Alignment, n: int = -1
) -> tuple[np.ndarray, float]:
    """(T, s) that map estimated poses onto the reference: p' = s R p + t, R' = R R_est."""
    if mode is Alignment.none:
        return np.eye(4), 1.0
    if mode is Alignment.origin:
        return ref_poses[0] @ inv(est_poses[0]), 1.0
    k = len(est_poses) if n is None or n < 0 else min(n, len(est_poses))
    src, dst = est_poses[:k, :3, 3], ref_poses[:k, :3, 3]
    centred = src - src.mean(axis=0)
    if k < 3 or np.linalg.matrix_rank(centred, tol=1e-9) < 2:
        raise InputError(
            f"cannot align: the {k} matched positions are collinear or too few (Umeyama "
            "needs at least 3 non-collinear positions); use --align none or origin",
            field="positions",
        )
    return umeyama(src, dst, with_scale=mode is Alignment.sim3)


def apply_alignment(poses: np.ndarray, T: np.ndarray, scale: float) -> np.ndarray:
    out = poses.copy()
    out[:, :3, 3] *= scale
    return T @ out


def _relation_errors(E: np.ndarray, relation: PoseRelation) -> np.ndarray:
    """Errors of a batch of error poses E (N, 4, 4)."""
    if relation in (PoseRelation.translation_part, PoseRelation.point_distance):
        return np.linalg.norm(E[:, :3, 3], axis=1)
    if relation is PoseRelation.rotation_angle_rad:
        return rotation_angle(E[:, :3, :3])
    if relation is PoseRelation.rotation_angle_deg:
        return np.rad2deg(rotation_angle(E[:, :3, :3]))
    if relation is PoseRelation.rotation_part:
        return np.linalg.norm(E[:, :3, :3] - np.eye(3), axis=(1, 2))
    return np.linalg.norm(E - np.eye(4), axis=(1, 2))


def ate(
    ref: Trajectory,
    est: Trajectory,
    *,
    relation: PoseRelation = PoseRelation.translation_part,
    align: Alignment = Alignment.se3,
    max_diff: float = 0.01,
    offset: float = 0.0,
    n_align: int = -1,
) -> PoseErrorResult:
    """Absolute trajectory (pose) error of ``est`` against ``ref`` after association + alignment."""
    r, e = matched_pair(ref, est, max_diff, offset)
    if align in (Alignment.se3, Alignment.sim3) and len(r) < 3:
        raise InputError(too_few_matched(ref, est, len(r)), field="stamps")
    T, s = alignment_transform(r.poses, e.poses, align, n_align)
    P = apply_alignment(e.poses, T, s)
    if relation in (PoseRelation.translation_part, PoseRelation.point_distance):
        errors = np.linalg.norm(P[:, :3, 3] - r.poses[:, :3, 3], axis=1)
    else:
        errors = _relation_errors(inv(P) @ r.poses, relation)
    return PoseErrorResult(
        "ate", relation, errors, ErrorStats.of(errors), r.stamps, T, s, align, matched=len(r)
    )


def pair_indices(
    poses: np.ndarray,
    delta: float,
    unit: DeltaUnit = DeltaUnit.frames,
    all_pairs: bool = False,
    rel_tol: float = 0.1,
) -> np.ndarray:
    """(M, 2) index pairs ``delta`` frames or metres of travelled path apart (evo's rules)."""
    n = len(poses)
    if delta <= 0:
        raise InputError(f"delta must be positive, got {delta}", field="delta")
    if unit is DeltaUnit.frames:
        if float(delta) != int(delta):
            raise InputError(f"delta in frames must be an integer, got {delta}", field="delta")
        d = int(delta)
        if all_pairs:
            i = np.arange(max(n - d, 0))
            return np.stack([i, i + d], axis=1)
        ids = np.arange(0, n, d)
        return np.stack([ids[:-1], ids[1:]], axis=1)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(steps)])
    return _path_pairs_all(cum, delta, delta * rel_tol) if all_pairs else _path_pairs(cum, delta)


def _path_pairs(cum: np.ndarray, delta: float) -> np.ndarray:
    ids = [0]
    while True:
        j = int(np.searchsorted(cum, cum[ids[-1]] + delta, side="left"))
        j = max(j, ids[-1] + 1)
        if j >= len(cum):
            break
        ids.append(j)
    ids_a = np.asarray(ids)
    return np.stack([ids_a[:-1], ids_a[1:]], axis=1).reshape(-1, 2)


def _path_pairs_all(cum: np.ndarray, delta: float, tol: float) -> np.ndarray:
    n = len(cum)
    i = np.arange(n - 1)
    target = cum[i] + delta
    hi = np.clip(np.searchsorted(cum, target, side="left"), i + 1, n - 1)
    lo = np.clip(hi - 1, i + 1, n - 1)
    lo = np.maximum(np.searchsorted(cum, cum[lo], side="left"), i + 1)  # first of a plateau
    d_hi, d_lo = np.abs(cum[hi] - target), np.abs(cum[lo] - target)
    j = np.where(d_lo <= d_hi, lo, hi)
    ok = np.abs(cum[j] - target) <= tol
    return np.stack([i[ok], j[ok]], axis=1)


def rpe(
    ref: Trajectory,
    est: Trajectory,
    *,
    delta: float = 1,
    delta_unit: DeltaUnit = DeltaUnit.frames,
    relation: PoseRelation = PoseRelation.translation_part,
    all_pairs: bool = False,
    rel_delta_tol: float = 0.1,
    align: Alignment = Alignment.none,
    max_diff: float = 0.01,
    offset: float = 0.0,
) -> PoseErrorResult:
    """Relative pose error over pose pairs ``delta`` apart (pairs chosen on the estimate)."""
    from mapweave.eval import check_number

    check_number(delta, "delta", gt=0)
    r, e = matched_pair(ref, est, max_diff, offset)
    T, s = alignment_transform(r.poses, e.poses, align)
    P, Q = apply_alignment(e.poses, T, s), r.poses
    pairs = pair_indices(P, delta, delta_unit, all_pairs, rel_delta_tol)
    if len(pairs) == 0:
        raise InputError(
            f"delta = {delta} {delta_unit.value} leaves no pose pairs "
            f"among {len(P)} poses; try a smaller delta",
            field="delta",
        )
    i, j = pairs[:, 0], pairs[:, 1]
    if relation is PoseRelation.point_distance:
        d_ref = np.linalg.norm(Q[j, :3, 3] - Q[i, :3, 3], axis=1)
        d_est = np.linalg.norm(P[j, :3, 3] - P[i, :3, 3], axis=1)
        errors = np.abs(d_ref - d_est)
    else:
        Q_rel = inv(Q[i]) @ Q[j]
        P_rel = inv(P[i]) @ P[j]
        errors = _relation_errors(inv(Q_rel) @ P_rel, relation)
    return PoseErrorResult(
        "rpe",
        relation,
        errors,
        ErrorStats.of(errors),
        r.stamps[j],
        T,
        s,
        align,
        pairs=pairs,
        matched=len(r),
    )
