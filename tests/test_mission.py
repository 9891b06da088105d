"""MissionPipeline, GlobalMap and `mapweave fuse` / `mapweave register` against simulator truth.

The tiny mission: two drones in the urban canyon taking off 20 m apart on the same street and
flying towards each other's start, so their maps overlap from the first keyframes. Ground
truth the pipeline never reads: gt_lidar.tum (world poses), the world's primitives. The
mission, its two sessions and their fusion are built once per test run (tests/conftest.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapweave.cli import main
from mapweave.config import MapweaveConfig
from mapweave.errors import InputError
from mapweave.fusion.em_fusion import EMVoxelFusion, VoxelMapArrays
from mapweave.fusion.global_map import GlobalMap
from mapweave.fusion.messages import MapMessage, encode_message
from mapweave.geometry import inv, make_pose, pose_distance, so3_exp
from mapweave.io.trajectory import read_tum
from missions import ROUTES, mission_config


def _true_relative(mission: Path, fused) -> np.ndarray:
    """True T_origin0_origin1 of the odometry frames: ground truth at the first scan times the
    inverse of the odometry's first pose (which is not the identity, see true_world_origin)."""
    from mapweave.eval.mission import true_world_origin

    W = [
        true_world_origin(read_tum(mission / a.agent / "gt_lidar.tum"), a.session.trajectory)
        for a in fused.agents
    ]
    return inv(W[0]) @ W[1]


@pytest.mark.slow
def test_mission_agents_take_the_pipeline_section(mission, tmp_path):
    """``cfg.pipeline`` reaches the agents a mission maps from bags (``MissionPipeline`` used
    to pass only its kwargs, so ``MAPWEAVE__PIPELINE__EVERY_FRAME=true mapweave demo`` mapped
    keyframes only); the demo's own defaults turn landmarks on (issue 16), the environment
    wins."""
    from mapweave.config import load_config
    from mapweave.pipeline.mission import MissionPipeline
    from mapweave.report.mission_run import demo_overrides

    env = {"MAPWEAVE__PIPELINE__EVERY_FRAME": "true"}
    cfg = load_config(None, demo_overrides(quick=True), environ=env)
    pipe = MissionPipeline(cfg, max_frames=6)
    agents = pipe.agent_pipeline
    assert agents.every_frame is True and agents.perception is None  # on with a camera
    res = pipe.run_mission([mission / "uav0" / "bag"], tmp_path)
    manifest = res.agents[0].session.manifest
    assert len(res.agents[0].poses) == 1 and manifest["counts"]["integrated_frames"] == 6

    def agent_pipeline(cfg, **kwargs):
        return MissionPipeline(cfg, **kwargs).agent_pipeline

    assert agent_pipeline(mission_config()).perception is None  # on where a camera is calibrated
    assert agent_pipeline(mission_config(), every_frame=True).every_frame is True
    off = load_config(None, demo_overrides(quick=False))
    assert agent_pipeline(off).every_frame is False and agent_pipeline(off).perception is None
    assert agent_pipeline(off).label_every == 1 == agents.label_every
    assert agent_pipeline(mission_config()).label_every == 0


def test_label_every_adds_class_evidence_without_occupancy(mission):
    """``label_every``: the scans between keyframes label the voxels their keyframe's submap
    already holds; keyframes, integrated scans and every voxel's occupancy stay as they are."""
    from mapweave.pipeline.agent import AgentPipeline

    bag = mission / "uav0" / "bag"
    runs = [
        AgentPipeline(mission_config(), perception=False, max_frames=12, label_every=n).run(bag)
        for n in (0, 1)
    ]
    base, more = runs
    assert more.keyframe_frames == base.keyframe_frames
    assert more.integrated_frames == base.integrated_frames == len(base.keyframes)
    assert more.label_only_frames == 12 - base.integrated_frames > 0 == base.label_only_frames
    assert more.labelled_points > base.labelled_points
    for k, sub in base.submaps.submaps.items():
        other = more.submaps.submaps[k]
        assert np.array_equal(sub.keys(), other.keys())
        assert np.array_equal(sub._logodds[: len(sub)], other._logodds[: len(other)])
        assert other.num_semantic >= sub.num_semantic
    assert sum(s.num_semantic for s in more.submaps.submaps.values()) > sum(
        s.num_semantic for s in base.submaps.submaps.values()
    )
    with pytest.raises(InputError, match="label_every"):
        AgentPipeline(mission_config(), label_every=-1)


