"""Semantic vs range-based global localization, and periodic relocalization vs odometry alone.

Data (scenarios, rows ``localization.<scenario>.*``): the simulator's ``garage`` (``sim-garage``:
:mod:`mapweave.sim`, 100 x 60 m, garage8 classes) and ``urban-canyon`` (``sim-urban``:
cityscapes19 classes), VLP-16 sweeps ray-cast against the scenario's primitives, labels the
simulator's ground truth. The prior map is the labelled world points of ground-truth sweeps
(``_MAPS``): in the garage 128 sweeps from the four aisles (holes behind parked cars
included); in the urban canyon MAIN ST from 1ST AVE to 3RD AVE (x -6..147 m, 3 lanes of
sweeps every 3 m, 153 sweeps) cropped to 30 m either side of the street (about 190 x 60 m; the
avenues' mouths and alleys are in it), so the search space is one street, not the whole city;
the 2.5D grid keeps 6.4 m of height (64 levels of 0.1 m), enough for the beams within 22 m.
The scans are fresh sweeps at the walk's poses (sensor 0.45 m above the road in both).
Without the simulator the labelled box garage of :mod:`mapweave.sim.analytic_garage`
(48 x 30 m) with its analytic 16 x 1800 scan stands in for the garage (no urban rows).

Global localization (issue 9 target): 10 000 particles spread over the free space, the robot
drives a random walk (0.4 m per scan, odometry = true increments + noise); a start succeeds
when the filter declares convergence within 40 scans and the estimate is within 0.5 m and
2 deg of the truth. All modes see the same walks and scans: ``learned`` (issue 16: semantic
mode with the prior map's and the query scans' labels from the shipped LiDAR segmenter,
``SEGMENTERS``, on a world seed it was not trained on; its time includes the segmenter's on
each query scan; rows ``global_*_learned``), the range-only baseline, and on the simulator's
ground-truth labels (the upper bound) semantic and ``labels`` (paper 003 eq. (2) as
printed). Time is the filter's wall time until convergence (scan simulation excluded),
median over the starts; also the CPU time (process time, both numba threads) and the load
average at the start (``machine``): on the shared 2-core machine the wall time is inflated by
the load, the CPU time much less.

Relocalization (paper 003 Table 7): drift (3 % scale, 0.4 deg yaw bias per scan, noise)
injected into ground-truth odometry over ``RELOC_STEPS`` scans (quick mode too); every 10 s a
tracking MCL (1000 particles, 3 scans) corrects it. Location/yaw RMSE of the corrected
trajectory vs odometry alone. The ``*_global60`` rows: the paper's form (a global search,
10 000 particles, up to 30 scans, every 60 s; ``localization.relocalize_search: global``) on the
same walk against the default: RMSE, final position error, wrong fixes (accepted, > 1 m or
> 5 deg from the truth) and the back-end's CPU time (scan simulation excluded).
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple

import numpy as np

from bench.common import machine as common_machine
from bench.common import result

Z = 0.45
SCENARIOS = ("garage", "urban-canyon")
#: observation models compared on the same starts: ``learned`` (semantic mode, map and query
#: labels from the shipped LiDAR segmenter; issue 16), the range-only baseline, and on the
#: simulator's ground-truth labels (the upper bound) semantic (labels + range) and paper 003
#: eq. (2) as printed (labels only, every pixel; issue 24)
MODES = ("learned", "semantic", "range", "labels")
#: the shipped LiDAR segmenter of each scenario's label set (VLP-16, trained on seeds 1-5)
SEGMENTERS = {"garage": "garage", "urban-canyon": "urban"}
#: the world seed of every row: no shipped model was trained on it (checked in ``_sim_world``)
SEED = 0
#: relocalization run length in both modes: the odometry error grows with the distance driven
#: while the corrected error stays bounded by the drift of one period, so a short run would
#: understate the correction (only the fix scans are simulated, so a long run is cheap)
RELOC_STEPS = 150


class _World(NamedTuple):
    """A bench world: ``scan(pose, rng, k)`` gives the ground-truth-labelled range image;
    ``learned_grid`` / ``learned_scan`` the same map and sweep labelled by ``segmenter``
    (None without the simulator); ``seg_time`` the segmenter's wall seconds per query scan."""

    name: str
    grid: object
    space: object
    scan: object
    ignore: tuple
    learned_grid: object = None
    learned_scan: object = None
    segmenter: str | None = None
    seg_time: list | None = None


