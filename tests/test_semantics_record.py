"""Issue 16: learned semantics by default, ground truth only on a flag, and every output says
which (``metrics.semantics`` in the session manifest and the summary.json of map, fuse and
demo; a banner in the terminal and the report when the classes are ground truth).

Inputs: the tiny two-drone mission of tests/missions.py (the simulator's Livox Mid-360 and
camera in the urban canyon, cityscapes19); ``sessions`` / ``fused`` are its agents mapped with
the label images on purpose (missions.mission_config), i.e. oracle sessions.
"""

from __future__ import annotations

import json
import shutil

import pytest

from mapweave.cli import main
from mapweave.pipeline.session import Session, combined_semantics


def _map(bag, out, *extra):
    argv = ["map", str(bag), "--out", str(out), "--no-perception", "--max-frames", "6", *extra]
    assert main(argv) == 0
    return Session.load(out)


def test_map_defaults_to_the_shipped_models_and_says_so(mission, tmp_path, capsys):
    """Defaults: the urban image segmenter (the label set the simulator's files name) and the
    shipped LiDAR model that fits a Mid-360 (urban_mid360): not an oracle, in the manifest,
    the summary and the terminal."""
    s = _map(mission / "uav0" / "bag", tmp_path / "S")
    want = {"image": "urban", "lidar": "urban_mid360", "oracle": False}
    assert s.manifest["metrics"]["semantics"] == want
    summary = json.loads((tmp_path / "S" / "summary.json").read_text())
    assert summary["metrics"]["semantics"] == want
    assert s.manifest["labelset"] == "cityscapes19"
    out = capsys.readouterr().out
    assert "semantics: learned (image urban, lidar urban_mid360)" in " ".join(out.split())
    assert "GROUND-TRUTH" not in out
    cfg = s.config_text()
    assert "source: onnx" in cfg and "source: labels" not in cfg


def test_ground_truth_only_on_the_flags_and_flagged_everywhere(mission, tmp_path, capsys):
    bag = mission / "uav0" / "bag"
    s = _map(bag, tmp_path / "S", "--image-seg", "labels", "--point-seg", "labels")
    want = {"image": "labels", "lidar": "labels", "oracle": True}
    assert s.manifest["metrics"]["semantics"] == want
    assert json.loads((tmp_path / "S" / "summary.json").read_text())["metrics"]["semantics"] == want
    assert "GROUND-TRUTH SEMANTICS" in capsys.readouterr().out
    # one of the two is enough to be an oracle
    s = _map(bag, tmp_path / "P", "--point-seg", "labels")
    assert s.manifest["metrics"]["semantics"] == {
        "image": "urban",
        "lidar": "labels",
        "oracle": True,
    }


def test_point_labels_come_from_the_files_beside_the_bag(mission, tmp_path, capsys):
    """The simulator's PointCloud2 has no label field: ``--point-seg labels`` takes
    ``labels.npz`` beside the bag; a copy of the bag alone has none, says so in the notes, and
    its map gets the camera's classes only (and is still recorded as asked: labels)."""
    bag = mission / "uav0" / "bag"
    with_truth = _map(bag, tmp_path / "T", "--point-seg", "labels", "--image-seg", "labels")
    alone = shutil.copytree(bag, tmp_path / "uav0" / "bag")
    without = _map(alone, tmp_path / "A", "--point-seg", "labels")
    assert not any("labels.npz" in n for n in with_truth.manifest["notes"])
    assert any("labels.npz" in n for n in without.manifest["notes"])
    # the camera alone labels fewer points than the LiDAR labels (every point)
    n_truth = with_truth.manifest["counts"]["labelled_points"]
    assert without.manifest["counts"]["labelled_points"] < 0.5 * n_truth


def test_bag_alone_defaults_to_cityscapes19_models(mission, tmp_path):
    """No simulator file names the label set: the models of cityscapes19 (the default)."""
    alone = shutil.copytree(mission / "uav0" / "bag", tmp_path / "uav0" / "bag")
    s = _map(alone, tmp_path / "S")
    assert s.manifest["metrics"]["semantics"]["image"] == "urban"
    assert s.manifest["labelset"] == "cityscapes19"


@pytest.mark.slow
def test_fused_run_combines_its_sessions_and_the_report_shows_the_banner(
    sessions, tmp_path, capsys
):
    from mapweave.report.render import write_report

    out = tmp_path / "F"
    assert main(["fuse", *map(str, sessions), "--out", str(out)]) == 0
    assert "GROUND-TRUTH SEMANTICS" in capsys.readouterr().out
    sem = json.loads((out / "summary.json").read_text())["metrics"]["semantics"]
    assert sem["oracle"] is True and sem["image"] == "labels" and sem["lidar"] == "none"
    assert set(sem["per_agent"]) == {"uav0", "uav1"}
    html = write_report(out).read_text()
    assert 'id="oracle-banner"' in html and "ground-truth semantics" in html


def test_report_of_a_learned_run_has_no_banner(tmp_path):
    from mapweave.report.render import write_report
    from mapweave.report.run_folder import new_summary, write_summary

    doc = new_summary("L", "cityscapes19")
    doc["metrics"]["semantics"] = {"image": "urban", "lidar": "urban", "oracle": False}
    write_summary(tmp_path, doc)
    assert "oracle-banner" not in write_report(tmp_path).read_text()


def test_combined_semantics_is_oracle_if_any_session_is():
    learned = {"image": "urban", "lidar": "urban_mid360", "oracle": False}
    oracle = {"image": "labels", "lidar": "none", "oracle": True}
    assert combined_semantics([learned, learned]) == learned
    mixed = combined_semantics([learned, oracle], ["a", "b"])
    assert mixed["oracle"] is True
    assert mixed["image"] == "labels, urban" and mixed["lidar"] == "none, urban_mid360"
    assert mixed["per_agent"] == {"a": learned, "b": oracle}
    old = combined_semantics([None, learned])  # a session without the record
    assert old["image"] == "unknown, urban" and old["oracle"] is False


def test_session_written_before_the_record_reads_its_config(sessions, tmp_path):
    """Older sessions lack ``metrics``: their config.yaml says where the classes came from
    (the ground-truth label images were the default then)."""
    old = shutil.copytree(sessions[0], tmp_path / "old")
    man = json.loads((old / "manifest.json").read_text())
    del man["metrics"]
    (old / "manifest.json").write_text(json.dumps(man))
    assert Session.load(old).semantics() == {"image": "labels", "lidar": "none", "oracle": True}


@pytest.mark.parametrize("flag", ["--image-seg", "--point-seg"])
def test_demo_takes_the_ground_truth_flags(flag, tmp_path, capsys):
    """``demo --image-seg/--point-seg`` are checked before any work (a bad value names the
    option, nothing is written)."""
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out), flag, "bogus"]) != 0
    assert flag in capsys.readouterr().err and not out.exists()
