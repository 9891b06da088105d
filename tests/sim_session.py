"""A real simulator session for the UI tests: the garage ``loop`` route with injected drift.

The robot drives the garage scenario's ``loop`` route (:mod:`mapweave.sim.garage`, around two
aisles and 8 m past its start). Keyframes are chosen on the drifted odometry with the
pipeline's own :class:`mapweave.sync.KeyframeSelector` (default 5 m / 30 deg) and written
with :func:`mapweave.pipeline.session.write_session`, the writer ``mapweave map`` uses.

Approximations, on purpose (the full bag + odometry pipeline would take minutes):

- Only keyframe sweeps are simulated (VLP-16 ray casting in the real garage world), each with
  the sensor held at its keyframe pose, i.e. an ideally deskewed scan.
- The odometry is the simulator's ground truth with a known drift: every 10 Hz step's motion
  gets ``yaw_per_m`` rad of extra yaw per metre driven and its translation scaled by
  ``1 + scale`` (the errors of a LiDAR odometry on a long run, growing along the route).

Ground truth comes from the simulator, never from the code under test: true poses (origin
frame, as in ``gt_lidar_origin.tum``, written as the session's ``gt.tum``), the true world hit
point and class of every keyframe point.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

AGENT = "ugv-loop"
RATE = 10.0  # odometry frames per second
#: a column near the start, seen from both aisles: (x, y) of its centre, half width (m)
COLUMN_XY, COLUMN_HALF = (16.0, 15.0), 0.3


def rotz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def loop_poses(seed: int = 0, end_margin: float = 8.0):
    """(scene, stamps (N,) s from start, true ``T_world_lidar`` (N, 4, 4)) at RATE Hz.

    The run stops ``end_margin`` m before the route's last waypoint (its corners are rounded,
    and past the end the route would turn back)."""
    from mapweave.sim.agent import T_BASE_LIDAR
    from mapweave.sim.scenarios import build_scene
    from mapweave.sim.trajectory import SplineTrajectory

    scene = build_scene("garage", seed)
    plan = scene.routes["loop"]
    length = float(np.linalg.norm(np.diff(plan.waypoints, axis=0), axis=1).sum())
    duration = 1.0 + 2.0 + (length - end_margin) / plan.speed  # hold 1 s, 4 s ramp ~ 2 s lost
    traj = SplineTrajectory.from_route(plan.waypoints, plan.speed, duration, tilt=plan.tilt)
    t = np.arange(int(np.floor(duration * RATE))) / RATE
    return scene, t, traj.poses(t) @ T_BASE_LIDAR


def drifted(gt: np.ndarray, yaw_per_m: float, scale: float) -> np.ndarray:
    """Odometry poses: ``gt``'s step motions with the known drift, chained from ``gt[0]``."""
    out = [gt[0].copy()]
    for k in range(1, len(gt)):
        step = np.linalg.inv(gt[k - 1]) @ gt[k]
        d = float(np.linalg.norm(step[:3, 3]))
        bad = step @ rotz(yaw_per_m * d)
        bad[:3, 3] = step[:3, 3] * (1.0 + scale)
        out.append(out[-1] @ bad)
    return np.array(out)


def write_loop_session(
    folder: Path, *, seed: int = 0, yaw_per_m: float = 3e-4, scale: float = 0.003
) -> dict:
    """Writes the session folder; returns the simulator's truth for the keyframes.

    Keys: ``gt`` (true keyframe poses, origin frame), ``odo`` (drifted keyframe poses),
    ``T_world_origin``, ``world_points`` / ``classes`` (per keyframe point: true world hit
    point and class id, garage8), ``frames`` (keyframe frame indices), ``stamps``.
    """
    from mapweave.config import MapweaveConfig
    from mapweave.pipeline.local_map import LocalMap
    from mapweave.pipeline.session import write_session
    from mapweave.sim.lidar import lidar_model, simulate_sweep
    from mapweave.sim.mission import T0
    from mapweave.sync import KeyframeSelector
    from mapweave.types import Keyframe, Scan, Trajectory

    cfg = MapweaveConfig()
    scene, t, gt_world = loop_poses(seed)
    T_world_origin = gt_world[0]
    gt = np.linalg.inv(T_world_origin) @ gt_world
    odo = drifted(gt, yaw_per_m, scale)
    stamps = T0 + t
    frames = KeyframeSelector.from_config(cfg).select(stamps, odo)
    lidar = lidar_model(scene.lidar)
    keyframes, world_points, classes = [], [], []
    for i, k in enumerate(frames):
        T = gt_world[k]
        sw = simulate_sweep(
            scene.world,
            lidar,
            lambda times, T=T: np.repeat(T[None], len(np.atleast_1d(times)), axis=0),
            0.0,
            int(k),
            np.random.default_rng([seed, 7, int(k)]),
        )
        scan = Scan(stamps[k], sw["points"], sw["intensity"], index=int(k))
        keyframes.append(Keyframe(i, float(stamps[k]), odo[k].copy(), scan=scan))
        world_points.append(sw["world_points"])
        classes.append(sw["labels"].astype(np.int32))
    result = LocalMap(
        agent=AGENT,
        input_path=Path(folder).with_name("simulator"),
        kind="simulator",
        trajectory=Trajectory(stamps, odo),
        keyframes=keyframes,
        keyframe_frames=[int(k) for k in frames],
        submaps=None,
        landmarks=[],
        diagnostics=[],
        timings={},
        notes=[f"simulated garage loop, drift {yaw_per_m} rad/m yaw, {scale:+.1%} scale"],
        ground_truth=Trajectory(stamps, gt, "origin", "lidar"),
        labelset=scene.world.labelset,
    )
    write_session(folder, result, cfg)
    return {
        "gt": gt[frames],
        "odo": odo[frames],
        "T_world_origin": T_world_origin,
        "world_points": world_points,
        "classes": classes,
        "frames": frames,
        "stamps": stamps[frames],
    }
