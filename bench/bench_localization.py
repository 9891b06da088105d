"""Semantic vs range-based global localization, and periodic relocalization vs odometry alone.

Data: the labelled box garage of :mod:`mapweave.localization.synthetic` (48 x 30 m, columns,
parked cars and motorcycles, pedestrians; garage8 classes) with an analytic VLP-16-like scan
(16 x 1800) at known poses, until the simulator's garage/urban scenarios are wired in.

Global localization (issue 9 target): 10 000 particles spread over the free space, the robot
drives a random walk (0.4 m per scan, odometry = true increments + noise); a start succeeds
when the filter declares convergence within 40 scans and the estimate is within 0.5 m and
2 deg of the truth. Both modes see the same walks and scans. Time is the filter's wall time
until convergence (scan simulation excluded), median over the starts; also the CPU time.

Relocalization (paper 003 Table 7): drift (3 % scale, 0.4 deg yaw bias per scan, noise)
injected into ground-truth odometry; every 10 s a tracking MCL (1000 particles, 3 scans)
corrects it. Location/yaw RMSE of the corrected trajectory vs odometry alone.
"""

from __future__ import annotations

import platform
import time

import numpy as np

Z = 0.45


def _world(seed: int = 0):
    from mapweave.localization import synthetic as S
    from mapweave.localization.render import MapGrid

    scene = S.garage(seed)
    pts, labels = scene.surface_points(0.15)
    return scene, MapGrid.from_points(pts, labels)


def _walk_scans(scene, seed: int, steps: int):
    from mapweave.localization import synthetic as S
    from mapweave.localization.mcl import relative
    from mapweave.localization.range_image import RangeImageSpec, project_scan

    rng = np.random.default_rng(1000 + seed)
    gt = S.random_walk(scene, S.random_free_pose(scene, rng, Z), steps, rng, Z)
    deltas = [None] + [relative(gt[k - 1], gt[k]) + rng.normal(0, [0.02, 0.02, 0.005])
                       for k in range(1, len(gt))]
    cache: dict[int, object] = {}

    def image(k: int):
        if k not in cache:
            pts, lab = S.simulate_scan(scene, gt[k], Z, np.random.default_rng(seed * 97 + k))
            cache[k] = project_scan(pts, lab, RangeImageSpec())
        return cache[k]

    return gt, deltas, image


def _global_trial(grid, mode: str, gt, deltas, image, seed: int, particles: int):
    from mapweave.localization.mcl import MonteCarloLocalizer, wrap
    from mapweave.localization.range_image import RangeImageSpec

    mcl = MonteCarloLocalizer(grid, RangeImageSpec(), z_sensor=Z, mode=mode,
                              n_particles=particles, ignore_labels=(7,), seed=seed)
    mcl.init_global()
    wall = cpu = 0.0
    for k in range(len(gt)):
        img = image(k)
        t, c = time.perf_counter(), time.process_time()
        est = mcl.step(deltas[k], img)
        wall += time.perf_counter() - t
        cpu += time.process_time() - c
        if est.converged:
            break
    e = float(np.hypot(*(est.pose[:2] - gt[k][:2])))
    ey = float(np.degrees(abs(wrap(est.pose[2] - gt[k][2]))))
    return dict(ok=bool(est.converged and e < 0.5 and ey < 2.0), err=e, yaw=ey, scans=k + 1,
                wall=wall, cpu=cpu)


def global_localization(starts: int, particles: int = 10000) -> dict[str, dict]:
    scene, grid = _world(0)
    out = {m: [] for m in ("semantic", "range")}
    for s in range(starts):
        gt, deltas, image = _walk_scans(scene, s, 40)
        for mode in out:
            out[mode].append(_global_trial(grid, mode, gt, deltas, image, s, particles))
    return {m: dict(success=100.0 * np.mean([r["ok"] for r in rs]),
                    median_wall=float(np.median([r["wall"] for r in rs])),
                    median_cpu=float(np.median([r["cpu"] for r in rs])),
                    median_scans=float(np.median([r["scans"] for r in rs])), trials=rs)
            for m, rs in out.items()}


