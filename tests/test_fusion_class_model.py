"""Eq. (19) of paper 004 in the class model of the local maps' eq. (9) (issue 24 item 6).

Hand-computed values of both forms, the model reached from config, and the property that makes
one model consistent: fusing two local maps is the map one agent would have built from both
maps' observations (the ground truth here is a third SemanticVoxelMap fed every observation).
"""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.config import FusionConfig
from mapweave.errors import InputError
from mapweave.fusion.em_fusion import EMVoxelFusion, VoxelMapArrays, fuse_class_probs
from mapweave.geometry import make_pose
from mapweave.mapping import SemanticVoxelMap

C19 = 19


def car_at(p: float, C: int = C19, car: int = 2) -> np.ndarray:
    """One voxel row: ``p`` for the car class, the rest spread evenly over the others."""
    q = np.full((1, C), (1.0 - p) / (C - 1), dtype=np.float32)
    q[0, car] = p
    return q


def test_two_agents_at_car_06_categorical_0976_binary_0855():
    q = car_at(0.6)
    # categorical: 0.6^2 / (0.6^2 + 18 (0.4/18)^2) = 0.36 / 0.368889
    cat = fuse_class_probs(q, q, model="categorical")
    assert cat[0, 2] == pytest.approx(0.36 / (0.36 + 18 * (0.4 / 18) ** 2), abs=1e-5)
    assert cat[0, 2] == pytest.approx(0.976, abs=5e-4)
    # binary, eq. (19) per class with prior 1/19 (odds 1/18): car odds 1.5^2 * 18 = 40.5 ->
    # 0.975904; others (0.022222 / 0.977778)^2 * 18 = 0.0092975 -> 0.0092119; renormalised
    # 0.975904 / (0.975904 + 18 * 0.0092119) = 0.85477
    binary = fuse_class_probs(q, q, model="binary")
    assert binary[0, 2] == pytest.approx(0.85477, abs=1e-4)
    assert binary[0, 2] == pytest.approx(0.855, abs=5e-4)
    for out in (cat, binary):
        assert out.sum() == pytest.approx(1.0, abs=1e-5)
        assert out.argmax() == 2


def test_three_classes_by_hand_and_the_model_can_change_the_label():
    a = np.array([[0.5, 0.3, 0.2]], np.float32)
    b = np.array([[0.2, 0.5, 0.3]], np.float32)
    # categorical: (0.10, 0.15, 0.06) / 0.31
    np.testing.assert_allclose(
        fuse_class_probs(a, b, model="categorical")[0],
        [0.10 / 0.31, 0.15 / 0.31, 0.06 / 0.31],
        atol=1e-5,
    )
    # binary, prior odds 1/2: odds products / (1/2) = (0.5, 6/7, 0.2142857) -> p = o / (1 + o)
    p = np.array([0.5 / 1.5, (6 / 7) / (13 / 7), (3 / 14) / (17 / 14)])
    np.testing.assert_allclose(fuse_class_probs(a, b, model="binary")[0], p / p.sum(), atol=1e-5)
    # (0.4, 0.5, 0.1) with (0.2, 0.1, 0.7): categorical (0.08, 0.05, 0.07) / 0.2 -> class 0;
    # binary odds products / (1/2) = (1/3, 2/9, 0.518519) -> p (0.25, 0.181818, 0.341463) -> class 2
    a = np.array([[0.4, 0.5, 0.1]], np.float32)
    b = np.array([[0.2, 0.1, 0.7]], np.float32)
    np.testing.assert_allclose(
        fuse_class_probs(a, b, model="categorical")[0], [0.4, 0.25, 0.35], atol=1e-5
    )
    p = np.array([0.25, 2 / 11, 14 / 41])
    np.testing.assert_allclose(fuse_class_probs(a, b, model="binary")[0], p / p.sum(), atol=1e-5)


@pytest.mark.parametrize("model", ["categorical", "binary"])
def test_a_side_without_evidence_leaves_the_other(model):
    q = car_at(0.6)
    flat = np.full((1, C19), 1 / C19, np.float32)
    np.testing.assert_allclose(fuse_class_probs(q, flat, model=model), q, atol=1e-6)
    np.testing.assert_allclose(fuse_class_probs(flat, flat, model=model), flat, atol=1e-7)


def test_class_model_from_config_follows_the_local_maps():
    f = EMVoxelFusion.from_config(FusionConfig(), semantic_model="binary")
    assert f.class_model == "binary"
    assert EMVoxelFusion.from_config(FusionConfig()).class_model == "categorical"
    forced = FusionConfig(class_fusion="binary")
    assert EMVoxelFusion.from_config(forced, semantic_model="categorical").class_model == "binary"
    with pytest.raises(InputError, match="class_model"):
        EMVoxelFusion(class_model="dirichlet")
    with pytest.raises(ValueError):
        FusionConfig(class_fusion="dirichlet")