class _GridFreeSpace:
    """Free space of a map grid for random starts and walks (cells >= 0.75 m from obstacles)."""

    def __init__(self, grid):
        from scipy.ndimage import binary_erosion

        self.g = grid
        free = np.zeros((grid.nx, grid.ny), dtype=bool)
        fc = grid.free_cells(Z)
        free[
            ((fc[:, 0] - grid.origin[0]) / grid.cell).astype(int),
            ((fc[:, 1] - grid.origin[1]) / grid.cell).astype(int),
        ] = True
        self.safe = binary_erosion(free, iterations=3)
        x0, y0, x1, y1 = grid.extent
        self.free_area = (x0, y0, x1, y1)

    def occupied(self, xy, margin, z):
        xy = np.atleast_2d(xy)
        i = ((xy[:, 0] - self.g.origin[0]) / self.g.cell).astype(int)
        j = ((xy[:, 1] - self.g.origin[1]) / self.g.cell).astype(int)
        ok = (i >= 0) & (j >= 0) & (i < self.g.nx) & (j < self.g.ny)
        out = np.ones(len(xy), dtype=bool)
        out[ok] = ~self.safe[i[ok], j[ok]]
        return out


#: per simulator scenario: the poses of the ground-truth sweeps that make the prior map, the
#: xy box the map is cropped to, and the label set of its labels (the observed labels the
#: filter ignores are that set's noise classes, as ``localization.labelset`` gives them)
_MAPS = {
    # the whole 100 x 60 m garage: 4 aisles, a sweep every 3 m
    "garage": dict(
        sweeps=[(x, y) for y in (7.5, 22.5, 37.5, 52.5) for x in np.arange(3.0, 98.0, 3.0)],
        crop=None,
        labelset="garage8",  # ignores 7 (noise)
    ),
    # urban-canyon: MAIN ST (y = 0, 18 m wide) from 1ST AVE to 3RD AVE, 3 lanes of sweeps every
    # 3 m; the map keeps everything within 30 m of the street (the avenues' mouths included)
    "urban-canyon": dict(
        sweeps=[(x, y) for y in (-4.5, 0.0, 4.5) for x in np.arange(-6.0, 147.0, 3.0)],
        crop=(-25.0, -30.0, 165.0, 30.0),
        labelset="cityscapes19",  # ignores 255 (unlabeled; the simulator writes none)
    ),
}
_SHORT = {"garage": "sim-garage", "urban-canyon": "sim-urban"}


def _training_seeds(meta: dict) -> set[int]:
    """World seeds a model's training data was simulated from: its ``training.world_seeds``,
    else (the VLP-16 models, written before the field) ``train-seg-data``'s default seeds."""
    from mapweave.commands.train_seg_data import SEEDS

    return set(meta.get("training", {}).get("world_seeds", SEEDS))


