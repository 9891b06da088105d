"""Scenario ``residential``: randomized suburban streets seen from a car (the LiDAR
segmenters' domain-randomized training world).

Built for what a car-mounted scanner sees in a residential area like KITTI's: a main street
along x and a cross street along y (a T or X junction at a random x), each with a road of
random width (6-10 m, asphalt), raised kerbs (8-20 cm) and sidewalks (1.2-3 m, sometimes
missing on one side), a grass verge between road and sidewalk on some streets, front yards of
rough terrain (grass tiles tilted by a few degrees, jittered in height), houses set back 2-14 m
(4-12 m tall, some with a stepped roof, a second row behind), front fences, garden walls
(labelled fence) and hedges, trees of several shapes (one sphere, clustered spheres, a columnar
cylinder, a small conifer of stacked spheres; trunk labelled vegetation as the
SemanticKITTI -> Cityscapes mapping does), bushes, rows of parked cars along the kerb (sedan,
hatchback, van proportions; random colour and density), street lights (some with an arm over
the road) and traffic-sign poles. Every size, spacing and density is drawn from the seed's
generator, so each seed is a different street. Labels are Cityscapes-19 (road, sidewalk,
building, fence, pole, traffic sign, vegetation, terrain, car, person).

Approximations: the world is made of the simulator's primitives (axis-aligned boxes, vertical
cylinders, spheres, two-sided quads), so roofs are stepped boxes, crowns are spheres or
cylinders and terrain is tiled; nothing moves.

Agents are ground vehicles (no tilt) driving the streets with the LiDAR at about 1.73 m (the
KITTI car's); ``Scene.routes['drive']`` is the street centre polyline the domain-randomized
training data samples its sensor poses along (:mod:`mapweave.learning.simrandom`).
"""

from __future__ import annotations

import numpy as np

from mapweave.sim.scene import Builder, FlightPlan, Scene
from mapweave.sim.world import World

HALF_LENGTH = 110.0  # the main street spans x in [-110, 110]
CROSS_LENGTH = 80.0  # the cross street spans y in [-80, 80] (or one side of it)
BASE_HEIGHT = 1.65  # vehicle base above the road; the LiDAR is 8 cm above the base


class _Frame:
    """Street-local coordinates (s along the street, t across it, left positive) -> world."""

    def __init__(self, along_x: bool, offset: float):
        self.along_x = along_x
        self.offset = offset

    def xy(self, s: float, t: float) -> tuple[float, float]:
        return (s, self.offset + t) if self.along_x else (self.offset - t, s)

    def box(self, b: Builder, s0, s1, t0, t1, z0, z1, cls: str, mat: str, inst: int = 0) -> None:
        x0, y0 = self.xy(s0, t0)
        x1, y1 = self.xy(s1, t1)
        b.box((x0, y0, z0), (x1, y1, z1), cls, mat, inst)


def build(seed: int) -> Scene:
    rng = np.random.default_rng(seed)
    w = World(labelset="cityscapes19", no_hit_class=10)
    b = Builder(w, rng)
    b.box(
        (-HALF_LENGTH - 30, -CROSS_LENGTH - 30, -1),
        (HALF_LENGTH + 30, CROSS_LENGTH + 30, -0.05),
        "terrain",
        "grass",
    )
    xc = float(rng.uniform(-40, 40))  # the junction
    cross_sides = ((-1, 1), (-1,), (1,))[rng.integers(3)]
    main = _street_params(rng)
    cross = _street_params(rng)
    gap_main = (xc - cross["road"] - 1.0, xc + cross["road"] + 1.0)
    corner = cross["road"] + cross["verge"] + cross["sidewalk"] + 30.0  # the cross street's lots
    _street(
        b,
        _Frame(True, 0.0),
        (-HALF_LENGTH, HALF_LENGTH),
        main,
        gaps={s: [gap_main] for s in cross_sides},
        reserve={s: (xc - corner, xc + corner) for s in cross_sides},
    )
    lots_from = main["road"] + main["verge"] + main["sidewalk"] + 0.5
    for side in cross_sides:
        span = (main["road"], CROSS_LENGTH) if side > 0 else (-CROSS_LENGTH, -main["road"])
        yards = (lots_from, CROSS_LENGTH) if side > 0 else (-CROSS_LENGTH, -lots_from)
        _street(
            b, _Frame(False, xc), span, cross, gaps={}, reserve={}, yards=yards, second_row=False
        )
    route = np.array([(-HALF_LENGTH + 10, 0, 0), (HALF_LENGTH - 10, 0, 0)], float)
    plans = [
        FlightPlan("car0", _at(route, BASE_HEIGHT, -main["road"] / 2), 6.0, tilt=False),
        FlightPlan("car1", _at(route[::-1], BASE_HEIGHT, main["road"] / 2), 6.0, tilt=False),
    ]
    ys = (-CROSS_LENGTH + 10, 0.0) if -1 in cross_sides else (0.0, CROSS_LENGTH - 10)
    if 1 in cross_sides and -1 in cross_sides:
        ys = (-CROSS_LENGTH + 10, CROSS_LENGTH - 10)
    cross_route = np.array([(xc, ys[0], 0), (xc, ys[1], 0)], float)
    plans.append(FlightPlan("car2", _at(cross_route, BASE_HEIGHT, 0.0), 6.0, tilt=False))
    drive = np.concatenate([route, cross_route])
    return Scene(
        "residential",
        w,
        plans,
        lidar="hdl64",
        routes={"drive": FlightPlan("drive", drive, 6.0, tilt=False)},
        notes=[f"junction at x = {xc:.1f}", f"cross street sides {cross_sides}"],
    )


