"""Domain randomization of simulated LiDAR scans for segmenters that must work on real scanners.

What differs between the simulator and a real car-mounted scanner, and is drawn anew for every
sweep (:class:`Randomization` holds the ranges):

- the pose: a ground vehicle on one of the scene's streets (``Scene.routes['drive']``, the
  street centre lines, e.g. :mod:`mapweave.sim.residential`), at a random point along it,
  driving either way, 0-``lateral`` m off the centre, the LiDAR ``height`` above the road
  (KITTI's car: 1.73 m), roll and pitch of ``tilt_deg`` (Gaussian sigma), heading jitter;
- the sensor: range noise, base ray dropout, a per-laser elevation calibration offset (spinning
  sensors), and the remission model: full scale 1 (KITTI's 0-1 remission) / 255 / anything
  between (log-uniform), reflectivity exponent, incidence floor, noise, and a per-primitive
  log-normal reflectivity factor (materials are not the simulator's fixed table);
- the scene: every seed's world is drawn by the scenario itself (street widths, setbacks,
  vegetation shapes, car models, terrain roughness; see the scenario module).

Spinning sensors are simulated at ``columns`` firings per turn (1024 by default, against the real
HDL-64E's 2083): the training image is 512 columns wide and keeps each pixel's nearest point,
so doubling the firings changes the image little and doubles the ray casting (an
approximation). Poses are static within a sweep (no motion distortion). numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mapweave.geometry import make_pose
from mapweave.sim.lidar import LidarModel, lidar_model, simulate_sweep
from mapweave.sim.scene import Scene


@dataclass(frozen=True)
class Randomization:
    """Ranges the randomized sweeps are drawn from (uniform unless said otherwise)."""

    height: tuple[float, float] = (1.4, 2.1)  # LiDAR above the road, m
    tilt_deg: float = 1.5  # sigma of roll and of pitch
    heading_deg: float = 4.0  # sigma of the heading about the street direction
    lateral: float = 2.0  # max offset from the street centre line, m
    range_noise: tuple[float, float] = (0.01, 0.04)
    dropout: tuple[float, float] = (0.0, 0.15)
    elevation_jitter_deg: float = 0.08  # sigma of each laser's elevation offset (per sweep)
    intensity_scales: tuple[float, ...] = (1.0, 255.0)  # drawn log-uniformly between them
    gamma: tuple[float, float] = (0.5, 1.5)
    floor: tuple[float, float] = (0.0, 0.5)
    intensity_noise: tuple[float, float] = (0.01, 0.1)
    reflectivity_spread: tuple[float, float] = (0.0, 0.6)
    foliage_depth: tuple[float, float] = (0.0, 0.0)  # mean depth of foliage returns, m
    columns: int | None = 1024  # spinning sensors' firings per turn (None: the preset's)


def drive_segments(scene: Scene) -> list[tuple[np.ndarray, np.ndarray]]:
    """(start, end) xy pairs of the scene's ``drive`` route (consecutive waypoint pairs)."""
    if "drive" not in scene.routes:
        from mapweave.errors import InputError

        raise InputError(
            f"scenario {scene.name!r} has no street routes for randomized drives "
            "(use --scenario residential or urban-canyon)",
            field="randomize",
        )
    wp = scene.routes["drive"].waypoints
    return [(wp[i, :2], wp[i + 1, :2]) for i in range(0, len(wp) - 1, 2)]


def sensor_pose(scene: Scene, rng: np.random.Generator, opts: Randomization) -> np.ndarray:
    """A random ``T_world_lidar`` on one of the scene's streets."""
    segs = drive_segments(scene)
    lengths = np.array([np.linalg.norm(b - a) for a, b in segs])
    k = int(rng.choice(len(segs), p=lengths / lengths.sum()))
    a, b = segs[k]
    d = (b - a) / lengths[k]
    p = a + rng.uniform(0.05, 0.95) * (b - a)
    p = p + np.array([-d[1], d[0]]) * rng.uniform(-opts.lateral, opts.lateral)
    yaw = np.arctan2(d[1], d[0]) + (np.pi if rng.random() < 0.5 else 0.0)
    yaw += np.radians(rng.normal(0, opts.heading_deg))
    roll, pitch = np.radians(rng.normal(0, opts.tilt_deg, 2))
    R = _rz(yaw) @ _ry(pitch) @ _rx(roll)
    return make_pose(R, np.array([p[0], p[1], rng.uniform(*opts.height)]))


def sensor_model(name: str, rng: np.random.Generator, opts: Randomization) -> LidarModel:
    """The preset ``name`` with its noise, dropout, calibration and remission drawn."""
    base = lidar_model(name)
    lo, hi = np.log(min(opts.intensity_scales)), np.log(max(opts.intensity_scales))
    fields = dict(
        range_noise=float(rng.uniform(*opts.range_noise)),
        dropout=float(rng.uniform(*opts.dropout)),
        intensity_scale=float(np.exp(rng.uniform(lo, hi))),
        intensity_gamma=float(rng.uniform(*opts.gamma)),
        intensity_floor=float(rng.uniform(*opts.floor)),
        intensity_noise=float(rng.uniform(*opts.intensity_noise)),
        reflectivity_spread=float(rng.uniform(*opts.reflectivity_spread)),
        foliage_depth=float(rng.uniform(*opts.foliage_depth)),
    )
    if base.pattern == "spinning":
        el = np.asarray(base.elevations_deg)
        fields["elevations_deg"] = tuple(
            float(v) for v in el + rng.normal(0, opts.elevation_jitter_deg, len(el))
        )
        if opts.columns:
            fields["columns"] = int(opts.columns)
    return replace(base, **fields)


def randomized_sweeps(
    scene: Scene, lidar: str, count: int, rng: np.random.Generator, opts: Randomization
) -> dict:
    """``count`` sweeps of randomized sensors at random street poses: lists of points, intensity,
    labels, and the (F, 4, 4) ``T_world_lidar`` poses and stamps (0.1 s apart). Poses and
    sensors come from ``rng`` alone (the ray noise has a stream of its own per sweep), so two
    runs that differ only in a noise or dropout range draw the same poses."""
    world = scene.world
    out = dict(points=[], intensity=[], labels=[], poses=[], labelset=world.labelset)
    for k in range(count):
        T = sensor_pose(scene, rng, opts)
        model = sensor_model(lidar, rng, opts)
        noise = np.random.default_rng(int(rng.integers(2**63)))  # the sweep's own stream
        sw = simulate_sweep(
            world, model, lambda t, T=T: np.repeat(T[None], len(t), 0), 0.0, k, noise
        )
        # a spinning sensor's sweep one ring after the other, each in firing order, as its
        # driver writes them (KITTI's .bin files): the files carry no ring field, so the scan
        # order is what gives training the beam rows inference takes (sensor_geometry); a
        # Livox keeps its firing order (its "rings" are its 4 heads, not rows)
        spinning = model.pattern == "spinning"
        order = np.argsort(sw["ring"], kind="stable") if spinning else slice(None)
        out["points"].append(sw["points"][order])
        out["intensity"].append(sw["intensity"][order])
        out["labels"].append(sw["labels"][order].astype(np.int64))
        out["poses"].append(T)
    out["poses"] = np.asarray(out["poses"]).reshape(-1, 4, 4)
    out["stamps"] = 0.1 * np.arange(count)
    return out


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
