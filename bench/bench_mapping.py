"""Semantic voxel integration with free-space ray casting vs OctoMap, and memory per voxel.

Same scans, same resolution (0.2 m) and max range (50 m) for both: mapweave's
SemanticVoxelMap.integrate (occupancy eq. (8) + 19 class probabilities eq. (9) per labelled
point, every point labelled) against octomap-python's ``OcTree.insertPointCloud`` (occupancy
only). Each run integrates the whole sequence into one fresh map (poses applied); the rows
give points per second over the sequence (best of the repeats, wall clock), both exact and
with OctoMap's ``discretize`` approximation (one ray per end voxel) on both sides.

octomap-python's insertPointCloud is single-threaded; mapweave is timed with one numba thread
(like for like) and with all numba threads (2 on the shared machine and CI) under the default
adaptive rule, which gives a scan fewer threads while other processes occupy the cores
(``integrate.ADAPTIVE_THREADS``; rows carry the mean threads per scan of the last run); exact
mode also with all threads fixed. Exact is compared with exact, discretize with discretize.
The repetitions are interleaved (each mapweave setting, then OctoMap, then again, 5 times)
and each side's best is kept, so a burst of other people's load costs each side a repetition
rather than one side all of its runs. The 1-minute load average at the
start and end of each mode is recorded: the machine is shared, so the ratio of one run is the
figure, absolute times vary with the load. Rows also carry the best CPU times of both sides
(``seconds_cpu``, ``reference_seconds_cpu``, ``ratio_cpu``; CPU time of all threads): for the
1-thread rows the CPU ratio is the comparison least distorted by other people's load.

Scans: the 3 real SemanticKITTI scans of sequence 00 (skipped when absent), with LiDAR poses
from its ground truth, and synthetic 64-ring scans of an analytic street (ground and boxes),
the sensor moving 1 m per scan. Class probabilities are random (seeded): speed does not depend
on their values. Memory: bytes allocated per observed voxel after ``compact()`` (target 64 B),
next to OctoMap's bytes per leaf node (pruned octree, occupancy only).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from bench.common import best_time, result

KITTI = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "data"
    / "semantickitti"
    / "sequences"
    / "00"
)
VOXEL, MAX_RANGE, CLASSES = 0.2, 50.0, 19


def _kitti_scans() -> list[tuple[np.ndarray, np.ndarray]]:
    files = sorted((KITTI / "velodyne").glob("*.bin"))
    if not files:
        return []
    Tr = np.eye(4)
    for line in (KITTI / "calib.txt").read_text().splitlines():
        if line.startswith("Tr:"):
            Tr[:3] = np.array(line.split()[1:], float).reshape(3, 4)
    poses = np.loadtxt(KITTI / "poses.txt").reshape(-1, 3, 4)
    out = []
    for f, P in zip(files, poses, strict=False):
        T = np.vstack([P, [0, 0, 0, 1]])
        out.append((np.fromfile(f, np.float32).reshape(-1, 4)[:, :3], np.linalg.inv(Tr) @ T @ Tr))
    return out


def _synthetic_scans(n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(0)
    side = rng.choice([-1, 1], 40) * rng.uniform(6, 25, 40)
    lo = np.column_stack([rng.uniform(-20, 80, 40), side, np.full(40, -1.8)])
    boxes = [(np.array([-200.0, -200, -3]), np.array([200.0, 200, -1.8]))] + [
        (a, a + rng.uniform([3, 3, 2], [12, 12, 15])) for a in lo
    ]
    az, el = np.meshgrid(
        np.radians(np.linspace(-180, 180, 1800, endpoint=False)),
        np.radians(np.linspace(-25, 3, 64)),
    )
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    out = []
    for i in range(n):
        o = np.array([float(i), 0.0, 0.0])
        best = np.full(len(d), np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            for a, b in boxes:
                t1, t2 = (a - o) / d, (b - o) / d
                tn = np.nanmax(np.minimum(t1, t2), axis=1)
                tf = np.nanmin(np.maximum(t1, t2), axis=1)
                hit = (tn <= tf) & (tn > 0.5)
                best[hit] = np.minimum(best[hit], tn[hit])
        ok = np.isfinite(best) & (best < 120)
        pts = (d[ok] * best[ok, None] + rng.normal(0, 0.01, (ok.sum(), 3))).astype(np.float32)
        T = np.eye(4)
        T[:3, 3] = o
        out.append((pts, T))
    return out


def _ours(scans, probs, discretize: bool):
    from mapweave.mapping import SemanticVoxelMap

    m = SemanticVoxelMap(VOXEL, CLASSES, max_range=MAX_RANGE, discretize=discretize)
    for (pts, T), p in zip(scans, probs, strict=True):
        m.integrate(pts, T, p)
    return m


def _world_clouds(scans) -> list[tuple[np.ndarray, np.ndarray]]:
    """OctoMap's inputs: the scans in the map frame (float64) and the sensor origins, made
    before the timing so that OctoMap's time is insertPointCloud alone (mapweave's includes its
    transform)."""
    return [(pts.astype(np.float64) @ T[:3, :3].T + T[:3, 3], T[:3, 3].copy()) for pts, T in scans]


def _octomap(clouds, discretize: bool):
    import octomap

    tree = octomap.OcTree(VOXEL)
    for world, origin in clouds:
        tree.insertPointCloud(world, origin, maxrange=MAX_RANGE, discretize=discretize)
    return tree


def _interleaved_best(fns: dict, repeat: int) -> dict:
    """Best wall time, best CPU time (process_time, all threads) and the last result of each
    function, the functions called in turn ``repeat`` times (a, b, c, a, b, c, ...): a burst
    of other people's load then costs every side a repetition, not one side all of its runs."""
    best = {k: [float("inf"), float("inf"), None] for k in fns}
    for _ in range(max(repeat, 1)):
        for k, fn in fns.items():
            w0, c0 = time.perf_counter(), time.process_time()
            out = fn()
            b = best[k]
            b[0] = min(b[0], time.perf_counter() - w0)
            b[1] = min(b[1], time.process_time() - c0)
            b[2] = out
    return best


