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
from mapweave.sim.mission import (
    T0,
    MissionSpec,
    image_writer,
    sensors_for,
    simulate_mission,
    write_world_files,
)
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
#: the demo's camera (width, height) at the default 80 deg (f = 381 px): a 1.0 m shop sign is
#: 25-40 px tall at 10-15 m, a 0.4 m street-name plate 15 px at 10 m (at 320 x 240 none was
#: read); its images go into the bags as JPEG (docs/landmarks.md "In the demo")
DEMO_CAMERA = (640, 480)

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
    camera: tuple[int, int] = DEMO_CAMERA,
    image_format: str = "raw",
) -> None:
    """The mission folder ``folder`` (new): the default scenario, or the quick routes (same
    layout); ``camera``: (width, height) of the agents' cameras, ``image_format`` how their
    images go into the bags (:func:`mapweave.sim.mission.image_writer`)."""
    if not quick:
        spec = MissionSpec(
            agents=agents,
            seed=seed,
            duration=duration,
            camera_width=camera[0],
            camera_height=camera[1],
            camera_format=image_format,
        )

        def prog(done, total):
            if progress:
                progress("simulate", sum(done), total * len(done))

        simulate_mission(spec, folder, progress=prog)
        return
    simulate_routes(
        folder,
        QUICK_ROUTES[:agents],
        QUICK_DURATION,
        seed,
        progress,
        camera=camera,
        image_format=image_format,
    )


def simulate_routes(
    folder: Path,
    routes: Sequence[Sequence[tuple[float, float, float]]],
    duration: float,
    seed: int = 0,
    progress: Progress | None = None,
    lidars: Sequence[str | None] | None = None,
    camera: tuple[int, int] = (320, 240),
    image_format: str = "raw",
) -> Path:
    """A mission folder (``mapweave simulate``'s layout) of custom routes in the urban canyon;
    ``lidars``: each agent's LiDAR preset (:data:`mapweave.sim.lidar.PRESETS`; None = the
    scenario's); ``camera``: (width, height) at the default field of view, ``image_format``
    "raw", "jpeg" or "png" (:func:`mapweave.sim.mission.image_writer`)."""
    from dataclasses import replace

    spec = MissionSpec(
        duration=duration,
        camera_width=camera[0],
        camera_height=camera[1],
        camera_format=image_format,
        agents=len(routes),
        seed=seed,
    )
    lidars = list(lidars) if lidars is not None else [None] * len(routes)
    scene = build_scene("urban-canyon", seed)
    names = [f"uav{i}" for i in range(len(routes))]
    cam = sensors_for(scene, spec).camera
    entries: list[dict] = []
    with atomic_dir(folder, kind=SIM_MISSION) as tmp:
        for i, (name, wp) in enumerate(zip(names, routes, strict=True)):
            traj = SplineTrajectory.from_route(np.array(wp, float), 3.0, duration)
            sensors = sensors_for(scene, replace(spec, lidar=lidars[i]))
            rec = AgentRecorder(scene.world, traj, sensors, seed=seed, index=i, t0=T0)
            with Ros2BagWriter(tmp / name / "bag", storage="mcap") as bag:
                gt = rec.record(image_writer(bag, image_format), None)
            files = rec.write_ground_truth(tmp / name, gt)
            entries.append(
                {
                    "name": name,
                    "bag": f"{name}/bag",
                    "files": {k: f"{name}/{v}" for k, v in files.items() if isinstance(v, str)},
                }
            )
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
                    "agents": entries,
                    "sensors": {
                        "camera": {
                            "width": cam.width,
                            "height": cam.height,
                            "K": cam.K.tolist(),
                            "dist": cam.dist.tolist(),
                            "T_cam_lidar": cam.T_cam_lidar.tolist(),
                        }
                    },
                }
            ),
        )
    return folder
