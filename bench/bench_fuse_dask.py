"""Fusion on dask (``fuse --scheduler dask``) against one-process fusion, 2 to 16 agents.

The agents: a simulated mission (two drones flying towards each other's start for 4 s in the
urban canyon, the tests' tiny mission) is mapped and fused once; its two local maps (voxels
in each agent's origin frame, as the mission's map messages carry them) are then
**replicated with offsets**: agent i is agent i % 2's map moved 10 m further along the street
for each pair (i // 2), so each pair overlaps the previous one by about half its map, and the
global map grows with the agent count as a fleet spread along a street would make it. Each
agent's map message is received by a :class:`~mapweave.fusion.global_map.GlobalMap` in
arrival order (eq. 10), once with the one-process :class:`EMVoxelFusion` and once with
:class:`~mapweave.pipeline.dask_fusion.DaskFusion` on a ``LocalCluster`` of one worker
process per core (tiles of ``TILE_M``), in the same run; the dask map is checked equal.

* ``fuse_dask_{k}agents_wall``: dask wall time (all k messages fused, map gathered) against
  the one-process wall time; ``fuse_dask_cluster_start``: starting the LocalCluster (not in
  the wall times).
* ``fuse_dask_scaling_exponent`` / ``fuse_single_scaling_exponent``: slope of log(time) over
  log(k); reference 1 (linear in the agent count).
* ``fuse_dask_{kmax}agents_mem_peak``: peak traced memory (tracemalloc: numpy arrays
  included) of the driver plus every worker, against the one-process fusion's peak.
"""

from __future__ import annotations

import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from bench.common import result

ROUTES = [[(0, 0, 0.2), (0, 0, 4), (14, 0, 5)], [(12, -2, 0.2), (12, -2, 4), (0, -2, 5)]]
SHIFT_M = 10.0


def _base_maps(folder: Path):
    """The two mapped agents' local maps (origin frame) and their ``T_global_origin``."""
    from mapweave.config import MapweaveConfig
    from mapweave.pipeline.agent import AgentPipeline
    from mapweave.pipeline.mission import MissionPipeline
    from mapweave.sim.routes import simulate_routes

    mission = simulate_routes(folder / "mission", ROUTES, 4.0)
    cfg = MapweaveConfig()
    cfg.sync.keyframe_interval = 1.0
    sessions = []
    for bag in sorted(mission.glob("*/bag")):
        name = bag.parent.name
        AgentPipeline(cfg, agent=name, perception=False).run(bag, folder / name)
        sessions.append(folder / name)
    res = MissionPipeline(cfg).run_mission(sessions)
    agents = [a.agent for a in res.agents]
    return [(res.local_maps[a], res.T_global_origin[a]) for a in agents], res


def _messages(base, k: int, vs: float):
    from mapweave.fusion.messages import MapMessage, encode_message
    from mapweave.geometry import make_pose

    out = []
    for i in range(k):
        m, T = base[i % 2]
        shift = make_pose(None, [SHIFT_M * (i // 2), 0.0, 0.0])
        out.append((encode_message(MapMessage(f"uav{i}", 0, vs, m), 3), shift @ T))
    return out


def _fuse(fusion, msgs) -> tuple[float, object]:
    from mapweave.fusion.global_map import GlobalMap
    from mapweave.pipeline.dask_fusion import TiledVoxels

    g = GlobalMap(fusion)
    t0 = time.perf_counter()
    for data, T in msgs:
        g.receive(data, T)
    v = g.voxels.local() if isinstance(g.voxels, TiledVoxels) else g.voxels
    return time.perf_counter() - t0, v


def _peaks(one, client, msgs) -> tuple[float, float]:
    """Peak traced bytes of one-process fusion, and of dask fusion (driver + workers)."""
    from mapweave.fusion.em_fusion import EMVoxelFusion
    from mapweave.pipeline.dask_fusion import DaskFusion

    tracemalloc.start()
    _fuse(EMVoxelFusion(**_settings(one)), msgs)
    single = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    _worker_tracing(client, True)
    tracemalloc.start()
    _fuse(DaskFusion(EMVoxelFusion(**_settings(one)), client), msgs)
    dask = tracemalloc.get_traced_memory()[1] + _worker_tracing(client, False)
    tracemalloc.stop()
    return single, dask


def _worker_tracing(client, start: bool):
    def fn():
        import tracemalloc as tm

        if start:
            tm.start()
            tm.reset_peak()
            return 0
        peak = tm.get_traced_memory()[1]
        tm.stop()
        return peak

    return sum(client.run(fn).values())


def run(quick: bool) -> list[dict]:
    from mapweave.fusion.em_fusion import EMVoxelFusion
    from mapweave.pipeline.dask_fusion import TILE_M, DaskFusion, dask_client

    counts = [2, 4, 8] if quick else [2, 4, 8, 16]
    with tempfile.TemporaryDirectory(prefix="bench-fuse-dask-") as tmp:
        base, res = _base_maps(Path(tmp))
    one = res.global_map.fusion
    vs = one.voxel
    single, dask, voxels = {}, {}, {}
    t0 = time.perf_counter()
    with dask_client() as client:
        start = time.perf_counter() - t0
        for k in counts:
            msgs = _messages(base, k, vs)
            single[k], ref = _fuse(EMVoxelFusion(**_settings(one)), msgs)
            dask[k], got = _fuse(DaskFusion(EMVoxelFusion(**_settings(one)), client), msgs)
            if not np.array_equal(got.class_probs, ref.class_probs) or not np.array_equal(
                got.centers, ref.centers
            ):
                raise RuntimeError(f"dask fusion of {k} agents differs from one-process fusion")
            voxels[k] = len(ref)
        single_peak, dask_peak = _peaks(one, client, msgs)
    rows = [
        result("fuse_dask_cluster_start", start, "s", "one-process fusion, 2 agents", single[2])
    ]
    for k in counts:
        rows.append(
            result(
                f"fuse_dask_{k}agents_wall",
                dask[k],
                "s",
                "one-process fusion",
                single[k],
                voxels=voxels[k],
                tile_m=TILE_M,
            )
        )
    logk = np.log(counts)
    for name, t in (("dask", dask), ("single", single)):
        slope = float(np.polyfit(logk, np.log([t[k] for k in counts]), 1)[0])
        rows.append(result(f"fuse_{name}_scaling_exponent", slope, "", "linear", 1.0))
    kmax = counts[-1]
    rows.append(
        result(
            f"fuse_dask_{kmax}agents_mem_peak",
            dask_peak / 1e6,
            "MB",
            "one-process fusion",
            single_peak / 1e6,
        )
    )
    return rows


def _settings(f) -> dict:
    """The keyword arguments that rebuild EM fusion ``f``."""
    keys = ("voxel", "radius", "sigma_pos", "sigma_occ", "label_penalty", "iterations")
    keys += ("sample", "seed", "association", "align", "class_model")
    return {k: getattr(f, k) for k in keys}


if __name__ == "__main__":
    for row in run(quick=True):
        print(row)
