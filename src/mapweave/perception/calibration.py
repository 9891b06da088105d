"""Target-less camera-LiDAR extrinsic refinement: LiDAR edges against image edges.

The objective is the one of Levinson & Thrun, "Automatic Online Calibration of Cameras and
Lasers" (RSS 2013), written from the paper: LiDAR points at range discontinuities (a point
nearer than its neighbour on the same beam) and at intensity steps should project onto image
edges. Each image's gradient magnitude ``E`` (normalised, clipped at 1) is spread into an
inverse distance transform ``D(p) = max_q E(q) * gamma^d(p, q)`` (``d``: chessboard distance
in pixels), so the score rises smoothly as edges approach; the score of an extrinsic is the
weighted mean of ``D`` at the projected edge points of all frames (points off the image score
0). The paper's weights ``max(r_prev - r, r_next - r, 0) ** 0.5`` are used for depth edges.

Search (coarse to fine, over several frames at once):

1. a grid over the rotation (steps of ``grid_step_deg`` within ``max_rotation_deg``) on the
   widest transform (rotation moves the image points most; translation is held);
2. Powell's method (scipy.optimize) over rotation (deg), translation (cm) and, when the
   frames carry the LiDAR's motion and ``estimate_time`` is set, the camera's time offset
   (10 ms units), bounded, on each narrower transform in turn.

The time offset ``dt`` is the correction to the camera stamps: the image was taken at stamp
+ dt. A frame's points are given in the LiDAR frame at the camera stamp with the LiDAR's
twist there; ``dt`` moves them by the constant-velocity motion ``exp(twist dt)^-1``
(approximate for fast turns and offsets beyond a few tens of ms).

Approximations: the transform's chessboard distance (not Euclidean); points hidden from the
camera by the camera-LiDAR baseline are not removed (their share is small for baselines of
a few centimetres to decimetres at ranges of metres); lens distortion is not modelled (the
images must be rectified: the simulator's and KITTI's are).

The residual reported (:attr:`CalibrationResult.residual_px`) is the weighted median
distance in pixels from the projected depth-edge points to the nearest Canny edge of their
image, a figure a person can read; it does not fall to 0 (edges the camera sees and the
LiDAR does not, beam spacing).
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass, field

import numpy as np

from mapweave.errors import CalibrationError
from mapweave.geometry import inv, se3_exp, so3_exp

log = logging.getLogger(__name__)

_ROT_UNIT = np.pi / 180.0  # parameters: rotation in degrees
_T_UNIT = 0.01  # translation in centimetres
_DT_UNIT = 0.01  # time offset in 10 ms


@dataclass
class CalibFrame:
    """One image with the LiDAR points it is aligned against.

    ``points`` (N, 3) are in the LiDAR frame at the image's stamp (deskewed and moved there by
    the caller), ``intensity``/``ring`` parallel (or None); ``twist`` (6,) the LiDAR's
    velocity ``se3_log(T(t)^-1 T(t + 1 s))`` at the image stamp, None for a still snapshot."""

    image: np.ndarray
    points: np.ndarray
    intensity: np.ndarray | None = None
    ring: np.ndarray | None = None
    twist: np.ndarray | None = None
    stamp: float = 0.0


@dataclass
class CalibrationResult:
    """The refined extrinsic and how it was found."""

    T_cam_lidar: np.ndarray
    time_offset: float
    T_init: np.ndarray
    time_offset_init: float
    score_init: float
    score: float
    residual_px_init: float
    residual_px: float
    frames: int
    edge_points: int
    time_estimated: bool
    evaluations: int = 0
    stages: list[dict] = field(default_factory=list)


@dataclass
class _Edges:
    """A frame's edge points and weights, and its image's transforms per level."""

    points: np.ndarray  # (M, 3) float64
    weights: np.ndarray  # (M,)
    depth_edge: np.ndarray  # (M,) bool: range discontinuity (else intensity step)
    twist: np.ndarray | None
    fields: list[np.ndarray]
    edge_distance: np.ndarray  # px to the nearest Canny edge (for the residual)


# ------------------------------------------------------------------ LiDAR edges


def lidar_edges(
    points: np.ndarray,
    intensity: np.ndarray | None = None,
    *,
    neighbours: int = 8,
    min_jump_m: float = 0.3,
    smooth_share: float = 0.02,
    min_smooth: int = 3,
    background: bool = True,
    intensity_weight: float = 0.5,
    min_intensity_step: float = 0.4,
    max_points: int = 6000,
    candidates: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(indices, weights, is_depth_edge) of a scan's edge points.

    A point's neighbours are the ``neighbours`` nearest by direction from the sensor (a
    k-d tree on unit vectors: any scan pattern, spinning or not, no ring order needed), up to
    three times the scan's typical angular spacing. A depth edge is a point at least
    ``min_jump_m`` nearer than one neighbour and on a continuous surface with at least
    ``min_smooth`` others (range within ``smooth_share``; foliage, where every neighbour
    jumps, gives none), weight ``jump ** 0.5`` (Levinson & Thrun), jumps capped at 3 m. An
    intensity edge is a point of a continuous surface whose surface neighbours' intensities
    span ``min_intensity_step`` of the scan's range (2nd-98th percentile) or more, weight
    ``intensity_weight * span``. Of the ``candidates`` (a mask; default all: e.g. the points
    in view of the camera) the ``max_points`` strongest are kept."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, np.float64)
    r = np.linalg.norm(pts, axis=1)
    cand = np.ones(len(pts), bool) if candidates is None else np.asarray(candidates, bool)
    cand &= r > 0.3
    sel = np.flatnonzero(cand)
    if len(sel) < neighbours + 1 or len(pts) < neighbours + 1:
        return np.zeros(0, int), np.zeros(0), np.zeros(0, bool)
    ok = r > 0.3
    dirs = pts[ok] / r[ok, None]
    tree = cKDTree(dirs)
    ang, nb = tree.query(pts[sel] / r[sel, None], k=neighbours + 1)
    ang, nb = ang[:, 1:], np.flatnonzero(ok)[nb[:, 1:]]  # drop the point itself
    spacing = float(np.median(ang[:, 0]))
    near = ang <= 3 * spacing + 1e-12
    ri, rn = r[sel][:, None], r[nb]
    surface = near & (np.abs(rn - ri) < smooth_share * ri)
    continuous = surface.sum(axis=1) >= min_smooth
    jump = np.where(near, rn - ri, 0.0).max(axis=1)
    if background:  # also the far side of a jump: its points lie just outside the silhouette
        jump = np.maximum(jump, np.where(near, ri - rn, 0.0).max(axis=1))
    jump = jump.clip(0.0, 3.0)
    depth = continuous & (jump >= min_jump_m)
    w = np.where(depth, np.sqrt(jump), 0.0)
    if intensity is not None and intensity_weight > 0:
        inten = np.asarray(intensity, np.float64)
        lo, hi = np.percentile(inten, [2, 98])
        if hi > lo:
            sn = (inten[nb] - lo) / (hi - lo)
            span = np.where(surface, sn, -np.inf).max(axis=1) - np.where(surface, sn, np.inf).min(
                axis=1
            )
            edge = continuous & ~depth & (surface.sum(axis=1) >= neighbours - 1)
            edge &= span >= min_intensity_step
            w = np.where(edge, intensity_weight * np.minimum(span, 1.0), w)
    keep = np.flatnonzero(w > 0)
    if len(keep) > max_points:
        keep = keep[np.argsort(-w[keep], kind="stable")[:max_points]]
    return sel[keep], w[keep], depth[keep]


# ------------------------------------------------------------------ image edges


def image_edges(image: np.ndarray, saliency_px: float = 15.0) -> np.ndarray:
    """Gradient magnitude of the grey image (Sobel), divided by its mean over a window of
    ``2 saliency_px + 1`` pixels (plus the image's mean: a lone edge on a plain background
    counts more than one in texture), then by its 99th percentile, clipped to [0, 1], float32
    (H, W); ``saliency_px`` 0 leaves out the division by the local mean."""
    import cv2

    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    grey = cv2.GaussianBlur(grey.astype(np.float32), (3, 3), 0)
    mag = cv2.magnitude(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))
    if saliency_px > 0:  # edges relative to their surroundings: texture (foliage) weighs less
        k = 2 * int(saliency_px) + 1
        local = cv2.boxFilter(mag, -1, (k, k))
        mag = mag / (local + float(np.mean(mag)) + 1e-6)
    scale = float(np.percentile(mag, 99))
    if scale <= 0:
        return np.zeros_like(mag)
    return np.minimum(mag / scale, 1.0).astype(np.float32)


def inverse_distance_transform(edges: np.ndarray, radius_px: float) -> np.ndarray:
    """``D(p) = max_q E(q) gamma^d`` with ``gamma = exp(-1 / radius_px)`` and d the chessboard
    distance, computed out to ``3 radius_px`` (beyond, gamma^d < 5 %)."""
    import cv2

    gamma = np.float32(np.exp(-1.0 / max(radius_px, 1e-3)))
    kernel = np.ones((3, 3), np.uint8)
    out = edges.astype(np.float32).copy()
    for _ in range(int(np.ceil(3 * radius_px))):
        np.maximum(out, gamma * cv2.dilate(out, kernel), out=out)
    return out


def edge_distance(image: np.ndarray) -> np.ndarray:
    """Pixels to the nearest Canny edge (float32 (H, W))."""
    import cv2

    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    edges = cv2.Canny(np.ascontiguousarray(grey, dtype=np.uint8), 50, 150)
    if not edges.any():
        return np.full(grey.shape, np.inf, np.float32)
    return cv2.distanceTransform((edges == 0).astype(np.uint8), cv2.DIST_L2, 5)


# ------------------------------------------------------------------ projection


def _bilinear(field_: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    h, w = field_.shape
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    uu, vv = np.clip(u, 0, w - 1.001), np.clip(v, 0, h - 1.001)
    u0, v0 = uu.astype(np.int64), vv.astype(np.int64)
    a, b = uu - u0, vv - v0
    f = field_
    val = (1 - b) * ((1 - a) * f[v0, u0] + a * f[v0, u0 + 1]) + b * (
        (1 - a) * f[v0 + 1, u0] + a * f[v0 + 1, u0 + 1]
    )
    return np.where(inside, val, 0.0)


def _pixels(K: np.ndarray, T: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = pts @ T[:3, :3].T + T[:3, 3]
    z = q[:, 2]
    front = z > 0.3
    zs = np.where(front, z, 1.0)
    u = np.where(front, K[0, 0] * q[:, 0] / zs + K[0, 2], -1e6)
    v = np.where(front, K[1, 1] * q[:, 1] / zs + K[1, 2], -1e6)
    return u, v


def compose(T_init: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``[R(x[:3] deg) | x[3:6] cm] @ T_init``: the parameters as a correction applied in the
    camera frame."""
    D = np.eye(4)
    D[:3, :3] = so3_exp(np.asarray(x[:3], float) * _ROT_UNIT)
    D[:3, 3] = np.asarray(x[3:6], float) * _T_UNIT
    return D @ T_init