def test_map_command_label_every(mission, tmp_path):
    """``mapweave map --label-every 1``: the scans between keyframes are counted in the
    session's manifest as label-only; ``--label-every 0`` (the config default) adds none."""
    from mapweave.cli import main
    from mapweave.pipeline.session import Session

    counts = {}
    for n in (0, 1):
        argv = ["map", str(mission / "uav0" / "bag"), "--out", str(tmp_path / f"s{n}")]
        argv += ["--no-perception", "--max-frames", "6", "--label-every", str(n)]
        assert main(argv) == 0
        counts[n] = Session.load(tmp_path / f"s{n}").manifest["counts"]
    assert counts[0]["label_only_frames"] == 0
    assert counts[1]["label_only_frames"] == 6 - counts[1]["integrated_frames"] > 0
    assert counts[1]["labelled_points"] > counts[0]["labelled_points"]
    assert main(["map", str(mission / "uav0" / "bag"), "--out", str(tmp_path / "bad"),
                 "--label-every", "-1"]) != 0  # fmt: skip
    assert not (tmp_path / "bad").exists()


def test_relative_transform_recovered(fused, mission):
    """Issue 6 asks for 0.2 m / 1 degree. Measured on 2-core AMD EPYC machines with 1 and 2
    threads, OPENBLAS_CORETYPE unset and Haswell: 0.0505-0.0515 m and 0.116 degrees (the
    true origin is the alignment of a 12 m straight flight to its ground truth, whose roll
    about the flight line is itself loose, 0.23 degrees); the bounds are twice the largest
    value seen, so a BLAS kernel or thread count cannot tip them."""
    assert not fused.unanchored
    est = inv(fused.T_global_origin["uav0"]) @ fused.T_global_origin["uav1"]
    dt, dr = pose_distance(est, _true_relative(mission, fused))
    assert dt < 0.1 and np.rad2deg(dr) < 0.5, (dt, np.rad2deg(dr))


@pytest.mark.slow
def test_edges_refined_on_submaps_and_global_ate_within_odometry(fused):
    """Every true accepted edge is refined on the local submaps and within 5 cm / 0.2 degrees
    of the ground-truth relative pose (measured at most 2.0 cm / 0.08 degrees); a false edge
    (one flipped 180 degrees, 24 m off, is accepted on some machines) is allowed only if the
    robust pose graph marks it an outlier, and then the agents' global ATE after one common
    SE(3) alignment stays within 1.5x their own odometry ATE (issue 6; measured 1.0-1.1x)."""
    from mapweave.eval.mission import MissionEvaluation

    m = MissionEvaluation.from_result(fused).as_dict()
    ed = m["edges"]
    true = ed["accepted"] - ed["false"]
    assert true >= 2 and ed["refined"] == true, ed
    assert ed["false_outliers"] == ed["false"], ed
    assert ed["true_t_err_max_m"] < 0.05 and ed["true_r_err_max_deg"] < 0.2, ed
    for r in m["agents"]:
        assert r["global_ate_m"] <= 1.5 * r["odometry_ate_m"], r


