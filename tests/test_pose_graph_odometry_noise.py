"""Per-edge odometry noise from degeneracy diagnostics (hand-computed covariances) and its
effect in the pose graph (a known vertical error absorbed by the degenerate stretch)."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.geometry import make_pose, so3_exp
from mapweave.graph.odometry_noise import odometry_covariances, weak_axis
from mapweave.graph.pose_graph import EdgeKind, MultiAgentPoseGraph, PoseEdge


def straight_line(n=3, step=5.0, yaw=0.0):
    R = so3_exp([0.0, 0.0, yaw])
    return np.array([make_pose(R, [k * step, 0.0, 2.0]) for k in range(n)])


def test_weak_axis_ignores_signs_and_nans():
    d = np.array([[0, 0, 1.0], [0, 0, -1.0], [np.nan] * 3, [0.1, 0, 0.995]])
    a = weak_axis(d)
    assert abs(abs(a[2]) - 1.0) < 0.01
    assert weak_axis(np.zeros((0, 3))) is None


def test_covariances_hand_computed():
    # keyframes at scans 0, 10, 20; scans 13..17 degenerate along world z; a keyframe frame
    # yawed by 90 degrees (z stays z)
    poses = straight_line(yaw=np.pi / 2)
    frames = np.array([0, 10, 20])
    deg = np.zeros(21, bool)
    deg[13:18] = True
    weak = np.full((21, 3), np.nan)
    weak[deg] = [0.0, 0.0, -1.0]
    C = odometry_covariances(poses, frames, deg, weak, sigma_t=0.01, sigma_r=0.001, sigma_weak=0.02)
    assert C.shape == (2, 6, 6)
    np.testing.assert_allclose(C[0], np.diag([1e-6] * 3 + [1e-4] * 3))
    expected = np.diag([1e-6] * 3 + [1e-4, 1e-4, 1e-4 + 5 * 0.02**2])
    np.testing.assert_allclose(C[1], expected, atol=1e-12)


def test_weak_axis_rotated_into_the_edge_frame_and_isotropic_without_directions():
    poses = straight_line(yaw=np.pi / 2)  # keyframe x axis = world y
    frames = np.array([0, 4, 8])
    deg = np.zeros(9, bool)
    deg[1:5] = True  # all four scans of the first edge
    weak = np.tile([0.0, 1.0, 0.0], (9, 1))  # world y -> keyframe x
    C = odometry_covariances(poses, frames, deg, weak, sigma_t=0.01, sigma_r=0.001, sigma_weak=0.1)
    np.testing.assert_allclose(np.diag(C[0])[3:], [1e-4 + 0.04, 1e-4, 1e-4], atol=1e-12)
    C = odometry_covariances(poses, frames, deg, None, sigma_t=0.01, sigma_r=0.001, sigma_weak=0.1)
    np.testing.assert_allclose(np.diag(C[0])[3:], [1e-4 + 0.04] * 3, atol=1e-12)
    with pytest.raises(InputError):
        odometry_covariances(poses, frames[:2], deg, None, sigma_t=1, sigma_r=1, sigma_weak=1)


def _solve(covariances):
    """Three keyframes 5 m apart; a trusted loop edge says keyframe 2 is 0.1 m higher
    relative to keyframe 0 than the odometry does."""
    odo = straight_line()
    g = MultiAgentPoseGraph(odom_sigma_t=0.01, odom_sigma_r=0.001)
    g.add_agent("a", odo, covariances=covariances)
    T02 = np.linalg.inv(odo[0]) @ odo[2]
    T02[2, 3] += 0.1
    g.add_edge(PoseEdge(("a", 0), ("a", 2), T02, EdgeKind.MANUAL, 0.001, 0.0001))
    sol = g.optimize()
    return odo, sol, g


def test_degenerate_edge_takes_the_vertical_correction():
    base = np.diag([1e-6] * 3 + [1e-4] * 3)
    loose = base.copy()
    loose[5, 5] += 0.05**2  # second edge's z degenerate
    odo, sol, g = _solve(np.stack([base, loose]))
    z1 = sol.poses[("a", 1)][2, 3] - odo[1][2, 3]
    z2 = sol.poses[("a", 2)][2, 3] - odo[2][2, 3]
    assert abs(z2 - 0.1) < 0.005
    # share of the 0.1 m the well-constrained first edge takes: 1e-4 / (2e-4 + 0.0025) ~ 4%
    assert abs(z1) < 0.01
    # the same with equal noise: each edge takes half
    odo, sol, _ = _solve(None)
    assert abs(sol.poses[("a", 1)][2, 3] - odo[1][2, 3] - 0.05) < 0.005


def test_covariance_round_trips_through_plain_data():
    base = np.diag([1e-6] * 3 + [1e-4] * 3)
    _, sol, g = _solve(np.stack([base, base * 2]))
    h = MultiAgentPoseGraph(odom_sigma_t=0.01, odom_sigma_r=0.001)
    h.load_dict(g.to_dict())
    np.testing.assert_allclose(h.edges[1].covariance, base * 2)
    sol2 = h.optimize()
    np.testing.assert_allclose(sol2.poses[("a", 2)], sol.poses[("a", 2)], atol=1e-6)
    bad = g.to_dict()
    bad["edges"][0]["covariance"] = (-base).tolist()
    with pytest.raises(InputError):
        MultiAgentPoseGraph().load_dict(bad)
    with pytest.raises(InputError):
        MultiAgentPoseGraph().add_agent("a", straight_line(), covariances=np.zeros((1, 6, 6)))


def _agent_with_diagnostics(tmp_path, frames_json):
    import json

    from mapweave.pipeline.local_map import LocalMap
    from mapweave.pipeline.session import Session

    doc = {"format": "mapweave.diagnostics", "format_version": 1, "frames": frames_json}
    (tmp_path / "diagnostics.json").write_text(json.dumps(doc))
    session = Session(tmp_path, {}, None, None)  # only its path is read here
    return LocalMap("a", tmp_path, "test", None, [], [0, 1, 2], None, [], [], {}, session=session)


def test_session_diagnostics_read_back(tmp_path):
    frames = [
        {"degenerate": False, "weak_direction": None},
        {"degenerate": True, "weak_direction": [0.0, 0.0, 1.0]},
        {"degenerate": False, "weak_direction": None},
    ]
    flags, weak, init = _agent_with_diagnostics(tmp_path, frames).degeneracy()
    assert not init.any()
    np.testing.assert_array_equal(flags, [False, True, False])
    np.testing.assert_array_equal(weak[1], [0, 0, 1])
    assert np.isnan(weak[0]).all()
    old = [{"degenerate": False, "mode": "init"}, {"degenerate": True}, {"degenerate": False}]
    flags, weak, init = _agent_with_diagnostics(tmp_path, old).degeneracy()
    assert weak is None and flags.tolist() == [False, True, False]
    assert init.tolist() == [True, False, False]
    with pytest.raises(InputError):
        _agent_with_diagnostics(tmp_path, [{"mode": "lio"}]).degeneracy()


def test_startup_edge_keeps_the_loose_sigmas():
    poses = straight_line()
    frames = np.array([0, 10, 20])
    startup = np.zeros(21, bool)
    startup[0] = True
    C = odometry_covariances(
        poses,
        frames,
        np.zeros(21, bool),
        None,
        sigma_t=0.01,
        sigma_r=0.001,
        sigma_weak=0.005,
        startup=startup,
        startup_sigmas=(0.05, 0.005),
    )
    np.testing.assert_allclose(C[0], np.diag([0.005**2] * 3 + [0.05**2] * 3))
    np.testing.assert_allclose(C[1], np.diag([1e-6] * 3 + [1e-4] * 3))
