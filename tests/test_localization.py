"""Semantic range images (eq. 1), map rendering and MCL on a labelled box garage.

Ground truth comes from hand-computed pixels and from the analytic scans of
:mod:`mapweave.sim.analytic_garage` at known poses (slab ray casting that shares no code
with the renderer or the filter).
"""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.localization.mcl import (
    MonteCarloLocalizer,
    compose,
    kld_bins,
    kld_count,
    low_variance_resample,
    relative,
    wrap,
)
from mapweave.localization.range_image import project_scan
from mapweave.localization.render import MapGrid, render, score
from mapweave.perception.range_projection import ProjectionSpec
from mapweave.sim import analytic_garage as S

Z = 0.45


@pytest.fixture(scope="module")
def garage():
    scene = S.garage(0)
    pts, labels = scene.surface_points(0.15)
    return scene, MapGrid.from_points(pts, labels)


# ---------------------------------------------------------------- eq. (1)
def test_projection_hand_values():
    spec = ProjectionSpec(rows=16, cols=1800, fov_up_deg=15, fov_down_deg=-15)
    # straight ahead, level: azimuth 0 -> column W/2; elevation 0 -> between rows 7 and 8
    # (rounded to 8: (1 - 15/30) * 15 = 7.5); +15 deg -> row 0; -15 deg -> row 15
    el = np.radians([15.0, -15.0, 1.0])
    pts = np.array(
        [
            [10.0, 0.0, 0.0],
            [0.0, 5.0, 0.0],
            [-4.0, 0.0, 0.0],
            [np.cos(el[0]), 0, np.sin(el[0])],
            [0, np.cos(el[1]), np.sin(el[1])],
            [2 * np.cos(el[2]), 0, 2 * np.sin(el[2])],
        ]
    )
    row, col, r = spec.pixel_of(pts)
    assert col.tolist()[:3] == [900, 450, 0]  # y left (az +90) -> W/4; behind -> column 0
    assert row.tolist() == [8, 8, 8, 0, 15, 7]  # +1 deg: (1 - 16/30) * 15 = 7.0
    assert r[0] == pytest.approx(10.0) and r[1] == pytest.approx(5.0)
    # outside the vertical FOV
    row2, _, _ = spec.pixel_of(np.array([[1.0, 0, 1.0]]))  # 45 deg up
    assert row2[0] == -1


def test_projection_keeps_nearest_point():
    spec = ProjectionSpec(rows=4, cols=8, fov_up_deg=3, fov_down_deg=-3)
    pts = np.array([[5.0, 0, 0], [2.0, -0.01, 0], [9.0, 0, 0.0]], dtype=np.float32)
    img = project_scan(pts, np.array([1, 2, 3]), spec)
    assert img.valid.sum() == 1
    r, c = np.argwhere(img.valid)[0]
    assert img.range[r, c] == pytest.approx(2.0, abs=1e-4) and img.labels[r, c] == 2
    assert (img.labels[~img.valid] == -1).all()


def test_projection_rejects_bad_input():
    spec = ProjectionSpec()
    with pytest.raises(InputError, match="points"):
        project_scan(np.zeros((4, 2)), None, spec)
    with pytest.raises(InputError, match="labels"):
        project_scan(np.zeros((4, 3)), np.zeros(3), spec)
    with pytest.raises(InputError, match="fov"):
        ProjectionSpec(fov_up_deg=-20, fov_down_deg=10)


def test_row_and_column_centres_invert_eq1():
    spec = ProjectionSpec(rows=16, cols=1800)
    az, el = spec.col_azimuths(), spec.row_elevations()
    d = (
        np.stack(
            [
                np.cos(el[3]) * np.cos(az),
                np.cos(el[3]) * np.sin(az),
                np.full_like(az, np.sin(el[3])),
            ],
            axis=1,
        )
        * 7.0
    )
    row, col, _ = spec.pixel_of(d)
    assert (row == 3).all() and (col == np.arange(1800)).all()


# ---------------------------------------------------------------- rendering
def _wall_and_floor() -> MapGrid:
    """A wall at x = 10 (label 5) and a floor at z = 0 for |x| < 10 (label 3)."""
    y, z = np.meshgrid(np.arange(-20, 20, 0.05), np.arange(0, 3, 0.05))
    wall = np.column_stack([np.full(y.size, 10.0), y.ravel(), z.ravel()])
    fx, fy = np.meshgrid(np.arange(-10, 10, 0.1), np.arange(-20, 20, 0.1))
    floor = np.column_stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)])
    return MapGrid.from_points(
        np.vstack([wall, floor]),
        np.r_[np.full(len(wall), 5), np.full(len(floor), 3)],
        cell=0.1,
        dz=0.05,
    )


