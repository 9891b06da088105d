"""Scenarios ``sparse`` (a feature-poor open site) and ``garage`` (an underground car park).

``sparse``: grass land with one road along x, three low buildings far apart, a few trees, cars,
three text signs and 10 marker posts (reflective tape on 1.6 m posts); three UAVs fly 9 m
above the road, one of them in the opposite direction. Classes: Cityscapes-19.

``garage``: a 100 x 60 x 3 m underground garage (label set garage8: vehicle, motorcycle,
pedestrian, road, column, wall, ceiling, noise). Square columns every 8 m in three rows,
cars parked perpendicular between them, motorcycles, pedestrians, bay numbers painted on the
columns (class column), EXIT signs on the walls (class wall), 12 tape markers on columns. Three
ground robots (LiDAR 0.45 m above the floor, no tilt) drive the aisles. Rays that leave
through nothing (impossible here: the garage is closed) would get class ``noise``. Route
``loop`` (``Scene.routes``, flown by no agent by default): one robot around the first two
aisles, ending 16 m past its start on the same aisle and heading (a loop closure).
"""

from __future__ import annotations

import numpy as np

from mapweave.sim.scene import Builder, FlightPlan, Scene
from mapweave.sim.world import World


def build_sparse(seed: int) -> Scene:
    rng = np.random.default_rng(seed)
    w = World(labelset="cityscapes19", no_hit_class=10)
    b = Builder(w, rng)
    b.box((-60, -80, -1), (260, 80, 0), "terrain", "grass")
    b.box((-50, -5, 0), (250, 5, 0.03), "road", "asphalt")
    for cx, cy in ((40, 25), (120, -30), (180, 22)):
        sx, sy, h = rng.uniform(14, 22), rng.uniform(10, 16), rng.uniform(6, 12)
        b.box(
            (cx - sx / 2, cy - sy / 2, 0),
            (cx + sx / 2, cy + sy / 2, h),
            "building",
            ("facade_a", "facade_b", "facade_c")[rng.integers(3)],
            b.instance(),
        )
    for x in rng.uniform(0, 200, 6):
        b.tree(x, rng.choice([-1, 1]) * rng.uniform(9, 25))
    for x in (70.0, 150.0):
        b.car(x, -3.0, along_x=True)
    for k, (x, text) in enumerate(((30.0, "ROUTE 9"), (100.0, "DEPOT"), (170.0, "EXIT 4"))):
        side = 1 if k % 2 else -1
        b.pole(x, side * 6.5, 3.0, z0=0.0, r=0.06)
        b.sign(text, "notice", (x + 0.08, side * 6.5, 2.6), (1, 0, 0), (1.4, 0.5))
    for k, x in enumerate(np.linspace(10, 190, 10)):
        side = 1 if k % 2 else -1
        y = side * rng.uniform(6.5, 9.0)
        b.box((x - 0.12, y - 0.12, 0), (x + 0.12, y + 0.12, 1.6), "pole", "metal", b.instance())
        b.marker((x, y - side * 0.13, 1.3), (0, -side, 0), "pole", size=0.2)
    plans = [  # 9 m: above the tree crowns (at most ~7.5 m)
        FlightPlan("uav0", np.array([(0, 0, 0.2), (14, 0, 9), (200, 0, 9), (200, 30, 9)]), 4.0),
        FlightPlan(
            "uav1", np.array([(205, 3, 0.2), (191, 3, 9), (60, 3, 9), (20, 3, 9), (0, -30, 9)]), 4.0
        ),
        FlightPlan(
            "uav2",
            np.array(
                [
                    (60, -40, 0.2),
                    (60, -26, 9),
                    (60, 20, 9),
                    (140, 20, 9),
                    (140, -20, 9),
                    (200, -20, 9),
                ]
            ),
            4.0,
        ),
    ]
    return Scene("sparse", w, plans, lidar="mid360")


COLS_X = np.arange(8.0, 89.0, 8.0)
COLS_Y = (15.0, 30.0, 45.0)
AISLES_Y = (7.5, 22.5, 37.5, 52.5)