# ------------------------------------------------------------------ the search


class EdgeCalibrator:
    """Scores extrinsics against a set of frames; :meth:`refine` searches for the best.

    ``levels_deg``: the transforms' radii as angles (converted with the focal length), widest
    first; ``max_rotation_deg`` / ``max_translation_m`` / ``max_time_offset_s``: the search's
    bounds around the initial guess."""

    def __init__(
        self,
        K: np.ndarray,
        *,
        levels_deg: tuple[float, ...] = (1.0, 0.5, 0.2),
        max_rotation_deg: float = 4.0,
        max_translation_m: float = 0.15,
        max_time_offset_s: float = 0.05,
        grid_step_deg: float = 1.0,
        intensity_weight: float = 0.5,
        max_points_per_frame: int = 6000,
        grid_starts: int = 8,
        keep_starts: int = 3,
    ) -> None:
        self.K = np.asarray(K, np.float64)
        self.levels_px = [max(1.0, self.K[0, 0] * np.radians(a)) for a in levels_deg]
        self.max_rotation_deg = float(max_rotation_deg)
        self.max_translation_m = float(max_translation_m)
        self.max_time_offset_s = float(max_time_offset_s)
        self.grid_step_deg = float(grid_step_deg)
        self.intensity_weight = float(intensity_weight)
        self.max_points = int(max_points_per_frame)
        self.grid_starts, self.keep_starts = int(grid_starts), int(keep_starts)
        self._frames: list[_Edges] = []
        self._evals = 0

    def add_frames(self, frames: list[CalibFrame], T_init: np.ndarray) -> None:
        """Edge points and image transforms of each frame (frames without edges are skipped);
        only points that ``T_init`` puts in the image or near it (a margin of the search's
        rotation bound) are candidates. (Keeping only points inside the image by that margin,
        so the same points stay in view for every candidate, was tried: KITTI frame 000000
        came out at 1.41 deg instead of 0.71, a simulator case in a wrong basin.)"""
        for f in frames:
            h, w_img = f.image.shape[:2]
            u, v = _pixels(self.K, np.asarray(T_init, float), np.asarray(f.points, float))
            # in the image or within the margin a search-bound rotation moves points by
            m = self.K[0, 0] * np.tan(np.radians(self.max_rotation_deg))
            near = (u > -m) & (u < w_img - 1 + m) & (v > -m) & (v < h - 1 + m)
            idx, w, depth = lidar_edges(
                f.points,
                f.intensity,
                intensity_weight=self.intensity_weight,
                max_points=self.max_points,
                candidates=near,
            )
            if len(idx) == 0:
                continue
            e = image_edges(f.image)
            fields = [inverse_distance_transform(e, r) for r in self.levels_px]
            self._frames.append(
                _Edges(
                    np.asarray(f.points, np.float64)[idx],
                    w,
                    depth,
                    None if f.twist is None else np.asarray(f.twist, np.float64),
                    fields,
                    edge_distance(f.image),
                )
            )

    @property
    def has_motion(self) -> bool:
        return any(f.twist is not None and np.linalg.norm(f.twist) > 1e-6 for f in self._frames)

    def _transforms(self, T: np.ndarray, dt: float):
        for f in self._frames:
            if f.twist is None or dt == 0.0:
                yield f, T
            else:
                yield f, T @ inv(se3_exp(f.twist * dt))

    def score(self, T: np.ndarray, dt: float = 0.0, level: int = -1) -> float:
        """Weighted mean of the level's transform at the projected edge points, in [0, 1]."""
        total = wsum = 0.0
        for f, M in self._transforms(T, dt):
            u, v = _pixels(self.K, M, f.points)
            total += float(f.weights @ _bilinear(f.fields[level], u, v))
            wsum += float(f.weights.sum())
        self._evals += 1
        return total / wsum if wsum > 0 else 0.0

    def residual_px(self, T: np.ndarray, dt: float = 0.0) -> float:
        """Weighted median pixel distance of the projected depth-edge points that land in
        their image to its nearest Canny edge (nan when none lands)."""
        d_all, w_all = [], []
        for f, M in self._transforms(T, dt):
            u, v = _pixels(self.K, M, f.points[f.depth_edge])
            h, w = f.edge_distance.shape
            ok = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
            d_all.append(f.edge_distance[np.rint(v[ok]).astype(int), np.rint(u[ok]).astype(int)])
            w_all.append(f.weights[f.depth_edge][ok])
        d, w = np.concatenate(d_all or [[]]), np.concatenate(w_all or [[]])
        if len(d) == 0:
            return float("nan")
        o = np.argsort(d)
        c = np.cumsum(w[o])
        return float(d[o][np.searchsorted(c, 0.5 * c[-1])])

    def refine(
        self,
        T_init: np.ndarray,
        time_offset: float = 0.0,
        estimate_time: bool = True,
        estimate_translation: bool = False,
    ) -> CalibrationResult:
        """Coarse rotation grid, then bounded Powell level by level (see the module's notes)."""
        if not self._frames:
            raise CalibrationError(
                "no frame has LiDAR edge points in view of the camera", field="frames"
            )
        T_init = np.asarray(T_init, np.float64)
        timed = bool(estimate_time and self.has_motion)
        dt0 = float(time_offset)
        problem = _Problem(self, T_init, dt0, timed, estimate_translation)
        stages: list[dict] = []
        # 1. the rotation grid on the widest transform: its best few starting points
        starts = self._grid(problem)
        stages.append(dict(stage="rotation grid", level_px=self.levels_px[0], starts=len(starts)))
        # 2. rotation only, on every level but the finest, from each start; keep the best few
        levels = list(range(len(self.levels_px)))
        tried = []
        for x in starts:
            for level in levels[:-1]:
                x, sc = problem.powell(x, level, rotation_only=True)
            tried.append((sc, x))
        tried.sort(key=lambda p: -p[0])
        stages.append(dict(stage="rotation", scores=[round(p[0], 4) for p in tried]))
        # 3. every parameter (rotation, translation, time offset), mid then finest level
        best = None
        for _, x in tried[: self.keep_starts]:
            for level in levels[-2:]:
                x, sc = problem.powell(x, level, rotation_only=False)
            if best is None or sc > best[0]:
                best = (sc, x)
        x = best[1]
        stages.append(dict(stage="all", level_px=self.levels_px[-1], score=best[0], x=x.tolist()))
        log.info("calibrate: score %.4f x %s", best[0], np.round(x, 3))
        T, dt = problem.unpack(x)
        return CalibrationResult(
            T_cam_lidar=T,
            time_offset=dt,
            T_init=T_init,
            time_offset_init=dt0,
            score_init=self.score(T_init, dt0),
            score=self.score(T, dt),
            residual_px_init=self.residual_px(T_init, dt0),
            residual_px=self.residual_px(T, dt),
            frames=len(self._frames),
            edge_points=sum(len(f.points) for f in self._frames),
            time_estimated=timed,
            evaluations=self._evals,
            stages=stages,
        )

    def _grid(self, problem: _Problem) -> list[np.ndarray]:
        """The initial guess and the rotations of the ``grid_starts`` grid points scoring best
        on the widest transform, each at least two grid steps from the others."""
        r, s = self.max_rotation_deg, self.grid_step_deg
        k = int(np.floor(r / s + 1e-9))
        axis = np.arange(-k, k + 1) * s
        cands = np.array(list(itertools.product(axis, axis, axis)))
        scores = np.array([problem.score(problem.x0(rot), 0) for rot in cands])
        starts = [problem.x0(np.zeros(3))]
        for i in np.argsort(-scores, kind="stable"):  # the best, at least 2 steps apart
            if len(starts) > self.grid_starts:
                break
            if all(np.abs(cands[i] - x[:3]).max() >= 2 * s - 1e-9 for x in starts[1:]):
                starts.append(problem.x0(cands[i]))
        return starts