def _at(route: np.ndarray, z: float, lateral: float) -> np.ndarray:
    d = route[-1, :2] - route[0, :2]
    n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    out = route.copy()
    out[:, :2] += lateral * n
    out[:, 2] = z
    out[0, 2] = z
    return out


def _reserve(xc: float, cross: dict) -> tuple[float, float]:
    half = cross["road"] + cross["sidewalk"] + 2.0
    return (xc - half, xc + half)


def _street_params(rng: np.random.Generator) -> dict:
    return dict(
        road=float(rng.uniform(3.0, 5.0)),  # half-width of the road
        kerb=float(rng.uniform(0.08, 0.2)),
        sidewalk=float(rng.uniform(1.5, 4.0)),
        no_sidewalk=[bool(rng.random() < 0.15) for _ in range(2)],
        verge=float(rng.uniform(0.8, 2.5)) if rng.random() < 0.4 else 0.0,
        parked=float(rng.uniform(0.1, 0.7)),  # density of parked cars along each kerb
        setback=(float(rng.uniform(1.0, 4.0)), float(rng.uniform(4.0, 10.0))),
        tilt_deg=float(rng.uniform(0.5, 6.0)),  # terrain roughness
        trees=float(rng.uniform(0.3, 1.0)),
        fence=float(rng.uniform(0.3, 0.95)),
        shrubs=float(rng.uniform(0.2, 0.8)),
        near=float(
            rng.uniform(0.0, 0.6)
        ),  # share of houses with no front yard  # share of a yard's front under low shrubs
    )


def _in(s: float, spans) -> bool:
    return any(a <= s <= c for a, c in spans)


def _street(
    b: Builder, f: _Frame, span, p: dict, *, gaps, reserve, yards=None, second_row: bool = True
) -> None:
    """Road, kerbs, sidewalks, verges and (within ``yards``, outside ``reserve[side]``) lots,
    parked cars and street furniture of one street."""
    s0, s1 = span
    hw = p["road"]
    f.box(b, s0, s1, -hw, hw, -0.5, 0.0, "road", "asphalt")
    y0, y1 = yards if yards is not None else span
    for side in (-1, 1):
        pieces = _pieces(s0, s1, gaps.get(side, []))
        for a, c in pieces:
            _side_strip(b, f, a, c, side, p)
        t = hw + p["verge"] + (0.0 if p["no_sidewalk"][side > 0] else p["sidewalk"])
        for a, c in _pieces(max(s0, y0), min(s1, y1), gaps.get(side, [])):
            _yards(b, f, a, c, side, t, p, reserve.get(side), second_row)
            _parked_cars(b, f, a, c, side, hw, p)
            _furniture(b, f, a, c, side, hw, p)


def _pieces(s0: float, s1: float, gaps) -> list[tuple[float, float]]:
    out, a = [], s0
    for g0, g1 in sorted(gaps):
        if g0 > a:
            out.append((a, g0))
        a = max(a, g1)
    if a < s1:
        out.append((a, s1))
    return out


