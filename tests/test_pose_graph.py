"""Multi-agent pose graph on simulated trajectories with known ground truth.

Ground truth: three agents driving circles of ~20 m radius that overlap (two of them in
opposite directions); odometry is the ground-truth motion with noise (so it drifts); true
inter-agent and loop edges come from the ground-truth relative poses, and 20% false
inter-agent matches (random keyframe pairs with a plausible random transform) are injected.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.config import GraphConfig
from mapweave.geometry import inv, make_pose, pose_distance, se3_exp, so3_exp
from mapweave.graph.pose_graph import EdgeKind, MultiAgentPoseGraph, PoseEdge

N_KF = 150


def circle_trajectory(center, radius, phase, direction, n=N_KF, step=1.0):
    s = phase + direction * np.arange(n) * step / radius
    poses = np.tile(np.eye(4), (n, 1, 1))
    yaw = s + direction * np.pi / 2
    for k in range(n):
        poses[k] = make_pose(
            so3_exp([0, 0, yaw[k]]),
            [
                center[0] + radius * np.cos(s[k]),
                center[1] + radius * np.sin(s[k]),
                0.5 * np.sin(s[k] * 2),
            ],
        )
    return poses


def noisy_odometry(gt, rng, sigma_t=0.01, sigma_r=0.001):
    rel = inv(gt[:-1]) @ gt[1:]
    poses = [np.eye(4)]
    for T in rel:
        noise = se3_exp(np.concatenate([rng.normal(0, sigma_t, 3), rng.normal(0, sigma_r, 3)]))
        poses.append(poses[-1] @ T @ noise)
    return np.stack(poses)


def measured(gt_a, gt_b, rng, sigma_t=0.02, sigma_r=0.002):
    noise = se3_exp(np.concatenate([rng.normal(0, sigma_t, 3), rng.normal(0, sigma_r, 3)]))
    return inv(gt_a) @ gt_b @ noise


@pytest.fixture(scope="module")
def mission():
    rng = np.random.default_rng(42)
    gt = {
        "a": circle_trajectory((0, 0), 20, 0.0, 1),
        "b": circle_trajectory((6, 2), 20, 2.0, -1),
        "c": circle_trajectory((-4, 5), 19, 4.0, 1),
    }
    odom = {k: noisy_odometry(v, rng) for k, v in gt.items()}
    true_edges, false_edges = [], []
    names = list(gt)
    for ia, a in enumerate(names):
        for b in names[ia:]:
            d = np.linalg.norm(gt[a][:, None, :3, 3] - gt[b][None, :, :3, 3], axis=2)
            ii, jj = np.nonzero(d < 2.0)
            keep = np.abs(ii - jj) > 30 if a == b else np.ones(len(ii), bool)
            ii, jj = ii[keep], jj[keep]
            pick = rng.choice(len(ii), size=min(12, len(ii)), replace=False)
            kind = EdgeKind.LOOP if a == b else EdgeKind.INTER_AGENT
            for i, j in zip(ii[pick], jj[pick], strict=True):
                true_edges.append(
                    PoseEdge((a, int(i)), (b, int(j)), measured(gt[a][i], gt[b][j], rng), kind)
                )
    n_inter = sum(e.kind == EdgeKind.INTER_AGENT for e in true_edges)
    for _ in range(int(round(0.25 * n_inter))):  # 20% of all inter-agent edges are false
        a, b = rng.choice(names, size=2, replace=False)
        i, j = rng.integers(0, N_KF, size=2)
        T = make_pose(so3_exp([0, 0, rng.uniform(-np.pi, np.pi)]), rng.uniform(-4, 4, 3))
        false_edges.append(PoseEdge((str(a), int(i)), (str(b), int(j)), T, EdgeKind.INTER_AGENT))
    return gt, odom, true_edges, false_edges


def build(odom, edges, robust="cauchy", agents=("a", "b", "c")):
    g = MultiAgentPoseGraph(robust=robust)
    for name in agents:
        g.add_agent(name, odom[name])
    for e in edges:
        if e.a[0] in agents and e.b[0] in agents:
            g.add_edge(PoseEdge(e.a, e.b, e.T_a_b.copy(), e.kind))
    return g


def max_position_change(r1, r2):
    return max(np.linalg.norm(r1.poses[n][:3, 3] - r2.poses[n][:3, 3]) for n in r1.poses)


def test_false_matches_do_not_bend_the_map(mission):
    gt, odom, true_edges, false_edges = mission
    clean = build(odom, true_edges).optimize()
    dirty = build(odom, true_edges + false_edges).optimize()
    assert clean.unanchored == [] and dirty.unanchored == []
    assert max_position_change(clean, dirty) <= 0.1
    # without a robust kernel the same false matches do bend it: the test is not vacuous
    gauss = build(odom, true_edges + false_edges, robust="none").optimize()
    assert max_position_change(clean, gauss) > 0.5


def test_gnc_also_rejects_false_matches(mission):
    gt, odom, true_edges, false_edges = mission
    clean = build(odom, true_edges).optimize()
    gnc = build(odom, true_edges + false_edges, robust="gnc").optimize()
    assert max_position_change(clean, gnc) <= 0.1


@pytest.mark.parametrize("agent", ["b", "c"])
def test_relative_agent_transforms_recovered(mission, agent):
    gt, odom, true_edges, false_edges = mission
    res = build(odom, true_edges + false_edges).optimize()
    T_true = inv(gt["a"][0]) @ gt[agent][0]  # T_origin_a_origin_agent
    dt, dr = pose_distance(res.T_global_origin[agent], T_true)
    assert dt <= 0.2 and np.rad2deg(dr) <= 1.0


def test_false_edges_flagged_as_outliers(mission):
    gt, odom, true_edges, false_edges = mission
    g = build(odom, true_edges + false_edges)
    res = g.optimize()
    false_ids = {
        i
        for i, e in g.edges.items()
        if any(e.a == f.a and e.b == f.b and np.allclose(e.T_a_b, f.T_a_b) for f in false_edges)
    }
    flagged = set(res.outlier_edges)
    assert len(flagged & false_ids) >= 0.9 * len(false_ids)
    assert len(flagged - false_ids) <= 2


def test_agent_without_inter_agent_edges_is_unanchored(mission):
    gt, odom, true_edges, _ = mission
    edges = [e for e in true_edges if "c" not in (e.a[0], e.b[0]) or e.a[0] == e.b[0]]
    res = build(odom, edges).optimize()
    assert res.unanchored == ["c"]
    assert res.components == [["a", "b"], ["c"]]
    # c stays consistent in its own frame: its first pose is its odometry origin
    assert np.allclose(res.poses[("c", 0)], odom["c"][0], atol=1e-6)


def test_single_false_match_cannot_anchor_an_agent(mission):
    gt, odom, true_edges, false_edges = mission
    edges = [e for e in true_edges if "c" not in (e.a[0], e.b[0]) or e.a[0] == e.b[0]]
    bad = PoseEdge(
        ("a", 3), ("c", 40), make_pose(so3_exp([0, 0, 1.0]), [2, 1, 0]), EdgeKind.INTER_AGENT
    )
    g = build(odom, edges + [bad])
    res = g.optimize()
    assert res.unanchored == ["c"] and len(res.unused_edges) == 1


def test_incremental_agent_matches_batch(mission):
    gt, odom, true_edges, false_edges = mission
    edges = true_edges + false_edges
    g = build(odom, edges, agents=("a", "b"))
    g.optimize()
    g.add_agent("c", odom["c"])
    for e in edges:
        if "c" in (e.a[0], e.b[0]):
            g.add_edge(PoseEdge(e.a, e.b, e.T_a_b.copy(), e.kind))
    incremental = g.optimize()
    batch = build(odom, edges).optimize()
    assert max_position_change(incremental, batch) <= 0.02


def test_edges_can_be_removed_and_bad_input_rejected(mission):
    from mapweave.errors import InputError

    gt, odom, true_edges, _ = mission
    g = build(odom, true_edges)
    inter = [
        i for i, e in g.edges.items() if e.kind == EdgeKind.INTER_AGENT and "c" in (e.a[0], e.b[0])
    ]
    for i in inter:
        g.remove_edge(i)
    assert "c" in g.optimize().unanchored
    with pytest.raises(InputError):
        g.add_edge(PoseEdge(("a", 0), ("z", 0), np.eye(4), EdgeKind.MANUAL))
    with pytest.raises(InputError):
        g.add_agent("d", np.zeros((3, 4)))
    with pytest.raises(InputError):
        MultiAgentPoseGraph.from_config(GraphConfig()).remove_edge(99)


def test_round_trip_through_plain_data(mission):
    import json

    from mapweave.errors import InputError

    gt, odom, true_edges, false_edges = mission
    g = build(odom, true_edges + false_edges)
    g.remove_edge(5)
    data = json.loads(json.dumps(g.to_dict()))
    h = MultiAgentPoseGraph()
    h.load_dict(data)
    assert sorted(h.edges) == sorted(g.edges) and 5 not in h.edges
    assert all(h.edges[i].kind == g.edges[i].kind for i in g.edges)
    r1, r2 = g.optimize(), h.optimize()
    assert max_position_change(r1, r2) < 1e-6
    with pytest.raises(InputError, match="format_version"):
        MultiAgentPoseGraph().load_dict({"format_version": 99})