def test_render_single_wall_hand_values():
    grid = _wall_and_floor()
    el = np.radians([0.0, -15.0])
    r, lab = render(grid, np.array([[0.0, 0.0, 0.0]]), 1.0, np.array([0.0]), el, 50.0)
    assert lab[0, 0].tolist() == [5, 3]
    assert r[0, 0, 0] == pytest.approx(10.0, abs=0.1)  # horizontal beam hits the wall
    assert r[0, 0, 1] == pytest.approx(1.0 / np.sin(np.radians(15)), abs=0.25)  # the floor
    # turned by 180 deg the level beam sees no wall within 8 m (the floor ends at x=-10)
    r2, lab2 = render(grid, np.array([[0.0, 0.0, np.pi]]), 1.0, np.array([0.0]), el[:1], 8.0)
    assert r2[0, 0, 0] == 0 and lab2[0, 0, 0] == -1


def test_score_eq2_hand_values():
    grid = _wall_and_floor()
    pose = np.array([[0.0, 0.0, 0.0]])
    az, el = np.array([0.0]), np.array([0.0])
    obs_r, obs_l = np.array([[10.5]]), np.array([[2]])
    dr, dl = score(grid, pose, 1.0, az, el, 30.0, obs_r, obs_l, clip=1.0)
    assert dl[0] == 1.0  # label 2 observed, wall (5) expected: a mismatch
    assert dr[0] == pytest.approx(0.5, abs=0.11)  # |10.5 - 10| / clip, cell-size error
    _, dl_idx = score(grid, pose, 1.0, az, el, 30.0, obs_r, obs_l, label_scale=6.0)
    assert dl_idx[0] == pytest.approx(3 / 6)  # eq. (2) literally: |2 - 5| / 6
    _, dl_ign = score(
        grid, pose, 1.0, az, el, 30.0, obs_r, obs_l, ignore=np.array([False, False, True])
    )
    assert dl_ign[0] == 0.0  # an ignored observed label is not compared
    # no expected return (facing away): the range term compares with max_range, clipped
    dr2, dl2 = score(grid, np.array([[0.0, 0.0, np.pi]]), 1.0, az, el, 30.0, obs_r, obs_l)
    assert dr2[0] == 1.0 and dl2[0] == 1.0


def test_render_matches_analytic_scan(garage):
    scene, grid = garage
    rng = np.random.default_rng(3)
    spec = ProjectionSpec()
    pose = S.random_free_pose(scene, rng, Z)
    pts, lab = S.simulate_scan(scene, pose, Z, rng, dropout=0.0, range_noise=0.0)
    img = project_scan(pts, lab, spec)
    cols = np.arange(0, 1800, 25)
    er, el = render(grid, pose[None], Z, spec.col_azimuths()[cols], spec.row_elevations(), 100.0)
    obs_r, obs_l = img.range[:, cols].T, img.labels[:, cols].T
    m = obs_r > 0
    err = np.abs(er[0][m] - obs_r[m])
    assert np.median(err) < 0.3  # cell-boundary approximation (0.25 m cells)
    assert (el[0][m] == obs_l[m]).mean() > 0.85


def test_coarsened_grid_hand_values():
    """3 x 2 cells merged 2 x 2: occupancy is the OR, labels the majority (ties: first)."""
    from mapweave.localization.render import LEVELS

    nx, ny = 3, 2
    masks = np.zeros(nx * ny, dtype=np.uint64)
    labels = np.full(nx * ny * LEVELS, -1, dtype=np.int16)
    occupied = {  # (ix, iy): {level: label}
        (0, 0): {0: 3, 2: 1},
        (1, 0): {0: 3},
        (0, 1): {0: 5},
        (1, 1): {0: 3, 4: 2},
        (2, 1): {1: 4, 3: 6},
        (2, 0): {3: 7},
    }
    for (ix, iy), lv in occupied.items():
        c = ix * ny + iy
        for lvl, lab in lv.items():
            masks[c] |= np.uint64(1) << np.uint64(lvl)
            labels[c * LEVELS + lvl] = lab
    g = MapGrid(np.array([-1.0, 2.0]), 0.25, 0.0, 0.1, nx, ny, masks, labels)
    c = g.coarsened(2)
    assert (c.nx, c.ny, c.cell) == (2, 1, 0.5) and np.allclose(c.origin, g.origin)
    assert c.masks.tolist() == [0b10101, 0b1010]
    assert c.labels[0 * LEVELS + 0] == 3  # 3, 5, 3, 3 -> 3
    assert c.labels[2] == 1 and c.labels[4] == 2 and c.labels[1] == -1
    assert c.labels[1 * LEVELS + 1] == 4
    assert c.labels[1 * LEVELS + 3] == 7  # tie 7 (cell (2, 0)) vs 6 (cell (2, 1)): first
    assert g.coarsened(2) is c and g.coarsened(1) is g  # cached; 1 = the grid itself


