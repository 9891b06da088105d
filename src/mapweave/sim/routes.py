"""Missions of custom routes in the urban canyon, and the demo's two missions.

:func:`simulate_routes` flies given waypoint routes (one agent each) and writes a mission
folder of ``mapweave simulate``'s layout (:mod:`mapweave.sim.mission`). :func:`simulate_demo`
is the demo's mission: the scenario's own three routes, or for ``quick`` the short
:data:`QUICK_ROUTES` in one street (the default routes' take-off points are 70+ m apart and
first meet after ~25 s of flight, so much shorter missions have no overlap).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mapweave.io.atomic import atomic_dir, atomic_write_text
from mapweave.io.outputs import SIM_MISSION
from mapweave.io.ros2_writer import Ros2BagWriter
from mapweave.sim.agent import AgentRecorder
from mapweave.sim.mission import T0, MissionSpec, sensors_for, simulate_mission, write_world_files
from mapweave.sim.scenarios import build_scene
from mapweave.sim.trajectory import SplineTrajectory

#: ``--quick`` demo routes (x, y, z waypoints): take-offs 12 m apart, towards each other, 4 s.
QUICK_ROUTES = [
    [(0, 0, 0.2), (0, 0, 4), (14, 0, 5)],
    [(12, -2, 0.2), (12, -2, 4), (0, -2, 5)],
    [(6, 2, 0.2), (6, 2, 4), (-4, 2, 5)],
]
#: seconds each quick route is flown
QUICK_DURATION = 4.0

#: ``progress(step, done, total)``
Progress = Callable[[str, int, int], None]


def simulate_demo(
    folder: Path,
    *,
    quick: bool,
    seed: int,
    agents: int,
    duration: float,
    progress: Progress | None = None,
) -> None:
    """The mission folder ``folder`` (new): the default scenario, or the quick routes (same
    layout)."""
    if not quick:
        spec = MissionSpec(
            agents=agents, seed=seed, duration=duration, camera_width=320, camera_height=240
        )

        def prog(done, total):
            if progress:
                progress("simulate", sum(done), total * len(done))

        simulate_mission(spec, folder, progress=prog)
        return
    simulate_routes(folder, QUICK_ROUTES[:agents], QUICK_DURATION, seed, progress)


def simulate_routes(
    folder: Path,
    routes: Sequence[Sequence[tuple[float, float, float]]],
    duration: float,
    seed: int = 0,
    progress: Progress | None = None,
    lidars: Sequence[str | None] | None = None,
) -> Path:
    """A mission folder (``mapweave simulate``'s layout) of custom routes in the urban canyon;
    ``lidars``: each agent's LiDAR preset (:data:`mapweave.sim.lidar.PRESETS`; None = the
    scenario's)."""
    from dataclasses import replace

    spec = MissionSpec(
        duration=duration, camera_width=320, camera_height=240, agents=len(routes), seed=seed
    )
    lidars = list(lidars) if lidars is not None else [None] * len(routes)
    scene = build_scene("urban-canyon", seed)
    names = [f"uav{i}" for i in range(len(routes))]
    with atomic_dir(folder, kind=SIM_MISSION) as tmp:
        for i, (name, wp) in enumerate(zip(names, routes, strict=True)):
            traj = SplineTrajectory.from_route(np.array(wp, float), 3.0, duration)
            sensors = sensors_for(scene, replace(spec, lidar=lidars[i]))
            rec = AgentRecorder(scene.world, traj, sensors, seed=seed, index=i, t0=T0)
            with Ros2BagWriter(tmp / name / "bag", storage="mcap") as bag:
                gt = rec.record(bag, None)
            rec.write_ground_truth(tmp / name, gt)
            if progress:
                progress("simulate", i + 1, len(routes))
        write_world_files(tmp, scene)
        atomic_write_text(
            tmp / "mission.json",
            json.dumps(
                {
                    "format_version": 1,
                    "kind": "mapweave-sim-mission",
                    "scenario": "urban-canyon",
                    "seed": seed,
                    "agents": [{"name": n, "bag": f"{n}/bag"} for n in names],
                }
            ),
        )
    return folder