def _side_strip(b: Builder, f: _Frame, a: float, c: float, side: int, p: dict) -> None:
    """Kerb, verge (terrain) and sidewalk of one side between s = a and c."""
    hw, k = p["road"], p["kerb"]
    t = hw
    if p["verge"] > 0:
        _span(b, f, a, c, side, t, t + p["verge"], k, "terrain", "grass")
        t += p["verge"]
    if not p["no_sidewalk"][side > 0]:
        _span(b, f, a, c, side, t, t + p["sidewalk"], k, "sidewalk", "paving")


def _span(b, f, a, c, side, t0, t1, top, cls, mat) -> None:
    lo, hi = sorted((side * t0, side * t1))
    f.box(b, a, c, lo, hi, -0.5, top, cls, mat)


def _yards(b: Builder, f: _Frame, a, c, side: int, t: float, p: dict, reserve, second_row: bool):
    """Lots along the street: rough terrain, a front fence or hedge, a house, trees, bushes."""
    rng = b.rng
    s = a
    while s < c - 4:
        width = float(rng.uniform(10, 25))
        e = min(s + width, c)
        if reserve is not None and (reserve[0] < e and s < reserve[1]):
            s = e
            continue
        near = rng.random() < p["near"]  # a house right behind the sidewalk
        setback = float(rng.uniform(0.0, 1.0) if near else rng.uniform(*p["setback"]))
        _terrain(b, f, s, e, side, t, t + setback + 14, p)
        depth = float(rng.uniform(8, 14))
        margin = float(rng.uniform(1.0, 3.0))
        if not near:
            _front_yard(b, f, s, e, side, t, setback, p)
        if e - s > 2 * margin + 5 and rng.random() < 0.9:
            _house(b, f, s + margin, e - margin, side, t + setback, depth)
        if second_row and rng.random() < 0.6:  # a second row of buildings behind
            t2 = t + setback + depth + float(rng.uniform(4, 15))
            _house(b, f, s + 1, e - 1, side, t2, float(rng.uniform(8, 16)), tall=True)
        for _ in range(rng.poisson(3)):  # back yards, seen between the houses
            ts = float(rng.uniform(s + 1, e - 1))
            tt = t + setback + depth + float(rng.uniform(1.0, 12.0))
            _tree(b, *f.xy(ts, side * tt), p["kerb"])
        s = e


def _front_yard(b: Builder, f: _Frame, s, e, side: int, t: float, setback: float, p: dict):
    """A front fence or hedge, shrub beds, trees and bushes between the sidewalk and the house."""
    rng = b.rng
    _front(b, f, s, e, side, t + float(rng.uniform(0.0, 0.6)), p)
    _shrubs(b, f, s, e, side, t, setback, p)
    for _ in range(rng.poisson(4 * p["trees"] * min(1.0, setback / 3.0))):
        ts = float(rng.uniform(s + 1, e - 1))
        tt = t + float(rng.uniform(1.0, max(1.5, setback - 1.0)))
        _tree(b, *f.xy(ts, side * tt), p["kerb"])
    for _ in range(rng.poisson(4)):
        ts = float(rng.uniform(s + 0.5, e - 0.5))
        tt = t + float(rng.uniform(0.5, max(1.0, setback)))
        r = float(rng.uniform(0.4, 1.4))
        x, y = f.xy(ts, side * tt)
        z = p["kerb"] + r * rng.uniform(0.2, 0.7)
        b.w.add_sphere((x, y, z), r, b.cls("vegetation"), "leaves", b.instance())


def _terrain(b: Builder, f: _Frame, s0, s1, side, t0, t1, p) -> None:
    """Grass tiles (about 2 m) tilted by up to ``tilt_deg`` and lifted 0-12 cm over a slab."""
    rng = b.rng
    k = p["kerb"]
    _span(b, f, s0, s1, side, t0, t1, k, "terrain", "grass")
    sig = np.radians(p["tilt_deg"])
    for s in np.arange(s0 + 1.0, s1 - 0.5, 2.0):
        for t in np.arange(t0 + 1.0, min(t1, t0 + 12.0), 2.0):
            if rng.random() < 0.4:
                continue
            x, y = f.xy(float(s), float(side * t))
            n = np.array([rng.normal(0, sig), rng.normal(0, sig), 1.0])
            z = k + float(rng.uniform(0.02, 0.12))
            b.w.add_quad((x, y, z), n, (1.0, 0.0, 0.0), 1.1, 1.1, b.cls("terrain"), "grass")