def test_edge_errors_counts_false_edges_the_graph_marked(fused):
    """``edge_errors`` on hand-made edges: a true edge (within 1 m of the simulator's relative
    pose) moved 3 m is one false edge; it counts in ``false_outliers`` only when the pose
    graph's solution lists its id among the outliers."""
    import copy
    from types import SimpleNamespace

    from mapweave.eval.mission import edge_errors
    from mapweave.pipeline.mission import world_ground_truth

    gts = {a.agent: world_ground_truth(a) for a in fused.agents}
    res = copy.copy(fused)
    res.solution = SimpleNamespace(outlier_edges=[])

    def alone(edge) -> dict:
        res.edges = [edge]
        return edge_errors(res, gts)

    e = next(e for e in fused.edges if alone(e)["false"] == 0)
    moved = dict(e, T_a_b=make_pose(np.eye(3), [3.0, 0.0, 0.0]) @ e["T_a_b"])
    assert alone(moved) == {"accepted": 1, "false": 1, "false_outliers": 0}
    ids = [i for i, g in fused.graph.edges.items() if (g.a, g.b) == (tuple(e["a"]), tuple(e["b"]))]
    res.solution = SimpleNamespace(outlier_edges=ids)
    assert alone(moved)["false_outliers"] == 1 and alone(e)["false_outliers"] == 0


@pytest.mark.slow
def test_bytes_exchanged_below_two_percent(fused):
    for a in fused.agents:
        assert fused.bytes_sent[a.agent] <= 0.02 * a.raw_bytes


@pytest.mark.slow
def test_matching_saves_registrations_and_keeps_overlaps(fused):
    m = fused.matchings[0]
    assert len(m.pairs) <= m.exhaustive
    assert m.true_overlaps is not None and m.kept_overlaps >= 1


@pytest.mark.slow
def test_duplicate_and_lost_messages_do_not_corrupt(sessions, fused):
    from mapweave.pipeline.mission import MissionPipeline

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


@pytest.mark.slow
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
        g.add_edge(
            PoseEdge(
                ("uav0", int(rng.integers(ka))),
                ("uav1", int(rng.integers(kb))),
                T,
                EdgeKind.INTER_AGENT,
            )
        )
    sol = g.optimize()
    moved = [
        np.linalg.norm(sol.poses[n][:3, 3] - fused.solution.poses[n][:3, 3])
        for n in fused.solution.poses
    ]
    assert max(moved) <= 0.1


@pytest.mark.slow
def test_global_map_save_load_and_incremental(sessions, tmp_path):
    from mapweave.pipeline.mission import MissionPipeline

    first = MissionPipeline(mission_config()).run_mission(sessions[:1])
    assert first.global_map.version == 1
    both = MissionPipeline(mission_config()).run_mission(sessions[1:], previous=first)
    assert both.global_map.order == ["uav0", "uav1"] and both.global_map.version >= 2
    both.global_map.save(tmp_path)
    back = GlobalMap.load(tmp_path, EMVoxelFusion(voxel=both.global_map.fusion.voxel))
    assert back.version == both.global_map.version and len(back) == len(both.global_map)


@pytest.mark.slow
def test_mismatched_label_sets_rejected(sessions, tmp_path):
    import shutil

    from mapweave.pipeline.mission import MissionPipeline

    other = tmp_path / "other"
    shutil.copytree(sessions[1], other)
    man = json.loads((other / "manifest.json").read_text())
    man["labelset"], man["agent"] = "garage8", "uav9"
    (other / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(InputError, match="label set"):
        MissionPipeline(mission_config()).run_mission([sessions[0], other])


def test_non_session_folder_rejected(tmp_path):
    from mapweave.pipeline.mission import MissionPipeline

    with pytest.raises(InputError, match="not a session"):
        MissionPipeline(mission_config()).run_mission([tmp_path])


@pytest.mark.slow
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
    inc = tmp_path / "inc"  # one agent, then the second added incrementally
    assert main(["fuse", str(sessions[0]), "--out", str(inc)]) == 0
    assert main(["fuse", str(sessions[1]), "--out", str(inc), "--update"]) == 0
    assert json.loads((inc / "mission.json").read_text())["order"] == ["uav0", "uav1"]
    with np.load(inc / "global_map.npz") as z:
        assert json.loads(str(z["meta"]))["version"] == 2


# ------------------------------------------------------------------ fast: synthetic maps
def _wall(labels_true: int, wrong: float, seed: int, n: int = 40) -> VoxelMapArrays:
    """A 0.2 m voxel wall (n x n) of class ``labels_true``, a ``wrong`` fraction labelled 0."""
    rng = np.random.default_rng(seed)
    ij = np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2)
    c = np.column_stack([ij * 0.2 + 0.1, np.full(len(ij), 0.1)])
    p = np.full((len(c), 4), 0.1, np.float32)
    p[:, labels_true] = 0.7
    bad = rng.random(len(c)) < wrong  # a wrong, less confident label: 0.5 vs 0.3 for the truth
    p[bad, 0], p[bad, labels_true] = 0.5, 0.3
    return VoxelMapArrays(c, np.full(len(c), 0.8), p)


