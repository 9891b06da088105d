"""Odometry accuracy and speed vs KISS-ICP, side by side on the same data.

Data: the mission simulator (:mod:`mapweave.sim`, urban canyon, Livox-Mid360-like LiDAR, 200 Hz
IMU with noise and biases), all three agents run in memory, when it is importable; and the
analytic box hall of :mod:`mapweave.sim.analytic_odometry` (16-ring spinning LiDAR, an elliptic
loop with yaw wiggles and roll/pitch sway). ATE is the SE(3)-aligned translation RMSE
(mapweave.eval.trajectory.ate) over all agents' frames; time is the mean per-frame wall time
(first frame excluded), both single-threaded. KISS-ICP (the `peers` extra; default config, 1 m
voxels, deskew on with normalised point times) deskews to mid-sweep, so its poses are
compared with the ground truth at mid-sweep; ours with the ground truth at the sweep stamps.
Measured (2 shared cores, full run, 2026-12-13, routes at 6-7 m): simulated canyon, 3 agents x
20 s -- with IMU ATE 0.0093 m vs KISS-ICP 0.174 m (0.053x), 0.27x its per-frame time; LiDAR-only
0.0173 m (0.099x), 0.29x; box hall 0.0010 m (0.015x) / 0.0042 m (0.063x), 0.59x / 0.57x. (With
uav0 at 8-10 m, before, the canyon row was 0.031 m vs 0.151 m, 0.21x.)

Issue 23 adds, in the same run:

- ``*_frame_time`` rows of the runs above also carry ``before_s``: the same scans with the
  failure recovery off (the code path before issue 23), so the cost of detection on normal
  scans is a ratio measured side by side (``ratio_to_before``);
- ``odometry_balm_*``: the real BALM sequence (../shared/data/balm/realworld_100_176, 77 scans
  at 2 Hz, up to 41 deg apart, LiDAR only, its reference poses and stamps), ours against
  KISS-ICP (defaults, no per-point times so no deskew), ATE and time per frame; skipped when
  the folder is absent;
- ``odometry_aggr_*``: :mod:`mapweave.sim.aggressive` -- a handheld rig (garage) and a UAV
  (urban canyon) yawing at 90 deg/s with abrupt reversals, at 2, 5 and 10 Hz, Livox-like and
  spinning, with and without IMU, ~100 m (quick: handheld Livox at 2 Hz, 30 m): ATE (KISS-ICP
  on the same scans as the reference where LiDAR-only), the scans whose registration failed
  and were recovered, and the time per normal (not failed) scan.

Issue 20 adds RKO-LIO (PRBonn's LiDAR-inertial odometry, rko-lio 0.4.0, Python API; one thread,
default config; :func:`_rko`), run on the same messages in the same run as KISS-ICP and ours:
``odometry_{sim,hall}_lio_ate_vs_rko`` and ``..._lio_frame_time_vs_rko`` (ours with IMU against
RKO-LIO), each carrying the issue's goal against the better peer (the lower ATE of KISS-ICP and
RKO-LIO): ``ate_ratio`` <= 0.8 at ``time_ratio`` <= 1.5 (``goal_met``). RKO-LIO runs in a child
process (it prints profiler tables on exit). rko-lio declares typer<0.28 (ours: 0.29), so
``make bench`` installs it with --no-deps; the LIO class needs numpy, pyyaml and rich only.
Full run (``python -m bench.bench_odometry --peers --full``: 3 agents x 20 s + 150 hall frames,
2 shared cores under load ~20, 2026-12-21): sim ours 0.0093 m vs RKO-LIO 0.123 m (0.075x) at
3.1x its time per scan; hall 0.0010 m vs RKO-LIO 0.095 m / KISS-ICP 0.066 m, 4.1x RKO-LIO's
time, 0.69x KISS-ICP's (the better peer there by ATE: goal met). The profile of our odometry
and the settings that move its time: docs/odometry.md.
"""

from __future__ import annotations

import time

import numpy as np

from bench.common import result