def build_garage(seed: int) -> Scene:
    rng = np.random.default_rng(seed)
    w = World(labelset="garage8", no_hit_class=7)
    b = Builder(w, rng)
    b.box((-3, -3, -1), (103, 63, 0), "road", "asphalt")
    b.box((-3, -3, 3.0), (103, 63, 3.5), "ceiling", "concrete")
    for lo, hi in (
        ((-3, -3, 0), (0, 63, 3)),
        ((100, -3, 0), (103, 63, 3)),
        ((0, -3, 0), (100, 0, 3)),
        ((0, 60, 0), (100, 63, 3)),
    ):
        b.box(lo, hi, "wall", "concrete")
    w.indoor_boxes.append((0.0, 0.0, 0.0, 100.0, 60.0, 3.0))
    for j, cy in enumerate(COLS_Y):
        for i, cx in enumerate(COLS_X):
            b.box(
                (cx - 0.3, cy - 0.3, 0),
                (cx + 0.3, cy + 0.3, 3.0),
                "column",
                "concrete",
                b.instance(),
            )
            for side in (-1, 1):
                b.sign(
                    f"{chr(65 + j)}{2 * i + (side > 0) + 1:02d}",
                    "notice",
                    (cx, cy + side * 0.32, 1.7),
                    (0, side, 0),
                    (0.5, 0.25),
                    cls="column",
                    host="column",
                )
            if i + 1 < len(COLS_X):
                for side in (-1, 1):
                    r = rng.random()
                    if r < 0.55:
                        b.car(cx + 4.0, cy + side * 2.6, along_x=False, cls="vehicle")
                    elif r < 0.7:
                        b.car(
                            cx + 4.0 + rng.uniform(-2, 2),
                            cy + side * 1.5,
                            along_x=False,
                            cls="motorcycle",
                            size=(2.0, 0.7),
                        )
    for _ in range(8):
        off = rng.choice([-1, 1]) * rng.uniform(1.3, 2.4)  # beside the robots' aisle centre
        b.person(rng.uniform(5, 95), rng.choice(AISLES_Y) + off, 0.0, cls="pedestrian")
    for x in (0.02, 99.98):
        b.sign(
            "EXIT",
            "stop",
            (x, 30.0, 2.2),
            (1 if x < 50 else -1, 0, 0),
            (1.0, 0.4),
            cls="wall",
            host="wall",
        )
    for k, (cx, cy) in enumerate(
        (
            (16, 15),
            (40, 15),
            (72, 15),
            (24, 30),
            (56, 30),
            (88, 30),
            (8, 45),
            (32, 45),
            (64, 45),
            (80, 45),
            (48, 15),
            (16, 45),
        )
    ):
        side = -1 if k % 2 else 1
        b.marker((cx + side * 0.31, cy, 1.0), (side, 0, 0), "column", size=0.2)
    z = 0.45
    plans = [
        FlightPlan(
            "ugv0",
            np.array([(4, 7.5, z), (96, 7.5, z), (96, 22.5, z), (4, 22.5, z), (4, 37.5, z)]),
            1.5,
            tilt=False,
        ),
        FlightPlan(
            "ugv1",
            np.array([(96, 37.5, z), (4, 37.5, z), (4, 22.5, z), (96, 22.5, z), (96, 52.5, z)]),
            1.5,
            tilt=False,
        ),
        FlightPlan(
            "ugv2",
            np.array([(50, 52.5, z), (96, 52.5, z), (96, 7.5, z), (4, 7.5, z), (4, 52.5, z)]),
            1.5,
            tilt=False,
        ),
    ]
    loop = FlightPlan(
        "ugv-loop",
        np.array(
            [(20, 7.5, z), (96, 7.5, z), (96, 22.5, z), (4, 22.5, z), (4, 7.5, z), (36, 7.5, z)]
        ),
        1.5,
        tilt=False,
    )
    return Scene("garage", w, plans, lidar="vlp16", routes={"loop": loop})
