"""PCD / PLY files and PointFileReader: hand-made files, corrupt headers, round trips, real data."""

from __future__ import annotations

import logging
import os
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import REPO
from mapweave.errors import InputError
from mapweave.io import detect
from mapweave.io.pcd import ENCODINGS as PCD_ENCODINGS
from mapweave.io.pcd import lzf_compress, lzf_decompress, read_pcd, read_pcd_header, write_pcd
from mapweave.io.ply import ENCODINGS as PLY_ENCODINGS
from mapweave.io.ply import read_ply, write_ply
from mapweave.io.pointfiles import (
    PointFileReader,
    name_stamp,
    normalise_point_times,
    scan_fields,
    write_scan,
)

PCD_HEAD = (
    "VERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {type}\nCOUNT {count}\n"
    "WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
)


def _pcd(
    path: Path,
    data: str,
    body: bytes,
    n: int = 2,
    fields="x y z",
    size="4 4 4",
    type="F F F",
    count="1 1 1",
) -> Path:
    head = PCD_HEAD.format(fields=fields, size=size, type=type, count=count, n=n, data=data)
    path.write_bytes(head.encode() + body)
    return path


# -- LZF -------------------------------------------------------------------------------------
def test_lzf_hand_made_stream():
    # literal run of 3 ("abc"), then a back reference: length 1+2 = 3, distance 2+1 = 3
    stream = np.frombuffer(b"\x02abc\x20\x02", np.uint8)
    assert lzf_decompress(stream, 6).tobytes() == b"abcabc"
    # overlapping reference: "a" then copy 7 bytes from distance 1 -> "aaaaaaaa"
    assert lzf_decompress(np.frombuffer(b"\x00a\xa0\x00", np.uint8), 8).tobytes() == b"a" * 8
    assert lzf_decompress(np.frombuffer(b"\x02abc\x20\x09", np.uint8), 6) is None  # bad ref
    assert lzf_decompress(np.frombuffer(b"\x05ab", np.uint8), 6) is None  # truncated


@settings(max_examples=30, deadline=None)
@given(st.binary(max_size=3000), st.integers(1, 8))
def test_lzf_round_trip(data, repeat):
    raw = np.frombuffer(data * repeat, np.uint8)
    packed = lzf_compress(raw)
    assert len(packed) <= len(raw) + len(raw) // 32 + 1
    np.testing.assert_array_equal(lzf_decompress(packed, len(raw)), raw)


# -- PCD -------------------------------------------------------------------------------------
def test_pcd_ascii_any_order_types_counts_and_padding(tmp_path):
    body = b"7 1.5 -2 0 10 20 -3.25\n255 -1 3 0 11 21 4\n"
    p = _pcd(
        tmp_path / "a.pcd",
        "ascii",
        body,
        fields="ring y label _ n x",
        size="1 8 2 4 4 4",
        type="U F I F U F",
        count="1 1 1 1 2 1",
    )
    f = read_pcd(p)
    assert list(f) == ["ring", "y", "label", "n", "x"]
    np.testing.assert_array_equal(f["ring"], np.array([7, 255], np.uint8))
    np.testing.assert_array_equal(f["y"], [1.5, -1.0])
    assert f["y"].dtype == np.float64 and f["label"].dtype == np.int16
    np.testing.assert_array_equal(f["label"], [-2, 3])
    np.testing.assert_array_equal(f["n"], np.array([[10, 20], [11, 21]], np.uint32))
    np.testing.assert_array_equal(f["x"], np.array([-3.25, 4], np.float32))


def test_pcd_binary_written_by_hand(tmp_path):
    body = struct.pack("<fHd", 1.0, 3, 2.5) + struct.pack("<fHd", -1.0, 65535, 1e300)
    p = _pcd(
        tmp_path / "b.pcd",
        "binary",
        body,
        fields="x ring t",
        size="4 2 8",
        type="F U F",
        count="1 1 1",
    )
    f = read_pcd(p)
    np.testing.assert_array_equal(f["x"], [1.0, -1.0])
    np.testing.assert_array_equal(f["ring"], [3, 65535])
    np.testing.assert_array_equal(f["t"], [2.5, 1e300])
    assert read_pcd_header(p).points == 2


