"""Viewpoint weighting of eq. (9) (mapping.semantic_view_angle_deg, issue 16 item 4): repeated
views from nearly the same viewpoint add evidence in proportion to the angle between them."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.mapping.voxel_map import SemanticVoxelMap

C = 4
VOXEL_POINT = np.array([[10.05, 0.05, 0.05]])  # one point, inside voxel (50, 0, 0) of 0.2 m
CENTRE = np.array([10.1, 0.1, 0.1])
Z = np.array([[0.6, 0.2, 0.1, 0.1]], np.float32)


def _view_from(angle_deg: float) -> np.ndarray:
    """A sensor pose 10 m from the voxel centre, ``angle_deg`` around it (about z)."""
    a = np.deg2rad(angle_deg)
    T = np.eye(4)
    T[:3, 3] = CENTRE + 10.0 * np.array([-np.cos(a), np.sin(a), 0.0])
    return T


def _observe(m: SemanticVoxelMap, angles) -> np.ndarray:
    for a in angles:
        T = _view_from(a)
        m.integrate(VOXEL_POINT - T[:3, 3], T, Z)
    q = m.voxels()
    return q.probabilities[q.labels >= 0][0]


def _expected(total_weight: float) -> np.ndarray:
    """Categorical eq. (9) with uniform prior: p ∝ z^W, W the summed weights (by hand)."""
    e = Z[0].astype(np.float64) ** total_weight
    return e / e.sum()


def test_off_every_view_counts_fully():
    p = _observe(SemanticVoxelMap(0.2, C), [0, 0, 0, 0])
    np.testing.assert_allclose(p, _expected(4.0), atol=2e-3)


def test_hovering_adds_nothing_after_the_first_view():
    p = _observe(SemanticVoxelMap(0.2, C, semantic_view_angle_deg=10.0), [0, 0, 0, 0])
    np.testing.assert_allclose(p, _expected(1.0), atol=2e-3)


def test_evidence_grows_with_the_angle_swept():
    # views at 0, 5, 10, 40 deg with a 10 deg scale: weights 1, 0.5, 0.5, 1 -> 3
    p = _observe(SemanticVoxelMap(0.2, C, semantic_view_angle_deg=10.0), [0, 5, 10, 40])
    np.testing.assert_allclose(p, _expected(3.0), atol=2e-3)


def test_label_only_updates_are_weighted_too():
    m = SemanticVoxelMap(0.2, C, semantic_view_angle_deg=20.0)
    _observe(m, [0])
    for a in (2, 4):  # class evidence alone (pipeline.label_every): 0.1 each
        T = _view_from(a)
        m.label(VOXEL_POINT - T[:3, 3], T, Z)
    q = m.voxels()
    np.testing.assert_allclose(q.probabilities[q.labels >= 0][0], _expected(1.2), atol=2e-3)


def test_viewpoints_are_not_saved_and_a_loaded_map_starts_afresh():
    m = SemanticVoxelMap(0.2, C, semantic_view_angle_deg=10.0)
    _observe(m, [0])
    m2 = SemanticVoxelMap(0.2, C, semantic_view_angle_deg=10.0)
    m2.load_state(**m.state())
    p = _observe(m2, [0])  # same viewpoint, but the loaded map has no viewpoint: full weight
    np.testing.assert_allclose(p, _expected(2.0), atol=2e-3)


def test_bad_angle():
    with pytest.raises(InputError, match="semantic_view_angle_deg"):
        SemanticVoxelMap(0.2, C, semantic_view_angle_deg=-1.0)


@pytest.mark.parametrize("angle", [0.0, 5.0])
def test_fusion_corrects_a_mistake_repeated_from_one_viewpoint_only_with_the_weighting(angle):
    """Agent A hovers and sees a voxel 12 times as class 1 (one mistake repeated from the same
    place: correlated errors); agent B flies past and sees it 4 times from 10 deg apart as the
    true class 0, each view equally confident. Eq. (9)'s plain product lets A's repeated view
    win the fused map; weighted by the viewpoint angle, A's 12 views count as one and B's 4
    as 4, and fusion corrects A (truth by construction)."""
    from mapweave.fusion.em_fusion import EMVoxelFusion, VoxelMapArrays

    wrong = np.array([[0.3, 0.5, 0.1, 0.1]], np.float32)
    right = np.array([[0.5, 0.3, 0.1, 0.1]], np.float32)
    maps = []
    for z, angles in ((wrong, [0] * 12), (right, [0, 10, 20, 30])):
        m = SemanticVoxelMap(0.2, C, semantic_view_angle_deg=angle)
        for a in angles:
            T = _view_from(a)
            m.integrate(VOXEL_POINT - T[:3, 3], T, z)
        maps.append(VoxelMapArrays.from_voxels(m.occupied()))
    fused, _ = EMVoxelFusion(voxel=0.2, iterations=0).fuse(maps[0], maps[1], np.eye(4))
    i = int(np.argmin(np.linalg.norm(fused.centers - CENTRE, axis=1)))
    assert maps[0].labels[0] == 1 and maps[1].labels[0] == 0
    assert fused.labels[i] == (0 if angle > 0 else 1)
