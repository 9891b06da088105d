"""Bad input files and settings (issue 15): each is refused with exit 2 and one line naming the
file and the field, never a traceback, and nothing of the user's is changed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapweave.cli import main
from mapweave.errors import InputError


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``mapweave ARGV`` run in-process."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out
    return code, out, err


def tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its bytes (to show that nothing was changed)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture
def session(tmp_path) -> Path:
    """A small hand-made session folder (2 keyframes, 2 submaps, map.npz)."""
    from mapweave.config import MapweaveConfig
    from mapweave.pipeline.session import write_session
    from test_session import _result

    return write_session(tmp_path / "s", _result(tmp_path), MapweaveConfig())


def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def corrupt_member(path: Path) -> None:
    """Flip bytes inside the first member's data: the central directory stays intact."""
    data = bytearray(path.read_bytes())
    for i in range(60, 90):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


# -- defect 4: truncated / corrupt .npz ---------------------------------------------------------


@pytest.mark.parametrize("damage", [truncate, corrupt_member])
def test_load_npz_damaged_archive_is_input_error(tmp_path, damage):
    from mapweave.io.npzfile import load_npz

    f = tmp_path / "a.npz"
    np.savez_compressed(f, points=np.random.default_rng(0).random((500, 3)))
    damage(f)
    with pytest.raises(InputError, match="truncated or corrupt") as e:
        load_npz(f, what="keyframe cloud")
    assert e.value.path == f


def test_load_npz_missing_array_and_dtype(tmp_path):
    from mapweave.io.npzfile import load_npz

    f = tmp_path / "a.npz"
    np.savez(f, points=np.array(["a", "b"]))
    with pytest.raises(InputError, match="lacks the array") as e:
        load_npz(f, required=("points", "stamp"))
    assert e.value.field == "stamp"
    with pytest.raises(InputError, match="dtype") as e:
        load_npz(f, dtypes={"points": "number"})
    assert e.value.field == "points"
    assert load_npz(f)["points"].tolist() == ["a", "b"]  # the good case


@pytest.mark.parametrize(
    "name, argv",
    [
        ("keyframes/000001.npz", ["fuse", "{s}", "--out", "{tmp}/fused"]),
        ("submaps/000000.npz", ["fuse", "{s}", "--out", "{tmp}/fused"]),
        ("map.npz", ["report", "{s}"]),
        ("map.npz", ["eval", "map-quality", "{s}/map.npz"]),
        ("map.npz", ["register", "{s}/map.npz", "{s}/map.npz"]),
    ],
)
def test_truncated_npz_cli(session, tmp_path, capsys, name, argv):
    truncate(session / name)
    before = tree(session)
    argv = [a.format(s=session, tmp=tmp_path) for a in argv]
    code, _, err = run(argv, capsys)
    assert code == 2, err
    assert f"{session / name}" in err and "truncated or corrupt" in err
    assert tree(session) == before
    assert not (tmp_path / "fused").exists()


def test_truncated_keyframe_cloud_session_api(session):
    """What ``ui`` reads (Session.keyframe_cloud) and a good cloud still loads."""
    from mapweave.pipeline.session import Session

    s = Session.load(session)
    assert len(s.keyframe_cloud(0)["points"]) == 3
    truncate(session / "keyframes" / "000000.npz")
    with pytest.raises(InputError, match="keyframe cloud"):
        s.keyframe_cloud(0)


def test_global_map_truncated(tmp_path):
    from mapweave.fusion.em_fusion import EMVoxelFusion
    from mapweave.fusion.global_map import GlobalMap

    (tmp_path / "global_map.npz").write_bytes(b"PK\x03\x04 cut")
    with pytest.raises(InputError, match="global map") as e:
        GlobalMap.load(tmp_path, EMVoxelFusion(voxel=0.2))
    assert e.value.path == tmp_path / "global_map.npz"


# -- defect 16: session manifest paths and missing files ----------------------------------------


def _edit_manifest(session: Path, edit) -> None:
    f = session / "manifest.json"
    doc = json.loads(f.read_text())
    edit(doc)
    f.write_text(json.dumps(doc))


