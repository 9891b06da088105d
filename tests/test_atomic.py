"""Atomic writes: complete or absent, never half-written, with ordinary permissions."""

from __future__ import annotations

import os
import signal

import pytest

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_dir, atomic_open, atomic_write_text
from mapweave.io.outputs import MARKER


def test_failed_write_keeps_old_content(tmp_path):
    f = tmp_path / "a.txt"
    atomic_write_text(f, "old")
    with pytest.raises(RuntimeError), atomic_open(f, "w") as out:
        out.write("new, half")
        raise RuntimeError("crash mid-write")
    assert f.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]  # no temp file left


def test_permissions_follow_umask(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "b.txt", "x")
        with atomic_dir(tmp_path / "d") as d:
            (d / "f").write_text("y")
    finally:
        os.umask(old)
    assert (tmp_path / "b.txt").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o755


def test_atomic_dir_refuses_existing_and_replaces_with_overwrite(tmp_path):
    out = tmp_path / "run"
    with atomic_dir(out) as d:
        (d / "one").write_text("1")
    with pytest.raises(InputError, match="already exists"):
        with atomic_dir(out):
            pass
    with pytest.raises(ValueError), atomic_dir(out, overwrite=True) as d:
        (d / "two").write_text("2")
        raise ValueError("failed run")
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "one"]  # old run intact
    with atomic_dir(out, overwrite=True) as d:
        (d / "two").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "two"]
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_npz_round_trip_and_failed_write_keeps_old_file(tmp_path):
    import numpy as np

    from mapweave.io.atomic import atomic_write_npz

    f = tmp_path / "m.npz"
    keys = np.arange(5000, dtype=np.int64) * 7919
    atomic_write_npz(f, format="x", keys=keys, rows=np.eye(3, dtype=np.float32))
    with np.load(f, allow_pickle=False) as z:  # numpy's own reader
        assert str(z["format"]) == "x"
        assert np.array_equal(z["keys"], keys) and z["keys"].dtype == np.int64
        assert np.array_equal(z["rows"], np.eye(3, dtype=np.float32))
    before = f.read_bytes()
    with pytest.raises(ValueError):  # an object array cannot be stored without pickle
        atomic_write_npz(f, keys=keys, bad=np.array([{"a": 1}], dtype=object))
    assert f.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.npz"]


def test_a_swallowed_interrupt_commits_nothing(tmp_path):
    """A stop signal whose KeyboardInterrupt was lost (raised inside a C callback, which
    prints and drops it) still stops the command at its commit: no file, no folder, no temp."""
    from mapweave.errors import clear_stop, request_stop

    request_stop(signal.SIGINT)
    try:
        with pytest.raises(KeyboardInterrupt):
            atomic_write_text(tmp_path / "a.txt", "x")
        with pytest.raises(KeyboardInterrupt), atomic_dir(tmp_path / "out") as d:
            (d / "f").write_text("x")
    finally:
        clear_stop()
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    atomic_write_text(tmp_path / "a.txt", "x")  # cleared: writes again
    assert (tmp_path / "a.txt").read_text() == "x"


def test_stop_handler_defers_inside_llvmlite_callbacks():
    """In llvmlite's JIT-cache callback the handler only records the signal (raising there
    would print a traceback and be dropped); anywhere else it raises."""
    import types

    from mapweave import cli
    from mapweave.errors import clear_stop, stop_requested

    received: list[int] = []
    previous = cli._install_stop_handlers(received)
    try:
        handler = signal.getsignal(signal.SIGINT)
        code = compile("0", "/v/site-packages/llvmlite/binding/executionengine.py", "eval")
        frame = types.SimpleNamespace(f_code=code)
        handler(signal.SIGINT, frame)  # no raise
        assert stop_requested() == signal.SIGINT
        numba = compile("0", "/v/site-packages/numba/core/event.py", "eval")
        handler(signal.SIGINT, types.SimpleNamespace(f_code=numba, f_back=frame))  # a caller's
        with pytest.raises(KeyboardInterrupt):
            handler(signal.SIGINT, types.SimpleNamespace(f_code=compile("0", "/v/x.py", "eval")))
    finally:
        cli._restore_handlers(previous)
        clear_stop()
    assert received == [signal.SIGINT] * 3
