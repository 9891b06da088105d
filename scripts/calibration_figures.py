"""The error figures of docs/calibration.md: ``mapweave calibrate``'s refinement from seeded
perturbations of a known extrinsic, on the simulator's still frames and the KITTI object frames.

    .venv/bin/python scripts/calibration_figures.py [--sim] [--kitti] [--seeds 0,1]

Prints one line per case: rotation / translation error before and after (against the
simulator's mounting or KITTI's calibration files), the time taken. KITTI cases are skipped
when ../shared/data is absent. Nothing is written.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from mapweave.geometry import inv, make_pose, rotation_angle, so3_exp

KITTI = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "kitti_object" / "training"


def perturbed(T, deg, metres, seed):
    """As tests/test_calibrate.py: a seeded rotation about a random axis and a random shift."""
    rng = np.random.default_rng(seed)
    axis, shift = rng.normal(size=3), rng.normal(size=3)
    D = make_pose(
        so3_exp(axis / np.linalg.norm(axis) * np.radians(deg)),
        shift / np.linalg.norm(shift) * metres,
    )
    return D @ T


def errors(T, T_true):
    E = T @ inv(T_true)
    return np.degrees(rotation_angle(E[:3, :3])), 100 * np.linalg.norm(T[:3, 3] - T_true[:3, 3])


def line(name, T0, T, T_true, seconds):
    r0, t0 = errors(T0, T_true)
    r1, t1 = errors(T, T_true)
    print(f"{name:44s} {r0:5.2f} deg {t0:5.1f} cm -> {r1:5.3f} deg {t1:5.2f} cm  ({seconds:.0f} s)")


def sim(seeds):
    from mapweave.perception.calibration import EdgeCalibrator
    from mapweave.sim.calib_frames import still_frames
    from mapweave.sim.camera import default_T_cam_lidar

    cam, frames = still_frames(default_T_cam_lidar())
    for deg, m, translate in ((3.0, 0.0, False), (3.0, 0.10, False), (3.0, 0.10, True)):
        for seed in seeds:
            T0 = perturbed(cam.T_cam_lidar, deg, m, seed)
            t = time.perf_counter()
            cal = EdgeCalibrator(cam.K)
            cal.add_frames(frames, T0)
            res = cal.refine(T0, estimate_translation=translate)
            name = f"sim still x6, {deg:g} deg/{100 * m:g} cm, seed {seed}" + (
                ", +translation" if translate else ""
            )
            line(name, T0, res.T_cam_lidar, cam.T_cam_lidar, time.perf_counter() - t)


def kitti(seeds):
    from mapweave.io import open_input
    from mapweave.pipeline.calibration import calibrate_input

    if not KITTI.is_dir():
        print("KITTI object frames absent: skipped")
        return
    with open_input(KITTI) as r:
        truth = {i: r.T_cam_lidar(i) for i in range(3)}
    for frames in ([0], [1], [2], [1, 2]):
        for seed in seeds:
            T_true = truth[frames[0]]
            T0 = perturbed(T_true, 2.0, 0.06, seed)
            t = time.perf_counter()
            res = calibrate_input(KITTI, T_init=T0, frames=frames).result
            name = f"KITTI frames {frames}, 2 deg/6 cm, seed {seed}"
            line(name, T0, res.T_cam_lidar, T_true, time.perf_counter() - t)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sim", action="store_true")
    p.add_argument("--kitti", action="store_true")
    p.add_argument("--seeds", default="0,1")
    a = p.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    if a.sim or not a.kitti:
        sim(seeds)
    if a.kitti or not a.sim:
        kitti(seeds)


if __name__ == "__main__":
    main()