@pytest.mark.parametrize(
    "bad", ["../../../../etc/passwd", "/etc/passwd", "keyframes/../../outside.npz", 7]
)
def test_manifest_path_outside_session_refused(session, tmp_path, capsys, bad):
    (tmp_path / "outside.npz").write_bytes(b"")
    _edit_manifest(session, lambda d: d["keyframes"][0].update(cloud=bad))
    for argv in (["info", session], ["fuse", session, "--out", tmp_path / "fused"]):
        code, _, err = run(argv, capsys)
        assert code == 2, err
        assert "manifest.json [keyframes[0].cloud]" in err
        assert ("expected a file name" if bad == 7 else "leaves the session") in err
    assert not (tmp_path / "fused").exists()


def test_manifest_symlink_out_of_session_refused(session, tmp_path, capsys):
    (tmp_path / "secret.npz").write_bytes(b"x")
    (session / "keyframes" / "link.npz").symlink_to(tmp_path / "secret.npz")
    _edit_manifest(session, lambda d: d["keyframes"][1].update(submap="keyframes/link.npz"))
    code, _, err = run(["info", session], capsys)
    assert code == 2 and "[keyframes[1].submap]" in err


def test_info_names_missing_submap(session, capsys):
    code, out, err = run(["info", session], capsys)
    assert code == 0 and "(1 missing)" not in out  # the good case
    (session / "submaps" / "000001.npz").unlink()
    before = tree(session)
    code, out, err = run(["info", session], capsys)
    assert code == 2
    assert "submaps/000001.npz" in err and "missing" in err and "manifest.json" in err
    assert "2 (1 missing)" in out
    code, out, err = run(["info", session, "--json"], capsys)
    assert code == 2 and json.loads(out)["missing_files"] == ["submaps/000001.npz"]
    assert tree(session) == before


# -- defect 18: future format versions -------------------------------------------------------


def test_check_format_version():
    from mapweave.io.versions import check_format_version

    assert check_format_version(1, 1, path="f.json") == 1
    with pytest.raises(InputError, match="99 is newer than this mapweave.*newest supported: 1"):
        check_format_version(99, 1, path="f.json")
    for bad in ("x", None, 1.5, [1]):
        with pytest.raises(InputError, match="no valid format_version"):
            check_format_version(bad, 1, path="f.json")


def test_future_versions_refused_everywhere(session, tmp_path, capsys):
    _edit_manifest(session, lambda d: d.update(format_version=99))
    code, _, err = run(["info", session], capsys)
    assert code == 2 and "manifest.json [format_version]" in err and "99" in err

    doc = json.loads((session / "landmarks.json").read_text())
    doc["format_version"] = 7
    (session / "landmarks.json").write_text(json.dumps(doc))
    from mapweave.perception.landmarks import load_landmarks

    with pytest.raises(InputError, match="newer") as e:
        load_landmarks(session / "landmarks.json")
    assert e.value.field == "format_version"

    summary = json.loads((session / "summary.json").read_text())
    summary["format_version"] = 2
    (session / "summary.json").write_text(json.dumps(summary))
    code, _, err = run(["report", session], capsys)
    assert code == 2 and "summary.json [format_version]" in err and "newest supported: 1" in err


def test_future_npz_versions_refused(session):
    from mapweave.mapping.storage import load_map

    f = session / "submaps" / "000000.npz"
    data = dict(np.load(f))
    data["format_version"] = np.array(3)
    np.savez(f, **data)
    with pytest.raises(InputError, match="3 is newer") as e:
        load_map(f)
    assert e.value.field == "format_version"


def test_markers_future_version(tmp_path, capsys):
    f = tmp_path / "markers.json"
    f.write_text(json.dumps({"format_version": 99, "markers": []}))
    from mapweave.eval.files import read_markers_json

    with pytest.raises(InputError, match="99 is newer") as e:
        read_markers_json(f)
    assert e.value.field == "format_version"
    f.write_text(json.dumps({"markers": [{"name": "A", "position": [1, 2, 3]}]}))
    assert read_markers_json(f)[0]["A"].tolist() == [1, 2, 3]  # no version: read as current