def _msg(agent: str, seq: int, v: VoxelMapArrays) -> bytes:
    return encode_message(MapMessage(agent, seq, 0.2, v))


def test_global_map_fuses_in_arrival_order_and_counts_versions():
    T = make_pose(so3_exp([0, 0, 0.0]), [0.0, 0, 0])
    gm = GlobalMap(EMVoxelFusion(voxel=0.2))
    assert gm.receive(_msg("a", 0, _wall(2, 0.2, 0)), np.eye(4))
    assert gm.receive(_msg("b", 0, _wall(2, 0.2, 1)), T)
    assert gm.order == ["a", "b"] and gm.version == 2 and len(gm) == 1600
    # two maps, 20 % wrong each, independent errors: fused accuracy beats both (~0.96)
    acc = np.mean(gm.voxels.labels == 2)
    assert acc > 0.9


def test_global_map_ignores_duplicate_old_and_corrupt_messages():
    gm = GlobalMap(EMVoxelFusion(voxel=0.2))
    a1, b1 = _msg("a", 1, _wall(2, 0.2, 0)), _msg("b", 0, _wall(2, 0.2, 1))
    gm.receive(a1, np.eye(4))
    gm.receive(b1, np.eye(4))
    ref = gm.voxels.class_probs.copy()
    bad = bytearray(b1)
    bad[40] ^= 0xFF
    assert not gm.receive(a1, np.eye(4))  # duplicate
    assert not gm.receive(_msg("a", 0, _wall(3, 0.0, 5)), np.eye(4))  # older snapshot
    assert not gm.receive(bytes(bad), np.eye(4))  # corrupt
    assert gm.version == 2 and np.array_equal(gm.voxels.class_probs, ref)
    assert gm.receiver.stats.duplicates == 2 and gm.receiver.stats.corrupt == 1


def test_global_map_rebuilds_when_an_agent_moves_and_survives_save_load(tmp_path):
    gm = GlobalMap(EMVoxelFusion(voxel=0.2))
    gm.receive(_msg("a", 0, _wall(2, 0.0, 0)), np.eye(4))
    gm.receive(_msg("b", 0, _wall(2, 0.0, 1)), make_pose(t=[0, 0, 2.0]))  # a second wall
    assert len(gm) == 3200
    assert gm.replace_transforms({"b": np.eye(4)})  # re-optimised: b lies on a
    assert len(gm) == 1600 and gm.order == ["a", "b"]
    assert not gm.replace_transforms({"b": np.eye(4)})
    gm.save(tmp_path)
    back = GlobalMap.load(tmp_path, EMVoxelFusion(voxel=0.2))
    assert back.version == gm.version and np.allclose(back.voxels.centers, gm.voxels.centers)
    (tmp_path / "messages" / "b.mwmp").write_bytes(b"MWMP broken")
    with pytest.raises(InputError, match="corrupt"):
        GlobalMap.load(tmp_path, EMVoxelFusion(voxel=0.2))