def test_pcd_binary_compressed_is_stored_field_by_field(tmp_path):
    x = np.array([1, 2, 3], "<f4")
    i = np.array([9, 8, 7], "<u2")
    raw = np.frombuffer(x.tobytes() + i.tobytes(), np.uint8)
    packed = lzf_compress(raw)
    body = struct.pack("<II", len(packed), len(raw)) + packed.tobytes()
    p = _pcd(
        tmp_path / "c.pcd",
        "binary_compressed",
        body,
        n=3,
        fields="x intensity",
        size="4 2",
        type="F U",
        count="1 1",
    )
    f = read_pcd(p)
    np.testing.assert_array_equal(f["x"], x)
    np.testing.assert_array_equal(f["intensity"], i)


@pytest.mark.parametrize(
    ("make", "what"),
    [
        (
            lambda p: p.write_bytes(
                b"VERSION 0.7\nSIZE 4\nTYPE F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1\n"
            ),
            "missing FIELDS",
        ),
        (lambda p: _pcd(p, "ascii", b"1 2 3\n", n=1, size="4 4"), "2 SIZE entries for 3"),
        (lambda p: _pcd(p, "ascii", b"1 2 3\n", n=1, type="F F Q"), "unsupported TYPE Q"),
        (
            lambda p: p.write_bytes(
                PCD_HEAD.format(fields="x", size="4", type="F", count="1", n=2, data="ascii")
                .replace("POINTS 2", "POINTS 3")
                .encode()
            ),
            "POINTS 3 != WIDTH",
        ),
        (lambda p: _pcd(p, "ascii", b"1 2 3\n4 5\n"), "holds 5 values"),
        (lambda p: _pcd(p, "ascii", b"1 2 3\n4 5 zz\n"), "bad value in field"),
        (lambda p: _pcd(p, "binary", b"\0" * 20), "binary data truncated: 20 of 24"),
        (
            lambda p: _pcd(p, "binary_compressed", struct.pack("<II", 50, 24) + b"\0" * 10),
            "truncated: 10 of 50",
        ),
        (
            lambda p: _pcd(p, "binary_compressed", struct.pack("<II", 2, 24) + b"\x05a"),
            "LZF data is corrupt",
        ),
        (lambda p: _pcd(p, "lzma", b""), "DATA 'lzma'"),
        (lambda p: p.write_bytes(b"VERSION 0.7\nFIELDS x\n"), "ends before a DATA line"),
    ],
)
def test_corrupt_pcd(tmp_path, make, what):
    p = tmp_path / "bad.pcd"
    make(p)
    with pytest.raises(InputError) as e:
        read_pcd(p)
    assert str(p) in str(e.value) and what in str(e.value)


_DTYPES = ["f4", "f8", "u1", "u2", "u4", "u8", "i1", "i2", "i4", "i8"]


def _random_fields(seed: int, n: int, with_counts: bool) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {c: rng.normal(scale=50, size=n).astype("f4") for c in "xyz"}
    for k in range(rng.integers(1, 5)):
        dt = np.dtype(_DTYPES[rng.integers(len(_DTYPES))])
        shape = (n, int(rng.integers(2, 4))) if with_counts and k == 0 else (n,)
        if dt.kind == "f":
            arr = rng.normal(scale=10.0 ** rng.integers(-3, 6), size=shape).astype(dt)
        else:
            info = np.iinfo(dt)
            arr = rng.integers(info.min, info.max, size=shape, dtype=dt, endpoint=True)
        out[f"f{k}"] = arr
    return out


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(0, 300), enc=st.sampled_from(PCD_ENCODINGS))
def test_pcd_round_trip(seed, n, enc):
    fields = _random_fields(seed, n, with_counts=True)
    with tempfile.TemporaryDirectory() as d:
        write_pcd(Path(d) / "r.pcd", fields, enc)
        back = read_pcd(Path(d) / "r.pcd")
    assert list(back) == list(fields)
    for k, v in fields.items():
        assert back[k].dtype == v.dtype and back[k].shape == v.shape
        np.testing.assert_array_equal(back[k], v)


