"""Atomic writes: complete or absent, never half-written, with ordinary permissions."""

from __future__ import annotations

import os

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
