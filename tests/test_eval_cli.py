"""``mapweave eval ...`` and ``mapweave report`` end to end on small hand-made files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mapweave.cli import main
from mapweave.geometry import make_pose
from mapweave.io.ply import write_ply
from mapweave.io.trajectory import write_tum
from mapweave.types import Trajectory


def _line(n, step, y=0.0):
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = step * np.arange(n)
    poses[:, 1, 3] = y
    poses[:, 2, 3] = np.sin(np.arange(n))  # not collinear, so Umeyama is defined
    return Trajectory(np.arange(n, dtype=float), poses)


def _json(capsys, argv):
    code = main(argv)
    out = capsys.readouterr().out
    assert code == 0, out
    return json.loads(out)


def test_eval_ate_json(tmp_path, capsys):
    ref = _line(20, 1.0)
    write_tum(tmp_path / "ref.tum", ref)
    write_tum(tmp_path / "est.tum", ref.transformed(make_pose(t=[3.0, 4.0, 0.0])))
    d = _json(
        capsys,
        [
            "eval",
            "ate",
            str(tmp_path / "ref.tum"),
            str(tmp_path / "est.tum"),
            "--align",
            "none",
            "--json",
        ],
    )
    assert d["rmse"] == pytest.approx(5.0)  # every pose 5 m off
    d = _json(
        capsys, ["eval", "ate", str(tmp_path / "ref.tum"), str(tmp_path / "est.tum"), "--json"]
    )
    assert d["rmse"] < 1e-9
    assert main(["eval", "ate", str(tmp_path / "ref.tum"), str(tmp_path / "est.tum")]) == 0
    assert "rmse" in capsys.readouterr().out


def test_eval_rpe_json(tmp_path, capsys):
    write_tum(tmp_path / "ref.tum", _line(11, 1.0))
    write_tum(tmp_path / "est.tum", _line(11, 1.1))
    d = _json(
        capsys,
        [
            "eval",
            "rpe",
            str(tmp_path / "ref.tum"),
            str(tmp_path / "est.tum"),
            "--delta",
            "2",
            "--json",
        ],
    )
    assert d["rmse"] == pytest.approx(0.2)
    assert d["count"] == 5


def test_eval_markers_json(tmp_path, capsys):
    rng = np.random.default_rng(0)
    known = {"A": [0.0, 0.0, 0.2], "B": [3.0, 4.0, 0.2], "C": [6.0, 0.0, 1.0]}
    pts = [np.c_[rng.uniform(-1, 7, 3000), rng.uniform(-1, 5, 3000), np.zeros(3000)]]
    inten = [rng.uniform(0, 50, 3000)]
    for p in known.values():
        pts.append(np.asarray(p) + np.c_[rng.uniform(-0.04, 0.04, (30, 2)), np.zeros(30)])
        inten.append(np.full(30, 240.0))
    pts, inten = np.vstack(pts), np.concatenate(inten)
    write_ply(
        tmp_path / "map.ply",
        {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "intensity": inten.astype(np.float32)},
    )
    (tmp_path / "markers.json").write_text(
        json.dumps(
            {
                "format_version": 1,
                "markers": [{"name": k, "position": v} for k, v in known.items()],
                "pairs": [["A", "B"]],
            }
        )
    )
    (tmp_path / "d.csv").write_text("name_a,name_b,distance_m\nA,B,5.2\nA,C,6.0\n")
    d = _json(
        capsys,
        [
            "eval",
            "markers",
            str(tmp_path / "map.ply"),
            "--markers",
            str(tmp_path / "markers.json"),
            "--json",
        ],
    )
    assert d["detected"] == 3
    assert d["pairs"][0]["truth_m"] == pytest.approx(5.0)
    assert d["pairs"][0]["absolute_error_m"] < 0.02
    d = _json(
        capsys,
        [
            "eval",
            "markers",
            str(tmp_path / "map.ply"),
            "--markers",
            str(tmp_path / "markers.json"),
            "--distances",
            str(tmp_path / "d.csv"),
            "--json",
        ],
    )
    ab = d["pairs"][0]
    assert ab["truth_m"] == 5.2
    assert ab["absolute_error_m"] == pytest.approx(0.2, abs=0.02)
    assert ab["relative_error_pct"] == pytest.approx(0.2 / 5.2 * 100, abs=0.4)


def test_eval_map_quality_json(tmp_path, capsys):
    rng = np.random.default_rng(1)
    n, sigma = 8000, 0.01
    pts = np.c_[rng.uniform(0, 5, n), rng.uniform(0, 5, n), rng.normal(0, sigma, n)]
    np.savez(tmp_path / "plane.npz", points=pts)
    d = _json(
        capsys, ["eval", "map-quality", str(tmp_path / "plane.npz"), "--voxels", "none", "--json"]
    )
    assert d["results"][0]["mpv"] == pytest.approx(1.6467 * sigma, rel=0.08)


def test_eval_miou_json(tmp_path, capsys):
    np.save(tmp_path / "gt.npy", np.array([0, 0, 0, 1, 1, 2]))
    np.save(tmp_path / "pred.npy", np.array([0, 0, 1, 1, 2, 2]))
    d = _json(
        capsys,
        [
            "eval",
            "miou",
            str(tmp_path / "gt.npy"),
            str(tmp_path / "pred.npy"),
            "--labelset",
            "garage8",
            "--no-raw",
            "--json",
        ],
    )
    assert d["miou"] == pytest.approx(0.5)  # IoUs 2/3, 1/3, 1/2 (hand-computed)


def test_eval_missing_file_is_a_clean_error(tmp_path, capsys):
    code = main(["eval", "ate", str(tmp_path / "nope.tum"), str(tmp_path / "nope2.tum")])
    assert code == 2
    assert "nope.tum" in capsys.readouterr().err


def test_report_command_prints_the_path(tmp_path, capsys):
    from mapweave.report.run_folder import new_summary, write_summary

    write_summary(tmp_path / "run", new_summary("cli"))
    assert main(["report", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out.strip()
    assert out.endswith("report.html")
    assert (tmp_path / "run" / "report.html").is_file()
