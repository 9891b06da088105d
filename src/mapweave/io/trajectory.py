"""TUM and KITTI trajectory files <-> :class:`mapweave.types.Trajectory`.

TUM: one pose per line, ``t x y z qx qy qz qw`` (quaternion in ROS/scipy order, w last).
KITTI: one pose per line, the 12 numbers of the 3x4 matrix ``[R | t]`` row-major; the format has
no stamps, so the caller supplies them (``stamps=``) or they are ``index * 0.1`` s.
Matrix (read only): four lines of 4 numbers per pose, the 4x4 ``T_world_sensor`` row-major with
the pose's stamp in place of the last row's 1 (``0 0 0 stamp``; BALM's ``alidarPose.csv``).

Both readers skip blank lines and ``#`` comments, and name the file and line of any malformed
entry. Writers go through :mod:`mapweave.io.atomic`, start with a ``#`` comment carrying the
format version (evo and the TUM tools skip ``#`` lines) and write floats with ``repr`` so a
write/read round trip is exact (TUM rotations are exact to quaternion round-off, ~1e-16).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_open
from mapweave.io.textfile import read_text
from mapweave.types import Trajectory

FORMAT_VERSION = 1
FORMATS = ("tum", "kitti")
_NUMBERS = {"tum": 8, "kitti": 12, "matrix": 4}
DEFAULT_SPACING = 0.1  # s, between KITTI poses when no stamps are given
_ROTATION_TOL = 1e-3  # max |R^T R - I| accepted in a KITTI line


def _data_lines(path: Path) -> Iterator[tuple[int, list[str]]]:
    """(line number, tokens) of every non-blank, non-comment line."""
    text = read_text(path, what="trajectory file (TUM or KITTI)")
    for n, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if line:
            yield n, line.replace(",", " ").split()


def _parse_numbers(path: Path, n: int, tokens: list[str], expected: int, fmt: str) -> np.ndarray:
    if len(tokens) != expected:
        raise InputError(
            f"expected {expected} numbers ({fmt} format), got {len(tokens)}",
            path=path,
            field=f"line {n}",
        )
    try:
        values = np.array([float(t) for t in tokens])
    except ValueError as e:
        raise InputError(f"not a number: {e}", path=path, field=f"line {n}") from e
    if not np.all(np.isfinite(values)):
        raise InputError("contains NaN or inf", path=path, field=f"line {n}")
    return values


def detect_format(path: str | Path) -> str:
    """'tum' (8 numbers a line), 'kitti' (12) or 'matrix' (4), from the first data line."""
    path = Path(path)
    for n, tokens in _data_lines(path):
        for fmt, count in _NUMBERS.items():
            if len(tokens) == count:
                return fmt
        raise InputError(
            f"{len(tokens)} values; expected 8 (TUM: t x y z qx qy qz qw), 12 "
            "(KITTI: 3x4 row-major) or 4 (4x4 matrix rows, the stamp in the last row)",
            path=path,
            field=f"line {n}",
        )
    raise InputError("trajectory file holds no poses", path=path)


def read_tum(path: str | Path) -> Trajectory:
    """A TUM file; stamps must increase strictly (the offending line is named otherwise)."""
    from mapweave.geometry import pose_from_tq

    path = Path(path)
    rows, lines = [], []
    for n, tokens in _data_lines(path):
        row = _parse_numbers(path, n, tokens, 8, "TUM: t x y z qx qy qz qw")
        if np.linalg.norm(row[4:]) < 1e-9:
            raise InputError("quaternion is zero", path=path, field=f"line {n}")
        if rows and row[0] <= rows[-1][0]:
            raise InputError(
                f"timestamp {float(row[0])} does not increase (previous line "
                f"{lines[-1]}: {float(rows[-1][0])})",
                path=path,
                field=f"line {n}",
            )
        rows.append(row)
        lines.append(n)
    if not rows:
        raise InputError("trajectory file holds no poses", path=path)
    data = np.array(rows)
    return Trajectory(data[:, 0], pose_from_tq(data[:, 1:4], data[:, 4:8]))


def read_kitti_poses(path: str | Path) -> np.ndarray:
    """(N, 4, 4) poses of a KITTI file; rotations must be orthonormal to 1e-3."""
    path = Path(path)
    poses = []
    for n, tokens in _data_lines(path):
        T = np.eye(4)
        T[:3, :4] = _parse_numbers(path, n, tokens, 12, "KITTI: 3x4 row-major").reshape(3, 4)
        R = T[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > _ROTATION_TOL or np.linalg.det(R) < 0:
            raise InputError("the 3x3 part is not a rotation matrix", path=path, field=f"line {n}")
        poses.append(T)
    if not poses:
        raise InputError("trajectory file holds no poses", path=path)
    return np.array(poses)


def read_matrix(path: str | Path) -> Trajectory:
    """A matrix-rows file: 4 lines per pose, the last ``0 0 0 stamp``; stamps must increase."""
    path = Path(path)
    rows = [
        (n, _parse_numbers(path, n, tokens, 4, "matrix: 4 numbers a line"))
        for n, tokens in _data_lines(path)
    ]
    if not rows:
        raise InputError("trajectory file holds no poses", path=path)
    if len(rows) % 4:
        raise InputError(
            f"{len(rows)} rows: expected 4 per pose (a 4x4 matrix, the stamp in the last row)",
            path=path,
            field=f"line {rows[-1][0]}",
        )
    poses, stamps = [], []
    for k in range(0, len(rows), 4):
        T = np.array([r for _, r in rows[k : k + 4]])
        n = rows[k][0]
        if np.abs(T[3, :3]).max() > 1e-9:
            raise InputError(
                "the last row must be 0 0 0 stamp", path=path, field=f"line {rows[k + 3][0]}"
            )
        R = T[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > _ROTATION_TOL or np.linalg.det(R) < 0:
            raise InputError("the 3x3 part is not a rotation matrix", path=path, field=f"line {n}")
        if stamps and T[3, 3] <= stamps[-1]:
            raise InputError(
                f"timestamp {float(T[3, 3])} does not increase (previous {stamps[-1]})",
                path=path,
                field=f"line {rows[k + 3][0]}",
            )
        stamps.append(float(T[3, 3]))
        T[3] = (0.0, 0.0, 0.0, 1.0)
        poses.append(T)
    return Trajectory(np.array(stamps), np.array(poses))


def read_kitti(path: str | Path, stamps: np.ndarray | None = None) -> Trajectory:
    """A KITTI trajectory with ``stamps`` (default ``index * 0.1`` s)."""
    poses = read_kitti_poses(path)
    if stamps is None:
        stamps = np.arange(len(poses)) * DEFAULT_SPACING
    stamps = np.asarray(stamps, dtype=np.float64)
    if len(stamps) < len(poses):
        raise InputError(f"{len(poses)} poses but only {len(stamps)} stamps", path=path)
    return Trajectory(stamps[: len(poses)], poses)


def read_trajectory(
    path: str | Path, fmt: str | None = None, stamps: np.ndarray | None = None
) -> Trajectory:
    """A TUM, KITTI or matrix trajectory; ``fmt`` is detected from the first line when
    omitted."""
    fmt = fmt or detect_format(path)
    if fmt == "tum":
        return read_tum(path)
    if fmt == "matrix":
        return read_matrix(path)
    if fmt == "kitti":
        return read_kitti(path, stamps)
    raise InputError(f"unknown trajectory format {fmt!r} (expected one of {FORMATS})", path=path)


def _line(values) -> str:
    return " ".join(repr(float(v)) for v in values) + "\n"


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """Write ``t x y z qx qy qz qw`` lines (quaternions with w >= 0)."""
    from mapweave.geometry import matrix_to_quat

    q = matrix_to_quat(traj.poses[:, :3, :3]).reshape(-1, 4)
    with atomic_open(path, "w") as f:
        f.write(f"# mapweave trajectory format {FORMAT_VERSION}: tum (t x y z qx qy qz qw)\n")
        for t, T, qi in zip(traj.stamps, traj.poses, q, strict=True):
            f.write(_line([t, *T[:3, 3], *qi]))


def write_kitti(path: str | Path, traj: Trajectory) -> None:
    """Write the 3x4 row-major pose matrices (stamps are not stored by this format)."""
    with atomic_open(path, "w") as f:
        f.write(
            f"# mapweave trajectory format {FORMAT_VERSION}: kitti (3x4 row-major, no stamps)\n"
        )
        for T in traj.poses:
            f.write(_line(T[:3, :4].reshape(-1)))


def write_trajectory(path: str | Path, traj: Trajectory, fmt: str = "tum") -> None:
    """Write ``traj`` as ``fmt`` ('tum' or 'kitti')."""
    if fmt == "tum":
        write_tum(path, traj)
    elif fmt == "kitti":
        write_kitti(path, traj)
    else:
        raise InputError(
            f"unknown trajectory format {fmt!r} (expected one of {FORMATS})", path=path
        )
