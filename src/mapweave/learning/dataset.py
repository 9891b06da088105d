"""SemanticKITTI-layout training data, split by sequence (never by frame).

A dataset root holds ``sequences/NN/`` folders read by
:class:`mapweave.io.kitti.KittiSequenceReader`. Labels are the label set's ids (the raw ids
mapped through ``learning_map`` when the set has one, as SemanticKITTI's); training ids are the
positions 0..C-1 of the set's valid ids in sorted order (:func:`class_ids`: the identity for
garage8 and cityscapes19); everything else (ignore ids, unknown ids) becomes ``IGNORE``.
Frames are loaded into memory as projected network inputs
(:mod:`mapweave.perception.range_projection`): a few hundred 16 x 1024 scans take ~40 MB.
numpy only (no torch).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.kitti import KittiSequenceReader
from mapweave.labels import LabelSet
from mapweave.perception.range_projection import ProjectionSpec, pixel_labels, project

log = logging.getLogger(__name__)
IGNORE = -1


@dataclass(frozen=True)
class SequenceRef:
    """One sequence folder; ``key`` = ``root-name/NN`` identifies it across roots. ``bare``:
    the folder itself was given (``root/name``, e.g. the browser app's export), key ``name``."""

    root: Path
    name: str
    bare: bool = False

    @property
    def path(self) -> Path:
        return self.root / self.name if self.bare else self.root / "sequences" / self.name

    @property
    def key(self) -> str:
        return self.name if self.bare else f"{self.root.name}/{self.name}"


def find_sequences(roots: Sequence[str | Path]) -> list[SequenceRef]:
    """All ``sequences/NN`` folders with scans and labels under the given roots; a root that
    is itself a sequence (``velodyne/`` and ``labels/``: the browser app's export) is one."""
    out = []
    for root in map(Path, roots):
        if (root / "velodyne").is_dir() and (root / "labels").is_dir():
            out.append(SequenceRef(root.parent, root.name, bare=True))
            continue
        seq_dir = root / "sequences"
        if not seq_dir.is_dir():
            raise InputError("not a SemanticKITTI-layout root (no sequences/ folder)", path=root)
        found = [
            SequenceRef(root, p.name)
            for p in sorted(seq_dir.iterdir())
            if (p / "velodyne").is_dir() and (p / "labels").is_dir()
        ]
        if not found:
            raise InputError("no sequences with velodyne/ and labels/", path=seq_dir)
        out.extend(found)
    return out


def split_sequences(
    seqs: Sequence[SequenceRef], val: Sequence[str] | None = None
) -> tuple[list[SequenceRef], list[SequenceRef]]:
    """(train, val) by whole sequences. ``val`` names sequences as ``NN`` (in every root) or
    ``root/NN``; by default the last sequence of each root is held out."""
    if val:
        wanted = set(val)
        is_val = [s.name in wanted or s.key in wanted for s in seqs]
        known = {s.name for s in seqs} | {s.key for s in seqs}
        missing = sorted(wanted - known)
        if missing:
            raise InputError(
                f"validation sequences {missing} not found (have {sorted(s.key for s in seqs)})",
                field="val",
            )
    else:
        last = {}
        for s in seqs:
            last[s.root] = s
        is_val = [last[s.root] == s for s in seqs]
    train = [s for s, v in zip(seqs, is_val, strict=True) if not v]
    valid = [s for s, v in zip(seqs, is_val, strict=True) if v]
    if not train or not valid:
        raise InputError(
            f"need at least one training and one validation sequence (train "
            f"{len(train)}, val {len(valid)})",
            field="val",
        )
    return train, valid


def class_ids(labelset: LabelSet) -> list[int]:
    """The label-set id of each network output channel: the valid ids, sorted."""
    return sorted(labelset.valid_ids)


def training_ids(labelset: LabelSet) -> np.ndarray:
    """Lookup table label-set id -> output channel (0..C-1) or IGNORE, size max id + 1."""
    ids = class_ids(labelset)
    lut = np.full(max(labelset.ids) + 1, IGNORE, dtype=np.int64)
    lut[ids] = np.arange(len(ids))
    return lut


def to_training(labels: np.ndarray, labelset: LabelSet) -> np.ndarray:
    lab = np.asarray(labels).astype(np.int64)
    if labelset.learning_map:
        lab = labelset.map_raw(lab).astype(np.int64)
    lut = training_ids(labelset)
    ok = (lab >= 0) & (lab < len(lut))
    return np.where(ok, lut[np.clip(lab, 0, len(lut) - 1)], IGNORE)


@dataclass
class Frames:
    """Loaded frames: inputs (F, 6, H, W), pixel targets (F, H, W), per-point data for eval."""

    inputs: np.ndarray
    targets: np.ndarray
    keys: list[str] = field(default_factory=list)  # "root/NN/index" of each frame
    points: list[dict] = field(default_factory=list)  # per frame: proj + point labels


def load_frames(
    seqs: Sequence[SequenceRef],
    labelset: LabelSet,
    spec: ProjectionSpec,
    *,
    keep_points: bool = False,
    progress: Callable[[int], None] | None = None,
    convert: Callable[[np.ndarray], np.ndarray] | None = None,
    sensor_rows: bool = False,
) -> Frames:
    """Every labelled scan of ``seqs`` projected; ``keep_points`` keeps what evaluation on the
    original points needs (the projection and the per-point training labels). ``convert``:
    the files' label ids -> ``labelset``'s ids, when the files are in another label set.
    ``sensor_rows``: image rows from the sensor's beams where its geometry (estimated from each
    sequence's first scan) has the spec's rows, as inference does
    (:meth:`mapweave.perception.sensor_geometry.SensorGeometry.rows_of`)."""
    from mapweave.perception.sensor_geometry import estimate_geometry

    inputs, targets, keys, pts = [], [], [], []
    for s in seqs:
        reader = KittiSequenceReader(s.path)
        geometry = None
        for i in range(len(reader)):
            scan = reader[i]
            if sensor_rows and geometry is None:
                geometry = estimate_geometry(scan.points, scan.ring)
            if scan.labels is None:
                continue
            raw = scan.labels if convert is None else convert(scan.labels)
            lab = to_training(raw, labelset)
            rows = None
            if geometry is not None and geometry.rows == spec.rows:
                rows = geometry.rows_of(scan.points, scan.ring)
            proj = project(scan.points, scan.intensity, spec, rows)
            inputs.append(proj.image)
            targets.append(pixel_labels(proj, lab, IGNORE))
            keys.append(f"{s.key}/{i}")
            if keep_points:
                pts.append(dict(proj=proj, labels=lab))
            if progress:
                progress(1)
    if not inputs:
        raise InputError("no labelled scans in " + ", ".join(str(s.path) for s in seqs))
    return Frames(np.stack(inputs), np.stack(targets), keys, pts)


def count_frames(seqs: Sequence[SequenceRef]) -> int:
    return sum(len(KittiSequenceReader(s.path)) for s in seqs)
