"""Smooth, flyable body trajectories with analytic derivatives (quintic B-splines).

The body (``base_link`` = IMU frame: x forward, y left, z up) follows a route at a cruise speed
reached with a smooth ramp from rest. Position p(t) is a least-squares quintic B-spline fitted
to the route walked at that speed (corners are rounded by the fit); the orientation is
``R = Rz(yaw) Ry(pitch) Rx(roll)`` with yaw along the horizontal velocity and, for multirotors,
roll and pitch that align the body z axis with the thrust ``a + g e_z``; each angle is itself a
quintic B-spline. Velocity, acceleration and the body angular rate are the splines' exact
derivatives, so IMU samples are consistent with the poses to machine precision.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BSpline, make_lsq_spline

GRAVITY = 9.81


def _knots(t0: float, t1: float, spacing: float, k: int = 5) -> np.ndarray:
    n = max(1, int(np.ceil((t1 - t0) / spacing)))
    inner = np.linspace(t0, t1, n + 1)[1:-1]
    return np.concatenate([[t0] * (k + 1), inner, [t1] * (k + 1)])


def route_path(waypoints: np.ndarray, length: float) -> np.ndarray:
    """The route extended back and forth until it is at least ``length`` metres long."""
    wp = np.asarray(waypoints, float)
    keep = np.r_[True, np.linalg.norm(np.diff(wp, axis=0), axis=1) > 1e-6]
    wp = wp[keep]
    path, leg = [wp[0]], wp[1:] if len(wp) > 2 else wp
    total, forward = 0.0, True
    while total < length:
        seq = leg if forward else leg[::-1]
        for p in seq:
            if np.linalg.norm(p - path[-1]) > 1e-6:
                total += float(np.linalg.norm(p - path[-1]))
                path.append(p)
        forward = not forward
    return np.asarray(path)


def smooth_path(path: np.ndarray, sigma: float, step: float = 0.25) -> np.ndarray:
    """Resample a polyline every ``step`` m and blur it with a Gaussian of ``sigma`` m of
    arclength, which rounds corners with a radius of about ``sigma``. The width tapers to zero
    at both ends, so the path still starts and ends at its first and last waypoints."""
    seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    s = np.arange(0.0, seg[-1] + step / 2, step)
    pts = np.stack([np.interp(s, seg, path[:, k]) for k in range(3)], axis=1)
    if sigma <= 0 or len(pts) < 3:
        return pts
    out = pts.copy()
    n = len(pts)
    for i in range(1, n - 1):
        sg = min(sigma, i * step / 3, (n - 1 - i) * step / 3)
        half = min(int(np.ceil(3 * sg / step)), i, n - 1 - i)
        if half < 1:
            continue
        kern = np.exp(-0.5 * (np.arange(-half, half + 1) * step / sg) ** 2)
        out[i] = kern @ pts[i - half : i + half + 1] / kern.sum()
    return out


def euler_to_matrix(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations Rz(yaw) Ry(pitch) Rx(roll)."""
    cy, sy, cp, sp, cr, sr = (
        np.cos(yaw),
        np.sin(yaw),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(roll),
        np.sin(roll),
    )
    R = np.empty(np.shape(yaw) + (3, 3))
    R[..., 0, 0], R[..., 1, 0], R[..., 2, 0] = cy * cp, sy * cp, -sp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 2, 1] = cp * sr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 2] = cp * cr
    return R