def relocalization(steps: int, seed: int = 5) -> dict[str, float]:
    from mapweave.localization import synthetic as S
    from mapweave.localization.mcl import MonteCarloLocalizer, compose, relative, wrap
    from mapweave.localization.range_image import RangeImageSpec
    from mapweave.localization.relocalization import PeriodicRelocalizer, planar, planar_matrix
    from mapweave.types import Trajectory

    scene, grid = _world(1)
    gt, _, image = _walk_scans(scene, seed, steps)
    rng = np.random.default_rng(seed)
    odom = [np.zeros(3)]
    for k in range(1, len(gt)):
        d = relative(gt[k - 1], gt[k]) * [1.03, 1.03, 1.0] + [0, 0, np.radians(0.4)]
        odom.append(compose(odom[-1], d + rng.normal(0, [0.01, 0.01, 0.002])))
    odom = np.array(odom)
    traj = Trajectory(np.arange(len(gt), dtype=float),
                      np.array([planar_matrix(p, Z) for p in odom]))

    def make():
        return MonteCarloLocalizer(grid, RangeImageSpec(), z_sensor=Z, n_particles=1000,
                                   min_particles=300, seed=int(rng.integers(1 << 30)))

    res = PeriodicRelocalizer(make, period=10.0, scans_per_fix=3).run(traj, image,
                                                                     initial_pose=gt[0])

    def rmse(est):
        pos = np.sqrt(np.mean(np.sum((est[:, :2] - gt[:, :2]) ** 2, axis=1)))
        return float(pos), float(np.degrees(np.sqrt(np.mean(wrap(est[:, 2] - gt[:, 2]) ** 2))))

    (po, yo), (pc, yc) = rmse(compose(gt[0], odom)), rmse(planar(res.trajectory.poses))
    _ = S
    return dict(odom_pos=po, odom_yaw=yo, corr_pos=pc, corr_yaw=yc, fixes=len(res.fixes))


def _row(name, value, unit, reference, ref_value, machine):
    ratio = value / ref_value if ref_value else float("nan")
    return dict(name=name, value=round(value, 4), unit=unit, reference=reference,
                reference_value=round(ref_value, 4), ratio=round(ratio, 4), machine=machine)


def run(quick: bool) -> list[dict]:
    machine = f"{platform.machine()} {platform.processor() or ''}".strip()
    g = global_localization(5 if quick else 30)
    r = relocalization(60 if quick else 150)
    sem, rng_ = g["semantic"], g["range"]
    ref = "range-based MCL, same starts"
    return [
        _row("localization.global_success_semantic", sem["success"], "%", ref,
             rng_["success"], machine),
        _row("localization.global_median_time_semantic", sem["median_wall"], "s", ref,
             rng_["median_wall"], machine),
        _row("localization.global_median_cpu_semantic", sem["median_cpu"], "s", ref,
             rng_["median_cpu"], machine),
        _row("localization.global_median_scans_semantic", sem["median_scans"], "scans", ref,
             rng_["median_scans"], machine),
        _row("localization.global_success_target", sem["success"], "%",
             "issue 9 target (>= 90 %)", 90.0, machine),
        _row("localization.global_median_time_vs_paper", sem["median_wall"], "s",
             "paper 003 Table 6 semantic average (10.02 s)", 10.02, machine),
        _row("localization.reloc_location_rmse", r["corr_pos"], "m", "odometry alone",
             r["odom_pos"], machine),
        _row("localization.reloc_yaw_rmse", r["corr_yaw"], "deg", "odometry alone",
             r["odom_yaw"], machine),
    ]


if __name__ == "__main__":
    import json
    import sys

    for row in run(quick="--quick" in sys.argv):
        print(json.dumps(row))