def _sim_world(seed: int, scenario: str = "garage", layout: dict | None = None) -> _World:
    """A simulator scenario: the prior map is the world points of the sweeps of
    ``_MAPS[scenario]`` (at their true poses), labelled twice: by the simulator's ground truth,
    and by the shipped LiDAR segmenter of the scenario (``SEGMENTERS``) on each sweep (most
    probable class per point; an approximation of ``mapweave map``'s learned map, which
    fuses the probabilities per voxel by eq. 9 and places the sweeps by its odometry). The
    scans are fresh sweeps at the walk's poses, labelled the same two ways. ``layout``: another
    entry of ``_MAPS``' form (the tests' smaller maps)."""
    from mapweave.localization.range_image import project_scan
    from mapweave.localization.relocalization import planar_matrix
    from mapweave.localization.render import MapGrid
    from mapweave.perception.point_segmenter import PointSegmenter
    from mapweave.perception.range_projection import ProjectionSpec
    from mapweave.sim.lidar import lidar_model, simulate_sweep
    from mapweave.sim.scenarios import build_scene

    world = build_scene(scenario, seed).world
    model = lidar_model("vlp16")
    rng = np.random.default_rng(seed)
    spec = layout or _MAPS[scenario]
    seg = PointSegmenter(SEGMENTERS[scenario], threads=1)
    if seed in _training_seeds(seg.meta):
        raise ValueError(f"model {SEGMENTERS[scenario]} was trained on world seed {seed}")

    def sweep(p, k, r):
        T = planar_matrix(p, Z)
        return simulate_sweep(world, model, lambda t: np.broadcast_to(T, (len(t), 4, 4)), 0.0, k, r)

    pts, labs, learned = [], [], []
    for x, y in spec["sweeps"]:
        s = sweep(np.array([x, y, rng.uniform(-np.pi, np.pi)]), len(pts), rng)
        pts.append(s["world_points"])
        labs.append(s["labels"])
        learned.append(seg.predict(s["points"], s["intensity"]))
    pts, labs, learned = np.concatenate(pts), np.concatenate(labs), np.concatenate(learned)
    if spec["crop"] is not None:
        x0, y0, x1, y1 = spec["crop"]
        keep = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
        pts, labs, learned = pts[keep], labs[keep], learned[keep]
    grid = MapGrid.from_points(pts, labs)
    seg_time: list[float] = []
    sweeps: dict[tuple, dict] = {}

    def _sweep(p, r, k):  # the last sweep, simulated once for both label sources
        key = (k, np.asarray(p, float).tobytes())
        if key not in sweeps:
            sweeps.clear()
            sweeps[key] = sweep(p, k, r)
        return sweeps[key]

    def scan(p, r, k):
        s = _sweep(p, r, k)
        return project_scan(s["points"], s["labels"], ProjectionSpec())

    def learned_scan(p, r, k):
        s = _sweep(p, r, k)
        t = time.perf_counter()
        lab = seg.predict(s["points"], s["intensity"])
        seg_time.append(time.perf_counter() - t)
        return project_scan(s["points"], lab, ProjectionSpec())

    from mapweave.labels import builtin
    from mapweave.localization.mcl import noise_labels

    ignore = noise_labels(builtin(spec["labelset"]))
    return _World(
        _SHORT[scenario],
        grid,
        _GridFreeSpace(grid),
        scan,
        ignore,
        MapGrid.from_points(pts, learned),
        learned_scan,
        SEGMENTERS[scenario],
        seg_time,
    )


def _box_world(seed: int):
    from mapweave.localization.range_image import project_scan
    from mapweave.localization.render import MapGrid
    from mapweave.perception.range_projection import ProjectionSpec
    from mapweave.sim import analytic_garage as S

    scene = S.garage(seed)
    pts, labels = scene.surface_points(0.15)

    def scan(p, r, k):
        q, lab = S.simulate_scan(scene, p, Z, r)
        return project_scan(q, lab, ProjectionSpec())

    return _World("box-garage", MapGrid.from_points(pts, labels), scene, scan, (S.NOISE,))


def _world(seed: int = 0, scenario: str = "garage"):
    """The simulator's scenario, or (garage only) the box garage when the simulator is not
    importable; None for another scenario without the simulator."""
    try:
        return _sim_world(seed, scenario)
    except ImportError:
        return _box_world(seed) if scenario == "garage" else None


