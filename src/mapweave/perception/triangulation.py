"""Multi-view triangulation of text lines that no LiDAR return supports (issue 5).

A house number on a facade below every beam of an up-looking LiDAR (the Mid-360's field of
view starts 7 deg below the horizon) is read by OCR from several keyframes but gets no point in
its box from the whole flight, so :mod:`mapweave.perception.support` cannot place it. Each such
*unsupported sighting* keeps the ray through its box centre in the map frame (the keyframe's
odometry pose at the image time, the camera intrinsics and extrinsics; distortion removed).

**Grouping.** Sightings whose descriptors have cosine >= ``min_similarity`` (the merger's
``merge_similarity``) are one text group. First, a sighting whose ray passes within
``attach_distance`` of a LiDAR-placed landmark of the same text, in front of the camera, is
that sign seen once more without LiDAR support: it only adds to the landmark's
``observations`` (one text is often on several signs, so this is decided per ray, not per
group). In what is left of each group consistent subsets are triangulated: every pair of rays
from two different images is solved; the accepted pair (below) with the most inliers (rays
whose views reproject its point within ``max_residual_px`` at a valid depth with a
consistent apparent size, at most one per image) is refitted on them all and kept (the pair
alone if the refit is rejected); its rays are removed and the search repeats on what is left
(two plates of one text, e.g. two '30' signs, give two landmarks). The views of a group are
keyframe images and the crops of the frames just before them
(:mod:`mapweave.perception.neighbours`).

**Acceptance** (:func:`triangulate`): the least-squares closest point of the rays
(:func:`closest_point`) is kept only when the largest angle between two of its rays is at least
``min_parallax_deg`` (below it the depth along the rays is unconstrained), its depth in every
camera is within [``min_depth``, ``max_depth``] (positive: in front of every camera), it
reprojects within ``max_residual_px`` of every box centre, and the text heights the views imply
(box height x depth / focal length) agree within ``max_size_ratio``: two rays of two different
plates of one text can cross ("ghost" point) at a depth where the plate would look larger in
one view than in the other.

Approximate: the box centre of a text line stands for one point of the sign (OCR boxes jitter
by a pixel or two, and a box partly cut or read as a fragment is off-centre); poses are the
odometry's, so their drift between the images of a group enters the point; a ghost crossing of
two plates of one text at a consistent size cannot be told from a real point with two rays. A
triangulated landmark's ``confidence`` is its mean OCR confidence times ``confidence_scale``
(the merger weights positions by confidence) and its ``source`` is ``"triangulated"``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np

from mapweave.errors import InputError
from mapweave.geometry import inv, project_points
from mapweave.types import Landmark

log = logging.getLogger(__name__)


@dataclass
class TextSighting:
    """One text line read at a keyframe without LiDAR support, with its camera ray."""

    text: str
    descriptor: np.ndarray  # L2-normalised, as the landmark's
    confidence: float
    keyframe: int
    stamp: float
    box: tuple[float, float, float, float]
    T_world_cam: np.ndarray  # (4, 4) camera optical frame -> map at the image time
    K: np.ndarray  # (3, 3)
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sink: list | None = None  # the keyframe's landmark list (a new landmark is appended there)

    @property
    def pixel(self) -> np.ndarray:
        x0, y0, x1, y1 = self.box
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2], dtype=np.float64)

    @property
    def origin(self) -> np.ndarray:
        return np.asarray(self.T_world_cam, np.float64)[:3, 3]

    @property
    def direction(self) -> np.ndarray:
        """Unit ray through the box centre in the map frame."""
        d = np.asarray(self.T_world_cam, np.float64)[:3, :3] @ pixel_ray(
            self.pixel, self.K, self.dist
        )
        return d / np.linalg.norm(d)


def pixel_ray(pixel, K, dist=None) -> np.ndarray:
    """Unit ray (camera optical frame) through ``pixel`` (distortion removed when given)."""
    K = np.asarray(K, np.float64)
    p = np.asarray(pixel, np.float64).reshape(2)
    if not np.all(np.isfinite(p)) or K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InputError(f"pixel {p} / intrinsics must be finite (K 3x3)", field="pixel")
    if dist is not None and len(dist) >= 4 and np.any(dist):
        import cv2

        xy = cv2.undistortPoints(p.reshape(1, 1, 2), K, np.asarray(dist, np.float64))[0, 0]
        r = np.array([xy[0], xy[1], 1.0])
    else:
        r = np.linalg.solve(K, [p[0], p[1], 1.0])
    return r / np.linalg.norm(r)


def sighting_from_box(record, descriptor, keyframe, stamp, camera, T_world_lidarcam, sink=None):
    """The :class:`TextSighting` of OCR ``record`` (text, confidence, box) in a keyframe image
    taken with ``camera`` (a :class:`~mapweave.types.CameraModel` with ``T_cam_lidar``) when
    the LiDAR frame was at ``T_world_lidarcam`` in the map."""
    if camera is None or camera.T_cam_lidar is None:
        raise InputError("a sighting's camera needs intrinsics and T_cam_lidar", field="camera")
    T_wc = np.asarray(T_world_lidarcam, np.float64) @ inv(camera.T_cam_lidar)
    return TextSighting(
        record.text, np.asarray(descriptor, np.float32), float(record.confidence), int(keyframe),
        float(stamp), tuple(float(v) for v in record.box), T_wc, camera.K, camera.dist, sink,
    )  # fmt: skip


def closest_point(origins, directions) -> np.ndarray:
    """Least-squares point nearest to the lines ``origins[i] + t * directions[i]`` (any t).

    Minimises the sum of squared perpendicular distances: ``sum_i (I - d_i d_i^T) (p - o_i)
    = 0``. Raises InputError for fewer than two rays, non-finite or zero directions, and
    (near-)parallel rays, whose closest point is not defined."""
    o = np.asarray(origins, np.float64)
    d = np.asarray(directions, np.float64)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise InputError(f"expected (N, 3) origins and directions, got {o.shape}, {d.shape}")
    if len(o) < 2:
        raise InputError(f"triangulation needs at least 2 rays, got {len(o)}", field="rays")
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
        raise InputError("ray origins and directions must be finite", field="rays")
    n = np.linalg.norm(d, axis=1)
    if np.any(n < 1e-12):
        raise InputError("a ray direction has zero length", field="rays")
    d = d / n[:, None]
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]  # (N, 3, 3) projectors off each ray
    A, b = P.sum(axis=0), np.einsum("nij,nj->i", P, o)
    if np.linalg.cond(A) > 1e10:
        raise InputError("rays are parallel: no closest point", field="rays")
    return np.linalg.solve(A, b)


@dataclass
class RayFit:
    """:func:`triangulate`'s answer; ``reason`` says why a fit was rejected ("" if accepted)."""

    point: np.ndarray | None
    ok: bool
    reason: str = ""
    parallax_deg: float = 0.0
    depths: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residuals_px: np.ndarray = field(default_factory=lambda: np.zeros(0))


