"""Inter-agent edge refinement on local submaps, against the simulator's known poses.

Two agents fly MAIN ST of the urban canyon in opposite directions; their Mid-360 sweeps are
simulated at known poses (hovering, so no deskew is involved). A single sweep there sees
vertical facades and little ground: GICP on two single sweeps has weak directions, the merged
neighbouring sweeps do not.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.fusion.cloud import CloudRefiner
from mapweave.fusion.keyframe_registration import SubmapRefinement
from mapweave.fusion.registration import RegistrationResult
from mapweave.geometry import inv, make_pose, pose_distance, so3_exp, transform_points

A_X = (40.0, 44.0, 48.0)  # agent a heading east along y = 0
B_X = (54.0, 50.0, 46.0)  # agent b heading west along y = -2


def _pose(x: float, y: float, yaw: float) -> np.ndarray:
    return make_pose(so3_exp([0.0, 0.0, yaw]), [x, y, 8.0])


@pytest.fixture(scope="module")
def street():
    """Known lidar poses and simulated sweeps (sensor frame) of both agents."""
    from mapweave.sim.lidar import lidar_model, simulate_sweep
    from mapweave.sim.scenarios import build_scene

    world = build_scene("urban-canyon", 0).world
    model = lidar_model("mid360")
    rng = np.random.default_rng(0)
    out = {}
    for name, xs, y, yaw in (("a", A_X, 0.0, 0.0), ("b", B_X, -2.0, np.pi)):
        poses = [_pose(x, y, yaw) for x in xs]
        clouds = []
        for k, T in enumerate(poses):
            hover = lambda t, T=T: np.repeat(T[None], len(t), 0)  # noqa: E731
            sw = simulate_sweep(world, model, hover, 0, k, rng)
            clouds.append(sw["points"].astype(np.float64))
        out[name] = (poses, clouds)
    return out


def _local(poses, clouds, k: int) -> np.ndarray:
    """Sweeps of all keyframes placed in keyframe k's frame by the (here exact) poses."""
    return np.concatenate(
        [transform_points(inv(poses[k]) @ T, c) for T, c in zip(poses, clouds, strict=True)]
    )


def _first(T: np.ndarray) -> RegistrationResult:
    return RegistrationResult(T, 0.5, 0.2, 100, True, "fpfh+gicp", {})


def test_submap_refinement_recovers_the_true_relative_pose(street):
    (pa, ca), (pb, cb) = street["a"], street["b"]
    T_true = inv(pa[1]) @ pb[1]
    # a first registration off by decimetres along the street and half a degree of yaw
    T0 = T_true @ make_pose(so3_exp([0.0, 0.0, np.deg2rad(0.5)]), [0.4, 0.1, 0.15])
    ref = SubmapRefinement(CloudRefiner(0.25, 1.0, 0.5, 0.45, 0.3))
    res = ref.refine(_local(pb, cb, 1), _local(pa, ca, 1), _first(T0))
    assert res.accepted and res.info["refined"] and res.method == "fpfh+gicp+submap"
    dt, dr = pose_distance(res.T_tgt_src, T_true)
    assert dt < 0.02 and np.rad2deg(dr) < 0.05, (dt, np.rad2deg(dr))
    assert res.fitness > 0.6


def test_submap_refinement_keeps_a_false_first_registration(street):
    """A first result far from the truth (another intersection) is not 'refined' into
    anything: the fitness or the shift test fails and the first result comes back flagged."""
    (pa, ca), (pb, cb) = street["a"], street["b"]
    T_true = inv(pa[1]) @ pb[1]
    T_bad = T_true @ make_pose(so3_exp([0.0, 0.0, np.pi / 2]), [20.0, 5.0, 0.0])
    ref = SubmapRefinement(CloudRefiner(0.25, 1.0, 0.5, 0.45, 0.3))
    res = ref.refine(_local(pb, cb, 1), _local(pa, ca, 1), _first(T_bad))
    assert res.info["refined"] is False
    np.testing.assert_array_equal(res.T_tgt_src, T_bad)


def test_local_cloud_merges_neighbours_by_odometry_and_never_keyframe_zero():
    from pathlib import Path

    from mapweave.pipeline.local_map import LocalMap
    from mapweave.types import Keyframe, Scan

    poses = np.stack([make_pose(np.eye(3), [2.0 * k, 0.0, 0.0]) for k in range(4)])
    kfs = [  # one point per keyframe, at its own origin
        Keyframe(k, 0.0, poses[k], scan=Scan(0.0, np.zeros((1, 3), np.float32))) for k in range(4)
    ]
    a = LocalMap("x", Path("x"), "test", None, kfs, list(np.arange(4) * 10), None, [], [], {})
    np.testing.assert_allclose(a.local_cloud(2, 1), [[-2.0, 0, 0], [0, 0, 0], [2.0, 0, 0]])
    np.testing.assert_allclose(a.local_cloud(1, 1), [[0, 0, 0], [2.0, 0, 0]])  # no kf 0
    np.testing.assert_allclose(a.local_cloud(0, 2), [[0, 0, 0]])  # kf 0 alone