class SplineTrajectory:
    """Pose, velocity, acceleration and body rates of ``base_link`` in the world, t in seconds
    from the mission start (0 .. duration)."""

    def __init__(self, pos: BSpline, yaw: BSpline, pitch: BSpline, roll: BSpline, duration: float):
        self.pos, self.yaw, self.pitch, self.roll = pos, yaw, pitch, roll
        self._d = [(s.derivative(1), s.derivative(2)) for s in (pos, yaw, pitch, roll)]
        self.duration = float(duration)

    @staticmethod
    def from_route(
        waypoints: np.ndarray,
        speed: float,
        duration: float,
        *,
        tilt: bool = True,
        hold: float = 1.0,
        ramp: float = 4.0,
        knot_dt: float = 1.0,
        dt: float = 0.02,
        corner: float = 3.0,
    ) -> SplineTrajectory:
        """Rest ``hold`` s, then walk ``waypoints`` at ``speed`` (smooth start over ``ramp`` s).

        Corners are first rounded by a Gaussian of ``corner`` metres along the path.
        """
        end = duration + 1.0
        ts = np.arange(0.0, end + dt / 2, dt)
        tau = np.clip((ts - hold) / ramp, 0, 1)
        v = speed * tau**3 * (10 - 15 * tau + 6 * tau**2)  # quintic smoothstep from rest
        s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
        path = smooth_path(route_path(waypoints, s[-1] + 30.0), corner)
        seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
        pts = np.stack([np.interp(s, seg, path[:, k]) for k in range(3)], axis=1)
        knots = _knots(0.0, end, knot_dt)
        pos = make_lsq_spline(ts, pts, knots, k=5)
        vel, acc = pos.derivative(1)(ts), pos.derivative(2)(ts)
        yaw = _heading(vel, path)
        if tilt:
            f = acc + np.array([0.0, 0.0, GRAVITY])
            c, sn = np.cos(yaw), np.sin(yaw)
            fx, fy = c * f[:, 0] + sn * f[:, 1], -sn * f[:, 0] + c * f[:, 1]
            pitch, roll = np.arctan2(fx, f[:, 2]), np.arctan2(-fy, np.hypot(fx, f[:, 2]))
        else:
            pitch = roll = np.zeros_like(ts)
        fit = [make_lsq_spline(ts, a, knots, k=5) for a in (yaw, pitch, roll)]
        return SplineTrajectory(pos, *fit, duration)

    # -- evaluation ----------------------------------------------------------------------
    def _angles(self, t, order: int = 0):
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration)
        splines = (self.yaw, self.pitch, self.roll)
        if order == 0:
            return tuple(s(t) for s in splines)
        return tuple(self._d[i + 1][order - 1](t) for i in range(3))

    def position(self, t) -> np.ndarray:
        return self.pos(np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration))

    def velocity(self, t) -> np.ndarray:
        return self._d[0][0](np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration))

    def acceleration(self, t) -> np.ndarray:
        return self._d[0][1](np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration))

    def rotation(self, t) -> np.ndarray:
        return euler_to_matrix(*self._angles(t))

    def poses(self, t) -> np.ndarray:
        """(N, 4, 4) ``T_world_base`` at times ``t``."""
        R = self.rotation(t)
        T = np.zeros((len(R), 4, 4))
        T[:, :3, :3] = R
        T[:, :3, 3] = self.position(t)
        T[:, 3, 3] = 1.0
        return T

    def angular_velocity(self, t) -> np.ndarray:
        """(N, 3) body-frame angular rate (rad/s) of ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
        yaw, pitch, roll = self._angles(t)
        dy, dp, dr = self._angles(t, 1)
        sp, cp, sr, cr = np.sin(pitch), np.cos(pitch), np.sin(roll), np.cos(roll)
        return np.stack([dr - sp * dy, cr * dp + sr * cp * dy, -sr * dp + cr * cp * dy], axis=1)

    def specific_force(self, t) -> np.ndarray:
        """(N, 3) body-frame specific force f = R^T (a + g e_z) (m/s^2); at rest f = (0, 0, g)."""
        a = self.acceleration(t) + np.array([0.0, 0.0, GRAVITY])
        return np.einsum("nji,nj->ni", self.rotation(t), a)


def _heading(vel: np.ndarray, path: np.ndarray, min_speed: float = 0.3) -> np.ndarray:
    """Unwrapped yaw along the horizontal velocity; held where the vehicle hovers or climbs."""
    sp = np.hypot(vel[:, 0], vel[:, 1])
    yaw = np.arctan2(vel[:, 1], vel[:, 0])
    ok = sp > min_speed
    if not ok.any():
        d = np.diff(path[:, :2], axis=0)
        d = d[np.linalg.norm(d, axis=1) > 1e-6]
        return np.full(len(vel), np.arctan2(d[0, 1], d[0, 0]) if len(d) else 0.0)
    idx = np.flatnonzero(ok)
    nearest = idx[np.clip(np.searchsorted(idx, np.arange(len(vel))), 0, len(idx) - 1)]
    yaw = np.unwrap(np.where(ok, yaw, yaw[nearest]))
    return yaw