# -- PLY -------------------------------------------------------------------------------------
def test_ply_ascii_by_hand_with_faces(tmp_path):
    p = tmp_path / "a.ply"
    p.write_text(
        "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 3\n"
        "property float x\nproperty float y\nproperty float z\nproperty uchar ring\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0 1\n1 0.5 0 2\n0 1 -2.5 255\n3 0 1 2\n"
    )
    f = read_ply(p)
    np.testing.assert_array_equal(f["z"], [0, 0, -2.5])
    np.testing.assert_array_equal(f["ring"], np.array([1, 2, 255], np.uint8))


def test_ply_big_endian_by_hand_after_scalar_element(tmp_path):
    head = (
        "ply\nformat binary_big_endian 1.0\nelement meta 1\nproperty int id\n"
        "element vertex 2\nproperty double x\nproperty float y\nproperty float z\n"
        "property ushort t\nend_header\n"
    )
    body = (
        struct.pack(">i", 42)
        + struct.pack(">dffH", 1.25, 2, 3, 7)
        + struct.pack(">dffH", -1, -2, -3, 65000)
    )
    p = tmp_path / "b.ply"
    p.write_bytes(head.encode() + body)
    f = read_ply(p)
    np.testing.assert_array_equal(f["x"], [1.25, -1])
    np.testing.assert_array_equal(f["t"], [7, 65000])
    assert f["t"].dtype == np.uint16


@pytest.mark.parametrize(
    ("text", "what"),
    [
        (b"plx\nformat ascii 1.0\nend_header\n", "not a PLY file"),
        (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n", "not a PLY file"),
        (
            b"ply\nformat ascii 1.0\nelement vertex 2\nproperty half x\nend_header\n",
            "unsupported property",
        ),
        (b"ply\nformat ascii 1.0\nelement face 1\nend_header\n", "no 'vertex' element"),
        (b"ply\nelement vertex 1\nproperty float x\nend_header\n1\n", "no format line"),
        (
            b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n",
            "ascii data truncated",
        ),
        (
            b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n"
            b"end_header\n\0\0\0\0",
            "binary data truncated",
        ),
    ],
)
def test_corrupt_ply(tmp_path, text, what):
    p = tmp_path / "bad.ply"
    p.write_bytes(text)
    with pytest.raises(InputError) as e:
        read_ply(p)
    assert str(p) in str(e.value) and what in str(e.value)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(0, 300), enc=st.sampled_from(PLY_ENCODINGS))
def test_ply_round_trip(seed, n, enc):
    fields = {
        k: v
        for k, v in _random_fields(seed, n, with_counts=False).items()
        if v.dtype.itemsize < 8 or v.dtype.kind == "f"
    }  # PLY has no 64-bit ints
    with tempfile.TemporaryDirectory() as d:
        write_ply(Path(d) / "r.ply", fields, enc)
        back = read_ply(Path(d) / "r.ply")
    assert list(back) == list(fields)
    for k, v in fields.items():
        assert back[k].dtype == v.dtype
        np.testing.assert_array_equal(back[k], v)


def test_ply_rejects_64_bit_ints(tmp_path):
    with pytest.raises(InputError, match="cannot store dtype int64"):
        write_ply(tmp_path / "x.ply", {"x": np.zeros(2, np.int64)})


