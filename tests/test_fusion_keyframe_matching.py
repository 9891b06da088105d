"""Semantic keyframe matching on a simulated street with known overlaps."""

from __future__ import annotations

import numpy as np

from mapweave.config import FusionConfig
from mapweave.fusion.keyframe_matching import KeyframeMatcher, match_keyframes
from mapweave.fusion.registration import LandmarkSet


def street(rng, n_places=40, dim=32):
    """Landmarks along a 400 m street; some shop names repeat (chains), cars look alike."""
    names = rng.normal(size=(25, dim))
    pos, desc, cls = [], [], []
    for p in range(n_places):
        x = p * 10.0
        for _ in range(3):  # shop signs
            pos.append([x + rng.uniform(-4, 4), rng.choice([-8, 8]), 3.0])
            desc.append(names[rng.integers(len(names))])
            cls.append("text")
        pos.append([x + rng.uniform(-4, 4), rng.uniform(-4, 4), 0.5])
        desc.append(np.ones(dim))  # every car has the same class descriptor
        cls.append("object:car")
    desc = np.array(desc) / np.linalg.norm(desc, axis=1, keepdims=True)
    return np.array(pos), desc, np.array(cls)


def observe(world, kf_x, rng, view=12.0):
    pos, desc, cls = world
    out = []
    for x in kf_x:
        seen = np.abs(pos[:, 0] - x) < view
        d = desc[seen] + rng.normal(0, 0.05, desc[seen].shape)
        out.append(LandmarkSet(pos[seen], d, cls[seen]))
    return out


def test_semantic_matching_saves_registrations_and_keeps_true_overlaps():
    rng = np.random.default_rng(0)
    world = street(rng)
    xa = np.arange(0, 400, 5.0)  # agent a drives the whole street
    xb = np.arange(395, 150, -7.0)  # agent b the second half, the other way
    matcher = KeyframeMatcher.from_config(FusionConfig())
    res = matcher.match(observe(world, xa, rng), observe(world, xb, rng))
    true = np.abs(xa[:, None] - xb[None, :]) < 5.0
    found = np.zeros_like(true)
    found[res.pairs[:, 0], res.pairs[:, 1]] = True
    recall = (found & true).sum() / true.sum()
    assert res.exhaustive == len(xa) * len(xb)
    assert res.saved_fraction > 0.8
    assert recall >= 0.9
    assert np.all(np.diff(res.scores) <= 0)


def test_no_landmarks_no_candidates():
    empty = LandmarkSet(np.zeros((0, 3)), np.zeros((0, 4)), [])
    res = match_keyframes([empty, empty], [empty])
    assert len(res.pairs) == 0 and res.exhaustive == 2 and res.saved_fraction == 1.0


# ---------------------------------------------------------------- keyframe gating (paper 000 §3.4)
def _gating_case():
    """Three keyframes of agent a, three of agent b. a0 and b0 hold landmarks and were paired by
    the landmark matcher, as was (a1, b1); a2 and b2 hold none."""
    semantic = np.array([[0, 0], [1, 1]])
    sim = np.array(
        [
            [0.99, 0.50, 0.95],  # a0: top 2 = b0 (0.99), b2 (0.95)
            [0.94, 0.20, 0.91],  # a1: top 2 = b0 (0.94), b2 (0.91)
            [0.97, 0.30, 0.85],  # a2: top 2 = b0 (0.97), b2 (0.85 < 0.9: dropped)
        ]
    )
    has_a = np.array([True, True, False])
    has_b = np.array([True, True, False])
    return semantic, sim, has_a, has_b


def test_place_gate_all_adds_every_keyframes_place_partners():
    from mapweave.fusion.places import candidate_pairs

    semantic, sim, has_a, has_b = _gating_case()
    pairs = candidate_pairs(
        semantic, sim, has_a, has_b, gate="all", per_keyframe=2, min_similarity=0.9
    )
    # semantic first; then place pairs >= 0.9, each keyframe's best partner first (issue 22):
    # (0,0) 0.99 (a repeat), (2,0) 0.97, (1,0) 0.94; then the second best (0,2) 0.95, (1,2) 0.91
    assert pairs.tolist() == [[0, 0], [1, 1], [2, 0], [1, 0], [0, 2], [1, 2]]
    # rank only (the default min_similarity 0): a2's second partner (2,2) 0.85 joins last
    pairs = candidate_pairs(semantic, sim, has_a, has_b, gate="all", per_keyframe=2)
    assert pairs.tolist()[-1] == [2, 2] and len(pairs) == 7