def test_coarsened_render_stays_close(garage):
    """Merged 2 x 2 (0.5 m cells), ranges move by about one coarse cell at most."""
    scene, grid = garage
    spec = ProjectionSpec()
    pose = S.random_free_pose(scene, np.random.default_rng(7), Z)
    az, el = spec.col_azimuths()[::30], spec.row_elevations()
    fine, lf = render(grid, pose[None], Z, az, el, 30.0)
    coarse, lc = render(grid.coarsened(2), pose[None], Z, az, el, 30.0)
    both = (fine > 0) & (coarse > 0)
    assert both.mean() > 0.8
    err = np.abs(fine[both] - coarse[both])
    assert np.median(err) < 0.3 and np.mean(err < 0.75) > 0.85
    assert (lf[both] == lc[both]).mean() > 0.85


def test_score_prefers_true_pose(garage):
    scene, grid = garage
    rng = np.random.default_rng(4)
    spec = ProjectionSpec()
    pose = S.random_free_pose(scene, rng, Z)
    pts, lab = S.simulate_scan(scene, pose, Z, rng)
    img = project_scan(pts, lab, spec)
    cols = np.arange(0, 1800, 40)
    others = pose + np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 0.1], [3.0, 2.0, 1.0]])
    dr, dl = score(
        grid,
        np.vstack([pose, others]),
        Z,
        spec.col_azimuths()[cols],
        spec.row_elevations(),
        30.0,
        np.minimum(img.range[:, cols].T, 30.0),
        img.labels[:, cols].T,
    )
    assert dr.argmin() == 0 and dl.argmin() == 0


def test_free_cells_are_free(garage):
    scene, grid = garage
    free = grid.free_cells(Z)
    assert len(free) > 0.3 * 48 * 30 / grid.cell**2 * 0.5
    hit = scene.occupied(free, 0.0, Z)
    assert hit.mean() < 0.05  # cells straddling an obstacle's edge


def test_map_grid_rejects_bad_input():
    with pytest.raises(InputError, match="map"):
        MapGrid.from_points(np.zeros((0, 3)), np.zeros(0))
    with pytest.raises(InputError, match="labels"):
        MapGrid.from_points(np.zeros((5, 3)), np.zeros(4))


# ---------------------------------------------------------------- filter pieces
def test_compose_relative_roundtrip():
    rng = np.random.default_rng(0)
    a = rng.uniform(-5, 5, (50, 3))
    b = rng.uniform(-5, 5, (50, 3))
    b[:, 2] = wrap(b[:, 2])
    assert np.allclose(compose(a, relative(a, b)), b)
    # hand value: facing +y, moving 1 m forward goes to +y
    assert np.allclose(
        compose(np.array([1.0, 2.0, np.pi / 2]), np.array([1.0, 0, 0])), [1.0, 3.0, np.pi / 2]
    )


def test_low_variance_resampling_counts():
    w = np.array([0.5, 0.25, 0.25, 0.0])
    idx = low_variance_resample(w, 8, np.random.default_rng(0))
    assert np.bincount(idx, minlength=4).tolist() == [4, 2, 2, 0]


def test_kld_count_grows_with_bins():
    assert kld_count(1, 0.05) == 1
    assert kld_count(10, 0.05) < kld_count(100, 0.05) < kld_count(1000, 0.05)
    assert 1000 < kld_count(100, 0.05) < 2000  # ~ (k-1)/(2 eps) for chi-square, z = 2.33


