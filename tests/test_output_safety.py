"""Output safety (issue 15, defects 1, 5, 9, 13): mapweave never writes into or over its input,
never replaces a folder it did not write, checks ``--out`` before any work, records input paths
that work from any folder, and cleans (and names) the temp folders a killed run left.

Every bad case asserts exit code 2, a message naming the path, and that the user's files are
unchanged byte for byte.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mapweave.cli import main
from mapweave.config import MapweaveConfig
from mapweave.errors import InputError
from mapweave.io.atomic import atomic_dir
from mapweave.io.outputs import (
    DEMO_WORK,
    FILE,
    MARKER,
    RUN,
    SESSION,
    SIM_MISSION,
    check_output,
    clean_stale,
    written_kind,
)
from mapweave.pipeline.session import write_session
from test_pipeline import _pcd_folder
from test_session import _result


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (hidden ones too): relative path -> bytes."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def dead_pid() -> int:
    """The PID of a process that has exited (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> Path:
    """A 6-scan PCD folder (synthetic box room), mapped in about a second."""
    folder = tmp_path_factory.mktemp("seq") / "seq"
    _pcd_folder(folder, n=6)
    return folder


@pytest.fixture
def no_work(monkeypatch):
    """Any pipeline / mission run fails the test: the check must come before the work."""
    from mapweave.pipeline.agent import AgentPipeline
    from mapweave.pipeline.mission import MissionPipeline

    def fail(*a, **k):
        raise AssertionError("the work started before the output was checked")

    monkeypatch.setattr(AgentPipeline, "run", fail)
    monkeypatch.setattr(MissionPipeline, "run_mission", fail)


def _error(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


# ----------------------------------------------------------------------------- defect 1
def test_map_overwrite_of_the_inputs_parent_is_refused(seq, tmp_path, capsys):
    """The issue's reproduction: ``map /tmp/n/seq --out /tmp/n --overwrite`` deleted both."""
    n = tmp_path / "n"
    n.mkdir()
    subprocess.run(["cp", "-r", str(seq), str(n / "seq")], check=True)
    (n / "keep.txt").write_text("mine")
    before = snapshot(n)
    assert main(["map", str(n / "seq"), "--out", str(n), "--overwrite"]) == 2
    err = _error(capsys)
    assert str(n) in err and "contains the input" in err
    assert snapshot(n) == before


@pytest.mark.parametrize("where", ["same", "inside", "symlink"])
def test_map_out_that_is_or_lies_inside_the_input_is_refused(seq, tmp_path, capsys, where):
    link = tmp_path / "link"
    link.symlink_to(seq)
    out = {"same": seq, "inside": seq / "S", "symlink": link}[where]
    before = snapshot(seq)
    assert main(["map", str(seq), "--out", str(out), "--overwrite"]) == 2
    err = _error(capsys)
    assert str(out) in err and "input" in err
    assert snapshot(seq) == before and not (seq / "S").exists()


def test_map_overwrite_of_a_folder_mapweave_did_not_write_is_refused(seq, tmp_path, capsys):
    out = tmp_path / "photos"
    out.mkdir()
    (out / "a.jpg").write_bytes(b"\xff\xd8 not really")
    before = snapshot(out)
    assert main(["map", str(seq), "--out", str(out), "--overwrite"]) == 2
    err = _error(capsys)
    assert str(out) in err and MARKER in err
    assert snapshot(out) == before


def test_map_writes_the_marker_and_overwrite_replaces_its_own_session(seq, tmp_path, capsys):
    out = tmp_path / "S"
    assert main(["map", str(seq), "--out", str(out)]) == 0
    assert json.loads((out / MARKER).read_text())["format"] == "mapweave.session"
    assert main(["map", str(seq), "--out", str(out)]) == 2  # exists, no --overwrite
    assert "--overwrite" in _error(capsys)
    assert main(["map", str(seq), "--out", str(out), "--overwrite"]) == 0
    assert written_kind(out) is SESSION
    assert [p.name for p in tmp_path.iterdir()] == ["S"]  # no temp or .old folder left


def test_fuse_session_onto_itself_is_refused(tmp_path, capsys, no_work):
    s = write_session(tmp_path / "S", _result(tmp_path), MapweaveConfig())
    before = snapshot(s)
    assert main(["fuse", str(s), "--out", str(s), "--overwrite"]) == 2
    err = _error(capsys)
    assert str(s) in err and "is the input" in err
    assert main(["fuse", str(s), "--out", str(s / "run"), "--overwrite"]) == 2
    assert "lies inside the input" in _error(capsys)
    assert snapshot(s) == before


def test_fuse_does_not_replace_another_kind_or_a_user_folder(tmp_path, capsys, no_work):
    s = write_session(tmp_path / "S", _result(tmp_path), MapweaveConfig())
    other = write_session(tmp_path / "S2", _result(tmp_path), MapweaveConfig())
    user = tmp_path / "user"
    user.mkdir()
    (user / "notes.txt").write_text("keep")
    for out, words in ((other, "holds a mapweave session"), (user, "not a folder mapweave")):
        before = snapshot(out)
        for flag in ("--overwrite", "--update"):
            assert main(["fuse", str(s), "--out", str(out), flag]) == 2
            err = _error(capsys)
            assert str(out) in err and words in err
        assert snapshot(out) == before


def test_demo_refuses_an_existing_out_without_overwrite(tmp_path, capsys, no_work):
    out = tmp_path / "run"
    out.mkdir()
    (out / "report.html").write_text("an earlier report")
    before = snapshot(out)
    assert main(["demo", "--quick", "--out", str(out)]) == 2
    err = _error(capsys)
    assert str(out) in err and "--overwrite" in err
    assert main(["demo", "--quick", "--out", str(out), "--overwrite"]) == 2  # not mapweave's
    assert "not a folder mapweave wrote" in _error(capsys)
    assert snapshot(out) == before
    assert not (tmp_path / ".run.work").exists()  # nothing made


def test_demo_work_folder_is_renewed_only_when_the_demo_made_it(tmp_path, caplog):
    from mapweave.report.run_folder import fresh_work_folder

    out = tmp_path / "run"
    legacy = tmp_path / ".run.work"  # an interrupted demo from before the marker
    (legacy / "sessions" / "uav0").mkdir(parents=True)
    (legacy / "mission").mkdir()
    (legacy / "mission" / "mission.json").write_text(json.dumps({"kind": "mapweave-sim-mission"}))
    with caplog.at_level(logging.WARNING, logger="mapweave"):
        work = fresh_work_folder(out)
    assert work == legacy and [p.name for p in work.iterdir()] == [MARKER]
    assert written_kind(work) is DEMO_WORK and str(legacy) in caplog.text
    (work / "mine.txt").write_text("x")
    assert fresh_work_folder(out) == work and not (work / "mine.txt").exists()
    foreign = tmp_path / ".other.work"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("keep")
    with pytest.raises(InputError, match="not a folder mapweave wrote") as e:
        fresh_work_folder(tmp_path / "other")
    assert e.value.path == foreign and (foreign / "thesis.tex").read_text() == "keep"


def test_simulate_overwrite_refuses_a_user_folder(tmp_path, capsys):
    out = tmp_path / "data"
    out.mkdir()
    (out / "scan.bin").write_bytes(b"\0" * 16)
    before = snapshot(out)
    assert main(["simulate", "--out", str(out), "--quick", "--overwrite"]) == 2
    err = _error(capsys)
    assert str(out) in err and "simulated mission" in err
    assert snapshot(out) == before


def test_atomic_dir_overwrite_replaces_only_its_own_kind(tmp_path):
    out = tmp_path / "x"
    with atomic_dir(out, kind=SIM_MISSION) as d:
        (d / "mission.json").write_text("{}")
    with pytest.raises(InputError, match="holds a mapweave simulated mission"):
        with atomic_dir(out, kind=SESSION, overwrite=True):
            pass
    assert (out / "mission.json").is_file()
    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_dir(empty, kind=SESSION, overwrite=True) as d:  # empty: nothing to lose
        (d / "f").write_text("1")
    assert written_kind(empty) is SESSION


def test_folders_from_before_the_marker_are_recognised(tmp_path):
    def folder(name: str, file: str, doc: dict) -> Path:
        (tmp_path / name).mkdir()
        (tmp_path / name / file).write_text(json.dumps(doc))
        return tmp_path / name

    assert written_kind(folder("s", "manifest.json", {"format": "mapweave.session"})) is SESSION
    assert written_kind(folder("r", "mission.json", {"format": "mapweave.mission"})) is RUN
    sim = folder("m", "mission.json", {"kind": "mapweave-sim-mission"})
    assert written_kind(sim) is SIM_MISSION
    assert written_kind(folder("u", "mission.json", {"format": "theirs"})) is None
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / MARKER).write_text("{corrupt")
    assert written_kind(tmp_path / "c") is None


# ----------------------------------------------------------------------------- defect 5
def test_odometry_out_an_existing_folder_fails_before_the_work(seq, tmp_path, capsys, no_work):
    out = tmp_path / "traj"
    out.mkdir()
    assert main(["odometry", str(seq), "--out", str(out)]) == 2
    err = _error(capsys)
    assert str(out) in err and "is a folder" in err


def test_odometry_out_in_an_unwritable_place_fails_before_the_work(seq, tmp_path, capsys, no_work):
    parent_is_file = tmp_path / "f.txt"
    parent_is_file.write_text("x")
    assert main(["odometry", str(seq), "--out", str(parent_is_file / "t.tum")]) == 2
    assert "is not a folder" in _error(capsys)
    assert parent_is_file.read_text() == "x"
    if Path("/proc/self").is_dir():  # not writable even for root
        assert main(["odometry", str(seq), "--out", "/proc/t.tum"]) == 2
        assert "/proc/t.tum" in _error(capsys)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_read_only_folder_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(InputError, match="no write permission"):
            check_output(ro / "t.tum", FILE)
    finally:
        ro.chmod(0o755)


@pytest.mark.parametrize(
    "argv",
    [
        ["report", "RUN", "--out", "DIR"],
        ["train-seg", "RUN", "--out", "DIR"],
        ["localize", "RUN/map.ply", "RUN", "--out", "DIR"],
    ],
)
def test_file_outputs_that_are_folders_fail_first(tmp_path, capsys, argv):
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text("{}")
    out = tmp_path / "dir"
    out.mkdir()
    argv = [a.replace("RUN", str(run)).replace("DIR", str(out)) for a in argv]
    assert main(argv) == 2
    err = _error(capsys)
    assert str(out) in err and "is a folder" in err


@pytest.mark.parametrize("name", ["summary.json", "map.ply", "agents/uav0.tum"])
def test_report_never_replaces_a_file_of_its_run(tmp_path, capsys, name):
    """``report RUN --out RUN/summary.json`` wrote the HTML over the summary it read; an
    earlier report in RUN may be replaced (``report`` run twice)."""
    run = tmp_path / "run"
    (run / "agents").mkdir(parents=True)
    for f in ("summary.json", "map.ply", "agents/uav0.tum", "report.html"):
        (run / f).write_text(f"the user's {f}")
    before = snapshot(tmp_path)
    assert main(["report", str(run), "--out", str(run / name)]) == 2
    assert "input" in _error(capsys) and snapshot(tmp_path) == before
    check_output(run / "report.html", FILE, inputs=[run / "summary.json", run / "map.ply"])


def test_file_output_may_be_new_in_an_input_folder_but_not_replace_its_files(seq):
    check_output(seq / "trajectory.tum", FILE, inputs=[seq])  # adds a file: allowed
    for out in (seq / "0000.pcd", seq):
        with pytest.raises(InputError, match="input") as e:
            check_output(out, FILE, inputs=[seq])
        assert e.value.path == out


def test_check_output_creates_nothing(tmp_path):
    check_output(tmp_path / "a" / "b" / "S", SESSION)
    check_output(tmp_path / "t.tum", FILE)
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- defect 9
def test_session_records_its_input_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = _result(tmp_path)
    res.input_path = Path("mission/uav0/bag")  # as typed
    s = write_session(tmp_path / "S", res, MapweaveConfig())
    m = json.loads((s / "manifest.json").read_text())
    assert m["input"] == str(tmp_path / "mission" / "uav0" / "bag")


def _legacy_session(tmp_path: Path, input_path: str) -> Path:
    """A session (with ground truth) whose manifest holds ``input_path`` as typed."""
    s = write_session(tmp_path / "sessions" / "S", _result(tmp_path), MapweaveConfig())
    f = s / "manifest.json"
    m = json.loads(f.read_text())
    m["input"] = input_path
    f.write_text(json.dumps(m))
    return s


def test_relative_input_of_an_older_session_is_found_from_anywhere(tmp_path, monkeypatch):
    from mapweave.io.trajectory import write_tum
    from mapweave.pipeline.mission import world_ground_truth
    from mapweave.pipeline.session import load_local_map

    s = _legacy_session(tmp_path, "mission/uav0/bag")
    (tmp_path / "mission" / "uav0" / "bag").mkdir(parents=True)
    write_tum(tmp_path / "mission" / "uav0" / "gt_lidar.tum", _result(tmp_path).trajectory)
    monkeypatch.chdir("/")
    a = load_local_map(s)
    assert a.input_path == tmp_path / "mission" / "uav0" / "bag"
    assert world_ground_truth(a) is not None


def test_ground_truth_lost_with_its_input_is_a_warning(tmp_path, monkeypatch, caplog):
    from mapweave.pipeline.mission import world_ground_truth
    from mapweave.pipeline.session import load_local_map

    s = _legacy_session(tmp_path, "gone/uav0/bag")
    assert (s / "agents" / "r1" / "gt.tum").is_file()  # the session says it has ground truth
    monkeypatch.chdir("/")
    with caplog.at_level(logging.WARNING, logger="mapweave"):
        assert world_ground_truth(load_local_map(s)) is None
    assert "gone/uav0/bag" in caplog.text and "not evaluated" in caplog.text


# ----------------------------------------------------------------------------- defect 13
def test_stale_temps_of_dead_processes_are_removed_and_named(tmp_path, caplog):
    out = tmp_path / "S"
    out.mkdir()
    (out / "keep").write_text("the current output")
    pid = dead_pid()
    building = tmp_path / f".S.{pid}.k2j4h1x9.tmp"
    (building / "keyframes").mkdir(parents=True)
    old = tmp_path / f".S.old-{pid}"
    old.mkdir()
    live = tmp_path / f".S.{os.getpid()}.abcdefgh.tmp"  # a writer that is still running
    live.mkdir()
    legacy = tmp_path / ".S.abcdefgh.tmp"  # no PID: an older mapweave's, only reported
    legacy.mkdir()
    other = tmp_path / ".S.notes"
    other.write_text("not a temp")
    with caplog.at_level(logging.WARNING, logger="mapweave"):
        removed = clean_stale(out)
    assert sorted(removed) == sorted([building, old])
    assert not building.exists() and not old.exists()
    assert live.is_dir() and legacy.is_dir() and other.read_text() == "not a temp"
    assert (out / "keep").read_text() == "the current output"
    for p in (building, old, legacy):
        assert str(p) in caplog.text


def test_interrupted_replacement_is_put_back(tmp_path, caplog):
    out = tmp_path / "S"
    old = tmp_path / f".S.old-{dead_pid()}"  # killed between moving S aside and renaming
    old.mkdir()
    (old / "manifest.json").write_text("the only copy")
    with caplog.at_level(logging.WARNING, logger="mapweave"):
        clean_stale(out)
    assert (out / "manifest.json").read_text() == "the only copy" and not old.exists()
    assert "restored" in caplog.text


def test_kill_9_while_building_then_the_next_run_cleans_up(tmp_path, caplog):
    """A process killed inside ``atomic_dir`` leaves its temp folder; the next write of the
    same output (here through check_output, as every command does) removes it."""
    out = tmp_path / "S"
    code = (
        "import os, signal, sys\n"
        "from mapweave.io.atomic import atomic_dir\n"
        "with atomic_dir(sys.argv[1]) as d:\n"
        "    (d / 'half').write_text('x')\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    r = subprocess.run([sys.executable, "-c", code, str(out)])
    assert r.returncode == -9
    left = [p.name for p in tmp_path.iterdir()]
    assert len(left) == 1 and left[0].startswith(".S.") and left[0].endswith(".tmp")
    with caplog.at_level(logging.WARNING, logger="mapweave"):
        check_output(out, SESSION)
    assert list(tmp_path.iterdir()) == [] and left[0] in caplog.text
