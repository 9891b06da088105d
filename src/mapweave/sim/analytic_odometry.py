"""Small analytic test worlds for the odometry: box rooms, a corridor, a flat field.

Independent ground truth for tests and benchmarks (until the mission simulator's bags are
used): a spinning multi-ring LiDAR is ray-cast against axis-aligned boxes while the sensor
moves along an analytic trajectory, so every point carries its own timestamp and is measured
from the pose at that instant (real motion distortion). The IMU (rigidly at the LiDAR, or at
``T_imu_lidar``) is sampled from the same analytic motion: body rates from the rotation,
specific force ``R^T (a - g)`` from the second derivative of the position (central
differences of the analytic functions, error ~1e-7), plus white noise and constant biases.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mapweave.geometry import make_pose, so3_log
from mapweave.types import ImuBatch, Scan, Trajectory

Motion = Callable[[float], np.ndarray]  # t -> T_world_lidar (4x4)


@dataclass
class BoxWorld:
    """Axis-aligned boxes: ``solids`` are hit from outside, ``room`` (optional) from inside."""

    solids: np.ndarray  # (M, 2, 3) lo/hi corners
    room: np.ndarray | None = None  # (2, 3)

    def cast(self, origins: np.ndarray, dirs: np.ndarray, max_range: float) -> np.ndarray:
        """Range along each unit ray (inf when nothing is hit within ``max_range``)."""
        best = np.full(len(dirs), np.inf)
        d = np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
        boxes = list(self.solids)
        for k, box in enumerate(boxes + ([self.room] if self.room is not None else [])):
            t1 = (box[0] - origins) / d
            t2 = (box[1] - origins) / d
            tmin = np.minimum(t1, t2).max(axis=1)
            tmax = np.maximum(t1, t2).min(axis=1)
            inside = k == len(boxes)
            t = np.where(inside, tmax, tmin)
            ok = (tmax >= tmin) & (t > 1e-3)
            best = np.where(ok & (t < best), t, best)
        best[best > max_range] = np.inf
        return best


def room_world(seed: int = 0) -> BoxWorld:
    """A 40 x 24 x 6 m hall with a few pillars and crates (well-constrained)."""
    rng = np.random.default_rng(seed)
    solids = [
        [[-3, -2, 0], [-2, -1, 6]],
        [[5, 3, 0], [6, 4, 6]],
        [[-12, 5, 0], [-10, 8, 2.5]],
        [[10, -9, 0], [13, -7, 1.5]],
        [[-15, -9, 0], [-14, -8, 4]],
    ]
    for _ in range(6):
        c = rng.uniform([-18, -10, 0], [18, 10, 0])
        s = rng.uniform([0.5, 0.5, 0.5], [2.0, 2.0, 3.0])
        solids.append([c - s * [1, 1, 0], c + s])
    return BoxWorld(np.array(solids, dtype=float), np.array([[-20, -12, 0], [20, 12, 6]], float))


def corridor_world() -> BoxWorld:
    """A straight 3 m wide corridor, 400 m long: translation along x is unobservable."""
    return BoxWorld(np.zeros((0, 2, 3)), np.array([[-200, -1.5, 0], [200, 1.5, 3]], float))


def field_world() -> BoxWorld:
    """A flat ground plane (a thin slab): x, y and yaw are unobservable."""
    return BoxWorld(np.array([[[-500, -500, -1], [500, 500, 0]]], float))


def _rot(axis: int, angle: float) -> np.ndarray:
    """Rotation about one coordinate axis (fast path for the analytic motions)."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def loop_motion(
    radius=(8.0, 4.0),
    period: float = 25.0,
    height: float = 1.5,
    yaw_wiggle: float = 0.4,
    tilt: float = 0.08,
) -> Motion:
    """An elliptic loop with the heading along the path plus wiggles and roll/pitch sway."""
    w = 2 * np.pi / period

    def T(t: float) -> np.ndarray:
        p = np.array(
            [radius[0] * np.cos(w * t), radius[1] * np.sin(w * t), height + 0.2 * np.sin(2 * w * t)]
        )
        yaw = np.arctan2(radius[1] * np.cos(w * t), -radius[0] * np.sin(w * t))
        yaw += yaw_wiggle * np.sin(3.1 * w * t)
        R = _rot(2, yaw) @ _rot(1, tilt * np.sin(4 * w * t)) @ _rot(0, tilt * np.cos(5 * w * t))
        return make_pose(R, p)

    return T