def _walk_scans(world, seed: int, steps: int):
    from mapweave.localization.mcl import relative
    from mapweave.sim import analytic_garage as S

    space, scan = world.space, world.scan
    rng = np.random.default_rng(1000 + seed)
    gt = S.random_walk(space, S.random_free_pose(space, rng, Z), steps, rng, Z)
    deltas = [None] + [
        relative(gt[k - 1], gt[k]) + rng.normal(0, [0.02, 0.02, 0.005]) for k in range(1, len(gt))
    ]
    cache: dict[tuple[bool, int], object] = {}

    def image(k: int, learned: bool = False):
        """Scan k's range image, labelled by the segmenter when ``learned``, else by the
        ground truth (both from one sweep: the same rng seed)."""
        if (learned, k) not in cache:
            fn = world.learned_scan if learned else scan
            cache[learned, k] = fn(gt[k], np.random.default_rng(seed * 97 + k), k)
        return cache[learned, k]

    return gt, deltas, image


def _global_trial(
    grid, mode: str, gt, deltas, image, seed: int, particles: int, ignore=(7,), seg_time=None
):
    """One start; ``seg_time``: the segmenter's list of per-scan wall times, whose new
    entries (the query scans labelled for this trial) are added to the trial's wall time."""
    from mapweave.localization.mcl import MonteCarloLocalizer, wrap
    from mapweave.perception.range_projection import ProjectionSpec

    mcl = MonteCarloLocalizer(
        grid,
        ProjectionSpec(),
        z_sensor=Z,
        mode=mode,
        n_particles=particles,
        ignore_labels=tuple(ignore),
        seed=seed,
    )
    mcl.init_global()
    wall = cpu = seg = 0.0
    for k in range(len(gt)):
        n0 = len(seg_time) if seg_time is not None else 0
        img = image(k)
        if seg_time is not None:
            seg += float(sum(seg_time[n0:]))
        t, c = time.perf_counter(), time.process_time()
        est = mcl.step(deltas[k], img)
        wall += time.perf_counter() - t
        cpu += time.process_time() - c
        if est.converged:
            break
    e = float(np.hypot(*(est.pose[:2] - gt[k][:2])))
    ey = float(np.degrees(abs(wrap(est.pose[2] - gt[k][2]))))
    return dict(
        ok=bool(est.converged and e < 0.5 and ey < 2.0),
        err=e,
        yaw=ey,
        scans=k + 1,
        wall=wall + seg,
        seg=seg,
        cpu=cpu,
    )


def global_localization(world, starts: int, particles: int = 10000) -> dict[str, dict]:
    """Every mode of ``MODES`` on the same starts; ``learned`` (semantic mode on the learned
    map and query labels, its wall time including the segmenter's) only with the simulator."""
    modes = [m for m in MODES if m != "learned" or world.learned_grid is not None]
    out = {m: [] for m in modes}
    for s in range(starts):
        gt, deltas, image = _walk_scans(world, s, 40)
        for mode in out:
            if mode == "learned":
                r = _global_trial(
                    world.learned_grid,
                    "semantic",
                    gt,
                    deltas,
                    functools.partial(image, learned=True),
                    s,
                    particles,
                    ignore=world.ignore,
                    seg_time=world.seg_time,
                )
            else:
                r = _global_trial(world.grid, mode, gt, deltas, image, s, particles, world.ignore)
            out[mode].append(r)
    return {
        m: dict(
            success=100.0 * np.mean([r["ok"] for r in rs]),
            median_wall=float(np.median([r["wall"] for r in rs])),
            median_cpu=float(np.median([r["cpu"] for r in rs])),
            median_scans=float(np.median([r["scans"] for r in rs])),
            median_err=float(np.median([r["err"] for r in rs])),
            median_seg=float(np.median([r.get("seg", 0.0) for r in rs])),
            trials=rs,
        )
        for m, rs in out.items()
    }


