"""``mapweave calibrate`` (issue 20 item 3): target-less camera-LiDAR extrinsic refinement.

Ground truth never comes from the code under test: the simulator's mounting
(:func:`mapweave.sim.camera.default_T_cam_lidar`, the extrinsic it renders and ray-casts with),
KITTI's own calibration files (../shared/data, skipped when absent), hand-built scans and
images. Perturbations are seeded. Figures measured at the commit that added a bound are in
the test's docstring; the bounds keep a margin (docs/calibration.md has the full table).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.geometry import inv, make_pose, rotation_angle, so3_exp
from mapweave.io.calibration_file import Calibration, read_calibration, write_calibration
from mapweave.perception.calibration import (
    EdgeCalibrator,
    inverse_distance_transform,
    lidar_edges,
)

KITTI = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "kitti_object" / "training"


def perturbed(T: np.ndarray, deg: float, metres: float, seed: int) -> np.ndarray:
    """``T`` with a seeded rotation of ``deg`` about a random axis and a shift of ``metres``
    in a random direction, both applied in the camera frame."""
    rng = np.random.default_rng(seed)
    axis, shift = rng.normal(size=3), rng.normal(size=3)
    D = make_pose(
        so3_exp(axis / np.linalg.norm(axis) * np.radians(deg)),
        shift / np.linalg.norm(shift) * metres,
    )
    return D @ T


def errors(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(rotation deg, translation m) of T against the truth."""
    E = T @ inv(T_true)
    return float(np.degrees(rotation_angle(E[:3, :3]))), float(
        np.linalg.norm(T[:3, 3] - T_true[:3, 3])
    )


# ------------------------------------------------------------------ calib.yaml


def test_calib_file_round_trip(tmp_path):
    T = perturbed(np.eye(4), 2.0, 0.05, seed=1)
    write_calibration(tmp_path / "c.yaml", Calibration(T, 0.012, {"residual_px": {"after": 1.0}}))
    back = read_calibration(tmp_path / "c.yaml")
    assert np.allclose(back.T_cam_lidar, T, atol=1e-8) and back.time_offset == pytest.approx(0.012)
    (tmp_path / "init.yaml").write_text("T_cam_lidar: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n")
    assert read_calibration(tmp_path / "init.yaml").time_offset == 0.0


@pytest.mark.parametrize(
    ("text", "field", "message"),
    [
        ("T_cam_lidar: [[1,0,0],[0,1,0],[0,0,1]]\n", "T_cam_lidar", "4x4"),
        ("time_offset: 0.1\n", "T_cam_lidar", "missing"),
        ("T_cam_lidar: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,1,1]]\n", "T_cam_lidar", "last row"),
        ("T_cam_lidar: [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n", "T_cam_lidar", "rotation"),
        ("T_cam_lidar: [[a,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n", "T_cam_lidar", "non-number"),
        (
            "T_cam_lidar: [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\ntime_offset: soon\n",
            "time_offset",
            "seconds",
        ),
    ],
)
def test_calib_file_malformed_names_file_and_field(tmp_path, text, field, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as e:
        read_calibration(path)
    assert e.value.field == field and "bad.yaml" in str(e.value)


def test_calib_file_not_yaml(tmp_path):
    (tmp_path / "x.yaml").write_text("T_cam_lidar: [[1, 0\n  - : ]\n")
    with pytest.raises(InputError, match="not YAML") as e:
        read_calibration(tmp_path / "x.yaml")
    assert "x.yaml" in str(e.value)
    with pytest.raises(InputError, match="no such"):
        read_calibration(tmp_path / "missing.yaml")


# ------------------------------------------------------------------ the pieces


def test_lidar_edges_box_in_front_of_a_wall():
    """A dense fan of rays: a wall at 10 m, a 1 m wide box face at 5 m in front of it. Depth
    edges are the box's points next to the wall's (|y| near 0.5 m at x = 5) and the wall's
    points next to the box (background side); no point in the middle of either surface."""
    az = np.radians(np.arange(-30, 30, 0.2))
    el = np.radians(np.arange(-5, 5, 0.4))
    A, E = np.meshgrid(az, el)
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    t_wall = 10.0 / d[:, 0]
    t_box = 5.0 / d[:, 0]
    on_box = np.abs(d[:, 1] * t_box) < 0.5
    pts = d * np.where(on_box, t_box, t_wall)[:, None]
    idx, w, depth = lidar_edges(pts.astype(np.float32), background=True)
    assert len(idx) > 0 and depth.all() and (w > 0).all()
    y = pts[idx, 1] / pts[idx, 0]  # tan of the azimuth: the box spans |y/x| < 0.1
    assert np.all(np.abs(np.abs(y) - 0.1) < 0.02)  # every edge point hugs a box side
    fg, _, _ = lidar_edges(pts.astype(np.float32), background=False)
    assert set(fg) <= set(idx) and on_box[fg].all()  # foreground edges: on the box only


def test_inverse_distance_transform_hand_values():
    e = np.zeros((9, 9), np.float32)
    e[4, 4] = 1.0
    D = inverse_distance_transform(e, radius_px=2.0)
    g = np.exp(-1 / 2.0)
    assert D[4, 4] == pytest.approx(1.0)
    assert D[4, 6] == pytest.approx(g**2, rel=1e-5) and D[2, 2] == pytest.approx(g**2, rel=1e-5)
    assert D[0, 0] == pytest.approx(g**4, rel=1e-5)


def test_no_edges_is_a_calibration_error():
    from mapweave.errors import CalibrationError

    cal = EdgeCalibrator(np.array([[100.0, 0, 32], [0, 100, 24], [0, 0, 1]]))
    with pytest.raises(CalibrationError, match="edge points"):
        cal.refine(np.eye(4))


# ------------------------------------------------------------------ the simulator


@pytest.fixture(scope="module")
def sim_frames():
    """Six still frames in the urban canyon 3 m above the street (positions and headings
    along it: ``sim.calib_frames.STREET_POSES``), each a 512x384 render and an Ouster OS1-64
    sweep from the same pose with the simulator's mounting ``default_T_cam_lidar()`` (the
    truth)."""
    from mapweave.sim.calib_frames import still_frames
    from mapweave.sim.camera import default_T_cam_lidar

    return still_frames(default_T_cam_lidar())


def _refine(cam, frames, T0, **kw):
    cal = EdgeCalibrator(cam.K)
    cal.add_frames(frames, T0)
    return cal.refine(T0, **kw)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0])
