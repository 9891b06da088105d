"""A small synthetic hall for the UI tests: ground, walls, pillars, a circular drive with drift.

Ground truth comes from here, not from the code under test: per-point classes (garage8 ids:
road 3, column 4, wall 5), true poses, and odometry poses with a known injected drift.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

ROAD, COLUMN, WALL = 3, 4, 5
STAMP0 = 1_700_000_000.0


def rotz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def world_points(step: float = 0.25, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Surface samples (M, 3) and their class ids (M,)."""
    g = np.arange(-12, 12, step)
    gx, gy = np.meshgrid(g, g)
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    h = np.arange(0, 3, step)
    wa, wh = np.meshgrid(g, h)
    walls = []
    for side in (-12.0, 12.0):
        walls.append(np.column_stack([wa.ravel(), np.full(wa.size, side), wh.ravel()]))
        walls.append(np.column_stack([np.full(wa.size, side), wa.ravel(), wh.ravel()]))
    rng = np.random.default_rng(seed)
    pillars = []
    for cx, cy in [(-4, -4), (4, -4), (4, 4), (-4, 4), (0, 9), (9, 0), (-9, -2), (2, -9)]:
        cx, cy = cx + rng.uniform(-0.5, 0.5), cy + rng.uniform(-0.5, 0.5)
        s = np.arange(-0.4, 0.4, step / 2)
        a, z = np.meshgrid(s, np.arange(0, 2.5, step / 2))
        for dx, dy in ((0.4, None), (-0.4, None), (None, 0.4), (None, -0.4)):
            x = np.full(a.size, cx + dx) if dx is not None else cx + a.ravel()
            y = np.full(a.size, cy + dy) if dy is not None else cy + a.ravel()
            pillars.append(np.column_stack([x, y, z.ravel()]))
    walls, pillars = np.concatenate(walls), np.concatenate(pillars)
    pts = np.concatenate([ground, walls, pillars])
    cls = np.concatenate(
        [np.full(len(ground), ROAD), np.full(len(walls), WALL), np.full(len(pillars), COLUMN)]
    )
    return pts, cls


def circle_poses(n: int, radius: float = 6.5, height: float = 1.0) -> np.ndarray:
    """True ``T_world_lidar`` on a circle, heading along it, the last one short of the first."""
    out = []
    for k in range(n):
        a = 2 * np.pi * k / (n + 1)
        T = rotz(a + np.pi / 2)
        T[:3, 3] = [radius * np.cos(a), radius * np.sin(a), height]
        out.append(T)
    return np.array(out)


def drifted(gt: np.ndarray, yaw_per_frame: float = 0.004, shift_per_frame=(0.02, 0.01, 0.0)):
    """Odometry poses: the true ones with a drift that grows with the frame index."""
    out = []
    for k, T in enumerate(gt):
        D = rotz(yaw_per_frame * k)
        D[:3, 3] = np.asarray(shift_per_frame) * k
        out.append(D @ T)
    return np.array(out)


def scans(gt: np.ndarray, max_range: float = 11.0, noise: float = 0.01, seed: int = 1):
    """Per-frame clouds in the LiDAR frame, their true classes, and intensity."""
    pts, cls = world_points()
    rng = np.random.default_rng(seed)
    clouds, classes, inten = [], [], []
    for T in gt:
        d = np.linalg.norm(pts - T[:3, 3], axis=1)
        sel = d < max_range
        local = (pts[sel] - T[:3, 3]) @ T[:3, :3]
        local = local + rng.normal(0, noise, local.shape)
        clouds.append(local.astype(np.float32))
        classes.append(cls[sel].astype(np.int32))
        inten.append((cls[sel] * 10.0).astype(np.float32))
    return clouds, classes, inten


def write_session(folder: Path, n: int = 40, agent: str = "uav0") -> dict:
    """A session folder (docs/session_format.md) with drifted keyframe poses + gt.tum."""
    from mapweave.io.trajectory import write_tum
    from mapweave.types import Trajectory

    gt = circle_poses(n)
    odo = drifted(gt)
    clouds, classes, inten = scans(gt)
    stamps = STAMP0 + np.arange(n) * 0.5
    (folder / "keyframes").mkdir(parents=True)
    table = []
    for k in range(n):
        name = f"keyframes/{k:06d}.npz"
        np.savez_compressed(
            folder / name,
            points=clouds[k],
            intensity=inten[k],
            T_world_lidar=odo[k],
            stamp=np.array(stamps[k]),
            format_version=np.array(1),
        )
        table.append(
            {
                "id": k,
                "frame": k,
                "stamp": float(stamps[k]),
                "cloud": name,
                "points": len(clouds[k]),
                "image": None,
                "landmarks": 0,
                "anchor": odo[k].tolist(),
            }
        )
    write_tum(folder / "trajectory.tum", Trajectory(stamps, odo))
    write_tum(folder / "keyframes.tum", Trajectory(stamps, odo))
    write_tum(folder / "agents" / agent / "gt.tum", Trajectory(stamps, gt))
    manifest = {
        "format": "mapweave.session",
        "format_version": 1,
        "agent": agent,
        "input": "synthetic",
        "kind": "synthetic",
        "labelset": "garage8",
        "counts": {"frames": n, "keyframes": n},
        "keyframes": table,
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return {"gt": gt, "odo": odo, "clouds": clouds, "classes": classes, "stamps": stamps}
