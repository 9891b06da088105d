"""IMU state, strapdown propagation with error-state covariance, and gravity alignment.

The nominal state is :class:`NavState` (rotation ``R`` = R_world_imu, position, velocity, gyro
and accel biases, gravity vector in the world frame) at time ``t``. The error state is
18-dimensional, ordered ``[dtheta, dp, dv, dbg, dba, dg]`` with a right-perturbed rotation
(R_true = R exp(dtheta)) and additive world-frame position/velocity/gravity errors -- the order
small_gicp uses for poses (rotation first), so the LiDAR Jacobian in
:mod:`mapweave.odometry.eskf` stays simple. The world frame is fixed by the start-up alignment
(:func:`gravity_align`); gravity is estimated in it, as FAST-LIO2 does (there on S2; here as a
3-vector whose magnitude is reset to the known value after each update), because the LiDAR
map anchors the world frame: a tilt of the initial alignment (a moving start) can only be
corrected through the gravity estimate.

Integration is piecewise constant between samples using the mean of consecutive samples
(midpoint rule, as FAST-LIO2); a hole longer than ``max_gap`` is bridged at constant velocity
with inflated process noise, and reported.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from mapweave.geometry import make_pose, skew, so3_exp
from mapweave.types import ImuBatch

log = logging.getLogger(__name__)

N_ERR = 18
TH, P_, V_, BG, BA, G_ = (
    slice(0, 3),
    slice(3, 6),
    slice(6, 9),
    slice(9, 12),
    slice(12, 15),
    slice(15, 18),
)


@dataclass
class NavState:
    """Nominal IMU state at time ``t``."""

    t: float
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bg: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ba: np.ndarray = field(default_factory=lambda: np.zeros(3))
    g: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))

    def copy(self) -> NavState:
        return NavState(
            self.t,
            self.R.copy(),
            self.p.copy(),
            self.v.copy(),
            self.bg.copy(),
            self.ba.copy(),
            self.g.copy(),
        )

    @property
    def T_world_imu(self) -> np.ndarray:
        return make_pose(self.R, self.p)


@dataclass
class ImuNoise:
    """Continuous-time noise densities (white noise and bias random walks)."""

    gyro: float = 2e-3
    accel: float = 2e-2
    gyro_walk: float = 1e-4
    accel_walk: float = 1e-3
    gap_accel: float = 2.0  # m/s^2 assumed while bridging an IMU hole
    gravity_walk: float = 1e-4  # m/s^2/sqrt(s): lets the gravity estimate move


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for one rotation vector (faster than scipy for a single 3-vector)."""
    th = float(np.sqrt(w @ w))
    K = skew(w)
    if th < 1e-10:
        return np.eye(3) + K
    return np.eye(3) + (np.sin(th) / th) * K + ((1 - np.cos(th)) / th**2) * (K @ K)


def _step(
    x: NavState,
    P: np.ndarray | None,
    w: np.ndarray,
    a: np.ndarray,
    dt: float,
    noise: ImuNoise,
    blind: bool = False,
) -> None:
    """Advance ``x`` (and ``P``) in place by ``dt`` with bias-corrected rate ``w``/force ``a``."""
    if dt <= 0:
        return
    if blind:  # no IMU: keep velocity, keep turning at the last rate
        acc_w = np.zeros(3)
    else:
        acc_w = x.R @ a + x.g
    dR = exp_so3(w * dt)
    if P is not None:
        F = np.eye(N_ERR)
        F[TH, TH] = dR.T
        F[TH, BG] = -np.eye(3) * dt
        F[P_, V_] = np.eye(3) * dt
        if not blind:
            F[V_, TH] = -x.R @ skew(a) * dt
            F[V_, BA] = -x.R * dt
            F[V_, G_] = np.eye(3) * dt
        q = np.zeros(N_ERR)
        q[TH] = noise.gyro**2 * dt
        q[V_] = (noise.gap_accel if blind else noise.accel) ** 2 * dt
        q[BG] = noise.gyro_walk**2 * dt
        q[BA] = noise.accel_walk**2 * dt
        q[G_] = noise.gravity_walk**2 * dt
        P[:] = F @ P @ F.T + np.diag(q)
    x.p = x.p + x.v * dt + 0.5 * acc_w * dt * dt
    x.v = x.v + acc_w * dt
    x.R = x.R @ dR
    x.t += dt


def propagate(
    x: NavState,
    P: np.ndarray | None,
    imu: ImuBatch,
    t_end: float,
    noise: ImuNoise,
    max_gap: float = 0.05,
    knots: list[tuple[float, np.ndarray]] | None = None,
) -> bool:
    """Integrate ``x`` (and ``P`` when given) in place from ``x.t`` to ``t_end``.

    Uses the samples of ``imu`` (sorted) after ``x.t``; the sample at or after ``t_end`` is used
    to finish the last interval. Appends ``(t, T_world_imu)`` after every step to ``knots``.
    Returns True when a hole longer than ``max_gap`` (or no sample at all) had to be bridged.
    """
    st, gy, ac = imu.stamps, imu.gyro, imu.accel
    idx = int(np.searchsorted(st, x.t, side="right"))  # first sample strictly after x.t
    bridged = False
    while x.t < t_end - 1e-9:
        before = idx - 1 if idx > 0 else None
        after = idx if idx < len(st) else None
        t_next = min(st[after], t_end) if after is not None else t_end
        if before is None and after is None:
            w, a, hole = np.zeros(3), np.zeros(3), np.inf
        elif before is None:
            w, a, hole = gy[after], ac[after], st[after] - x.t
        elif after is None:
            w, a, hole = gy[before], ac[before], t_end - st[before]
        else:
            w, a = 0.5 * (gy[before] + gy[after]), 0.5 * (ac[before] + ac[after])
            hole = st[after] - st[before]
        blind = bool(hole > max_gap)
        bridged |= blind
        _step(x, P, w - x.bg, a - x.ba, t_next - x.t, noise, blind)
        if after is not None and st[after] <= t_end + 1e-12:
            idx += 1
        if knots is not None:
            knots.append((x.t, x.T_world_imu))
    return bridged


def gravity_align(
    imu: ImuBatch,
    g: float,
    static_accel_std: float = 0.3,
    static_gyro_std: float = 0.05,
    max_bias: float = 0.05,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """(R_world_imu, gyro bias, static) from the first IMU samples.

    The mean specific force points up; the smallest rotation taking it to +z gives roll and
    pitch (yaw stays that of the IMU frame). When the samples look static (small spread, a
    mean rate under ``max_bias`` rad/s -- a steady turn also has a small spread), the mean rate
    is the gyro bias; otherwise the bias is left at zero and the tilt, taken from the
    average, is only approximate (motion accelerations bias it).
    """
    if len(imu) == 0:
        return np.eye(3), np.zeros(3), False
    a_mean = imu.accel.mean(axis=0)
    static = bool(
        imu.accel.std(axis=0).max() < static_accel_std
        and imu.gyro.std(axis=0).max() < static_gyro_std
        and abs(np.linalg.norm(a_mean) - g) < 0.5
        and np.linalg.norm(imu.gyro.mean(axis=0)) < max_bias
    )
    R = rotation_between(a_mean, np.array([0.0, 0.0, 1.0]))
    bg = imu.gyro.mean(axis=0) if static else np.zeros(3)
    return R, bg, static


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation R with R @ a parallel to b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        return np.eye(3) if c > 0 else so3_exp(np.array([np.pi, 0.0, 0.0]))
    return so3_exp(axis / s * np.arctan2(s, c))