def test_sim_rotation_recovered_from_3_degrees(sim_frames, seed):
    """Rotation perturbed by 3 deg (seeded axis), translation true: measured 0.095 and 0.097
    deg (seed 0, two runs)."""
    cam, frames = sim_frames
    T_true = cam.T_cam_lidar
    T0 = perturbed(T_true, 3.0, 0.0, seed)
    res = _refine(cam, frames, T0)
    rot, trans = errors(res.T_cam_lidar, T_true)
    # the translation is held in the camera frame, so it turns with the rotation's
    # correction: off by the residual rotation times the 0.1 m lever arm
    assert rot < 0.3 and trans < 0.002
    assert res.score > res.score_init


@pytest.mark.slow
def test_sim_rotation_with_translation_off_by_10_cm(sim_frames):
    """3 deg and 10 cm: the rotation still comes within 0.6 deg (measured 0.37 and 0.35
    deg, seeds 0 and 1) with the translation held at its 10 cm error; docs/calibration.md
    says why the translation is not estimated by default."""
    cam, frames = sim_frames
    T_true = cam.T_cam_lidar
    T0 = perturbed(T_true, 3.0, 0.10, seed=1)
    res = _refine(cam, frames, T0)
    rot, _ = errors(res.T_cam_lidar, T_true)
    assert rot < 0.6


# ------------------------------------------------------------------ real KITTI


@pytest.mark.slow
def test_kitti_frame_rotation_improves():
    """KITTI object frame 000000 with its calibration perturbed by 2 deg / 6 cm (seed 0): the
    rotation error falls to 0.71 deg measured (bound 1.2); the translation is held."""
    if not KITTI.is_dir():
        pytest.skip("../shared/data/kitti_object is absent")
    from mapweave.io import open_input
    from mapweave.pipeline.calibration import calibrate_input

    with open_input(KITTI) as r:
        T_true = r.T_cam_lidar(0)
    T0 = perturbed(T_true, 2.0, 0.06, seed=0)
    run = calibrate_input(KITTI, T_init=T0, frames=[0])
    rot, trans = errors(run.result.T_cam_lidar, T_true)
    assert rot < 1.2 and trans < 0.08  # held: 5.8 cm before, 6.25 cm after (lever arm)
    assert run.result.residual_px <= run.result.residual_px_init


def test_kitti_frames_of_two_drives_refused():
    if not KITTI.is_dir():
        pytest.skip("../shared/data/kitti_object is absent")
    from mapweave.errors import CalibrationError
    from mapweave.pipeline.calibration import calibrate_input

    with pytest.raises(CalibrationError, match="different calibrations") as e:
        calibrate_input(KITTI, frames=[0, 1])
    assert e.value.field == "--frames"


