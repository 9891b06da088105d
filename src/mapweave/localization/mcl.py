"""Monte-Carlo localization over (x, y, yaw) against a prior semantic map (paper 003 §3.4).

Each particle is a level pose at the sensor height. Per scan:

1. predict: move every particle by the odometry increment (robot frame) plus Gaussian noise
   growing with the motion (and a small floor so a standing robot keeps diversity);
2. observe: compare the observed semantic range image with the image each particle expects
   (rendered by :mod:`mapweave.localization.render`) at sampled pixels — ``columns`` evenly
   spaced columns with a random offset per scan, every ``row_step``-th row. Eq. (2) is the mean
   absolute pixel difference ``d = sum |SRM_r - SRM_p| / (W H)``; here over the sampled pixels
   that hold an observed return. While there are more than ``coarse_above`` particles (the
   global phase) a coarser sample is compared: ``coarse_columns`` columns, every
   ``coarse_row_step``-th row, rendered from the map with ``coarse_cell`` x ``coarse_cell``
   cells merged (:meth:`MapGrid.coarsened`; half the cells to walk at 2, surfaces off by up to
   one coarse cell, well inside ``range_clip``). The cost of a particle is one map walk per
   column (all rows of a column share it), so the default coarse sample is few columns with
   every row (6 x 16 pixels): with tempering (below) a scan of the global phase can only
   narrow the cloud to ``min_ess`` effective particles anyway, so more columns buy little;

   - ``mode="semantic"``: ``d = d_label + range_weight * d_range`` where ``d_label`` is eq. (2)
     on label images (per pixel 1 for differing labels, or with ``label_scale`` > 0 the
     paper's literal index difference ``|l_r - l_p| / label_scale`` capped at 1) and
     ``d_range`` the same on range images with differences clipped at ``range_clip`` and
     divided by it. ``range_weight = 0`` leaves labels alone, still averaged over the
     observed pixels only (eq. (2) as printed is ``mode="labels"``).
   - ``mode="range"``: ``d = d_range`` (the paper's range-based baseline).
   - ``mode="labels"``: eq. (2) as the paper prints it, on label images alone: ``d = sum
     |SRM_r - SRM_p| / (W H)`` over *every* compared pixel (W x H of the sample; the paper's
     whole 16 x 1800 image with ``sample_columns = cols``, ``row_step = 1``), not only the
     observed ones: a pixel counts 0 when both images are empty or the labels agree, 1 when
     only one image has a return, and the label difference (as in semantic mode) otherwise;
     observed pixels of ignored (noise) labels count 0 but stay in W H, as the paper drops
     its noise class from the scan. No range term (:func:`label_distances`).

   Ignored labels (``ignore_labels``) default to the noise / unlabelled classes of the label
   set in use (:func:`noise_labels`), see :func:`ignored_labels`.

   The likelihood is ``exp(-d / sigma)`` (``labels_sigma`` in labels mode, whose d is
   smaller and flatter: no range term, and the empty pixels in the mean); weights multiply
   across scans. When one scan would leave fewer than ``min_ess`` effective particles (early
   in global localization, where the uniform particles are far apart) the likelihood is
   tempered, ``exp(-beta d / sigma)`` with
   the largest beta keeping that ESS (at most 5 % of the particles; adaptive annealing: the
   filter is then deliberately less certain than Bayes would make it, and a scan with
   beta < 0.5 does not count towards convergence);
3. resample (low variance) when the effective sample size falls under ``ess_threshold * N``;
   the new particle count follows KLD sampling (Fox 2003) over (0.5 m, 0.5 m, 10 deg) bins,
   between ``min_particles`` and ``n_particles``; resampled particles are roughened (Gordon
   et al. 1993) so that copies of one particle spread out again;
4. estimate: weighted mean position, circular mean yaw, covariance; converged when the
   position spread (sqrt of the summed variances) and the yaw spread (circular std) stay under
   ``converge_xy`` / ``converge_yaw_deg`` for ``converge_updates`` scans in a row.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError
from mapweave.labels import LabelSet, load_labelset
from mapweave.localization.range_image import RangeImage
from mapweave.localization.render import MapGrid, render, score
from mapweave.perception.range_projection import ProjectionSpec

log = logging.getLogger(__name__)

MODES = ("semantic", "range", "labels")
#: the label set assumed when neither the configuration nor the input names one (the
#: simulator's garage and the default demo)
DEFAULT_LABELSET = "garage8"


def noise_labels(labelset: LabelSet) -> tuple[int, ...]:
    """The ids of a label set's noise / unlabelled classes, as localization sees its labels:
    the set's ``ignore`` ids (garage8: 7 noise; cityscapes19: 255 unlabeled), or, for a set
    with a ``learning_map`` (semantickitti, whose scans carry raw ids), every raw id the map
    sends to an ignored training id (raw 0 unlabeled, 1 outlier, 52 other-structure, 99
    other-object)."""
    if labelset.learning_map:
        ids = {raw for raw, t in labelset.learning_map.items() if t in labelset.ignore}
    else:
        ids = set(labelset.ignore)
    return tuple(sorted(int(i) for i in ids))


def ignored_labels(cfg, labelset: str | None = None) -> tuple[int, ...]:
    """The observed labels a ``LocalizationConfig`` leaves uncompared: its explicit
    ``ignore_labels`` when given, else :func:`noise_labels` of its ``labelset``, else of
    ``labelset`` (the input's own, e.g. a reader's ``point_labelset``), else of garage8."""
    c = getattr(cfg, "localization", cfg)
    if c.ignore_labels is not None:
        return tuple(int(i) for i in c.ignore_labels)
    return noise_labels(load_labelset(c.labelset or labelset or DEFAULT_LABELSET))


def label_distances(
    exp_r: np.ndarray,
    exp_l: np.ndarray,
    obs_r: np.ndarray,
    obs_l: np.ndarray,
    ignore: np.ndarray,
    label_scale: float = 0.0,
) -> np.ndarray:
    """Eq. (2) on label images over every pixel: expected (P, A, R) ranges / labels (0 / -1 =
    no return) against observed (A, R) ones; per pose the mean over all A x R pixels of 0
    (both empty, same label, or an ignored observed label), 1 (a return in one image only),
    or the label difference (1, or min(|l_r - l_p| / label_scale, 1) when label_scale > 0)."""
    seen = np.asarray(obs_r) > 0
    lab = np.asarray(obs_l).astype(np.int64)
    ign = np.zeros(seen.shape, dtype=bool)
    known = seen & (lab >= 0) & (lab < len(ignore))
    ign[known] = ignore[lab[known]]
    hit = np.asarray(exp_r) > 0
    el = np.asarray(exp_l).astype(np.int64)
    if label_scale > 0:
        diff = np.minimum(np.abs(lab[None] - el) / label_scale, 1.0)
    else:
        diff = (lab[None] != el).astype(np.float64)
    both = seen[None] & hit
    per = np.where(both, diff, (seen[None] != hit).astype(np.float64))
    per[:, ign] = 0.0
    return per.reshape(len(per), -1).mean(axis=1)


@dataclass
class PoseEstimate:
    pose: np.ndarray  # (x, y, yaw)
    cov: np.ndarray  # (3, 3)
    spread_xy: float
    spread_yaw: float
    converged: bool
    n_particles: int
    ess: float


def wrap(a: np.ndarray | float) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """pose (..., 3) followed by the robot-frame increment delta (..., 3)."""
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    return np.stack(
        [
            pose[..., 0] + c * delta[..., 0] - s * delta[..., 1],
            pose[..., 1] + s * delta[..., 0] + c * delta[..., 1],
            wrap(pose[..., 2] + delta[..., 2]),
        ],
        axis=-1,
    )


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The robot-frame increment from pose a to pose b (inverse of :func:`compose`)."""
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap(b[..., 2] - a[..., 2])], axis=-1)


