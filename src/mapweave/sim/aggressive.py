"""Aggressive-motion runs for the odometry: a handheld rig or a UAV yawing at up to 90 deg/s
with abrupt yaw-rate reversals, recorded at 2, 5 or 10 Hz.

The world and the route are a scenario's (:mod:`mapweave.sim.scenarios`, urban-canyon by
default, its first route walked or flown at ``speed`` without the multirotor tilt). The
orientation does not follow the route: the yaw turns at +-``yaw_rate_deg`` per second and the
rate flips sign at random times ``reversal_s`` apart, each flip a 0.1 s smoothstep -- a step in
the angular rate that a constant-velocity prior cannot follow (at 2 Hz it is wrong by up to
2 x 45 deg). A ``handheld`` rig also sways in pitch and roll (+-8 / +-5 deg) and bobs 3 cm at
the walking cadence; a ``uav`` only yaws. The spin starts after the route's 1 s rest (the IMU's
gravity alignment needs a static start).

The LiDAR sweeps for one period of its model (0.1 s) from the pose at each point's own time
(real motion distortion, :func:`mapweave.sim.lidar.simulate_sweep`), and one sweep is kept
every ``1 / rate`` s: a recording thinned to 2 or 5 Hz, as handheld datasets are to save disk.
The IMU (200 Hz, at ``base_link``; :func:`mapweave.sim.imu.simulate_imu`) covers all the time
between scans. Ground truth is ``T_world_lidar`` at the scan stamps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import make_lsq_spline

from mapweave.geometry import make_pose
from mapweave.types import ImuBatch, Scan, Trajectory

KINDS = ("handheld", "uav")
SENSORS = {"livox": "mid360", "spinning": "vlp16"}
HOLD_S = 1.0  # SplineTrajectory.from_route's rest at the start
T_BASE_LIDAR = make_pose(np.eye(3), [0.05, 0.0, 0.10])


@dataclass(frozen=True)
class AggressiveSpec:
    """What decides an aggressive run (plain values)."""

    kind: str = "handheld"  # handheld | uav
    rate: float = 2.0  # scans kept per second
    sensor: str = "livox"  # livox (Mid-360-like) | spinning (VLP-16)
    imu: bool = True
    length_m: float = 100.0
    speed: float | None = None  # m/s; default 1.5 handheld, 3.0 uav
    yaw_rate_deg: float = 90.0
    reversal_s: tuple[float, float] = (1.0, 3.0)  # the rate flips after a uniform draw in this
    scenario: str = "urban-canyon"
    seed: int = 0

    @property
    def route_speed(self) -> float:
        return self.speed if self.speed is not None else (1.5 if self.kind == "handheld" else 3.0)

    @property
    def duration(self) -> float:
        """Seconds to cover ``length_m`` after the start-up rest and ramp."""
        return float(np.ceil(HOLD_S + 2.0 + self.length_m / self.route_speed))


def yaw_rate_profile(
    t: np.ndarray, rate: float, reversal_s: tuple[float, float], rng: np.random.Generator
) -> np.ndarray:
    """Yaw rate (rad/s) at times ``t``: 0 during the rest, then +-``rate`` with a 0.1 s
    smoothstep at each reversal, reversals drawn ``reversal_s`` apart."""
    flips = [HOLD_S]
    while flips[-1] < t[-1]:
        flips.append(flips[-1] + rng.uniform(*reversal_s))
    out = np.zeros_like(t)
    sign = 1.0
    ramp = 0.1
    for a in flips[:-1]:
        # each flip moves the rate from -sign*rate to sign*rate (from 0 at the first)
        x = np.clip((t - a) / ramp, 0.0, 1.0)
        s = x * x * (3 - 2 * x)
        step = rate if a == HOLD_S else 2 * rate
        out += sign * step * s
        sign = -sign
    return out


def _spline(t: np.ndarray, y: np.ndarray, knot_dt: float):
    k = 5
    inner = np.arange(t[0] + knot_dt, t[-1] - knot_dt / 2, knot_dt)
    knots = np.r_[[t[0]] * (k + 1), inner, [t[-1]] * (k + 1)]
    return make_lsq_spline(t, y, knots, k=k)


def aggressive_trajectory(spec: AggressiveSpec, scene):
    """The :class:`mapweave.sim.trajectory.SplineTrajectory` of ``base_link``."""
    from mapweave.sim.mission import agent_plans
    from mapweave.sim.trajectory import SplineTrajectory

    plan = agent_plans(scene, 1)[0]
    route = SplineTrajectory.from_route(plan.waypoints, spec.route_speed, spec.duration, tilt=False)
    rng = np.random.default_rng(spec.seed + 7)
    dt = 0.005
    ts = np.arange(0.0, spec.duration + 1.0 + dt / 2, dt)
    rate = yaw_rate_profile(ts, np.radians(spec.yaw_rate_deg), spec.reversal_s, rng)
    yaw = float(route.yaw(0.0)) + np.concatenate(
        [[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt)]
    )
    pitch = roll = np.zeros_like(ts)
    pos = route.pos
    if spec.kind == "handheld":
        on = np.clip((ts - HOLD_S) / 1.0, 0.0, 1.0)
        pitch = on * np.radians(8.0) * np.sin(2 * np.pi * 0.3 * ts)
        roll = on * np.radians(5.0) * np.sin(2 * np.pi * 0.41 * ts + 1.0)
        p = route.pos(ts)
        p[:, 2] += on * 0.03 * np.sin(2 * np.pi * 1.8 * ts)
        pos = _spline(ts, p, 0.05)
    return SplineTrajectory(
        pos,
        _spline(ts, yaw, 0.05),
        _spline(ts, pitch, 0.25),
        _spline(ts, roll, 0.25),
        spec.duration,
    )


def aggressive_run(spec: AggressiveSpec):
    """Time-ordered Scan (and ImuBatch, when ``spec.imu``) messages, the ground truth
    ``T_world_lidar`` at the scan stamps, and ``T_imu_lidar``."""
    from mapweave.errors import InputError
    from mapweave.sim.imu import ImuModel, simulate_imu
    from mapweave.sim.lidar import lidar_model, simulate_sweep
    from mapweave.sim.scenarios import build_scene

    if spec.kind not in KINDS:
        raise InputError(f"kind must be one of {KINDS}, not {spec.kind!r}", field="kind")
    if spec.sensor not in SENSORS:
        raise InputError(f"sensor must be one of {tuple(SENSORS)}", field="sensor")
    if not spec.rate > 0:
        raise InputError(f"rate must be > 0 Hz, not {spec.rate}", field="rate")
    scene = build_scene(spec.scenario, spec.seed)
    traj = aggressive_trajectory(spec, scene)
    model = lidar_model(SENSORS[spec.sensor])
    rng = np.random.default_rng(spec.seed)

    def lidar_poses(times):
        return traj.poses(times) @ T_BASE_LIDAR

    interval = 1.0 / spec.rate
    stamps = np.arange(0.0, spec.duration - model.period, interval)
    imu = simulate_imu(traj, ImuModel(), spec.duration, rng) if spec.imu else None
    msgs: list = []
    for k, tk in enumerate(stamps):
        sw = simulate_sweep(scene.world, model, lidar_poses, float(tk), k, rng)
        msgs.append(
            Scan(
                stamp=float(tk),
                points=sw["points"],
                intensity=sw["intensity"],
                time_offsets=sw["time_offsets"],
                ring=sw["ring"],
                index=k,
            )
        )
        if imu is not None:
            m = (imu["stamps"] >= tk - 1e-9) & (imu["stamps"] < tk + interval - 1e-9)
            msgs.append(ImuBatch(imu["stamps"][m], imu["gyro"][m], imu["accel"][m]))
    gt = Trajectory(stamps, lidar_poses(stamps))
    return msgs, gt, T_BASE_LIDAR.copy()


def lidar_truth(spec: AggressiveSpec, times: np.ndarray) -> np.ndarray:
    """``T_world_lidar`` (N, 4, 4) of ``spec``'s run at any ``times`` (e.g. mid-sweep)."""
    from mapweave.sim.scenarios import build_scene

    traj = aggressive_trajectory(spec, build_scene(spec.scenario, spec.seed))
    return traj.poses(np.asarray(times, float)) @ T_BASE_LIDAR


def rotation_steps_deg(gt: Trajectory) -> np.ndarray:
    """Rotation between consecutive ground-truth poses (deg)."""
    from mapweave.geometry import so3_log

    R = gt.poses[:, :3, :3]
    return np.array(
        [np.degrees(np.linalg.norm(so3_log(a.T @ b))) for a, b in zip(R[:-1], R[1:], strict=True)]
    )
