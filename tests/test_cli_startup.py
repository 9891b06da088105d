"""The CLI answers --help without importing the heavy stack, and reports errors cleanly."""

from __future__ import annotations

import subprocess
import sys

from mapweave.cli import main

#: Every top-level command (the groups ``eval`` and ``config`` are checked separately).
COMMANDS = (
    "demo",
    "simulate",
    "info",
    "odometry",
    "map",
    "landmarks",
    "fuse",
    "register",
    "localize",
    "ui",
    "train-seg",
    "train-seg-data",
    "train-imageseg",
    "train-detector",
    "report",
    "perceive",
)

HEAVY = (
    "numpy",
    "scipy",
    "rosbags",
    "small_gicp",
    "gtsam",
    "cv2",
    "torch",
    "matplotlib",
    "numba",
    "onnxruntime",
    "viser",
    "pydantic",
)


def test_help_imports_no_heavy_module():
    code = (
        "import sys; import mapweave.cli as c; "
        "c.main(['--help']); "
        f"print([m for m in {HEAVY!r} if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
    for command in COMMANDS + ("eval", "config"):
        assert command in out.stdout


def test_every_command_has_help(capsys):
    for command in COMMANDS:
        assert main([command, "--help"]) == 0
        assert "Usage" in capsys.readouterr().out


def test_missing_input_is_one_line_error_and_exit_2(tmp_path, capsys):
    assert main(["info", str(tmp_path / "nope.bag")]) == 2
    err = capsys.readouterr().err
    assert "nope.bag" in err and "no such file" in err and "Traceback" not in err


def test_unknown_option_is_usage_error_not_traceback(capsys):
    assert main(["info", "--bogus"]) == 2
    err = capsys.readouterr().err
    assert "No such option" in err and "Traceback" not in err
