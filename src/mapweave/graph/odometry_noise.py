"""Per-edge odometry noise from what the odometry itself reports about each stretch.

Between two keyframes the odometry either registered every scan well (its error over the
stretch is millimetres) or it flagged scans as degenerate (:mod:`mapweave.odometry.degeneracy`):
along the weak translation axis those scans got no LiDAR information and followed the IMU
prediction, so the error along that axis grows with the number of such scans. One noise for
every odometry edge either bends a well-constrained agent toward a drifting one (through tight
inter-agent edges) or lets drift through unchecked.

The model (an approximation, not a propagated covariance): rotation sigma ``sigma_r`` and
translation sigma ``sigma_t`` isotropic for every edge, plus a random walk along the stretch's
weak axis, variance ``n_degenerate * sigma_weak**2`` (``sigma_weak`` per degenerate scan).
The weak axis is the dominant eigenvector of the degenerate scans' weak directions (sign
free); where the diagnostics have no direction (older sessions) the inflation is isotropic.
An edge that starts at or covers a start-up scan (the odometry's ``init`` frame, whose pose
carries the start-up levelling: 0.3-0.4 degrees off the following poses on the simulator)
gets the loose ``startup_sigmas`` instead of the base sigmas.
Rotation/translation correlations are ignored. The covariance is expressed in the frame of
the edge's second keyframe, in gtsam's Pose3 tangent order (rotation, then translation), as
``BetweenFactorPose3`` whitens its error there.
"""

from __future__ import annotations

import numpy as np

from mapweave.errors import InputError


def weak_axis(directions: np.ndarray) -> np.ndarray | None:
    """Dominant axis (3,) of unit directions (M, 3) regardless of their signs; None if M=0."""
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    d = d[np.all(np.isfinite(d), axis=1)]
    if len(d) == 0:
        return None
    w, v = np.linalg.eigh(d.T @ d)
    return v[:, -1]


def odometry_covariances(
    poses: np.ndarray,
    frames: np.ndarray,
    degenerate: np.ndarray,
    weak_directions: np.ndarray | None,
    *,
    sigma_t: float,
    sigma_r: float,
    sigma_weak: float,
    startup: np.ndarray | None = None,
    startup_sigmas: tuple[float, float] | None = None,
) -> np.ndarray:
    """(K-1, 6, 6) covariances of the odometry edges between consecutive keyframes.

    ``poses``: (K, 4, 4) keyframe poses ``T_origin_kf``; ``frames``: (K,) scan index of each
    keyframe; ``degenerate``: (F,) per-scan flag; ``weak_directions``: (F, 3) per-scan weak
    axis in the odometry frame (NaN where unknown) or None. Edge k covers scans
    ``frames[k] + 1 .. frames[k + 1]``; ``startup``: (F,) per-scan start-up flag, with
    ``startup_sigmas`` (translation, rotation) for the edges touching such a scan.
    """
    poses = np.asarray(poses, dtype=np.float64)
    frames = np.asarray(frames, dtype=np.int64)
    degenerate = np.asarray(degenerate, dtype=bool)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(frames) != len(poses):
        raise InputError(
            f"poses {poses.shape} and frames {frames.shape} must be (K, 4, 4) and (K,)",
            field="frames",
        )
    if weak_directions is not None:
        weak_directions = np.asarray(weak_directions, dtype=np.float64).reshape(-1, 3)
        if len(weak_directions) != len(degenerate):
            raise InputError(
                f"{len(weak_directions)} weak directions for {len(degenerate)} scans",
                field="weak_direction",
            )
    base = np.diag([sigma_r**2] * 3 + [sigma_t**2] * 3)
    out = np.repeat(base[None], max(len(poses) - 1, 0), axis=0)
    if startup is not None and startup_sigmas is not None:
        startup = np.asarray(startup, dtype=bool)
        st, sr = startup_sigmas
        for k in range(len(poses) - 1):
            if startup[max(frames[k], 0) : max(frames[k + 1] + 1, 0)].any():
                out[k] = np.diag([sr**2] * 3 + [st**2] * 3)
    for k in range(len(poses) - 1):
        sl = slice(max(frames[k] + 1, 0), max(frames[k + 1] + 1, 0))
        flags = degenerate[sl]
        n = int(flags.sum())
        if n == 0:
            continue
        var = n * sigma_weak**2
        axis = None if weak_directions is None else weak_axis(weak_directions[sl][flags])
        if axis is None:
            out[k, 3:, 3:] += var * np.eye(3)
        else:
            d_b = poses[k + 1, :3, :3].T @ axis  # the weak axis in keyframe k+1's frame
            out[k, 3:, 3:] += var * np.outer(d_b, d_b)
    return out