def max_parallax_deg(directions) -> float:
    """Largest angle (deg) between two of the unit ray directions."""
    d = np.asarray(directions, np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    cos = np.clip(d @ d.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos.min())))


def reproject(point, sighting: TextSighting) -> tuple[np.ndarray, float]:
    """(pixel, depth) of a map-frame point in the sighting's camera (NaN pixel if behind)."""
    pc = inv(np.asarray(sighting.T_world_cam, np.float64)) @ np.append(point, 1.0)
    uv, z = project_points(np.asarray(sighting.K, np.float64), pc[None, :3], sighting.dist)
    return uv[0], float(z[0])


def triangulate(
    sightings,
    *,
    min_parallax_deg: float = 3.0,
    max_residual_px: float = 3.0,
    min_depth: float = 1.0,
    max_depth: float = 30.0,
    max_size_ratio: float = 1.5,
) -> RayFit:
    """The point seen by all ``sightings`` (module doc: *Acceptance*); never raises for bad
    geometry or input: one view, NaN rays or parallel rays give ``ok=False`` and a reason."""
    sightings = list(sightings)
    if len(sightings) < 2:
        return RayFit(None, False, f"needs at least 2 views, got {len(sightings)}")
    try:
        o = np.array([s.origin for s in sightings])
        d = np.array([s.direction for s in sightings])
        p = closest_point(o, d)
    except (InputError, np.linalg.LinAlgError, ValueError) as e:
        return RayFit(None, False, str(getattr(e, "bare_message", e)))
    par = max_parallax_deg(d)
    proj = [(s, *reproject(p, s)) for s in sightings]
    depths = np.array([z for _, _, z in proj])
    res = np.array([np.linalg.norm(uv - s.pixel) for s, uv, _ in proj])
    res = np.where(np.isfinite(res), res, np.inf)
    fit = RayFit(p, False, "", par, depths, res)
    if par < min_parallax_deg:
        fit.reason = f"parallax {par:.2f} deg < {min_parallax_deg}"
    elif np.any(depths <= 0):
        fit.reason = "behind a camera"
    elif np.any((depths < min_depth) | (depths > max_depth)):
        fit.reason = (
            f"depth {depths.min():.1f}-{depths.max():.1f} m outside [{min_depth}, {max_depth}]"
        )
    elif res.max() > max_residual_px:
        fit.reason = f"reprojection residual {res.max():.1f} px > {max_residual_px}"
    elif size_ratio(sightings, depths) > max_size_ratio:
        fit.reason = f"apparent sizes disagree (x{size_ratio(sightings, depths):.2f})"
    else:
        fit.ok = True
    return fit