ORIGIN = make_pose(t=[0.5, 0.5, 0.5])  # sensor in the centre of voxel (0, 0, 0), 1 m grid
PT = np.array([[5.0, 0.0, 0.0]])  # a hit in voxel (5, 0, 0)


def _maps(model: str, observations: list[list[np.ndarray]]) -> list[VoxelMapArrays]:
    """Voxel (5, 0, 0) of one map per list of class likelihoods, each observed in turn."""
    out = []
    for obs in observations:
        m = SemanticVoxelMap(1.0, obs[0].shape[1], semantic_model=model)
        for z in obs:
            m.integrate(PT, ORIGIN, z)
        _, q = m.lookup(PT + 0.5)
        out.append(VoxelMapArrays(q.centers, q.occupancy, q.probabilities))
    return out


def _fuse(a: VoxelMapArrays, b: VoxelMapArrays, model: str) -> np.ndarray:
    fused, s = EMVoxelFusion(voxel=1.0, align=False, class_model=model).fuse(a, b, np.eye(4))
    assert s.matched == 1 and len(fused) == 1
    return fused.class_probs[0]


@pytest.mark.parametrize(("model", "want"), [("categorical", 0.97590), ("binary", 0.85477)])
def test_one_model_fuses_two_agents_into_what_one_agent_maps(model, want):
    """Two agents at car 0.6, one agent seeing car 0.6 twice: the same number under one model."""
    z = car_at(0.6)
    a, b, both = _maps(model, [[z], [z], [z, z]])
    assert both.class_probs[0, 2] == pytest.approx(want, abs=2e-3)
    np.testing.assert_allclose(_fuse(a, b, model), both.class_probs[0], atol=2e-3)


def test_mixed_models_fuse_two_agents_below_what_one_agent_maps():
    """Before issue 24: categorical local maps, binary eq. (19) in fusion: 0.855 fused where
    one agent making both observations holds 0.976."""
    z = car_at(0.6)
    a, b, both = _maps("categorical", [[z], [z], [z, z]])
    assert both.class_probs[0, 2] == pytest.approx(0.976, abs=2e-3)
    assert _fuse(a, b, "binary")[2] == pytest.approx(0.855, abs=2e-3)


Z = [
    np.array([[0.6, 0.3, 0.1]], np.float32),
    np.array([[0.5, 0.2, 0.3]], np.float32),
    np.array([[0.2, 0.3, 0.5]], np.float32),
]


def test_categorical_fusion_of_several_observations_is_exact():
    a, b, both = _maps("categorical", [Z[:1], Z[1:], Z])
    # (0.6 * 0.5 * 0.2, 0.3 * 0.2 * 0.3, 0.1 * 0.3 * 0.5) = (0.06, 0.018, 0.015) / 0.093
    want = [0.06 / 0.093, 0.018 / 0.093, 0.015 / 0.093]
    np.testing.assert_allclose(both.class_probs[0], want, atol=2e-3)
    np.testing.assert_allclose(_fuse(a, b, "categorical"), want, atol=2e-3)


def test_binary_fusion_of_several_observations_is_approximate():
    """The documented approximation of the binary form: a map with several observations
    carries its renormalised distribution, not the per-class posteriors, so eq. (19) on it
    differs a little from one map that made every observation (same label)."""
    a, b, both = _maps("binary", [Z[:1], Z[1:], Z])
    p0 = 1 / 3
    p = np.full(3, p0)
    for z in Z:  # eq. (9) as printed, per class
        p = 1.0 / (1.0 + (1 - z[0]) / z[0] * (1 - p) / p * p0 / (1 - p0))
    np.testing.assert_allclose(both.class_probs[0], p / p.sum(), atol=2e-3)
    fused = _fuse(a, b, "binary")
    assert fused.argmax() == 0
    assert np.abs(fused - both.class_probs[0]).max() < 0.02


@pytest.mark.parametrize("model", ["categorical", "binary"])
def test_submaps_combined_in_a_cell_in_the_same_model(model):
    q1, q2 = car_at(0.6), car_at(0.6)
    m = VoxelMapArrays(
        np.array([[0.05, 0.05, 0.05], [0.15, 0.15, 0.15]]), [0.9, 0.9], np.vstack([q1, q2])
    )
    out = EMVoxelFusion(voxel=0.2, class_model=model).to_lattice(m, np.eye(4), combine=True)
    assert len(out) == 1
    np.testing.assert_allclose(out.class_probs, fuse_class_probs(q1, q2, model=model), atol=1e-5)
