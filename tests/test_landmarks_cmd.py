"""`mapweave landmarks SESSION [--json]` on a session written here (write_session)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapweave.cli import main
from mapweave.config import MapweaveConfig
from mapweave.pipeline.local_map import LocalMap
from mapweave.pipeline.session import write_session
from mapweave.types import Landmark, Trajectory

LANDMARKS = [
    Landmark(
        "text",
        "EXIT",
        np.array([1.5, -2.25, 0.5]),
        np.ones(4, np.float32) / 2,
        0.93,
        10.2,
        keyframe=3,
        observations=4,
        text="EXIT",
    ),
    Landmark(
        "object",
        "car",
        np.array([-4.0, 7.125, 0.0]),
        np.ones(4, np.float32) / 2,
        0.6,
        11.0,
        keyframe=5,
        observations=1,
    ),
]


@pytest.fixture
def session(tmp_path) -> Path:
    stamps = np.arange(3) * 0.1
    poses = np.repeat(np.eye(4)[None], 3, axis=0)
    poses[:, 0, 3] = stamps
    result = LocalMap(
        agent="uav7",
        input_path=tmp_path / "in",
        kind="test",
        trajectory=Trajectory(stamps, poses),
        keyframes=[],
        keyframe_frames=[],
        submaps=None,
        landmarks=LANDMARKS,
        diagnostics=[],
        timings={},
    )
    return write_session(tmp_path / "S", result, MapweaveConfig())


def test_json_lists_the_landmarks(session, capsys):
    assert main(["landmarks", str(session), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["agent"] == "uav7" and len(doc["landmarks"]) == 2
    text, car = doc["landmarks"]
    assert (text["kind"], text["text"], text["observations"], text["keyframe"]) == (
        "text",
        "EXIT",
        4,
        3,
    )
    assert text["position"] == [1.5, -2.25, 0.5] and text["confidence"] == pytest.approx(0.93)
    assert (car["kind"], car["label"], car["position"]) == ("object", "car", [-4.0, 7.125, 0.0])
    assert "descriptor" not in car


def test_table_lists_the_landmarks(session, capsys):
    assert main(["landmarks", str(session)]) == 0
    out = capsys.readouterr().out
    for word in ("EXIT", "car", "1.50, -2.25, 0.50", "-4.00, 7.12, 0.00", "0.93", "uav7"):
        assert word in out


def test_not_a_session_folder(tmp_path, capsys):
    assert main(["landmarks", str(tmp_path)]) != 0
    assert "not a session folder" in capsys.readouterr().err


def test_corrupt_landmarks_file(session, capsys):
    (session / "landmarks.json").write_text('{"format": "mapweave.landmarks", "format_')
    assert main(["landmarks", str(session)]) != 0
    err = capsys.readouterr().err
    assert "landmarks.json" in err and "not valid JSON" in err


def test_bad_landmark_field_is_named(session, capsys):
    doc = json.loads((session / "landmarks.json").read_text())
    doc["landmarks"][1]["confidence"] = 3.0
    (session / "landmarks.json").write_text(json.dumps(doc))
    assert main(["landmarks", str(session), "--json"]) != 0
    assert "landmarks[1].confidence" in capsys.readouterr().err


def test_missing_landmarks_file(session, capsys):
    (session / "landmarks.json").unlink()
    assert main(["landmarks", str(session)]) != 0
    assert "no landmarks.json" in capsys.readouterr().err
