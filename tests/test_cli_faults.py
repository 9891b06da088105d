"""Bad input and interruption at the CLI entry, the browser app, register and perceive.

Each test runs the bad case and checks the exit code, that the message names the file or the
option, that there is no traceback and that nothing of the user's was lost or half-written.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mapweave.cli import app, main

MAPWEAVE = Path(sys.executable).with_name("mapweave")  # the installed entry-point script


def _script() -> list[str]:
    if not MAPWEAVE.is_file():
        pytest.skip(f"no installed mapweave script beside {sys.executable}")
    return [str(MAPWEAVE)]


def _interrupt(args: list[str], sig: int, started, timeout: float = 60.0):
    """Run the installed ``mapweave ARGS``, send ``sig`` once ``started()``; (rc, stderr)."""
    proc = subprocess.Popen(
        _script() + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        t0 = time.monotonic()
        while not started() and proc.poll() is None and time.monotonic() - t0 < timeout:
            time.sleep(0.05)
        assert proc.poll() is None, "finished before it could be interrupted"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


# -- defect 2: Ctrl-C / SIGTERM --------------------------------------------------------------


@pytest.mark.parametrize(
    ("sig", "code", "word"),
    [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
)
def test_signal_stops_a_running_command_cleanly(tmp_path, sig, code, word):
    """simulate, interrupted while it writes: exit 128+signal, one line, no folder left over."""
    (tmp_path / "keep.txt").write_text("mine")
    out = tmp_path / "mission"

    def writing() -> bool:  # the atomic writer's hidden temp folder exists: mid-work
        return any(p.name.startswith(".mission.") for p in tmp_path.iterdir())

    rc, err = _interrupt(["simulate", "--quick", "--agents", "1", "--out", str(out)], sig, writing)
    assert rc == code, err
    assert err.strip().splitlines()[-1] == word
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]  # nothing half-written
    assert (tmp_path / "keep.txt").read_text() == "mine"


def test_interrupt_in_process_returns_130(capsys):
    """A SIGINT while a command runs: main returns 130 and says so (not 0), handlers restored."""

    def sleepy() -> None:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)  # the handler raises before this ends

    before = signal.getsignal(signal.SIGINT)
    _with_command("sleepy", sleepy)
    try:
        assert main(["sleepy"]) == 130
    finally:
        _drop_command("sleepy")
    assert capsys.readouterr().err.strip() == "interrupted"
    assert signal.getsignal(signal.SIGINT) is before


def _with_command(name, fn):
    app.command(name)(fn)


def _drop_command(name):
    app.registered_commands[:] = [c for c in app.registered_commands if c.name != name]


def test_exit_codes_pass_through(capsys):
    import typer

    def quits(code: int = 0) -> None:
        raise typer.Exit(code)

    _with_command("quits", quits)
    try:
        assert main(["quits", "--code", "3"]) == 3
        assert main(["quits"]) == 0
    finally:
        _drop_command("quits")
    assert main(["--version"]) == 0
    assert main(["--no-such-option"]) == 2
    assert "No such option" in capsys.readouterr().err
    assert main(["info", str(Path("/nonexistent/input"))]) == 2
    assert "/nonexistent/input" in capsys.readouterr().err


# -- defect 20: -v is a flag, user errors exit 2 ---------------------------------------------


def test_verbose_is_a_counted_flag(capsys):
    assert main(["--help"]) == 0
    line = next(s for s in capsys.readouterr().out.splitlines() if "--verbose" in s)
    assert "<int>" not in line and "[default" not in line
    assert main(["-v", "--version"]) == 0
    assert main(["-vv", "--version"]) == 0


def test_mapweave_errors_are_user_errors():
    from mapweave.errors import MapweaveError

    assert MapweaveError("x").exit_code == 2  # 1 is a crash (a traceback), never a user error
