"""Periodic relocalization corrects drift injected into ground-truth odometry (paper 003 Table 7).

The ground truth is a random walk through the analytic box garage; the odometry integrates the
true increments with a 3 % scale error, a yaw bias and noise (so its error grows without
bound); scans are ray-cast analytically at the true poses.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.localization.mcl import MonteCarloLocalizer, compose, relative, wrap
from mapweave.localization.range_image import project_scan
from mapweave.localization.relocalization import (
    PeriodicRelocalizer,
    inverse,
    planar,
    planar_matrix,
)
from mapweave.localization.render import MapGrid
from mapweave.perception.range_projection import ProjectionSpec
from mapweave.sim import analytic_garage as S
from mapweave.types import Trajectory

Z = 0.45


def drifting_odometry(
    gt: np.ndarray, rng: np.random.Generator, scale: float = 1.03, yaw_bias: float = np.radians(0.4)
) -> np.ndarray:
    """Odometry poses (from the origin) integrating biased, noisy true increments."""
    out = [np.zeros(3)]
    for k in range(1, len(gt)):
        d = relative(gt[k - 1], gt[k])
        d = d * [scale, scale, 1.0] + [0, 0, yaw_bias] + rng.normal(0, [0.01, 0.01, 0.002])
        out.append(compose(out[-1], d))
    return np.array(out)


def rmse(est: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    pos = float(np.sqrt(np.mean(np.sum((est[:, :2] - gt[:, :2]) ** 2, axis=1))))
    yaw = float(np.degrees(np.sqrt(np.mean(wrap(est[:, 2] - gt[:, 2]) ** 2))))
    return pos, yaw


def test_planar_helpers_roundtrip():
    p = np.array([1.5, -2.0, 0.7])
    assert np.allclose(planar(planar_matrix(p, 0.3)), p)
    assert np.allclose(compose(p, inverse(p)), 0, atol=1e-12)


@pytest.mark.slow
def test_relocalization_halves_drift_error():
    scene = S.garage(1)
    pts, labels = scene.surface_points(0.15)
    grid = MapGrid.from_points(pts, labels)
    spec = ProjectionSpec()
    rng = np.random.default_rng(5)
    gt = S.random_walk(scene, S.random_free_pose(scene, rng, Z), 100, rng, Z)
    odom = drifting_odometry(gt, rng)
    stamps = np.arange(len(gt), dtype=float)  # one scan per second, 0.4 m/s
    traj = Trajectory(stamps, np.array([planar_matrix(p, Z) for p in odom]))
    cache: dict[int, object] = {}

    def image(k: int):
        if k not in cache:
            sp, sl = S.simulate_scan(scene, gt[k], Z, np.random.default_rng(1000 + k))
            cache[k] = project_scan(sp, sl, spec)
        return cache[k]

    def make():
        return MonteCarloLocalizer(
            grid, spec, z_sensor=Z, n_particles=1000, min_particles=300, seed=len(cache)
        )

    reloc = PeriodicRelocalizer(make, period=10.0, scans_per_fix=3)
    res = reloc.run(traj, image, initial_pose=gt[0])
    assert len(res.fixes) >= 6 and sum(f.accepted for f in res.fixes) >= 5
    odom_map = compose(gt[0], odom)  # odometry alone, started at the true pose
    e_odom = rmse(odom_map, gt)
    e_corr = rmse(planar(res.trajectory.poses), gt)
    assert e_odom[0] > 1.0  # the drift is real
    assert e_corr[0] <= 0.5 * e_odom[0]
    assert e_corr[1] <= 0.5 * e_odom[1]


def test_relocalizer_rejects_bad_arguments():
    with pytest.raises(InputError, match="period"):
        PeriodicRelocalizer(lambda: None, period=0.0)
    reloc = PeriodicRelocalizer(lambda: None)
    traj = Trajectory(np.arange(3.0), np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(InputError, match="scans"):
        reloc.run(traj, [None, None], initial_pose=np.zeros(3))


def test_from_config_uses_the_section():
    from mapweave.config import load_config

    cfg = load_config(
        overrides={
            "localization": {
                "relocalize_period": 4.0,
                "scans_per_fix": 2,
                "tracking_particles": 123,
            }
        }
    )
    scene = S.garage(0)
    pts, labels = scene.surface_points(0.3)
    grid = MapGrid.from_points(pts, labels)
    reloc = PeriodicRelocalizer.from_config(grid, cfg)
    assert (reloc.period, reloc.scans_per_fix, reloc.tracking_particles) == (4.0, 2, 123)
    mcl = reloc.make_localizer()
    assert mcl.n_max == cfg.localization.particles and mcl.mode == "semantic"


class _StubLocalizer:
    """A stand-in MCL: a global search converges on ``truth`` after ``after`` scans; a tracking
    one (init_pose) converges on its start pose unless ``truth`` is within 1 m of it."""

    def __init__(self, truth: np.ndarray, after: int = 2):
        self.truth, self.after = np.asarray(truth, float), after
        self.scans, self.start = 0, None

    def init_global(self):
        self.start = None

    def init_pose(self, pose, std, n=None):
        self.start = np.asarray(pose, float)

    def update(self, image):
        from mapweave.localization.mcl import PoseEstimate

        self.scans += 1
        if self.start is None:  # global: converged on the truth after `after` scans
            ok = self.scans >= self.after
            pose = self.truth if ok else np.zeros(3)
            spread = 0.05 if ok else 10.0
        else:  # local: finds the truth only within 1 m of its start (like a 0.5 m spread)
            ok = bool(np.hypot(*(self.truth[:2] - self.start[:2])) < 1.0)
            pose = self.truth if ok else self.start
            spread = 0.05 if ok else 2.0
        return PoseEstimate(pose, np.eye(3), spread, np.radians(spread), ok, 100, 100.0)

    def step(self, delta, image):
        return self.update(image)


def _still_robot(n: int) -> Trajectory:
    """n scans at 1 s, the odometry standing still at its origin."""
    return Trajectory(np.arange(float(n)), np.tile(np.eye(4), (n, 1, 1)))


def test_global_search_recovers_a_pose_the_local_one_cannot():
    # the robot stands still at (5, 0, 0) in the map; the given start pose is the origin, 5 m
    # off (10 x the local spread). Period 4 s: the first fix starts at scan 4 (stamp 4 >= 0 + 4).
    truth = np.array([5.0, 0.0, 0.0])
    traj, images = _still_robot(12), [None] * 12
    local = PeriodicRelocalizer(lambda: _StubLocalizer(truth), period=4.0, scans_per_fix=3)
    res = local.run(traj, images, initial_pose=np.zeros(3))
    # a local fix over scans 4..6 (index 6); the next would start at stamp >= 6 + 4 = 10 and
    # need scans 10..12, but the run ends at 11: one fix, rejected (5 m > its 1 m reach)
    assert [f.index for f in res.fixes] == [6] and not res.fixes[0].accepted
    assert np.allclose(planar(res.trajectory.poses)[:, :2], 0.0)  # still 5 m off everywhere

    glob = PeriodicRelocalizer(
        lambda: _StubLocalizer(truth, after=2), period=4.0, search="global", global_scans=5
    )
    res = glob.run(traj, images, initial_pose=np.zeros(3))
    # first global fix starts at scan 4 and converges on its 2nd scan (index 5); the next
    # starts at stamp >= 5 + 4 = 9 and converges at index 10
    assert [f.index for f in res.fixes] == [5, 10]
    assert all(f.accepted for f in res.fixes)
    xy = planar(res.trajectory.poses)[:, :2]
    assert np.allclose(xy[:6], 0.0)  # causal: scans 0..5 keep the given start
    assert np.allclose(xy[6:], [5.0, 0.0])  # corrected from the scan after the fix on


def test_global_search_rejected_when_it_does_not_converge():
    truth = np.array([5.0, 0.0, 0.0])
    reloc = PeriodicRelocalizer(
        lambda: _StubLocalizer(truth, after=99), period=4.0, search="global", global_scans=3
    )
    res = reloc.run(_still_robot(12), [None] * 12, initial_pose=np.zeros(3))
    # fixes over scans 4..6 (3 scans, index 6) and 10..11 (the run ends, index 11)
    assert [f.index for f in res.fixes] == [6, 11]
    assert not any(f.accepted for f in res.fixes)
    assert np.allclose(planar(res.trajectory.poses)[:, :2], 0.0)
    with pytest.raises(InputError, match="search"):
        PeriodicRelocalizer(lambda: None, search="everywhere")


@pytest.mark.slow
def test_real_global_search_recovers_a_5_m_error():
    # analytic garage, the robot drives 16 scans; the start pose given is 5 m and 20 deg off
    scene = S.garage(1)
    pts, labels = scene.surface_points(0.15)
    grid = MapGrid.from_points(pts, labels)
    spec = ProjectionSpec()
    rng = np.random.default_rng(3)
    gt = S.random_walk(scene, S.random_free_pose(scene, rng, Z), 15, rng, Z)
    odom = np.array([relative(gt[0], g) for g in gt])  # exact odometry from the origin
    traj = Trajectory(
        np.arange(len(gt), dtype=float), np.array([planar_matrix(p, Z) for p in odom])
    )
    images = [
        project_scan(*S.simulate_scan(scene, g, Z, np.random.default_rng(50 + k)), spec)
        for k, g in enumerate(gt)
    ]
    wrong = compose(gt[0], np.array([5.0, 0.0, np.radians(20.0)]))

    def make(n):
        seeds = iter(range(100))
        return lambda: MonteCarloLocalizer(
            grid, spec, z_sensor=Z, n_particles=n, min_particles=300, seed=next(seeds)
        )

    err = {}
    for search, n in (("local", 1000), ("global", 10000)):
        reloc = PeriodicRelocalizer(make(n), period=2.0, search=search, global_scans=12)
        res = reloc.run(traj, images, initial_pose=wrong)
        final = planar(res.trajectory.poses[-1:])[0]
        err[search] = float(np.hypot(*(final[:2] - gt[-1][:2])))
    assert err["local"] > 2.0  # the local spread (0.5 m) cannot reach a 5 m error
    assert err["global"] < 0.5


def test_from_config_global_search():
    from mapweave.config import load_config

    cfg = load_config(
        overrides={
            "localization": {
                "relocalize_search": "global",
                "relocalize_period": 60.0,
                "relocalize_global_scans": 12,
            }
        }
    )
    scene = S.garage(0)
    pts, labels = scene.surface_points(0.3)
    reloc = PeriodicRelocalizer.from_config(MapGrid.from_points(pts, labels), cfg)
    assert (reloc.search, reloc.period, reloc.global_scans) == ("global", 60.0, 12)
    assert reloc.make_global().n_max == cfg.localization.particles
    assert load_config().localization.relocalize_search == "local"  # the default
