"""Pinhole camera: rendered RGB with shading, textures and auto-exposure; label and range images.

Frame ``camera`` is the optical frame (z forward, x right, y down). Pixel (col, row) looks along
``((col - cx) / fx, (row - cy) / fy, 1)``, i.e. integer pixel coordinates are pixel centres, as
in OpenCV and :func:`mapweave.geometry.project_points`; no lens distortion.

Shading (approximate, no shadows or inter-reflections): outdoors ``albedo * (0.35 + 0.65
max(0, n . sun))``, indoors (hits inside the world's indoor volumes) a dim ``albedo * (0.08 +
0.05 |n_z|)``; rays that hit nothing see a sky gradient. Auto-exposure aims the frame's mean at a
target with a gain limited to [0.5, 1.6] that follows the scene with one frame of lag and a 5 %
random flicker, so indoor frames come out dim and transitions are briefly mis-exposed; then a
gamma of 1/2.2, Gaussian read noise (2 DN) and 8-bit quantisation. The label image holds the
class id of each pixel's first hit (the world's no-hit class for the sky).

Textures (text signs) are area-sampled: each pixel's footprint on the sign comes from exact ray
differentials of the pinhole (the neighbouring column's and row's rays hit the sign's plane) and
:func:`mapweave.sim.shading.texture_area` averages the texture over it on a mip-map pyramid,
so distant text blurs as in a real camera instead of aliasing. Everything else (geometry edges,
procedural patterns) is still one ray per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from mapweave.geometry import make_pose
from mapweave.sim.raycast import cast_rays, normal_one
from mapweave.sim.shading import mip_tables, quad_uv, surface_one, surface_tables, texture_area
from mapweave.sim.world import World
from mapweave.types import CameraModel

_GAMMA_LUT = (255.0 * np.linspace(0, 1, 4096) ** (1 / 2.2)).astype(np.float32)
SUN = np.array([0.45, 0.25, 0.86]) / np.linalg.norm([0.45, 0.25, 0.86])


def default_T_cam_lidar(pitch_down_deg: float = 10.0, t_lidar_cam=(0.08, 0.0, -0.06)) -> np.ndarray:
    """Camera 8 cm ahead of and 6 cm below the LiDAR, looking forward, pitched down."""
    p = np.radians(pitch_down_deg)
    z = np.array([np.cos(p), 0.0, -np.sin(p)])  # optical axis in the lidar frame
    x = np.array([0.0, -1.0, 0.0])  # image right = lidar -y
    y = np.cross(z, x)  # image down
    T_lidar_cam = make_pose(np.stack([x, y, z], axis=1), t_lidar_cam)
    from mapweave.geometry import inv

    return inv(T_lidar_cam)


def pinhole(width: int, height: int, hfov_deg: float, T_cam_lidar: np.ndarray) -> CameraModel:
    f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    return CameraModel(width, height, K, np.zeros(5), T_cam_lidar, frame_id="camera")


def pixel_rays(cam: CameraModel) -> np.ndarray:
    """(H*W, 3) unit rays in the optical frame, row-major."""
    cols, rows = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    K = cam.K
    d = np.stack(
        [(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones_like(cols, dtype=float)],
        axis=-1,
    ).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def render(
    world: World,
    cam: CameraModel,
    T_world_cam: np.ndarray,
    rays: np.ndarray | None = None,
    max_range: float = 300.0,
    primitives: bool = False,
    area_textures: bool = True,
) -> dict:
    """Linear radiance (H, W, 3), labels (H, W) uint8, range (H, W) float32 (inf = sky);
    with ``primitives``, also ``primitive`` (H, W) int32: the world primitive each pixel's ray
    hit first (-1 = none), so ``world.instances`` gives per-pixel instance ids.

    ``rays`` must be pinhole rays of ``cam`` (e.g. :func:`pixel_rays`): the texture footprint
    is derived from ``cam.K``. ``area_textures=False`` point-samples textures (one texel per
    pixel, aliased; the renderer before mip-mapping) for comparisons."""
    rays = pixel_rays(cam) if rays is None else rays
    R = np.asarray(T_world_cam[:3, :3], dtype=np.float64)
    # world-space change of the z=1 pinhole ray per column / per row, and the optical axis
    pix = np.ascontiguousarray(np.stack([R[:, 0] / cam.K[0, 0], R[:, 1] / cam.K[1, 1], R[:, 2]]))
    dw = np.einsum("ij,kj->ik", rays, T_world_cam[:3, :3])  # not BLAS: slow for 3 columns
    o = np.ascontiguousarray(T_world_cam[:3, 3], dtype=np.float64)
    t, ids = cast_rays(world, o, dw, max_range)
    a = world.finalize()
    n = len(rays)
    rad = np.empty((n, 3))
    labels = np.empty(n, dtype=np.uint8)
    indoor = np.asarray(world.indoor_boxes, dtype=np.float64).reshape(-1, 6)
    _shade(
        o,
        dw,
        t,
        ids,
        a["kinds"],
        a["classes"],
        world.no_hit_class,
        indoor,
        SUN,
        surface_tables(world),
        pix,
        bool(area_textures),
        mip_tables(world),
        rad,
        labels,
    )
    shape = (cam.height, cam.width)
    out = dict(
        radiance=rad.reshape(*shape, 3),
        labels=labels.reshape(shape),
        range=t.astype(np.float32).reshape(shape),
    )
    if primitives:
        out["primitive"] = np.asarray(ids, dtype=np.int32).reshape(shape)
    return out


@njit(cache=True)
def _shade(o, dw, t, ids, kinds, classes, no_hit, indoor, sun, surf, pix, area, mips, rad, labels):
    """Radiance and label of each pixel ray; ``surf`` and ``mips`` are the world's
    :func:`~mapweave.sim.shading.surface_tables` and :func:`~mapweave.sim.shading.mip_tables`."""
    tap = np.empty(3)
    texids, params = surf[1], surf[2]
    for r in range(ids.shape[0]):
        i = ids[r]
        dx, dy, dz = dw[r, 0], dw[r, 1], dw[r, 2]
        if i < 0:
            el = min(max(dz, 0.0), 1.0)
            rad[r, 0] = 0.75 * (1 - el) + 0.35 * el
            rad[r, 1] = 0.82 * (1 - el) + 0.55 * el
            rad[r, 2] = 0.90 * (1 - el) + 0.85 * el
            labels[r] = no_hit
            continue
        x, y, z = o[0] + t[r] * dx, o[1] + t[r] * dy, o[2] + t[r] * dz
        nx, ny, nz = normal_one(kinds[i], params[i], x, y, z, dx, dy, dz)
        c0, c1, c2, _, _ = surface_one(i, x, y, z, nx, ny, nz, surf)
        ti = texids[i]
        if (
            area
            and ti >= 0
            and _area_colour(params[i], ti, t[r], dx, dy, dz, x, y, z, nx, ny, nz, pix, mips, tap)
        ):
            c0, c1, c2 = tap[0], tap[1], tap[2]
        inside = False
        for b in range(indoor.shape[0]):
            if (
                indoor[b, 0] - 0.05 <= x <= indoor[b, 3] + 0.05
                and indoor[b, 1] - 0.05 <= y <= indoor[b, 4] + 0.05
                and indoor[b, 2] - 0.05 <= z <= indoor[b, 5] + 0.05
            ):
                inside = True
        if inside:
            light = 0.08 + 0.05 * abs(nz)
        else:
            light = 0.35 + 0.65 * max(0.0, nx * sun[0] + ny * sun[1] + nz * sun[2])
        rad[r, 0], rad[r, 1], rad[r, 2] = c0 * light, c1 * light, c2 * light
        labels[r] = classes[i]


@njit(cache=True)
def _area_colour(p, t, tr, dx, dy, dz, x, y, z, nx, ny, nz, pix, tables, out):
    """Area-sampled colour of texture ``t`` on quad ``p``, hit at (x, y, z) = o + tr (dx, dy, dz).

    False on the back of the sign or at grazing incidence (the caller keeps the point sample).
    With ``D`` the ray scaled to unit optical depth and ``s = tr (d . z_cam)`` the hit's depth,
    the hit on the plane (normal ``q``) moves by ``s (e - D (e . q) / (D . q))`` per pixel step
    ``e`` (one column, one row): exact for a pinhole, linearised over one pixel.
    """
    qx, qy, qz = p[3], p[4], p[5]
    if nx * qx + ny * qy + nz * qz <= 0:
        return False
    depth = dx * pix[2, 0] + dy * pix[2, 1] + dz * pix[2, 2]
    if depth <= 1e-9:
        return False
    Dx, Dy, Dz = dx / depth, dy / depth, dz / depth
    dq = Dx * qx + Dy * qy + Dz * qz
    if abs(dq) < 1e-6:
        return False
    s = tr * depth
    ox, oy, oz = x - p[0], y - p[1], z - p[2]
    uu, vv = quad_uv(p, ox, oy, oz)
    duv = np.empty(4)
    for k in range(2):
        a = (pix[k, 0] * qx + pix[k, 1] * qy + pix[k, 2] * qz) / dq
        mx, my, mz = s * (pix[k, 0] - Dx * a), s * (pix[k, 1] - Dy * a), s * (pix[k, 2] - Dz * a)
        u1, v1 = quad_uv(p, ox + mx, oy + my, oz + mz)
        duv[2 * k], duv[2 * k + 1] = u1 - uu, v1 - vv
    mip, mip_off, mip_w, mip_h, mip_n = tables
    texture_area(t, uu, vv, duv[0], duv[1], duv[2], duv[3], mip, mip_off, mip_w, mip_h, mip_n, out)
    return True


@dataclass
class AutoExposure:
    """Gain control with one frame of lag; ``expose`` turns radiance into an 8-bit image."""

    target: float = 0.30
    gain_min: float = 0.5
    gain_max: float = 1.6
    flicker: float = 0.05
    read_noise: float = 2.0
    gain: float | None = None

    def expose(self, radiance: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        mean = float(radiance.mean()) + 1e-6
        wanted = float(np.clip(self.target / mean, self.gain_min, self.gain_max))
        gain = wanted if self.gain is None else self.gain
        self.gain = gain + 0.6 * (wanted - gain)  # next frame's gain
        g = gain * float(np.exp(rng.normal(0, self.flicker)))
        code = np.clip(g * radiance * (_GAMMA_LUT.size - 1), 0, _GAMMA_LUT.size - 1)
        img = _GAMMA_LUT[code.astype(np.int32)]
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(self.read_noise)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