def _kiss(scans, voxel: float):
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.mapping.voxel_size = voxel
    # deskew needs per-point times (all-zero times make KISS-ICP's normalisation NaN)
    cfg.data.deskew = all(s.time_offsets is not None for s in scans)
    cfg.data.max_range = 100.0
    cfg.data.min_range = 1.0
    cfg.registration.max_num_threads = 1  # like ours (small_gicp threads=1): same footing
    k = KissICP(cfg)
    poses, times = [], []
    for s in scans:
        t0 = time.perf_counter()
        ts = (
            s.time_offsets / max(s.duration, 1e-6)
            if s.time_offsets is not None
            else np.zeros(len(s))
        )
        k.register_frame(s.points.astype(np.float64), ts)
        times.append(time.perf_counter() - t0)
        poses.append(k.last_pose.copy())
    return np.array(poses), times[1:]


def _guarded(fn, *args, quiet: bool = False):
    """``fn(*args)`` in a child process (None when it died): KISS-ICP aborts the interpreter
    (Sophus ``SO3::exp failed``) when it loses track on the aggressive runs. ``quiet`` sends
    the child's stdout/stderr to /dev/null (RKO-LIO prints its profiler tables on exit)."""
    import multiprocessing as mp
    import os

    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)

    def work():
        if quiet:
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            os.dup2(null, 2)
        child.send(fn(*args))
        child.close()

    p = ctx.Process(target=work)
    p.start()
    out = parent.recv() if parent.poll(3600) else None
    p.join()
    return out if p.exitcode == 0 else None


def _kiss_guarded(scans, voxel: float):
    """:func:`_kiss` in a child process (:func:`_guarded`); None when KISS-ICP aborted."""
    return _guarded(_kiss, scans, voxel)


RKO_EPOCH_NS = 1_700_000_000 * 10**9  # RKO-LIO takes absolute ns stamps; the runs start at 0


def _rko(msgs, T_imu_lidar):
    """RKO-LIO (rko-lio 0.4.0, ``rko_lio.lio.LIO``; the `peers` extra, installed --no-deps
    by ``make bench``) on the same messages: default LIOConfig but one thread (like ours and
    KISS-ICP here), the LiDAR as its base frame (so its poses are ``T_world_lidar``), the IMU
    extrinsic ``inv(T_imu_lidar)``. Events in time order, a scan at its end time (as RKO-LIO's
    Sequencer feeds it: the IMU up to the scan's end first). Returns (pose stamps s, poses
    (N, 4, 4), time per scan s: its registration plus the IMU samples added since the last)."""
    from rko_lio.config import LIOConfig
    from rko_lio.lio import LIO

    from mapweave.geometry import inv, quat_to_matrix
    from mapweave.types import ImuBatch, Scan

    def ns(t: float) -> int:
        return RKO_EPOCH_NS + int(round(t * 1e9))

    lio = LIO(LIOConfig(max_num_threads=1))
    T_base_imu = np.eye(4) if T_imu_lidar is None else inv(T_imu_lidar)
    events = []
    for m in msgs:
        if isinstance(m, Scan):
            events.append((m.stamp + m.duration, 1, m))
        elif isinstance(m, ImuBatch):
            events += [(t, 0, (a, w, t)) for t, w, a in zip(m.stamps, m.gyro, m.accel, strict=True)]
    events.sort(key=lambda e: (e[0], e[1]))
    times, imu_s = [], 0.0
    for _, kind, x in events:
        t0 = time.perf_counter()
        if kind == 0:
            a, w, t = x
            lio.add_imu_measurement(a, w, ns(t), T_base_imu)
            imu_s += time.perf_counter() - t0
            continue
        stamps = RKO_EPOCH_NS + np.round((x.stamp + x.time_offsets) * 1e9).astype(np.int64)
        end = ns(x.stamp + x.duration)
        lio.register_scan(x.points.astype(np.float64), stamps, np.eye(4), ns(x.stamp), end)
        times.append(time.perf_counter() - t0 + imu_s)
        imu_s = 0.0
    st, p = lio.poses_with_timestamps()
    p = np.asarray(p, dtype=np.float64).reshape(-1, 7)  # x y z qx qy qz qw
    poses = np.repeat(np.eye(4)[None], len(p), axis=0)
    poses[:, :3, 3], poses[:, :3, :3] = p[:, :3], quat_to_matrix(p[:, 3:])
    return (np.asarray(st, dtype=np.int64) - RKO_EPOCH_NS) * 1e-9, poses, times[1:]


