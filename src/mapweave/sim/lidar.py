"""LiDAR models: spinning multi-beam presets and a Livox Mid-360-like non-repetitive pattern.

Sensor frame ``lidar``: x forward, y left, z up. A sweep starts at its stamp and lasts one
period (0.1 s at 10 Hz); every point has its own firing time, and its ray is cast from the
LiDAR pose *at that time* (the trajectory is evaluated per point), so moving sweeps carry real
motion distortion. The returned points are in the sensor frame at each point's own time (what a
real driver reports); ``time_offsets`` are seconds from the sweep stamp.

Spinning models fire all channels of one column at once; columns sweep counter-clockwise (azimuth
increasing, starting behind the sensor at -pi) at the rotation rate. Each sweep draws a random
azimuth offset within one column step and a small Gaussian jitter per ray, so ray patterns never
repeat exactly. The Mid-360-like model fires ``points_per_sweep`` rays whose (azimuth,
elevation) follow a Halton (2, 3) sequence over its field of view that continues across sweeps
(coverage grows with integration time like the real sensor's; it is not Livox's exact rosette).

Measurement model: Gaussian range noise, a base dropout probability plus the material's dropout
(glass, foliage), grazing-incidence dropout, a maximum range that shrinks for dark surfaces, and
intensity ``255 * reflectivity * (0.2 + 0.8 |cos incidence|)`` with 2 % noise (reflective tape
reaches ~250, asphalt ~25). The intensity model's constants are fields (``intensity_scale``
255, ``intensity_gamma`` 1 on the reflectivity, ``intensity_floor`` 0.2, ``intensity_noise``
0.02) and ``reflectivity_spread`` (0: off) multiplies each primitive's reflectivity by its own
log-normal factor in a sweep; ``foliage_depth`` (0: off) moves returns from leaves an
exponentially distributed distance deeper (a real crown returns from inside its hull, the
simulator's spheres from the hull); the defaults give the model above, the domain randomization of
:mod:`mapweave.learning.simdata` draws them per sweep (real scanners report remission on
different scales: KITTI's HDL-64E 0-1, a VLP-16 0-255, an Ouster in photon counts).

``hdl64`` is the Velodyne HDL-64E as mounted on the KITTI car: two blocks of 32 lasers, the
upper block +2.0 to -8.33 deg at 1/3 deg, the lower -8.83 to -24.8 deg at ~1/2 deg (the
vertical field of view KITTI's devkit gives), 2083 firings per turn at 10 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError
from mapweave.sim.raycast import cast_rays, surface_normals
from mapweave.sim.shading import surface
from mapweave.sim.world import MATERIAL_INDEX, World


@dataclass(frozen=True)
class LidarModel:
    name: str
    pattern: str  # "spinning" | "livox"
    elevations_deg: tuple[float, ...] = ()  # spinning: one per channel
    columns: int = 0  # spinning: firings per revolution
    points_per_sweep: int = 0  # livox
    fov_deg: tuple[float, float] = (-7.0, 52.0)  # livox vertical field of view
    rate: float = 10.0
    max_range: float = 100.0
    min_range: float = 0.3
    range_noise: float = 0.02
    dropout: float = 0.01
    jitter_deg: float = 0.02
    intensity_scale: float = 255.0  # full-scale value of the reported intensity
    intensity_gamma: float = 1.0  # intensity ~ reflectivity ** gamma
    intensity_floor: float = 0.2  # intensity ~ floor + (1 - floor) |cos incidence|
    intensity_noise: float = 0.02  # relative Gaussian noise of the intensity
    reflectivity_spread: float = 0.0  # sigma of a per-primitive log-normal reflectivity factor
    foliage_depth: float = 0.0  # mean extra range (exponential) of returns from foliage, m

    @property
    def period(self) -> float:
        return 1.0 / self.rate

    @property
    def channels(self) -> int:
        return len(self.elevations_deg) if self.pattern == "spinning" else 4

    def rays(self, sweep: int, rng: np.random.Generator):
        """Unit directions (N, 3) in the sensor frame, time offsets (N,) and ring (N,)."""
        if self.pattern == "spinning":
            el = np.radians(np.asarray(self.elevations_deg))
            step = 2 * np.pi / self.columns
            az = -np.pi + rng.uniform(0, step) + step * np.arange(self.columns)
            az_g, el_g = np.meshgrid(az, el, indexing="ij")  # column-major firing order
            t = np.repeat(np.arange(self.columns) * self.period / self.columns, len(el))
            ring = np.tile(np.arange(len(el)), self.columns)
            az_g, el_g = az_g.reshape(-1), el_g.reshape(-1)
        else:
            n = self.points_per_sweep
            k = np.arange(sweep * n, (sweep + 1) * n, dtype=np.int64) + 1
            az_g = 2 * np.pi * halton(k, 2) - np.pi
            lo, hi = np.radians(self.fov_deg)
            el_g = lo + (hi - lo) * halton(k, 3)
            t = np.arange(n) * self.period / n
            ring = (k % 4).astype(np.int64)
        j = np.radians(self.jitter_deg)
        az_g = az_g + rng.normal(0, j, az_g.shape)
        el_g = el_g + rng.normal(0, j, el_g.shape)
        ce = np.cos(el_g)
        dirs = np.stack([ce * np.cos(az_g), ce * np.sin(az_g), np.sin(el_g)], axis=1)
        return dirs, t, ring.astype(np.uint16)


def halton(k: np.ndarray, base: int) -> np.ndarray:
    """Radical inverse of the integers ``k`` in ``base`` (values in [0, 1))."""
    k = np.asarray(k, dtype=np.int64).copy()
    out = np.zeros(len(k))
    f = 1.0 / base
    while np.any(k > 0):
        out += f * (k % base)
        k //= base
        f /= base
    return out


def _linear(lo: float, hi: float, n: int) -> tuple[float, ...]:
    return tuple(float(v) for v in np.linspace(lo, hi, n))


PRESETS: dict[str, LidarModel] = {
    "vlp16": LidarModel(
        "vlp16", "spinning", _linear(-15, 15, 16), columns=1800, max_range=100.0, range_noise=0.03
    ),
    "hdl64": LidarModel(
        "hdl64",
        "spinning",
        _linear(-24.8, -8.83, 32) + _linear(-8.33, 2.0, 32),
        columns=2083,
        max_range=120.0,
        range_noise=0.02,
    ),
    "os1-64": LidarModel(
        "os1-64",
        "spinning",
        _linear(-16.6, 16.6, 64),
        columns=1024,
        max_range=120.0,
        range_noise=0.03,
    ),
    "mid360": LidarModel(
        "mid360",
        "livox",
        points_per_sweep=20000,
        fov_deg=(-7.0, 52.0),
        max_range=70.0,
        min_range=0.1,
        range_noise=0.02,
    ),
}


def lidar_model(name: str, **overrides) -> LidarModel:
    """A preset by name (vlp16, hdl64, os1-64, mid360), optionally with fields replaced."""
    if name not in PRESETS:
        raise InputError(f"unknown LiDAR {name!r} (presets: {', '.join(PRESETS)})", field="lidar")
    from dataclasses import replace

    return replace(PRESETS[name], **overrides)


def simulate_sweep(
    world: World,
    model: LidarModel,
    poses_fn,
    t0: float,
    sweep: int,
    rng: np.random.Generator,
    rays: tuple | None = None,
) -> dict:
    """One sweep starting at trajectory time ``t0``.

    ``poses_fn(times) -> (N, 4, 4)`` gives ``T_world_lidar`` at each time. Returns a dict of
    points (float32, sensor frame), intensity, time_offsets, ring, labels, instances, and the
    world-frame hit points (``world_points``) for checks.

    ``rays`` replaces the model's ray pattern: (unit directions (N, 3), time offsets (N,), ring
    (N,), ray origins (N, 3)), all in the sensor frame (an Ouster's beams,
    :mod:`mapweave.sim.ouster_bag`); ``ray_index`` and ``ranges`` then say which rays returned
    and their measured range from the ray origin.
    """
    dirs, toff, ring, start = (*model.rays(sweep, rng), None) if rays is None else rays
    T = poses_fn(t0 + toff)
    origins = T[:, :3, 3]
    if start is not None:
        origins = origins + np.einsum("nij,nj->ni", T[:, :3, :3], start)
    dw = np.einsum("nij,nj->ni", T[:, :3, :3], dirs)
    rng_t, ids = cast_rays(world, origins, dw, model.max_range)
    hit = np.flatnonzero((ids >= 0) & (rng_t >= model.min_range))
    r, pid, dwh = rng_t[hit], ids[hit], dw[hit]
    pw = origins[hit] + r[:, None] * dwh
    nrm = surface_normals(world, pid, pw, dwh)
    _, refl, drop = surface(world, pid, pw, nrm)
    if model.reflectivity_spread > 0:
        factor = np.exp(rng.normal(0, model.reflectivity_spread, len(world)))
        refl = np.clip(refl * factor[pid], 0.0, 1.0)
    cos = np.abs((nrm * dwh).sum(1))
    reach = model.max_range * np.clip(np.sqrt(refl / 0.5), 0.35, 1.0)
    keep = (rng.random(len(hit)) >= model.dropout + drop) & (cos > 0.06) & (r <= reach)
    hit, r, pid, pw, refl, cos = hit[keep], r[keep], pid[keep], pw[keep], refl[keep], cos[keep]
    meas = np.maximum(r + rng.normal(0, model.range_noise, len(r)), model.min_range)
    if model.foliage_depth > 0:  # returns from inside a crown, not from its hull
        leafy = np.asarray(world.materials)[pid] == MATERIAL_INDEX["leaves"]
        meas[leafy] += rng.exponential(model.foliage_depth, int(leafy.sum()))
    lo = model.intensity_floor
    inten = (
        model.intensity_scale
        * refl**model.intensity_gamma
        * (lo + (1.0 - lo) * cos)
        * (1 + rng.normal(0, model.intensity_noise, len(r)))
    )
    a = world.finalize()
    points = meas[:, None] * dirs[hit] + (0.0 if start is None else start[hit])
    return dict(
        points=points.astype(np.float32),
        intensity=np.clip(inten, 0, model.intensity_scale).astype(np.float32),
        time_offsets=toff[hit],
        ring=ring[hit],
        labels=a["classes"][pid].astype(np.uint16),
        instances=a["instances"][pid],
        world_points=pw,
        ray_index=hit,
        ranges=meas,
    )