def relocalization(
    world, steps: int, seed: int = 5, search: str = "local", period: float = 10.0
) -> dict[str, float]:
    from mapweave.localization.mcl import MonteCarloLocalizer, compose, relative, wrap
    from mapweave.localization.relocalization import PeriodicRelocalizer, planar, planar_matrix
    from mapweave.perception.range_projection import ProjectionSpec
    from mapweave.types import Trajectory

    grid = world[1]
    gt, _, image = _walk_scans(world, seed, steps)
    rng = np.random.default_rng(seed)
    odom = [np.zeros(3)]
    for k in range(1, len(gt)):
        d = relative(gt[k - 1], gt[k]) * [1.03, 1.03, 1.0] + [0, 0, np.radians(0.4)]
        odom.append(compose(odom[-1], d + rng.normal(0, [0.01, 0.01, 0.002])))
    odom = np.array(odom)
    traj = Trajectory(
        np.arange(len(gt), dtype=float), np.array([planar_matrix(p, Z) for p in odom])
    )

    def make():
        return MonteCarloLocalizer(
            grid,
            ProjectionSpec(),
            z_sensor=Z,
            n_particles=1000,
            min_particles=300,
            ignore_labels=tuple(world[4]),
            seed=int(rng.integers(1 << 30)),
        )

    def make_global():
        return MonteCarloLocalizer(
            grid,
            ProjectionSpec(),
            z_sensor=Z,
            n_particles=10000,
            ignore_labels=tuple(world[4]),
            seed=int(rng.integers(1 << 30)),
        )

    sim = [0.0]

    def timed_image(k):
        c = time.process_time()
        out = image(k)
        sim[0] += time.process_time() - c
        return out

    reloc = PeriodicRelocalizer(
        make, period=period, scans_per_fix=3, search=search, make_global=make_global
    )
    c0 = time.process_time()
    res = reloc.run(traj, timed_image, initial_pose=gt[0])
    cpu = time.process_time() - c0 - sim[0]
    # a wrong relocalization: an accepted fix more than 1 m or 5 deg from the truth
    wrong = sum(
        f.accepted
        and (
            np.hypot(*(f.estimate[:2] - gt[f.index][:2])) > 1.0
            or abs(np.degrees(wrap(f.estimate[2] - gt[f.index][2]))) > 5.0
        )
        for f in res.fixes
    )
    final = planar(res.trajectory.poses[-1:])[0]

    def rmse(est):
        pos = np.sqrt(np.mean(np.sum((est[:, :2] - gt[:, :2]) ** 2, axis=1)))
        return float(pos), float(np.degrees(np.sqrt(np.mean(wrap(est[:, 2] - gt[:, 2]) ** 2))))

    (po, yo), (pc, yc) = rmse(compose(gt[0], odom)), rmse(planar(res.trajectory.poses))
    return dict(
        odom_pos=po,
        odom_yaw=yo,
        corr_pos=pc,
        corr_yaw=yc,
        fixes=len(res.fixes),
        accepted=int(sum(bool(f.accepted) for f in res.fixes)),
        wrong=int(wrong),
        final_err=float(np.hypot(*(final[:2] - gt[-1][:2]))),
        cpu=float(cpu),
    )


def _row(name, value, unit, reference, ref_value, machine):
    ratio = value / ref_value if ref_value else float("nan")
    return result(
        name,
        round(value, 4),
        unit,
        reference,
        round(ref_value, 4),
        round(ratio, 4),
        machine=machine,
    )


