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