def straight_motion(speed: float = 2.0, height: float = 1.5, yaw_rate: float = 0.0) -> Motion:
    """Constant speed along x (with an optional constant turn rate about z)."""

    def T(t: float) -> np.ndarray:
        return make_pose(_rot(2, yaw_rate * t), [speed * t, 0.0, height])

    return T


def sweep(
    world: BoxWorld,
    motion: Motion,
    stamp: float,
    *,
    period: float = 0.1,
    rings: int = 16,
    fov=(-15.0, 15.0),
    az_step_deg: float = 0.5,
    range_noise: float = 0.01,
    max_range: float = 80.0,
    rng: np.random.Generator | None = None,
) -> Scan:
    """One spinning-LiDAR sweep starting at ``stamp``; points in the sensor frame at their time."""
    rng = rng or np.random.default_rng(0)
    n_az = int(round(360.0 / az_step_deg))
    az = np.deg2rad(np.arange(n_az) * az_step_deg)
    el = np.deg2rad(np.linspace(fov[0], fov[1], rings))
    A, E = np.meshgrid(az, el, indexing="ij")
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    offs = np.repeat(np.arange(n_az) / n_az * period, rings)
    # one pose per azimuth column (all rings fire together)
    poses = np.stack([motion(stamp + o) for o in offs[::rings]])
    Tp = np.repeat(poses, rings, axis=0)
    o_w = Tp[:, :3, 3]
    d_w = np.einsum("nij,nj->ni", Tp[:, :3, :3], dirs)
    r = world.cast(o_w, d_w, max_range)
    hit = np.isfinite(r)
    r = r + rng.normal(0, range_noise, len(r))
    pts = dirs * np.where(hit, r, 0.0)[:, None]
    ring = np.tile(np.arange(rings), n_az)
    return Scan(
        stamp=stamp,
        points=pts[hit].astype(np.float32),
        time_offsets=offs[hit],
        ring=ring[hit].astype(np.uint16),
    )


def imu_samples(
    motion: Motion,
    t0: float,
    t1: float,
    *,
    rate: float = 200.0,
    T_imu_lidar: np.ndarray | None = None,
    gyro_noise: float = 1e-3,
    accel_noise: float = 1e-2,
    gyro_bias=(0.0, 0.0, 0.0),
    accel_bias=(0.0, 0.0, 0.0),
    gravity: float = 9.81,
    rng: np.random.Generator | None = None,
) -> ImuBatch:
    """IMU samples in [t0, t1] from the analytic motion (noise densities per sqrt(Hz))."""
    rng = rng or np.random.default_rng(1)
    T_il = np.eye(4) if T_imu_lidar is None else T_imu_lidar
    T_li = np.linalg.inv(T_il)
    h = 1e-3
    stamps = np.arange(t0, t1 + 1e-9, 1.0 / rate)
    g = np.array([0.0, 0.0, -gravity])
    gyro, acc = [], []
    for t in stamps:
        Tm, T0, Tp = (motion(t + k * h) @ T_li for k in (-1, 0, 1))
        gyro.append(so3_log(Tm[:3, :3].T @ Tp[:3, :3]) / (2 * h))
        a_w = (Tp[:3, 3] - 2 * T0[:3, 3] + Tm[:3, 3]) / h**2
        acc.append(T0[:3, :3].T @ (a_w - g))
    sd = np.sqrt(rate)
    gyro = np.array(gyro) + np.asarray(gyro_bias) + rng.normal(0, gyro_noise * sd, (len(stamps), 3))
    acc = np.array(acc) + np.asarray(accel_bias) + rng.normal(0, accel_noise * sd, (len(stamps), 3))
    return ImuBatch(stamps, gyro, acc)


