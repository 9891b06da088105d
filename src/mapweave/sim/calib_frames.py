"""Still camera + LiDAR frames in a simulator world for extrinsic calibration checks.

Each frame is a render and a LiDAR sweep taken from one pose held still (no motion, no time
offset), with the mounting the caller gives as the truth: the test bench of
:mod:`mapweave.perception.calibration` (tests/test_calibrate.py, scripts/calibration_figures.py).
"""

from __future__ import annotations

import numpy as np

from mapweave.geometry import inv, make_pose, so3_exp
from mapweave.perception.calibration import CalibFrame
from mapweave.types import CameraModel

#: (x along the street (m), heading (rad)) of the default still poses, 3 m above the street
STREET_POSES = ((0, 0), (4, 0.3), (8, -0.3), (12, 0.0), (2, 3.14), (6, 2.8))


def still_frames(
    T_cam_lidar: np.ndarray,
    *,
    scenario: str = "urban-canyon",
    lidar: str = "os1-64",
    size: tuple[int, int] = (512, 384),
    hfov_deg: float = 80.0,
    poses=STREET_POSES,
    height: float = 3.0,
    seed: int = 0,
) -> tuple[CameraModel, list[CalibFrame]]:
    """(camera with ``T_cam_lidar``, one :class:`CalibFrame` per pose)."""
    from mapweave.sim.camera import AutoExposure, pinhole, render
    from mapweave.sim.lidar import lidar_model, simulate_sweep
    from mapweave.sim.scenarios import build_scene

    scene = build_scene(scenario, seed)
    cam = pinhole(size[0], size[1], hfov_deg, T_cam_lidar)
    model, rng, frames = lidar_model(lidar), np.random.default_rng(seed), []
    for k, (x, yaw) in enumerate(poses):
        T_wl = make_pose(so3_exp(np.array([0.0, 0.0, yaw])), (x, 0.0, height))
        sweep = simulate_sweep(
            scene.world, model, lambda t, T=T_wl: np.repeat(T[None], np.size(t), 0), 0.0, k, rng
        )
        radiance = render(scene.world, cam, T_wl @ inv(cam.T_cam_lidar))["radiance"]
        image = AutoExposure().expose(radiance, rng)
        frames.append(CalibFrame(image, sweep["points"], sweep["intensity"]))
    return cam, frames
