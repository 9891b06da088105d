"""SE(3)/SO(3) helpers, pose interpolation and (weighted) Umeyama alignment.

All poses are 4x4 float64 arrays; batches are (N, 4, 4). Quaternions are (x, y, z, w), the
order of ROS messages and of scipy. Functions are vectorised over leading dimensions where noted.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from mapweave.errors import InputError


def make_pose(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """A 4x4 pose from a 3x3 rotation and a translation (identity where omitted)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of one pose or a batch (..., 4, 4), using R^T rather than a general inverse."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    Ti[..., 3, 3] = 1.0
    return Ti


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 pose to (N, 3) points; keeps the input dtype."""
    pts = np.asarray(points)
    out = pts.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    return out.astype(pts.dtype if pts.dtype in (np.float32, np.float64) else np.float64)


def skew(v: np.ndarray) -> np.ndarray:
    """The 3x3 cross-product matrix of a 3-vector (or (..., 3, 3) for a batch)."""
    v = np.asarray(v, dtype=np.float64)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis * angle); batched over leading dims."""
    return (
        Rotation.from_rotvec(np.asarray(w, dtype=np.float64).reshape(-1, 3))
        .as_matrix()
        .reshape(np.shape(w)[:-1] + (3, 3))
    )


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix; batched over leading dims."""
    R = np.asarray(R, dtype=np.float64)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(w)
    K = skew(w)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * K
    a = (1 - np.cos(theta)) / theta**2
    b = (theta - np.sin(theta)) / theta**3
    return np.eye(3) + a * K + b * K @ K


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Pose of a twist xi = (rho, omega) (translation part first)."""
    xi = np.asarray(xi, dtype=np.float64).reshape(6)
    rho, w = xi[:3], xi[3:]
    return make_pose(so3_exp(w), _left_jacobian(w) @ rho)


def se3_log(T: np.ndarray) -> np.ndarray:
    """Twist (rho, omega) of a pose; inverse of :func:`se3_exp`."""
    w = so3_log(T[:3, :3])
    rho = np.linalg.solve(_left_jacobian(w), T[:3, 3])
    return np.concatenate([rho, w])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(x, y, z, w) quaternion(s) to rotation matrix(es); normalises the input."""
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12) or not np.all(np.isfinite(q)):
        raise InputError("quaternion is zero or not finite", field="orientation")
    return Rotation.from_quat((q / norm).reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix(es) to (x, y, z, w) quaternion(s) with w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    q[q[:, 3] < 0] *= -1
    return q.reshape(R.shape[:-2] + (4,))


def pose_from_tq(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Poses (N, 4, 4) from translations (N, 3) and (x, y, z, w) quaternions (N, 4)."""
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3] = quat_to_matrix(np.asarray(q).reshape(-1, 4))
    T[:, :3, 3] = t
    return T


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (rad) of rotation matrix(es), robust near 0 and pi."""
    return np.linalg.norm(so3_log(R), axis=-1)


def pose_distance(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation rad) of the relative pose between two poses."""
    D = inv(T_a) @ T_b
    return float(np.linalg.norm(D[:3, 3])), float(rotation_angle(D[:3, :3]))


def interpolate_poses(stamps: np.ndarray, poses: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    """Poses at times ``t``: linear in translation, slerp in rotation, clamped at the ends.

    Returns (4, 4) for a scalar ``t``, otherwise (M, 4, 4).
    """
    stamps = np.asarray(stamps, dtype=np.float64)
    scalar = np.ndim(t) == 0
    tq = np.clip(np.atleast_1d(np.asarray(t, dtype=np.float64)), stamps[0], stamps[-1])
    if len(stamps) == 1:
        out = np.repeat(poses[:1], len(tq), axis=0)
        return out[0] if scalar else out
    rot = Slerp(stamps, Rotation.from_matrix(poses[:, :3, :3]))(tq).as_matrix()
    trans = np.stack([np.interp(tq, stamps, poses[:, k, 3]) for k in range(3)], axis=1)
    out = np.tile(np.eye(4), (len(tq), 1, 1))
    out[:, :3, :3] = rot
    out[:, :3, 3] = trans
    return out[0] if scalar else out


def umeyama(
    src: np.ndarray,
    dst: np.ndarray,
    weights: np.ndarray | None = None,
    with_scale: bool = False,
) -> tuple[np.ndarray, float]:
    """Weighted least-squares similarity (or rigid) transform with ``dst ~ s R src + t``.

    Umeyama (1991), weighted: minimises sum_i w_i |dst_i - (s R src_i + t)|^2. Returns the 4x4
    pose (rotation and translation; scale is returned separately and not folded into the
    matrix) and the scale (1.0 when ``with_scale`` is false).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise InputError(
            f"umeyama needs two (N, 3) arrays of equal shape, got {src.shape} and {dst.shape}"
        )
    n = len(src)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64).reshape(n)
    if n < 3 or w.sum() <= 0:
        raise InputError(f"umeyama needs at least 3 weighted correspondences, got {n}")
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    xs, xd = src - mu_s, dst - mu_d
    cov = (xd * w[:, None]).T @ xs
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    scale = 1.0
    if with_scale:
        var_s = float(w @ (xs**2).sum(axis=1))
        scale = float(np.trace(np.diag(D) @ S) / var_s) if var_s > 0 else 1.0
    t = mu_d - scale * R @ mu_s
    return make_pose(R, t), scale


def project_points(
    K: np.ndarray, points_cam: np.ndarray, dist: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) points in the camera optical frame: pixel (N, 2) and depth (N,).

    Distortion (k1, k2, p1, p2[, k3]) is applied in the OpenCV plumb_bob model. Points with
    depth <= 0 get NaN pixels.
    """
    P = np.asarray(points_cam, dtype=np.float64)
    z = P[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(z > 0, P[:, 0] / z, np.nan)
        y = np.where(z > 0, P[:, 1] / z, np.nan)
    if dist is not None and len(dist) >= 4 and np.any(dist):
        d = np.zeros(5)
        d[: min(5, len(dist))] = dist[:5]
        k1, k2, p1, p2, k3 = d
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        x, y = (
            x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
        )
    u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    v = K[1, 1] * y + K[1, 2]
    return np.stack([u, v], axis=1), z
