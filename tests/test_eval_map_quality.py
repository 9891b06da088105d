"""MME / MPV against closed forms on synthetic clouds."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.eval.map_quality import map_quality, map_quality_table, voxel_downsample

# E[|X| | |X| above its 75th percentile] for X ~ N(0, s^2) is 8 phi(z) s with Phi(z) = 0.875:
# z = 1.15035, phi(z) = 0.205844 -> 1.64675 s.
TOP_QUARTER_HALF_NORMAL = 8 * 0.205844


def noisy_plane(rng, n, sigma, size=6.0):
    return np.c_[rng.uniform(0, size, n), rng.uniform(0, size, n), rng.normal(0, sigma, n)]


@pytest.mark.parametrize("sigma", [0.004, 0.01])
def test_noisy_plane_mpv_matches_its_noise(sigma):
    rng = np.random.default_rng(1)
    q = map_quality(noisy_plane(rng, 12000, sigma))
    assert q.solitary == 0
    assert q.mpv == pytest.approx(TOP_QUARTER_HALF_NORMAL * sigma, rel=0.06)


def gaussian_blob(rng, n, stds):
    """n points whose (1/n-normalised) sample covariance is exactly diag(stds^2)."""
    z = rng.normal(0, 1, (n, 3))
    z -= z.mean(axis=0)
    L = np.linalg.cholesky(z.T @ z / n)
    return (z @ np.linalg.inv(L).T) * np.asarray(stds)


def test_gaussian_blob_mme_matches_closed_form():
    rng = np.random.default_rng(2)
    sigma = 0.05
    blob = gaussian_blob(rng, 600, [sigma] * 3)
    # radius 40 sigma: every neighbourhood is the whole blob, whose covariance is sigma^2 I
    q = map_quality(blob, radius=2.0)
    assert q.mme == pytest.approx(1.5 * np.log(2 * np.pi * np.e * sigma**2), abs=1e-9)


def test_anisotropic_blob_entropy_uses_the_determinant():
    rng = np.random.default_rng(3)
    s = np.array([0.2, 0.05, 0.01])
    q = map_quality(gaussian_blob(rng, 600, s), radius=5.0)
    expected = 0.5 * np.log((2 * np.pi * np.e) ** 3 * np.prod(s**2))
    assert q.mme == pytest.approx(expected, abs=1e-9)


def test_solitary_points_skip_and_reference_modes():
    rng = np.random.default_rng(4)
    plane = noisy_plane(rng, 6000, 0.005, size=4.0)
    lonely = np.c_[np.arange(10) * 5.0 + 100.0, np.zeros(10), np.zeros(10)]  # far apart
    cloud = np.vstack([plane, lonely])
    skip = map_quality(cloud)
    assert skip.solitary == 10
    only_plane = map_quality(plane)
    assert skip.mpv == pytest.approx(only_plane.mpv, rel=1e-9)
    assert skip.mme == pytest.approx(only_plane.mme, rel=1e-9)
    ref = map_quality(cloud, solitary="reference")
    n = len(cloud)
    # reference: entropy sum / all points; each solitary point adds the radius to the MPV sum
    assert ref.mme == pytest.approx(only_plane.mme * len(plane) / n, rel=1e-6)
    assert ref.mpv > skip.mpv * len(plane) / n + 10 * 0.3 / n - 1e-9


def test_flat_patch_is_degenerate_and_has_zero_plane_variance():
    g = np.arange(0, 3.0, 0.05)
    x, y = np.meshgrid(g, g)
    pts = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    q = map_quality(pts)
    assert q.degenerate == len(pts) - q.solitary
    assert np.isnan(q.mme)
    assert q.mpv == pytest.approx(0.0, abs=1e-9)


def test_voxel_downsample_centroids():
    pts = np.array([[0.1, 0.1, 0.1], [0.3, 0.1, 0.1], [1.5, 0.0, 0.0], [1.7, 0.2, 0.4]])
    out = voxel_downsample(pts, 1.0)
    out = out[np.argsort(out[:, 0])]
    np.testing.assert_allclose(out, [[0.2, 0.1, 0.1], [1.6, 0.1, 0.2]])


def test_table_uses_voxel_scaled_radius():
    rng = np.random.default_rng(5)
    rows = map_quality_table(noisy_plane(rng, 30000, 0.01, size=10.0))
    assert [r.voxel for r in rows] == [0.2, 0.4, 0.6]
    assert [r.radius for r in rows] == pytest.approx([0.5, 1.0, 1.5])
    assert all(r.solitary < r.points // 2 for r in rows)


def test_bad_input():
    with pytest.raises(InputError):
        map_quality(np.zeros((5, 2)))
    with pytest.raises(InputError):
        map_quality(np.zeros((5, 3)), solitary="punish")
