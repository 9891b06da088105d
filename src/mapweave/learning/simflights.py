"""The one simulator loop behind the training-data writers: agents' flights, rendered by a hook.

A :class:`Flight` is one (scenario, seed, agent) recording as a mission makes it: the scene of
``seed`` (:func:`mapweave.sim.scenarios.build_scene`), the mission's sensors and the agent's
flight plan (:func:`mapweave.sim.mission.sensors_for`, :func:`~mapweave.sim.mission.trajectories`)
and an :class:`~mapweave.sim.agent.AgentRecorder` starting at t = 0 (its seeded noise streams
make every render repeatable). :func:`flights` yields them seed by seed (one scene per seed,
shared by its agents), :func:`flight` gives one, and :func:`write_flights` runs a writer's
per-task hook on each and collects the rows of the dataset's table:

- :mod:`.simdata`: LiDAR sweeps with per-point classes, SemanticKITTI layout (the LiDAR
  segmenter);
- :mod:`.imageseg_data`: camera frames with per-pixel classes (the image segmenter);
- :mod:`.detector_data`: camera frames with instance boxes (the detector).

Different seeds give different scenes (and noise), so the writers' splits by seed never share
a scene. numpy only (no torch).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

from mapweave.sim.agent import AgentRecorder, Sensors
from mapweave.sim.mission import MissionSpec, sensors_for, trajectories
from mapweave.sim.scenarios import build_scene
from mapweave.sim.scene import Scene
from mapweave.sim.trajectory import SplineTrajectory


@dataclass
class Flight:
    """One agent's recording: scene, sensors, trajectory and recorder, with its seed and index."""

    scene: Scene
    sensors: Sensors
    traj: SplineTrajectory
    rec: AgentRecorder
    seed: int
    agent: int


def _mission(scenario: str, seed: int, agents: int, duration: float, lidar: str | None):
    spec = MissionSpec(scenario=scenario, seed=seed, duration=duration, lidar=lidar, agents=agents)
    scene = build_scene(scenario, seed)
    return scene, sensors_for(scene, spec), trajectories(scene, spec)


def _flight(scene: Scene, sensors: Sensors, traj: SplineTrajectory, seed: int, a: int) -> Flight:
    rec = AgentRecorder(scene.world, traj, sensors, seed=seed, index=a, t0=0.0)
    return Flight(scene, sensors, traj, rec, seed, a)


def flight(
    scenario: str,
    seed: int,
    agent: int,
    *,
    agents: int = 3,
    duration: float,
    lidar: str | None = None,
) -> Flight:
    """Agent ``agent`` of the ``agents``-agent mission of ``seed`` (``lidar``: a LiDAR model
    name, None for the scenario's default)."""
    scene, sensors, trajs = _mission(scenario, seed, agents, duration, lidar)
    return _flight(scene, sensors, trajs[agent], seed, agent)


def flights(
    scenario: str,
    seeds: Sequence[int],
    *,
    agents: int = 3,
    duration: float,
    lidar: str | None = None,
) -> Iterator[Flight]:
    """Every agent's flight of every seed, in (seed, agent) order; one scene per seed."""
    for seed in seeds:
        scene, sensors, trajs = _mission(scenario, int(seed), agents, duration, lidar)
        for a, traj in enumerate(trajs):
            yield _flight(scene, sensors, traj, int(seed), a)


def write_flights(
    scenario: str,
    seeds: Sequence[int],
    hook: Callable[[int, Flight], dict],
    *,
    agents: int = 3,
    duration: float,
    lidar: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """``hook(number, flight)`` (render and write one flight, return its table row; ``number``
    counts the flights from 0) on every flight; the rows in (seed, agent) order.
    ``progress(done, total)`` after each flight."""
    table, total = [], len(seeds) * agents
    for number, fl in enumerate(
        flights(scenario, seeds, agents=agents, duration=duration, lidar=lidar)
    ):
        table.append(hook(number, fl))
        if progress:
            progress(len(table), total)
    return table