class _Problem:
    """The parameter vector of one refinement: rotation (deg), translation (cm) and, when
    timed, the time offset (10 ms) relative to the initial guess; bounds; Powell steps."""

    def __init__(
        self, cal: EdgeCalibrator, T_init: np.ndarray, dt0: float, timed: bool, translate: bool
    ):
        self.cal, self.T_init, self.dt0, self.timed = cal, T_init, dt0, timed
        self.all_free = [0, 1, 2] + ([3, 4, 5] if translate else []) + ([6] if timed else [])
        r, t = cal.max_rotation_deg, cal.max_translation_m / _T_UNIT
        self.bounds = [(-r, r)] * 3 + [(-t, t)] * 3
        if timed:
            lim = cal.max_time_offset_s / _DT_UNIT
            self.bounds.append((-lim - dt0 / _DT_UNIT, lim - dt0 / _DT_UNIT))

    def x0(self, rot: np.ndarray) -> np.ndarray:
        x = np.zeros(7 if self.timed else 6)
        x[:3] = rot
        return x

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        dt = self.dt0 + x[6] * _DT_UNIT if self.timed else self.dt0
        return compose(self.T_init, x), dt

    def score(self, x: np.ndarray, level: int) -> float:
        return self.cal.score(*self.unpack(x), level=level)

    def powell(self, x: np.ndarray, level: int, rotation_only: bool):
        """(x, score) after bounded Powell from ``x`` on ``level`` (the rest of x held when
        ``rotation_only``)."""
        from scipy.optimize import minimize

        free = [0, 1, 2] if rotation_only else self.all_free

        def cost(v):
            y = x.copy()
            y[free] = v
            return -self.score(y, level)

        res = minimize(
            cost,
            x[free],
            method="Powell",
            bounds=[self.bounds[i] for i in free],
            options=dict(xtol=1e-3, ftol=1e-7, maxfev=3000),
        )
        y = x.copy()
        y[free] = res.x
        return y, -float(res.fun)