def size_ratio(sightings, depths) -> float:
    """Largest / smallest implied text height (box height x depth / focal) over the views: 1
    for one rigid plate seen from anywhere level with it (a vertical box extent is not
    foreshortened by the horizontal viewing angle), larger for rays of two different signs."""
    h = np.array([(s.box[3] - s.box[1]) / s.K[1, 1] for s in sightings]) * np.asarray(depths)
    if np.any(~np.isfinite(h)) or np.any(h <= 0):
        return np.inf
    return float(h.max() / h.min())


def _finite_ray(s: TextSighting) -> bool:
    """True when the sighting's pose, intrinsics and box give a finite ray."""
    try:
        return bool(np.all(np.isfinite(s.origin)) and np.all(np.isfinite(s.direction)))
    except (InputError, np.linalg.LinAlgError, ValueError):
        return False


def _cos(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))


@dataclass
class TextTriangulator:
    """Groups unsupported text sightings and places them (module doc: *Grouping*)."""

    min_similarity: float = 0.8
    min_parallax_deg: float = 3.0
    max_residual_px: float = 3.0
    min_depth: float = 1.0
    max_depth: float = 30.0
    max_size_ratio: float = 1.5
    attach_distance: float = 0.5
    confidence_scale: float = 0.5

    @classmethod
    def from_config(cls, cfg) -> TextTriangulator:
        """From a :class:`mapweave.config.LandmarksConfig` (its ``triangulation`` section)."""
        t = cfg.triangulation
        return cls(
            min_similarity=cfg.merge_similarity,
            min_parallax_deg=t.min_parallax_deg,
            max_residual_px=t.max_residual_px,
            min_depth=t.min_depth,
            max_depth=t.max_depth,
            max_size_ratio=t.max_size_ratio,
            attach_distance=t.attach_distance,
            confidence_scale=t.confidence_scale,
        )

    def groups(self, sightings) -> list[list[TextSighting]]:
        """Sightings grouped by descriptor similarity (greedy, in the given order)."""
        out: list[list[TextSighting]] = []
        means: list[np.ndarray] = []
        for s in sightings:
            sims = [_cos(m, s.descriptor) for m in means]
            j = int(np.argmax(sims)) if sims else -1
            if j < 0 or sims[j] < self.min_similarity:
                out.append([s])
                means.append(np.asarray(s.descriptor, np.float64))
            else:
                out[j].append(s)
                means[j] = means[j] + np.asarray(s.descriptor, np.float64)
        return out

    def attach_target(self, group, landmarks) -> int | None:
        """Index of the text landmark of similar descriptor that every ray of ``group`` passes
        within ``attach_distance`` of, at least ``min_depth`` in front of the camera (the
        nearest in the worst ray)."""
        best, best_d = None, np.inf
        for i, lm in enumerate(landmarks):
            if lm.kind != "text" or _cos(lm.descriptor, group[0].descriptor) < self.min_similarity:
                continue
            worst = 0.0
            for s in group:
                rel = np.asarray(lm.position, np.float64) - s.origin
                t = float(rel @ s.direction)
                if t < self.min_depth:  # no max_depth: LiDAR placed it, the ray only confirms
                    worst = np.inf
                    break
                worst = max(worst, float(np.linalg.norm(rel - t * s.direction)))
            if worst <= self.attach_distance and worst < best_d:
                best, best_d = i, worst
        return best

    def _fit(self, views) -> RayFit:
        return triangulate(
            views,
            min_parallax_deg=self.min_parallax_deg,
            max_residual_px=self.max_residual_px,
            min_depth=self.min_depth,
            max_depth=self.max_depth,
            max_size_ratio=self.max_size_ratio,
        )

    def _inliers(self, fit: RayFit, pair, views) -> list[int]:
        """Indices of ``views`` consistent with a pair's point: valid depth, residual and
        apparent size; at most one per image (stamp; the smallest residual: one plate is one
        line of one image)."""
        h_pair = [
            (s.box[3] - s.box[1]) * z / s.K[1, 1] for s, z in zip(pair, fit.depths, strict=True)
        ]
        h_ref = float(np.mean(h_pair))
        best: dict[int, tuple[float, int]] = {}
        for k, s in enumerate(views):
            uv, z = reproject(fit.point, s)
            err = float(np.linalg.norm(uv - s.pixel))
            h = (s.box[3] - s.box[1]) * z / s.K[1, 1]
            if not (self.min_depth <= z <= self.max_depth and err <= self.max_residual_px):
                continue
            if max(h, h_ref) > self.max_size_ratio * max(min(h, h_ref), 1e-9):
                continue
            if s.stamp not in best or err < best[s.stamp][0]:
                best[s.stamp] = (err, k)
        return sorted(k for _, k in best.values())

    def consistent_subsets(self, group) -> list[tuple[list[TextSighting], RayFit]]:
        """Accepted triangulations of disjoint subsets of one text group (module doc)."""
        left, out = list(group), []
        while len(left) >= 2:
            best = None
            for i, j in combinations(range(len(left)), 2):
                if left[i].stamp == left[j].stamp:  # one image reads one plate once
                    continue
                fit = self._fit([left[i], left[j]])
                if not fit.ok:
                    continue
                inl = self._inliers(fit, [left[i], left[j]], left)
                key = (len(inl), -float(fit.residuals_px.max()))
                if best is None or key > best[0]:
                    best = (key, inl, (i, j), fit)
            if best is None:
                break
            _, inl, pair, fit = best
            refit = self._fit([left[k] for k in inl])
            if refit.ok:
                used = inl
                fit = refit
            else:  # the refit on all inliers failed: keep the pair alone
                log.debug("triangulation refit on %d views rejected: %s", len(inl), refit.reason)
                used = list(pair)
            out.append(([left[k] for k in used], fit))
            left = [s for k, s in enumerate(left) if k not in set(used)]
        return out

    def landmark(self, views, point) -> Landmark:
        """The triangulated landmark of ``views`` (time order: stamp/keyframe of the first)."""
        views = sorted(views, key=lambda s: s.stamp)
        top = max(views, key=lambda s: s.confidence)
        desc = np.sum([np.asarray(s.descriptor, np.float64) for s in views], axis=0)
        return Landmark(
            kind="text",
            label=top.text,
            position=np.asarray(point, np.float64),
            descriptor=(desc / max(np.linalg.norm(desc), 1e-12)).astype(np.float32),
            confidence=float(np.mean([s.confidence for s in views]) * self.confidence_scale),
            stamp=views[0].stamp,
            keyframe=views[0].keyframe,
            frame_id="map",
            observations=len(views),
            text=top.text,
            box=top.box,
            source="triangulated",
        )

    def resolve(self, sightings, landmarks) -> tuple[dict[int, int], list[tuple[Landmark, list]]]:
        """({index into ``landmarks``: extra observations}, [(new landmark, its sightings)]).

        ``landmarks`` are the LiDAR-placed ones (map frame); they are not modified."""
        attach: dict[int, int] = {}
        new, rest = [], []
        for s in sightings:
            if not _finite_ray(s):
                log.debug("sighting %r at %.3f dropped: no finite ray", s.text, s.stamp)
                continue
            j = self.attach_target([s], landmarks)
            if j is None:
                rest.append(s)
            else:
                attach[j] = attach.get(j, 0) + 1
        for group in self.groups(rest):
            for views, fit in self.consistent_subsets(group):
                lm = self.landmark(views, fit.point)
                log.debug(
                    "triangulated %r from %d views: parallax %.1f deg, max residual %.1f px",
                    lm.text, len(views), fit.parallax_deg, fit.residuals_px.max(),
                )  # fmt: skip
                new.append((lm, views))
        return attach, new
