"""A static synthetic world: analytic primitives with a class, an instance and a material.

Primitives (all in the world frame, metres, z up):

- ``BOX``: axis-aligned box, params ``(xmin, ymin, zmin, xmax, ymax, zmax)``;
- ``CYLINDER``: vertical capped cylinder, params ``(cx, cy, radius, z0, z1)``;
- ``SPHERE``: params ``(cx, cy, cz, radius)``;
- ``QUAD``: two-sided rectangle, params ``(cx, cy, cz, nx, ny, nz, ux, uy, uz, hu, hv)`` with unit
  normal ``n``, unit in-plane axis ``u`` (texture u, left to right when looking at the front, i.e.
  against ``n``), ``v = n x u`` (texture v, bottom to top) and half sizes ``hu``, ``hv``.

Each primitive has a class id (of the world's label set), an instance id, a material (see
:data:`MATERIALS`: colour, LiDAR reflectivity, dropout) and optionally a texture (an RGB image
mapped onto a quad, used for text signs). The world is static: people and cars do not move.
:meth:`World.finalize` packs everything into arrays and builds the uniform xy grid the ray
caster (:mod:`mapweave.sim.raycast`) traverses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BOX, CYLINDER, SPHERE, QUAD = 0, 1, 2, 3
NPARAM = 11


@dataclass(frozen=True)
class Material:
    """Surface appearance; ``pattern`` selects a procedural texture (:mod:`.shading`)."""

    name: str
    color: tuple[float, float, float]  # linear RGB albedo in [0, 1]
    reflectivity: float  # LiDAR reflectivity in [0, 1] (intensity ~ 255 * reflectivity * cos)
    dropout: float = 0.0  # extra probability that a LiDAR return is lost
    pattern: str = "plain"  # plain | facade | asphalt | noise | tape


MATERIALS: tuple[Material, ...] = (
    Material("asphalt", (0.22, 0.22, 0.24), 0.12, pattern="asphalt"),
    Material("concrete", (0.55, 0.54, 0.50), 0.30, pattern="noise"),
    Material("facade_a", (0.62, 0.52, 0.42), 0.35, pattern="facade"),
    Material("facade_b", (0.45, 0.47, 0.52), 0.30, pattern="facade"),
    Material("facade_c", (0.70, 0.66, 0.58), 0.40, pattern="facade"),
    Material("metal", (0.50, 0.50, 0.52), 0.45),
    Material("car_paint", (0.60, 0.08, 0.08), 0.50),
    Material("car_blue", (0.10, 0.18, 0.55), 0.50),
    Material("car_white", (0.85, 0.85, 0.85), 0.60),
    Material("bark", (0.30, 0.20, 0.12), 0.25, pattern="noise"),
    Material("leaves", (0.18, 0.40, 0.12), 0.30, dropout=0.15, pattern="noise"),
    Material("cloth", (0.25, 0.30, 0.55), 0.25),
    Material("grass", (0.25, 0.50, 0.18), 0.35, pattern="noise"),
    Material("sign", (0.90, 0.90, 0.90), 0.70),
    Material("tape", (0.85, 0.85, 0.80), 1.00, pattern="tape"),
    Material("paving", (0.60, 0.58, 0.56), 0.30, pattern="noise"),
    Material("skin", (0.80, 0.62, 0.50), 0.30),
    Material("glass", (0.15, 0.20, 0.25), 0.05, dropout=0.5),
)
MATERIAL_INDEX = {m.name: i for i, m in enumerate(MATERIALS)}


@dataclass
class World:
    """A set of primitives plus what the scenario knows about them (markers, signs, hall)."""

    labelset: str = "cityscapes19"
    no_hit_class: int = 10  # class of rays that hit nothing (sky in cityscapes19)
    kinds: list[int] = field(default_factory=list)
    params: list[np.ndarray] = field(default_factory=list)
    classes: list[int] = field(default_factory=list)
    instances: list[int] = field(default_factory=list)
    materials: list[int] = field(default_factory=list)
    texture_ids: list[int] = field(default_factory=list)
    textures: list[np.ndarray] = field(default_factory=list)
    markers: list[dict] = field(default_factory=list)
    signs: list[dict] = field(default_factory=list)
    indoor_boxes: list[tuple[float, ...]] = field(default_factory=list)
    cell_size: float = 6.0
    arrays: dict | None = None

    # -- building ----------------------------------------------------------------------
    def _add(self, kind: int, p, cls: int, material: str, instance: int, texture: int) -> int:
        row = np.zeros(NPARAM)
        row[: len(p)] = p
        self.kinds.append(kind)
        self.params.append(row)
        self.classes.append(int(cls))
        self.instances.append(int(instance))
        self.materials.append(MATERIAL_INDEX[material])
        self.texture_ids.append(int(texture))
        self.arrays = None
        return len(self.kinds) - 1

    def add_box(self, lo, hi, cls: int, material: str, instance: int = 0) -> int:
        lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
        return self._add(BOX, [*lo, *hi], cls, material, instance, -1)

    def add_cylinder(self, cx, cy, r, z0, z1, cls: int, material: str, instance: int = 0) -> int:
        return self._add(CYLINDER, [cx, cy, r, z0, z1], cls, material, instance, -1)

    def add_sphere(self, c, r, cls: int, material: str, instance: int = 0) -> int:
        return self._add(SPHERE, [*c, r], cls, material, instance, -1)

    def add_quad(
        self,
        c,
        n,
        u,
        hu,
        hv,
        cls: int,
        material: str,
        instance: int = 0,
        texture: np.ndarray | None = None,
    ) -> int:
        n = np.asarray(n, float) / np.linalg.norm(n)
        u = np.asarray(u, float)
        u = u - n * (u @ n)
        u /= np.linalg.norm(u)
        tex = -1
        if texture is not None:
            self.textures.append(np.ascontiguousarray(texture, dtype=np.uint8))
            tex = len(self.textures) - 1
        return self._add(QUAD, [*c, *n, *u, hu, hv], cls, material, instance, tex)

    def __len__(self) -> int:
        return len(self.kinds)

    # -- packing -----------------------------------------------------------------------
    def finalize(self) -> dict:
        """Pack primitives into arrays and build the xy grid (cached until the next add)."""
        if self.arrays is not None:
            return self.arrays
        kinds = np.asarray(self.kinds, dtype=np.int64)
        params = np.asarray(self.params, dtype=np.float64).reshape(-1, NPARAM)
        aabb = primitive_aabbs(kinds, params)
        lo = aabb[:, :2].min(axis=0) - 1.0
        hi = aabb[:, 3:5].max(axis=0) + 1.0
        c = self.cell_size
        nx, ny = (np.ceil((hi - lo) / c).astype(int) + 1).tolist()
        ix0 = np.clip(((aabb[:, 0] - lo[0]) // c).astype(int), 0, nx - 1)
        ix1 = np.clip(((aabb[:, 3] - lo[0]) // c).astype(int), 0, nx - 1)
        iy0 = np.clip(((aabb[:, 1] - lo[1]) // c).astype(int), 0, ny - 1)
        iy1 = np.clip(((aabb[:, 4] - lo[1]) // c).astype(int), 0, ny - 1)
        ncells = (ix1 - ix0 + 1) * (iy1 - iy0 + 1)
        is_global = ncells > 0.2 * nx * ny
        cells: list[list[int]] = [[] for _ in range(nx * ny)]
        for i in np.flatnonzero(~is_global):
            for ix in range(ix0[i], ix1[i] + 1):
                for iy in range(iy0[i], iy1[i] + 1):
                    cells[ix * ny + iy].append(int(i))
        start = np.zeros(nx * ny + 1, dtype=np.int64)
        start[1:] = np.cumsum([len(cl) for cl in cells])
        items = np.asarray([i for cl in cells for i in cl], dtype=np.int64)
        zmax = np.array([aabb[cl, 5].max() if cl else -1e9 for cl in cells])
        self.arrays = dict(
            kinds=kinds,
            params=params,
            aabb=aabb,
            classes=np.asarray(self.classes, dtype=np.int32),
            instances=np.asarray(self.instances, dtype=np.int32),
            materials=np.asarray(self.materials, dtype=np.int32),
            texture_ids=np.asarray(self.texture_ids, dtype=np.int32),
            global_ids=np.flatnonzero(is_global).astype(np.int64),
            grid_lo=lo.astype(np.float64),
            cell=float(c),
            nx=int(nx),
            ny=int(ny),
            cell_start=start,
            cell_items=items,
            cell_zmax=zmax,
        )
        return self.arrays

    def is_indoor(self, points: np.ndarray, margin: float = 0.05) -> np.ndarray:
        """True for points inside one of the indoor volumes (the hall, the garage), with a
        ``margin`` so hits on the inner faces of its walls count as indoors."""
        points = np.asarray(points)
        out = np.zeros(len(points), dtype=bool)
        for b in self.indoor_boxes:
            lo, hi = np.asarray(b[:3]) - margin, np.asarray(b[3:]) + margin
            out |= np.all((points >= lo) & (points <= hi), axis=1)
        return out


def primitive_aabbs(kinds: np.ndarray, params: np.ndarray) -> np.ndarray:
    """(N, 6) axis-aligned bounds (min xyz, max xyz) of every primitive."""
    out = np.zeros((len(kinds), 6))
    for i, (k, p) in enumerate(zip(kinds, params, strict=True)):
        if k == BOX:
            out[i] = p[:6]
        elif k == CYLINDER:
            out[i] = (p[0] - p[2], p[1] - p[2], p[3], p[0] + p[2], p[1] + p[2], p[4])
        elif k == SPHERE:
            out[i] = (*(p[:3] - p[3]), *(p[:3] + p[3]))
        else:
            c, n, u, hu, hv = p[:3], p[3:6], p[6:9], p[9], p[10]
            v = np.cross(n, u)
            ext = np.abs(u) * hu + np.abs(v) * hv + 1e-3
            out[i] = (*(c - ext), *(c + ext))
    return out
