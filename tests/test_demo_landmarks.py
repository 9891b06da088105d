"""Landmarks in the main job (issue 16 item 3): the landmark stage's OCR worker, and the quick
demo's landmark candidates checked against the simulator's ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import look_at
from mapweave.cli import main


def _sign_view(text: str, distance: float = 8.0):
    """A simulated 640 x 480 frame of the canyon's sign ``text`` from ``distance`` m in front
    of it, the camera pose, and LiDAR-like points on the sign's plate (map = world frame)."""
    from mapweave.sim.camera import AutoExposure, default_T_cam_lidar, pinhole, pixel_rays, render
    from mapweave.sim.scenarios import build_scene
    from mapweave.types import CameraFrame

    world = build_scene("urban-canyon", 0).world
    sign = next(s for s in world.signs if s["text"] == text)
    c, n = np.asarray(sign["position"], float), np.asarray(sign["facing"], float)
    cam = pinhole(640, 480, 80.0, default_T_cam_lidar())
    T_world_cam = look_at(c + distance * n + (0.0, 0.0, 1.0), c)
    r = render(world, cam, T_world_cam, pixel_rays(cam))
    frame = CameraFrame(10.0, AutoExposure().expose(r["radiance"], np.random.default_rng(0)), cam)
    side = np.cross([0.0, 0.0, 1.0], n)
    w, h = sign["size"]
    s, t = np.meshgrid(np.linspace(-w / 2, w / 2, 12), np.linspace(-h / 2, h / 2, 5))
    plate = c + s.reshape(-1, 1) * side + t.reshape(-1, 1) * np.array([0.0, 0.0, 1.0])
    return frame, cam, T_world_cam @ cam.T_cam_lidar, plate.astype(np.float32), c


@pytest.mark.parametrize("worker", [True, False])
def test_sign_read_in_the_worker_as_in_line(worker):
    """A shop sign (simulator render) read by the worker thread is placed as when read in
    line: right text, on the plate (simulator sign truth), in the keyframe's list."""
    from mapweave.config import MapweaveConfig
    from mapweave.perception.stage import LandmarkStage

    frame, cam, T_wl, plate, centre = _sign_view("CAFE LUNA")
    cfg = MapweaveConfig().landmarks
    cfg.ocr.det_min_side = 480  # the demo's setting: the text detector at the image's size
    cfg.ocr.threads = 1
    stage = LandmarkStage(cfg, worker=worker)
    sink: list = []
    stage.add_scan(9.9, plate, np.eye(4))
    stage.detect(frame, cam, 0, T_wl, sink)
    assert (stage._worker is not None) == worker
    stage.add_scan(16.5, plate, np.eye(4))  # closes the keyframe's support window
    found = stage.merged()
    assert [lm.text for lm in found] == ["CAFE LUNA"] and [lm.text for lm in sink] == ["CAFE LUNA"]
    assert np.linalg.norm(found[0].position - centre) < 0.3
    assert stage.images == 1 and stage.stage_wall["ocr"] > 0 and stage.stage_cpu["ocr"] > 0
    assert stage._worker is None  # merged() stopped the worker


@pytest.mark.slow
def test_quick_demo_landmark_candidates_are_true_overlaps(tmp_path):
    """``mapweave demo --quick`` (3 agents, 640 x 480 JPEG cameras, landmarks on): keyframes
    that share a landmark are candidates (``metrics.fusion.matching[*].semantic`` and
    ``candidates_by.landmarks`` > 0), and at least 90 % of them are true overlaps by the
    simulator's poses (``true_by``: keyframes within ``mission.overlap_m``; evaluation only).
    Measured: uav1 and uav2 share CAFE LUNA, 8 landmark candidates (2 per keyframe), all
    true overlaps."""
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    doc = json.loads((out / "summary.json").read_text())
    rows = doc["metrics"]["fusion"]["matching"]
    n = sum(r["candidates_by"]["landmarks"] for r in rows)
    true = sum(r["true_by"]["landmarks"] for r in rows)
    assert n > 0 and sum(r["semantic"] for r in rows) > 0, rows
    assert true >= 0.9 * n, rows
    work = tmp_path / ".demo.work"  # the demo's mission and sessions stay there
    lms = [json.loads(p.read_text()) for p in (work / "sessions").glob("*/landmarks.json")]
    signs = json.loads((work / "mission" / "signs.json").read_text())
    texts = {s["text"].replace(" ", "") for s in signs["signs"]}
    read = [lm["text"].replace(" ", "") for d in lms for lm in d["landmarks"]]
    assert read and all(t in texts for t in read), read  # every landmark names a real sign