def _front(b: Builder, f: _Frame, s0, s1, side, t, p) -> None:
    """A fence, a low garden wall (fence class) or a hedge along the lot's front, or nothing."""
    rng = b.rng
    if rng.random() > p["fence"]:
        return
    kind = rng.choice(3, p=(0.35, 0.2, 0.45))
    th = float(rng.uniform(0.04, 0.25))
    lo, hi = sorted((side * t, side * (t + th)))
    k = p["kerb"]
    gate = float(rng.uniform(s0 + 1, max(s0 + 1.5, s1 - 4)))
    for a, c in ((s0, gate), (gate + float(rng.uniform(1.0, 3.5)), s1)):
        if c - a < 0.5:
            continue
        if kind == 0:  # fence
            h = float(rng.uniform(0.8, 2.0))
            f.box(
                b, a, c, lo, hi, k, k + h, "fence", ("metal", "bark", "concrete")[rng.integers(3)]
            )
        elif kind == 1:  # garden wall
            f.box(
                b,
                a,
                c,
                lo,
                hi + side * 0.1,
                k,
                k + float(rng.uniform(0.4, 1.2)),
                "fence",
                "concrete",
            )
        else:  # hedge
            d = float(rng.uniform(0.5, 1.5))
            lo2, hi2 = sorted((side * t, side * (t + d)))
            f.box(b, a, c, lo2, hi2, k, k + float(rng.uniform(0.8, 2.5)), "vegetation", "leaves")


def _shrubs(b: Builder, f: _Frame, s0, s1, side, t, setback, p) -> None:
    """Low shrub beds (vegetation boxes 0.3-1.2 m high) over part of the front yard."""
    rng = b.rng
    s = s0
    while s < s1 - 1:
        length = float(rng.uniform(1.0, 6.0))
        if rng.random() < p["shrubs"]:
            d = float(rng.uniform(0.5, max(0.6, setback)))
            a = t + float(rng.uniform(0.0, max(0.1, setback - d)))
            lo, hi = sorted((side * a, side * (a + d)))
            h = p["kerb"] + float(rng.uniform(0.3, 1.2))
            f.box(b, s, min(s + length, s1), lo, hi, p["kerb"], h, "vegetation", "leaves")
        s += length + float(rng.uniform(0.0, 3.0))


def _house(b: Builder, f: _Frame, s0, s1, side, t, depth, tall: bool = False) -> None:
    rng = b.rng
    inst = b.instance()
    h = float(rng.uniform(8, 18) if tall else rng.uniform(4, 10))
    width = (s1 - s0) * float(rng.uniform(0.6, 1.0))
    a = s0 + float(rng.uniform(0, max(0.0, s1 - s0 - width)))
    lo, hi = sorted((side * t, side * (t + depth)))
    mat = ("facade_a", "facade_b", "facade_c", "concrete")[rng.integers(4)]
    f.box(b, a, a + width, lo, hi, 0.0, h, "building", mat, inst)
    if not tall and rng.random() < 0.6:  # a stepped roof
        for i, z in enumerate((h, h + 0.8, h + 1.6)):
            inset = 0.2 + 0.25 * depth * (i + 1) / 4
            f.box(
                b,
                a + 0.3,
                a + width - 0.3,
                lo + inset,
                hi - inset,
                z,
                z + 0.8,
                "building",
                "concrete",
                inst,
            )
    if rng.random() < 0.3:  # a garage or annex
        w2 = float(rng.uniform(3, 6))
        a2 = a + width + 0.5 if rng.random() < 0.5 else a - w2 - 0.5
        f.box(b, a2, a2 + w2, lo, lo + 6, 0.0, float(rng.uniform(2.5, 3.5)), "building", mat, inst)


def _tree(b: Builder, x: float, y: float, z0: float) -> None:
    """A tree of a random shape; trunk and crown are both vegetation."""
    rng = b.rng
    i = b.instance()
    veg = b.cls("vegetation")
    shape = rng.integers(4)
    trunk_r = float(rng.uniform(0.1, 0.4))
    trunk_h = float(rng.uniform(1.5, 5.0))
    b.w.add_cylinder(x, y, trunk_r, z0, z0 + trunk_h + 0.5, veg, "bark", i)
    r = float(rng.uniform(1.0, 4.0))
    top = z0 + trunk_h
    if shape == 0:
        b.w.add_sphere((x, y, top + 0.8 * r), r, veg, "leaves", i)
    elif shape == 1:  # clustered crown
        for _ in range(rng.integers(3, 6)):
            off = rng.normal(0, 0.5 * r, 3)
            c = (x + off[0], y + off[1], top + r + 0.5 * off[2])
            b.w.add_sphere(c, r * rng.uniform(0.5, 0.8), veg, "leaves", i)
    elif shape == 2:  # columnar
        b.w.add_cylinder(x, y, 0.6 * r, top, top + 2.5 * r, veg, "leaves", i)
    else:  # conifer-like: stacked spheres shrinking upwards
        for k in range(4):
            rk = r * (1.0 - 0.2 * k)
            b.w.add_sphere((x, y, top + 0.3 * r + 1.1 * k * rk), rk, veg, "leaves", i)