def _ours_with(threads: int, adaptive: bool, scans, probs, discretize: bool):
    """mapweave with ``threads`` numba threads; ``adaptive``: the default per-scan rule that
    uses fewer while other processes occupy the cores (``integrate.ADAPTIVE_THREADS``).
    Returns the map and the mean number of threads its scans used."""
    import numba

    from mapweave.mapping import integrate

    old, old_adaptive = numba.get_num_threads(), integrate.ADAPTIVE_THREADS
    used, rule = [], integrate.scan_threads

    def counted(available):
        used.append(rule(available))
        return used[-1]

    numba.set_num_threads(threads)
    integrate.ADAPTIVE_THREADS, integrate.scan_threads = adaptive, counted
    try:
        return _ours(scans, probs, discretize), float(np.mean(used))
    finally:
        numba.set_num_threads(old)
        integrate.ADAPTIVE_THREADS, integrate.scan_threads = old_adaptive, rule


def _variants(all_threads: int, discretize: bool) -> dict:
    """Timed mapweave settings: (threads, adaptive) by label. 1 thread is like for like with
    OctoMap; the default is all threads with the adaptive rule; exact mode also with all
    threads fixed (the scaling on an idle machine)."""
    out = {"1 thread": (1, False)}
    if all_threads > 1:
        out[f"{all_threads} threads (default: adaptive)"] = (all_threads, True)
        if not discretize:
            out[f"{all_threads} threads (fixed)"] = (all_threads, False)
    else:
        out["1 thread"] = (1, True)
    return out


