"""learning/: projection, back-projection, sequence split, training ids (numpy only)."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.io.semantickitti import export_semantickitti
from mapweave.labels import builtin
from mapweave.learning.dataset import (
    IGNORE,
    class_ids,
    find_sequences,
    load_frames,
    split_sequences,
    to_training,
)
from mapweave.perception.range_projection import ProjectionSpec, backproject, pixel_labels, project

SPEC = ProjectionSpec(rows=16, cols=64)


def write_fake(root, n_seq=3, frames=2):
    """Sequences whose every point carries the label ``seq index + 1`` (garage8 ids 1..n)."""
    rng = np.random.default_rng(0)
    for s in range(n_seq):
        pts = [
            rng.uniform(-10, 10, (50, 3)).astype(np.float32) * [1, 1, 0.1] for _ in range(frames)
        ]
        export_semantickitti(
            root / "sequences" / f"{s:02d}",
            pts,
            [np.zeros(50)] * frames,
            np.repeat(np.eye(4)[None], frames, 0),
            [np.full(50, s + 1)] * frames,
            np.arange(frames) * 0.1,
            labelset="garage8",
        )
    return root


def test_projection_hand_values():
    # (10, 0, 0): elevation 0 -> row rint(0.5 * 15) = 8; azimuth 0 -> col 32 of 64
    pts = np.array([[10, 0, 0], [5, 0, 0], [0, 4, 0]], np.float32)
    p = project(pts, np.array([100, 200, 50.0]), SPEC)
    assert (p.row[0], p.col[0]) == (8, 32)
    assert p.winner[8, 32] == 1  # the nearer point of the shared pixel wins
    assert p.image[0, 8, 32] == pytest.approx(5 / 20)
    assert p.image[4, 8, 32] == pytest.approx(200 / 255)
    # (0, 4, 0): azimuth +pi/2 -> col floor(0.25 * 64) = 16
    assert p.col[2] == 16 and p.image[2, 8, 16] == pytest.approx(4 / 20)
    assert p.image[5].sum() == 2
    assert pixel_labels(p, np.array([3, 4, 5]))[8, 32] == 4


def test_backproject_fixes_bleeding():
    # A near object (class 0, 2 m) in pixel (8, 32); the wall behind it (class 1, 10 m) fills
    # the neighbouring pixels. The wall point hidden in the object's pixel must get class 1.
    pts = []
    for c in range(28, 37):
        az = np.pi * (1 - 2 * (c + 0.5) / 64)
        pts.append([10 * np.cos(az), 10 * np.sin(az), 0])
    pts.append([2, 0, 0])
    pts = np.array(pts, np.float32)
    p = project(pts, None, SPEC)
    probs = np.zeros((2, 16, 64), np.float32)
    probs[1] = 1.0
    probs[:, 8, 32] = [1.0, 0.0]
    hidden = 4  # the wall point at col 32, behind the object point
    assert p.col[hidden] == 32 and p.winner[8, 32] == len(pts) - 1
    out = backproject(probs, p)
    assert out.argmax(1)[hidden] == 1 and out.argmax(1)[-1] == 0
    np.testing.assert_allclose(out.sum(1), 1, atol=1e-6)


def test_training_ids_garage_and_semantickitti():
    g = builtin("garage8")
    assert class_ids(g) == [0, 1, 2, 3, 4, 5, 6]
    np.testing.assert_array_equal(to_training(np.array([0, 6, 7, 99]), g), [0, 6, IGNORE, IGNORE])
    sk = builtin("semantickitti")
    assert class_ids(sk) == list(range(1, 20))
    # raw 10 (car) -> learning id 1 -> channel 0; raw 0 (unlabeled) -> ignored
    np.testing.assert_array_equal(to_training(np.array([10, 0]), sk), [0, IGNORE])


def test_split_by_sequence_never_leaks(tmp_path):
    root = write_fake(tmp_path / "ds")
    seqs = find_sequences([root])
    train, val = split_sequences(seqs, ["01"])
    assert [s.name for s in val] == ["01"] and [s.name for s in train] == ["00", "02"]
    tr = load_frames(train, builtin("garage8"), SPEC)
    va = load_frames(val, builtin("garage8"), SPEC)
    # sequence 01's points are all labelled 2: none may reach the training targets
    assert 2 not in np.unique(tr.targets) and set(np.unique(va.targets)) == {IGNORE, 2}
    assert not {k.rsplit("/", 1)[0] for k in tr.keys} & {k.rsplit("/", 1)[0] for k in va.keys}
    assert len(tr.keys) == 4 and len(va.keys) == 2


def test_default_split_holds_out_last_sequence(tmp_path):
    train, val = split_sequences(find_sequences([write_fake(tmp_path / "ds")]))
    assert [s.key for s in val] == ["ds/02"]
    assert "ds/02" not in [s.key for s in train]


def test_split_errors(tmp_path):
    root = write_fake(tmp_path / "ds", n_seq=1)
    with pytest.raises(InputError, match="validation sequences"):
        split_sequences(find_sequences([root]), ["07"])
    with pytest.raises(InputError, match="at least one training"):
        split_sequences(find_sequences([root]))
    with pytest.raises(InputError, match="sequences/"):
        find_sequences([tmp_path])


def test_train_seg_cli_input_errors(tmp_path, capsys):
    from mapweave.cli import main

    out = str(tmp_path / "m.onnx")
    assert main(["train-seg", str(tmp_path), "--out", out]) == 2
    assert "no sequences/ folder" in capsys.readouterr().err
    root = str(write_fake(tmp_path / "ds", n_seq=2, frames=1))
    assert main(["train-seg", root, "--out", out, "--val", "09"]) == 2
    assert "validation sequences ['09'] not found" in capsys.readouterr().err
    assert main(["train-seg", root, "--out", out, "--cols", "100"]) == 2
    assert "multiple of 8" in capsys.readouterr().err


def test_projection_rows_from_the_sensor_and_outside_points():
    # three points at elevation 0 (eq. 1: row 8 of 16), one far below the FOV (-40 deg)
    pts = np.array([[10, 0, 0], [0, 10, 0], [-10, 0, 0], [5, 0, -4.2]], np.float32)
    p = project(pts, None, SPEC, rows=np.array([3, -1, 15, -1]))
    assert p.row.tolist() == [3, 8, 15, -1]  # a beam row where given, else eq. (1)
    assert p.winner[3, 32] == 0 and p.winner[15, 0] == 2
    assert p.near_row.tolist() == [3, 8, 15, 15]  # the point below the FOV: the bottom row
    probs = np.zeros((2, 16, 64), np.float32)
    probs[0] = 1.0
    probs[:, 15, 32] = [0.0, 1.0]  # the bottom row at azimuth 0 is class 1
    assert backproject(probs, p).argmax(1)[3] == 1  # not the top row's class
    with pytest.raises(InputError, match="rows for"):
        project(pts, None, SPEC, rows=np.zeros(3))
