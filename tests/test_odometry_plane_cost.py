"""The odometry filter's point-to-plane registration cost (mapweave.odometry.plane_cost)."""

from __future__ import annotations

import numpy as np
import pytest
import small_gicp

from mapweave.geometry import make_pose, skew, so3_exp
from mapweave.odometry import plane_cost
from mapweave.odometry.local_map import LocalMap
from mapweave.sim import analytic_odometry as sy
from mapweave.types import Scan


def _cloud(points: np.ndarray) -> small_gicp.PointCloud:
    c, _ = small_gicp.preprocess_points(
        np.asarray(points, float), downsampling_resolution=0.5, num_neighbors=10
    )
    return c


@pytest.fixture(scope="module")
def room():
    msgs, gt = sy.sequence(sy.room_world(), sy.loop_motion(), 4, imu=False)
    scans = [m for m in msgs if isinstance(m, Scan)]
    return scans, gt


def _voxel_normal(points: np.ndarray) -> np.ndarray:
    """Normal of a point set by an SVD plane fit (independent of small_gicp)."""
    return np.linalg.svd(points - points.mean(0))[2][-1]


def test_plane_cost_matches_a_hand_computed_point_to_plane_sum(room):
    """H and b equal sum J^T M J and J^T M r with M = n n^T / (n^T C n + eps) (tangent_variance
    inf), n the voxel normal and C the voxel covariance, computed here in numpy (eigh)."""
    scans, gt = room
    m = LocalMap(0.5, 3.0, 30, 1.0, 1, cost="plane")
    for k in range(3):
        m.insert(_cloud(scans[k].points), gt.poses[k])
    src = _cloud(scans[3].points)
    T = gt.poses[3] @ make_pose(so3_exp(np.array([0.01, -0.02, 0.015])), [0.05, -0.04, 0.03])
    lin = m.linearize(src, T)
    snap = plane_cost.MapSnapshot(m.fine, m.voxel)
    p = plane_cost.cloud_points(src)
    q = p @ T[:3, :3].T + T[:3, 3]
    keys = plane_cost.voxel_keys(np.floor(q / m.voxel))
    j = np.clip(np.searchsorted(snap.keys, keys), 0, len(snap.keys) - 1)
    r = snap.means[j] - q
    ok = (snap.keys[j] == keys) & (np.einsum("ij,ij->i", r, r) <= 1.0)
    assert lin.inliers == ok.sum() > 1000
    # voxel normals: dominant eigenvector of I - C (C = mean of regularised covariances)
    C = snap.covs[j[ok]]
    n = np.linalg.eigh(np.eye(3) - C)[1][:, :, -1]
    R = T[:3, :3]
    H, b = np.zeros((6, 6)), np.zeros(6)
    for pk, rk, nk, Ck in zip(p[ok], r[ok], n, C, strict=True):
        J = np.hstack([R @ skew(pk), -R])
        M = np.outer(nk, nk) / (nk @ Ck @ nk + plane_cost.EPS)
        H += J.T @ M @ J
        b += J.T @ M @ rk
    np.testing.assert_allclose(lin.H, H, rtol=1e-6, atol=1e-6 * np.abs(H).max())
    np.testing.assert_allclose(lin.b, b, rtol=1e-6, atol=1e-6 * np.abs(b).max())


def _wall(rng, n=4000, x=5.2):
    """Points of the plane x = 5.2 (mid-voxel; y in [-10, 10], z in [-3, 6]), 1 cm noise along x."""
    yz = rng.uniform([-10, -3], [10, 6], (n, 2))
    return np.column_stack([x + rng.normal(0, 0.01, n), yz])


@pytest.mark.parametrize("cost", ["gicp", "plane"])
def test_a_wall_constrains_only_its_normal_with_the_plane_cost(cost):
    """A lone vertical wall, scan 2 cm off along its normal. Hand-computed per-point weights
    from the regularised covariances eps n n^T + (I - n n^T): small_gicp's GICP gives
    1 / (2 eps) along the normal and about 1 / 2 along the wall (an in-plane "constraint" no
    surface supports: ratio ~eps); point-to-plane gives none along the wall. Both recover
    the 2 cm along the normal."""
    rng = np.random.default_rng(3)
    m = LocalMap(0.5, 3.0, 30, 1.0, 1, cost=cost)
    m.insert(_cloud(_wall(rng)), np.eye(4))
    T = make_pose(np.eye(3), [0.02, 0.0, 0.0])
    lin = m.linearize(_cloud(_wall(rng)), T)
    e, v = np.linalg.eigh(lin.H[3:, 3:])
    assert abs(v[:, -1] @ [1, 0, 0]) > 0.999  # the strong direction is the wall's normal
    per_point = e[-1] / lin.inliers
    assert 0.6 / (2 * plane_cost.EPS) < per_point <= 1.05 / (2 * plane_cost.EPS)
    ratio = e[1] / e[-1]
    if cost == "gicp":
        assert plane_cost.EPS / 3 < ratio < 3 * plane_cost.EPS
    else:
        assert ratio < 0.1 * plane_cost.EPS  # what is left: voxel normals tilted by noise
    # Newton step along the normal: back by 2 cm
    assert -(lin.b[3:] @ v[:, -1]) / e[-1] * v[0, -1] == pytest.approx(-0.02, abs=0.004)


def test_voxel_normal_of_a_tilted_plane():
    """The snapshot's normals are those of an SVD plane fit of the voxel's points."""
    rng = np.random.default_rng(5)
    n_true = np.array([0.3, -0.2, 0.93])
    n_true /= np.linalg.norm(n_true)
    uv = rng.uniform(-4, 4, (6000, 2))
    a = np.cross(n_true, [1.0, 0, 0])
    a /= np.linalg.norm(a)
    pts = uv[:, :1] * a + uv[:, 1:] * np.cross(n_true, a) + rng.normal(0, 0.005, (6000, 1)) * n_true
    m = LocalMap(0.5, 3.0, 30, 1.0, 1, cost="plane")
    m.insert(_cloud(pts), np.eye(4))
    snap = plane_cost.MapSnapshot(m.fine, m.voxel)
    lin = plane_cost.linearize(snap, snap.means, np.eye(4), 1.0)
    assert lin[3] == len(snap.keys) and snap.done.all()
    assert abs(_voxel_normal(pts) @ n_true) > 0.999
    assert np.median(np.abs(snap.normals @ n_true)) > 0.99


def test_the_config_selects_the_cost():
    from mapweave.config import MapweaveConfig
    from mapweave.odometry import LidarInertialOdometry

    assert MapweaveConfig().odometry.registration_cost == "gicp"
    assert LidarInertialOdometry.from_config(MapweaveConfig()).map.cost == "gicp"
    plane = MapweaveConfig.model_validate({"odometry": {"registration_cost": "plane"}})
    odo = LidarInertialOdometry.from_config(plane)
    assert odo.map.cost == "plane"
    assert odo._new_map(0.5, 1.0).cost == "plane"  # the start-up map rebuild keeps it
    with pytest.raises(ValueError, match="cost"):
        LocalMap(cost="icp")
