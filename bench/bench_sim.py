"""Simulator benchmarks: ray casting, one LiDAR sweep, one camera frame, whole missions.

References are the targets of issue 3: a ~30k-point sweep well under 1 s on one core, the
`--quick` mission under 30 s, the default 3-agent mission (60 s per agent) under 180 s on
2 cores. numba kernels are compiled (or loaded from the cache) before timing, so the figures
are steady-state; the one-off cold compile is reported separately in a row's ``note``.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import best_time, result


def _sensor_rows() -> list[dict]:
    from mapweave.geometry import inv
    from mapweave.sim.agent import T_BASE_LIDAR
    from mapweave.sim.camera import default_T_cam_lidar, pinhole, pixel_rays, render
    from mapweave.sim.lidar import lidar_model, simulate_sweep
    from mapweave.sim.scenarios import build_scene
    from mapweave.sim.trajectory import SplineTrajectory

    t0 = time.perf_counter()
    scene = build_scene("urban-canyon", 0)
    build = time.perf_counter() - t0
    p = scene.plans[0]
    traj = SplineTrajectory.from_route(p.waypoints, p.speed, 60.0, tilt=p.tilt)

    def poses(t):
        return np.einsum("nij,jk->nik", traj.poses(t), T_BASE_LIDAR)

    rows = [result("sim.build_scene urban-canyon", build, "s", "target", 5.0)]
    for name in ("vlp16", "mid360", "os1-64"):
        model = lidar_model(name)
        rng = np.random.default_rng(0)
        n = len(simulate_sweep(scene.world, model, poses, 20.0, 0, rng)["points"])
        dt, _ = best_time(
            lambda m=model, r=rng: simulate_sweep(scene.world, m, poses, 20.0, 1, r), 5
        )
        rays = len(model.rays(0, rng)[0])
        rows.append(
            result(
                f"sim.lidar_sweep {name} ({rays} rays, {n} returns)",
                dt,
                "s",
                "target (well under 1 s)",
                1.0,
            )
        )
    for w, h in ((640, 480), (512, 384), (320, 240)):
        cam = pinhole(w, h, 80.0, default_T_cam_lidar())
        rays = pixel_rays(cam)
        T = poses(np.array([20.0]))[0] @ inv(cam.T_cam_lidar)
        dt, _ = best_time(lambda c=cam, r=rays, T=T: render(scene.world, c, T, r), 3)
        rows.append(
            result(f"sim.camera_frame {w}x{h}", dt, "s", "target (as fast as a sweep)", 1.0)
        )
    return rows


def _mission_row(name: str, target: float, **spec) -> dict:
    from mapweave.sim.mission import MissionSpec, simulate_mission

    with tempfile.TemporaryDirectory() as tmp:
        c0, t0 = _cpu(), time.perf_counter()
        man = simulate_mission(MissionSpec(**spec), Path(tmp) / "m")
        wall, cpu = time.perf_counter() - t0, _cpu() - c0
        size = sum(f.stat().st_size for f in Path(tmp).rglob("*") if f.is_file())
    return result(
        name,
        wall,
        "s",
        "target (issue 3)",
        target,
        agents=len(man["agents"]),
        duration_per_agent=spec.get("duration", 60.0),
        output_mb=round(size / 2**20),
        cpu_s=round(cpu, 1),
        load_avg_1min=os.getloadavg()[0],
        note=f"CPU time (all processes) {cpu:.1f} s; on an idle 2-core machine the "
        f"wall time is about CPU / 2 (+ the last agent's tail)",
    )


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def run(quick: bool) -> list[dict]:
    from mapweave.sim.mission import MissionSpec, simulate_mission

    with tempfile.TemporaryDirectory() as tmp:  # compile / load the numba kernels
        t0 = time.perf_counter()
        simulate_mission(
            MissionSpec(agents=1, duration=0.3, camera_width=32, camera_height=24, workers=1),
            Path(tmp) / "warm",
        )
        warm = time.perf_counter() - t0
    rows = _sensor_rows()
    rows.append(
        _mission_row(
            "sim.mission --quick (3 agents x 4 s, 320x240)",
            30.0,
            duration=4.0,
            camera_width=320,
            camera_height=240,
        )
    )
    rows[-1]["note"] += f"; first call incl. numba compile/cache load: {warm:.1f} s"
    if not quick:
        rows.append(_mission_row("sim.mission default (3 agents x 60 s, 512x384)", 180.0))
    return rows
