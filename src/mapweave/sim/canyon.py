"""Scenario ``urban-canyon``: a street grid between tall buildings, with an indoor hall.

Layout (world frame, metres; x east, y north, z up): east-west streets MAIN ST (y = 0) and
HARBOR RD (y = 70), north-south streets 1ST AVE (x = 0), 2ND AVE (x = 70) and 3RD AVE
(x = 140). Streets are 18 m wide (12 m road, 3 m raised sidewalks). Blocks hold 2 x 2
buildings 20-45 m tall with alleys between them; one block is a park, and the block north of
MAIN ST between 2ND and 3RD AVE holds the CENTRAL HALL, an indoor hall (40 x 29 x 8 m) entered
through a 12 m wide, 6 m high opening facing MAIN ST. Street lights, trees, parked cars,
pedestrians, street-name signs at every intersection (the same name repeats along a street),
house numbers beside doors (numbers repeat between streets), shop signs (some unique, COFFEE
three times) and 12 reflective tape markers (8 outdoors, 4 in the hall). The hall's floor is
labelled ``sidewalk`` and its columns ``building`` (Cityscapes-19 has no indoor classes).

Flight plans, planned as a collaborative mission with common places: uav0 flies MAIN ST east,
2ND AVE north, HARBOR RD east and 3RD AVE south; uav1 takes off on MAIN ST at 3RD AVE, loops
through the hall and flies MAIN ST west to 1ST AVE; uav2 comes down 2ND AVE from the north
(meeting uav0's route, opposite way) and turns east on MAIN ST (towards uav1, opposite way),
then flies uav0's loop backwards. Within 40 s all three pass 2ND AVE / MAIN ST. Outdoors all
fly at 6-7 m: above about 8.6 m the Mid-360's lowest beam (-7 degrees) meets no ground within
its 70 m range, and near it the ground is sparse, so the odometry's vertical axis is degenerate
(measured on the 40 s routes: uav2 odometry ATE 0.27 m at 9-10 m against 0.015 m at 6 m; uav0
0.052 m at 8-10 m, z 0.34 m off after 40 s, against 0.014 m at 6.5-7 m; uav1 0.011 m with its
last leg at 8 m against 0.006 m at 6 m). Flying lower is a mission-design choice: it gives the
LiDAR ground to see, it does not make the odometry's z observable without it.
"""

from __future__ import annotations

import copy

import numpy as np

from mapweave.sim.raycast import cast_rays
from mapweave.sim.scene import Builder, FlightPlan, Scene
from mapweave.sim.world import World

EW = {"MAIN ST": 0.0, "HARBOR RD": 70.0}  # name -> y
NS = {"1ST AVE": 0.0, "2ND AVE": 70.0, "3RD AVE": 140.0}  # name -> x
XB = ((-50.0, -9.0), (9.0, 61.0), (79.0, 131.0), (149.0, 190.0))
YB = ((-50.0, -9.0), (9.0, 61.0), (79.0, 120.0))
PARK = (1, 0)  # (x index, y index) of the park block
HALL_BLOCK = (2, 1)
HALL = (84.0, 9.0, 126.0, 40.0)  # outer footprint; walls 1 m thick
HALL_INDOOR = (85.0, 10.0, 0.0, 125.0, 39.0, 8.0)
SHOPS = [
    "BAKERY",
    "COFFEE",
    "PHARMACY",
    "CAFE LUNA",
    "COFFEE",
    "BOOKS",
    "HOTEL ASTORIA",
    "COFFEE",
    "FLOWERS",
    "BANK",
]


