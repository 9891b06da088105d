"""``calib.yaml``: a camera-LiDAR extrinsic as ``mapweave calibrate`` writes it and ``mapweave
map --calib`` / ``calibrate --init`` read it.

Fields: ``format_version`` (1), ``T_cam_lidar`` (4x4 nested list, LiDAR points -> camera optical
frame, metres), optional ``time_offset`` (s: the images were taken at their stamp + this),
and, when written by ``calibrate``, ``residual_px`` (before / after) and a free ``notes`` map.
An ``--init`` file needs only ``T_cam_lidar`` (and optionally ``time_offset``); its format
version may be left out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_write_bytes, atomic_write_text
from mapweave.io.textfile import read_text
from mapweave.io.versions import check_format_version

FORMAT_VERSION = 1


@dataclass
class Calibration:
    """A camera-LiDAR extrinsic and the camera's time offset."""

    T_cam_lidar: np.ndarray
    time_offset: float = 0.0
    extra: dict = field(default_factory=dict)


def read_calibration(path: str | Path) -> Calibration:
    """The extrinsic of a calib.yaml; InputError naming the file and field when malformed
    (not YAML, no ``T_cam_lidar``, not 4x4 numbers, not rigid, last row not 0 0 0 1)."""
    import yaml

    path = Path(path)
    text = read_text(path, what="calibration file (YAML)", limit=1 << 20)
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise InputError(f"not YAML: {str(e).splitlines()[0]}", path=path) from None
    if not isinstance(doc, dict):
        raise InputError("expected a YAML mapping with T_cam_lidar", path=path)
    if "format_version" in doc:
        check_format_version(doc["format_version"], FORMAT_VERSION, path=path, what="calib file")
    if "T_cam_lidar" not in doc:
        raise InputError("missing (expected a 4x4 nested list)", path=path, field="T_cam_lidar")
    T = _matrix(doc["T_cam_lidar"], path)
    dt = doc.get("time_offset", 0.0)
    if isinstance(dt, bool) or not isinstance(dt, int | float) or not np.isfinite(dt):
        raise InputError(
            f"expected a number of seconds, got {dt!r}", path=path, field="time_offset"
        )
    if abs(dt) > 1.0:
        raise InputError(
            f"{dt} s: expected a camera time offset under 1 s", path=path, field="time_offset"
        )
    return Calibration(T, float(dt))


def _matrix(value, path: Path) -> np.ndarray:
    bad = "expected a 4x4 nested list of numbers (rows), e.g. [[1,0,0,0],...,[0,0,0,1]]"
    ok_shape = (
        isinstance(value, list)
        and len(value) == 4
        and all(isinstance(r, list) and len(r) == 4 for r in value)
    )
    if not ok_shape:
        raise InputError(bad, path=path, field="T_cam_lidar")
    if any(isinstance(v, bool) or not isinstance(v, int | float) for r in value for v in r):
        raise InputError(bad + " (found a non-number)", path=path, field="T_cam_lidar")
    T = np.asarray(value, np.float64)
    if not np.all(np.isfinite(T)):
        raise InputError("contains NaN or inf", path=path, field="T_cam_lidar")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise InputError("last row must be 0 0 0 1", path=path, field="T_cam_lidar")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise InputError(
            "the rotation block is not a rotation (R R^T != I or det < 0)",
            path=path,
            field="T_cam_lidar",
        )
    return T


def calibration_yaml(cal: Calibration) -> str:
    """The YAML text of a calib file (the matrix one row per line)."""
    import yaml

    rows = ",\n".join("  [" + ", ".join(f"{v:.9g}" for v in row) + "]" for row in cal.T_cam_lidar)
    rest = {"time_offset": float(cal.time_offset), **cal.extra}
    return (
        f"format_version: {FORMAT_VERSION}\n"
        "# LiDAR points -> camera optical frame (z forward, x right, y down), metres\n"
        f"T_cam_lidar: [\n{rows}]\n" + yaml.safe_dump(rest, sort_keys=False)
    )


def write_calibration(path: str | Path, cal: Calibration) -> None:
    """Write ``cal`` atomically."""
    atomic_write_text(path, calibration_yaml(cal))


def write_png(path: str | Path, rgb: np.ndarray) -> None:
    """An RGB (H, W, 3) uint8 picture as a PNG, atomically."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise InputError("could not encode the picture as PNG", path=path)
    atomic_write_bytes(path, buf.tobytes())
