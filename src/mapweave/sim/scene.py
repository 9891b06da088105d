"""What a scenario builds (a :class:`Scene`: world and flight plans) and the object builders
the scenarios share (:class:`Builder`: trees, people, cars, poles, text signs, tape markers).

Below the scenarios (:mod:`mapweave.sim.canyon`, :mod:`mapweave.sim.garage`) and their registry
(:mod:`mapweave.sim.scenarios`), so that a scenario module and the registry that names it do
not import each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapweave.labels import builtin
from mapweave.sim.textures import text_texture
from mapweave.sim.world import World


@dataclass
class FlightPlan:
    """A route: waypoints (K, 3) in the world frame, flown at ``speed`` m/s, then repeated
    (back and forth) if the mission lasts longer than one pass. The first waypoint is the
    take-off point on the ground."""

    name: str
    waypoints: np.ndarray
    speed: float = 4.0
    tilt: bool = True  # a multirotor tilts with its acceleration; a ground robot does not


@dataclass
class Scene:
    name: str
    world: World
    plans: list[FlightPlan]
    lidar: str = "mid360"
    notes: list[str] = field(default_factory=list)
    #: optional named routes that no agent flies by default (``agent_plans`` ignores them),
    #: e.g. ``loop``: a closed circuit that comes back over its start, for loop-closure tests
    routes: dict[str, FlightPlan] = field(default_factory=dict)


class Builder:
    """Adds common objects to a world, with classes named in the world's label set."""

    def __init__(self, world: World, rng: np.random.Generator):
        self.w = world
        self.rng = rng
        self.ls = builtin(world.labelset)
        self.next_instance = 1
        self.probe: World | None = None

    def cls(self, name: str) -> int:
        return self.ls.id_of(name)

    def instance(self) -> int:
        self.next_instance += 1
        return self.next_instance - 1

    def box(self, lo, hi, cls: str, material: str, instance: int = 0) -> int:
        return self.w.add_box(
            np.asarray(lo, float), np.asarray(hi, float), self.cls(cls), material, instance
        )

    def tree(self, x: float, y: float, z0: float = 0.0, cls: str = "vegetation") -> None:
        i = self.instance()
        h = self.rng.uniform(2.5, 3.5)
        r = self.rng.uniform(1.4, 2.2)
        self.w.add_cylinder(x, y, 0.2, z0, z0 + h + 0.5, self.cls(cls), "bark", i)
        self.w.add_sphere((x, y, z0 + h + r * 0.8), r, self.cls(cls), "leaves", i)

    def person(self, x: float, y: float, z0: float = 0.15, cls: str = "person") -> None:
        i = self.instance()
        h = self.rng.uniform(1.45, 1.65)
        self.w.add_cylinder(x, y, 0.22, z0, z0 + h, self.cls(cls), "cloth", i)
        self.w.add_sphere((x, y, z0 + h + 0.13), 0.12, self.cls(cls), "skin", i)

    def car(self, x: float, y: float, along_x: bool, cls: str = "car", size=(4.3, 1.8)) -> None:
        i = self.instance()
        mat = ("car_paint", "car_blue", "car_white", "metal")[self.rng.integers(4)]
        L, W = size
        hx, hy = (L / 2, W / 2) if along_x else (W / 2, L / 2)
        self.w.add_box((x - hx, y - hy, 0.3), (x + hx, y + hy, 1.05), self.cls(cls), mat, i)
        cx, cy = (hx * 0.5, hy * 0.9) if along_x else (hx * 0.9, hy * 0.5)
        self.w.add_box((x - cx, y - cy, 1.05), (x + cx, y + cy, 1.5), self.cls(cls), mat, i)
        self.w.add_box(
            (x - hx * 0.9, y - hy * 0.9, 0.0),
            (x + hx * 0.9, y + hy * 0.9, 0.3),
            self.cls(cls),
            "metal",
            i,
        )

    def pole(
        self, x: float, y: float, h: float, z0: float = 0.15, r: float = 0.1, cls: str = "pole"
    ) -> int:
        return self.w.add_cylinder(x, y, r, z0, z0 + h, self.cls(cls), "metal", self.instance())

    def sign(
        self,
        text: str,
        kind: str,
        center,
        normal,
        size,
        cls: str = "traffic sign",
        host: str = "pole",
    ) -> None:
        """A text sign: a textured quad facing ``normal`` (horizontal), recorded in world.signs."""
        n = np.asarray(normal, float)
        n /= np.linalg.norm(n)
        u = np.cross([0.0, 0.0, 1.0], n)  # right-hand side of a viewer facing the sign
        wdt, hgt = size
        tex = text_texture(text, kind, wdt, hgt)
        inst = self.instance()
        self.w.add_quad(center, n, u, wdt / 2, hgt / 2, self.cls(cls), "sign", inst, tex)
        self.w.signs.append(
            dict(
                id=len(self.w.signs),
                text=text,
                kind=kind,
                cls=cls,
                class_id=self.cls(cls),
                position=list(map(float, center)),
                facing=n.tolist(),
                size=[wdt, hgt],
                host=host,
                instance=inst,
            )
        )

    def marker(self, center, normal, cls: str, size: float = 0.3) -> None:
        """A square of reflective tape (high LiDAR intensity) on a surface facing ``normal``."""
        n = np.asarray(normal, float)
        n /= np.linalg.norm(n)
        up = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        u = np.cross(up, n)
        c = np.asarray(center, float)
        self.w.add_quad(c, n, u, size / 2, size / 2, self.cls(cls), "tape", self.instance())
        self.w.markers.append(
            dict(
                id=len(self.w.markers),
                position=c.tolist(),
                normal=n.tolist(),
                size=size,
                class_id=self.cls(cls),
            )
        )


def marker_pairs(markers: list[dict]) -> list[dict]:
    """Every pair of markers with their true Euclidean distance."""
    out = []
    for i in range(len(markers)):
        for j in range(i + 1, len(markers)):
            d = np.linalg.norm(np.subtract(markers[i]["position"], markers[j]["position"]))
            out.append(dict(a=markers[i]["id"], b=markers[j]["id"], distance=float(d)))
    return out