def build(seed: int) -> Scene:
    rng = np.random.default_rng(seed)
    w = World(labelset="cityscapes19", no_hit_class=10)
    b = Builder(w, rng)
    b.box((-60, -60, -1), (200, 130, 0), "road", "asphalt")
    for ix, (x0, x1) in enumerate(XB):
        for iy, (y0, y1) in enumerate(YB):
            b.box((x0 - 3, y0 - 3, 0), (x1 + 3, y1 + 3, 0.15), "sidewalk", "paving")
            if (ix, iy) == PARK:
                _park(b, x0, x1, y0, y1)
            elif (ix, iy) == HALL_BLOCK:
                _hall(b)
                _buildings(b, x0, x1, 43.0, y1, nx=2, ny=1)
            else:
                _buildings(b, x0, x1, y0, y1)
    b.probe = copy.deepcopy(w)  # facades only: ray queries while signs are being added
    _facade_details(b)
    _street_furniture(b)
    plans = [
        FlightPlan(
            "uav0",
            np.array(
                [
                    (-20, 0, 0.2),
                    (-5, 0, 6.5),
                    (70, 0, 6.5),
                    (70, 70, 7),
                    (140, 70, 7),
                    (140, 0, 6.5),
                    (-20, 0, 6.5),
                ],
                float,
            ),
            4.0,
        ),
        FlightPlan(
            "uav1",
            np.array(
                [
                    (134, -2, 0.2),
                    (122, -2, 6),
                    (106, -2, 4),
                    (106, 16, 3.5),
                    (112, 25, 3.5),
                    (106, 33, 3.5),
                    (100, 25, 3.5),
                    (104, 16, 3.5),
                    (104, -2, 5),
                    (90, -2, 6),
                    (0, -2, 6),
                    (0, 70, 7),
                    (70, 70, 7),
                ],
                float,
            ),
            3.5,
        ),
        FlightPlan(
            "uav2",
            np.array(
                [
                    (70, 112, 0.2),
                    (70, 97, 6),
                    (70, 70, 6),
                    (70, 0, 6),
                    (140, 0, 6),
                    (140, 70, 7),
                    (70, 70, 7),
                ],
                float,
            ),
            4.0,
        ),
    ]
    return Scene("urban-canyon", w, plans, lidar="mid360", routes={"drive": _drive()})


def _drive() -> FlightPlan:
    """The street centre lines as waypoint pairs (start, end): the randomized ground drives of
    :mod:`mapweave.learning.simrandom`; no agent flies it."""
    pairs = [((-45.0, y, 0.0), (185.0, y, 0.0)) for y in EW.values()]
    pairs += [((x, -45.0, 0.0), (x, 115.0, 0.0)) for x in NS.values()]
    return FlightPlan("drive", np.array([p for ab in pairs for p in ab], float), 6.0, tilt=False)


def _buildings(b: Builder, x0, x1, y0, y1, nx: int = 2, ny: int = 2) -> None:
    xs = _split(b.rng, x0, x1, nx)
    ys = _split(b.rng, y0, y1, ny)
    for xa, xb in xs:
        for ya, yb in ys:
            mat = ("facade_a", "facade_b", "facade_c")[b.rng.integers(3)]
            b.box((xa, ya, 0), (xb, yb, b.rng.uniform(20, 45)), "building", mat, b.instance())


def _split(rng, a: float, c: float, n: int) -> list[tuple[float, float]]:
    if n == 1:
        return [(a, c)]
    m = a + (c - a) * rng.uniform(0.4, 0.6)
    g = rng.uniform(2.0, 4.0) / 2
    return [(a, m - g), (m + g, c)]


def _park(b: Builder, x0, x1, y0, y1) -> None:
    b.box((x0, y0, 0.15), (x1, y1, 0.2), "terrain", "grass")
    for x in np.arange(x0 + 5, x1 - 3, 9.0):
        for y in np.arange(y0 + 5, y1 - 3, 9.0):
            if b.rng.random() < 0.7:
                b.tree(x + b.rng.uniform(-2, 2), y + b.rng.uniform(-2, 2), 0.2)
    for _ in range(4):
        b.person(b.rng.uniform(x0 + 2, x1 - 2), b.rng.uniform(y0 + 2, y1 - 2), 0.2)


def _hall(b: Builder) -> None:
    x0, y0, x1, y1 = HALL
    h = 8.0
    walls = [
        ((x0, y0, 0), (99, y0 + 1, h)),
        ((111, y0, 0), (x1, y0 + 1, h)),
        ((99, y0, 6), (111, y0 + 1, h)),
        ((x0, y1 - 1, 0), (x1, y1, h)),
        ((x0, y0, 0), (x0 + 1, y1, h)),
        ((x1 - 1, y0, 0), (x1, y1, h)),
    ]
    for lo, hi in walls:
        b.box(lo, hi, "building", "concrete")
    b.box((x0, y0, h), (x1, y1, 26.0), "building", "facade_b", b.instance())
    b.w.indoor_boxes.append(HALL_INDOOR)
    for cx, cy in ((92, 20), (92, 31), (118, 20), (118, 31)):
        b.w.add_cylinder(cx, cy, 0.4, 0.15, h, b.cls("building"), "concrete", 0)
    b.car(120.0, 35.0, along_x=True)
    b.person(95.0, 35.0)
    b.person(115.0, 14.0)
    b.sign("HALL A", "notice", (105.0, y1 - 1.03, 4.0), (0, -1, 0), (2.0, 0.6), host="wall")
    b.sign("CENTRAL HALL", "shop", (105.0, y0 - 0.03, 7.0), (0, -1, 0), (5.0, 0.9), host="facade")
    for c, n in (
        ((86.0 - 0.99, 25.0, 2.5), (1, 0, 0)),
        ((125.0 - 0.01, 22.0, 3.0), (-1, 0, 0)),
        ((98.0, 39.0 - 0.01, 1.8), (0, -1, 0)),
        ((112.0, 10.01, 2.2), (0, 1, 0)),
    ):
        b.marker(c, n, "building")