def test_kld_bins_hand_values():
    ten = np.radians(10)
    p = np.array(
        [
            [0.1, 0.1, 0.01],
            [0.4, 0.2, 0.05],  # same (0.5 m, 0.5 m, 10 deg) bin as the first
            [0.6, 0.1, 0.01],  # next x bin
            [0.1, 0.1, 1.5 * ten],  # next yaw bin
            [-0.1, 0.1, 0.01],  # x bin -1
            [0.1, 0.1, -0.5 * ten],  # yaw bin -1
            [-0.2, 0.3, -0.2 * ten],  # x bin -1, yaw bin -1: another bin
        ]
    )
    assert kld_bins(p) == 6
    assert kld_bins(p[:2]) == 1 and kld_bins(p[:0]) == 0
    rng = np.random.default_rng(3)
    q = np.column_stack([rng.uniform(-20, 20, (5000, 2)), rng.uniform(-np.pi, np.pi, 5000)])
    rows = np.floor(q / [0.5, 0.5, ten]).astype(np.int64)
    assert kld_bins(q) == len(np.unique(rows, axis=0))


def test_pixel_samples_global_and_tracking(garage):
    """Global phase (more than coarse_above particles): coarse_columns columns, every
    coarse_row_step-th row; else columns x every row_step-th row."""
    scene, grid = garage
    mcl = MonteCarloLocalizer(grid, ProjectionSpec(), z_sensor=Z, seed=0)
    pts, lab = S.simulate_scan(scene, np.array([10.0, 4.0, 0.3]), Z, np.random.default_rng(0))
    img = project_scan(pts, lab, mcl.spec)
    az, el, obs_r, obs_l = mcl.observation(img, coarse=True)
    assert (len(az), len(el), obs_r.shape) == (6, 16, (6, 16))
    assert np.allclose(np.abs(np.diff(az)), 2 * np.pi / 6)  # evenly spaced, one random offset
    az, el, obs_r, _ = mcl.observation(img, coarse=False)
    assert (len(az), len(el), obs_r.shape) == (32, 8, (32, 8))
    assert np.allclose(el, mcl.spec.row_elevations()[::2])


def test_config_defaults_match_constructor(garage):
    """`mapweave localize` (from_config) runs the filter the benchmarks measure."""
    import inspect

    from mapweave.config import load_config

    a = MonteCarloLocalizer.from_config(garage[1], load_config())
    sig = inspect.signature(MonteCarloLocalizer.__init__).parameters
    b = MonteCarloLocalizer(garage[1], ProjectionSpec(), z_sensor=Z)
    for attr in ("fine", "coarse"):
        assert getattr(a, attr)[0] == getattr(b, attr)[0]
        assert np.array_equal(getattr(a, attr)[1], getattr(b, attr)[1])
    for attr in ("coarse_above", "min_ess", "converge_updates", "n_max", "n_min", "sigma"):
        assert getattr(a, attr) == getattr(b, attr), attr
    assert sig["converge_updates"].default == 2 and sig["coarse_columns"].default == 6


def test_converged_after_converge_updates_compact_scans(garage):
    scene, grid = garage
    truth = np.array([10.0, 4.0, 0.3])
    mcl = MonteCarloLocalizer(grid, ProjectionSpec(), z_sensor=Z, n_particles=500, seed=0)
    mcl.init_pose(truth, (0.0, 0.0, 0.0))  # every particle on the truth: spread 0, ESS = N
    rng = np.random.default_rng(1)
    flags = []
    for _ in range(3):
        pts, lab = S.simulate_scan(scene, truth, Z, rng)
        flags.append(mcl.update(project_scan(pts, lab, mcl.spec)).converged)
    assert flags == [False, True, True]  # converge_updates = 2 compact scans in a row


def test_estimate_circular_mean_and_covariance(garage):
    _, grid = garage
    mcl = MonteCarloLocalizer(grid, ProjectionSpec(), z_sensor=Z, n_particles=4)
    mcl._set(
        np.array(
            [
                [1.0, 1.0, np.pi - 0.1],
                [3.0, 1.0, -np.pi + 0.1],
                [1.0, 3.0, np.pi - 0.1],
                [3.0, 3.0, -np.pi + 0.1],
            ]
        )
    )
    est = mcl.estimate()
    assert np.allclose(est.pose[:2], [2.0, 2.0])
    assert abs(wrap(est.pose[2] - np.pi)) < 1e-9  # not 0: the circular mean
    assert est.cov[0, 0] == pytest.approx(1.0) and est.cov[2, 2] == pytest.approx(0.01)