def _rko_errors(gt, out) -> np.ndarray | None:
    """ATE errors of an :func:`_rko` result against the ground truth interpolated at its pose
    stamps (scan ends: RKO-LIO deskews to the end of a sweep); None when it failed."""
    from mapweave.types import Trajectory

    if out is None or not np.all(np.isfinite(out[1])):
        return None
    stamps, poses, _ = out
    keep = (stamps >= gt.stamps[0]) & (stamps <= gt.stamps[-1])
    ref = Trajectory(stamps[keep], gt.interpolate(stamps[keep]))
    return _errors(ref, Trajectory(stamps[keep], poses[keep]))


def _have_rko() -> bool:
    try:
        import rko_lio.lio  # noqa: F401
    except ImportError:
        return False
    return True


def _ours(msgs, use_imu: bool, T_imu_lidar=None, **kw):
    from mapweave.odometry import LidarInertialOdometry
    from mapweave.sync import Synchronizer

    odo = LidarInertialOdometry(use_imu=use_imu, T_imu_lidar=T_imu_lidar, **kw)
    res = odo.run(Synchronizer(expect_imu=use_imu).run(msgs))
    return res.trajectory, [d.time_s for d in res.diagnostics[1:]]


def _ours_result(msgs, use_imu: bool, T_imu_lidar=None):
    from mapweave.odometry import LidarInertialOdometry
    from mapweave.sync import Synchronizer

    odo = LidarInertialOdometry(use_imu=use_imu, T_imu_lidar=T_imu_lidar)
    return odo.run(Synchronizer(expect_imu=use_imu).run(msgs))


def _errors(gt, est) -> np.ndarray:
    from mapweave.eval.trajectory import ate

    return ate(gt, est).errors


def _runs(quick: bool):
    """(label, messages, ground truth, ground truth at mid-sweep, T_imu_lidar) per run."""
    from mapweave.sim import analytic_odometry as synthetic
    from mapweave.types import Scan, Trajectory

    runs = []
    try:
        import mapweave.sim.mission  # noqa: F401

        have_sim = True
    except ImportError:
        have_sim = False
    if have_sim:
        for agent in range(3):
            msgs, gt, T_il = synthetic.simulated_run(
                "urban-canyon", agent=agent, duration=4.0 if quick else 20.0
            )
            runs.append(("sim", msgs, gt, None, T_il))
    motion = synthetic.loop_motion()
    msgs, gt = synthetic.sequence(
        synthetic.room_world(),
        motion,
        40 if quick else 150,
        gyro_bias=(0.01, -0.005, 0.003),
        accel_bias=(0.05, -0.03, 0.02),
    )
    scans = [m for m in msgs if isinstance(m, Scan)]
    mid = gt.stamps + 0.5 * np.array([s.duration for s in scans])
    runs.append(
        ("hall", msgs, gt, Trajectory(mid, np.stack([motion(float(t)) for t in mid])), None)
    )
    return runs


def _sim_mid_gt(gt, scans):
    """Simulator ground truth at mid-sweep, interpolated (sweeps are 0.1 s, poses smooth)."""
    from mapweave.types import Trajectory

    mid = gt.stamps + 0.5 * np.array([s.duration for s in scans])
    return Trajectory(mid, gt.interpolate(mid))


