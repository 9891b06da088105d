"""Per-point motion compensation (deskew) of a LiDAR sweep.

Each point was measured at ``stamp + time_offset`` from a moving sensor. Given the sensor's
poses relative to the reference time at a few knots (IMU sample times, or the two ends of a
constant-velocity sweep), every point is moved into the sensor frame at the reference time:
``p_ref = T_ref_lidar(t_i) p_i``. Between knots the pose is interpolated linearly in
translation and along the relative rotation vector (slerp), which is exact for constant
rates within a knot interval.
"""

from __future__ import annotations

import numpy as np

from mapweave.geometry import so3_log


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of rotation vectors (N, 3), vectorised."""
    th = np.linalg.norm(w, axis=1)
    small = th < 1e-9
    k = w / np.where(small, 1.0, th)[:, None]
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], (1 - np.cos(th))[:, None, None]
    return np.eye(3)[None] + s * K + c * (K @ K)


def deskew(points: np.ndarray, offsets: np.ndarray, knot_times: np.ndarray,
           T_ref_knots: np.ndarray) -> np.ndarray:
    """Points (N, 3) moved to the reference frame; ``offsets`` (N,) in the knots' time base.

    ``knot_times`` (K,) increasing and ``T_ref_knots`` (K, 4, 4) poses of the sensor at those
    times in the reference sensor frame. Offsets outside the knots are clamped to the ends.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(knot_times) < 2 or len(pts) == 0:
        if len(knot_times) == 1:
            T = T_ref_knots[0]
            return (pts @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
        return pts.astype(np.float32)
    tau = np.clip(offsets, knot_times[0], knot_times[-1])
    seg = np.clip(np.searchsorted(knot_times, tau, side="right") - 1, 0, len(knot_times) - 2)
    t0, t1 = knot_times[seg], knot_times[seg + 1]
    alpha = np.where(t1 > t0, (tau - t0) / np.maximum(t1 - t0, 1e-12), 0.0)
    R0 = T_ref_knots[:-1, :3, :3]
    dphi = so3_log(np.swapaxes(R0, 1, 2) @ T_ref_knots[1:, :3, :3])  # (K-1, 3)
    R = R0[seg] @ rodrigues(dphi[seg] * alpha[:, None])
    a = alpha[:, None]
    t = (1 - a) * T_ref_knots[seg, :3, 3] + a * T_ref_knots[seg + 1, :3, 3]
    return (np.einsum("nij,nj->ni", R, pts) + t).astype(np.float32)