# ------------------------------------------------------------------ the picture


def depth_overlay(
    image: np.ndarray,
    points: np.ndarray,
    K: np.ndarray,
    T_cam_lidar: np.ndarray,
    *,
    max_depth: float = 40.0,
    radius: int = 1,
) -> np.ndarray:
    """RGB copy of ``image`` with the LiDAR points drawn where ``T_cam_lidar`` and ``K`` put
    them, coloured by depth (turbo colour map, near = red, far = blue)."""
    import cv2

    rgb = image if image.ndim == 3 else np.repeat(image[:, :, None], 3, axis=2)
    out = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    pts = np.asarray(points, np.float64)
    u, v = _pixels(np.asarray(K, float), np.asarray(T_cam_lidar, float), pts)
    z = pts @ T_cam_lidar[2, :3] + T_cam_lidar[2, 3]
    h, w = out.shape[:2]
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    order = np.argsort(-z[ok])  # far first, near drawn over
    ui, vi, zi = u[ok][order].astype(int), v[ok][order].astype(int), z[ok][order]
    level = (255 * (1 - np.clip(zi / max_depth, 0, 1))).astype(np.uint8)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)
    colours = lut[level, 0, ::-1]  # BGR -> RGB
    if radius <= 0:
        out[vi, ui] = colours
        return out
    for x, y, c in zip(ui, vi, colours, strict=True):
        cv2.circle(out, (int(x), int(y)), radius, tuple(int(a) for a in c), -1)
    return out


def before_after(
    image: np.ndarray, points: np.ndarray, K: np.ndarray, T_before, T_after, **kwargs
) -> np.ndarray:
    """The two overlays one above the other, each captioned."""
    import cv2

    rows = []
    for T, caption in ((T_before, "before (initial extrinsic)"), (T_after, "after (refined)")):
        o = depth_overlay(image, points, K, np.asarray(T, float), **kwargs)
        scale = max(0.4, o.shape[1] / 1600)
        cv2.putText(
            o,
            caption,
            (8, int(28 * scale / 0.5)),
            cv2.FONT_HERSHEY_SIMPLEX,
            scale,
            (255, 255, 255),
            2,
        )
        rows.append(o)
    return np.vstack(rows)