def run(quick: bool) -> list[dict]:
    from mapweave.types import Scan, Trajectory

    acc: dict[str, dict[str, list]] = {}
    rko = _have_rko()
    for label, msgs, gt, gt_mid, T_il in _runs(quick):
        scans = [m for m in msgs if isinstance(m, Scan)]
        if gt_mid is None:
            gt_mid = _sim_mid_gt(gt, scans)
        keys = ("kiss_e", "kiss_t", "lio_e", "lio_t", "lidar_e", "lidar_t", "lio_b", "lidar_b")
        d = acc.setdefault(label, {k: [] for k in (*keys, "rko_e", "rko_t", "rko_fail")})
        kp, kt = _kiss(scans, voxel=1.0)
        d["kiss_e"].append(_errors(gt_mid, Trajectory(gt_mid.stamps, kp)))
        d["kiss_t"] += kt
        if rko:  # every run here has an IMU
            peer = _guarded(_rko, msgs, T_il, quiet=True)
            if (e := _rko_errors(gt, peer)) is None:
                d["rko_fail"].append(1)
            else:
                d["rko_e"].append(e)
                d["rko_t"] += peer[2]
        for use_imu, key in ((True, "lio"), (False, "lidar")):
            traj, t = _ours(msgs, use_imu, T_il)
            d[f"{key}_e"].append(_errors(gt, traj))
            d[f"{key}_t"] += t
            d[f"{key}_b"] += _ours(msgs, use_imu, T_il, recovery=False)[1]  # before issue 23
    out = []
    for label, d in acc.items():
        k_ate = float(np.sqrt(np.mean(np.concatenate(d["kiss_e"]) ** 2)))
        k_t = float(np.mean(d["kiss_t"]))
        for key, name in (("lio", "lio"), ("lidar", "lidar_only")):
            a = float(np.sqrt(np.mean(np.concatenate(d[f"{key}_e"]) ** 2)))
            t = float(np.mean(d[f"{key}_t"]))
            before = float(np.mean(d[f"{key}_b"]))
            out.append(
                result(
                    f"odometry_{label}_{name}_ate",
                    a,
                    "m",
                    "kiss-icp",
                    k_ate,
                )
            )
            out.append(
                result(
                    f"odometry_{label}_{name}_frame_time",
                    t,
                    "s",
                    "kiss-icp",
                    k_t,
                    before_s=before,
                    ratio_to_before=t / before,
                )
            )
        if d["rko_e"]:
            out += _peer_rows(label, d, k_ate, k_t)
    out += _balm_rows()
    out += _aggressive_rows(quick)
    return out


def _rmse(parts) -> float:
    return float(np.sqrt(np.mean(np.concatenate(parts) ** 2)))


def _peer_rows(label: str, d: dict, k_ate: float, k_t: float) -> list[dict]:
    """Ours (with IMU) against RKO-LIO, and issue 20's goal against the better peer (lower
    ATE of KISS-ICP and RKO-LIO): ATE <= 0.8x its ATE at <= 1.5x its time per scan."""
    a, t = _rmse(d["lio_e"]), float(np.mean(d["lio_t"]))
    r_ate, r_t = _rmse(d["rko_e"]), float(np.mean(d["rko_t"]))
    peer, p_ate, p_t = min((("rko-lio", r_ate, r_t), ("kiss-icp", k_ate, k_t)), key=lambda x: x[1])
    goal = dict(
        better_peer=peer,
        ate_ratio=a / p_ate,
        time_ratio=t / p_t,
        goal_met=bool(a / p_ate <= 0.8 and t / p_t <= 1.5),
        rko_failed_runs=len(d["rko_fail"]),
    )
    return [
        result(f"odometry_{label}_lio_ate_vs_rko", a, "m", "rko-lio", r_ate, **goal),
        result(f"odometry_{label}_lio_frame_time_vs_rko", t, "s", "rko-lio", r_t, **goal),
    ]


def _balm_rows() -> list[dict]:
    """The real BALM sequence: ours (LiDAR only, its stamps) vs KISS-ICP, ATE and time."""
    from pathlib import Path

    from mapweave.io.pointfiles import PointFileReader
    from mapweave.types import Trajectory

    folder = Path(__file__).resolve().parents[1].parent / "shared/data/balm/realworld_100_176"
    if not folder.is_dir():
        return []
    reader = PointFileReader(folder)
    scans, gt = [reader[i] for i in range(len(reader))], reader.ground_truth()
    kp, kt = _kiss_guarded(scans, voxel=1.0)
    k_ate = float(np.sqrt(np.mean(_errors(gt, Trajectory(gt.stamps, kp)) ** 2)))
    res = _ours_result(scans, use_imu=False)
    a = float(np.sqrt(np.mean(_errors(gt, res.trajectory) ** 2)))
    t = float(np.mean([d.time_s for d in res.diagnostics[1:]]))
    fails = dict(failed=len(res.failed_frames), recovered=len(res.recovered_frames))
    return [
        result("odometry_balm_lidar_only_ate", a, "m", "kiss-icp", k_ate, **fails),
        result("odometry_balm_lidar_only_frame_time", t, "s", "kiss-icp", float(np.mean(kt))),
    ]


