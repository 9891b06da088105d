"""A PCD/PLY file, or a folder of them, read as a stream of Scans.

Fields: x, y, z are required; intensity (intensity/remission/reflectance/i), per-point time
(t/time/timestamp/offset_time), ring (ring/channel/line), label and instance are mapped when
present. Scan stamps come, in this order of preference, from a times file (``times=`` or
times.txt in the folder), a timestamp in the file names, a scan rate (``rate=`` Hz: ``index /
rate`` s, from the poses file's first stamp when it has stamps), the stamps of a poses file
with one stamped pose per scan (TUM, or the matrix rows of BALM's alidarPose.csv), or ``index *
0.1`` s; ``info()`` says which. Ground truth comes from a TUM, KITTI or matrix-rows poses file
(``poses=`` or poses.txt / poses.tum / poses.csv / alidarPose.csv beside the data), the format
detected from its first line.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.base import InputInfo, Reader, StreamInfo
from mapweave.io.kitti import drop_non_finite, natural_key, read_times
from mapweave.types import Scan, Trajectory

log = logging.getLogger(__name__)

SUFFIXES = (".pcd", ".ply")
DEFAULT_SPACING = 0.1
POSES_NAMES = ("poses.txt", "poses.tum", "poses.csv", "alidarPose.csv")
INTENSITY_FIELDS = ("intensity", "remission", "reflectance", "i")
TIME_FIELDS = ("t", "time", "timestamp", "offset_time")
RING_FIELDS = ("ring", "channel", "line")
MAX_SWEEP = 1.0  # s: the longest sweep a per-point time span is taken to cover
EPOCH_MIN = 1e6  # s: per-point times above this are absolute (epoch) times
_UNITS = ((1.0, "s"), (1e-3, "ms"), (1e-6, "us"), (1e-9, "ns"))
_NAME_DIGITS = {10: 1.0, 13: 1e-3, 16: 1e-6, 19: 1e-9}


def normalise_point_times(values: np.ndarray) -> tuple[np.ndarray, str, float | None]:
    """Per-point times in any numeric type and unit -> (offsets s, unit, absolute start).

    The unit is guessed from the span: the largest of s/ms/us/ns (integers: ms/us/ns) in
    which the span is at most 1 s. Approximate: a partial sweep lasting under ~1 ms stored in
    ns may be read as us. Absolute (epoch) times become offsets from their minimum, which is
    returned as the absolute start; relative times are kept as they are (they may be < 0).
    """
    raw = np.asarray(values).reshape(-1)
    if raw.size == 0:
        return np.zeros(0), "s", None
    is_int = raw.dtype.kind in "iu"
    low = raw.min()
    # integers: subtract in int64 so 19-digit epoch nanoseconds keep their precision
    rel = (raw.astype(np.int64) - np.int64(low)) if is_int else raw.astype(np.float64) - low
    span = float(rel.max())
    units = _UNITS[1:] if is_int else _UNITS
    scale, unit = next(((s, u) for s, u in units if span * s <= MAX_SWEEP), _UNITS[-1])
    start = float(low) * scale
    if start > EPOCH_MIN:
        return rel.astype(np.float64) * scale, unit, start
    return raw.astype(np.float64) * scale, unit, None


def name_stamp(path: Path) -> float | None:
    """The timestamp in a file name (the last number: 's.frac', or 10/13/16/19 digits)."""
    numbers = re.findall(r"\d+(?:\.\d+)?", path.stem)
    if not numbers:
        return None
    last = numbers[-1]
    if "." in last:
        return float(last)
    scale = _NAME_DIGITS.get(len(last))
    return None if scale is None else int(last) * scale


def read_point_file(path: str | Path) -> dict[str, np.ndarray]:
    """All fields of a PCD or PLY file: name -> array."""
    path = Path(path)
    if path.suffix.lower() == ".pcd":
        from mapweave.io.pcd import read_pcd

        return read_pcd(path)
    if path.suffix.lower() == ".ply":
        from mapweave.io.ply import read_ply

        return read_ply(path)
    raise InputError(f"not a point file (expected one of {SUFFIXES})", path=path)


def _pick(fields: dict[str, np.ndarray], names: tuple[str, ...]) -> tuple[str, np.ndarray] | None:
    lower = {k.lower(): k for k in fields}
    for n in names:
        if n in lower and fields[lower[n]].ndim == 1:
            return lower[n], fields[lower[n]]
    return None


def fields_to_scan(fields: dict[str, np.ndarray], stamp: float, index: int, path: Path) -> Scan:
    """A Scan from named point fields (NaN/inf points dropped with a warning)."""
    missing = [c for c in "xyz" if c not in fields or fields[c].ndim != 1]
    if missing:
        raise InputError(
            f"no {'/'.join(missing)} field (has: {', '.join(fields)})", path=path, field="FIELDS"
        )
    points = np.stack([fields[c] for c in "xyz"], axis=1).astype(np.float32)
    if len(points) == 0:
        log.warning("%s: empty scan (0 points)", path)
    extras = {}
    if (hit := _pick(fields, INTENSITY_FIELDS)) is not None:
        extras["intensity"] = hit[1]
    if (hit := _pick(fields, TIME_FIELDS)) is not None:
        extras["time_offsets"] = normalise_point_times(hit[1])[0]
    if (hit := _pick(fields, RING_FIELDS)) is not None:
        extras["ring"] = hit[1].astype(np.int32)
    if (hit := _pick(fields, ("label",))) is not None:
        label = hit[1].astype(np.int64)
        if hit[1].dtype == np.uint32 and np.any(label >> 16):  # SemanticKITTI packing
            extras["instances"] = (label >> 16).astype(np.int32)
            label = label & 0xFFFF
        extras["labels"] = label.astype(np.int32)
    if "instances" not in extras and (hit := _pick(fields, ("instance",))) is not None:
        extras["instances"] = hit[1].astype(np.int32)
    return drop_non_finite(Scan(stamp, points, index=index, **extras), path)


def scan_fields(scan: Scan) -> dict[str, np.ndarray]:
    """The inverse of :func:`fields_to_scan`: named arrays ready for write_pcd / write_ply.

    Types are fixed so every format can store them: float32 x/y/z/intensity, float64 ``t``
    (seconds), uint16 ring, int32 label and instance.
    """
    out = {c: scan.points[:, k] for k, c in enumerate("xyz")}
    for name, key, dtype in (
        ("intensity", "intensity", np.float32),
        ("time_offsets", "t", np.float64),
        ("ring", "ring", np.uint16),
        ("labels", "label", np.int32),
        ("instances", "instance", np.int32),
    ):
        if getattr(scan, name) is not None:
            out[key] = np.asarray(getattr(scan, name)).astype(dtype)
    return out


def write_scan(path: str | Path, scan: Scan, encoding: str | None = None) -> None:
    """Write a Scan as PCD or PLY (chosen by the suffix), per-point extras as fields.

    ``encoding`` defaults to binary_compressed for PCD and binary_little_endian for PLY.
    """
    path = Path(path)
    fields = scan_fields(scan)
    if path.suffix.lower() == ".pcd":
        from mapweave.io.pcd import write_pcd

        write_pcd(path, fields, encoding or "binary_compressed")
    elif path.suffix.lower() == ".ply":
        from mapweave.io.ply import write_ply

        write_ply(path, fields, encoding or "binary_little_endian")
    else:
        raise InputError(f"cannot write a scan here (expected one of {SUFFIXES})", path=path)


class PointFileReader(Reader):
    """A single PCD/PLY file or a folder of them (natural sort by name)."""

    kind = "point-files"
    takes_stamps = True

    def __init__(
        self,
        path: str | Path,
        poses: str | Path | None = None,
        times: str | Path | None = None,
        rate: float | None = None,
    ):
        super().__init__(path)
        if self.path.is_file():
            self.files, folder = [self.path], self.path.parent
        else:
            self.files, folder = (
                sorted(
                    (f for f in self.path.iterdir() if f.suffix.lower() in SUFFIXES),
                    key=natural_key,
                ),
                self.path,
            )
        if not self.files:
            raise InputError(f"no point files ({'/'.join(SUFFIXES)})", path=self.path)
        if rate is not None and not (np.isfinite(rate) and rate > 0):
            raise InputError(f"scan rate must be > 0 Hz (got {rate})", field="--rate")
        self.poses_path = (
            Path(poses)
            if poses is not None
            else next((folder / n for n in POSES_NAMES if (folder / n).is_file()), None)
        )
        if self.poses_path is not None and not self.poses_path.is_file():
            raise InputError("poses file not found", path=self.poses_path, field="--poses")
        self.stamps, self.stamp_source = self._stamps(times, folder, rate)

    def _pose_stamps(self) -> np.ndarray | None:
        """The stamps of a stamped poses file (TUM, matrix rows), None for KITTI / none."""
        from mapweave.io.trajectory import detect_format, read_trajectory

        if self.poses_path is None or detect_format(self.poses_path) == "kitti":
            return None
        return read_trajectory(self.poses_path).stamps

    def _stamps(self, times, folder: Path, rate: float | None) -> tuple[np.ndarray, str]:
        times = (
            Path(times)
            if times is not None
            else (folder / "times.txt" if self.path.is_dir() else None)
        )
        if times is not None and times.is_file():
            stamps = read_times(times)
            if len(stamps) < len(self.files):
                raise InputError(
                    f"{len(stamps)} stamps for {len(self.files)} point files", path=times
                )
            return stamps[: len(self.files)], f"stamps from {times.name}"
        named = [name_stamp(f) for f in self.files]
        if all(s is not None for s in named):
            order = np.argsort(named, kind="stable")
            self.files = [self.files[i] for i in order]
            stamps = np.asarray(named)[order]
            dup = np.flatnonzero(np.diff(stamps) <= 0)
            if dup.size:
                a, b = self.files[dup[0]], self.files[dup[0] + 1]
                raise InputError(f"{a.name} and {b.name} carry the same timestamp", path=self.path)
            return stamps, "stamps from the file names"
        pose_stamps = self._pose_stamps()
        if rate is not None:
            start = float(pose_stamps[0]) if pose_stamps is not None else 0.0
            return start + np.arange(len(self.files)) / rate, f"stamps from the rate {rate:g} Hz"
        if pose_stamps is not None:
            if len(pose_stamps) == len(self.files):
                return pose_stamps, f"stamps from {self.poses_path.name} (one pose per scan)"
            log.warning(
                "%s: %d stamped poses for %d scans: not used as scan stamps",
                self.poses_path,
                len(pose_stamps),
                len(self.files),
            )
        spacing = np.arange(len(self.files)) * DEFAULT_SPACING
        return spacing, (
            f"no times file, timestamped names or stamped poses: stamps are index * "
            f"{DEFAULT_SPACING} s (give the scan rate with --rate)"
        )

    def __len__(self) -> int:
        return len(self.files)

    def frame_count(self) -> int:
        return len(self)

    def __getitem__(self, i: int) -> Scan:
        if not -len(self) <= i < len(self):
            raise IndexError(f"scan {i} out of range (0..{len(self) - 1})")
        i %= len(self)
        return fields_to_scan(
            read_point_file(self.files[i]), float(self.stamps[i]), i, self.files[i]
        )

    def messages(self, kinds: tuple[str, ...] | None = None) -> Iterator[Scan]:
        """Every scan in order (the only stream: ``kinds`` is not needed)."""
        for i in range(len(self)):
            yield self[i]

    def ground_truth(self) -> Trajectory | None:
        """The poses file: TUM and matrix rows as stored; KITTI with the scans' stamps (index *
        0.1 s when it holds more poses than there are scans)."""
        from mapweave.io.trajectory import detect_format, read_kitti_poses, read_trajectory

        if self.poses_path is None:
            return None
        if detect_format(self.poses_path) != "kitti":
            return read_trajectory(self.poses_path)
        poses = read_kitti_poses(self.poses_path)
        stamps = self.stamps[: len(poses)]
        if len(poses) > len(self.stamps):
            log.warning(
                "%s: %d poses for %d scans; pose stamps are index * %g s",
                self.poses_path,
                len(poses),
                len(self.stamps),
                DEFAULT_SPACING,
            )
            stamps = np.arange(len(poses)) * DEFAULT_SPACING
        return Trajectory(stamps, poses)

    def _header(self) -> tuple[str, list[str]]:
        f = self.files[0]
        if f.suffix.lower() == ".pcd":
            from mapweave.io.pcd import read_pcd_header

            h = read_pcd_header(f)
            return f"pcd ({h.data})", [n for n in h.fields if n != "_"]
        from mapweave.io.ply import read_ply_header

        h = read_ply_header(f)
        return f"ply ({h.encoding})", [n for n, _ in h.vertex(f)[0].properties]

    def info(self) -> InputInfo:
        msgtype, fields = self._header()
        notes = [self.stamp_source]
        first = read_point_file(self.files[0])
        if (hit := _pick(first, TIME_FIELDS)) is not None:
            _, unit, start = normalise_point_times(hit[1])
            notes.append(
                f"per-point time field {hit[0]!r} ({hit[1].dtype}) read as {unit}"
                + (" (absolute; offsets from each scan's first point)" if start else "")
            )
        name = self.path.name if self.path.is_file() else f"{self.path.name}/*"
        streams = [
            StreamInfo(
                name,
                "lidar",
                msgtype,
                len(self),
                float(self.stamps[0]),
                float(self.stamps[-1]),
                "lidar",
                fields,
            )
        ]
        if self.poses_path is not None:
            try:
                gt = self.ground_truth()
                from mapweave.io.trajectory import detect_format

                streams.append(
                    StreamInfo(
                        self.poses_path.name,
                        "poses",
                        detect_format(self.poses_path),
                        len(gt),
                        float(gt.stamps[0]),
                        float(gt.stamps[-1]),
                        "world",
                    )
                )
            except InputError as e:
                notes.append(f"ground truth unusable: {e}")
        return InputInfo(self.path, self.kind, streams, [], notes)
