"""The simulator's ground truth for text landmarks: the signs an agent passed, and a simulated
session scored against them with :func:`mapweave.eval.landmarks.score_text_landmarks`.

**Passed signs.** A sign counts as *passed* by an agent when, at one of the agent's keyframes
(the images perception ran on), with the camera at its ground-truth pose:

- the sign's centre is at most ``max_distance`` (15 m) from the camera centre,
- the whole plate is in the field of view: its four corners project inside the image (no lens
  distortion; the simulator's pinhole), as a sign cut by the image border cannot be read whole,
- the camera is on the sign's front side (``facing . (camera - centre) > 0``; the back of a
  plate is blank), and
- the ray from the camera to the centre hits the sign itself first (unoccluded; the simulator's
  ray caster on the world's primitives).

This reads the issue's "signs an agent passes within 15 m" as "seen within 15 m at a keyframe";
a sign seen at a grazing angle still counts, so some passed signs are only a few pixels tall
(:attr:`SignView.text_px` says how tall, for the report).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapweave.errors import InputError
from mapweave.eval.landmarks import LandmarkScore, score_text_landmarks


@dataclass
class SignView:
    """A passed sign's closest qualifying keyframe view."""

    sign: int  # index into the signs list
    keyframe: int  # index into the poses given
    distance: float  # camera centre to sign centre (m)
    text_px: float  # apparent plate height in pixels at that view (focal * height / depth)


