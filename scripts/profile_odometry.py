"""Where the odometry's time goes (issue 20): cProfile of LidarInertialOdometry with IMU on
one simulated mission agent, and a side-by-side sweep of the settings that change the amount of
VGICP work (docs/odometry.md, "Beside RKO-LIO, and where the time goes").

    python scripts/profile_odometry.py profile [--duration 6]
    python scripts/profile_odometry.py sweep [--duration 4]

``profile`` runs once to warm up (numba, small_gicp) and profiles the second run; ``sweep``
runs the three urban-canyon agents with each setting in one process (ATE against the
simulator's poses, mean time per scan after the first).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats

import numpy as np

SETTINGS = (
    {},
    {"downsample": 0.75},
    {"downsample": 1.0},
    {"downsample": 1.0, "map_voxel": 1.0},
    {"max_iterations": 2},
)


def _odometry(msgs, T_il, **kw):
    from mapweave.odometry import LidarInertialOdometry
    from mapweave.sync import Synchronizer

    odo = LidarInertialOdometry(use_imu=True, T_imu_lidar=T_il, **kw)
    return odo.run(Synchronizer(expect_imu=True).run(msgs))


def profile(duration: float, agent: int = 1, top: int = 25) -> str:
    from mapweave.sim import analytic_odometry as synthetic

    msgs, _, T_il = synthetic.simulated_run("urban-canyon", agent=agent, duration=duration)
    _odometry(msgs, T_il)  # warm-up
    prof = cProfile.Profile()
    prof.enable()
    res = _odometry(msgs, T_il)
    prof.disable()
    out = io.StringIO()
    out.write(f"mean time per scan {np.mean([d.time_s for d in res.diagnostics[1:]]):.4f} s\n")
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(top)
    return out.getvalue()


def sweep(duration: float) -> list[tuple[dict, float, float]]:
    from mapweave.eval.trajectory import ate
    from mapweave.sim import analytic_odometry as synthetic

    runs = [synthetic.simulated_run("urban-canyon", agent=a, duration=duration) for a in range(3)]
    rows = []
    for kw in SETTINGS:
        errors, times = [], []
        for msgs, gt, T_il in runs:
            res = _odometry(msgs, T_il, **kw)
            errors.append(ate(gt, res.trajectory).errors)
            times += [d.time_s for d in res.diagnostics[1:]]
        rmse = float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))
        rows.append((kw, rmse, float(np.mean(times))))
    return rows


def main() -> None:
    import logging

    logging.basicConfig(level=logging.ERROR)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("profile", "sweep"))
    p.add_argument("--duration", type=float, default=None, help="seconds of flight per agent")
    a = p.parse_args()
    if a.what == "profile":
        print(profile(a.duration or 6.0))
        return
    for kw, rmse, t in sweep(a.duration or 4.0):
        print(f"{kw or 'defaults'}: ATE {rmse:.4f} m, {1e3 * t:.1f} ms per scan")


if __name__ == "__main__":
    main()