def low_variance_resample(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``n`` particles drawn by systematic (low-variance) resampling."""
    c = np.cumsum(weights)
    c[-1] = 1.0
    u = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(c, u, side="left"), len(weights) - 1)


def kld_count(bins: int, epsilon: float, z: float = 2.326) -> int:
    """Particles KLD sampling asks for when the samples occupy ``bins`` histogram bins."""
    if bins <= 1:
        return 1
    k = bins - 1
    a = 2.0 / (9.0 * k)
    return int(np.ceil(k / (2 * epsilon) * (1 - a + np.sqrt(a) * z) ** 3))


def kld_bins(particles: np.ndarray, xy: float = 0.5, yaw: float = np.radians(10)) -> int:
    """Occupied (``xy`` m, ``xy`` m, ``yaw`` rad) histogram bins of particles (P, 3): one
    integer key per bin, so counting is a 1D unique (a row-wise unique costs ~10x more)."""
    if len(particles) == 0:
        return 0
    b = np.floor(particles / [xy, xy, yaw]).astype(np.int64)
    b -= b.min(axis=0)
    span = b.max(axis=0) + 1
    return len(np.unique((b[:, 0] * span[1] + b[:, 1]) * span[2] + b[:, 2]))


class MonteCarloLocalizer:
    """Particle filter over (x, y, yaw); see the module docstring for the steps."""

    def __init__(
        self,
        grid: MapGrid,
        spec: ProjectionSpec,
        *,
        z_sensor: float,
        mode: str = "semantic",
        n_particles: int = 10000,
        min_particles: int = 1000,
        columns: int = 32,
        row_step: int = 2,
        coarse_columns: int = 6,
        coarse_row_step: int = 1,
        coarse_above: int = 2000,
        coarse_cell: int = 2,
        max_range: float = 30.0,
        range_clip: float = 1.0,
        range_weight: float = 1.0,
        label_scale: float = 0.0,
        ignore_labels: tuple[int, ...] = (),
        sigma: float = 0.05,
        labels_sigma: float = 0.01,
        motion_noise: tuple[float, float, float, float] = (0.05, 0.05, 0.02, 0.005),
        ess_threshold: float = 0.5,
        min_ess: float = 250.0,
        kld_epsilon: float = 0.05,
        roughen: float = 0.2,
        converge_xy: float = 0.2,
        converge_yaw_deg: float = 1.5,
        converge_updates: int = 2,
        seed: int = 0,
    ):
        if mode not in MODES:
            raise InputError(
                f"unknown mode {mode!r} (expected one of {', '.join(MODES)})", field="mode"
            )
        self.grid, self.spec, self.z = grid, spec, float(z_sensor)
        self.mode, self.n_max, self.n_min = mode, int(n_particles), int(min_particles)
        self.fine = (int(columns), np.arange(0, spec.rows, max(int(row_step), 1)))
        self.coarse = (int(coarse_columns), np.arange(0, spec.rows, max(int(coarse_row_step), 1)))
        self.coarse_above, self.coarse_cell = int(coarse_above), max(int(coarse_cell), 1)
        self.max_range, self.clip = float(max_range), float(range_clip)
        self.range_weight, self.label_scale = float(range_weight), float(label_scale)
        ign = np.zeros(max(ignore_labels, default=0) + 1, dtype=bool)
        ign[list(ignore_labels)] = True
        self.ignore = ign
        self.sigma = float(labels_sigma if mode == "labels" else sigma)
        self.alpha = tuple(float(a) for a in motion_noise)
        self.ess_threshold, self.kld_epsilon = float(ess_threshold), float(kld_epsilon)
        self.min_ess, self.roughen = float(min_ess), float(roughen)
        self.converge_xy, self.converge_yaw = float(converge_xy), np.radians(converge_yaw_deg)
        self.converge_updates = max(int(converge_updates), 1)
        self._compact = 0
        self.rng = np.random.default_rng(seed)
        self.particles = np.zeros((0, 3))
        self.logw = np.zeros(0)
        self._azimuths = spec.col_azimuths()
        self._elevations = spec.row_elevations()

    @classmethod
    def from_config(
        cls,
        grid: MapGrid,
        cfg,
        *,
        mode: str | None = None,
        n_particles: int | None = None,
        seed: int | None = None,
        labelset: str | None = None,
    ) -> MonteCarloLocalizer:
        """From a ``LocalizationConfig`` (or a whole ``MapweaveConfig``); ``labelset``: the
        input's label set, used for the ignored labels when the configuration names none
        (:func:`ignored_labels`)."""
        c = getattr(cfg, "localization", cfg)
        spec = ProjectionSpec(c.rows, c.cols, c.fov_up_deg, c.fov_down_deg)
        return cls(
            grid,
            spec,
            z_sensor=c.sensor_height,
            mode=mode or c.mode,
            n_particles=n_particles or c.particles,
            min_particles=c.min_particles,
            columns=c.sample_columns,
            row_step=c.row_step,
            coarse_columns=c.coarse_columns,
            coarse_row_step=c.coarse_row_step,
            coarse_above=c.coarse_above,
            coarse_cell=c.coarse_cell,
            max_range=c.max_range,
            range_clip=c.range_clip,
            range_weight=c.range_weight,
            label_scale=c.label_scale,
            ignore_labels=ignored_labels(c, labelset),
            sigma=c.sigma,
            labels_sigma=c.labels_sigma,
            motion_noise=tuple(c.motion_noise),
            ess_threshold=c.ess_threshold,
            min_ess=c.min_ess,
            kld_epsilon=c.kld_epsilon,
            roughen=c.roughen,
            converge_xy=c.converge_xy,
            converge_yaw_deg=c.converge_yaw_deg,
            converge_updates=c.converge_updates,
            seed=c.seed if seed is None else seed,
        )

    # ------------------------------------------------------------------ initialisation
    def init_global(self, free_xy: np.ndarray | None = None) -> None:
        """``n_particles`` spread uniformly over the free cells (default: the grid's free
        space at the sensor height), yaw uniform."""
        if free_xy is None:
            free_xy = self.grid.free_cells(self.z)
        if len(free_xy) == 0:
            raise InputError(
                "the prior map has no free space at the sensor height "
                f"({self.z} m above the map frame)",
                field="sensor_height",
            )
        pick = self.rng.integers(len(free_xy), size=self.n_max)
        xy = free_xy[pick] + self.rng.uniform(-0.5, 0.5, (self.n_max, 2)) * self.grid.cell
        yaw = self.rng.uniform(-np.pi, np.pi, self.n_max)
        self._set(np.column_stack([xy, yaw]))

    def init_pose(
        self, pose: np.ndarray, std: tuple[float, float, float], n: int | None = None
    ) -> None:
        """Particles around a known pose (tracking / relocalization)."""
        n = n or self.n_max
        p = np.asarray(pose, float) + self.rng.normal(0, 1, (n, 3)) * np.asarray(std)
        p[:, 2] = wrap(p[:, 2])
        self._set(p)

    def _set(self, particles: np.ndarray) -> None:
        self.particles = particles
        self.logw = np.zeros(len(particles))
        self._compact = 0

    # ------------------------------------------------------------------ filter steps
    def predict(self, delta: np.ndarray) -> None:
        """Apply the odometry increment (dx, dy, dyaw) in the robot frame, with noise."""
        d = np.asarray(delta, float)
        n = len(self.particles)
        a1, a2, a3, a4 = self.alpha
        dist = float(np.hypot(d[0], d[1]))
        s_t = a1 * dist + a3
        s_r = a2 * abs(d[2]) + 0.2 * a1 * dist + a4
        noisy = d + self.rng.normal(0, 1, (n, 3)) * [s_t, s_t, s_r]
        self.particles = compose(self.particles, noisy)

    def observation(
        self, image: RangeImage, coarse: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sampled pixels: (azimuths, elevations, observed ranges (A, R), labels (A, R))."""
        ncols, rows = self.coarse if coarse else self.fine
        step = self.spec.cols / ncols
        cols = (self.rng.uniform(0, step) + step * np.arange(ncols)).astype(int)
        obs_r = np.minimum(image.range[rows][:, cols].T, self.max_range)
        obs_l = image.labels[rows][:, cols].T
        return self._azimuths[cols], self._elevations[rows], obs_r, obs_l

    def distances(self, image: RangeImage, particles: np.ndarray | None = None) -> np.ndarray:
        """Eq. (2) distance of every particle (see the module docstring); while there are more
        than ``coarse_above`` particles only the coarse pixel sample is compared."""
        p = self.particles if particles is None else particles
        coarse = len(p) > self.coarse_above
        az, el, obs_r, obs_l = self.observation(image, coarse=coarse)
        grid = self.grid.coarsened(self.coarse_cell) if coarse else self.grid
        if self.mode == "labels":
            exp_r, exp_l = render(grid, p, self.z, az, el, self.max_range)
            return label_distances(exp_r, exp_l, obs_r, obs_l, self.ignore, self.label_scale)
        d_range, d_label = score(
            grid,
            p,
            self.z,
            az,
            el,
            self.max_range,
            obs_r,
            obs_l,
            clip=self.clip,
            label_scale=self.label_scale,
            ignore=self.ignore,
        )
        if self.mode == "range":
            return d_range
        return d_label + self.range_weight * d_range

    def update(self, image: RangeImage) -> PoseEstimate:
        """Weight the particles by the scan, resample when needed; the new estimate."""
        if image.range.shape != (self.spec.rows, self.spec.cols):
            raise InputError(
                f"range image is {image.range.shape}, expected {(self.spec.rows, self.spec.cols)}",
                field="image",
            )
        d = self.distances(image)
        beta = self._temper(d)
        self.logw = self.logw - beta * d / self.sigma
        self.logw -= self.logw.max()
        w = self._weights()
        ess = 1.0 / float(np.sum(w * w))
        est = self.estimate(ess)
        compact = (
            beta >= 0.5 and est.spread_xy < self.converge_xy and est.spread_yaw < self.converge_yaw
        )
        self._compact = self._compact + 1 if compact else 0
        est.converged = self._compact >= self.converge_updates
        if ess < self.ess_threshold * len(w):
            self._resample(w)
        return est

    def step(self, delta: np.ndarray | None, image: RangeImage) -> PoseEstimate:
        if delta is not None:
            self.predict(delta)
        return self.update(image)

    def _temper(self, d: np.ndarray) -> float:
        """Exponent beta in (0, 1] on the likelihood so the ESS stays >= ``min_ess``."""

        def ess(beta: float) -> float:
            lw = self.logw - beta * d / self.sigma
            w = np.exp(lw - lw.max())
            return float(w.sum() ** 2 / np.sum(w * w))

        target = min(self.min_ess, 0.05 * len(d))
        if ess(1.0) >= target:
            return 1.0
        lo, hi = 0.0, 1.0
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ess(mid) >= target else (lo, mid)
        return max(lo, 1e-4)

    def _weights(self) -> np.ndarray:
        w = np.exp(self.logw)
        return w / w.sum()

    def _resample(self, w: np.ndarray) -> None:
        idx = low_variance_resample(w, len(w), self.rng)
        p = self.particles[idx]
        n = int(np.clip(kld_count(kld_bins(p), self.kld_epsilon), self.n_min, self.n_max))
        if n != len(p):
            p = p[low_variance_resample(np.full(len(p), 1.0 / len(p)), n, self.rng)]
        compact = self._compact
        self._set(self._roughen(p))
        self._compact = compact

    def _roughen(self, p: np.ndarray) -> np.ndarray:
        """Gordon's roughening: jitter of ``roughen * extent * N^(-1/3)`` per dimension, so
        copies of one particle spread out again (large while the set is wide, tiny once it is
        compact)."""
        if self.roughen <= 0 or len(p) < 2:
            return p
        ext = np.ptp(p[:, :2], axis=0)
        yaw_ext = 2.0 * self.estimate_spread_yaw(p)
        sd = self.roughen * np.r_[ext, yaw_ext] * len(p) ** (-1.0 / 3.0)
        q = p + self.rng.normal(0, 1, p.shape) * sd
        q[:, 2] = wrap(q[:, 2])
        return q

    @staticmethod
    def estimate_spread_yaw(p: np.ndarray) -> float:
        r = float(np.hypot(np.sin(p[:, 2]).mean(), np.cos(p[:, 2]).mean()))
        return float(np.sqrt(max(-2.0 * np.log(max(r, 1e-12)), 0.0)))

    # ------------------------------------------------------------------ estimate
    def estimate(self, ess: float | None = None) -> PoseEstimate:
        w = self._weights()
        p = self.particles
        xy = w @ p[:, :2]
        s, c = w @ np.sin(p[:, 2]), w @ np.cos(p[:, 2])
        yaw = float(np.arctan2(s, c))
        res = np.column_stack([p[:, :2] - xy, wrap(p[:, 2] - yaw)])
        cov = (res * w[:, None]).T @ res
        spread_xy = float(np.sqrt(cov[0, 0] + cov[1, 1]))
        r = float(np.hypot(s, c))
        spread_yaw = float(np.sqrt(max(-2.0 * np.log(max(r, 1e-12)), 0.0)))
        ess = 1.0 / float(np.sum(w * w)) if ess is None else ess
        ok = self._compact >= self.converge_updates
        return PoseEstimate(
            np.array([xy[0], xy[1], yaw]), cov, spread_xy, spread_yaw, ok, len(p), ess
        )
