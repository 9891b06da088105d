"""The browser app on SemanticKITTI raw ids: read through learning_map, written back raw.

The expected classes come from ``data/labelsets.yaml`` read here with yaml, not through
:meth:`LabelSet.map_raw`, so a wrong map in the code cannot agree with itself.
"""

from __future__ import annotations

import logging
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import yaml

from mapweave.errors import InputError
from mapweave.io.kitti import KittiSequenceReader
from mapweave.io.npzfile import load_npz
from mapweave.labels import builtin
from mapweave.ui.app import build_controller
from mapweave.ui.controller import class_counts, export_dataset
from mapweave.ui.export import save_edits


@pytest.fixture(scope="module")
def kitti_yaml() -> dict:
    text = resources.files("mapweave").joinpath("data/labelsets.yaml").read_text()
    return yaml.safe_load(text)["labelsets"]["semantickitti"]


def _learn(kitti_yaml: dict, raw: np.ndarray) -> np.ndarray:
    """Raw ids -> training ids by the yaml's learning_map (unknown raw ids -> 0)."""
    m = {int(k): int(v) for k, v in kitti_yaml["learning_map"].items()}
    return np.array([m.get(int(r), 0) for r in raw.reshape(-1)], np.int64)


def _colour(kitti_yaml: dict, train_id: int) -> tuple[int, ...]:
    return next(tuple(c[2]) for c in kitti_yaml["classes"] if c[0] == train_id)


def _words(path: Path) -> np.ndarray:
    return np.fromfile(path, dtype="<u4").astype(np.int64)


# -- the real sample ---------------------------------------------------------------------------
def test_real_sequence_round_trip(semantickitti_seq, kitti_yaml, tmp_path):
    """Open seq 00 (no --labelset), check colours/classes/counts against the yaml's map,
    relabel a few points, export: unchanged words exact, relabelled ones canonical raw."""
    ctl, ls, _ = build_controller(semantickitti_seq, edits=tmp_path / "edits")
    assert ls.name == "semantickitti"
    m = ctl.model
    files = sorted((semantickitti_seq / "labels").glob("*.label"))
    words = [_words(f) for f in files]
    assert [len(w) for w in words] == list(m.frames.sizes)  # no point dropped on this sample
    raw = np.concatenate(words) & 0xFFFF
    train = _learn(kitti_yaml, raw)
    np.testing.assert_array_equal(m.labels.flat, train)

    # colours of known points: road (40), car (10), building (50), vegetation (70)
    for raw_id, name in ((40, "road"), (10, "car"), (50, "building"), (70, "vegetation")):
        idx = np.flatnonzero(raw == raw_id)[:50]
        assert len(idx) == 50
        want = _colour(kitti_yaml, _learn(kitti_yaml, np.array([raw_id]))[0])
        assert (ctl.colors(idx) == want).all(), name
        assert ls.name_of(int(m.labels.flat[idx[0]])) == name  # the class picker's name
    counts = class_counts(m, ls)
    ids, n = np.unique(train, return_counts=True)
    assert counts == {ls.name_of(int(i)): int(c) for i, c in zip(ids, n, strict=True)}
    assert counts["road"] == int(np.isin(raw, [40, 60]).sum())  # lane-marking is road

    # relabel: 20 car points -> road, 20 road points -> car, 10 lane markings -> sidewalk
    car, road = np.flatnonzero(raw == 10)[:20], np.flatnonzero(raw == 40)[:20]
    lane = np.flatnonzero(raw == 60)[:10]
    m.assign_labels(car, ls.id_of("road"))
    m.assign_labels(road, ls.id_of("car"))
    m.assign_labels(lane, ls.id_of("sidewalk"))
    changed = np.concatenate([car, road, lane])
    want_raw = np.zeros(len(raw), np.int64)
    want_raw[car], want_raw[road], want_raw[lane] = 40, 10, 48
    out = export_dataset(m, tmp_path / "out")
    got = np.concatenate([_words(out / "labels" / f.name) for f in files])
    orig = np.concatenate(words)
    keep = np.ones(len(orig), bool)
    keep[changed] = False
    np.testing.assert_array_equal(got[keep], orig[keep])  # raw id + instance bits exactly
    np.testing.assert_array_equal(got[changed], want_raw[changed])  # canonical, instance 0
    assert (orig[car] >> 16 > 0).any()  # the car points had instance ids to drop

    # the export opens again as semantickitti, in the same training ids
    ctl2, ls2, _ = build_controller(out, edits=tmp_path / "edits2")
    assert ls2.name == "semantickitti"
    np.testing.assert_array_equal(ctl2.model.labels.flat, m.labels.flat)


