"""Place descriptors, ranked candidate pairs, verified edges (issue 22), on hand-built clouds.

The clouds are built here (a ground plane, walls and boxes at known places), so the ground
truth of every check is the construction: the same place seen after a yaw turn, from another
height, with a quarter of the points, or a different place."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.fusion.keyframe_registration import verify_edges
from mapweave.fusion.places import SOURCES, place_descriptors, ranked_candidates
from mapweave.geometry import inv, make_pose, so3_exp


def _place(seed: int, n: int = 20_000) -> np.ndarray:
    """A street-like cloud around the sensor at the origin: ground at z = 0, two facades of
    random heights with gaps, a few boxes (all positions from ``seed``)."""
    rng = np.random.default_rng(seed)
    pts = [np.c_[rng.uniform(-35, 35, (n, 2)), rng.normal(0, 0.02, n)]]
    for side in (-1, 1):
        y0 = side * rng.uniform(6, 14)
        for x0 in np.arange(-35, 35, 5.0):
            if rng.random() < 0.25:
                continue  # a gap between buildings
            h = rng.uniform(3, 18)
            m = int(300 * h)
            pts.append(np.c_[rng.uniform(x0, x0 + 5, m), np.full(m, y0), rng.uniform(0, h, m)])
    for _ in range(8):
        c, s = rng.uniform(-25, 25, 2), rng.uniform(0.5, 3, 3)
        m = 600
        pts.append(
            np.c_[c + rng.uniform(-s[0], s[0], (m, 2)) * [1, s[1] / s[0]], rng.uniform(0, s[2], m)]
        )
    return np.concatenate(pts)


def _seen_from(p: np.ndarray, yaw: float, height: float) -> np.ndarray:
    """``p`` in the frame of a sensor turned by ``yaw`` and ``height`` m above the origin."""
    T = make_pose(so3_exp(np.array([0.0, 0.0, yaw])), [0.0, 0.0, height])
    return (p - T[:3, 3]) @ T[:3, :3]


def test_descriptor_ignores_yaw_sensor_height_and_density():
    """The same place after a 73-degree turn, from 1.8 m and from 9 m up, with a quarter of the
    points, scores near 1 against itself and above every other place; the ring keys do not
    depend on the sensor height at all (heights count from each cell's own ground)."""
    base = _place(0)
    rng = np.random.default_rng(5)
    same = [
        _seen_from(base, np.deg2rad(73.0), 1.8),
        _seen_from(base, np.deg2rad(-140.0), 9.0),
        _seen_from(base[rng.random(len(base)) < 0.25], 0.0, 0.0),
    ]
    others = [_place(s) for s in (1, 2, 3)]
    d = place_descriptors([base, *same, *others], [None] * 7, 0)
    sim = d.similarity(d)["geometry"][0]
    assert np.all(sim[1:4] > 0.9), sim
    assert sim[1:4].min() > sim[4:].max() + 0.02, sim
    # a height change (a whole number of thinning voxels) leaves every part unchanged
    up = place_descriptors([base + [0, 0, 8.0]], [None], 0)  # 20 thinning voxels
    assert np.allclose(up.ring_height, d.ring_height[:1]) and np.allclose(up.context, d.context[:1])


def test_missing_classes_do_not_cap_the_geometric_similarity():
    """Before issue 22 the class histogram shared the unit vector with the ring key, so a
    keyframe without classes scored at most 0.5 (against a 0.9 threshold): now the geometry
    is the same with or without classes, and ``semantics`` exists only where both have them."""
    base = _place(0)
    turned = _seen_from(base, 1.0, 2.0)
    labels = np.array([0, 0, 1, 2, 2, 2])
    bare = place_descriptors([base, turned], [None, None], 3)
    rich = place_descriptors([base, turned], [labels, labels], 3)
    sb, sr = bare.similarity(bare), rich.similarity(rich)
    assert np.allclose(sb["geometry"], sr["geometry"]) and sb["geometry"][0, 1] > 0.9
    assert np.all(np.isnan(sb["semantics"]))
    assert sr["semantics"][0, 1] == pytest.approx(0.5 * (sr["geometry"][0, 1] + 1.0))
    assert np.linalg.norm(rich.classes[0]) == pytest.approx(1.0)


def test_ranked_candidates_attribute_sources_rank_and_bound():
    """Landmark pairs first, then each keyframe's best partner from every source (semantics
    before geometry), then the second best; a pair is counted for the first source that
    proposed it; the bound cuts the list."""
    lm = np.array([[0, 0]])
    geo = np.array([[0.9, 0.2, 0.1], [0.3, 0.8, 0.7], [0.1, 0.6, 0.95]])
    sem = np.full((3, 3), np.nan)
    sem[1, 2] = 0.99  # only a1 and b2 carry classes
    has = np.zeros(3, bool)
    c = ranked_candidates(lm, {"semantics": sem, "geometry": geo}, has, has, per_keyframe=2)
    # rank 0: (1,2) semantics 0.99, geometry (2,2) 0.95, (0,0) 0.9 (a repeat), (1,1) 0.8;
    # rank 1: geometry (1,2) (a repeat), (2,1) 0.6, (0,1) 0.2
    assert c.pairs.tolist() == [[0, 0], [1, 2], [2, 2], [1, 1], [2, 1], [0, 1]]
    assert c.sources.tolist() == ["landmarks", "semantics", *["geometry"] * 4]
    assert c.by_source() == {"landmarks": 1, "semantics": 1, "geometry": 4}
    assert list(c.by_source()) == list(SOURCES)
    cut = ranked_candidates(lm, {"geometry": geo}, has, has, per_keyframe=2, limit=3)
    assert cut.pairs.tolist() == [[0, 0], [2, 2], [1, 1]]
    # one keyframe of a against four of b: every keyframe of b gets its partner
    one = ranked_candidates(
        np.zeros((0, 2)),
        {"geometry": np.array([[0.1, 0.5, 0.3, 0.9]])},
        has[:1],
        np.zeros(4, bool),
        per_keyframe=1,
    )
    assert one.pairs.tolist() == [[0, 3], [0, 1], [0, 2], [0, 0]]
    assert ranked_candidates(lm, {"geometry": geo}, has, has, gate="none").pairs.tolist() == [
        [0, 0]
    ]


def _edge(i, j, T_a_b, fitness=0.6, inliers=12):
    return {"a": ["a", i], "b": ["b", j], "T_a_b": T_a_b, "fitness": fitness, "inliers": inliers}


def test_verify_edges_by_agreement_or_evidence():
    """Agent b's origin sits at X in a's frame. Two edges of different keyframe pairs that place
    it within 10 cm / 1 deg verify each other; a third, 30 cm off, is verified only by its own
    strong evidence; a fourth, 30 cm off the other way with few inliers, is not verified."""
    rng = np.random.default_rng(0)
    X = make_pose(so3_exp(np.array([0.0, 0.0, 1.2])), [5.0, -3.0, 1.0])
    pa = np.array(
        [make_pose(so3_exp(rng.normal(0, 0.3, 3)), rng.normal(0, 10, 3)) for _ in range(4)]
    )
    pb = np.array(
        [make_pose(so3_exp(rng.normal(0, 0.3, 3)), rng.normal(0, 10, 3)) for _ in range(4)]
    )

    def true_edge(i, j, off=(0.0, 0.0, 0.0)):  # keyframe j of b in keyframe i of a, b off
        return inv(pa[i]) @ make_pose(np.eye(3), off) @ X @ pb[j]

    edges = [
        _edge(0, 0, true_edge(0, 0)),
        _edge(1, 2, true_edge(1, 2, (0.05, 0, 0))),
        _edge(2, 1, true_edge(2, 1, (0.3, 0, 0)), fitness=0.95, inliers=60),
        _edge(3, 3, true_edge(3, 3, (0, -0.3, 0)), fitness=0.95, inliers=10),
    ]
    n = verify_edges(edges, pa, pb, min_fitness=0.9, min_inliers=40)
    assert [e["verified"] for e in edges] == ["agreement", "agreement", "evidence", None]
    assert n == 3
    # an unverified edge 2 m off every verified one is a conflict (left out of the graph)
    edges.append(_edge(0, 3, true_edge(0, 3, (2.0, 0, 0))))
    assert verify_edges(edges, pa, pb, min_fitness=0.9, min_inliers=40) == 3
    assert edges[-1]["verified"] == "conflict" and edges[3]["verified"] is None
    alone = [_edge(0, 0, true_edge(0, 0))]
    assert verify_edges(alone, pa, pb) == 0 and alone[0]["verified"] is None


def test_a_verified_edge_anchors_an_agent_alone():
    """The pose graph attaches an agent by ``min_support`` agreeing edges; a verified edge
    counts as ``min_support`` on its own, an unverified one does not."""
    from mapweave.graph.pose_graph import EdgeKind, MultiAgentPoseGraph, PoseEdge

    poses = np.array([make_pose(np.eye(3), [k, 0, 0]) for k in range(3)])
    X = make_pose(so3_exp(np.array([0.0, 0.0, 0.5])), [2.0, 1.0, 0.0])
    for verified, anchored in ((False, False), (True, True)):
        g = MultiAgentPoseGraph(min_support=2)
        g.add_agent("a", poses)
        g.add_agent("b", poses)
        T_a_b = inv(poses[1]) @ X @ poses[2]
        g.add_edge(PoseEdge(("a", 1), ("b", 2), T_a_b, EdgeKind.INTER_AGENT, verified=verified))
        sol = g.optimize()
        assert (sol.unanchored == []) == anchored
        if anchored:
            assert np.allclose(sol.T_global_origin["b"], X, atol=1e-6)
            assert g.to_dict()["edges"][-1]["verified"] is True


def test_unanchored_reasons_name_what_stopped_the_agent():
    from mapweave.pipeline.mission import PairMatching, unanchored_reasons

    none = PairMatching("a", "b", np.zeros((0, 2), int), 4, 0)
    tried = PairMatching("a", "c", np.array([[0, 0], [1, 1]]), 4, 0, registered=2)
    lone = PairMatching("a", "d", np.array([[0, 0]]), 4, 0, registered=1, accepted=1)
    edge = {"a": ["a", 0], "b": ["d", 0], "verified": None}
    best = {("a", "c"): {"fitness": 0.31, "inliers": 4}}
    why = unanchored_reasons(["b", "c", "d"], [none, tried, lone], [edge], best)
    assert why["b"] == "no candidate keyframe pairs"
    assert why["c"].startswith("2 registered, none accepted (best fitness 0.31, 4 feature")
    assert why["d"].startswith("1 accepted edges, none verified")
    assert tried.as_dict()["candidates_by"] == {"landmarks": 0, "semantics": 0, "geometry": 0}
