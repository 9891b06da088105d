"""LiDAR(-inertial) odometry in the spirit of FAST-LIO2, on small_gicp.

:class:`LidarInertialOdometry` takes one scan at a time (with the IMU samples that cover it,
from :class:`mapweave.sync.Synchronizer`) and reads as its steps: range filter, start-up
alignment, IMU propagation (or a constant-velocity prediction without IMU), per-point deskew,
downsampling, coarse-to-fine VGICP against the local map, an iterated error-state Kalman update
with the registration cost (:mod:`mapweave.odometry.eskf`), a degeneracy check on the
registration Hessian, and the map update.

Poses are ``T_world_lidar`` at each scan's ``stamp`` (points are deskewed to that time). The
world frame is the first LiDAR frame, rotated so that z is up by the start-up gravity
alignment when an IMU is present (LiDAR-only: the first LiDAR frame itself); gravity is then
estimated in that fixed frame and :attr:`LidarInertialOdometry.T_level_world` levels it
exactly (it differs from identity when the start was not static).

The LiDAR enters the filter through small_gicp's VGICP Hessian and gradient, re-linearised at
every iteration of the iterated update (so degenerate directions get no LiDAR information and
follow the prediction) -- tightly coupled at the level of the registration cost. The update's
cost (``registration_cost``) is small_gicp's VGICP (GICP distribution-to-distribution
residuals) by default, or point-to-plane on the local map's voxel normals as in FAST-LIO2
(``"plane"``, :mod:`mapweave.odometry.plane_cost`, which says when each is better). The
coarse-to-fine registration that gives the update its starting point is small_gicp's VGICP.
LiDAR-only mode registers at mid-sweep (see ``_to_stamp``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable

import numpy as np
import small_gicp

from mapweave.geometry import inv, make_pose, se3_exp, se3_log, so3_log
from mapweave.odometry.degeneracy import degeneracy
from mapweave.odometry.deskew import deskew
from mapweave.odometry.eskf import Linearization, iterated_update
from mapweave.odometry.imu import (
    N_ERR,
    ImuNoise,
    NavState,
    gravity_align,
    propagate,
    rotation_between,
)
from mapweave.odometry.local_map import LocalMap
from mapweave.odometry.motion import cv_knots, level, mid_knots, start_knots
from mapweave.odometry.recovery import Attempt, FailureDetector, Recovery
from mapweave.odometry.result import FrameDiagnostics, FrameResult, OdometryResult
from mapweave.types import ImuBatch, Scan, Trajectory

log = logging.getLogger(__name__)

SWEEP_ITERATIONS = 2  # passes of the sweep-motion estimate (thinned LiDAR-only recordings)


class LidarInertialOdometry:
    """ESKF LiDAR-inertial odometry; LiDAR-only (constant velocity) when ``use_imu`` is false
    or no IMU arrives. Call :meth:`process` (a SyncedScan) or :meth:`register_frame` per scan,
    or :meth:`run` on an iterable of SyncedScan."""

    def __init__(
        self,
        *,
        use_imu: bool = True,
        min_range: float = 1.0,
        max_range: float = 100.0,
        downsample: float = 0.5,
        map_voxel: float = 0.5,
        coarse_factor: float = 3.0,
        map_horizon: int = 30,
        max_iterations: int = 5,
        max_correspondence: float = 1.0,
        lidar_info_scale: float = 1.0,
        degeneracy_ratio: float = 0.01,
        noise: ImuNoise | None = None,
        gravity: float = 9.81,
        cv_trans_sigma: float = 1.0,
        cv_rot_sigma: float = 0.5,
        max_frame_gap: float = 1.0,
        max_imu_gap: float = 0.05,
        T_imu_lidar: np.ndarray | None = None,
        threads: int = 1,
        min_inliers: int = 50,
        registration_cost: str = "gicp",
        recovery: bool = True,
        fail_relative: float = 0.8,
        fail_min_fitness: float = 0.3,
        recovery_yaw_step_deg: float = 20.0,
        recovery_yaw_max_deg: float = 100.0,
        recovery_tilt_deg: tuple[float, ...] = (20.0, 40.0),
        recovery_global: bool = True,
    ) -> None:
        self.use_imu = use_imu
        self.min_range, self.max_range = min_range, max_range
        self.downsample = downsample
        self.max_iterations = max_iterations
        self.info_scale = lidar_info_scale
        self.degeneracy_ratio = degeneracy_ratio
        self.noise = noise or ImuNoise()
        self.g = np.array([0.0, 0.0, -gravity])
        self.cv_sigma = (cv_trans_sigma, cv_rot_sigma)
        self.max_frame_gap = max_frame_gap
        self.max_imu_gap = max_imu_gap
        self.T_il = np.eye(4) if T_imu_lidar is None else np.asarray(T_imu_lidar, float)
        self.threads = threads
        self.min_inliers = min_inliers
        self.cost = registration_cost
        self.detector = FailureDetector(
            relative=fail_relative, min_fitness=fail_min_fitness, min_inliers=min_inliers
        )
        self.recovery = (
            Recovery(
                yaw_step_deg=recovery_yaw_step_deg,
                yaw_max_deg=recovery_yaw_max_deg,
                tilt_deg=tuple(recovery_tilt_deg),
            )
            if recovery
            else None
        )
        self.recovery_global = recovery_global
        self._sweep_twist: np.ndarray | None = None  # LiDAR-only: this sweep's own twist
        self._intervals: list[float] = []  # recent scan-to-scan intervals (s)
        self._coarse_factor, self._horizon = coarse_factor, map_horizon
        self.map = self._new_map(map_voxel, max_correspondence)
        self._first: Scan | None = None
        self.state: NavState | None = None
        self.P = np.eye(N_ERR)
        self._imu = ImuBatch(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
        self._imu_mode = False
        self._twist = np.zeros(6)  # LiDAR-only body twist (rho, omega) per second
        self._last_ref, self._ref_t = np.eye(4), 0.0  # LiDAR-only: last mid-sweep pose, time
        self._stamps: list[float] = []
        self._degenerate_since: int | None = None  # first scan of the current degenerate run
        self._poses: list[np.ndarray] = []
        self.diagnostics: list[FrameDiagnostics] = []

    @classmethod
    def from_config(cls, cfg, T_imu_lidar: np.ndarray | None = None) -> LidarInertialOdometry:
        """From an ``OdometryConfig`` (or a whole ``MapweaveConfig``); an explicit extrinsic
        (e.g. from the input's calibration) wins over the config's."""
        o = getattr(cfg, "odometry", cfg)
        sync = getattr(cfg, "sync", None)
        if T_imu_lidar is None and o.T_imu_lidar is not None:
            T_imu_lidar = np.asarray(o.T_imu_lidar, dtype=np.float64).reshape(4, 4)
        return cls(
            use_imu=o.use_imu,
            min_range=o.min_range,
            max_range=o.max_range,
            downsample=o.downsample,
            map_voxel=o.map_voxel,
            coarse_factor=o.coarse_factor,
            map_horizon=o.map_horizon,
            max_iterations=o.max_iterations,
            max_correspondence=o.max_correspondence,
            lidar_info_scale=o.lidar_info_scale,
            degeneracy_ratio=o.degeneracy_ratio,
            noise=ImuNoise(o.gyro_noise, o.accel_noise, o.gyro_bias_walk, o.accel_bias_walk),
            gravity=o.gravity,
            cv_trans_sigma=o.cv_trans_sigma,
            cv_rot_sigma=o.cv_rot_sigma,
            max_frame_gap=o.max_frame_gap,
            max_imu_gap=sync.max_imu_gap if sync is not None else 0.05,
            T_imu_lidar=T_imu_lidar,
            threads=o.threads,
            registration_cost=o.registration_cost,
            recovery=o.recovery,
            fail_relative=o.fail_relative,
            fail_min_fitness=o.fail_min_fitness,
            recovery_yaw_step_deg=o.recovery_yaw_step_deg,
            recovery_yaw_max_deg=o.recovery_yaw_max_deg,
            recovery_tilt_deg=tuple(o.recovery_tilt_deg),
            recovery_global=o.recovery_global,
        )

    # ----------------------------------------------------------------- public API
    def run(self, synced: Iterable) -> OdometryResult:
        """Process every SyncedScan of an iterable; the trajectory and diagnostics."""
        for s in synced:
            self.process(s)
        return self.result()

    def process(self, synced) -> FrameResult:
        """One :class:`mapweave.sync.SyncedScan`."""
        return self.register_frame(synced.scan, synced.imu)

    def result(self) -> OdometryResult:
        traj = Trajectory(
            np.array(self._stamps),
            np.array(self._poses) if self._poses else np.zeros((0, 4, 4)),
            child_frame_id="lidar",
        )
        return OdometryResult(traj, list(self.diagnostics), self.T_level_world)

    @property
    def T_level_world(self) -> np.ndarray:
        """Rotation taking the world frame to one whose z is up by the gravity estimate."""
        if self.state is None or not self._imu_mode:
            return np.eye(4)
        return make_pose(rotation_between(-self.state.g, np.array([0.0, 0.0, 1.0])))

    @property
    def trajectory(self) -> Trajectory:
        return self.result().trajectory

    @property
    def stamps(self) -> list[float]:
        """The stamps of the scans registered so far, oldest first (the odometry's own list,
        not a copy: read it, do not change it)."""
        return self._stamps

    @property
    def poses(self) -> list[np.ndarray]:
        """``T_world_lidar`` of the scans registered so far, as :attr:`stamps` (not a copy)."""
        return self._poses

    def register_frame(self, scan: Scan, imu: ImuBatch | None = None) -> FrameResult:
        """Estimate the pose of one scan; the steps of the algorithm in order."""
        t0 = time.perf_counter()
        diag = FrameDiagnostics(
            index=len(self._stamps), stamp=scan.stamp, mode="lidar", n_points=len(scan)
        )
        # 1. Range filter (drops far outliers and non-finite points, with a warning)
        scan = raw = self._range_filter(scan, diag)
        # 2. Buffer the IMU; start-up alignment on the first frame
        self._buffer_imu(imu)
        if self.state is None:
            return self._initialize(scan, diag, t0)
        # 3. Predict the state at the scan's stamp (IMU propagation or constant velocity)
        prior, P, knots = self._predict(scan, diag)
        # 4. Deskew every point to the reference time with the predicted motion over the sweep
        scan = self._deskew(scan, knots)
        # 5. Downsample and estimate per-point covariances
        cloud = self._preprocess(scan)
        diag.n_source = cloud.size()
        # 6. Register to the local map (a failed registration is searched again from other
        #    guesses, see odometry.recovery) and fuse in the iterated ESKF update
        lin, cloud, scan = self._update(cloud, scan, raw, prior, P, diag)
        # 7. Report degeneracy from the registration Hessian
        self._check_degeneracy(lin, diag)
        # 8. Add the scan to the local map at its new pose; record the pose
        T = self._T_world_lidar()
        if self._first is not None:
            cloud, scan = self._rebuild_map(raw, T)
            T = self._T_world_lidar()
        if not diag.lost:
            self.map.insert(cloud, T)
        if not self._imu_mode:
            T, scan = self._to_stamp(scan, T)
        return self._finish(scan, T, diag, t0)

    # ----------------------------------------------------------------- steps
    def _range_filter(self, scan: Scan, diag: FrameDiagnostics) -> Scan:
        r = np.linalg.norm(scan.points, axis=1)
        finite = np.isfinite(r)
        keep = finite & (r >= self.min_range) & (r <= self.max_range)
        diag.n_far = int((~finite).sum() + (r[finite] > self.max_range).sum())
        wild = int((~finite).sum() + (r[finite] > 2 * self.max_range).sum())
        if wild:
            msg = (
                f"dropped {wild} points beyond {2 * self.max_range:.0f} m or not finite "
                f"(max range {np.nanmax(np.where(finite, r, np.nan), initial=0):.0f} m)"
            )
            log.warning("odometry: scan %d: %s", diag.index, msg)
            diag.notes.append(msg)
        return scan.select(keep)

    def _buffer_imu(self, imu: ImuBatch | None) -> None:
        if not self.use_imu or imu is None or len(imu) == 0:
            return
        b = ImuBatch.concat([self._imu, imu])
        order = np.argsort(b.stamps, kind="stable")
        st = b.stamps[order]
        uniq = np.concatenate([[True], np.diff(st) > 1e-9])
        idx = order[uniq]
        self._imu = ImuBatch(b.stamps[idx], b.gyro[idx], b.accel[idx], imu.frame_id)

    def _initialize(self, scan: Scan, diag: FrameDiagnostics, t0: float) -> FrameResult:
        diag.mode = "init"
        self.state = NavState(t=scan.stamp)
        self._imu_mode = len(self._imu) > 0
        if self._imu_mode:
            first = self._imu.between(-np.inf, scan.stamp + max(scan.duration, 0.1))
            R_wi, bg, static = gravity_align(first, -self.g[2])
            if not static:
                msg = "IMU not static at start: gravity from the average of the first samples"
                log.warning("odometry: %s", msg)
                diag.notes.append(msg)
            # world = first LiDAR frame, gravity-aligned: remove the yaw the alignment added
            R_wl = R_wi @ self.T_il[:3, :3]
            R_wl = level(R_wl)
            self.state.R = R_wl @ self.T_il[:3, :3].T
            self.state.p = -self.state.R @ self.T_il[:3, 3]
            self.state.bg = bg
            self.state.g = self.g.copy()
            # moving start: the tilt from the mean force is uncertain (accelerations bias it);
            # the world frame is fixed by the map, so the gravity estimate takes the tilt
            g_h = self.g[2] * (0.01 if static else 0.05)
            self.P = np.diag(
                np.r_[
                    [1e-6] * 3,
                    [1e-6] * 3,
                    [4.0] * 3,
                    [1e-4] * 3,
                    [0.05**2] * 3,
                    g_h**2,
                    g_h**2,
                    1e-6,
                ]
            )
            self._drop_imu_before(scan.stamp)
        else:
            self.P = np.diag([1e-6] * 6)
            if self.use_imu:
                log.info("odometry: no IMU with the first scan; running LiDAR-only")
        if scan.time_offsets is not None and scan.duration > 0:
            self._first = scan  # deskewed and re-inserted once the motion is known
        if self._imu_mode:  # rotation-only deskew of the first sweep (velocity unknown yet)
            scan = self._deskew(scan, self._sweep_knots(self.state, scan))
        else:
            self._last_ref, self._ref_t = self._T_world_lidar(), scan.stamp + scan.duration / 2
        cloud = self._preprocess(scan)
        diag.n_source = cloud.size()
        T = self._T_world_lidar()
        self.map.insert(cloud, T)
        return self._finish(scan, T, diag, t0)

    def _rebuild_map(self, scan: Scan, T: np.ndarray):
        """Start-up: the first sweep went into the map deskewed without a velocity (unknown
        yet); once the second frame gives one, rebuild the map from both raw sweeps deskewed at
        the two poses' constant velocity, and re-register the second sweep."""
        first, self._first = self._first, None
        T0 = self._poses[0]
        twist = se3_log(inv(self._last_ref if not self._imu_mode else T0) @ T) / max(
            scan.stamp - self._stamps[0], 1e-6
        )
        knots = start_knots if self._imu_mode else mid_knots
        # LIO registers at sweep starts, LiDAR-only at mid-sweep (see _to_stamp)
        half = 0.0 if self._imu_mode else 0.5
        T0_ref = T0 @ se3_exp(twist * first.duration * half)
        self.map = self._new_map(self.map.voxel, self.map.max_correspondence)
        self.map.insert(self._preprocess(self._deskew(first, knots(twist, first))), T0_ref)
        scan = self._deskew(scan, knots(twist, scan))
        cloud = self._preprocess(scan)
        T_init = T @ se3_exp(twist * scan.duration * half)
        T_wi = self.map.register(cloud, T_init).T_target_source @ inv(self.T_il)
        self.state.R, self.state.p = T_wi[:3, :3], T_wi[:3, 3]
        self._last_ref, self._ref_t = T0_ref, self._stamps[0] + first.duration * half
        return cloud, scan

    def _to_stamp(self, scan: Scan, T_ref: np.ndarray) -> tuple[np.ndarray, Scan]:
        """LiDAR-only: the pose and cloud at the scan's stamp from those at its mid-time.

        Registration runs at the sweep's mid-time so that a velocity error in the deskew does
        not shift the cloud as a whole (at the sweep start it would, and the constant-velocity
        loop of deskew -> pose -> velocity oscillates); the twist comes from mid-time poses.
        """
        t_ref = scan.stamp + scan.duration / 2
        dt = t_ref - self._ref_t
        if dt > 1e-6:
            self._twist = se3_log(inv(self._last_ref) @ T_ref) / dt
        if self._sweep_twist is not None:  # measured on the sweep itself: the latest motion
            self._twist, self._sweep_twist = self._sweep_twist, None
        self._last_ref, self._ref_t = T_ref, t_ref
        shift = se3_exp(-self._twist * scan.duration / 2)  # T_ref_stamp
        if scan.duration > 0:
            out = scan.select(np.arange(len(scan)))
            Ti = inv(shift)
            out.points = (scan.points.astype(np.float64) @ Ti[:3, :3].T + Ti[:3, 3]).astype(
                np.float32
            )
            scan = out
        return T_ref @ shift, scan

    def _predict(self, scan: Scan, diag: FrameDiagnostics):
        """Prior state and covariance at the stamp, and the sweep's knots (times, T_ref)."""
        dt = scan.stamp - self.state.t
        long_gap = self._long_gap(dt)
        self._intervals = [*self._intervals[-9:], dt]
        if long_gap:
            msg = f"{dt:.2f} s since the previous scan"
            log.warning("odometry: scan %d: %s", diag.index, msg)
            diag.notes.append(msg)
        if self._imu_mode:
            diag.mode = "lio"
            x, P = self.state.copy(), self.P.copy()
            diag.imu_gap = propagate(x, P, self._imu, scan.stamp, self.noise, self.max_imu_gap)
            if diag.imu_gap:
                msg = "IMU missing over part of the interval: bridged at constant velocity"
                log.warning("odometry: scan %d: %s", diag.index, msg)
                diag.notes.append(msg)
            sweep_knots = self._sweep_knots(x, scan)
            self._drop_imu_before(scan.stamp)
            return x, P, sweep_knots
        return self._predict_constant_velocity(scan, dt, long_gap)

    def _long_gap(self, dt: float) -> bool:
        """A pause: longer than ``max_frame_gap`` and than 2.5x the recent scan interval (a
        2 Hz or 0.5 Hz recording is not a pause at every scan)."""
        typical = float(np.median(self._intervals)) if self._intervals else 0.0
        return dt > max(self.max_frame_gap, 2.5 * typical)

    def _predict_constant_velocity(self, scan: Scan, dt: float, long_gap: bool):
        """Constant-velocity prior at the sweep's mid-time (see :meth:`_to_stamp`)."""
        x = self.state.copy()
        dt_ref = scan.stamp + scan.duration / 2 - self._ref_t
        T_wi = self._last_ref @ se3_exp(self._twist * dt_ref) @ inv(self.T_il)
        x.R, x.p, x.t = T_wi[:3, :3], T_wi[:3, 3], scan.stamp
        st, sr = self.cv_sigma
        scale = max(dt, 0.05) * (3.0 if long_gap else 1.0)
        P = np.diag(np.r_[[(sr * scale) ** 2] * 3, [(st * scale) ** 2] * 3])
        return x, P, mid_knots(self._twist, scan)

    def _deskew(self, scan: Scan, knots) -> Scan:
        if scan.time_offsets is None or scan.duration <= 0 or len(scan) == 0:
            return scan
        times, T_ref = knots
        pts = deskew(scan.points, scan.time_offsets, times, T_ref)
        out = scan.select(np.arange(len(scan)))
        out.points = pts
        return out

    def _preprocess(self, scan: Scan) -> small_gicp.PointCloud:
        cloud, _ = small_gicp.preprocess_points(
            scan.points.astype(np.float64),
            downsampling_resolution=self.downsample,
            num_neighbors=10,
            num_threads=self.threads,
        )
        return cloud

    def _update(
        self, cloud, scan: Scan, raw: Scan, prior: NavState, P: np.ndarray, diag: FrameDiagnostics
    ):
        """Registration, failure check (and recovery), iterated ESKF update: the update's
        linearisation (None when lost) and the cloud and scan kept (a LiDAR-only recovery may
        deskew the sweep again)."""
        T_pred = prior.T_world_imu @ self.T_il
        pos_sigma = float(np.sqrt(np.linalg.eigvalsh(P[3:6, 3:6])[-1]))
        coarse = pos_sigma > 0.3 * self.map.voxel or len(self._poses) < 2
        reg = self.map.register(cloud, T_pred, coarse=coarse)
        if not self._imu_mode and self._long_gap(prior.t - self._stamps[-1]):
            # after a long pause without IMU the motion model is a guess: also try "stood still"
            alt = self.map.register(cloud, self._last_ref, coarse=True)
            if alt.num_inliers > reg.num_inliers:
                reg = alt
                prior = prior.copy()
                T_wi = self._last_ref @ inv(self.T_il)
                prior.R, prior.p = T_wi[:3, :3], T_wi[:3, 3]
        T_reg, inliers = np.asarray(reg.T_target_source), int(reg.num_inliers)
        if self._thinned(raw) and inliers >= self.min_inliers:  # the sweep's own motion first
            T_reg, cloud, scan, inliers = self._sweep_motion(raw, T_reg, cloud, scan, inliers)
        diag.fitness_before = diag.fitness = inliers / max(cloud.size(), 1)
        reason = self.detector.reason(diag.fitness, inliers)
        if reason is not None:
            found = self._recover(cloud, raw, prior, T_pred, reason, diag)
            if found is not None and found.fitness > diag.fitness:
                T_reg, inliers, diag.fitness = found.T, found.inliers, found.fitness
                if found.cloud is not None:
                    cloud, scan = found.cloud, found.scan
                prior, P = self._recentred(prior, P, T_reg)
                if diag.recovered and not self._imu_mode:
                    self._sweep_twist = found.twist
                if diag.recovered and self._thinned(raw):
                    T_reg, cloud, scan, inliers = self._sweep_motion(
                        raw, T_reg, cloud, scan, inliers
                    )
                    diag.fitness = inliers / max(cloud.size(), 1)
        diag.jump_deg = float(np.degrees(np.linalg.norm(so3_log(T_pred[:3, :3].T @ T_reg[:3, :3]))))
        diag.inliers = inliers
        if inliers < self.min_inliers:
            diag.lost = True
            msg = f"only {inliers} registration inliers: keeping the prediction"
            log.warning("odometry: scan %d: %s", diag.index, msg)
            diag.notes.append(msg)
            self.state, self.P = prior, P
            return None, cloud, scan
        if not diag.failed or diag.recovered:
            self.detector.accept(diag.fitness)
        start = prior.copy()
        T_wi = T_reg @ inv(self.T_il)
        start.R, start.p = T_wi[:3, :3], T_wi[:3, 3]
        x, P_post, lin, it = iterated_update(
            prior,
            P,
            lambda T: self.map.linearize(cloud, T),
            self.T_il,
            start=start,
            info_scale=self.info_scale,
            max_iterations=self.max_iterations,
        )
        diag.iterations = it
        diag.inliers = lin.inliers
        self.state, self.P = x, P_post
        return lin, cloud, scan

    def _recover(
        self, cloud, raw: Scan, prior: NavState, T_pred: np.ndarray, reason: str, diag
    ) -> Attempt | None:
        """Failure: search other initial guesses (odometry.recovery); the attempt that passes
        the acceptance test, or the best one when none does (``diag`` says which).

        LiDAR-only with per-point times, the sweep was deskewed with the failed prediction's
        twist: the search runs on the raw sweep (no motion assumed), and the pose found is
        refined over a few sweep twists (the implied one, zero, +-yaw rates), keeping the
        deskew that fits best -- and its twist as the new velocity estimate."""
        diag.failed = True
        if self.recovery is None:
            diag.notes.append(f"registration failed ({reason}); recovery off")
            log.warning("odometry: scan %d: registration failed (%s)", diag.index, reason)
            return None
        T_prev = self._poses[-1] if self._imu_mode else self._last_ref
        R_gyro = T_pred[:3, :3] if self._imu_mode else None
        up = -self.state.g / np.linalg.norm(self.state.g) if self._imu_mode else None
        reskew = not self._imu_mode and raw.time_offsets is not None and raw.duration > 0
        search_cloud = self._preprocess(raw) if reskew else cloud
        guesses = self.recovery.guesses(T_pred, T_prev, up, R_gyro)
        pts = np.asarray(search_cloud.points())[:, :3] if self.recovery_global else None
        found, tried = self.recovery.search(
            self.map, search_cloud, T_pred, guesses, self.detector, scan_points=pts
        )
        if found is not None and not self._imu_mode:
            dt = max(prior.t + raw.duration / 2 - self._ref_t, 1e-3)
            found.twist = se3_log(inv(self._last_ref) @ found.T) / dt
            if reskew:
                found = self._best_deskew(raw, found, T_pred, dt)
        diag.recovery_tries = abs(tried)
        diag.recovered = (
            found is not None and self.detector.reason(found.fitness, found.inliers) is None
        )
        if diag.recovered:
            diag.recovery_method = found.method
            msg = (
                f"registration failed ({reason}); recovered by {found.method} "
                f"(fitness {found.fitness:.2f}, {diag.recovery_tries} guesses)"
            )
            log.info("odometry: scan %d: %s", diag.index, msg)
        else:
            msg = f"registration failed ({reason}); no guess passed ({diag.recovery_tries} tried)"
            log.warning("odometry: scan %d: %s", diag.index, msg)
        diag.notes.append(msg)
        return found

    def _thinned(self, raw: Scan) -> bool:
        """LiDAR-only with per-point times, scans further apart than 1.5 sweeps (a thinned
        recording): the motion between scans says little about the motion within one."""
        return (
            not self._imu_mode
            and raw.time_offsets is not None
            and raw.duration > 0
            and bool(self._intervals)
            and self._intervals[-1] > 1.5 * raw.duration
        )

    def _sweep_motion(self, raw: Scan, T_mid: np.ndarray, cloud, scan: Scan, inliers: int):
        """A thinned LiDAR-only sweep's own rotation rate: its first and second halves
        registered apart (each deskewed to its own mid-time), the rotation between them; the
        sweep is then deskewed with it (and the velocity between scans) and registered
        again. The twist also places the pose at the stamp and predicts the next scan.
        Returns (T_mid, cloud, scan, inliers)."""
        twist = self._twist if self._sweep_twist is None else self._sweep_twist
        for _ in range(SWEEP_ITERATIONS):
            found = self._sweep_step(raw, T_mid, twist)
            if found is None or found[3] < inliers * 0.98:  # fits worse: keep what we have
                break
            T_mid, cloud, scan, inliers, twist = found
            self._sweep_twist = twist
        return T_mid, cloud, scan, inliers

    def _sweep_step(self, raw: Scan, T_mid: np.ndarray, twist: np.ndarray):
        """One pass of :meth:`_sweep_motion` from ``twist``: (T_mid, cloud, scan, inliers,
        twist) of the sweep deskewed with its halves' rotation rate, None when a half is too
        small."""
        d = raw.duration
        poses = []
        for part, ref in ((raw.time_offsets < d / 2, 0.25), (raw.time_offsets >= d / 2, 0.75)):
            if part.sum() < 4 * self.min_inliers:
                return None
            half = raw.select(np.flatnonzero(part))
            pts = self._deskew(half, cv_knots(twist, raw, ref))
            T0 = T_mid @ se3_exp(twist * (ref - 0.5) * d)
            poses.append(self.map.register(self._preprocess(pts), T0).T_target_source)
        # the rotation rate from the halves; their translation difference is too short a
        # baseline (noisy, and degenerate along a street): the velocity is the world-frame
        # one between the scans (a rig turning on the spot keeps its course), in this frame
        sweep = np.empty(6)
        sweep[3:] = so3_log(poses[0][:3, :3].T @ poses[1][:3, :3]) / (d / 2)
        dt = raw.stamp + d / 2 - self._ref_t
        v_world = (T_mid[:3, 3] - self._last_ref[:3, 3]) / max(dt, 1e-3)
        sweep[:3] = T_mid[:3, :3].T @ v_world
        scan2 = self._deskew(raw, mid_knots(sweep, raw))
        cloud2 = self._preprocess(scan2)
        r = self.map.register(cloud2, T_mid)
        return np.asarray(r.T_target_source), cloud2, scan2, int(r.num_inliers), sweep

    def _best_deskew(self, raw: Scan, found: Attempt, T_pred: np.ndarray, dt: float) -> Attempt:
        """LiDAR-only recovery: the sweep deskewed with each candidate twist and registered from
        the pose found; the best fit (its cloud, scan and twist)."""
        best = found
        for twist in self.recovery.sweep_twists(found.twist):
            scan = self._deskew(raw, mid_knots(twist, raw))
            cloud = self._preprocess(scan)
            a = self.recovery.refine(self.map, cloud, T_pred, found.method, found.T)
            if best.cloud is None or a.fitness > best.fitness:
                a.cloud, a.scan, a.twist = cloud, scan, twist
                best = a
        return best

    def _recentred(self, prior: NavState, P: np.ndarray, T_world_lidar: np.ndarray):
        """The prior moved onto a recovered pose, with a wide pose covariance (the prediction
        was wrong) and, with an IMU, the velocity reset to the displacement since the last
        scan."""
        x = prior.copy()
        T_wi = T_world_lidar @ inv(self.T_il)
        x.R, x.p = T_wi[:3, :3], T_wi[:3, 3]
        P = P.copy()
        st, sr = self.cv_sigma
        P[:3, :3] = np.maximum(P[:3, :3], np.eye(3) * sr**2)
        P[3:6, 3:6] = np.maximum(P[3:6, 3:6], np.eye(3) * st**2)
        if self._imu_mode and len(self._poses):
            dt = max(x.t - self.state.t, 1e-3)
            x.v = (x.p - self.state.p) / dt
            P[6:9, 6:9] = np.maximum(P[6:9, 6:9], np.eye(3) * st**2)
        return x, P

    def _check_degeneracy(self, lin: Linearization | None, diag: FrameDiagnostics) -> None:
        if lin is None:
            return
        R_wl = self._T_world_lidar()[:3, :3]
        diag.degenerate, diag.trans_ratio, diag.rot_ratio, diag.weak_direction = degeneracy(
            lin.H, R_wl, self.degeneracy_ratio
        )
        if diag.degenerate:
            msg = (
                f"degenerate registration (eigenvalue ratio translation "
                f"{diag.trans_ratio:.2g}, rotation {diag.rot_ratio:.2g}); weak axis "
                f"{np.round(diag.weak_direction, 2).tolist()} follows the prediction"
            )
            diag.notes.append(msg)
            # One warning per degenerate stretch (every frame is flagged in the diagnostics).
            if self._degenerate_since is None:
                self._degenerate_since = diag.index
                log.warning("odometry: scan %d: %s", diag.index, msg)
            else:
                log.debug("odometry: scan %d: %s", diag.index, msg)
        elif self._degenerate_since is not None:
            log.info(
                "odometry: scans %d-%d were degenerate; well constrained again at scan %d",
                self._degenerate_since,
                diag.index - 1,
                diag.index,
            )
            self._degenerate_since = None

    def _finish(self, scan: Scan, T: np.ndarray, diag: FrameDiagnostics, t0: float) -> FrameResult:
        self._stamps.append(scan.stamp)
        self._poses.append(T)
        diag.time_s = time.perf_counter() - t0
        self.diagnostics.append(diag)
        return FrameResult(scan.stamp, T, scan, diag)

    # ----------------------------------------------------------------- helpers
    def _new_map(self, voxel: float, max_correspondence: float) -> LocalMap:
        return LocalMap(
            voxel,
            self._coarse_factor,
            self._horizon,
            max_correspondence,
            self.threads,
            cost=self.cost,
        )

    def _T_world_lidar(self) -> np.ndarray:
        return make_pose(self.state.R, self.state.p) @ self.T_il

    def _sweep_knots(self, x: NavState, scan: Scan) -> tuple[np.ndarray, np.ndarray]:
        """The sweep's knots (offsets from the stamp, T_ref_lidar(t)): a copy of state ``x``
        (at the scan's stamp) propagated through the buffered IMU to the sweep's end."""
        sweep = x.copy()
        knots = [(sweep.t, sweep.T_world_imu)]
        propagate(
            sweep,
            None,
            self._imu,
            scan.stamp + scan.duration,
            self.noise,
            self.max_imu_gap,
            knots,
        )
        return self._knots_to_ref(knots, scan.stamp)

    def _knots_to_ref(self, knots, stamp: float):
        """IMU knots (t, T_world_imu) as (offsets from stamp, T_ref_lidar(t))."""
        times = np.array([k[0] for k in knots]) - stamp
        T_ref = inv(knots[0][1] @ self.T_il) @ np.array([k[1] for k in knots]) @ self.T_il
        return times, T_ref

    def _drop_imu_before(self, t: float) -> None:
        """Keep the last sample at or before ``t`` (the next interval starts from it)."""
        st = self._imu.stamps
        i = max(int(np.searchsorted(st, t, side="right")) - 1, 0)
        self._imu = ImuBatch(st[i:], self._imu.gyro[i:], self._imu.accel[i:], self._imu.frame_id)