# -- per-point times and stamps ---------------------------------------------------------------
@pytest.mark.parametrize(
    ("values", "unit", "expected", "start"),
    [
        (np.array([0, 50_000_000, 99_000_000], np.uint32), "ns", [0, 0.05, 0.099], None),
        (np.array([0, 50_000, 100_000], np.uint32), "us", [0, 0.05, 0.1], None),
        (np.array([-0.1, -0.05, 0.0], np.float32), "s", [-0.1, -0.05, 0.0], None),
        (np.array([1.7e9 + 0.02, 1.7e9, 1.7e9 + 0.08]), "s", [0.02, 0, 0.08], 1.7e9),
        (
            np.array([1_700_000_000_000_000_001, 1_700_000_000_050_000_000], np.uint64),
            "ns",
            [0, 0.049999999],
            1.7e9,
        ),
    ],
)
def test_normalise_point_times(values, unit, expected, start):
    t, got_unit, got_start = normalise_point_times(values)
    assert got_unit == unit
    np.testing.assert_allclose(t, expected, atol=1e-12 if unit == "ns" else 1e-6)
    assert got_start == (None if start is None else pytest.approx(start))


@pytest.mark.parametrize(
    ("name", "stamp"),
    [
        ("1700000000.25.pcd", 1700000000.25),
        ("scan_1700000000123456789.pcd", 1700000000.1234568),
        ("1700000000123.ply", 1700000000.123),
        ("000012.pcd", None),
        ("cloud.pcd", None),
    ],
)
def test_name_stamp(name, stamp):
    assert name_stamp(Path(name)) == (None if stamp is None else pytest.approx(stamp))


def _cloud(n: int, seed: int = 0, **extra) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {**{c: rng.normal(size=n).astype("f4") for c in "xyz"}, **extra}


def test_folder_natural_sort_index_stamps_and_fields(tmp_path):
    for i in (10, 2, 1):
        write_pcd(
            tmp_path / f"scan{i}.pcd",
            _cloud(
                4,
                i,
                intensity=np.full(4, i, "f4"),
                t=np.arange(4, dtype=np.uint32) * 25_000_000,
                ring=np.arange(4, dtype=np.uint16),
                label=np.array([1, 2, 3, 4], np.uint32),
            ),
        )
    assert detect(tmp_path).kind == "point-files"
    reader = PointFileReader(tmp_path)
    scans = list(reader.scans())
    assert [s.intensity[0] for s in scans] == [1, 2, 10]
    assert [s.stamp for s in scans] == pytest.approx([0, 0.1, 0.2])
    np.testing.assert_allclose(scans[0].time_offsets, [0, 0.025, 0.05, 0.075])
    np.testing.assert_array_equal(scans[0].ring, [0, 1, 2, 3])
    np.testing.assert_array_equal(scans[0].labels, [1, 2, 3, 4])
    info = reader.info()
    assert any("index * 0.1" in n for n in info.notes)
    assert any("'t' (uint32) read as ns" in n for n in info.notes)
    assert info.streams[0].fields == ["x", "y", "z", "intensity", "t", "ring", "label"]