def _facade_hit(b: Builder, origin, direction):
    """Hit point and outward normal of the facade seen from ``origin``, or None."""
    t, pid = cast_rays(b.probe, np.asarray(origin, float), np.asarray([direction], float), 12.0)
    if pid[0] < 0 or b.probe.classes[pid[0]] != b.cls("building"):
        return None
    return np.asarray(origin, float) + t[0] * np.asarray(direction, float)


def _facade_details(b: Builder) -> None:
    """House numbers, shop signs and outdoor markers, placed by casting rays at the facades."""
    shops = list(SHOPS)
    for y in EW.values():
        for side in (-1, 1):
            for k, x in enumerate(np.arange(-40.0, 186.0, 12.0)):
                if min(abs(x - xs) for xs in NS.values()) < 14:
                    continue
                _house_number(b, (x + 0.5, y, 2.6), (0, side, 0), 2 * k + (side > 0))
                if k % 3 == 2 and shops and _shop(b, shops[0], (x + 6.0, y, 4.4), (0, side, 0)):
                    shops.pop(0)
    for x in NS.values():
        for side in (-1, 1):
            for k, y in enumerate(np.arange(-40.0, 118.0, 12.0)):
                if min(abs(y - ys) for ys in EW.values()) < 14:
                    continue
                _house_number(b, (x, y + 0.5, 2.6), (side, 0, 0), 2 * k + (side > 0))
    for x, y, z, d in (
        (20, 0, 3.0, 1),
        (120, 0, 6.0, -1),
        (100, 0, 2.5, -1),
        (150, 0, 4.0, 1),
        (70, 35, 3.5, -1),
        (70, 52, 2.2, 1),
        (100, 70, 5.0, -1),
        (0, 40, 3.0, 1),
    ):
        dirn = (0, d, 0) if y in EW.values() else (d, 0, 0)
        if (p := _facade_hit(b, (x, y, z), dirn)) is not None:
            b.marker(p - 0.01 * np.asarray(dirn, float), -np.asarray(dirn, float), "building")


def _house_number(b: Builder, origin, dirn, number: int) -> None:
    if (p := _facade_hit(b, origin, dirn)) is not None:
        n = -np.asarray(dirn, float)
        b.sign(str(number + 1), "house_number", p + 0.03 * n, n, (0.6, 0.4), host="facade")


def _shop(b: Builder, text: str, origin, dirn) -> bool:
    if (p := _facade_hit(b, origin, dirn)) is None:
        return False
    n = -np.asarray(dirn, float)
    b.sign(text, "shop", p + 0.04 * n, n, (0.5 * len(text) + 0.8, 1.0), host="facade")
    return True


def _street_furniture(b: Builder) -> None:
    rng = b.rng
    for horizontal, streets, other, span in (
        (True, EW, NS, (-48, 188)),
        (False, NS, EW, (-48, 118)),
    ):
        for _, c in streets.items():
            for s in np.arange(span[0], span[1], 1.0):
                near = min(abs(s - o) for o in other.values()) < 12
                for side in (-1, 1):

                    def at(off, s=s, side=side, c=c, h=horizontal):
                        return (s, c + side * off) if h else (c + side * off, s)

                    if near:
                        continue
                    if s % 25 == 0:
                        b.pole(*at(6.6), 7.0)
                    elif s % 7 == 0 and rng.random() < 0.45:
                        b.car(*at(4.9), along_x=horizontal)
                    elif s % 11 == 0 and rng.random() < 0.5:
                        b.tree(*at(7.8), 0.15)
                    elif s % 5 == 0 and rng.random() < 0.25:
                        b.person(*at(rng.uniform(6.6, 8.5)))
    for xname, x in NS.items():
        for yname, y in EW.items():
            b.pole(x + 7.4, y + 7.4, 3.7, r=0.06)
            b.sign(yname, "street_name", (x + 7.48, y + 7.4, 3.4), (1, 0, 0), (1.6, 0.4))
            b.sign(xname, "street_name", (x + 7.4, y + 7.48, 2.9), (0, 1, 0), (1.6, 0.4))
            b.pole(x - 7.4, y - 7.4, 2.8, r=0.05)
            if (x + y) % 140 == 0:
                b.sign("STOP", "stop", (x - 7.4, y - 7.55, 2.5), (0, -1, 0), (0.7, 0.7))
            else:
                b.sign("30", "speed", (x - 7.4, y - 7.55, 2.5), (0, -1, 0), (0.65, 0.65))
