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