def test_times_file_and_kitti_poses_beside(tmp_path):
    for i in range(2):
        write_ply(tmp_path / f"{i:06d}.ply", _cloud(3, i))
    (tmp_path / "times.txt").write_text("5.0\n5.5\n")
    (tmp_path / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 1 0 1 0 0 0 0 1 0\n")
    reader = PointFileReader(tmp_path)
    assert [s.stamp for s in reader] == [5.0, 5.5]
    gt = reader.ground_truth()
    np.testing.assert_array_equal(gt.stamps, [5.0, 5.5])
    np.testing.assert_array_equal(gt.positions[1], [1, 0, 0])
    assert [s.kind for s in reader.info().streams] == ["lidar", "poses"]


def test_name_stamps_and_tum_poses_argument(tmp_path):
    for t in ("1700000000.5", "1700000000.25"):  # decimal names sort by value, not by text
        write_pcd(tmp_path / f"{t}.pcd", _cloud(2), "ascii")
    tum = tmp_path / "gt.tum"
    tum.write_text("1700000000.25 0 0 0 0 0 0 1\n1700000000.5 1 0 0 0 0 0 1\n")
    reader = PointFileReader(tmp_path, poses=tum)
    assert [s.stamp for s in reader] == [1700000000.25, 1700000000.5]
    np.testing.assert_array_equal(reader.ground_truth().stamps, [1700000000.25, 1700000000.5])
    assert "file names" in reader.info().notes[0]


def test_duplicate_name_stamps_and_missing_poses(tmp_path):
    write_pcd(tmp_path / "a_1700000000.5.pcd", _cloud(1))
    write_pcd(tmp_path / "b_1700000000.5.pcd", _cloud(1))
    with pytest.raises(InputError, match="carry the same timestamp"):
        PointFileReader(tmp_path)
    with pytest.raises(InputError, match="poses file not found"):
        PointFileReader(tmp_path / "a_1700000000.5.pcd", poses=tmp_path / "nope.txt")


def test_missing_xyz_nan_points_and_empty_file(tmp_path, caplog):
    write_pcd(tmp_path / "noz.pcd", {"x": np.zeros(2, "f4"), "y": np.zeros(2, "f4")})
    with pytest.raises(InputError, match=r"noz\.pcd \[FIELDS\]: no z field"):
        PointFileReader(tmp_path / "noz.pcd")[0]
    write_pcd(
        tmp_path / "nan.pcd",
        {"x": np.array([1, np.nan, 3], "f4"), "y": np.zeros(3, "f4"), "z": np.zeros(3, "f4")},
    )
    write_ply(tmp_path / "empty.ply", {c: np.zeros(0, "f4") for c in "xyz"})
    with caplog.at_level(logging.WARNING):
        nan_scan = PointFileReader(tmp_path / "nan.pcd")[0]
        empty = PointFileReader(tmp_path / "empty.ply")[0]
    np.testing.assert_array_equal(nan_scan.points[:, 0], [1, 3])
    assert len(empty) == 0
    assert "dropped 1 of 3 points" in caplog.text and "empty scan" in caplog.text


@pytest.mark.parametrize("suffix", [".pcd", ".ply"])
def test_write_scan_round_trip(tmp_path, suffix):
    from mapweave.types import Scan

    rng = np.random.default_rng(1)
    scan = Scan(
        3.0,
        rng.normal(size=(50, 3)),
        intensity=rng.random(50),
        time_offsets=np.linspace(0, 0.1, 50),
        ring=np.arange(50) % 16,
        labels=rng.integers(0, 260, 50).astype(np.int32),
        instances=rng.integers(0, 5, 50).astype(np.int32),
    )
    write_scan(tmp_path / f"s{suffix}", scan)
    back = PointFileReader(tmp_path / f"s{suffix}")[0]
    for name in ("points", "intensity", "time_offsets", "ring", "labels", "instances"):
        np.testing.assert_array_equal(getattr(back, name), getattr(scan, name))
    with pytest.raises(InputError, match="cannot write a scan"):
        write_scan(tmp_path / "s.xyz", scan)


@pytest.mark.realdata
def test_real_scan_through_pcd_and_ply(semantickitti_seq, tmp_path):
    """SemanticKITTI scan 0 -> PCD/PLY -> PointFileReader equals a direct np.fromfile read."""
    from mapweave.io.kitti import KittiSequenceReader

    scan = KittiSequenceReader(semantickitti_seq)[0]
    direct = np.fromfile(semantickitti_seq / "velodyne" / "000000.bin", "<f4").reshape(-1, 4)
    raw_labels = np.fromfile(semantickitti_seq / "labels" / "000000.label", "<u4")
    for k, enc in enumerate(PCD_ENCODINGS):
        write_pcd(tmp_path / f"{k}.pcd", scan_fields(scan), enc)
    write_ply(tmp_path / "3.ply", scan_fields(scan), "binary_big_endian")
    for back in PointFileReader(tmp_path):
        np.testing.assert_array_equal(back.points, direct[:, :3])
        np.testing.assert_array_equal(back.intensity, direct[:, 3])
        np.testing.assert_array_equal(back.labels, raw_labels & 0xFFFF)
    out = subprocess.run(
        [sys.executable, "-m", "mapweave.cli", "info", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
        env={**os.environ, "COLUMNS": "200"},
    )
    assert out.returncode == 0, out.stderr
    assert "point-files" in out.stdout and "x,y,z,intensity,label,instance" in out.stdout
