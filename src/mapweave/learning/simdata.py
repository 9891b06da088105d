"""Labelled training scans from the simulator, written in the SemanticKITTI layout.

One sequence = one (seed, agent) recording: the scene of ``seed`` (:func:`mapweave.sim.
scenarios.build_scene`), the agent's flight plan, and its LiDAR sweeps with the simulator's
per-point classes (the world's label set: ``garage8`` for the garage, ``cityscapes19`` for the
urban canyon). Only the LiDAR is simulated (no camera, no IMU), every ``stride``-th sweep is
kept. Layout: ``OUT/sequences/NN/{velodyne,labels,poses.txt,calib.txt,times.txt}`` written by
:func:`mapweave.io.semantickitti.export_semantickitti` (atomic), plus ``OUT/mapweave_simdata.json``
naming, for each sequence, its scenario, seed and agent. Different seeds give different scenes
(and noise), so a train/validation split by sequence never shares a scene.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mapweave.io.atomic import atomic_write_text

log = logging.getLogger(__name__)
FORMAT = "mapweave.simdata"
FORMAT_VERSION = 1


def simulate_sequence(
    scenario: str,
    seed: int,
    agent: int,
    *,
    duration: float,
    stride: int,
    lidar: str = "vlp16",
    agents: int = 3,
) -> dict:
    """Sweeps of one agent: lists of points, intensity, labels, T_world_lidar and stamps."""
    from mapweave.sim.agent import AgentRecorder
    from mapweave.sim.lidar import simulate_sweep
    from mapweave.sim.mission import MissionSpec, build_scene, sensors_for, trajectories

    spec = MissionSpec(scenario=scenario, seed=seed, duration=duration, lidar=lidar, agents=agents)
    scene = build_scene(scenario, seed)
    traj = trajectories(scene, spec)[agent]
    rec = AgentRecorder(scene.world, traj, sensors_for(scene, spec), seed=seed, index=agent, t0=0.0)
    per = 1.0 / rec.s.lidar.rate
    out = dict(
        points=[], intensity=[], labels=[], poses=[], stamps=[], labelset=scene.world.labelset
    )
    for k in range(0, rec.n, stride):
        sw = simulate_sweep(scene.world, rec.s.lidar, rec.lidar_poses, k * per, k, rec.rng(1, k))
        out["points"].append(sw["points"])
        out["intensity"].append(sw["intensity"])
        out["labels"].append(sw["labels"].astype(np.int64))
        out["poses"].append(rec.lidar_poses(np.array([k * per]))[0])
        out["stamps"].append(k * per)
    out["poses"] = np.asarray(out["poses"])
    out["stamps"] = np.asarray(out["stamps"])
    return out


def write_dataset(
    out: str | Path,
    scenario: str,
    seeds: Sequence[int],
    *,
    agents: int = 3,
    duration: float = 20.0,
    stride: int = 4,
    lidar: str = "vlp16",
    first_sequence: int = 0,
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """Simulate ``len(seeds) * agents`` sequences into ``OUT/sequences/NN``; returns the table
    (sequence, scenario, seed, agent, frames) also written to ``OUT/mapweave_simdata.json``."""
    from mapweave.io.semantickitti import export_semantickitti

    root = Path(out)
    table, total = [], len(seeds) * agents
    for s_i, seed in enumerate(seeds):
        for a in range(agents):
            seq = first_sequence + s_i * agents + a
            d = simulate_sequence(
                scenario, seed, a, duration=duration, stride=stride, lidar=lidar, agents=agents
            )
            unl = 7 if d["labelset"] == "garage8" else 255
            export_semantickitti(
                root / "sequences" / f"{seq:02d}",
                d["points"],
                d["intensity"],
                d["poses"],
                d["labels"],
                d["stamps"],
                unlabelled_id=unl,
                labelset=d["labelset"],
                overwrite=overwrite,
            )
            table.append(
                dict(
                    sequence=f"{seq:02d}",
                    scenario=scenario,
                    seed=int(seed),
                    agent=a,
                    frames=len(d["points"]),
                    labelset=d["labelset"],
                )
            )
            log.info(
                "sequence %02d: %s seed %d agent %d, %d scans",
                seq,
                scenario,
                seed,
                a,
                len(d["points"]),
            )
            if progress:
                progress(len(table), total)
    meta = dict(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        lidar=lidar,
        duration=duration,
        stride=stride,
        sequences=table,
    )
    atomic_write_text(root / "mapweave_simdata.json", json.dumps(meta, indent=1))
    return table