# ------------------------------------------------------------------ the command's bad inputs


def _bag(path: Path, *, lidar: bool, camera: bool) -> Path:
    """A tiny ROS 2 bag with scans and/or camera images (+ CameraInfo)."""
    from mapweave.io.ros2_writer import Ros2BagWriter
    from mapweave.types import CameraFrame, CameraModel, Scan

    rng = np.random.default_rng(0)
    cam = CameraModel(64, 48, [[50.0, 0, 31.5], [0, 50, 23.5], [0, 0, 1]], frame_id="cam")
    with Ros2BagWriter(path) as bag:
        for k in range(3):
            t = 1.0 + 0.1 * k
            if lidar:
                pts = rng.uniform(-5, 5, (200, 3)).astype(np.float32)
                bag.add_scan("/lidar/points", Scan(t, pts, frame_id="lidar"), frame_id="lidar")
            if camera:
                img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
                bag.add_camera_info("/cam/camera_info", t, cam)
                bag.add_image("/cam/image_raw", CameraFrame(t, img, frame_id="cam"))
    return path


def test_command_refuses_an_input_without_camera(tmp_path, capsys):
    from mapweave.cli import main

    bag = _bag(tmp_path / "bag", lidar=True, camera=False)
    assert main(["calibrate", str(bag), "--out", str(tmp_path / "c.yaml")]) == 2
    err = capsys.readouterr().err
    assert "camera" in err and "bag" in err
    assert not (tmp_path / "c.yaml").exists()


def test_command_refuses_an_input_without_lidar(tmp_path, capsys):
    from mapweave.cli import main

    bag = _bag(tmp_path / "bag", lidar=False, camera=True)
    assert main(["calibrate", str(bag), "--out", str(tmp_path / "c.yaml")]) == 2
    assert "lidar" in capsys.readouterr().err.lower()
    assert not (tmp_path / "c.yaml").exists()


def test_command_refuses_a_malformed_init(tmp_path, capsys):
    from mapweave.cli import main

    bag = _bag(tmp_path / "bag", lidar=True, camera=True)
    init = tmp_path / "init.yaml"
    init.write_text("T_cam_lidar: [[1, 0, 0], [0, 1, 0]]\n")
    out = tmp_path / "c.yaml"
    assert main(["calibrate", str(bag), "--init", str(init), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "init.yaml" in err and "T_cam_lidar" in err and "4x4" in err
    assert not out.exists()
    assert main(["calibrate", str(bag), "--out", str(out), "--frames", "a,b"]) == 2
    assert "--frames" in capsys.readouterr().err
    assert main(["calibrate", str(bag), "--out", str(out)]) == 2  # no tf_static, no --init
    err = capsys.readouterr().err
    assert "extrinsic" in err and "--init" in err and "T_cam_lidar" in err
    assert not out.exists()


# ------------------------------------------------------------------ map --calib


def test_map_calib_replaces_the_extrinsic_of_every_camera_frame(tmp_path):
    """The pipeline's camera and each camera frame carry the file's T_cam_lidar, and the
    image stamps move by its time offset (the reader's own extrinsic is the identity here)."""
    from mapweave.pipeline.agent import AgentPipeline
    from mapweave.types import CameraFrame, CameraModel

    T = perturbed(np.eye(4), 2.0, 0.05, seed=3)
    pipe = AgentPipeline(calibration=Calibration(T, 0.01), perception=False)
    cam = CameraModel(8, 6, np.eye(3), T_cam_lidar=np.eye(4))
    assert np.allclose(pipe._calibrated(cam).T_cam_lidar, T)
    assert np.allclose(cam.T_cam_lidar, np.eye(4))  # the reader's model is not changed

    class Reader:
        def messages(self, kinds):
            yield CameraFrame(1.0, np.zeros((6, 8, 3), np.uint8), cam)

    pipe.reader, pipe.label_images, pipe.mapping, pipe._perceive = Reader(), None, True, False
    (frame,) = list(pipe._messages())
    assert np.allclose(frame.camera.T_cam_lidar, T) and frame.stamp == pytest.approx(1.01)


def test_map_refuses_a_malformed_calib(tmp_path, capsys):
    from mapweave.cli import main

    bag = _bag(tmp_path / "bag", lidar=True, camera=True)
    bad = tmp_path / "calib.yaml"
    bad.write_text("T_cam_lidar: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]\n")
    assert main(["map", str(bag), "--out", str(tmp_path / "S"), "--calib", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "calib.yaml" in err and "T_cam_lidar" in err and "last row" in err
    assert not (tmp_path / "S").exists()
