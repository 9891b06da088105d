"""Simulator sensors: trajectory derivatives, IMU integration, LiDAR geometry, camera exposure."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.geometry import inv, make_pose, so3_exp, so3_log
from mapweave.sim.agent import T_BASE_LIDAR
from mapweave.sim.camera import AutoExposure, default_T_cam_lidar, pinhole, render
from mapweave.sim.imu import ImuModel, simulate_imu
from mapweave.sim.lidar import lidar_model, simulate_sweep
from mapweave.sim.mission import MissionSpec, trajectories
from mapweave.sim.raycast import distance_to_surfaces
from mapweave.sim.scenarios import build_scene
from mapweave.sim.trajectory import SplineTrajectory
from mapweave.sim.world import World


@pytest.fixture(scope="module")
def canyon():
    return build_scene("urban-canyon", 0)


@pytest.fixture(scope="module")
def traj(canyon):
    p = canyon.plans[1]  # the agent that flies into the hall
    return SplineTrajectory.from_route(p.waypoints, p.speed, 60.0, tilt=p.tilt)


def test_derivatives_match_finite_differences(traj):
    t = np.linspace(2, 58, 40)
    h = 1e-5
    v_fd = (traj.position(t + h) - traj.position(t - h)) / (2 * h)
    np.testing.assert_allclose(traj.velocity(t), v_fd, atol=1e-5)
    R0, R1 = traj.rotation(t - h), traj.rotation(t + h)
    w_fd = np.array([so3_log(a.T @ b) for a, b in zip(R0, R1, strict=True)]) / (2 * h)
    np.testing.assert_allclose(traj.angular_velocity(t), w_fd, atol=1e-5)


def test_starts_at_rest_on_the_takeoff_point(canyon, traj):
    p0 = canyon.plans[1].waypoints[0]
    np.testing.assert_allclose(traj.position(0.0)[0], p0, atol=0.02)
    assert np.linalg.norm(traj.velocity(0.5)) < 0.02
    np.testing.assert_allclose(traj.specific_force(0.5)[0], [0, 0, 9.81], atol=0.05)
    assert traj.position(30.0)[0, 2] > 3.0  # airborne


def integrate(t, gyro, accel, R, p, v, g=9.81):
    """Midpoint strapdown integration written for the test (no simulator code)."""
    for k in range(len(t) - 1):
        dt = t[k + 1] - t[k]
        R1 = R @ so3_exp(0.5 * (gyro[k] + gyro[k + 1]) * dt)
        a = 0.5 * (R @ accel[k] + R1 @ accel[k + 1]) - np.array([0, 0, g])
        p = p + v * dt + 0.5 * a * dt * dt
        v = v + a * dt
        R = R1
    return R, p, v


@pytest.mark.parametrize("t0", [1.5, 12.0, 20.0])
def test_noise_free_imu_integrates_to_the_ground_truth(traj, t0):
    imu = simulate_imu(traj, ImuModel().noise_free(), 60.0, np.random.default_rng(0))
    m = (imu["stamps"] >= t0 - 1e-9) & (imu["stamps"] <= t0 + 1.0 + 1e-9)
    t = imu["stamps"][m]
    R, p, v = integrate(
        t,
        imu["gyro"][m],
        imu["accel"][m],
        traj.rotation(t[0])[0],
        traj.position(t[0])[0],
        traj.velocity(t[0])[0],
    )
    assert np.linalg.norm(p - traj.position(t[-1])[0]) < 5e-3
    assert np.linalg.norm(v - traj.velocity(t[-1])[0]) < 5e-3
    assert np.degrees(np.linalg.norm(so3_log(R.T @ traj.rotation(t[-1])[0]))) < 0.05
    assert np.linalg.norm(p - traj.position(t[0])[0]) > 0.01 or t0 < 2  # it did move


def test_imu_noise_level(traj):
    model = ImuModel(gyro_bias_walk=0, accel_bias_walk=0)
    imu = simulate_imu(traj, model, 20.0, np.random.default_rng(1))
    clean = simulate_imu(traj, model.noise_free(), 20.0, np.random.default_rng(1))
    err = imu["gyro"] - clean["gyro"] - imu["gyro_bias"]
    assert err.std() == pytest.approx(model.gyro_noise * np.sqrt(model.rate), rel=0.05)
    err = imu["accel"] - clean["accel"] - imu["accel_bias"]
    assert err.std() == pytest.approx(model.accel_noise * np.sqrt(model.rate), rel=0.05)


def test_ray_patterns_vary_between_sweeps():
    rng = np.random.default_rng(0)
    vlp = lidar_model("vlp16")
    d0, t0, r0 = vlp.rays(0, rng)
    d1, _, _ = vlp.rays(1, rng)
    assert len(d0) == 16 * 1800 and r0.max() == 15
    assert 0 <= t0.min() and t0.max() < 0.1 and np.all(np.diff(t0) >= 0)
    assert np.abs(d0 - d1).max() > 1e-4  # azimuth offset + jitter
    el = np.degrees(np.arcsin(d0[:, 2]))
    assert el.min() == pytest.approx(-15, abs=0.2) and el.max() == pytest.approx(15, abs=0.2)
    mid = lidar_model("mid360")
    a, _, _ = mid.rays(0, rng)
    b, _, _ = mid.rays(1, rng)
    assert len(a) == 20000
    # non-repetitive: no direction of sweep 1 within 0.05 deg of the same index in sweep 0
    assert np.degrees(np.arccos(np.clip((a * b).sum(1), -1, 1))).min() > 0.05


def _lidar_poses(traj):
    return lambda t: np.einsum("nij,jk->nik", traj.poses(t), T_BASE_LIDAR)


def test_moving_sweep_lies_on_surfaces_only_with_per_point_poses(canyon, traj):
    model = lidar_model("mid360")
    fn = _lidar_poses(traj)
    assert np.linalg.norm(traj.velocity(20.0)) > 2.0
    out = simulate_sweep(canyon.world, model, fn, 20.0, 200, np.random.default_rng(3))
    pts, toff = out["points"].astype(float), out["time_offsets"]
    assert len(pts) > 5000
    T = fn(20.0 + toff)
    pw = np.einsum("nij,nj->ni", T[:, :3, :3], pts) + T[:, :3, 3]
    d = distance_to_surfaces(canyon.world, pw[::4])
    assert 0.3 * model.range_noise < np.median(d) < 1.2 * model.range_noise
    T0 = fn(np.array([20.0]))[0]
    d0 = distance_to_surfaces(canyon.world, pts[::4] @ T0[:3, :3].T + T0[:3, 3])
    assert np.median(d0) > 3 * np.median(d)  # motion distortion is real


def test_reflective_tape_is_bright():
    w = World()
    w.add_box((5, -5, -3), (6, 5, 3), cls=2, material="concrete")
    w.markers.append({})
    w.add_quad((4.99, 0, 0), (-1, 0, 0), (0, 1, 0), 0.3, 0.3, cls=2, material="tape")
    out = simulate_sweep(
        w,
        lidar_model("vlp16"),
        lambda t: np.repeat(np.eye(4)[None], len(t), 0),
        0.0,
        0,
        np.random.default_rng(0),
    )
    pw = out["world_points"]
    on_tape = (np.abs(pw[:, 1]) < 0.28) & (np.abs(pw[:, 2]) < 0.28) & (pw[:, 0] < 5.0)
    assert on_tape.sum() > 10
    assert out["intensity"][on_tape].min() > 180
    assert np.percentile(out["intensity"][~on_tape], 95) < 120


def test_indoor_frames_are_dim(canyon, traj):
    cam = pinhole(160, 120, 80.0, default_T_cam_lidar())
    T_lidar_cam = inv(cam.T_cam_lidar)
    rng = np.random.default_rng(0)

    def mean_at(t):
        T = _lidar_poses(traj)(np.array([t]))[0] @ T_lidar_cam
        return AutoExposure().expose(render(canyon.world, cam, T)["radiance"], rng).mean()

    inside = canyon.world.is_indoor(traj.position(20.0))[0]
    assert inside and not canyon.world.is_indoor(traj.position(45.0))[0]
    assert mean_at(20.0) < 0.7 * mean_at(45.0)


def test_camera_sees_a_sign_where_it_is(canyon):
    cam = pinhole(320, 240, 80.0, default_T_cam_lidar(pitch_down_deg=0.0))
    sign = next(s for s in canyon.world.signs if s["text"] == "CENTRAL HALL")
    c, n = np.array(sign["position"]), np.array(sign["facing"])
    eye = c + 8.0 * n
    z = -n  # optical axis towards the sign; y (down) = -z_world, x = y cross z
    x = np.cross([0, 0, -1.0], z)
    x /= np.linalg.norm(x)
    T_world_cam = make_pose(np.stack([x, np.cross(z, x), z], axis=1), eye)
    r = render(canyon.world, cam, T_world_cam)
    assert r["labels"][120, 160] == 7  # traffic sign, at the image centre
    assert r["range"][120, 160] == pytest.approx(8.0, abs=1e-3)


def test_agents_overlap_and_revisit_in_opposite_directions(canyon):
    trajs = trajectories(canyon, MissionSpec(agents=3, duration=60.0))
    t = np.linspace(5, 60, 1100)
    P = [tr.position(t) for tr in trajs]
    V = [tr.velocity(t) for tr in trajs]
    opposite = False
    for i in range(3):
        close_to_other = False
        for j in range(3):
            if i == j:
                continue
            d = np.linalg.norm(P[i][:, None, :2] - P[j][None, :, :2], axis=2)
            close = d < 4.0
            close_to_other |= close.any()
            vi, vj = V[i][:, None, :2], V[j][None, :, :2]
            cos = (vi * vj).sum(2) / (
                np.linalg.norm(vi, axis=2) * np.linalg.norm(vj, axis=2) + 1e-9
            )
            opposite |= bool((close & (cos < -0.9)).any())
        assert close_to_other, f"agent {i} shares no place with another agent"
    assert opposite
    starts = [tr.position(0.0)[0] for tr in trajs]
    assert min(np.linalg.norm(a - b) for k, a in enumerate(starts) for b in starts[k + 1 :]) > 20


@pytest.mark.parametrize("name", ["urban-canyon", "sparse", "garage"])
def test_routes_keep_clear_of_the_world(name):
    sc = build_scene(name, 0)
    for tr in trajectories(sc, MissionSpec(scenario=name, duration=90.0)):
        p = tr.position(np.linspace(4, 90, 400))
        assert distance_to_surfaces(sc.world, p).min() > 0.4  # ground robots ride at 0.45 m
