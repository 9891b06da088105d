"""A small labelled garage for localization tests and benchmarks (independent ground truth).

Axis-aligned boxes with garage8 classes: floor (road), ceiling, four walls, square columns in
rows, cars (vehicle) and motorcycles parked between the columns, standing pedestrians. The
prior map is points sampled on the box faces; a scan is a VLP-16-like spinning LiDAR (16 beams
over +-15 deg, 1800 columns) ray-cast analytically against the boxes from a known level pose
``(x, y, yaw)`` at a fixed sensor height, with Gaussian range noise and random dropout. Ray
casting here (slab tests over every box) shares no code with the renderer under test.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

VEHICLE, MOTORCYCLE, PEDESTRIAN, ROAD, COLUMN, WALL, CEILING, NOISE = range(8)


@dataclass
class BoxScene:
    lo: np.ndarray  # (B, 3)
    hi: np.ndarray  # (B, 3)
    labels: np.ndarray  # (B,)
    free_area: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax of the interior
    height: float

    def cast(
        self, origin: np.ndarray, dirs: np.ndarray, max_range: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Range (inf on a miss) and box label of unit rays from one origin."""
        best = np.full(len(dirs), np.inf)
        lab = np.full(len(dirs), -1, dtype=np.int64)
        d = np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
        inv = 1.0 / d
        for k in range(len(self.lo)):
            t1 = (self.lo[k] - origin) * inv
            t2 = (self.hi[k] - origin) * inv
            tmin = np.minimum(t1, t2).max(axis=1)
            tmax = np.maximum(t1, t2).min(axis=1)
            hit = (tmax >= tmin) & (tmin > 1e-3) & (tmin < best)
            best[hit] = tmin[hit]
            lab[hit] = self.labels[k]
        best[best > max_range] = np.inf
        return best, lab

    def occupied(self, xy: np.ndarray, margin: float, z: float) -> np.ndarray:
        """True where a disc of ``margin`` at height ``z`` touches a box (or leaves the room)."""
        xy = np.atleast_2d(xy)
        x0, y0, x1, y1 = self.free_area
        out = (
            (xy[:, 0] < x0 + margin)
            | (xy[:, 0] > x1 - margin)
            | (xy[:, 1] < y0 + margin)
            | (xy[:, 1] > y1 - margin)
        )
        tall = (self.lo[:, 2] <= z) & (self.hi[:, 2] >= z)
        lo, hi = self.lo[tall, :2] - margin, self.hi[tall, :2] + margin
        inside = np.all((xy[:, None, :] >= lo[None]) & (xy[:, None, :] <= hi[None]), axis=2)
        return out | inside.any(axis=1)

    def surface_points(self, spacing: float = 0.15, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Points on every box face (inside the room), about ``spacing`` apart, with labels."""
        rng = np.random.default_rng(seed)
        pts, labs = [], []
        x0, y0, x1, y1 = self.free_area
        for lo, hi, lab in zip(self.lo, self.hi, self.labels, strict=True):
            lo = np.maximum(lo, [x0 - 0.01, y0 - 0.01, -0.01])
            hi = np.minimum(hi, [x1 + 0.01, y1 + 0.01, self.height + 0.01])
            for axis in range(3):
                for val in (lo[axis], hi[axis]):
                    a, b = [i for i in range(3) if i != axis]
                    na = max(int((hi[a] - lo[a]) / spacing), 1)
                    nb_ = max(int((hi[b] - lo[b]) / spacing), 1)
                    ga, gb = np.meshgrid(
                        np.linspace(lo[a], hi[a], na + 1),
                        np.linspace(lo[b], hi[b], nb_ + 1),
                        indexing="ij",
                    )
                    p = np.empty((ga.size, 3))
                    p[:, axis], p[:, a], p[:, b] = val, ga.ravel(), gb.ravel()
                    pts.append(p)
                    labs.append(np.full(len(p), lab))
        p = np.concatenate(pts) + rng.normal(0, 0.01, (sum(len(q) for q in pts), 3))
        return p.astype(np.float32), np.concatenate(labs).astype(np.int32)


def garage(
    seed: int = 0, size: tuple[float, float] = (48.0, 30.0), height: float = 3.0
) -> BoxScene:
    """A garage of ``size`` metres: columns every 8 m in rows 7.5 m apart, random parking."""
    rng = np.random.default_rng(seed)
    L, W = size
    boxes = [
        ((-1, -1, -0.3), (L + 1, W + 1, 0.0), ROAD),
        ((-1, -1, height), (L + 1, W + 1, height + 0.3), CEILING),
        ((-1, -1, 0), (0, W + 1, height), WALL),
        ((L, -1, 0), (L + 1, W + 1, height), WALL),
        ((0, -1, 0), (L, 0, height), WALL),
        ((0, W, 0), (L, W + 1, height), WALL),
    ]
    rows_y = np.arange(7.5, W - 3.0, 7.5)
    cols_x = np.arange(6.0, L - 2.0, 8.0)
    for cy in rows_y:
        for i, cx in enumerate(cols_x):
            boxes.append(((cx - 0.3, cy - 0.3, 0), (cx + 0.3, cy + 0.3, height), COLUMN))
            if i + 1 == len(cols_x):
                continue
            for slot in (-2.6, 2.6):
                for off in (-2.5, 0.0, 2.5):
                    r = rng.random()
                    x, y = cx + 4.0 + off, cy + slot * 0.55
                    if r < 0.55:
                        boxes.append(((x - 0.9, y - 2.15, 0.15), (x + 0.9, y + 2.15, 1.0), VEHICLE))
                        boxes.append(((x - 0.8, y - 1.1, 1.0), (x + 0.8, y + 1.1, 1.5), VEHICLE))
                    elif r < 0.65:
                        boxes.append(
                            ((x - 0.35, y - 1.0, 0.1), (x + 0.35, y + 1.0, 1.1), MOTORCYCLE)
                        )
    for _ in range(6):
        x, y = rng.uniform(2, L - 2), rng.choice(rows_y) + rng.choice([-3.7, 3.7])
        boxes.append(((x - 0.25, y - 0.2, 0), (x + 0.25, y + 0.2, 1.7), PEDESTRIAN))
    lo = np.array([b[0] for b in boxes], dtype=float)
    hi = np.array([b[1] for b in boxes], dtype=float)
    return BoxScene(lo, hi, np.array([b[2] for b in boxes]), (0.0, 0.0, L, W), height)


VLP16_ELEVATIONS = np.radians(np.linspace(-15.0, 15.0, 16))


def simulate_scan(
    scene: BoxScene,
    pose: np.ndarray,
    z_sensor: float,
    rng: np.random.Generator,
    *,
    columns: int = 1800,
    elevations: np.ndarray = VLP16_ELEVATIONS,
    max_range: float = 100.0,
    range_noise: float = 0.02,
    dropout: float = 0.02,
) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) float32 in the sensor frame and their labels (N,) from pose (x, y, yaw)."""
    az = -np.pi + (np.arange(columns) + rng.uniform(0, 1)) * (2 * np.pi / columns)
    A, E = np.meshgrid(az, elevations, indexing="ij")
    ce = np.cos(E).ravel()
    d_s = np.stack([ce * np.cos(A.ravel()), ce * np.sin(A.ravel()), np.sin(E).ravel()], axis=1)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    r, lab = scene.cast(np.array([pose[0], pose[1], z_sensor]), d_s @ R.T, max_range)
    keep = np.isfinite(r) & (rng.random(len(r)) >= dropout)
    meas = r[keep] + rng.normal(0, range_noise, keep.sum())
    return (meas[:, None] * d_s[keep]).astype(np.float32), lab[keep].astype(np.int32)


def random_free_pose(
    scene: BoxScene, rng: np.random.Generator, z_sensor: float, margin: float = 0.8
) -> np.ndarray:
    """A pose (x, y, yaw) uniformly in the free floor space, yaw uniform."""
    x0, y0, x1, y1 = scene.free_area
    while True:
        xy = rng.uniform([x0, y0], [x1, y1])
        if not scene.occupied(xy, margin, z_sensor)[0]:
            return np.array([xy[0], xy[1], rng.uniform(-np.pi, np.pi)])


def random_walk(
    scene: BoxScene,
    start: np.ndarray,
    steps: int,
    rng: np.random.Generator,
    z_sensor: float,
    step: float = 0.4,
    margin: float = 0.6,
) -> np.ndarray:
    """(steps + 1, 3) poses: forward ``step`` m per step with small turns, turning away from
    obstacles (ground truth for motion)."""
    poses = [np.asarray(start, float)]
    for _ in range(steps):
        x, y, th = poses[-1]
        th = th + rng.normal(0, 0.08)
        for _attempt in range(12):
            nxt = np.array([x + step * np.cos(th), y + step * np.sin(th)])
            ahead = nxt + 0.6 * np.array([np.cos(th), np.sin(th)])
            if not scene.occupied(np.stack([nxt, ahead]), margin, z_sensor).any():
                break
            th += rng.choice([-1, 1]) * 0.5
        else:
            nxt = np.array([x, y])
        poses.append(np.array([nxt[0], nxt[1], np.arctan2(np.sin(th), np.cos(th))]))
    return np.array(poses)
