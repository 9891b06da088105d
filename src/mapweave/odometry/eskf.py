"""Iterated error-state Kalman update with a LiDAR registration cost (FAST-LIO2 style).

The LiDAR measurement is the VGICP cost of the scan against the local map, linearised by
small_gicp at the current estimate as ``0.5 d^T H d + b^T d`` in the right perturbation
``d = [phi, rho]`` of ``T_world_lidar`` (``H``, ``b`` = small_gicp's Hessian and gradient).
Each iteration solves the information form of FAST-LIO2's iterated update,

    (J^T s H J + P^-1) dx = -(J^T s b + P^-1 (x - x_prior)),

re-linearises at ``x + dx`` and stops when the step is small; ``P_post = (J^T s H J + P^-1)^-1``.
Here ``s`` (``info_scale``) scales the Hessian: small_gicp's GICP covariances are regularised to
unit tangent / 1e-3 normal eigenvalues, so ``H`` already weights point-to-plane residuals like
FAST-LIO2's 0.001 m^2 point noise. Approximations: the Jacobian of ``x - x_prior`` on the
manifold is taken as identity (FAST-LIO2 keeps it), and point residuals are the GICP
distribution-to-distribution ones rather than FAST-LIO2's point-to-plane.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mapweave.geometry import skew, so3_exp, so3_log
from mapweave.odometry.imu import NavState


@dataclass
class Linearization:
    """LiDAR cost around a pose: Hessian (6x6, [rot, trans]), gradient, error, inliers."""

    H: np.ndarray
    b: np.ndarray
    error: float
    inliers: int


def pose_jacobian(R_world_imu: np.ndarray, T_imu_lidar: np.ndarray, n: int) -> np.ndarray:
    """d(T_world_lidar right-perturbation) / d(error state), shape (6, n).

    With R_true = R exp(dth), p_true = p + dp and T_wl = T_wi T_il:
    phi = R_il^T dth and rho = R_il^T (-[t_il]x dth + R^T dp).
    """
    R_il, t_il = T_imu_lidar[:3, :3], T_imu_lidar[:3, 3]
    J = np.zeros((6, n))
    J[:3, :3] = R_il.T
    J[3:, :3] = -R_il.T @ skew(t_il)
    J[3:, 3:6] = R_il.T @ R_world_imu.T
    return J


def boxminus(x: NavState, x0: NavState, n: int) -> np.ndarray:
    """Error-state coordinates of ``x`` relative to ``x0`` (first ``n`` of 18)."""
    e = np.concatenate(
        [so3_log(x0.R.T @ x.R), x.p - x0.p, x.v - x0.v, x.bg - x0.bg, x.ba - x0.ba, x.g - x0.g]
    )
    return e[:n]


def boxplus(x: NavState, dx: np.ndarray) -> NavState:
    """``x`` corrected by an error-state step (6 or 18 entries; gravity keeps its norm)."""
    y = x.copy()
    y.R = x.R @ so3_exp(dx[:3])
    y.p = x.p + dx[3:6]
    if len(dx) >= 15:
        y.v = x.v + dx[6:9]
        y.bg = x.bg + dx[9:12]
        y.ba = x.ba + dx[12:15]
    if len(dx) >= 18:
        g = x.g + dx[15:18]
        y.g = g * (np.linalg.norm(x.g) / np.linalg.norm(g))
    return y


def iterated_update(
    prior: NavState,
    P: np.ndarray,
    linearize: Callable[[np.ndarray], Linearization],
    T_imu_lidar: np.ndarray,
    *,
    start: NavState | None = None,
    info_scale: float = 1.0,
    max_iterations: int = 5,
    eps: float = 1e-4,
) -> tuple[NavState, np.ndarray, Linearization, int]:
    """Posterior state and covariance, the last linearisation and the iterations used.

    ``start`` is the first linearisation point (e.g. the registration optimum); the prior
    stays ``prior``. ``linearize(T_world_lidar)`` returns the LiDAR cost there.
    """
    n = P.shape[0]
    P_inv = np.linalg.inv(P)
    x = (start or prior).copy()
    it = 0
    lin = None
    A = P_inv
    for it in range(1, max_iterations + 1):  # noqa: B007 (returned)
        lin = linearize(x.T_world_imu @ T_imu_lidar)
        J = pose_jacobian(x.R, T_imu_lidar, n)
        A = J.T @ (info_scale * lin.H) @ J + P_inv
        rhs = J.T @ (info_scale * lin.b) + P_inv @ boxminus(x, prior, n)
        dx = -np.linalg.solve(A, rhs)
        x = boxplus(x, dx)
        if np.linalg.norm(dx[:3]) < eps and np.linalg.norm(dx[3:6]) < eps:
            break
    P_post = np.linalg.inv(A)
    return x, 0.5 * (P_post + P_post.T), lin, it