def sequence(
    world: BoxWorld,
    motion: Motion,
    n_scans: int,
    *,
    period: float = 0.1,
    imu: bool = True,
    t0: float = 0.0,
    seed: int = 0,
    **imu_kw,
):
    """Time-ordered messages (Scan, ImuBatch chunks between scans) and the ground truth
    trajectory of T_world_lidar at the scan stamps."""
    rng = np.random.default_rng(seed)
    msgs: list = []
    stamps = t0 + period * np.arange(n_scans)
    full = (
        imu_samples(motion, t0 - 0.5, stamps[-1] + period + 0.05, rng=rng, **imu_kw)
        if imu
        else None
    )
    for t in stamps:
        msgs.append(sweep(world, motion, float(t), period=period, rng=rng))
        if full is not None:
            msgs.append(full.between(t, t + period - 1e-9))
    if full is not None:  # samples before the first scan (start-up), at the front
        msgs.insert(0, full.between(-np.inf, t0 - 1e-9))
    gt = Trajectory(stamps, np.stack([motion(float(t)) for t in stamps]))
    return msgs, gt


def simulated_run(
    scenario: str = "urban-canyon",
    *,
    agent: int = 0,
    duration: float = 5.0,
    seed: int = 0,
    lidar: str | None = None,
):
    """A short in-memory run of one agent of the mission simulator (:mod:`mapweave.sim`):
    time-ordered Scan/ImuBatch messages (as a bag reader yields them, no camera), the ground
    truth ``T_world_lidar`` at the sweep stamps, and ``T_imu_lidar`` (IMU = base_link)."""
    from mapweave.geometry import inv
    from mapweave.sim.agent import AgentRecorder
    from mapweave.sim.imu import simulate_imu
    from mapweave.sim.lidar import simulate_sweep
    from mapweave.sim.mission import MissionSpec, agent_plans, sensors_for
    from mapweave.sim.scenarios import build_scene
    from mapweave.sim.trajectory import SplineTrajectory

    spec = MissionSpec(
        scenario=scenario, agents=agent + 1, seed=seed, duration=duration, lidar=lidar
    )
    scene = build_scene(scenario, seed)
    plan = agent_plans(scene, spec.agents)[agent]
    traj = SplineTrajectory.from_route(plan.waypoints, plan.speed, duration, tilt=plan.tilt)
    rec = AgentRecorder(scene.world, traj, sensors_for(scene, spec), seed=seed, index=agent, t0=0.0)
    per = 1.0 / rec.s.lidar.rate
    imu = simulate_imu(traj, rec.s.imu, duration, rec.rng(0))
    msgs, stamps = [], []
    for k in range(rec.n):
        tk = k * per
        sw = simulate_sweep(scene.world, rec.s.lidar, rec.lidar_poses, tk, k, rec.rng(1, k))
        msgs.append(
            Scan(
                stamp=tk,
                points=sw["points"],
                intensity=sw["intensity"],
                time_offsets=sw["time_offsets"],
                ring=sw["ring"],
                index=k,
            )
        )
        m = (imu["stamps"] >= tk - 1e-9) & (imu["stamps"] < tk + per - 1e-9)
        msgs.append(ImuBatch(imu["stamps"][m], imu["gyro"][m], imu["accel"][m]))
        stamps.append(tk)
    gt = Trajectory(np.array(stamps), rec.lidar_poses(np.array(stamps)))
    return msgs, gt, inv(np.eye(4)) @ rec.s.T_base_lidar
