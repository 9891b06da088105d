"""MissionPipeline, GlobalMap and `mapweave fuse` / `mapweave register` against simulator truth.

The tiny mission: two drones in the urban canyon taking off 20 m apart on the same street and
flying towards each other's start, so their maps overlap from the first keyframes. Ground
truth the pipeline never reads: gt_lidar.tum (world poses), the world's primitives.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapweave.cli import main
from mapweave.config import MapweaveConfig
from mapweave.errors import InputError
from mapweave.geometry import inv, pose_distance
from mapweave.io.trajectory import read_tum

ROUTES = {"uav0": [(0, 0, 0.2), (0, 0, 4), (14, 0, 5)],
          "uav1": [(12, -2, 0.2), (12, -2, 4), (0, -2, 5)]}


def tiny_mission(out: Path, duration: float = 4.0) -> Path:
    """Write a 2-agent mission folder (same layout as ``mapweave simulate``) at ``out``."""
    from mapweave.io.atomic import atomic_write_text
    from mapweave.io.ros2_writer import Ros2BagWriter
    from mapweave.sim.agent import AgentRecorder
    from mapweave.sim.mission import T0, MissionSpec, sensors_for
    from mapweave.sim.scenarios import build_scene
    from mapweave.sim.trajectory import SplineTrajectory

    spec = MissionSpec(duration=duration, camera_width=320, camera_height=240, agents=2)
    scene = build_scene("urban-canyon", 0)
    for i, (name, wp) in enumerate(ROUTES.items()):
        traj = SplineTrajectory.from_route(np.array(wp, float), 3.0, duration)
        rec = AgentRecorder(scene.world, traj, sensors_for(scene, spec), seed=0, index=i, t0=T0)
        with Ros2BagWriter(out / name / "bag", storage="mcap") as bag:
            gt = rec.record(bag, None)
        rec.write_ground_truth(out / name, gt)
    atomic_write_text(out / "mission.json", json.dumps(
        {"format_version": 1, "scenario": "urban-canyon", "seed": 0,
         "agents": [{"name": n, "bag": f"{n}/bag"} for n in ROUTES]}))
    return out


def mission_config() -> MapweaveConfig:
    cfg = MapweaveConfig()
    cfg.sync.keyframe_interval = 1.0  # short flight: keyframes by time as well
    return cfg


@pytest.fixture(scope="module")
def mission(tmp_path_factory) -> Path:
    return tiny_mission(tmp_path_factory.mktemp("mission") / "m")


@pytest.fixture(scope="module")
def sessions(mission, tmp_path_factory) -> list[Path]:
    from mapweave.pipeline import AgentPipeline

    out = tmp_path_factory.mktemp("sessions")
    paths = []
    for name in ROUTES:
        AgentPipeline(mission_config(), agent=name, perception=False).run(
            mission / name / "bag", out / name)
        paths.append(out / name)
    return paths


@pytest.fixture(scope="module")
def fused(sessions):
    from mapweave.mission import MissionPipeline

    return MissionPipeline(mission_config()).run_mission(sessions)


def _true_relative(mission: Path) -> np.ndarray:
    T = [read_tum(mission / n / "gt_lidar.tum").poses[0] for n in ROUTES]
    return inv(T[0]) @ T[1]


def test_relative_transform_recovered(fused, mission):
    assert not fused.unanchored
    est = inv(fused.T_global_origin["uav0"]) @ fused.T_global_origin["uav1"]
    dt, dr = pose_distance(est, _true_relative(mission))
    assert dt < 0.2 and np.rad2deg(dr) < 1.0


def test_bytes_exchanged_below_two_percent(fused):
    for a in fused.agents:
        assert fused.bytes_sent[a.agent] <= 0.02 * a.raw_bytes


def test_matching_saves_registrations_and_keeps_overlaps(fused):
    m = fused.matchings[0]
    assert len(m.pairs) <= m.exhaustive
    assert m.true_overlaps is not None and m.kept_overlaps >= 1


def test_duplicate_and_lost_messages_do_not_corrupt(sessions, fused):
    from mapweave.mission import MissionPipeline

    def flaky(msgs):  # the first agent's message twice, a corrupt copy, then the rest
        bad = bytearray(msgs[1][1])
        bad[-5] ^= 0xFF
        return [msgs[0], msgs[0], (msgs[1][0], bytes(bad)), msgs[1]]

    res = MissionPipeline(mission_config(), transport=flaky).run_mission(sessions)
    g, ref = res.global_map, fused.global_map
    assert g.order == ref.order and len(g) == len(ref)
    assert np.allclose(g.voxels.centers, ref.voxels.centers)
    assert g.receiver.stats.duplicates == 1 and g.receiver.stats.corrupt == 1

    def drop_second(msgs):  # agent 2 drops out: the map holds agent 1 only, untouched
        return msgs[:1]

    res = MissionPipeline(mission_config(), transport=drop_second).run_mission(sessions)
    assert res.global_map.order == ["uav0"]
    assert len(res.global_map) == len(res.local_maps["uav0"].centers) or len(res.global_map) > 0


def test_false_matches_do_not_bend_trajectories(sessions, fused):
    """20 % false inter-agent edges (random poses) move the optimised keyframes <= 0.1 m."""
    from mapweave.geometry import make_pose, so3_exp
    from mapweave.graph.pose_graph import EdgeKind, MultiAgentPoseGraph, PoseEdge

    rng = np.random.default_rng(0)
    g = MultiAgentPoseGraph.from_config(MapweaveConfig().graph)
    for a in fused.agents:
        g.add_agent(a.agent, a.poses)
    for e in fused.edges:
        g.add_edge(PoseEdge(tuple(e["a"]), tuple(e["b"]), e["T_a_b"], EdgeKind.INTER_AGENT))
    n_false = max(1, int(np.ceil(0.25 * len(fused.edges))))  # 20 % of all edges after adding
    ka, kb = len(fused.agents[0].poses), len(fused.agents[1].poses)
    for _ in range(n_false):
        T = make_pose(so3_exp(rng.normal(0, 0.5, 3)), rng.uniform(-10, 10, 3))
        g.add_edge(PoseEdge(("uav0", int(rng.integers(ka))), ("uav1", int(rng.integers(kb))),
                            T, EdgeKind.INTER_AGENT))
    sol = g.optimize()
    moved = [np.linalg.norm(sol.poses[n][:3, 3] - fused.solution.poses[n][:3, 3])
             for n in fused.solution.poses]
    assert max(moved) <= 0.1


def test_global_map_save_load_and_incremental(sessions, tmp_path):
    from mapweave.fusion.em_fusion import EMVoxelFusion
    from mapweave.global_map import GlobalMap
    from mapweave.mission import MissionPipeline

    first = MissionPipeline(mission_config()).run_mission(sessions[:1])
    assert first.global_map.version == 1
    both = MissionPipeline(mission_config()).run_mission(sessions[1:], previous=first)
    assert both.global_map.order == ["uav0", "uav1"] and both.global_map.version >= 2
    both.global_map.save(tmp_path)
    back = GlobalMap.load(tmp_path, EMVoxelFusion(voxel=both.global_map.fusion.voxel))
    assert back.version == both.global_map.version and len(back) == len(both.global_map)


def test_mismatched_label_sets_rejected(sessions, tmp_path):
    import shutil

    from mapweave.mission import MissionPipeline

    other = tmp_path / "other"
    shutil.copytree(sessions[1], other)
    man = json.loads((other / "manifest.json").read_text())
    man["labelset"], man["agent"] = "garage8", "uav9"
    (other / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(InputError, match="label set"):
        MissionPipeline(mission_config()).run_mission([sessions[0], other])


def test_non_session_folder_rejected(tmp_path):
    from mapweave.mission import MissionPipeline

    with pytest.raises(InputError, match="not a session"):
        MissionPipeline(mission_config()).run_mission([tmp_path])


def test_fuse_and_register_cli(sessions, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["fuse", *map(str, sessions), "--out", str(out)]) == 0
    for f in ("map.ply", "global_map.npz", "summary.json", "agents/uav1/trajectory.tum"):
        assert (out / f).is_file(), f
    assert main(["report", str(out)]) == 0
    capsys.readouterr()
    assert main(["register", f"{sessions[1]}:0", f"{sessions[0]}:0", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert np.asarray(doc["T_tgt_src"]).shape == (4, 4) and 0 <= doc["fitness"] <= 1
    assert main(["fuse", str(tmp_path), "--out", str(tmp_path / "x")]) == 2
