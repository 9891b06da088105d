"""Incremental pose graph (ISAM2) against the batch LM solve and the simulated ground truth.

Ground truth: agents driving 1.5 laps of a 15 m circle (so the second half lap revisits the
first); odometry is the true motion with noise, loop and inter-agent edges are true relative
poses with noise. Edges are added one at a time as the browser app and a live server add them;
after each, the incremental solution must equal a fresh batch solve of the same graph.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.geometry import inv, make_pose, se3_exp, so3_exp
from mapweave.graph.incremental import IncrementalPoseGraph
from mapweave.graph.pose_graph import EdgeKind, MultiAgentPoseGraph, PoseEdge

N = 140  # 1.5 laps of 1 m steps on a 15 m circle


def lap_truth(phase: float, n: int = N, radius: float = 15.0) -> np.ndarray:
    s = phase + np.arange(n) / radius
    return np.stack(
        [
            make_pose(
                so3_exp([0, 0, sk + np.pi / 2]), [radius * np.cos(sk), radius * np.sin(sk), 0]
            )
            for sk in s
        ]
    )


def noisy(T: np.ndarray, rng, st: float, sr: float) -> np.ndarray:
    return T @ se3_exp(np.r_[rng.normal(0, st, 3), rng.normal(0, sr, 3)])


def odometry(gt: np.ndarray, rng) -> np.ndarray:
    out = [np.eye(4)]
    for T in inv(gt[:-1]) @ gt[1:]:
        out.append(out[-1] @ noisy(T, rng, 0.02, 0.004))
    return np.stack(out)


def loop_edges(gt: np.ndarray, rng, agent: str = "a") -> list[PoseEdge]:
    """True revisits: keyframe k of the second half lap against its twin on the first lap."""
    lap = int(round(2 * np.pi * 15.0))
    return [
        PoseEdge(
            (agent, k + lap),
            (agent, k),
            noisy(inv(gt[k + lap]) @ gt[k], rng, 0.02, 0.002),
            EdgeKind.LOOP,
        )
        for k in range(0, N - lap, 10)
    ]


def batch_of(g: MultiAgentPoseGraph) -> dict:
    b = MultiAgentPoseGraph(robust=g.robust, min_support=g.min_support)
    b.load_dict(g.to_dict())
    return b.optimize().poses


#: incremental vs batch: both stop short of the exact optimum (LM at a relative error
#: decrease of 1e-5, ISAM2 likewise or after ``max_updates``); with a Cauchy kernel on these
#: loops they end up to 4 mm / 0.013 deg apart (seed 7): the bound is 5x that, still far
#: below the loops' corrections (metres)
TOL_T, TOL_R = 0.02, 0.002


def max_diff(p: dict, q: dict) -> tuple[float, float]:
    dt = max(np.linalg.norm(p[k][:3, 3] - q[k][:3, 3]) for k in p)
    dr = max(np.linalg.norm(p[k][:3, :3] - q[k][:3, :3]) for k in p)
    return dt, dr


def ate(poses: dict, gt: np.ndarray, agent: str = "a") -> float:
    return float(
        np.sqrt(
            np.mean(
                [np.sum((poses[(agent, k)][:3, 3] - gt[k][:3, 3]) ** 2) for k in range(len(gt))]
            )
        )
    )


@pytest.fixture(scope="module")
def lap():
    rng = np.random.default_rng(7)
    gt = lap_truth(0.0)
    gt = inv(gt[0]) @ gt  # the first keyframe is the origin, as the graph anchors it
    return gt, odometry(gt, rng), loop_edges(gt, rng)


@pytest.mark.parametrize("robust", ["cauchy", "none"])
def test_edges_one_by_one_equal_batch(lap, robust):
    gt, odom, loops = lap
    g = IncrementalPoseGraph(robust=robust)
    g.add_agent("a", odom)
    g.optimize()
    assert g.last_solver == "batch"  # the first solve
    for e in loops:
        g.add_edge(e)
        res = g.optimize()
        assert g.last_solver == "incremental"
        dt, dr = max_diff(res.poses, batch_of(g))
        assert dt < TOL_T and dr < TOL_R, (dt, dr)
    # the loops correct the drift against the ground truth
    odo = {("a", k): T for k, T in enumerate(odom)}
    assert ate(res.poses, gt) < 0.5 * ate(odo, gt)
    assert not res.outlier_edges


def test_remove_edge_equals_batch_without_it(lap):
    gt, odom, loops = lap
    g = IncrementalPoseGraph()
    g.add_agent("a", odom)
    ids = [g.add_edge(e) for e in loops]
    g.optimize()
    g.remove_edge(ids[-1])
    res = g.optimize()
    assert g.last_solver == "incremental"
    assert ids[-1] not in g.edges
    dt, _ = max_diff(res.poses, batch_of(g))
    assert dt < TOL_T


def test_second_agent_attached_incrementally(lap):
    """A second agent arrives later with inter-agent edges (true relative poses): it attaches
    to the first agent's frame without a batch solve, and matches batch."""
    gt, odom, loops = lap
    rng = np.random.default_rng(3)
    gt_b = inv(lap_truth(0.0)[0]) @ lap_truth(0.6)  # the same circle, 9 m further on
    g = IncrementalPoseGraph()
    g.add_agent("a", odom)
    for e in loops:
        g.add_edge(e)
    g.optimize()
    g.add_agent("b", odometry(gt_b, rng))
    for k in range(0, 60, 15):  # b's keyframe k is where a was at k + 9
        T = noisy(inv(gt[k + 9]) @ gt_b[k], rng, 0.02, 0.002)
        g.add_edge(PoseEdge(("a", k + 9), ("b", k), T, EdgeKind.INTER_AGENT))
    res = g.optimize()
    assert g.last_solver == "incremental"
    assert res.unanchored == []
    dt, _ = max_diff(res.poses, batch_of(g))
    assert dt < TOL_T
    assert ate(res.poses, gt_b, "b") < 0.5


