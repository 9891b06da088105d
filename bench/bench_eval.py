"""Evaluation benchmarks: ATE/RPE against evo (time and agreement), MME/MPV on 1 M points.

* ATE (Sim(3)-aligned, translation) and RPE (1 frame, translation) on a random 6-DoF
  trajectory and a noisy, re-framed, re-scaled, time-jittered copy, timed side by side with evo
  doing the same association + alignment + metric; a second row per metric gives the
  disagreement in RMSE (reference: the 1e-6 tolerance of the tests).
* Map quality (MME + MPV, r = 0.3 m) on a synthetic 1 M-point garage (noisy floor, ceiling,
  walls and columns, ~100 neighbours per point); reference: the 60 s target of issue 7. The
  numba kernel is compiled on a small cloud first, so the time is the steady-state one. The row
  also records the CPU time of all threads and the load average: on a shared machine the wall
  time mostly measures the other jobs.
"""

from __future__ import annotations

import copy
import os
import time

import numpy as np
from scipy.spatial.transform import Rotation

from bench.common import best_time, result


def _trajectories(n: int, seed: int = 0):
    from mapweave.types import Trajectory

    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, 0.3, (n, 3)) + [0.5, 0.0, 0.0], axis=0)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.05, (n, 3)), 0)).as_matrix()
    poses[:, :3, 3] = pos
    ref = Trajectory(100.0 + 0.1 * np.arange(n), poses)
    keep = np.sort(rng.choice(n, int(0.9 * n), replace=False))
    est = poses[keep].copy()
    est[:, :3, 3] = 1.2 * est[:, :3, 3] + rng.normal(0, 0.05, (len(keep), 3))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zyx", [40, 10, -5], degrees=True).as_matrix()
    T[:3, 3] = [5.0, -3.0, 1.0]
    return ref, Trajectory(ref.stamps[keep] + rng.uniform(-0.003, 0.003, len(keep)), T @ est)


def _evo(ref, est, kind: str):
    from evo.core import metrics, sync
    from evo.core.trajectory import PoseTrajectory3D

    r = PoseTrajectory3D(poses_se3=list(ref.poses), timestamps=ref.stamps.copy())
    e = PoseTrajectory3D(poses_se3=list(est.poses), timestamps=est.stamps.copy())
    r, e = sync.associate_trajectories(r, e, max_diff=0.01)
    if kind == "ate":
        e = copy.deepcopy(e)
        e.align(r, correct_scale=True)
        m = metrics.APE(metrics.PoseRelation.translation_part)
    else:
        m = metrics.RPE(
            metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames
        )
    m.process_data((r, e))
    return m.get_statistic(metrics.StatisticsType.rmse)


def _trajectory_rows(quick: bool) -> list[dict]:
    from mapweave.eval.trajectory import Alignment, ate, rpe

    n = 1000 if quick else 5000
    ref, est = _trajectories(n)
    ours = {
        "ate": lambda: ate(ref, est, align=Alignment.sim3).stats.rmse,
        "rpe": lambda: rpe(ref, est, delta=1).stats.rmse,
    }
    rows = []
    for kind, fn in ours.items():
        t_ours, v_ours = best_time(fn)
        t_evo, v_evo = best_time(lambda k=kind: _evo(ref, est, k), repeat=1 if not quick else 2)
        rows.append(result(f"{kind} time ({n} poses)", t_ours, "s", "evo 1.38", t_evo))
        rows.append(
            result(
                f"{kind} rmse |ours - evo|",
                abs(v_ours - v_evo),
                "m",
                "test tolerance",
                1e-6,
                rmse=v_ours,
                evo_rmse=v_evo,
            )
        )
    return rows


def garage_cloud(n: int, seed: int = 1, noise: float = 0.01) -> np.ndarray:
    """A 40 x 30 x 3 m garage: floor, ceiling, four walls, 24 columns (0.6 m square), noisy."""
    rng = np.random.default_rng(seed)
    L, W, H = 40.0, 30.0, 3.0
    cols = [(x, y) for x in np.linspace(5, 35, 6) for y in np.linspace(6, 24, 4)]
    areas = np.array([L * W, L * W, L * H, L * H, W * H, W * H, len(cols) * 4 * 0.6 * H])
    counts = rng.multinomial(n, areas / areas.sum())
    u = [rng.uniform(0, 1, (c, 2)) for c in counts]
    parts = [
        np.c_[u[0] * [L, W], np.zeros(counts[0])],
        np.c_[u[1] * [L, W], np.full(counts[1], H)],
        np.c_[u[2][:, 0] * L, np.zeros(counts[2]), u[2][:, 1] * H],
        np.c_[u[3][:, 0] * L, np.full(counts[3], W), u[3][:, 1] * H],
        np.c_[np.zeros(counts[4]), u[4][:, 0] * W, u[4][:, 1] * H],
        np.c_[np.full(counts[5], L), u[5][:, 0] * W, u[5][:, 1] * H],
    ]
    c = counts[6]
    which = rng.integers(0, len(cols), c)
    side = rng.integers(0, 4, c)
    s = rng.uniform(-0.3, 0.3, c)
    cx, cy = np.array(cols)[which].T
    dx = np.where(side == 0, -0.3, np.where(side == 1, 0.3, s))
    dy = np.where(side == 2, -0.3, np.where(side == 3, 0.3, s))
    parts.append(np.c_[cx + dx, cy + dy, u[6][:, 1] * H])
    pts = np.vstack(parts)
    return pts + rng.normal(0, noise, pts.shape)


def _map_quality_rows(quick: bool) -> list[dict]:
    from mapweave.eval.map_quality import map_quality

    warm = np.random.default_rng(0).normal(0, 0.1, (2000, 3))
    map_quality(warm)  # compiles the numba kernel (cached on disk afterwards)
    n = 200_000 if quick else 1_000_000
    pts = garage_cloud(n)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cpu0 = time.process_time()
    t, q = best_time(lambda: map_quality(pts), repeat=1)
    cpu = time.process_time() - cpu0  # all threads: what an idle machine would need in total
    return [
        result(
            f"map quality MME+MPV ({n:,} points)",
            t,
            "s",
            "issue 7 target (60 s per 1 M)",
            60.0 * n / 1_000_000,
            cpu_s=cpu,
            load_average=load,
            mme=q.mme,
            mpv=q.mpv,
            solitary=q.solitary,
        )
    ]


def run(quick: bool) -> list[dict]:
    return _trajectory_rows(quick) + _map_quality_rows(quick)
