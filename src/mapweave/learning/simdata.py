"""Labelled training scans from the simulator, written in the SemanticKITTI layout.

One sequence = one (seed, agent) flight of :mod:`.simflights` (the scene of ``seed``, the
agent's flight plan) and its LiDAR sweeps with the simulator's per-point classes (the world's
label set: ``garage8`` for the garage, ``cityscapes19`` for the urban canyon). Only the LiDAR is
simulated (no camera, no IMU), every ``stride``-th sweep is kept. Layout:
``OUT/sequences/NN/{velodyne,labels,poses.txt,calib.txt,times.txt}`` written by
:func:`mapweave.io.semantickitti.export_semantickitti` (atomic), plus
``OUT/mapweave_simdata.json`` naming, for each sequence, its scenario, seed and agent. Different
seeds give different scenes (and noise), so a train/validation split by sequence never shares a
scene. With a :class:`~mapweave.learning.simrandom.Randomization` (``train-seg-data
--randomize``) a sequence is instead randomized sweeps of a ground vehicle on the seed's streets
(pose, mounting, sensor noise and remission drawn per sweep), recorded in the JSON's
``randomization``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np

from mapweave.io.atomic import atomic_write_text
from mapweave.learning.simflights import Flight, flight, write_flights
from mapweave.learning.simrandom import Randomization, randomized_sweeps
from mapweave.sim.lidar import lidar_model
from mapweave.sim.scenarios import build_scene

log = logging.getLogger(__name__)
FORMAT = "mapweave.simdata"
FORMAT_VERSION = 1
RANDOM_STREAM = 17  # the randomized drives' stream, apart from the flights' noise streams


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
    fl = flight(scenario, seed, agent, agents=agents, duration=duration, lidar=lidar)
    return sweeps(fl, stride)


def sweeps(fl: Flight, stride: int) -> dict:
    """Every ``stride``-th LiDAR sweep of a flight with the world's class of each point."""
    from mapweave.sim.lidar import simulate_sweep

    rec, world = fl.rec, fl.scene.world
    per = 1.0 / rec.s.lidar.rate
    out = dict(points=[], intensity=[], labels=[], poses=[], stamps=[], labelset=world.labelset)
    for k in range(0, rec.n, stride):
        sw = simulate_sweep(world, rec.s.lidar, rec.lidar_poses, k * per, k, rec.rng(1, k))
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
    randomize: Randomization | None = None,
) -> list[dict]:
    """Simulate ``len(seeds) * agents`` sequences into ``OUT/sequences/NN``; returns the table
    (sequence, scenario, seed, agent, frames) also written to ``OUT/mapweave_simdata.json``.

    ``randomize``: instead of the agents' flights, each sequence is ``duration * rate /
    stride`` domain-randomized sweeps of a ground vehicle on the scene's streets
    (:mod:`.simrandom`; its own random stream per (seed, agent))."""
    root = Path(out)

    def write(number: int, fl: Flight) -> dict:
        return _write(number, sweeps(fl, stride), fl.seed, fl.agent)

    def _write(number: int, d: dict, seed: int, agent: int) -> dict:
        from mapweave.io.semantickitti import export_semantickitti

        seq = first_sequence + number
        export_semantickitti(
            root / "sequences" / f"{seq:02d}",
            d["points"],
            d["intensity"],
            d["poses"],
            d["labels"],
            d["stamps"],
            unlabelled_id=7 if d["labelset"] == "garage8" else 255,
            labelset=d["labelset"],
            overwrite=overwrite,
        )
        n = len(d["points"])
        log.info("sequence %02d: %s seed %d agent %d, %d scans", seq, scenario, seed, agent, n)
        return dict(
            sequence=f"{seq:02d}",
            scenario=scenario,
            seed=int(seed),
            agent=agent,
            frames=n,
            labelset=d["labelset"],
        )

    if randomize is None:
        table = write_flights(
            scenario, seeds, write, agents=agents, duration=duration, lidar=lidar,
            progress=progress,
        )  # fmt: skip
    else:
        count = max(1, int(duration * lidar_model(lidar).rate / stride + 1e-9))
        table = []
        for seed in seeds:
            scene = build_scene(scenario, int(seed))
            for a in range(agents):
                rng = np.random.default_rng([int(seed), a, RANDOM_STREAM])
                d = randomized_sweeps(scene, lidar, count, rng, randomize)
                table.append(_write(len(table), d, int(seed), a))
                if progress:
                    progress(len(table), len(seeds) * agents)
    meta = dict(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        lidar=lidar,
        duration=duration,
        stride=stride,
        sequences=table,
    )
    if randomize is not None:
        meta["randomization"] = asdict(randomize)
    atomic_write_text(root / "mapweave_simdata.json", json.dumps(meta, indent=1))
    return table
