"""The bad-input and fault sweep of issue 15 as a suite: one test a case of bench/faults/.

Each case builds its inputs in its own tmp_path from fixtures built once per worker, runs the
command (in-process or, for interrupts, the browser app and long commands, in a subprocess) and
fails with the reasons it is not clean: exit code, a message that names the file or field, no
traceback, no user file lost or changed, nothing half-written, no temp folder left.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from conftest import REPO

if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench import faults as fc  # noqa: E402

from mapweave.cli import app  # noqa: E402

#: Every command and command group of the app: each must have cases.
COMMANDS = [c.name for c in app.registered_commands] + [g.name for g in app.registered_groups]


@pytest.fixture(scope="session")
def fixtures(tmp_path_factory) -> fc.Fixtures:
    return fc.build_fixtures(tmp_path_factory.mktemp("faultfx"))


def _param(case: fc.Case):
    return pytest.param(case, id=case.name, marks=[pytest.mark.slow] if case.slow else [])


@pytest.mark.parametrize("case", [_param(c) for c in fc.CASES])
def test_case(case: fc.Case, fixtures: fc.Fixtures, tmp_path):
    result = fc.run_case(case, fixtures, tmp_path / "ws")
    assert result.clean, result.describe()


def test_catalogue_covers_every_command_and_defect():
    names = [c.name for c in fc.CASES]
    assert len(names) >= 225 and len(set(names)) == len(names)
    commands = {c.command for c in fc.CASES}
    evals = {c.argv[c.argv.index("eval") + 1] for c in fc.CASES if c.command == "eval"}
    assert {"ate", "rpe", "markers", "map-quality", "miou"} <= evals
    assert set(COMMANDS) <= commands
    assert {c.defect for c in fc.CASES if c.defect} == set(range(1, 22))
    assert {130} <= {code for c in fc.CASES for code in c.exits}


def _case(**kw) -> fc.Case:
    return fc.Case("probe", ("config", "dump"), **kw)


def test_runner_flags_a_lost_file_and_a_leftover_temp(tmp_path):
    """The runner itself: a command that deletes a user file and leaves a temp folder is not
    clean, whatever its exit code (checked on a hand-made before/after pair)."""
    case = _case(exit=0)
    before = {"keep.txt": "abc", "out": "/"}
    after = {"out": "/", ".out.x1.tmp": "/", ".out.x1.tmp/a.npz": "d"}
    reasons, lost = fc.check_files(case, before, after, failed=False)
    assert lost == ["keep.txt"]
    assert any("temp left: .out.x1.tmp" in r for r in reasons)
    reasons, _ = fc.check_files(case, {}, {"half": "/", "half/a": "x"}, failed=True)
    assert any("wrote half" in r for r in reasons)
    reasons, _ = fc.check_files(case, {}, {"half": "/", "half/a": "x"}, failed=False)
    assert any("half has no .mapweave.json" in r for r in reasons)
    done = {"s": "/", "s/a": "x", f"s/{fc.MARKER}": "m"}
    assert fc.check_files(case, {}, done, failed=False) == ([], [])


def test_runner_checks_exit_code_message_and_traceback():
    case = _case(exit=2, expect=("poses.txt",), forbid=(": :",))
    assert fc.check_output(case, 2, "error: /x/poses.txt:\n  bad", Path("/x")) == []
    wrapped = "error: /x/po\nses.txt: bad"  # rich folding a long path does not hide it
    assert fc.check_output(case, 2, wrapped, Path("/x")) == []
    bad = fc.check_output(
        case, 1, "Traceback (most recent call last):\n np.float64(1.0) : :", Path("/x")
    )
    assert any("exit 1" in r for r in bad) and "traceback" in bad
    assert any("np.float64" in r for r in bad) and any("lacks" in r for r in bad)
    assert fc.check_output(case, None, "", Path("/x"))[0].startswith("no exit")
