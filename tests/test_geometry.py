"""Property tests for the SE(3)/SO(3) helpers and Umeyama alignment."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mapweave import geometry as g
from mapweave.errors import InputError

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)
rotvec = arrays(np.float64, 3, elements=st.floats(-3.0, 3.0))


def pose(w, t):
    return g.make_pose(g.so3_exp(w), t)


@given(rotvec, vec3, rotvec, vec3, rotvec, vec3)
def test_compose_is_associative_and_inverse_cancels(w1, t1, w2, t2, w3, t3):
    A, B, C = pose(w1, t1), pose(w2, t2), pose(w3, t3)
    np.testing.assert_allclose((A @ B) @ C, A @ (B @ C), atol=1e-9)
    np.testing.assert_allclose(g.inv(A) @ A, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(g.inv(A @ B), g.inv(B) @ g.inv(A), atol=1e-9)


@given(rotvec, vec3)
def test_inverse_matches_general_inverse(w, t):
    T = pose(w, t)
    np.testing.assert_allclose(g.inv(T), np.linalg.inv(T), atol=1e-9)


@given(arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_quaternion_round_trip(q):
    q = q / np.linalg.norm(q)
    q2 = g.matrix_to_quat(g.quat_to_matrix(q))
    # q and -q are the same rotation
    assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-9


@given(
    arrays(np.float64, 6, elements=st.floats(-2.5, 2.5)).filter(
        lambda xi: np.linalg.norm(xi[3:]) < np.pi - 1e-3
    )
)
def test_se3_exp_log_round_trip(xi):
    """log is the inverse of exp inside the principal range (angle < pi)."""
    np.testing.assert_allclose(g.se3_log(g.se3_exp(xi)), xi, atol=1e-7)


@settings(max_examples=50)
@given(rotvec, vec3, st.integers(3, 60), st.integers(0, 2**31 - 1))
def test_umeyama_recovers_random_transform(w, t, n, seed):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(n, 3)) * 5
    T = pose(w, t)
    dst = g.transform_points(T, src)
    if np.linalg.matrix_rank(src - src.mean(0)) < 3:
        return
    T_est, s = g.umeyama(src, dst)
    np.testing.assert_allclose(T_est, T, atol=1e-6)
    assert s == 1.0


def test_umeyama_with_scale_and_weights_ignores_zero_weight_outliers():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(30, 3))
    T = pose(np.array([0.1, -0.4, 0.7]), np.array([1.0, 2.0, -3.0]))
    dst = 2.5 * src @ T[:3, :3].T + T[:3, 3]
    dst[:5] += 100.0  # outliers, weighted out
    w = np.ones(30)
    w[:5] = 0
    T_est, s = g.umeyama(src, dst, weights=w, with_scale=True)
    assert s == pytest.approx(2.5, rel=1e-9)
    np.testing.assert_allclose(T_est, T, atol=1e-9)


def test_umeyama_rejects_too_few_points():
    with pytest.raises(InputError, match="at least 3"):
        g.umeyama(np.zeros((2, 3)), np.zeros((2, 3)))


def test_interpolation_hits_midpoint():
    T0 = np.eye(4)
    T1 = pose(np.array([0, 0, np.pi / 2]), np.array([2.0, 0, 0]))
    mid = g.interpolate_poses(np.array([0.0, 1.0]), np.stack([T0, T1]), 0.5)
    np.testing.assert_allclose(mid[:3, 3], [1.0, 0, 0], atol=1e-12)
    assert g.rotation_angle(mid[:3, :3]) == pytest.approx(np.pi / 4)
    # clamped outside the range
    np.testing.assert_allclose(
        g.interpolate_poses(np.array([0.0, 1.0]), np.stack([T0, T1]), 5.0), T1, atol=1e-12
    )


def test_projection_pinhole_hand_computed():
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    uv, z = g.project_points(K, np.array([[1.0, 2.0, 4.0], [0, 0, -1.0]]))
    np.testing.assert_allclose(uv[0], [75.0, 90.0])
    assert z[0] == 4.0 and np.isnan(uv[1]).all()


def test_bad_quaternion_is_clear_error():
    with pytest.raises(InputError, match="quaternion"):
        g.quat_to_matrix(np.zeros(4))