def _parked_cars(b: Builder, f: _Frame, a: float, c: float, side: int, hw: float, p: dict):
    rng = b.rng
    s = a + float(rng.uniform(0, 5))
    while s < c - 6:
        length = float(rng.uniform(3.6, 5.2))
        if rng.random() < p["parked"]:
            width = float(rng.uniform(1.6, 2.0))
            t = side * (hw - 0.2 - width / 2 - float(rng.uniform(0.0, 0.4)))
            _car(b, f, s + length / 2, t, length, width)
        s += length + float(rng.uniform(0.5, 3.0))


def _car(b: Builder, f: _Frame, s: float, t: float, length: float, width: float) -> None:
    """A car of random proportions (sedan / hatchback / van): wheels, body, cabin."""
    rng = b.rng
    i = b.instance()
    mat = ("car_paint", "car_blue", "car_white", "metal")[rng.integers(4)]
    kind = rng.choice(3, p=(0.35, 0.2, 0.45))
    body_top = float(rng.uniform(0.85, 1.1))
    cabin_top = (1.4, 1.5, 1.9)[kind] + float(rng.uniform(-0.1, 0.1))
    frac = (0.5, 0.6, 0.85)[kind]
    hl, hw = length / 2, width / 2
    f.box(b, s - 0.9 * hl, s + 0.9 * hl, t - 0.9 * hw, t + 0.9 * hw, 0.0, 0.3, "car", "metal", i)
    f.box(b, s - hl, s + hl, t - hw, t + hw, 0.3, body_top, "car", mat, i)
    cl = frac * length
    c0 = s - hl + (length - cl) * (0.7 if kind == 1 else 0.5 if kind == 0 else 0.1)
    f.box(b, c0, c0 + cl, t - 0.9 * hw, t + 0.9 * hw, body_top, cabin_top, "car", mat, i)


def _furniture(b: Builder, f: _Frame, a: float, c: float, side: int, hw: float, p: dict):
    """Street lights (some with an arm over the road) and traffic-sign poles on the kerb side."""
    rng = b.rng
    k = p["kerb"]
    t = hw + p["verge"] + 0.4
    for s in np.arange(a + float(rng.uniform(5, 25)), c - 2, float(rng.uniform(20, 40))):
        x, y = f.xy(float(s), side * t)
        h = float(rng.uniform(4.0, 9.0))
        b.pole(x, y, h, z0=k, r=float(rng.uniform(0.06, 0.15)))
        if rng.random() < 0.5:
            f.box(
                b,
                s - 0.06,
                s + 0.06,
                *sorted((side * t, side * (t - 1.5))),
                k + h - 0.15,
                k + h,
                "pole",
                "metal",
            )
    for s in np.arange(a + float(rng.uniform(5, 40)), c - 2, float(rng.uniform(25, 60))):
        x, y = f.xy(float(s), side * t)
        h = float(rng.uniform(2.0, 3.0))
        b.pole(x, y, h, z0=k, r=float(rng.uniform(0.03, 0.06)))
        size = float(rng.uniform(0.45, 0.9))
        along = np.array([1.0, 0.0, 0.0] if f.along_x else [0.0, 1.0, 0.0])
        n = along * (1.0 if rng.random() < 0.5 else -1.0)  # faces traffic one way or the other
        u = np.cross([0.0, 0.0, 1.0], n)
        b.w.add_quad(
            (x + 0.06 * n[0], y + 0.06 * n[1], k + h - size / 2),
            n,
            u,
            size / 2,
            size / 2,
            b.cls("traffic sign"),
            "sign",
            b.instance(),
        )
    if rng.random() < 0.3:  # a pedestrian on the sidewalk
        s = float(rng.uniform(a, c))
        b.person(*f.xy(s, side * (t + 0.8)), k)
