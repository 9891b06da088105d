"""Constant-velocity motion helpers: deskew knots over a sweep, levelling a rotation."""

from __future__ import annotations

import numpy as np

from mapweave.geometry import se3_exp
from mapweave.types import Scan


def cv_knots(twist: np.ndarray, scan: Scan, ref: float):
    """Constant-velocity knots over a sweep, in the frame at ``ref`` (fraction of the sweep).

    Knots are close enough (<= 0.02 rad apart) for the linear blend in :func:`deskew`."""
    d = max(scan.duration, 1e-3)
    n = int(np.clip(np.ceil(np.linalg.norm(twist[3:]) * d / 0.02), 1, 50)) + 1
    t = np.linspace(0.0, d, n)
    return t, np.stack([se3_exp(twist * (ti - ref * d)) for ti in t])


def start_knots(twist: np.ndarray, scan: Scan):
    """Constant-velocity knots in the frame at the sweep's start."""
    return cv_knots(twist, scan, 0.0)


def mid_knots(twist: np.ndarray, scan: Scan):
    """Constant-velocity knots in the frame at the sweep's mid-time."""
    return cv_knots(twist, scan, 0.5)


def level(R_world_lidar: np.ndarray) -> np.ndarray:
    """Keep roll/pitch of a gravity-aligned rotation, zero its yaw about world z."""
    x = R_world_lidar[:, 0]
    yaw = np.arctan2(x[1], x[0])
    c, s = np.cos(-yaw), np.sin(-yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ R_world_lidar