def _speed_rows(label: str, scans, repeat: int) -> list[dict]:
    import numba

    rng = np.random.default_rng(1)
    probs = [rng.dirichlet(np.ones(CLASSES), len(p)).astype(np.float32) for p, _ in scans]
    n_pts = sum(len(p) for p, _ in scans)
    all_threads = numba.get_num_threads()  # what a user gets by default
    for threads in sorted({1, all_threads}):  # compile / load the kernels outside the timing
        _ours_with(threads, False, scans[:1], probs[:1], False)
    rows, maps, clouds = [], {}, _world_clouds(scans)
    for disc in (False, True):
        variants = _variants(all_threads, disc)
        fns = {
            k: (lambda t=t, a=a, d=disc: _ours_with(t, a, scans, probs, d))
            for k, (t, a) in variants.items()
        } | {"octomap": lambda d=disc: _octomap(clouds, d)}
        load = os.getloadavg()[0]
        best = _interleaved_best(fns, repeat)
        load_end = os.getloadavg()[0]
        t_octo, cpu_octo, tree = best["octomap"]
        mode = "discretize" if disc else "exact"
        for k, (threads, adaptive) in variants.items():
            t_ours, cpu_ours, (m, used) = best[k]
            maps[disc] = (m, tree)
            rows.append(
                result(
                    f"voxel integration {label} ({mode}, {VOXEL} m, {MAX_RANGE:.0f} m, "
                    f"{CLASSES} classes, {k})",
                    n_pts / t_ours,
                    "points/s",
                    f"octomap insertPointCloud ({mode}, 1 thread)",
                    n_pts / t_octo,
                    seconds=t_ours,
                    reference_seconds=t_octo,
                    seconds_cpu=cpu_ours,
                    reference_seconds_cpu=cpu_octo,
                    ratio_cpu=cpu_octo / cpu_ours,
                    repeats=repeat,
                    points=n_pts,
                    scans=len(scans),
                    voxels=len(m),
                    occupied=len(m.occupied()),
                    octomap_leaves=tree.getNumLeafNodes(),
                    numba_threads=threads,
                    adaptive_threads=adaptive,
                    mean_threads_used_last_run=used,
                    load_average_1min=load,
                    load_average_1min_end=load_end,
                )
            )
    m, tree = maps[False]
    allocated = m.memory_bytes() / len(m)
    m.compact()
    rows.append(
        result(
            f"memory per observed voxel {label} ({CLASSES} classes)",
            m.memory_bytes() / len(m),
            "bytes",
            "issue 4 target",
            64.0,
            allocated_while_mapping=allocated,
            voxels=len(m),
            voxels_with_classes=m.num_semantic,
        )
    )
    rows.append(
        result(
            f"memory per voxel {label}: mapweave (19 classes) vs octomap leaf (occupancy only)",
            m.memory_bytes() / len(m),
            "bytes",
            "octomap memoryUsage / leaf",
            tree.memoryUsage() / tree.getNumLeafNodes(),
        )
    )
    return rows


def _projection_row(scans, repeat: int) -> dict:
    from mapweave.perception.projection import SemanticProjector
    from mapweave.types import CameraModel

    pts = scans[0][0]
    K = np.array([[700.0, 0, 620], [0, 700, 190], [0, 0, 1]])
    R = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]])
    cam = CameraModel(1242, 375, K, T_cam_lidar=R)
    pm = np.random.default_rng(2).dirichlet(np.ones(CLASSES), (375, 1242)).astype(np.float32)
    proj = SemanticProjector()
    proj.label(pts, cam, pm)
    t, sem = best_time(lambda: proj.label(pts, cam, pm), max(repeat, 3))
    return result(
        f"semantic point cloud: project + z-buffer + label {len(pts):,} points "
        "(1242x375, 19 classes)",
        t * 1e3,
        "ms",
        "issue 4 brief (a few ms per 100k)",
        5.0 * len(pts) / 1e5,
        labelled=int(sem.mask.sum()),
    )


def run(quick: bool) -> list[dict]:
    repeat = 1 if quick else 5
    t0 = time.perf_counter()
    rows = []
    kitti = _kitti_scans()
    if kitti:
        rows += _speed_rows("SemanticKITTI 00", kitti, repeat)
    synth = _synthetic_scans(3 if quick else 10)
    rows += _speed_rows("synthetic street", synth, repeat)
    rows.append(_projection_row(kitti or synth, repeat))
    for r in rows:
        r["bench_seconds"] = time.perf_counter() - t0
    return rows