# -- defect 15: physical settings bounded -----------------------------------------------------


@pytest.mark.parametrize("value", ["1e308", "0", "-0.2", "nan", "inf", "abc", "1e-9", ".inf"])
def test_env_voxel_size_out_of_range(value, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MAPWEAVE__MAPPING__VOXEL_SIZE", value)
    code, out, err = run(["config", "dump"], capsys)
    assert code == 2 and out == ""
    assert "mapping.voxel_size" in err and "MAPWEAVE__MAPPING__VOXEL_SIZE" in err
    assert "allowed [0.01, 10] m" in err


def test_yaml_and_overrides_out_of_range(tmp_path, capsys):
    from mapweave.config import load_config
    from mapweave.errors import ConfigError

    f = tmp_path / "c.yaml"
    f.write_text("mapping:\n  voxel_size: 1.0e+308\nodometry:\n  max_range: .nan\n")
    code, _, err = run(["--config", f, "config", "dump"], capsys)
    assert code == 2 and f"{f}" in err
    assert "mapping.voxel_size" in err and "odometry.max_range" in err and "finite" in err
    with pytest.raises(ConfigError, match=r"localization.particles = 0: .*allowed \[10, "):
        load_config(overrides={"localization": {"particles": 0}})
    with pytest.raises(ConfigError, match=r"odometry.gravity .*allowed \(0, 100\] m/s\^2"):
        load_config(environ={"MAPWEAVE__ODOMETRY__GRAVITY": "-9.81"})
    with pytest.raises(ConfigError, match="motion_noise"):
        load_config(overrides={"localization": {"motion_noise": [0.1, 0.1, float("inf"), 0]}})


def test_defaults_are_valid_and_every_number_bounded(capsys):
    """MapweaveConfig() validates, `config dump` works, and every int/float setting has both
    a lower and an upper bound (so no setting accepts 1e308)."""
    import annotated_types as at

    from mapweave.config import MapweaveConfig, Section, load_config

    cfg = MapweaveConfig()
    code, out, _ = run(["config", "dump"], capsys)
    assert code == 0 and "voxel_size: 0.2" in out
    assert load_config(environ={}).model_dump() == cfg.model_dump()

    unbounded = []

    def walk(model, prefix=""):
        for name, f in model.model_fields.items():
            if isinstance(f.annotation, type) and issubclass(f.annotation, Section):
                walk(f.annotation, prefix + name + ".")
            elif f.annotation in (int, float):
                lo = any(isinstance(m, (at.Gt, at.Ge)) for m in f.metadata)
                hi = any(isinstance(m, (at.Lt, at.Le)) for m in f.metadata)
                if not (lo and hi):
                    unbounded.append(prefix + name)

    walk(MapweaveConfig)
    assert unbounded == []


# -- defect 11: NaN in clouds and markers -------------------------------------------------------


def _nan_pcd(path: Path, field: str = "x") -> None:
    rows = [[x, y, 0.0, 250.0] for x in range(5) for y in range(5)]
    rows[7][{"x": 0, "intensity": 3}[field]] = float("nan")
    head = (
        "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {len(rows)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(rows)}\nDATA ascii\n"
    )
    path.write_text(head + "".join(" ".join(str(v) for v in r) + "\n" for r in rows))


def _markers(path: Path, position=(1.0, 1.0, 0.0)) -> None:
    doc = {"format_version": 1, "markers": [{"name": "M1", "position": list(position)}]}
    path.write_text(json.dumps(doc))


def test_nan_cloud_map_quality(tmp_path, capsys):
    _nan_pcd(tmp_path / "n.pcd")
    code, _, err = run(["eval", "map-quality", tmp_path / "n.pcd"], capsys)
    assert code == 2 and "n.pcd" in err and "NaN" in err and "point 7" in err
    assert "9223372036854775" not in err
    from mapweave.eval.map_quality import map_quality

    with pytest.raises(InputError, match="NaN or infinite"):
        map_quality(np.array([[0.0, 0, 0], [np.nan, 0, 0]]))


@pytest.mark.parametrize("field", ["x", "intensity"])
def test_nan_cloud_eval_markers(tmp_path, capsys, field):
    _nan_pcd(tmp_path / "n.pcd", field)
    _markers(tmp_path / "markers.json")
    code, _, err = run(
        ["eval", "markers", tmp_path / "n.pcd", "--markers", tmp_path / "markers.json"], capsys
    )
    assert code == 2 and "n.pcd" in err and "NaN" in err


def test_nan_marker_position(tmp_path, capsys):
    from mapweave.io.pcd import write_pcd

    pts = np.random.default_rng(0).random((50, 3)).astype(np.float32)
    write_pcd(tmp_path / "c.pcd", {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2],
                                   "intensity": np.full(50, 255, np.float32)})  # fmt: skip
    _markers(tmp_path / "markers.json", (float("nan"), 1.0, 0.0))
    argv = ["eval", "markers", tmp_path / "c.pcd", "--markers", tmp_path / "markers.json"]
    code, _, err = run(argv, capsys)
    assert code == 2 and "markers.json [markers[0].position]" in err and "not finite" in err


