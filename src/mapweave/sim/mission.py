"""A multi-agent mission: scene, one trajectory per agent, sensors, and the output folder.

Output folder layout (``manifest``: ``mission.json``)::

    OUT/mission.json         format version, scenario, seed, agents, sensors, time base
    OUT/markers.json         reflective tape markers (names M1.., positions) and pair distances
    OUT/signs.json           text signs: text, kind, class, position, facing, size
    OUT/world.npz            the world's primitives (kinds, params, classes) for checks
    OUT/<agent>/bag/         ROS 2 bag (mcap): /lidar/points, /imu/data, /camera/image_raw,
                             /camera/camera_info, /tf_static
    OUT/<agent>/...          ground truth (see :mod:`mapweave.sim.agent`)

The folder is built in a temporary sibling and renamed into place when complete. Agents are
simulated in parallel processes (``workers``); every random draw comes from a generator seeded
by (seed, agent, stream, index), so results do not depend on the number of workers.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_dir, atomic_open, atomic_write_text
from mapweave.io.outputs import SIM_MISSION
from mapweave.sim.agent import FORMAT_VERSION, TOPICS, AgentRecorder, Sensors
from mapweave.sim.camera import default_T_cam_lidar, pinhole
from mapweave.sim.imu import ImuModel
from mapweave.sim.lidar import lidar_model
from mapweave.sim.scenarios import build_scene
from mapweave.sim.scene import FlightPlan, Scene, marker_pairs
from mapweave.sim.trajectory import SplineTrajectory

log = logging.getLogger(__name__)
T0 = 1_700_000_000.0  # ROS epoch of every mission's start
CAMERA_FORMATS = ("raw", "jpeg", "png")  # how a mission's camera images go into its bags


@dataclass
class MissionSpec:
    """Everything that decides a mission's content (plain values; see ``from_config``)."""

    scenario: str = "urban-canyon"
    agents: int = 3
    seed: int = 0
    duration: float = 60.0
    lidar: str | None = None  # None: the scenario's default
    camera_width: int = 512
    camera_height: int = 384
    camera_hfov_deg: float = 80.0
    camera_rate: float = 10.0
    camera_offset: float = 0.023
    camera_format: str = "raw"  # "raw" | "jpeg" | "png": see CompressedImages
    imu: ImuModel = field(default_factory=ImuModel)
    workers: int = 0  # processes; 0 = one per agent, at most 2 per CPU core

    @staticmethod
    def from_config(cfg, **overrides) -> MissionSpec:
        """From a :class:`mapweave.config.SimConfig` section; ``overrides`` win when not None."""
        d = cfg.model_dump()
        imu = ImuModel(**{k[4:]: d.pop(k) for k in list(d) if k.startswith("imu_")})
        d.update({k: v for k, v in overrides.items() if v is not None})
        return MissionSpec(imu=imu, **d)

    def validate(self) -> None:
        if self.agents < 1:
            raise InputError(f"need at least one agent, got {self.agents}", field="agents")
        if self.camera_format not in CAMERA_FORMATS:
            raise InputError(
                f"camera format must be one of {CAMERA_FORMATS}, got {self.camera_format!r}",
                field="camera_format",
            )
        if self.duration < 0.2:
            raise InputError(
                f"duration must be at least 0.2 s, got {self.duration}", field="duration"
            )


