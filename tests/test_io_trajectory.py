"""TUM / KITTI trajectory files: hand-written values, bad lines, round trips, evo, real data."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from conftest import shared_path
from mapweave.errors import InputError
from mapweave.io.trajectory import (
    detect_format,
    read_kitti,
    read_trajectory,
    write_kitti,
    write_trajectory,
    write_tum,
)
from mapweave.types import Trajectory

RZ90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])


def _write(tmp_path: Path, text: str, name: str = "traj.txt") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_tum_hand_values_with_comments_and_blank_lines(tmp_path):
    s = np.sqrt(0.5)
    p = _write(tmp_path, f"# t x y z qx qy qz qw\n\n1.5 1 2 3 0 0 0 1\n  \n2.5 4 5 6 0 0 {s} {s}\n")
    traj = read_trajectory(p)
    assert detect_format(p) == "tum"
    np.testing.assert_array_equal(traj.stamps, [1.5, 2.5])
    np.testing.assert_array_equal(traj.positions, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_allclose(traj.poses[0, :3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(traj.poses[1, :3, :3], RZ90, atol=1e-15)


def test_kitti_hand_values_and_default_stamps(tmp_path):
    p = _write(tmp_path, "0 -1 0 10 1 0 0 20 0 0 1 30\n1 0 0 0 0 1 0 0 0 0 1 0.5\n")
    assert detect_format(p) == "kitti"
    traj = read_trajectory(p)
    np.testing.assert_allclose(traj.stamps, [0.0, 0.1])
    np.testing.assert_array_equal(traj.poses[0, :3, :3], RZ90)
    np.testing.assert_array_equal(traj.poses[0, :3, 3], [10, 20, 30])
    np.testing.assert_array_equal(traj.poses[1, 3], [0, 0, 0, 1])
    np.testing.assert_array_equal(read_kitti(p, stamps=[5.0, 6.0]).stamps, [5.0, 6.0])


@pytest.mark.parametrize(
    ("text", "line", "what"),
    [
        ("0 0 0 0 0 0 0 1\n1 0 0 x 0 0 0 1\n", 2, "not a number"),
        ("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n", 2, "expected 8"),
        ("# c\n1 2 3\n", 2, "expected 8 (TUM"),
        ("0 0 0 0 0 0 0 1\n0 1 0 0 0 0 0 1\n", 2, "does not increase"),
        ("0 0 0 0 0 0 0 0\n", 1, "quaternion is zero"),
        ("0 0 0 0 0 0 0 1\n1 0 0 nan 0 0 0 1\n", 2, "NaN"),
    ],
)
def test_malformed_tum_lines_name_file_and_line(tmp_path, text, line, what):
    p = _write(tmp_path, text)
    with pytest.raises(InputError) as e:
        read_trajectory(p)
    assert str(p) in str(e.value) and f"line {line}" in str(e.value) and what in str(e.value)


def test_malformed_kitti_lines(tmp_path):
    p = _write(tmp_path, "1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(InputError, match=r"line 2.*not a rotation"):
        read_kitti(p)
    p = _write(tmp_path, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(InputError, match=r"line 2.*expected 12"):
        read_trajectory(p, fmt="kitti")
    with pytest.raises(InputError, match="no poses"):
        read_trajectory(_write(tmp_path, "# only a comment\n"))


def _random_trajectory(seed: int, n: int) -> Trajectory:
    rng = np.random.default_rng(seed)
    stamps = np.cumsum(rng.uniform(1e-3, 1.0, n)) + rng.uniform(0, 2e9)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.normal(scale=100.0, size=(n, 3))
    return Trajectory(stamps, poses)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 40))
def test_tum_round_trip(seed, n):
    traj = _random_trajectory(seed, n)
    with tempfile.TemporaryDirectory() as d:
        write_tum(Path(d) / "t.tum", traj)
        back = read_trajectory(Path(d) / "t.tum")
    np.testing.assert_array_equal(back.stamps, traj.stamps)
    np.testing.assert_array_equal(back.positions, traj.positions)
    np.testing.assert_allclose(back.poses[:, :3, :3], traj.poses[:, :3, :3], atol=1e-14)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 40))
def test_kitti_round_trip_is_exact(seed, n):
    traj = _random_trajectory(seed, n)
    with tempfile.TemporaryDirectory() as d:
        write_trajectory(Path(d) / "k.txt", traj, fmt="kitti")
        back = read_trajectory(Path(d) / "k.txt", stamps=traj.stamps)
    np.testing.assert_array_equal(back.poses, traj.poses)
    np.testing.assert_array_equal(back.stamps, traj.stamps)


def test_written_files_are_readable_by_evo(tmp_path):
    file_interface = pytest.importorskip("evo.tools.file_interface")
    traj = _random_trajectory(3, 10)
    write_tum(tmp_path / "t.tum", traj)
    write_kitti(tmp_path / "k.txt", traj)
    tum = file_interface.read_tum_trajectory_file(str(tmp_path / "t.tum"))
    kitti = file_interface.read_kitti_poses_file(str(tmp_path / "k.txt"))
    np.testing.assert_allclose(tum.timestamps, traj.stamps)
    np.testing.assert_allclose(np.array(tum.poses_se3), traj.poses, atol=1e-12)
    np.testing.assert_allclose(np.array(kitti.poses_se3), traj.poses, atol=1e-12)


def test_unknown_format_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="unknown trajectory format"):
        write_trajectory(tmp_path / "x.txt", _random_trajectory(0, 2), fmt="csv")


@pytest.mark.realdata
def test_real_kitti_ground_truth_file():
    path = shared_path("semantickitti", "sequences", "00", "poses_full_seq00.txt")
    traj = read_trajectory(path)
    assert len(traj) == 4541
    np.testing.assert_allclose(traj.poses[0], np.eye(4), atol=1e-6)
    # sequence 00 is ~3.7 km long (KITTI odometry benchmark)
    assert 3500 < traj.path_length() < 3900