def test_unknown_mode_rejected(garage):
    with pytest.raises(InputError, match="mode"):
        MonteCarloLocalizer(garage[1], ProjectionSpec(), z_sensor=Z, mode="lidar")


# ---------------------------------------------------------------- localization
def _drive(scene, mcl, rng, steps=40, start=None):
    gt = S.random_walk(
        scene, S.random_free_pose(scene, rng, Z) if start is None else start, steps, rng, Z
    )
    spec = mcl.spec
    for k in range(len(gt)):
        pts, lab = S.simulate_scan(scene, gt[k], Z, rng)
        delta = None if k == 0 else relative(gt[k - 1], gt[k]) + rng.normal(0, [0.02, 0.02, 0.005])
        est = mcl.step(delta, project_scan(pts, lab, spec))
        if est.converged:
            return est, gt[k]
    return est, gt[-1]


@pytest.mark.slow
def test_tracking_from_near_pose(garage):
    scene, grid = garage
    rng = np.random.default_rng(11)
    start = S.random_free_pose(scene, rng, Z)
    mcl = MonteCarloLocalizer(grid, ProjectionSpec(), z_sensor=Z, n_particles=1000, seed=1)
    mcl.init_pose(start + [0.4, -0.3, 0.05], (0.5, 0.5, 0.1))
    est, truth = _drive(scene, mcl, rng, steps=15, start=start)
    assert est.converged
    assert np.hypot(*(est.pose[:2] - truth[:2])) < 0.3
    assert abs(np.degrees(wrap(est.pose[2] - truth[2]))) < 1.5


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["semantic", "range"])
def test_global_localization_converges(garage, mode):
    """Three random starts; the box garage is nearly point-symmetric (a start can lock onto
    a look-alike place; the benchmark measures the success rate over 30 starts), so at least
    two of the three must converge within 0.5 m and 2 deg."""
    scene, grid = garage
    good = []
    for start in range(3):
        rng = np.random.default_rng(21 + start)
        mcl = MonteCarloLocalizer(
            grid,
            ProjectionSpec(),
            z_sensor=Z,
            mode=mode,
            n_particles=10000,
            ignore_labels=(S.NOISE,),
            seed=2 + start,
        )
        mcl.init_global()
        est, truth = _drive(scene, mcl, rng)
        good.append(
            bool(
                est.converged
                and np.hypot(*(est.pose[:2] - truth[:2])) < 0.5
                and abs(np.degrees(wrap(est.pose[2] - truth[2]))) < 2.0
            )
        )
    assert sum(good) >= 2, good


def test_stray_points_far_below_do_not_move_the_grid_floor():
    """A floor at z = 0 and a 2 m wall, plus 3 stray returns 10 m under the floor (a real
    LiDAR's multipath, as in KITTI): level 0 stays 0.5 m (ZBASE_MARGIN) under the floor, the
    strays dropped, so the wall keeps its levels and a sensor at 0.45 m has free space; a
    sensor above every level gets none (no overflow)."""
    xs, ys = np.meshgrid(np.arange(0.0, 10.0, 0.1), np.arange(0.0, 10.0, 0.1))
    floor = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    zs, ys2 = np.meshgrid(np.arange(0.0, 2.0, 0.1), np.arange(0.0, 10.0, 0.1))
    wall = np.column_stack([np.full(zs.size, 9.0), ys2.ravel(), zs.ravel()])
    stray = np.array([[5.0, 5.0, -10.0], [5.1, 5.0, -10.2], [4.0, 3.0, -9.8]])
    pts = np.vstack([floor, wall, stray])
    grid = MapGrid.from_points(pts, np.zeros(len(pts), np.int64))
    assert -0.51 < grid.zbase < -0.49  # not -10.2
    wall_levels = int(grid.masks[grid.masks > 0].max()).bit_length()
    assert wall_levels == 25  # 0.5 m margin + 2 m of wall, every 0.1 m level
    assert len(grid.free_cells(0.45)) > 1000
    assert grid.free_cells(grid.zbase + 100 * grid.dz).shape == (0, 2)
    # a clean map keeps its lowest point as level 0
    clean = MapGrid.from_points(np.vstack([floor, wall]), np.zeros(len(floor) + len(wall)))
    assert abs(clean.zbase) < 1e-3
