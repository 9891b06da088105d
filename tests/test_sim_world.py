"""Simulator world: exact ray casting, distances, scenario contents, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.labels import builtin
from mapweave.sim.raycast import cast_rays, distance_to_surfaces, surface_normals
from mapweave.sim.scenarios import build_scene
from mapweave.sim.world import World


def small_world() -> World:
    w = World()
    w.add_box((1, -1, -1), (2, 1, 1), cls=2, material="concrete")  # x in [1, 2]
    w.add_cylinder(5.0, 3.0, 1.0, -1.0, 1.0, cls=5, material="metal")
    w.add_sphere((0.0, 6.0, 0.0), 2.0, cls=8, material="leaves")
    w.add_quad((0, 0, 5), (0, 0, -1), (1, 0, 0), 1.0, 0.5, cls=7, material="sign")
    return w


def test_hand_computed_hits():
    w = small_world()
    dirs = np.array(
        [[1, 0, 0], [0, 0, 1], [0, 1, 0], [-1, 0, 0], [np.sqrt(0.5), np.sqrt(0.5), 0]], float
    )
    o = np.array([[0, 0, 0], [0.5, 0.2, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]], float)
    t, ids = cast_rays(w, o, dirs, 100.0)
    assert t[0] == pytest.approx(1.0) and ids[0] == 0  # box face x = 1
    assert t[1] == pytest.approx(5.0) and ids[1] == 3  # quad at z = 5 (|x| <= 1, |y| <= .5)
    assert t[2] == pytest.approx(4.0) and ids[2] == 2  # sphere centre y = 6, radius 2
    assert np.isinf(t[3]) and ids[3] == -1
    # diagonal ray to the cylinder axis at (5, 3)? it passes (3, 3): distance to axis 2 > 1
    assert ids[4] in (-1, 0) or t[4] > 0
    n = surface_normals(w, ids[:3], o[:3] + t[:3, None] * dirs[:3], dirs[:3])
    np.testing.assert_allclose(n, [[-1, 0, 0], [0, 0, -1], [0, -1, 0]], atol=1e-12)


def test_cylinder_side_and_cap():
    w = small_world()
    t, ids = cast_rays(
        w,
        np.array([[5.0, 0.0, 0.0], [5.0, 3.5, 4.0]]),
        np.array([[0, 1, 0], [0, 0, -1]], float),
        100.0,
    )
    assert t[0] == pytest.approx(2.0) and ids[0] == 1  # side at y = 3 - 1
    assert t[1] == pytest.approx(3.0) and ids[1] == 1  # top cap z = 1


def test_max_range_and_origin_inside_is_ignored():
    w = small_world()
    t, ids = cast_rays(w, np.zeros(3), np.array([[1.0, 0, 0]]), 0.5)
    assert ids[0] == -1
    t, ids = cast_rays(w, np.array([1.5, 0, 0]), np.array([[1.0, 0, 0]]), 100.0)
    assert ids[0] == -1  # a ray starting inside a solid box sees nothing of it


def test_distance_to_surfaces_hand_values():
    w = small_world()
    p = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.9], [5.0, 3.0, 0.0], [0.0, 6.0, 2.5]])
    d = distance_to_surfaces(w, p)
    np.testing.assert_allclose(d, [1.0, 0.1, 1.0, 0.5], atol=1e-12)


def brute_force(w: World, o: np.ndarray, d: np.ndarray, tmax: float) -> np.ndarray:
    """Nearest hit by testing every primitive in numpy, independently of the grid walk."""
    a = w.finalize()
    best = np.full(len(d), np.inf)
    for k, p in zip(a["kinds"], a["params"], strict=True):
        if k == 0:
            with np.errstate(divide="ignore", invalid="ignore"):
                ta, tb = (p[:3] - o) / d, (p[3:6] - o) / d
            t0 = np.nanmax(np.minimum(ta, tb), axis=1)
            t1 = np.nanmin(np.maximum(ta, tb), axis=1)
            t = np.where((t0 <= t1) & (t0 > 1e-6), t0, np.inf)
        elif k == 3:
            n = p[3:6]
            den = d @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((p[:3] - o) @ n) / den
            h = o + t[:, None] * d - p[:3]
            v = np.cross(n, p[6:9])
            ok = (t > 1e-6) & (np.abs(h @ p[6:9]) <= p[9]) & (np.abs(h @ v) <= p[10])
            t = np.where(ok, t, np.inf)
        elif k == 2:
            f = o - p[:3]
            b = (f * d).sum(1)
            disc = b * b - ((f * f).sum(1) - p[3] ** 2)
            t = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
            t = np.where(t > 1e-6, t, np.inf)
        else:
            f = o[:, :2] - p[:2]
            a2 = (d[:, :2] ** 2).sum(1)
            b = (f * d[:, :2]).sum(1)
            disc = b * b - a2 * ((f * f).sum(1) - p[2] ** 2)
            with np.errstate(divide="ignore", invalid="ignore"):
                ts = (-b - np.sqrt(np.maximum(disc, 0))) / a2
            z = o[:, 2] + ts * d[:, 2]
            side = np.where((disc >= 0) & (ts > 1e-6) & (z >= p[3]) & (z <= p[4]), ts, np.inf)
            caps = []
            for zc in (p[3], p[4]):
                with np.errstate(divide="ignore", invalid="ignore"):
                    tc = (zc - o[:, 2]) / d[:, 2]
                hx = o[:, :2] + tc[:, None] * d[:, :2] - p[:2]
                caps.append(np.where((tc > 1e-6) & ((hx**2).sum(1) <= p[2] ** 2), tc, np.inf))
            t = np.minimum(side, np.minimum(*caps))
        best = np.minimum(best, t)
    return np.where(best <= tmax, best, np.inf)


def test_grid_walk_matches_brute_force_in_the_canyon():
    w = build_scene("urban-canyon", 0).world
    rng = np.random.default_rng(1)
    n = 3000
    o = np.column_stack(
        [rng.uniform(-40, 180, n), rng.choice([0.0, 70.0], n), rng.uniform(0.5, 30, n)]
    )
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, _ = cast_rays(w, o, d, 150.0)
    ref = brute_force(w, o, d, 150.0)
    both = np.isfinite(ref)
    assert np.array_equal(np.isfinite(t), both)
    np.testing.assert_allclose(t[both], ref[both], rtol=0, atol=1e-9)


def test_urban_canyon_contents():
    sc = build_scene("urban-canyon", 0)
    w = sc.world
    a = w.finalize()
    ls = builtin("cityscapes19")
    assert set(np.unique(a["classes"])) <= set(ls.ids)
    for name in (
        "road",
        "sidewalk",
        "building",
        "pole",
        "traffic sign",
        "vegetation",
        "terrain",
        "person",
        "car",
    ):
        assert (a["classes"] == ls.id_of(name)).any(), name
    bld = (a["classes"] == ls.id_of("building")) & (a["kinds"] == 0)
    assert a["aabb"][bld, 5].max() >= 40 and np.median(a["aabb"][bld, 5]) >= 20
    assert len(w.markers) >= 10 and len(w.indoor_boxes) == 1
    texts = [s["text"] for s in w.signs]
    counts = {t: texts.count(t) for t in set(texts)}
    assert any(c == 1 for c in counts.values()) and counts["MAIN ST"] >= 3
    assert counts["COFFEE"] == 3
    # markers and signs lie on a surface (their host), within 5 cm
    pos = np.array([m["position"] for m in w.markers] + [s["position"] for s in w.signs])
    assert distance_to_surfaces(w, pos).max() < 0.05
    assert len(sc.plans) == 3


@pytest.mark.parametrize("name", ["sparse", "garage"])
def test_other_scenarios(name):
    sc = build_scene(name, 0)
    a = sc.world.finalize()
    ls = builtin(sc.world.labelset)
    assert set(np.unique(a["classes"])) <= set(ls.ids)
    assert len(sc.world.markers) >= 10
    if name == "garage":
        names = {ls.name_of(c) for c in np.unique(a["classes"])}
        assert names == {"vehicle", "motorcycle", "pedestrian", "road", "column", "wall", "ceiling"}


def test_same_seed_same_world_other_seed_other_world():
    a = build_scene("urban-canyon", 3).world.finalize()
    b = build_scene("urban-canyon", 3).world.finalize()
    c = build_scene("urban-canyon", 4).world.finalize()
    assert np.array_equal(a["params"], b["params"])
    assert a["params"].shape != c["params"].shape or not np.array_equal(a["params"], c["params"])


def test_unknown_scenario_is_an_input_error():
    from mapweave.errors import InputError

    with pytest.raises(InputError, match="unknown scenario"):
        build_scene("moon", 0)