def test_text_tracks_reuse_a_reading_near_its_line_only():
    """Hand-made tracks: a proposal within ``radius`` takes the reading, one farther away or
    much larger than the view it was read from does not; a new reading renews its track."""
    from mapweave.perception.text_tracks import TextTracks

    tr = TextTracks(radius=0.3, max_growth=1.5)
    assert tr.reading(np.zeros(3), 20.0) is None
    tr.add(np.array([10.0, 2.0, 3.0]), "MAIN ST", 0.97, 20.0)
    tr.add(np.array([10.0, 2.0, 3.5]), "1ST AVE", 0.95, 20.0)  # the other plate on the pole
    assert tr.reading(np.array([10.1, 2.0, 3.05]), 25.0) == ("MAIN ST", 0.97)
    assert tr.reading(np.array([10.0, 2.0, 3.45]), 25.0) == ("1ST AVE", 0.95)
    assert tr.reading(np.array([10.0, 2.5, 3.0]), 20.0) is None  # 0.5 m off
    assert tr.reading(np.array([10.0, 2.0, 3.0]), 31.0) is None  # 1.55x the height read at
    tr.add(np.array([10.05, 2.0, 3.0]), "MAIN ST.", 0.99, 31.0)
    assert len(tr.positions) == 2 and tr.reading(np.array([10.0, 2.0, 3.0]), 31.0)[0] == "MAIN ST."


def test_known_readings_replace_recognition_of_their_proposals():
    """rapidocr's detect-then-recognise path: with no known reading it reads the sign as the
    one-call pipeline does; a proposal with a known reading is not recognised again."""
    from mapweave.perception.ocr import RapidOcrRecognizer

    frame = _sign_view("CAFE LUNA")[0]
    ocr = RapidOcrRecognizer(det_min_side=480, threads=1, min_confidence=0.9)
    full = [r.text for r in ocr.read(frame.image)]
    split = [r.text for r in ocr.read(frame.image, known=lambda poly: None)]
    assert "CAFE LUNA" in full and sorted(split) == sorted(full)
    n = ocr.recognised
    assert n >= 1 and ocr.reused == 0
    given = ocr.read(frame.image, known=lambda poly: ("SEEN", 0.99))
    assert given and {r.text for r in given} == {"SEEN"}
    assert ocr.recognised == n and ocr.reused == len(given)


def test_jpeg_camera_mission_reads_back_as_frames(tmp_path):
    """A mission written with ``image_format="jpeg"`` holds CompressedImage frames on
    ``/camera/image_raw/compressed`` that read back at the camera's size, close to the raw
    mission's pixels (JPEG loss only); an unknown format is refused naming the field."""
    from mapweave.errors import InputError
    from mapweave.io import open_input
    from mapweave.sim.mission import MissionSpec
    from mapweave.sim.routes import simulate_routes

    route = [[(0, 0, 0.2), (0, 0, 4), (4, 0, 5)]]
    frames = {}
    for fmt in ("raw", "jpeg"):
        m = simulate_routes(tmp_path / fmt, route, 0.5, camera=(160, 120), image_format=fmt)
        r = open_input(m / "uav0" / "bag")
        frames[fmt] = [f.image for f in r.messages() if type(f).__name__ == "CameraFrame"]
        r.close()
    assert len(frames["jpeg"]) == len(frames["raw"]) >= 4
    assert all(im.shape == (120, 160, 3) for im in frames["jpeg"])
    diff = np.abs(np.stack(frames["jpeg"]).astype(int) - np.stack(frames["raw"]).astype(int))
    assert diff.mean() < 6.0
    with pytest.raises(InputError, match="camera_format"):
        MissionSpec(camera_format="tiff").validate()