def agent_plans(scene: Scene, n: int) -> list[FlightPlan]:
    """``n`` plans: the scenario's own, then its routes flown backwards, then repeated."""
    base = scene.plans
    out = []
    for i in range(n):
        p = base[i % len(base)]
        wp = p.waypoints if (i // len(base)) % 2 == 0 else p.waypoints[::-1].copy()
        name = p.name if i < len(base) else f"{p.name[:-1]}{i}"
        out.append(FlightPlan(name, wp, p.speed, p.tilt))
    return out


def trajectories(scene: Scene, spec: MissionSpec) -> list[SplineTrajectory]:
    return [
        SplineTrajectory.from_route(p.waypoints, p.speed, spec.duration, tilt=p.tilt)
        for p in agent_plans(scene, spec.agents)
    ]


def sensors_for(scene: Scene, spec: MissionSpec) -> Sensors:
    cam = pinhole(
        spec.camera_width, spec.camera_height, spec.camera_hfov_deg, default_T_cam_lidar()
    )
    return Sensors(
        lidar_model(spec.lidar or scene.lidar), spec.imu, cam, spec.camera_rate, spec.camera_offset
    )


class CompressedImages:
    """A bag writer whose camera images go in as sensor_msgs/CompressedImage (``fmt`` "jpeg"
    or "png", cv2's default quality) on ``<topic>/compressed``, as a real camera driver's
    image_transport publishes them; everything else is written by ``bag`` itself. JPEG: a
    640 x 480 simulator frame is ~100 KB against 920 KB raw and takes ~1.4 ms to encode (PNG
    barely compresses the sensor noise: ~550 KB, ~24 ms)."""

    def __init__(self, bag, fmt: str) -> None:
        self.bag, self.fmt = bag, fmt

    def add_image(self, topic: str, frame, encoding: str | None = None) -> None:
        self.bag.add_compressed_image(topic + "/compressed", frame, self.fmt)

    def __getattr__(self, name: str):
        return getattr(self.bag, name)


def image_writer(bag, camera_format: str):
    """``bag`` for raw images, else wrapped in :class:`CompressedImages`."""
    if camera_format not in CAMERA_FORMATS:
        raise InputError(
            f"unknown camera format {camera_format!r}; expected one of {CAMERA_FORMATS}",
            field="camera_format",
        )
    return bag if camera_format == "raw" else CompressedImages(bag, camera_format)


_COUNTERS = None  # a worker's shared progress array (set by the pool initializer)


def _init_worker(counters) -> None:
    global _COUNTERS
    _COUNTERS = counters


def _run_agent(spec: MissionSpec, index: int, folder: str, counters) -> dict:
    from mapweave.io.ros2_writer import Ros2BagWriter

    counters = _COUNTERS if counters is None else counters
    scene = build_scene(spec.scenario, spec.seed)
    plan = agent_plans(scene, spec.agents)[index]
    traj = SplineTrajectory.from_route(plan.waypoints, plan.speed, spec.duration, tilt=plan.tilt)
    rec = AgentRecorder(
        scene.world, traj, sensors_for(scene, spec), seed=spec.seed, index=index, t0=T0
    )
    out = Path(folder) / plan.name

    def progress(done: int, total: int) -> None:
        if counters is not None:
            counters[index] = done

    with Ros2BagWriter(out / "bag", storage="mcap") as bag:
        gt = rec.record(image_writer(bag, spec.camera_format), progress)
    files = rec.write_ground_truth(out, gt)
    return dict(
        name=plan.name,
        index=index,
        bag=f"{plan.name}/bag",
        **files,
        files={k: f"{plan.name}/{v}" for k, v in files.items() if isinstance(v, str)},
    )


def simulate_mission(
    spec: MissionSpec,
    out: str | Path,
    *,
    overwrite: bool = False,
    progress: Callable[[list[int], int], None] | None = None,
) -> dict:
    """Simulate every agent and write the mission folder ``out``; returns the manifest.

    ``progress(done_per_agent, sweeps_per_agent)`` is called about five times a second.
    """
    spec.validate()
    scene = build_scene(spec.scenario, spec.seed)
    sensors = sensors_for(scene, spec)
    per_agent = int(np.floor(spec.duration * sensors.lidar.rate + 1e-9))
    t_start = time.perf_counter()
    with atomic_dir(out, kind=SIM_MISSION, overwrite=overwrite) as tmp:
        Path(tmp).chmod(0o755)  # mkdtemp makes 0700; a mission folder is meant to be shared
        agents = _run_all(spec, tmp, per_agent, progress)
        manifest = _manifest(spec, scene, sensors, agents, time.perf_counter() - t_start)
        write_world_files(tmp, scene)
        atomic_write_text(Path(tmp) / "mission.json", json.dumps(manifest, indent=2))
    log.info("simulated %d agents in %.1f s -> %s", spec.agents, manifest["wall_time_s"], out)
    return manifest


def _run_all(spec: MissionSpec, tmp: Path, per_agent: int, progress) -> list[dict]:
    n = spec.agents
    import os

    workers = spec.workers or 2 * (os.cpu_count() or 1)
    workers = max(1, min(workers, n))
    if workers == 1:
        counters = [0] * n
        results = []
        for i in range(n):
            results.append(_run_agent(spec, i, str(tmp), counters))
            if progress:
                progress(list(counters), per_agent)
        return results
    ctx = mp.get_context("fork")
    counters = ctx.Array("i", n)
    with ctx.Pool(workers, initializer=_init_worker, initargs=(counters,)) as pool:
        pending = [pool.apply_async(_run_agent, (spec, i, str(tmp), None)) for i in range(n)]
        while not all(p.ready() for p in pending):
            if progress:
                progress(list(counters), per_agent)
            time.sleep(0.2)
        results = [p.get() for p in pending]
    if progress:
        progress(list(counters), per_agent)
    return results


def _manifest(
    spec: MissionSpec, scene: Scene, sensors: Sensors, agents: list[dict], wall: float
) -> dict:
    cam = sensors.camera
    return dict(
        format_version=FORMAT_VERSION,
        kind="mapweave-sim-mission",
        scenario=spec.scenario,
        seed=spec.seed,
        duration=spec.duration,
        time_base=T0,
        labelset=scene.world.labelset,
        agents=agents,
        topics=TOPICS,
        markers="markers.json",
        signs="signs.json",
        world="world.npz",
        wall_time_s=round(wall, 2),
        frames=dict(
            world="scenario frame, z up",
            origin="per agent: T_world_origin",
            base_link="body = imu",
            lidar="T_base_lidar",
            camera="optical, T_cam_lidar",
        ),
        sensors=dict(
            lidar=asdict(sensors.lidar),
            imu=asdict(sensors.imu),
            camera=dict(
                width=cam.width,
                height=cam.height,
                K=cam.K.tolist(),
                dist=cam.dist.tolist(),
                T_cam_lidar=cam.T_cam_lidar.tolist(),
                rate=sensors.camera_rate,
                time_offset=sensors.camera_offset,
            ),
            T_base_lidar=sensors.T_base_lidar.tolist(),
            T_base_imu=np.eye(4).tolist(),
        ),
        spec=dict(agents=spec.agents, lidar=sensors.lidar.name, workers=spec.workers),
    )


def write_world_files(folder: Path, scene: Scene) -> None:
    """The scene's ground truth in a mission folder: ``markers.json`` (marker positions and
    pair distances), ``signs.json`` and ``world.npz`` (the primitives, for checks); shared by
    :func:`simulate_mission` and :func:`mapweave.sim.routes.simulate_routes`."""
    w = scene.world
    markers = [dict(name=f"M{m['id'] + 1}", **m) for m in w.markers]
    pairs = marker_pairs(w.markers)
    doc = dict(
        format_version=FORMAT_VERSION,
        frame="world",
        markers=markers,
        pairs=[[f"M{p['a'] + 1}", f"M{p['b'] + 1}"] for p in pairs],
        pair_distances=[
            dict(a=f"M{p['a'] + 1}", b=f"M{p['b'] + 1}", distance=p["distance"]) for p in pairs
        ],
    )
    atomic_write_text(Path(folder) / "markers.json", json.dumps(doc, indent=2))
    atomic_write_text(
        Path(folder) / "signs.json",
        json.dumps(
            dict(format_version=FORMAT_VERSION, frame="world", labelset=w.labelset, signs=w.signs),
            indent=2,
        ),
    )
    a = w.finalize()
    with atomic_open(Path(folder) / "world.npz", "wb") as f:
        np.savez_compressed(
            f,
            format_version=np.array(FORMAT_VERSION),
            kinds=a["kinds"],
            params=a["params"],
            classes=a["classes"],
            instances=a["instances"],
            materials=a["materials"],
            labelset=np.array(w.labelset),
            indoor_boxes=np.asarray(w.indoor_boxes, float).reshape(-1, 6),
        )
