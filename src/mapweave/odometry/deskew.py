"""Per-point motion compensation (deskew) of a LiDAR sweep.

Each point was measured at ``stamp + time_offset`` from a moving sensor. Given the sensor's
poses relative to the reference time at a few knots (IMU sample times, or the two ends of a
constant-velocity sweep), every point is moved into the sensor frame at the reference time:
``p_ref = T_ref_lidar(t_i) p_i``. Between knots the transformed points are blended
linearly (a first-order rotation interpolation, accurate to ~theta^2/8 of the knot-to-knot
angle).
"""

from __future__ import annotations

import numpy as np


def deskew(
    points: np.ndarray, offsets: np.ndarray, knot_times: np.ndarray, T_ref_knots: np.ndarray
) -> np.ndarray:
    """Points (N, 3) moved to the reference frame; ``offsets`` (N,) in the knots' time base.

    ``knot_times`` (K,) increasing and ``T_ref_knots`` (K, 4, 4) poses of the sensor at those
    times in the reference sensor frame. Offsets outside the knots are clamped to the ends.
    Between two knots the transformed point is blended linearly,
    ``(1 - a) T_k p + a T_k+1 p``: for the rotation this differs from slerp by about
    theta^2 / 8 of the knot-to-knot angle theta (2.5e-5 rad at 3 rad/s with 200 Hz knots).
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(knot_times) < 2 or len(pts) == 0:
        if len(knot_times) == 1:
            T = T_ref_knots[0]
            return (pts @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
        return pts.astype(np.float32)
    tau = np.clip(offsets, knot_times[0], knot_times[-1])
    seg = np.clip(np.searchsorted(knot_times, tau, side="right") - 1, 0, len(knot_times) - 2)
    out = np.empty_like(pts)
    order = np.argsort(seg, kind="stable")
    bounds = np.searchsorted(seg[order], np.arange(len(knot_times)))
    for k in range(len(knot_times) - 1):
        idx = order[bounds[k] : bounds[k + 1]]
        if len(idx) == 0:
            continue
        t0, t1 = knot_times[k], knot_times[k + 1]
        a = ((tau[idx] - t0) / (t1 - t0) if t1 > t0 else np.zeros(len(idx)))[:, None]
        p = pts[idx]
        A, B = T_ref_knots[k], T_ref_knots[k + 1]
        out[idx] = (1 - a) * (p @ A[:3, :3].T + A[:3, 3]) + a * (p @ B[:3, :3].T + B[:3, 3])
    return out.astype(np.float32)