def passed_signs(
    world,
    signs: list[dict],
    camera,
    T_world_cam: np.ndarray,
    *,
    max_distance: float = 15.0,
) -> list[SignView]:
    """The signs passed at one of the camera poses (see the module doc), closest view each.

    ``world`` is the simulator :class:`~mapweave.sim.world.World` (for the occlusion rays),
    ``signs`` its ``world.signs`` records (position, facing, size, instance), ``camera`` a
    :class:`~mapweave.types.CameraModel`, ``T_world_cam`` (K, 4, 4) optical-frame poses.
    """
    from mapweave.sim.raycast import cast_rays

    T = np.asarray(T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
    if not signs or len(T) == 0:
        return []
    centre = np.array([s["position"] for s in signs], dtype=np.float64)
    facing = np.array([s["facing"] for s in signs], dtype=np.float64)
    height = np.array([s["size"][1] for s in signs], dtype=np.float64)
    inst = np.array([s["instance"] for s in signs])
    prim_inst = world.finalize()["instances"]
    corners = _plate_corners(centre, facing, np.array([s["size"] for s in signs], float))
    best: dict[int, SignView] = {}
    for k, Tk in enumerate(T):
        o = Tk[:3, 3]
        rel = centre - o
        dist = np.linalg.norm(rel, axis=1)
        depth = rel @ Tk[:3, 2]
        cand = (
            (dist <= max_distance)
            & _inside(camera, (corners - o) @ Tk[:3, :3])
            & (np.einsum("ij,ij->i", facing, -rel) > 0)
        )
        idx = np.flatnonzero(cand)
        if len(idx) == 0:
            continue
        _, hit = cast_rays(world, o, rel[idx] / dist[idx, None], dist[idx] + 0.05)
        for j, h in zip(idx, hit, strict=True):
            if h < 0 or prim_inst[h] != inst[j]:
                continue
            if j not in best or dist[j] < best[j].distance:
                px = float(camera.K[1, 1] * height[j] / depth[j])
                best[j] = SignView(int(j), k, float(dist[j]), px)
    return [best[j] for j in sorted(best)]


def _plate_corners(centre: np.ndarray, facing: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(S, 4, 3) corners of vertical plates (texture u = z x n, v = n x u, as the simulator)."""
    u = np.cross([0.0, 0.0, 1.0], facing)
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    v = np.cross(facing, u)
    signs = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], float)
    half = 0.5 * size[:, None, :] * signs[None]
    return centre[:, None] + half[..., :1] * u[:, None] + half[..., 1:] * v[:, None]


def _inside(camera, pc: np.ndarray) -> np.ndarray:
    """(S,) True where all four optical-frame corners of a sign are in front and in the image."""
    z = pc[..., 2]
    zs = np.maximum(z, 1e-9)
    u = camera.K[0, 0] * pc[..., 0] / zs + camera.K[0, 2]
    v = camera.K[1, 1] * pc[..., 1] / zs + camera.K[1, 2]
    ok = (z > 0.1) & (u >= -0.5) & (u <= camera.width - 0.5)
    return np.all(ok & (v >= -0.5) & (v <= camera.height - 0.5), axis=-1)


# --------------------------------------------------------------------------- sessions
@dataclass
class SimLandmarkEval:
    """:func:`evaluate_sim_session`'s result: the score plus what it was computed from."""

    score: LandmarkScore
    views: list[SignView]  # the passed signs' closest views
    keyframes: int  # keyframes with an image (the views considered)
    texts: list[str]  # text landmark texts, in the order of the score's indices
    T_world_map: np.ndarray  # rigid alignment of the session's map frame to the world


def evaluate_sim_session(session_dir, mission_dir, *, max_distance: float = 15.0, **kw):
    """Score a session made from one agent of a simulated mission folder.

    Reads the session (keyframes, trajectory, landmarks.json) and the mission (mission.json for
    the scenario and seed, which rebuild the world and its signs; the agent's ``gt_lidar.tum``;
    the camera model). The map frame is aligned to the world with the rigid Umeyama fit of the
    session's trajectory to the ground-truth one (time-associated positions; as ATE aligns), so
    position errors include the odometry's drift but not an arbitrary frame offset.
    """
    from pathlib import Path

    from mapweave.eval.trajectory import associate
    from mapweave.geometry import inv, umeyama
    from mapweave.io.trajectory import read_tum
    from mapweave.io.versions import check_format_version, read_json
    from mapweave.pipeline.session import Session
    from mapweave.sim.agent import FORMAT_VERSION as SIM_VERSION
    from mapweave.sim.scenarios import build_scene

    mission_dir = Path(mission_dir)
    session = Session.load(session_dir)
    mission = read_json(mission_dir / "mission.json", what="mission file")
    if isinstance(mission, dict):
        check_format_version(
            mission.get("format_version"), SIM_VERSION, path=mission_dir / "mission.json"
        )
    try:
        agent = next(a for a in mission["agents"] if a["name"] == session.agent)
        cam_doc = mission["sensors"]["camera"]
    except (OSError, ValueError, KeyError, TypeError, StopIteration) as e:
        raise InputError(
            f"not a mission folder with agent {session.agent!r} ({e!r})",
            path=mission_dir / "mission.json",
        ) from None
    gt = read_tum(mission_dir / agent["files"]["gt_lidar"])
    ia, ib = associate(session.trajectory.stamps, gt.stamps)
    T_world_map, _ = umeyama(session.trajectory.poses[ia, :3, 3], gt.poses[ib, :3, 3])
    camera = _camera(cam_doc)
    stamps = [k["image"]["stamp"] for k in session.keyframes if k.get("image")]
    T_world_cam = gt.interpolate(np.asarray(stamps, float)) @ inv(camera.T_cam_lidar)
    world = build_scene(mission["scenario"], int(mission["seed"])).world
    views = passed_signs(world, world.signs, camera, T_world_cam, max_distance=max_distance)
    texts_lm = [lm for lm in session.landmarks() if lm.kind == "text"]
    pos = np.array([lm.position for lm in texts_lm], float).reshape(-1, 3)
    pos_world = pos @ T_world_map[:3, :3].T + T_world_map[:3, 3]
    score = score_text_landmarks(
        pos_world,
        [lm.text for lm in texts_lm],
        np.array([s["position"] for s in world.signs], float),
        [s["text"] for s in world.signs],
        [v.sign for v in views],
        **kw,
    )
    return SimLandmarkEval(score, views, len(stamps), [lm.text for lm in texts_lm], T_world_map)


def _camera(doc: dict):
    from mapweave.types import CameraModel

    return CameraModel(
        int(doc["width"]),
        int(doc["height"]),
        np.asarray(doc["K"], float),
        np.asarray(doc["dist"], float),
        np.asarray(doc["T_cam_lidar"], float),
        frame_id="camera",
    )
