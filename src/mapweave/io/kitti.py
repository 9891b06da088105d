"""KITTI odometry / SemanticKITTI sequences and KITTI object frames.

Sequence folder (``KittiSequenceReader``)::

    velodyne/NNNNNN.bin   float32 x, y, z, remission (16 bytes a point)
    labels/NNNNNN.label   uint32 a point: lower 16 bits semantic class, upper 16 instance id
    times.txt             one stamp (s) a scan; without it scans are 0.1 s apart
    poses.txt             camera-0 poses, 3x4 row-major; converted to the LiDAR frame
    calib.txt             ``Tr:`` velodyne -> camera-0 (3x4 row-major), P0..P3

Object folder (``KittiObjectReader``): velodyne/, image_2/, calib/ (P0-P3, R0_rect,
Tr_velo_to_cam, Tr_imu_to_velo), label_2/ (2D/3D boxes).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mapweave.errors import CalibrationError, InputError
from mapweave.io.base import InputInfo, Reader, StreamInfo
from mapweave.io.textfile import read_text
from mapweave.types import CameraFrame, CameraModel, Scan, Trajectory

log = logging.getLogger(__name__)

DEFAULT_SPACING = 0.1  # s between scans/frames when a folder has no times.txt
_POINT_BYTES = 16


def natural_key(path: Path) -> list:
    """Sort key that orders 'scan2' before 'scan10'."""
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", path.name)]


# -- calibration -----------------------------------------------------------------------------
def read_kitti_calib(path: str | Path) -> dict[str, np.ndarray]:
    """``KEY: v1 v2 ...`` lines of a KITTI calib file as float64 vectors.

    Blank lines are skipped; values that are not numbers (e.g. raw KITTI's ``calib_time``)
    are skipped with a debug message. A missing or unreadable file is a CalibrationError.
    """
    path = Path(path)
    try:
        text = read_text(path, what="calibration file")
    except InputError as e:
        raise CalibrationError(e.bare_message, path=path) from None
    calib: dict[str, np.ndarray] = {}
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            key, _, rest = line.strip().partition(" ")
        try:
            calib[key.strip()] = np.array([float(v) for v in rest.split()])
        except ValueError:
            log.debug("%s line %d: non-numeric value for %s skipped", path, n, key.strip())
    return calib


def calib_matrix(
    calib: dict[str, np.ndarray],
    key: str,
    shape: tuple[int, int],
    path: str | Path,
    homogeneous: bool = True,
) -> np.ndarray:
    """Entry ``key`` reshaped to ``shape``; 3x4 / 3x3 become 4x4 when ``homogeneous``."""
    if key not in calib:
        raise CalibrationError(
            f"missing {key} (found: {', '.join(calib) or 'nothing'})", path=path, field=key
        )
    values = calib[key]
    if values.size != shape[0] * shape[1] or not np.all(np.isfinite(values)):
        raise CalibrationError(
            f"expected {shape[0] * shape[1]} finite numbers, got {values.size}",
            path=path,
            field=key,
        )
    M = values.reshape(shape)
    if not homogeneous:
        return M
    T = np.eye(4)
    T[: shape[0], : shape[1]] = M
    return T


def camera_from_projection(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a rectified projection ``P = K [I | b]`` into K (3x3) and the 4x4 shift by b.

    KITTI's P2/P3 carry the camera's baseline relative to the rectified camera 0 in their last
    column: ``P[:, 3] = K @ b``, so ``b = K^-1 P[:, 3]`` (b_x = (P[0,3] - c_x b_z) / f_x, ...).
    Folding the shift into the extrinsics lets a plain pinhole K project the points.
    """
    K = P[:3, :3].copy()
    T = np.eye(4)
    T[:3, 3] = np.linalg.solve(K, P[:3, 3])
    return K, T


def read_velodyne_bin(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3) float32, remission (N,) float32) of a .bin, with its size checked."""
    size = path.stat().st_size
    if size % _POINT_BYTES:
        raise InputError(
            f"size {size} bytes is not a multiple of {_POINT_BYTES} "
            "(float32 x, y, z, remission); the file is truncated or not a "
            "KITTI scan",
            path=path,
        )
    data = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    if len(data) == 0:
        log.warning("%s: empty scan (0 points)", path)
    return np.ascontiguousarray(data[:, :3]), np.ascontiguousarray(data[:, 3])


def read_label_words(path: Path) -> np.ndarray:
    """The uint32 words (instance << 16 | class) of a SemanticKITTI .label file, its size
    checked: a file that is not a whole number of 4-byte labels is refused (InputError)."""
    size = path.stat().st_size
    if size % 4:
        raise InputError(
            f"size {size} bytes is not a multiple of 4 (uint32 labels); the file is "
            "truncated or not a SemanticKITTI .label file",
            path=path,
        )
    return np.fromfile(path, dtype="<u4")


def read_label_file(path: Path, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """(semantic class, instance id) int32 arrays of a SemanticKITTI .label file."""
    raw = read_label_words(path)
    if len(raw) != n_points:
        raise InputError(f"holds {len(raw)} labels but the scan has {n_points} points", path=path)
    return (raw & 0xFFFF).astype(np.int32), (raw >> 16).astype(np.int32)


def drop_non_finite(scan: Scan, path: Path) -> Scan:
    """Drop points with NaN/inf coordinates, counting them in a warning."""
    bad = ~np.isfinite(scan.points).all(axis=1)
    if bad.any():
        log.warning(
            "%s: dropped %d of %d points with NaN/inf coordinates", path, int(bad.sum()), len(bad)
        )
        return scan.select(~bad)
    return scan


def require_finite(values: np.ndarray, *, path: Path, field: str, what: str = "points") -> None:
    """InputError(path, field) unless every value (every row of a (N, k) array) is finite:
    for a map or evaluation cloud, where dropping points silently would change the result."""
    v = np.asarray(values, dtype=np.float64)
    bad = ~np.isfinite(v.reshape(len(v), -1)).all(axis=1) if len(v) else np.zeros(0, bool)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{int(bad.sum())} of {len(v)} {what} are NaN or infinite (first: point {first})",
            path=path,
            field=field,
        )


def read_times(path: Path) -> np.ndarray:
    """Stamps of times.txt; they must increase strictly (the offending line is named)."""
    stamps, lines = [], []
    for n, line in enumerate(read_text(path, what="times file").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            t = float(line.split()[0])
            if not np.isfinite(t):
                raise ValueError(t)
        except ValueError:
            raise InputError(
                f"not a timestamp: {line.strip()!r}", path=path, field=f"line {n}"
            ) from None
        if stamps and t <= stamps[-1]:
            what = "duplicates" if t == stamps[-1] else "is earlier than"
            raise InputError(
                f"timestamp {t!r} {what} the one on line {lines[-1]} "
                f"({stamps[-1]!r}); stamps must increase",
                path=path,
                field=f"line {n}",
            )
        stamps.append(t)
        lines.append(n)
    return np.array(stamps, dtype=np.float64)


def constant_increment_runs(
    poses: np.ndarray,
    rot_tol_deg: float = 1e-3,
    step_tol: float = 0.005,
    min_step: float = 0.1,
) -> list[tuple[int, int]]:
    """(first, last) pose indices of each stretch that advances by one identical increment.

    Measured GPS/IMU poses of a moving vehicle jitter from frame to frame (KITTI's roll and
    pitch increments by ~0.1 degrees); a stretch whose increments agree to ``rot_tol_deg``
    in rotation and ``step_tol`` m in step length, while moving more than ``min_step`` m a
    frame, is a constant-velocity fill (interpolated or extrapolated), not a measurement.
    KITTI odometry seq 00 has four such stretches: frames 0-13, 346-361, 2274-2289 and
    2943-2959. A stretch needs at least two equal increments (three poses).
    """
    poses = np.asarray(poses, dtype=np.float64)
    if len(poses) < 3:
        return []
    from scipy.spatial.transform import Rotation

    steps = np.linalg.inv(poses[:-1]) @ poses[1:]
    change = np.einsum("nji,njk->nik", steps[:-1, :3, :3], steps[1:, :3, :3])
    angle = np.degrees(np.linalg.norm(Rotation.from_matrix(change).as_rotvec(), axis=1))
    length = np.linalg.norm(steps[:, :3, 3], axis=1)
    same = (angle < rot_tol_deg) & (np.abs(np.diff(length)) < step_tol) & (length[:-1] > min_step)
    runs: list[tuple[int, int]] = []
    for k in np.flatnonzero(same):
        if runs and runs[-1][1] == k + 1:
            runs[-1] = (runs[-1][0], int(k) + 2)
        else:
            runs.append((int(k), int(k) + 2))
    return runs


def _bins(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.bin"), key=natural_key)


def _labels_labelset(folder: Path) -> str | None:
    """The label set of a sequence's labels/: the one its ``mapweave_export.json`` names (a
    mapweave export; None when it names none), else ``semantickitti`` (raw ids)."""
    meta = folder / "mapweave_export.json"
    if not meta.is_file():
        return "semantickitti"
    from mapweave.io.versions import read_json

    doc = read_json(meta, what="export description")
    name = doc.get("labelset") if isinstance(doc, dict) else None
    return name if isinstance(name, str) else None


# -- sequences -------------------------------------------------------------------------------
class KittiSequenceReader(Reader):
    """A KITTI odometry / SemanticKITTI sequence folder, streamed scan by scan."""

    kind = "kitti-sequence"

    def __init__(self, path: str | Path):
        super().__init__(path)
        self.files = _bins(self.path / "velodyne")
        if not self.files:
            raise InputError("no velodyne/*.bin scans", path=self.path)
        if (self.path / "labels").is_dir():
            self.point_labelset = _labels_labelset(self.path)
        self.notes: list[str] = []
        times = self.path / "times.txt"
        if times.is_file():
            self.stamps = read_times(times)
            if len(self.stamps) < len(self.files):
                raise InputError(
                    f"{len(self.stamps)} stamps for {len(self.files)} scans", path=times
                )
        else:
            self.stamps = np.arange(len(self.files)) * DEFAULT_SPACING
            self.notes.append(f"no times.txt: scans assumed {DEFAULT_SPACING} s apart")

    def __len__(self) -> int:
        return len(self.files)

    def frame_count(self) -> int:
        return len(self)

    def label_path(self, i: int) -> Path:
        return self.path / "labels" / (self.files[i].stem + ".label")

    def __getitem__(self, i: int) -> Scan:
        if not -len(self) <= i < len(self):
            raise IndexError(f"scan {i} out of range (0..{len(self) - 1})")
        i %= len(self)
        points, remission = read_velodyne_bin(self.files[i])
        labels = instances = None
        if self.label_path(i).is_file():
            labels, instances = read_label_file(self.label_path(i), len(points))
        elif self.label_path(i).parent.is_dir():
            log.warning("%s: no label file for this scan", self.label_path(i))
        scan = Scan(
            float(self.stamps[i]),
            points,
            intensity=remission,
            labels=labels,
            instances=instances,
            index=i,
        )
        return drop_non_finite(scan, self.files[i])

    def messages(self, kinds: tuple[str, ...] | None = None) -> Iterator[Scan]:
        """Every scan in order (the only stream: ``kinds`` is not needed)."""
        for i in range(len(self)):
            yield self[i]

    def truncated_scans(self) -> list[tuple[Path, str]]:
        """(file, why) for every scan (.bin) or label file whose size cannot be whole: what
        reading it would refuse, found from the sizes alone (for ``mapweave info``)."""
        out = []
        for i, f in enumerate(self.files):
            size = f.stat().st_size
            if size % _POINT_BYTES:
                out.append((f, f"truncated: {size} bytes is not a multiple of {_POINT_BYTES}"))
                continue
            lab = self.label_path(i)
            if lab.is_file() and lab.stat().st_size != 4 * (size // _POINT_BYTES):
                n = lab.stat().st_size / 4
                out.append((lab, f"truncated: {n:g} labels for {size // _POINT_BYTES} points"))
        return out

    def T_cam_lidar(self) -> np.ndarray:
        """``Tr`` of calib.txt: velodyne -> camera 0 (4x4)."""
        path = self.path / "calib.txt"
        return calib_matrix(read_kitti_calib(path), "Tr", (3, 4), path)

    def ground_truth(self) -> Trajectory | None:
        """poses.txt in the LiDAR frame: ``T_lidar = inv(Tr) @ P_cam @ Tr``.

        KITTI's poses are not all measurements: stretches that advance by one identical
        increment are constant-velocity fills (:func:`constant_increment_runs`; ``info``
        names them). Seq 00's frames 0-13 are one, and frames 0-2 of the scans move ~0.69 m
        a frame where the fill says 0.86 m (docs/kitti_sample.md).
        """
        from mapweave.geometry import inv
        from mapweave.io.trajectory import read_kitti_poses

        path = self.path / "poses.txt"
        if not path.is_file():
            return None
        P = read_kitti_poses(path)
        if len(P) < len(self.files):
            log.warning(
                "%s: %d poses for %d scans; the scans after pose %d have no ground truth",
                path, len(P), len(self.files), len(P),
            )  # fmt: skip
        Tr = self.T_cam_lidar()
        stamps = (
            self.stamps if len(self.stamps) >= len(P) else np.arange(len(P)) * (DEFAULT_SPACING)
        )
        return Trajectory(
            stamps[: len(P)], inv(Tr) @ P @ Tr, frame_id="world", child_frame_id="lidar"
        )

    def info(self) -> InputInfo:
        n = len(self)
        lidar = StreamInfo(
            "velodyne",
            "lidar",
            "kitti .bin",
            n,
            float(self.stamps[0]),
            float(self.stamps[n - 1]),
            "lidar",
            ["x", "y", "z", "intensity"],
        )
        streams = [lidar]
        notes = list(self.notes)
        bad = self.truncated_scans()
        if bad:
            lidar.usable = False
            lidar.note = f"{len(bad)} truncated scan(s)"
            notes += [f"{f.relative_to(self.path)}: {why}" for f, why in bad]
        labels = sorted((self.path / "labels").glob("*.label"))
        if labels:
            streams.append(
                StreamInfo(
                    "labels",
                    "labels",
                    "semantickitti .label",
                    len(labels),
                    fields=["class", "instance"],
                )
            )
        calib, calib_file = [], self.path / "calib.txt"
        if calib_file.is_file():
            found = read_kitti_calib(calib_file)
            names = [f"{k} (velodyne->camera 0)" if k == "Tr" else k for k in found]
            calib.append(f"calib.txt: {', '.join(names) or 'no entries'}")
        if (self.path / "poses.txt").is_file():
            try:
                gt = self.ground_truth()
                streams.append(
                    StreamInfo(
                        "poses.txt",
                        "poses",
                        "kitti 3x4",
                        len(gt),
                        float(gt.stamps[0]),
                        float(gt.stamps[-1]),
                        "world",
                        note="camera 0 poses in the LiDAR frame",
                    )
                )
                if len(gt) != n:
                    notes.append(f"poses.txt holds {len(gt)} poses for {n} scans")
                notes += [
                    f"poses.txt poses {a}-{b} advance by one identical increment: a "
                    "constant-velocity fill, not a measurement (see docs/kitti_sample.md)"
                    for a, b in constant_increment_runs(gt.poses)
                ]
            except InputError as e:
                notes.append(f"ground truth unusable: {e}")
        return InputInfo(self.path, self.kind, streams, calib, notes)


# -- object frames ---------------------------------------------------------------------------
def _png_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk, without decoding the image."""
    with path.open("rb") as f:
        head = f.read(24)
    if head[:8] != b"\x89PNG\r\n\x1a\n":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def read_image_rgb(path: Path) -> np.ndarray:
    """RGB of an image file, size-limited before decoding (:mod:`mapweave.io.images`)."""
    from mapweave.io.images import read_image_rgb as read

    return read(path)