def test_place_gate_without_landmarks_pairs_only_keyframes_lacking_landmarks():
    from mapweave.fusion.places import candidate_pairs

    semantic, sim, has_a, has_b = _gating_case()
    pairs = candidate_pairs(
        semantic, sim, has_a, has_b, gate="without_landmarks", per_keyframe=2, min_similarity=0.9
    )
    # of the place pairs, (0,0) and (1,0) join two keyframes with landmarks: left to the
    # semantic matcher; (2,0), (0,2), (1,2) each have a keyframe without one
    assert pairs.tolist() == [[0, 0], [1, 1], [2, 0], [0, 2], [1, 2]]
    # once b2 holds a landmark too, only a2's pair (2,0) is left to the place descriptor
    has_b = np.array([True, True, True])
    pairs = candidate_pairs(
        semantic, sim, has_a, has_b, gate="without_landmarks", per_keyframe=2, min_similarity=0.9
    )
    assert pairs.tolist() == [[0, 0], [1, 1], [2, 0]]


def test_place_gate_none_registers_the_semantic_pairs_only():
    from mapweave.fusion.places import candidate_pairs

    semantic, sim, has_a, has_b = _gating_case()
    pairs = candidate_pairs(semantic, sim, has_a, has_b, gate="none", per_keyframe=2)
    assert pairs.tolist() == [[0, 0], [1, 1]]
    none = candidate_pairs(np.zeros((0, 2)), sim, has_a, has_b, gate="none")
    assert none.shape == (0, 2)


def test_place_gate_limit_keeps_the_first_pairs_and_rejects_unknown_gates():
    import pytest

    from mapweave.config import MissionConfig
    from mapweave.fusion.places import candidate_pairs

    semantic, sim, has_a, has_b = _gating_case()
    pairs = candidate_pairs(semantic, sim, has_a, has_b, gate="all", per_keyframe=2, limit=3)
    assert pairs.tolist() == [[0, 0], [1, 1], [2, 0]]
    with pytest.raises(ValueError):
        candidate_pairs(semantic, sim, has_a, has_b, gate="semantic")
    with pytest.raises(Exception, match="place_gate"):
        MissionConfig(place_gate="semantic")


def test_mission_place_gate_from_config(tmp_path):
    """The mission's candidate pairs follow ``mission.place_gate``: a0 and b0 share two
    landmarks (the semantic pair), b1 holds an unrelated one, a1 and b2 none."""
    from types import SimpleNamespace

    from mapweave.config import MapweaveConfig
    from mapweave.pipeline.mission import MissionPipeline

    eye = np.eye(4)
    a0 = LandmarkSet(np.zeros((2, 3)), eye[:2], np.array(["text", "text"]))
    b0 = LandmarkSet(np.ones((2, 3)), eye[:2], np.array(["text", "text"]))
    b1 = LandmarkSet(np.zeros((1, 3)), eye[2:3], np.array(["text"]))
    empty = LandmarkSet(np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0, dtype=str))
    la, lb = [a0, empty], [b0, b1, empty]
    # da @ db.T = [[0.95, 0.92, 0.10], [0.20, 0.30, 0.97]]: place pairs >= 0.9, two per
    # keyframe of a: (1,2) 0.97, (0,0) 0.95, (0,1) 0.92
    da = _Places(np.eye(2))
    db = _Places(np.array([[0.95, 0.20], [0.92, 0.30], [0.10, 0.97]]))
    agent = SimpleNamespace(input_path=tmp_path / "bag", session=None)  # no ground truth
    a, b = SimpleNamespace(agent="a", **vars(agent)), SimpleNamespace(agent="b", **vars(agent))
    expected = {
        "all": [[0, 0], [1, 2], [0, 1]],
        "without_landmarks": [[0, 0], [1, 2]],  # (0,1): both hold landmarks, none shared
        "none": [[0, 0]],
    }
    for gate, pairs in expected.items():
        cfg = MapweaveConfig(mission={"place_gate": gate, "place_min_similarity": 0.9})
        pm = MissionPipeline(cfg, perception=False)._match_pair(a, b, da, db, la, lb)
        assert pm.pairs.tolist() == pairs, gate
        assert pm.semantic == 1 and pm.exhaustive == 6 and pm.true_overlaps is None


class _Places:
    """Stands for :class:`mapweave.fusion.places.PlaceDescriptors`: rows whose dot products
    are the geometric similarity."""

    def __init__(self, rows: np.ndarray) -> None:
        self.rows = rows

    def __len__(self) -> int:
        return len(self.rows)

    def similarity(self, other: _Places) -> dict[str, np.ndarray]:
        return {"geometry": self.rows @ other.rows.T}