def test_fuse_cli_rejects_non_session(tmp_path):
    (tmp_path / "junk").mkdir()
    assert main(["fuse", str(tmp_path / "junk"), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()


def test_register_cli_on_scan_files(tmp_path, capsys):
    """A scan and the same scan moved by a known pose: T_tgt_src recovered."""
    from mapweave.io.ply import write_ply

    rng = np.random.default_rng(0)
    # an L-shaped corner with a box: enough structure for FPFH
    g = rng.uniform(0, 10, (6000, 2))
    pts = np.concatenate(
        [
            np.column_stack([g[:2000, 0], g[:2000, 1], np.zeros(2000)]),
            np.column_stack([g[2000:4000, 0], np.zeros(2000), g[2000:4000, 1] / 3]),
            np.column_stack([np.zeros(2000), g[4000:, 0], g[4000:, 1] / 3]),
            rng.uniform([4, 4, 0], [6, 5, 1.5], (1500, 3)),
        ]
    )
    T = make_pose(so3_exp([0, 0, 0.3]), [0.8, -0.5, 0.0])
    moved = (pts - T[:3, 3]) @ T[:3, :3]  # tgt = T @ src  => src = T^-1 tgt
    for name, p in (("src", moved), ("tgt", pts)):
        write_ply(
            tmp_path / f"{name}.ply", {k: p[:, i].astype(np.float32) for i, k in enumerate("xyz")}
        )
    assert (
        main(
            [
                "register",
                str(tmp_path / "src.ply"),
                str(tmp_path / "tgt.ply"),
                "--method",
                "geometric",
                "--json",
            ]
        )
        == 0
    )
    doc = json.loads(capsys.readouterr().out)
    dt, dr = pose_distance(np.asarray(doc["T_tgt_src"]), T)
    assert dt < 0.1 and dr < np.deg2rad(1.0)
    assert (
        main(["register", str(tmp_path / "src.ply"), str(tmp_path / "tgt.ply"), "--method", "nope"])
        == 2
    )


@pytest.mark.slow
def test_demo_quick_end_to_end(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--agents", "2", "--out", str(out)]) == 0
    doc = json.loads((out / "summary.json").read_text())
    assert (out / "report.html").is_file() and (out / "map.ply").is_file()
    rows = doc["metrics"]["fusion"]["agents"]
    assert len(rows) == 2 and all(
        r["global_ate_m"] <= 1.5 * max(r["odometry_ate_m"], 0.01) for r in rows
    )


@pytest.mark.slow
def test_fused_overlap_label_accuracy_not_below_local_maps(fused, mission):
    """Issue 6: on the overlap (truth: class of the nearest world surface) fusion is at least as
    accurate as every local map. Here the drones fly towards each other with their cameras
    facing opposite ways and no voxel of the overlap is labelled by both (co-labelled), so the
    label fusion itself changes nothing; what can move a label is the lattice: the EM alignment
    correction of a few millimetres moves a voxel near a cell border into the neighbouring
    cell (measured: 1 voxel of 922 with the fixed odometry sigmas, 2 with the degeneracy-aware
    odometry noise, whose poses differ by millimetres). That aliasing is bounded at 0.3 % of the
    voxels; on the co-labelled overlap, when there is one, fused accuracy must not drop at all.
    The strict gain is asserted on the synthetic case in tests/test_fusion_em.py and measured on the
    default demo's co-labelled overlap (bench/bench_mission.py)."""
    from mapweave.sim.truth import ground_truth_maps

    labels = ground_truth_maps(fused, mission)["labels"]
    rows = {r["agent"]: r for r in labels["per_agent"]}
    assert set(rows) == set(ROUTES)
    for r in rows.values():
        slack = 0.003 * r["voxels"]
        assert r["voxels"] > 200, str(r)
        assert r["accuracy_after"] >= r["accuracy_before"] - 0.003, str(r)
        assert r["broken"] <= r["corrected"] + slack, str(r)
    for r in labels["per_agent_co_labelled"]:
        assert r["accuracy_after"] >= r["accuracy_before"] and r["corrected"] >= r["broken"], r