def test_unanchored_component_joining_falls_back_to_batch(lap):
    gt, odom, _ = lap
    rng = np.random.default_rng(5)
    g = IncrementalPoseGraph()
    g.add_agent("a", odom)
    g.add_agent("b", odometry(gt, rng))
    res = g.optimize()
    assert res.unanchored == ["b"]
    res = g.optimize()  # nothing changed: incremental, still unanchored
    assert g.last_solver == "incremental" and res.unanchored == ["b"]
    for k in (10, 40):
        g.add_edge(
            PoseEdge(
                ("a", k),
                ("b", k),
                noisy(np.eye(4), rng, 0.01, 0.001),
                EdgeKind.INTER_AGENT,
                verified=True,
            )
        )
    res = g.optimize()
    assert g.last_solver == "batch"  # b's poses change frame: re-initialised by batch
    assert res.unanchored == []
    dt, _ = max_diff(res.poses, batch_of(g))
    assert dt < TOL_T


def test_gnc_always_batch(lap):
    _, odom, loops = lap
    g = IncrementalPoseGraph(robust="gnc")
    g.add_agent("a", odom)
    g.optimize()
    g.add_edge(loops[0])
    g.optimize()
    assert g.last_solver == "batch"


def test_node_without_constraints_falls_back_to_batch(lap):
    """The app may remove an odometry edge: the nodes after it lose their only link, which
    batch LM's damping solves and Gauss-Newton (ISAM2) cannot; the solve is then batch."""
    _, odom, loops = lap
    g = IncrementalPoseGraph()
    ids = g.add_agent("a", odom[:30])
    g.optimize()
    g.remove_edge(ids[-1])  # the last keyframe is now unconstrained
    res = g.optimize()
    assert g.last_solver == "batch"
    assert len(res.poses) == 30
    g.add_edge(PoseEdge(("a", 28), ("a", 29), inv(odom[28]) @ odom[29], EdgeKind.ODOMETRY))
    res = g.optimize()  # constrained again: ISAM2 restarts from the next batch solve
    dt, _ = max_diff(res.poses, batch_of(g))
    assert dt < TOL_T


def test_pickled_graph_solves_by_batch_then_incrementally(lap):
    """A mission result holding the graph is pickled (test fixtures, the live server's
    state): the ISAM2 state stays behind, the copy re-solves by batch, then goes on."""
    import pickle

    _, odom, loops = lap
    g = IncrementalPoseGraph()
    g.add_agent("a", odom)
    g.add_edge(loops[0])
    g.optimize()
    h = pickle.loads(pickle.dumps(g))
    h.add_edge(loops[1])
    h.optimize()
    assert h.last_solver == "batch"
    h.add_edge(loops[2])
    res = h.optimize()
    assert h.last_solver == "incremental"
    dt, _ = max_diff(res.poses, batch_of(h))
    assert dt < TOL_T