def test_real_sequence_old_grey_colours_fixed(semantickitti_seq, tmp_path):
    """Road, building and vegetation no longer share one colour; car is not pink."""
    ctl, ls, _ = build_controller(semantickitti_seq, labelset="semantickitti", edits=tmp_path / "e")
    lab = ctl.model.labels.flat
    names = ("road", "building", "vegetation", "car")
    rgb = {n: tuple(ctl.colors(np.flatnonzero(lab == ls.id_of(n))[:1])[0]) for n in names}
    assert len(set(rgb.values())) == 4 and rgb["car"] == (100, 150, 245)


# -- hand-made sequences -----------------------------------------------------------------------
RAW = np.array([10, 252, 40, 60, 70, 52, 0, 255, 999], np.int64)  # 999: not in learning_map
INST = np.array([7, 3, 0, 0, 0, 0, 0, 2, 0], np.int64)


def _fake_sequence(root: Path, frames: int = 2, raw=RAW, inst=INST) -> Path:
    """A SemanticKITTI-like sequence: velodyne/, labels/ (instance << 16 | raw), poses.txt."""
    (root / "velodyne").mkdir(parents=True)
    (root / "labels").mkdir()
    rng = np.random.default_rng(1)
    for i in range(frames):
        pts = np.column_stack([rng.uniform(-5, 5, (len(raw), 3)), np.ones(len(raw))])
        pts.astype("<f4").tofile(root / "velodyne" / f"{i:06d}.bin")
        ((inst << 16) | raw).astype("<u4").tofile(root / "labels" / f"{i:06d}.label")
    eye = " ".join(["1 0 0 0 0 1 0 0 0 0 1 0"])
    (root / "poses.txt").write_text("\n".join([eye] * frames) + "\n")
    (root / "calib.txt").write_text("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    return root


def test_canonical_raw_ids(kitti_yaml):
    """The inverse map: the smallest raw id of each class that is not a moving- one."""
    ls = builtin("semantickitti")
    canon = ls.canonical_raw()
    assert canon[ls.id_of("car")] == 10 and canon[ls.id_of("person")] == 30
    assert canon[ls.id_of("road")] == 40 and canon[0] == 0
    assert canon[ls.id_of("other-vehicle")] == 13  # bus 13, on-rails 16, other-vehicle 20
    names = {int(k): v for k, v in kitti_yaml["raw_names"].items()}
    for train, raw in canon.items():
        maps = [r for r, t in ls.learning_map.items() if t == train]
        assert raw == min(r for r in maps if not names[r].startswith("moving-"))
    assert set(canon) == set(ls.ids)  # every class can be written back


def test_to_raw_keeps_unchanged_and_canonicalises_changed():
    ls = builtin("semantickitti")
    car, road = ls.id_of("car"), ls.id_of("road")
    orig = np.array([252, 252, 60, 40, 999])
    ids = np.array([car, road, road, car, 0])
    np.testing.assert_array_equal(ls.to_raw(ids, orig), [252, 40, 60, 10, 999])
    np.testing.assert_array_equal(ls.to_raw(np.array([-1, car])), [0, 10])
    with pytest.raises(InputError, match="no raw id maps"):
        ls.to_raw(np.array([42]))


def test_fake_sequence_opens_as_semantickitti(tmp_path, kitti_yaml):
    seq = _fake_sequence(tmp_path / "seq")
    ctl, ls, _ = build_controller(seq, edits=tmp_path / "e")
    assert ls.name == "semantickitti"
    lab = ctl.model.labels.frame(0)
    np.testing.assert_array_equal(lab, _learn(kitti_yaml, RAW))
    assert ls.name_of(lab[1]) == "car" and ls.name_of(lab[7]) == "motorcyclist"
    assert class_counts(ctl.model, ls)["car"] == 4  # car and moving-car, two frames


def test_fake_sequence_export_round_trip(tmp_path):
    """Moving-car kept (252 + instance); changed points get canonical ids and instance 0;
    the unknown raw id 999 and other-structure 52 survive when left alone."""
    seq = _fake_sequence(tmp_path / "seq")
    ctl, ls, _ = build_controller(seq, edits=tmp_path / "e")
    m = ctl.model
    n = len(RAW)
    # frame 1: car -> person, moving-car -> road, road -> car (then undone), 52 -> pole
    m.assign_labels(np.array([n + 0]), ls.id_of("person"))
    m.assign_labels(np.array([n + 1]), ls.id_of("road"))
    m.assign_labels(np.array([n + 5]), ls.id_of("pole"))
    m.assign_labels(np.array([n + 2]), ls.id_of("car"))
    m.undo()
    out = export_dataset(m, tmp_path / "out")
    w0, w1 = _words(out / "labels" / "000000.label"), _words(out / "labels" / "000001.label")
    np.testing.assert_array_equal(w0, (INST << 16) | RAW)  # frame 0 untouched
    want = (INST << 16) | RAW
    want[[0, 1, 5]] = [30, 40, 80]
    np.testing.assert_array_equal(w1, want)
    # relabelled to the class it had (car -> road -> car): the original word comes back
    m.assign_labels(np.array([0]), ls.id_of("road"))
    m.assign_labels(np.array([0]), ls.id_of("car"))
    export_dataset(m, tmp_path / "out", overwrite=True)
    assert _words(out / "labels" / "000000.label")[0] == (7 << 16) | 10


def test_saved_labels_are_training_ids(tmp_path):
    seq = _fake_sequence(tmp_path / "seq")
    ctl, ls, save = build_controller(seq, edits=tmp_path / "e")
    ctl.model.assign_labels(np.array([2]), ls.id_of("terrain"))
    save_edits(save, ctl.model)
    z = load_npz(save / "ui_labels.npz")
    assert str(z["label_space"]) == "labelset"
    ctl2, _, _ = build_controller(seq, edits=save)
    np.testing.assert_array_equal(ctl2.model.labels.flat, ctl.model.labels.flat)


def test_old_saved_raw_labels_are_mapped(tmp_path, caplog):
    """ui_labels.npz of an older app (raw ids, no label_space) is read through learning_map."""
    seq = _fake_sequence(tmp_path / "seq", frames=1)
    save = tmp_path / "e"
    save.mkdir()
    np.savez(save / "ui_labels.npz", format_version=np.array(1), frame_000000=RAW.astype(np.int32))
    with caplog.at_level(logging.WARNING):
        ctl, ls, _ = build_controller(seq, edits=save)
    assert ls.name_of(ctl.model.labels.frame(0)[0]) == "car"
    assert "learning_map" in caplog.text


def test_labelset_without_learning_map_is_refused(tmp_path):
    seq = _fake_sequence(tmp_path / "seq", frames=1)
    with pytest.raises(InputError, match="raw ids") as e:
        build_controller(seq, labelset="cityscapes19", edits=tmp_path / "e")
    assert e.value.field == "--labelset"


def test_label_file_of_wrong_length_names_the_file(tmp_path):
    seq = _fake_sequence(tmp_path / "seq")
    bad = seq / "labels" / "000001.label"
    RAW[:-1].astype("<u4").tofile(bad)  # one label short
    with pytest.raises(InputError) as e:
        build_controller(seq, edits=tmp_path / "e")
    assert "000001.label" in str(e.value) and "8 labels" in str(e.value)
    bad.write_bytes(b"\0" * 7)  # not whole uint32 words
    with pytest.raises(InputError, match="000001.label"):
        build_controller(seq, edits=tmp_path / "e")


def test_mapweave_export_keeps_its_own_labelset(tmp_path):
    """A mapweave export names its label set: garage8 ids are not read as raw ids."""
    from mapweave.io.semantickitti import export_semantickitti

    pts = [np.zeros((3, 3), np.float32) + [[0, 0, 0], [1, 0, 0], [0, 1, 0]]]
    out = export_semantickitti(
        tmp_path / "g", pts, [np.zeros(3)], np.eye(4)[None], [np.array([3, 4, 5])], np.zeros(1),
        labelset="garage8",
    )  # fmt: skip
    assert KittiSequenceReader(out).point_labelset == "garage8"
    ctl, ls, _ = build_controller(out, edits=tmp_path / "e")
    assert ls.name == "garage8" and ctl.model.frames.raw_labels is None
    np.testing.assert_array_equal(ctl.model.labels.flat, [3, 4, 5])
    assert KittiSequenceReader(_fake_sequence(tmp_path / "s")).point_labelset == "semantickitti"