def _scenario_rows(world, starts: int, machine: str) -> list[dict]:
    g = global_localization(world, starts)
    r = relocalization(world, RELOC_STEPS)
    # paper 003 Table 7's form: a global search every minute (issue 24), same walk and drift
    rg = relocalization(world, RELOC_STEPS, search="global", period=60.0)
    sem, rng_, lab = g["semantic"], g["range"], g["labels"]
    ref = "range-based MCL, same starts"
    ref_l = "semantic (labels + range) MCL, same starts"
    ref_r = "local tracking relocalization every 10 s (default), same walk"
    specs = [
        ("global_success_labels", lab["success"], "%", ref_l, sem["success"]),
        ("global_median_time_labels", lab["median_wall"], "s", ref_l, sem["median_wall"]),
        ("global_median_scans_labels", lab["median_scans"], "scans", ref_l, sem["median_scans"]),
        ("global_median_error_labels", lab["median_err"], "m", ref_l, sem["median_err"]),
        ("global_median_error_semantic", sem["median_err"], "m", ref, rng_["median_err"]),
        ("global_success_semantic", sem["success"], "%", ref, rng_["success"]),
        ("global_median_time_semantic", sem["median_wall"], "s", ref, rng_["median_wall"]),
        ("global_median_cpu_semantic", sem["median_cpu"], "s", ref, rng_["median_cpu"]),
        ("global_median_scans_semantic", sem["median_scans"], "scans", ref, rng_["median_scans"]),
        ("global_success_target", sem["success"], "%", "issue 9 target (>= 90 %)", 90.0),
        (
            "global_median_time_vs_paper",
            sem["median_wall"],
            "s",
            "paper 003 Table 6 semantic average (10.02 s)",
            10.02,
        ),
        ("reloc_location_rmse", r["corr_pos"], "m", "odometry alone", r["odom_pos"]),
        ("reloc_yaw_rmse", r["corr_yaw"], "deg", "odometry alone", r["odom_yaw"]),
        ("reloc_location_rmse_global60", rg["corr_pos"], "m", ref_r, r["corr_pos"]),
        ("reloc_yaw_rmse_global60", rg["corr_yaw"], "deg", ref_r, r["corr_yaw"]),
        ("reloc_final_error_global60", rg["final_err"], "m", ref_r, r["final_err"]),
        ("reloc_wrong_fixes_global60", rg["wrong"], "fixes", ref_r, r["wrong"]),
        ("reloc_cpu_global60", rg["cpu"], "s", ref_r, r["cpu"]),
    ]
    if "learned" in g:  # issue 16: learned map and query labels against range-only MCL
        lrn = g["learned"]
        ref_t = "semantic MCL on the simulator's ground-truth labels (upper bound), same starts"
        specs += [
            ("global_success_learned", lrn["success"], "%", ref, rng_["success"]),
            ("global_median_time_learned", lrn["median_wall"], "s", ref, rng_["median_wall"]),
            (
                "global_median_scans_learned",
                lrn["median_scans"],
                "scans",
                ref,
                rng_["median_scans"],
            ),
            ("global_median_error_learned", lrn["median_err"], "m", ref, rng_["median_err"]),
            ("global_median_cpu_learned", lrn["median_cpu"], "s", ref, rng_["median_cpu"]),
            (
                "global_median_segmenter_time_learned",
                lrn["median_seg"],
                "s",
                "learned MCL's whole median time (filter + segmenter)",
                lrn["median_wall"],
            ),
            ("global_success_learned_vs_truth", lrn["success"], "%", ref_t, sem["success"]),
            (
                "global_median_time_learned_vs_truth",
                lrn["median_wall"],
                "s",
                ref_t,
                sem["median_wall"],
            ),
            (
                "global_success_learned_target",
                lrn["success"],
                "%",
                "issue 16 target (>= 90 %)",
                90.0,
            ),
            (
                "global_median_time_learned_target",
                lrn["median_wall"],
                "s",
                "issue 16 target (<= 1 s)",
                1.0,
            ),
        ]
    return [
        _row(f"localization.{world[0]}.{name}", v, unit, ref_, rv, machine)
        for name, v, unit, ref_, rv in specs
    ]


def run(quick: bool) -> list[dict]:
    import os

    rows = []
    for scenario in SCENARIOS:
        world = _world(SEED, scenario)
        if world is None:
            continue
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        machine = f"{common_machine()}, load average {load:.1f} at the start"
        rows += _scenario_rows(world, 5 if quick else 30, machine)
    return rows


if __name__ == "__main__":
    import json
    import sys

    for row in run(quick="--quick" in sys.argv):
        print(json.dumps(row))