_OBJECT_FIELDS = (
    "type",
    "truncated",
    "occluded",
    "alpha",
    "bbox",
    "dimensions",
    "location",
    "rotation_y",
)


def read_object_labels(path: Path) -> list[dict]:
    """label_2 lines: type, truncated, occluded, alpha, bbox (4), hwl (3), xyz (3), rotation_y."""
    objects = []
    for n, line in enumerate(read_text(path, what="KITTI label file").splitlines(), start=1):
        tok = line.split()
        if not tok:
            continue
        try:
            v = [float(t) for t in tok[1:15]]
        except ValueError as e:
            raise InputError(f"malformed object line: {e}", path=path, field=f"line {n}") from e
        if len(v) != 14:
            raise InputError(f"expected 15 values, got {len(tok)}", path=path, field=f"line {n}")
        values = [tok[0], v[0], int(v[1]), v[2], v[3:7], v[7:10], v[10:13], v[13]]
        objects.append(dict(zip(_OBJECT_FIELDS, values, strict=True)))
    return objects


class KittiObjectReader(Reader):
    """KITTI object-benchmark (or raw) frames: a Scan and a CameraFrame (image_2) each.

    Frames are independent snapshots; their stamps are ``index * 0.1`` s (noted in ``info``).
    """

    kind = "kitti-object"

    def __init__(self, path: str | Path):
        super().__init__(path)
        self.files = _bins(self.path / "velodyne")
        if not self.files:
            raise InputError("no velodyne/*.bin scans", path=self.path)

    def __len__(self) -> int:
        return len(self.files)

    def frame_count(self) -> int:
        return len(self)

    def _frame_file(self, folder: str, i: int, suffixes: tuple[str, ...]) -> Path | None:
        for s in suffixes:
            p = self.path / folder / (self.files[i].stem + s)
            if p.is_file():
                return p
        return None

    def stamp(self, i: int) -> float:
        return i * DEFAULT_SPACING

    def __getitem__(self, i: int) -> Scan:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} out of range (0..{len(self) - 1})")
        i %= len(self)
        points, remission = read_velodyne_bin(self.files[i])
        return drop_non_finite(
            Scan(self.stamp(i), points, intensity=remission, index=i), self.files[i]
        )

    def calib(self, i: int) -> tuple[dict[str, np.ndarray], Path]:
        path = self.path / "calib" / (self.files[i].stem + ".txt")
        if not path.is_file():
            raise CalibrationError("missing calibration file for this frame", path=path)
        return read_kitti_calib(path), path

    def T_cam_lidar(self, i: int = 0) -> np.ndarray:
        """LiDAR -> camera 2 (optical): ``T_p2 @ R0_rect @ Tr_velo_to_cam``.

        ``T_p2`` is the pure translation hidden in P2 (see :func:`camera_from_projection`), so
        ``K @ (T_cam_lidar @ p)[:3]`` equals KITTI's ``P2 @ R0_rect @ Tr_velo_to_cam @ p``.
        """
        calib, path = self.calib(i)
        _, T_p2 = camera_from_projection(calib_matrix(calib, "P2", (3, 4), path, False))
        R0 = calib_matrix(calib, "R0_rect", (3, 3), path)
        Tr = calib_matrix(calib, "Tr_velo_to_cam", (3, 4), path)
        return T_p2 @ R0 @ Tr

    def camera_model(self, i: int = 0) -> CameraModel:
        """Pinhole model of image_2 (K from P2, rectified so no distortion) with T_cam_lidar."""
        calib, path = self.calib(i)
        K, _ = camera_from_projection(calib_matrix(calib, "P2", (3, 4), path, False))
        image = self._frame_file("image_2", i, (".png", ".jpg"))
        size = _png_size(image) if image is not None and image.suffix == ".png" else None
        if size is None and image is not None:
            size = read_image_rgb(image).shape[1::-1]
        if size is None:
            size = (int(round(2 * K[0, 2])), int(round(2 * K[1, 2])))
        return CameraModel(
            size[0], size[1], K, T_cam_lidar=self.T_cam_lidar(i), frame_id="camera_2"
        )

    def objects(self, i: int) -> list[dict]:
        """The label_2 boxes of frame ``i`` (empty when the frame has none)."""
        path = self._frame_file("label_2", i, (".txt",))
        return [] if path is None else read_object_labels(path)

    def camera_frame(self, i: int) -> CameraFrame | None:
        image = self._frame_file("image_2", i, (".png", ".jpg"))
        if image is None:
            return None
        return CameraFrame(
            self.stamp(i), read_image_rgb(image), self.camera_model(i), frame_id="camera_2", index=i
        )

    def messages(self, kinds: tuple[str, ...] | None = None) -> Iterator[Scan | CameraFrame]:
        """Each frame's scan, then its camera image when there is one (all streams, whatever
        ``kinds`` asks: one frame's files are read together)."""
        for i in range(len(self)):
            yield self[i]
            frame = self.camera_frame(i)
            if frame is not None:
                yield frame

    def info(self) -> InputInfo:
        n = len(self)
        end = self.stamp(n - 1)
        streams = [
            StreamInfo(
                "velodyne",
                "lidar",
                "kitti .bin",
                n,
                0.0,
                end,
                "lidar",
                ["x", "y", "z", "intensity"],
            )
        ]
        for folder, kind, msgtype in (
            ("image_2", "camera", "png"),
            ("label_2", "labels", "kitti boxes"),
            ("calib", "camera_info", "kitti calib"),
        ):
            count = sum(
                1 for i in range(n) if self._frame_file(folder, i, (".png", ".jpg", ".txt"))
            )
            if count:
                streams.append(
                    StreamInfo(
                        folder,
                        kind,
                        msgtype,
                        count,
                        0.0,
                        end,
                        "camera_2" if kind != "labels" else "",
                    )
                )
        calib, notes = [], [f"independent frames; stamps are index * {DEFAULT_SPACING} s"]
        try:
            cam = self.camera_model(0)
            calib.append(
                f"camera_2: {cam.width}x{cam.height}, fx={cam.K[0, 0]:.1f} "
                f"cx={cam.K[0, 2]:.1f} cy={cam.K[1, 2]:.1f}; T_cam_lidar from P2, "
                "R0_rect, Tr_velo_to_cam"
            )
        except InputError as e:
            notes.append(f"calibration unusable: {e}")
        return InputInfo(self.path, self.kind, streams, calib, notes)