def _aggressive_cases(quick: bool):
    from mapweave.sim.aggressive import AggressiveSpec

    if quick:
        yield "handheld", AggressiveSpec("handheld", 2.0, "livox", False, 30.0, scenario="garage")
        return
    for kind, scenario in (("handheld", "garage"), ("uav", "urban-canyon")):
        for sensor in ("livox", "spinning"):
            for rate in (2.0, 5.0, 10.0):
                for imu in (True, False):
                    yield kind, AggressiveSpec(kind, rate, sensor, imu, scenario=scenario)


def _aggressive_rows(quick: bool) -> list[dict]:
    """Aggressive yaw with reversals: ATE, failed / recovered scans, time per normal scan."""
    from mapweave.sim.aggressive import aggressive_run, lidar_truth
    from mapweave.types import Scan, Trajectory

    out = []
    for kind, spec in _aggressive_cases(quick):
        msgs, gt, T_il = aggressive_run(spec)
        res = _ours_result(msgs, spec.imu, T_il)
        a = float(np.sqrt(np.mean(_errors(gt, res.trajectory) ** 2)))
        normal = [d.time_s for d in res.diagnostics[1:] if not d.failed]
        mode = "lio" if spec.imu else "lidar_only"
        name = f"odometry_aggr_{kind}_{spec.sensor}_{spec.rate:g}hz_{mode}"
        extra = dict(
            failed=len(res.failed_frames),
            recovered=len(res.recovered_frames),
            lost=sum(d.lost for d in res.diagnostics),
            scans=len(gt),
        )
        if spec.imu:
            out.append(result(f"{name}_ate", a, "m", "none", float("nan"), **extra))
        else:
            scans = [m for m in msgs if isinstance(m, Scan)]
            kiss = _kiss_guarded(scans, voxel=1.0)
            mid = gt.stamps + 0.5 * np.array([m.duration for m in scans])
            gt_mid = Trajectory(mid, lidar_truth(spec, mid))
            k_ate = (  # inf: KISS-ICP lost track and aborted
                float(np.sqrt(np.mean(_errors(gt_mid, Trajectory(mid, kiss[0])) ** 2)))
                if kiss is not None and np.all(np.isfinite(kiss[0]))
                else float("inf")
            )
            out.append(result(f"{name}_ate", a, "m", "kiss-icp", k_ate, **extra))
        out.append(
            result(f"{name}_normal_frame_time", float(np.mean(normal)), "s", "none", float("nan"))
        )
    return out


def run_peers(quick: bool) -> list[dict]:
    """Only the with-IMU comparison of :func:`run` (ours, KISS-ICP, RKO-LIO on the sim and
    hall runs, same process): ``python -m bench.bench_odometry --peers [--full]``."""
    from mapweave.types import Scan, Trajectory

    out = []
    for label, msgs, gt, gt_mid, T_il in _runs(quick):
        scans = [m for m in msgs if isinstance(m, Scan)]
        gt_mid = _sim_mid_gt(gt, scans) if gt_mid is None else gt_mid
        d = {k: [] for k in ("kiss_e", "kiss_t", "lio_e", "lio_t", "rko_e", "rko_t", "rko_fail")}
        if out and out[-1][0] == label:
            d = out[-1][1]
        else:
            out.append((label, d))
        kp, kt = _kiss(scans, voxel=1.0)
        d["kiss_e"].append(_errors(gt_mid, Trajectory(gt_mid.stamps, kp)))
        d["kiss_t"] += kt
        peer = _guarded(_rko, msgs, T_il, quiet=True)
        if (e := _rko_errors(gt, peer)) is None:
            d["rko_fail"].append(1)
        else:
            d["rko_e"].append(e)
            d["rko_t"] += peer[2]
        traj, t = _ours(msgs, True, T_il)
        d["lio_e"].append(_errors(gt, traj))
        d["lio_t"] += t
    rows = []
    for label, d in out:
        if d["rko_e"]:
            rows += _peer_rows(label, d, _rmse(d["kiss_e"]), float(np.mean(d["kiss_t"])))
    return rows


if __name__ == "__main__":
    import logging
    import sys

    logging.basicConfig(level=logging.ERROR)
    full = "--full" in sys.argv
    for row in (run_peers if "--peers" in sys.argv else run)(quick=not full):
        print(row)