def test_nan_prior_map_localize(tmp_path):
    from mapweave.localization.prior import read_labelled_cloud

    _nan_pcd(tmp_path / "m.pcd")
    with pytest.raises(InputError, match="NaN") as e:
        read_labelled_cloud(tmp_path / "m.pcd", need_labels=False)
    assert e.value.path == tmp_path / "m.pcd"


# -- defect 8: localize accepts mapweave's own fused map (unlabelled voxels are -1) -----------


def _fused_like_map(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A map.ply as ``fuse`` writes it: float32 x, y, z and int32 label, -1 = no class."""
    from mapweave.io.ply import write_ply

    g = np.arange(-5, 5, 0.25)
    gx, gy = np.meshgrid(g, g)
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    wall = np.column_stack([np.full(gx.size, 5.0), gx.ravel(), (gy.ravel() + 5) / 4])
    pts = np.concatenate([ground, wall]).astype(np.float32)
    labels = np.concatenate([np.full(len(ground), 3), np.full(len(wall), -1)]).astype(np.int32)
    write_ply(path, {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "label": labels})
    return pts, labels


def test_fused_map_with_unlabelled_voxels_is_a_prior_map(tmp_path):
    from mapweave.localization.prior import prior_grid, read_labelled_cloud

    pts0, lab0 = _fused_like_map(tmp_path / "map.ply")
    for need in (True, False):
        pts, labels = read_labelled_cloud(tmp_path / "map.ply", need_labels=need)
        assert len(pts) == len(pts0)
        assert (labels == (lab0 if need else 0)).all()  # -1 kept (semantic), ignored (range)
        grid = prior_grid(pts, labels, cell=0.25, dz=0.1)
        assert int(np.count_nonzero(grid.masks)) > 0
    from mapweave.io.ply import write_ply

    write_ply(tmp_path / "bad.ply", {"x": pts0[:3, 0], "y": pts0[:3, 1], "z": pts0[:3, 2],
                                     "label": np.array([1, -2, 0], np.int32)})  # fmt: skip
    with pytest.raises(InputError, match="-1 \\(unlabelled\\), found -2") as e:
        read_labelled_cloud(tmp_path / "bad.ply")
    assert e.value.field == "label"


@pytest.mark.parametrize("mode", ["range", "semantic"])
def test_localize_cli_on_fused_map(tmp_path, capsys, mode):
    """`localize MAP.ply SCANS --mode range|semantic` runs on a map with -1 labels."""
    from mapweave.io.ply import write_ply

    pts, labels = _fused_like_map(tmp_path / "map.ply")
    scans = tmp_path / "scans"
    scans.mkdir()
    for k in range(2):
        shifted = pts - np.array([0.1 * k, 0.0, 0.45], np.float32)
        fields = dict(zip("xyz", shifted.T, strict=True), label=np.maximum(labels, 0))
        write_ply(scans / f"{k:06d}.ply", fields)
    # semantic: the scans' own label field (--segmenter labels); the learned default needs the
    # map's label set, which a bare PLY does not give (its refusal is tested with localize)
    seg = ["--segmenter", "labels"] if mode == "semantic" else []
    code, _, err = run(["localize", tmp_path / "map.ply", scans, "--mode", mode, *seg,
                        "--particles", "200", "--max-scans", "2"], capsys)  # fmt: skip
    assert code == 0, err


# -- defect 14: eval miou label files ---------------------------------------------------------


def _labels(path: Path, n: int, extra: bytes = b"") -> None:
    path.write_bytes(np.arange(n, dtype=np.uint32).__mod__(5).astype("<u4").tobytes() + extra)


@pytest.mark.parametrize("bad", ["gt.label", "pred.label"])
def test_miou_label_size_not_multiple_of_4(tmp_path, capsys, bad):
    _labels(tmp_path / "gt.label", 100)
    _labels(tmp_path / "pred.label", 100)
    code, _, err = run(["eval", "miou", tmp_path / "gt.label", tmp_path / "pred.label"], capsys)
    assert code == 0, err  # the good case
    with (tmp_path / bad).open("ab") as f:
        f.write(b"\0\0")
    code, _, err = run(["eval", "miou", tmp_path / "gt.label", tmp_path / "pred.label"], capsys)
    assert code == 2 and f"{tmp_path / bad}" in err and "multiple of 4" in err


def test_miou_length_mismatch_names_the_prediction(tmp_path, capsys):
    for folder, n in (("gt", 100), ("pred", 90)):
        (tmp_path / folder).mkdir()
        _labels(tmp_path / folder / "000000.label", 100)
        _labels(tmp_path / folder / "000001.label", n)
    code, _, err = run(["eval", "miou", tmp_path / "gt", tmp_path / "pred"], capsys)
    assert code == 2
    assert f"{tmp_path / 'pred' / '000001.label'}:" in err
    assert "90 predicted labels but 100 ground-truth labels" in err


# -- defect 21: info on a KITTI sequence with a truncated scan ---------------------------------


def _kitti_seq(folder: Path, n: int = 4) -> Path:
    (folder / "velodyne").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        pts = np.column_stack([rng.uniform(-20, 20, (500, 3)), rng.random(500)]).astype("<f4")
        pts.tofile(folder / "velodyne" / f"{i:06d}.bin")
    return folder


def test_info_names_truncated_scan(tmp_path, capsys):
    seq = _kitti_seq(tmp_path / "seq")
    code, out, _ = run(["info", seq, "--json"], capsys)
    assert code == 0 and "truncated" not in json.dumps(json.loads(out)["notes"])
    with (seq / "velodyne" / "000003.bin").open("ab") as f:
        f.write(b"\0\0\0")
    code, out, err = run(["info", seq], capsys)
    assert code == 0
    assert "000003.bin: truncated: 8003 bytes is not a multiple of 16" in " ".join(out.split())
    code, out, _ = run(["info", seq, "--json"], capsys)
    doc = json.loads(out)
    assert "velodyne/000003.bin: truncated: 8003 bytes is not a multiple of 16" in doc["notes"]
    assert doc["streams"][0]["usable"] is False and "1 truncated" in doc["streams"][0]["note"]


# -- defect 17: a poses.txt shorter than the scan list ------------------------------------------


def test_short_ground_truth_is_warned_and_the_note_names_the_reference(caplog):
    from mapweave.eval.trajectory import ate
    from mapweave.types import Trajectory

    poses = np.tile(np.eye(4), (6, 1, 1))
    poses[:, 0, 3] = np.arange(6)
    poses[:, 1, 3] = np.sin(np.arange(6))
    est = Trajectory(np.arange(6) * 0.1, poses)
    with pytest.raises(InputError) as e:
        ate(Trajectory(est.stamps[:1], poses[:1]), est)
    msg = e.value.bare_message
    assert "reference (1 poses)" in msg and "estimate (6 poses)" in msg
    assert "the reference is too short" in msg and ": :" not in str(e.value)


def test_short_poses_file_cli(tmp_path, capsys):
    seq = _kitti_seq(tmp_path / "seq", 6)
    (seq / "calib.txt").write_text("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    (seq / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    code, out, err = run(["odometry", seq, "--out", tmp_path / "t.tum"], capsys)
    text = " ".join((out + err).split())
    assert code == 0, text
    # The log wraps at the console width wherever the tmp path's length puts the break (even
    # between "poses.txt" and its colon): compare without any whitespace.
    assert "poses.txt:1posesfor6scans" in "".join(text.split())
    assert ": :" not in text and "reference (1 poses)" in text


# -- defect 10: --point-seg labels on a SemanticKITTI sequence --------------------------------


def test_label_source_maps_raw_semantickitti_ids():
    from mapweave.labels import load_labelset
    from mapweave.perception.point_segmenter import LabelPointSource
    from mapweave.types import Scan

    ls = load_labelset("semantickitti")
    src = LabelPointSource(sorted(ls.valid_ids), confidence=0.9, raw_map=ls)
    raw = np.array([10, 40, 70, 0, 1])  # car, road, vegetation, unlabeled, outlier
    probs = src.probabilities(Scan(0.0, np.zeros((5, 3), np.float32), labels=raw))
    ids = np.asarray(src.class_ids)[probs.argmax(axis=1)]
    assert ids[:3].tolist() == [ls.learning_map[10], ls.learning_map[40], ls.learning_map[70]]
    assert np.allclose(probs[3:], 1 / len(src.class_ids))  # ignored ids: no evidence


@pytest.mark.realdata
def test_map_semantickitti_point_labels(semantickitti_seq, tmp_path, capsys):
    out = tmp_path / "s"
    argv = ["map", semantickitti_seq, "--out", out, "--point-seg", "labels", "--max-frames", "1"]
    code, stdout, err = run(argv, capsys)
    text = " ".join((stdout + err).split())
    assert code == 0, text
    assert "occupancy only" not in text and "no classes" not in text
    man = json.loads((out / "manifest.json").read_text())
    assert man["labelset"] == "semantickitti" and man["counts"]["labelled_points"] > 0
    assert "label_map: semantickitti" in (out / "config.yaml").read_text()
    labels = np.load(out / "map.npz")["label"]
    assert set(np.unique(labels).tolist()) <= set(range(1, 20))  # training ids, not raw
    assert len(np.unique(labels)) > 3


# -- the sweep's other bad inputs of eval / localize / odometry --------------------------------


@pytest.mark.parametrize(
    "option, value, field",
    [
        ("--threshold", "nan", "threshold"),
        ("--cluster-radius", "0", "cluster_radius"),
        ("--min-points", "0", "min_points"),
        ("--max-distance", "-1", "max_distance"),
    ],
)
def test_eval_markers_bad_parameters(tmp_path, capsys, option, value, field):
    from mapweave.io.pcd import write_pcd

    pts = np.random.default_rng(0).random((50, 3)).astype(np.float32)
    fields = dict(zip("xyz", pts.T, strict=True), intensity=np.full(50, 255, np.float32))
    write_pcd(tmp_path / "c.pcd", fields)
    _markers(tmp_path / "markers.json")
    argv = ["eval", "markers", tmp_path / "c.pcd", "--markers", tmp_path / "markers.json"]
    assert run(argv, capsys)[0] == 0  # the good case
    code, _, err = run([*argv, option, value], capsys)
    assert code == 2 and f"[{field}]" in err and value in err


@pytest.mark.parametrize(
    "points, argv, expect",
    [
        (np.zeros((0, 3)), [], "non-empty"),
        (np.random.default_rng(0).random((100, 3)) * 1e30, [], "too large"),
        (np.random.default_rng(0).random((100, 3)), ["--voxels", "nan"], "[voxels]"),
        (np.random.default_rng(0).random((100, 3)), ["--radius", "0"], "[radius]"),
    ],
)
def test_eval_map_quality_bad_clouds(tmp_path, capsys, points, argv, expect):
    np.savez(tmp_path / "c.npz", points=points)
    code, _, err = run(["eval", "map-quality", tmp_path / "c.npz", *argv], capsys)
    assert code == 2 and f"{tmp_path / 'c.npz'}" in err and expect in err


def test_eval_map_quality_npz_without_points(tmp_path, capsys):
    np.savez(tmp_path / "c.npz", xyz=np.zeros((5, 3)))
    code, _, err = run(["eval", "map-quality", tmp_path / "c.npz"], capsys)
    assert code == 2 and "c.npz [points]" in err and "'points'" in err


def test_eval_miou_empty_label_files(tmp_path, capsys):
    (tmp_path / "g.label").write_bytes(b"")
    _labels(tmp_path / "p.label", 10)
    code, _, err = run(["eval", "miou", tmp_path / "g.label", tmp_path / "p.label"], capsys)
    assert code == 2 and f"{tmp_path / 'g.label'}" in err and "empty" in err


def test_eval_rpe_delta_nan(tmp_path, capsys):
    from mapweave.io.trajectory import write_tum
    from mapweave.types import Trajectory

    poses = np.tile(np.eye(4), (10, 1, 1))
    poses[:, 0, 3] = np.arange(10)
    write_tum(tmp_path / "t.tum", Trajectory(np.arange(10.0), poses))
    code, _, err = run(
        ["eval", "rpe", tmp_path / "t.tum", tmp_path / "t.tum", "--delta", "nan"], capsys
    )
    assert code == 2 and "[delta]" in err


def test_times_nan_and_localize_max_scans(tmp_path, capsys):
    from mapweave.io.kitti import read_times

    (tmp_path / "times.txt").write_text("0\n0.1\nnan\n0.3\n")
    with pytest.raises(InputError, match="not a timestamp: 'nan'") as e:
        read_times(tmp_path / "times.txt")
    assert e.value.field == "line 3"
    _fused_like_map(tmp_path / "map.ply")
    code, _, err = run(["localize", tmp_path / "map.ply", tmp_path, "--max-scans", "-1"], capsys)
    assert code == 2 and "--max-scans" in err


def test_map_image_seg_missing_model_refused_before_work(tmp_path, capsys):
    seq = _kitti_seq(tmp_path / "seq", 2)
    argv = ["map", seq, "--no-perception", "--out", tmp_path / "s"]
    code, _, err = run([*argv, "--image-seg", tmp_path / "nope.onnx"], capsys)
    assert code == 2 and f"{tmp_path / 'nope.onnx'} [--image-seg]" in err
    assert not (tmp_path / "s").exists()


def test_future_versions_of_npz_members_and_label_sets(session, tmp_path):
    from mapweave.io.npzfile import load_npz
    from mapweave.labels import load_labelset
    from mapweave.pipeline.session import Session

    f = session / "keyframes" / "000000.npz"
    data = dict(np.load(f))
    data["format_version"] = np.array(2)
    np.savez(f, **data)
    with pytest.raises(InputError, match="2 is newer") as e:
        Session.load(session).keyframe_cloud(0)
    assert e.value.path == f and e.value.field == "format_version"
    assert "points" in load_npz(f)  # without newest_version: not checked

    (tmp_path / "ls.yaml").write_text("format_version: 5\nclasses:\n  - [0, a, [0, 0, 0]]\n")
    with pytest.raises(InputError, match="5 is newer"):
        load_labelset(tmp_path / "ls.yaml")
    (tmp_path / "ls.yaml").write_text("format_version: 1\nclasses:\n  - [0, a, [0, 0, 0]]\n")
    assert load_labelset(tmp_path / "ls.yaml").names == ("a",)


@pytest.mark.parametrize(
    "argv, expect",
    [
        (["simulate", "--quick", "--agents", "0"], "sim.agents = 0"),
        (["simulate", "--quick", "--agents", "100000"], "allowed [1, 64]"),
        (["simulate", "--quick", "--duration", "nan"], "sim.duration = nan"),
        (["simulate", "--quick", "--duration", "inf"], "sim.duration = inf"),
        (["simulate", "--quick", "--workers", "0"], "--workers"),
        (["demo", "--quick", "--duration", "-5"], "sim.duration = -5"),
        (["demo", "--quick", "--agents", "0"], "sim.agents = 0"),
    ],
)
def test_simulator_options_bounded_before_any_work(tmp_path, capsys, argv, expect):
    """The simulator's command-line settings get the configuration's bounds (a NaN duration
    gave a traceback, --agents 100000 or a negative demo duration ran on)."""
    code, _, err = run([*argv, "--out", tmp_path / "m"], capsys)
    assert code == 2 and expect in err
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- agent names
@pytest.mark.parametrize(
    "name", ["../../evil", "a/b", "", ".hidden", "..", "-x", "x" * 17, "ü" * 9]
)
def test_agent_names_that_are_not_one_plain_file_name_are_refused(name):
    """An agent name becomes ``agents/NAME/`` and ``messages/NAME.mwmp`` and a 16-byte message
    id: ``map --agent ../../evil`` wrote trajectory files beside the session."""
    from mapweave.fusion.messages import check_agent_name
    from mapweave.pipeline.agent import AgentPipeline

    with pytest.raises(InputError, match="agent name") as e:
        AgentPipeline(agent=name)
    assert e.value.field == "agent"
    assert check_agent_name("uav-0.b_1") == "uav-0.b_1" and check_agent_name("ü" * 8)


def test_map_agent_escaping_writes_nothing(tmp_path, capsys):
    seq = tmp_path / "seq"
    seq.mkdir()
    code, _, err = run(["map", seq, "--out", tmp_path / "S", "--agent", "../../evil"], capsys)
    assert code == 2 and "../../evil" in err and "agent" in err
    assert [p.name for p in tmp_path.iterdir()] == ["seq"]


def test_session_manifest_agent_must_be_a_plain_name(session, capsys):
    f = session / "manifest.json"
    doc = json.loads(f.read_text())
    doc["agent"] = "../../evil"
    f.write_text(json.dumps(doc))
    code, _, err = run(["fuse", session, "--out", session.parent / "F"], capsys)
    assert code == 2 and "manifest.json" in err and "[agent]" in err
    assert not (session.parent / "F").exists() and not (session.parent.parent / "evil").exists()


@pytest.mark.parametrize(
    ("name", "want"),
    [("my recording/2024", "2024"), ("a b:c", "a_b_c"), (".x", "x"), ("y" * 40, "y" * 16)],
)
def test_agent_name_from_an_input_path_is_made_valid(tmp_path, name, want):
    from mapweave.pipeline.agent import agent_name

    assert agent_name(Path(tmp_path) / name) == want
    assert agent_name(Path("/x") / "uav3" / "bag") == "uav3"


# ----------------------------------------------------------------------------- endless text
@pytest.mark.parametrize(
    "argv",
    [
        ["--config", "/dev/zero", "config", "dump"],
        ["eval", "ate", "/dev/zero", "/dev/zero"],
    ],
)
def test_endless_text_input_is_refused_not_read_into_memory(argv, capsys, monkeypatch):
    """``--config /dev/zero`` read until a MemoryError; text files are read up to a limit
    (here lowered to 1 MiB so the test reads little)."""
    import mapweave.io.textfile as tf

    monkeypatch.setattr(tf, "TEXT_LIMIT", 2**20)
    code, _, err = run(argv, capsys)
    assert code == 2 and "/dev/zero" in err and "larger than" in err


def test_read_text_bad_cases(tmp_path):
    from mapweave.io.textfile import read_text

    (tmp_path / "bin").write_bytes(b"ok\xff\xfe")
    (tmp_path / "big").write_text("x" * 101)
    for path, kw, msg in [
        (tmp_path / "none", {}, "no such"),
        (tmp_path, {}, "is a folder"),
        (tmp_path / "bin", {}, "byte 2 is not utf-8"),
        (tmp_path / "big", {"limit": 100}, "larger than"),
    ]:
        with pytest.raises(InputError, match=msg) as e:
            read_text(path, **kw)
        assert e.value.path == path
    assert read_text(tmp_path / "big", limit=101) == "x" * 101
