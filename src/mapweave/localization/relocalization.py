"""Periodic relocalization as a back-end that corrects odometry drift (paper 003 §4.3, Table 7).

The odometry gives poses in its own drifting frame; the back-end keeps a planar correction
``T_map_odom`` (x, y, yaw) so that ``corrected_k = T_map_odom * odom_k``. Every ``period``
seconds it relocalizes, with one of two searches (``search``, ``localization.relocalize_search``):

- ``"local"`` (default): a tracking MCL (:class:`~mapweave.localization.mcl.MonteCarloLocalizer`)
  is started around the currently corrected pose with spread ``init_std`` (``tracking_particles``
  particles), fed the next ``scans_per_fix`` scans with the odometry increments between them,
  and, when its particles converge (spread under ``accept_xy`` / ``accept_yaw_deg``), the
  correction is replaced by ``estimate * odom^-1`` at the last scan of the fix. It cannot
  recover a pose error much larger than ``init_std``.
- ``"global"`` (paper 003 Table 7: "periodically start (that is, every one minute) to perform a
  global search"): a fresh MCL from ``make_global`` (default ``make_localizer``; from the
  configuration ``localization.particles``) spread over the whole free space, fed scans with
  odometry increments until it declares convergence or ``global_scans`` scans have passed;
  converged fixes replace the correction, others are rejected. It ignores the current
  correction, so it recovers any error but may lock onto a look-alike place.

Between fixes the correction is held (causal: a pose is corrected only with what was known at
its time; the scans of a fix keep the previous correction). The first correction comes from
``initial_pose`` or, without one, from global localization on the first scans. Which search is
the default and why: docs/localization.md, "Relocalization (paper 003 Table 7)".

The correction is planar (rotation about z plus an xy shift); z, roll and pitch stay the
odometry's.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from mapweave.errors import InputError, ProcessingError
from mapweave.localization.mcl import MonteCarloLocalizer, compose, relative
from mapweave.localization.range_image import RangeImage
from mapweave.types import Trajectory

log = logging.getLogger(__name__)


def planar(T: np.ndarray) -> np.ndarray:
    """(x, y, yaw) of 4x4 poses (..., 4, 4)."""
    T = np.asarray(T)
    return np.stack([T[..., 0, 3], T[..., 1, 3], np.arctan2(T[..., 1, 0], T[..., 0, 0])], -1)


def planar_matrix(p: np.ndarray, z: float = 0.0) -> np.ndarray:
    """The 4x4 transform of a planar pose (x, y, yaw) at height z."""
    c, s = np.cos(p[2]), np.sin(p[2])
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (p[0], p[1], z)
    return T


def inverse(p: np.ndarray) -> np.ndarray:
    return relative(np.asarray(p, float), np.zeros(3))


@dataclass
class Fix:
    index: int  # scan index whose pose the fix corrected
    stamp: float
    estimate: np.ndarray  # (x, y, yaw) from MCL
    correction: np.ndarray  # T_map_odom (x, y, yaw) after the fix
    accepted: bool
    spread_xy: float
    spread_yaw: float


@dataclass
class RelocalizationResult:
    trajectory: Trajectory  # corrected poses T_map_lidar
    fixes: list[Fix] = field(default_factory=list)


class PeriodicRelocalizer:
    """Back-end relocalization every ``period`` seconds; see the module docstring."""

    def __init__(
        self,
        make_localizer: Callable[[], MonteCarloLocalizer],
        *,
        period: float = 10.0,
        scans_per_fix: int = 3,
        init_std: tuple[float, float, float] = (0.5, 0.5, np.radians(5.0)),
        tracking_particles: int = 1000,
        accept_xy: float = 0.3,
        accept_yaw_deg: float = 2.0,
        global_scans: int = 30,
        search: Literal["local", "global"] = "local",
        make_global: Callable[[], MonteCarloLocalizer] | None = None,
    ):
        if period <= 0 or scans_per_fix < 1:
            raise InputError(
                f"period must be > 0 and scans_per_fix >= 1 (got {period}, {scans_per_fix})",
                field="relocalization",
            )
        if search not in ("local", "global"):
            raise InputError(
                f"search must be 'local' or 'global' (got {search!r})", field="relocalize_search"
            )
        self.search = search
        self.make_localizer = make_localizer
        self.make_global = make_global or make_localizer
        self.period, self.scans_per_fix = float(period), int(scans_per_fix)
        self.init_std = tuple(float(v) for v in init_std)
        self.tracking_particles = int(tracking_particles)
        self.accept_xy, self.accept_yaw = float(accept_xy), np.radians(accept_yaw_deg)
        self.global_scans = int(global_scans)

    @classmethod
    def from_config(cls, grid, cfg) -> PeriodicRelocalizer:
        """From a ``LocalizationConfig`` (or a whole ``MapweaveConfig``): fixes every
        ``relocalize_period`` s with the ``relocalize_search`` search (local: ``scans_per_fix``
        scans, ``tracking_particles`` particles; global: up to ``relocalize_global_scans``
        scans); global searches and the start without an initial pose use ``particles``."""
        c = getattr(cfg, "localization", cfg)
        seeds = iter(range(c.seed, c.seed + 1_000_000))

        def make() -> MonteCarloLocalizer:
            return MonteCarloLocalizer.from_config(grid, c, seed=next(seeds))

        return cls(
            make,
            period=c.relocalize_period,
            scans_per_fix=c.scans_per_fix,
            tracking_particles=c.tracking_particles,
            global_scans=c.relocalize_global_scans,
            search=c.relocalize_search,
        )

    def run(
        self,
        odometry: Trajectory,
        images: Sequence[RangeImage] | Callable[[int], RangeImage],
        initial_pose: np.ndarray | None = None,
    ) -> RelocalizationResult:
        """Corrected trajectory for odometry poses and the range image of each scan."""
        n = len(odometry)
        get = images if callable(images) else images.__getitem__
        if not callable(images) and len(images) != n:
            raise InputError(f"{len(images)} scans for {n} odometry poses", field="scans")
        odom = planar(odometry.poses)
        fixes: list[Fix] = []
        if initial_pose is None:
            k0, est = self._global(odom, get)
            corr = compose(est, inverse(odom[k0]))
        else:
            corr = compose(np.asarray(initial_pose, float), inverse(odom[0]))
        out = np.empty_like(odometry.poses)
        next_fix = odometry.stamps[0] + self.period
        k = 0
        while k < n:
            need = self.scans_per_fix if self.search == "local" else 1
            if odometry.stamps[k] >= next_fix and k + need <= n:
                if self.search == "local":
                    fix = self._fix(odom, get, k, corr, odometry.stamps)
                else:
                    fix = self._global_fix(odom, get, k, corr, odometry.stamps)
                fixes.append(fix)
                for j in range(k, fix.index + 1):
                    out[j] = planar_matrix(corr) @ odometry.poses[j]
                if fix.accepted:
                    corr = fix.correction
                k = fix.index + 1
                next_fix = odometry.stamps[k - 1] + self.period
                continue
            out[k] = planar_matrix(corr) @ odometry.poses[k]
            k += 1
        traj = Trajectory(odometry.stamps.copy(), out, "map", odometry.child_frame_id)
        return RelocalizationResult(traj, fixes)

    def _fix(self, odom: np.ndarray, get, k: int, corr: np.ndarray, stamps) -> Fix:
        mcl = self.make_localizer()
        mcl.init_pose(compose(corr, odom[k]), self.init_std, n=self.tracking_particles)
        est = mcl.update(get(k))
        last = k + self.scans_per_fix - 1
        for j in range(k + 1, last + 1):
            est = mcl.step(relative(odom[j - 1], odom[j]), get(j))
        ok = est.spread_xy < self.accept_xy and est.spread_yaw < self.accept_yaw
        return _fix_from(est, ok, last, odom, corr, stamps, f"relocalization at scan {last}")

    def _global_fix(self, odom: np.ndarray, get, k: int, corr: np.ndarray, stamps) -> Fix:
        """Global search from scan ``k`` on (paper 003 Table 7): converged within
        ``global_scans`` scans (or the end of the run) -> accepted."""
        mcl = self.make_global()
        mcl.init_global()
        last = min(k + self.global_scans, len(odom)) - 1
        for j in range(k, last + 1):
            est = mcl.step(relative(odom[j - 1], odom[j]) if j > k else None, get(j))
            if est.converged:
                last = j
                break
        ok = bool(est.converged)
        where = f"global relocalization at scans {k}..{last}"
        return _fix_from(est, ok, last, odom, corr, stamps, where)

    def _global(self, odom: np.ndarray, get) -> tuple[int, np.ndarray]:
        mcl = self.make_global()
        mcl.init_global()
        for k in range(min(self.global_scans, len(odom))):
            est = mcl.step(relative(odom[k - 1], odom[k]) if k else None, get(k))
            if est.converged:
                return k, est.pose
        raise ProcessingError(
            f"global localization did not converge in {self.global_scans} "
            "scans; give an initial pose"
        )


def _fix_from(est, ok: bool, last: int, odom: np.ndarray, corr: np.ndarray, stamps, where) -> Fix:
    """The fix that a local or global search ending at scan ``last`` gives: the new map <- odom
    correction when ``ok``, else the previous one kept; logged as ``where``."""
    new = compose(est.pose, inverse(odom[last]))
    log.debug(
        "%s: spread %.2f m %.2f deg, %s",
        where,
        est.spread_xy,
        np.degrees(est.spread_yaw),
        "accepted" if ok else "rejected",
    )
    return Fix(
        last,
        float(stamps[last]),
        est.pose,
        new if ok else corr,
        ok,
        est.spread_xy,
        est.spread_yaw,
    )
