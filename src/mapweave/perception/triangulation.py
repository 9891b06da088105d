"""Multi-view triangulation of text lines that no LiDAR return supports (issue 5).

A house number on a facade below every beam of an up-looking LiDAR (the Mid-360's field of
view starts 7 deg below the horizon) is read by OCR from several keyframes but gets no point in
its box from the whole flight, so :mod:`mapweave.perception.support` cannot place it. Each such
*unsupported sighting* keeps the ray through its box centre in the map frame (the keyframe's
odometry pose at the image time, the camera intrinsics and extrinsics; distortion removed).

Grouping sightings by text and placing them: :mod:`mapweave.perception.text_triangulator`.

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
two plates of one text at a consistent size cannot be told from a real point with two rays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapweave.errors import InputError
from mapweave.geometry import inv, project_points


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


def camera_pose(camera, T_world_lidarcam) -> np.ndarray:
    """T_world_cam (4, 4) of ``camera`` (with ``T_cam_lidar``) when the LiDAR frame was at
    ``T_world_lidarcam`` in the map."""
    return np.asarray(T_world_lidarcam, np.float64) @ inv(camera.T_cam_lidar)


def text_height(box, K, depth):
    """Height (m) of a text line whose box (x0, y0, x1, y1) is seen at ``depth`` by a camera
    of intrinsics ``K``: box height x depth / vertical focal length."""
    return (box[3] - box[1]) * depth / K[1, 1]


def sighting_from_box(record, descriptor, keyframe, stamp, camera, T_world_lidarcam, sink=None):
    """The :class:`TextSighting` of OCR ``record`` (text, confidence, box) in a keyframe image
    taken with ``camera`` (a :class:`~mapweave.types.CameraModel` with ``T_cam_lidar``) when
    the LiDAR frame was at ``T_world_lidarcam`` in the map."""
    if camera is None or camera.T_cam_lidar is None:
        raise InputError("a sighting's camera needs intrinsics and T_cam_lidar", field="camera")
    T_wc = camera_pose(camera, T_world_lidarcam)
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
    h = np.array([text_height(s.box, s.K, z) for s, z in zip(sightings, depths, strict=True)])
    if np.any(~np.isfinite(h)) or np.any(h <= 0):
        return np.inf
    return float(h.max() / h.min())
