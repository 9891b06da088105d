"""3D semantic landmarks from text and detections, merging of repeated sightings, landmarks.json.

**Position.** A text line or detection is a box in the image; the LiDAR points whose projection
falls inside it (minus a ``box_shrink`` margin on each side, where edges bleed into the
background) are clustered along their range from the sensor: sorted ranges are split wherever
two neighbours are more than ``depth_gap`` apart (1D single-linkage). The *nearest* cluster with
at least ``min_points`` points and at least ``min_fraction`` of the box's points is the object
(a sign is in front of the wall behind it; fewer points in front are noise or the edge of a
thin occluder, a pole or a door frame crossing the box); the landmark is the coordinate-wise
median of that cluster's points. A box with no such cluster gives no landmark. The median of a
cluster on a flat sign lies on the sign; on a curved or tilted surface it is an approximation
within the cluster's extent.

Inputs are the projection's arrays, e.g. ``uv, depth, ok = project_to_image(points, camera)``
from :mod:`mapweave.perception.projection`, then ``builder.build(points, uv, ok, texts=...)``;
pass ``ok & visible`` to keep only unoccluded points. Clustering uses the range from the LiDAR
origin (close to camera depth along a box's narrow viewing cone).

**Cut text.** A text line whose box comes within ``border`` pixels of the image border is
usually a sign cut by the frame, read as a fragment ('AVE' of '1ST AVE'); :func:`complete_texts`
drops such lines before they become landmarks (a later keyframe may see the whole sign), and
:func:`meaningful_texts` drops lone letters; :func:`confirmed` drops, at the end, short words
seen only once.

**Merging** (paper 000 eq. (3)-(4) used within one agent): a new sighting joins the existing
landmark of the same kind whose descriptor cosine similarity is >= ``min_similarity`` and whose
position is within ``max_distance`` (the most similar one if several); the position becomes the
confidence-weighted mean of all sightings, the descriptor the re-normalised mean (eq. (4) with a
running count), the confidence the mean confidence, ``observations`` counts the sightings, the
label/text is that of the most confident sighting, and ``stamp``/``keyframe`` stay the first.
Positions must be in one frame (the map) for merging to mean anything.

**Fragments** (``merge_fragments``): OCR often reads part of a sign from one keyframe ('OKS',
'B' of 'BOOKS' when the line is partly blurred or cut by the detector). A text sighting that no
landmark matches as above, but whose normalised text (:func:`normalize_text`) occurs in a text
landmark's within ``max_distance`` -- exactly for one or two characters, with at most one edit
for longer fragments -- is the same sign: it only adds to ``observations``. When the new
sighting is the longer reading, it replaces the fragment's text, position, descriptor, box and
confidence (a fragment's box covers part of the plate, so its position is off-centre). Two
different signs closer than ``max_distance`` whose texts contain one another are merged too
(rare on real signage; set ``merge_fragments`` False to keep them apart).

**On disk** (``landmarks.json``, written atomically)::

    {"format": "mapweave.landmarks", "format_version": 1,
     "descriptor": {encoder params, or null},
     "landmarks": [{"id": 0, "kind": "text" | "object" | "fiducial", "label": str, "text": str,
                    "position": [x, y, z], "frame_id": str, "descriptor": [float, ...],
                    "confidence": float in [0, 1], "observations": int >= 1, "stamp": float,
                    "keyframe": int, "box": [x0, y0, x1, y1] or null,
                    "source": "lidar" | "facade" | "triangulated"}, ...]}

``source`` says how the position was found (LiDAR points in the box, the facade fallback of
:mod:`mapweave.perception.support`, or camera rays of several keyframes,
:mod:`mapweave.perception.triangulation`); files written before it existed have none and load
as ``"lidar"``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.versions import check_format_version
from mapweave.perception.descriptor import DescriptorEncoder, normalize_text
from mapweave.types import Landmark

log = logging.getLogger(__name__)

FORMAT = "mapweave.landmarks"
FORMAT_VERSION = 1
KINDS = ("text", "object", "fiducial")
SOURCES = ("lidar", "facade", "triangulated")


def points_in_box(uv: np.ndarray, valid: np.ndarray, box, shrink: float = 0.0) -> np.ndarray:
    """Indices of valid points whose pixel (u, v) lies in ``box`` shrunk by ``shrink`` per side."""
    x0, y0, x1, y1 = (float(v) for v in box)
    dx, dy = (x1 - x0) * shrink, (y1 - y0) * shrink
    u, v = uv[:, 0], uv[:, 1]
    m = valid & (u >= x0 + dx) & (u <= x1 - dx) & (v >= y0 + dy) & (v <= y1 - dy)
    return np.flatnonzero(m)


def complete_texts(texts, width: int, height: int, border: float) -> list:
    """The text records whose box keeps ``border`` pixels away from every image edge."""
    if border < 0:
        return list(texts)
    lo, hx, hy = border - 0.5, width - 0.5 - border, height - 0.5 - border
    return [
        t for t in texts if t.box[0] >= lo and t.box[1] >= lo and t.box[2] <= hx and t.box[3] <= hy
    ]


def meaningful_texts(texts, single_min_confidence: float = 0.95) -> list:
    """The text records with two or more letters/digits, or a single digit (a house number)
    read with at least ``single_min_confidence``: on the simulated mission a lone letter was
    always facade texture or a fragment, and lone digits at 0.8-0.9 were fragments ('1' of
    '23')."""
    out = []
    for t in texts:
        chars = [c for c in t.text if c.isalnum()]
        single = len(chars) == 1 and chars[0].isdigit()
        if len(chars) >= 2 or (single and t.confidence >= single_min_confidence):
            out.append(t)
    return out


def confirmed(landmarks, max_chars: int = 2) -> list:
    """The landmarks without unconfirmed short words: a text landmark of at most ``max_chars``
    letters (no digit) seen once is dropped. On the simulated mission such readings were the
    visible part of an occluded sign ('EE' of 'COFFEE' beside a tree, read at confidence 1.0);
    a real two-letter sign seen from two keyframes stays."""
    out = []
    for lm in landmarks:
        chars = [c for c in lm.text if c.isalnum()]
        short = lm.kind == "text" and len(chars) <= max_chars and not any(map(str.isdigit, chars))
        if not (short and lm.observations < 2):
            out.append(lm)
    return out


def unique_voxels(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point per ``voxel`` cell (the first in order); all points if voxel <= 0."""
    if voxel <= 0 or len(points) == 0:
        return np.arange(len(points))
    keys = np.floor(np.asarray(points, np.float64) / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def nearest_depth_cluster(depths: np.ndarray, *, gap: float, min_points: int) -> np.ndarray | None:
    """Positions (into ``depths``) of the nearest gap-separated cluster of >= min_points values."""
    if len(depths) < min_points:
        return None
    order = np.argsort(depths, kind="stable")
    breaks = np.flatnonzero(np.diff(depths[order]) > gap) + 1
    for members in np.split(order, breaks):
        if len(members) >= min_points:
            return members
    return None


def _check_inputs(points: np.ndarray, uv: np.ndarray, valid: np.ndarray):
    points = np.asarray(points, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool).reshape(-1)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"expected (N, 3) points, got {points.shape}", field="points_lidar")
    if uv.shape != (len(points), 2) or len(valid) != len(points):
        raise InputError(
            f"uv {uv.shape} and valid ({len(valid)},) must match {len(points)} points", field="uv"
        )
    return points, uv, valid


def locate_box(
    points: np.ndarray,
    uv: np.ndarray,
    valid: np.ndarray,
    box,
    *,
    depth_gap: float = 0.6,
    min_points: int = 3,
    box_shrink: float = 0.1,
    min_fraction: float = 0.0,
    voxel: float = 0.0,
) -> tuple[np.ndarray, int] | None:
    """(position in the points' frame, cluster size) for an image box, or None (see module doc).

    ``voxel`` > 0 keeps one point per cell of that size (m) before clustering, so that points
    accumulated from many sweeps count by the area they cover, not by how often it was hit."""
    points, uv, valid = _check_inputs(points, uv, valid)
    idx = points_in_box(uv, valid, box, box_shrink)
    idx = idx[unique_voxels(points[idx], voxel)]
    if len(idx) == 0:
        return None
    need = max(min_points, int(np.ceil(min_fraction * len(idx))))
    members = nearest_depth_cluster(
        np.linalg.norm(points[idx], axis=1), gap=depth_gap, min_points=need
    )
    if members is None:
        return None
    return np.median(points[idx[members]], axis=0), len(members)


class LandmarkBuilder:
    """Turns one image's text records and detections into :class:`Landmark` objects."""

    def __init__(
        self,
        encoder: DescriptorEncoder | None = None,
        *,
        depth_gap: float = 0.6,
        min_points: int = 3,
        box_shrink: float = 0.1,
        min_fraction: float = 0.0,
        voxel: float = 0.0,
    ):
        self.encoder = encoder or DescriptorEncoder()
        self.depth_gap, self.min_points, self.box_shrink = depth_gap, min_points, box_shrink
        self.min_fraction, self.voxel = min_fraction, voxel

    @classmethod
    def from_config(cls, cfg) -> LandmarkBuilder:
        """From a :class:`mapweave.config.LandmarksConfig`."""
        return cls(
            DescriptorEncoder.from_config(cfg),
            depth_gap=cfg.depth_gap,
            min_points=cfg.min_points,
            box_shrink=cfg.box_shrink,
            min_fraction=cfg.min_fraction,
            voxel=cfg.support_voxel,
        )

    def build(
        self,
        points_lidar: np.ndarray,
        uv: np.ndarray,
        valid: np.ndarray,
        *,
        texts=(),
        detections=(),
        fiducials=(),
        stamp: float = 0.0,
        keyframe: int = -1,
        T_world_lidar: np.ndarray | None = None,
        frame_id: str = "map",
    ) -> list[Landmark]:
        """Landmarks for the items that have LiDAR support; in the world frame when a pose is
        given (``frame_id`` names it), else in the LiDAR frame (``frame_id`` "lidar")."""
        points, uv, valid = _check_inputs(points_lidar, uv, valid)
        items = [("text", "text", t.text, t.confidence, t.box) for t in texts]
        items += [("object", d.class_name, "", d.score, d.box) for d in detections]
        items += [("fiducial", d.class_name, "", d.score, d.box) for d in fiducials]
        out = []
        for kind, cls_name, text, conf, box in items:
            found = locate_box(
                points,
                uv,
                valid,
                box,
                depth_gap=self.depth_gap,
                min_points=self.min_points,
                box_shrink=self.box_shrink,
                min_fraction=self.min_fraction,
                voxel=self.voxel,
            )
            if found is None:
                log.debug("no LiDAR support for %s %r", kind, text or cls_name)
                continue
            out.append(
                self.landmark(
                    kind, cls_name, text, conf, box, found[0], stamp, keyframe, T_world_lidar,
                    frame_id,
                )
            )  # fmt: skip
        return out

    def landmark(
        self, kind, cls_name, text, conf, box, p_lidar, stamp, keyframe, T_world_lidar, frame_id
    ) -> Landmark:
        """The landmark of one box placed at ``p_lidar`` (LiDAR frame); in the world frame when
        ``T_world_lidar`` is given (``frame_id`` names it), else in the LiDAR frame."""
        p = np.asarray(p_lidar, dtype=np.float64)
        if T_world_lidar is not None:
            T = np.asarray(T_world_lidar, dtype=np.float64)
            p = T[:3, :3] @ p + T[:3, 3]
        return Landmark(
            kind=kind,
            label=text or cls_name,
            position=p,
            descriptor=self.encoder.encode(cls_name, text),
            confidence=float(conf),
            stamp=float(stamp),
            keyframe=int(keyframe),
            frame_id=frame_id if T_world_lidar is not None else "lidar",
            text=text,
            box=tuple(float(v) for v in box),
        )


@dataclass
class LandmarkMerger:
    """Accumulates one agent's sightings, merging repeats (see the module doc)."""

    min_similarity: float = 0.8
    max_distance: float = 1.5
    merge_fragments: bool = True
    landmarks: list[Landmark] = field(default_factory=list)
    _best: list[float] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        self.landmarks = [_copy(lm) for lm in self.landmarks]
        self._best = [lm.confidence for lm in self.landmarks]

    @classmethod
    def from_config(cls, cfg) -> LandmarkMerger:
        return cls(
            min_similarity=cfg.merge_similarity,
            max_distance=cfg.merge_distance,
            merge_fragments=cfg.merge_fragments,
        )

    def add(self, lm: Landmark) -> int:
        """Merge ``lm`` into a matching landmark or append it; returns its index."""
        j = self._match(lm)
        if j is None and self.merge_fragments and lm.kind == "text":
            j = self._absorb_fragment(lm)
            if j is not None:
                return j
        if j is None:
            self.landmarks.append(_copy(lm))
            self._best.append(lm.confidence)
            return len(self.landmarks) - 1
        self._merge(j, lm)
        return j

    def add_all(self, landmarks) -> list[int]:
        return [self.add(lm) for lm in landmarks]

    def _match(self, lm: Landmark) -> int | None:
        cands = [i for i, o in enumerate(self.landmarks) if o.kind == lm.kind]
        if not cands:
            return None
        pos = np.array([self.landmarks[i].position for i in cands])
        desc = np.array([self.landmarks[i].descriptor for i in cands], dtype=np.float64)
        d = np.asarray(lm.descriptor, dtype=np.float64)
        sims = desc @ d / np.maximum(np.linalg.norm(desc, axis=1) * np.linalg.norm(d), 1e-12)
        dist = np.linalg.norm(pos - lm.position, axis=1)
        ok = (sims >= self.min_similarity) & (dist <= self.max_distance)
        if not ok.any():
            return None
        best = np.flatnonzero(ok)[np.lexsort((dist[ok], -sims[ok]))[0]]
        return cands[best]

    def _absorb_fragment(self, lm: Landmark) -> int | None:
        """Index of the nearest text landmark ``lm`` is a fragment of (or that is a fragment of
        ``lm``) within ``max_distance``, after folding the two (see the module doc); else None."""
        near = [
            (float(np.linalg.norm(o.position - lm.position)), i)
            for i, o in enumerate(self.landmarks)
            if o.kind == "text" and np.linalg.norm(o.position - lm.position) <= self.max_distance
        ]
        for _, i in sorted(near):
            o = self.landmarks[i]
            if fragment_of(lm.text, o.text):
                o.observations += lm.observations
                return i
            if fragment_of(o.text, lm.text):
                n = o.observations
                self.landmarks[i] = _copy(lm)
                self.landmarks[i].observations = n + lm.observations
                self.landmarks[i].stamp, self.landmarks[i].keyframe = o.stamp, o.keyframe
                self._best[i] = lm.confidence
                return i
        return None

    def _merge(self, j: int, lm: Landmark) -> None:
        o = self.landmarks[j]
        n = o.observations
        w_old, w_new = o.confidence * n, lm.confidence
        if w_old + w_new > 0:
            o.position = (w_old * o.position + w_new * lm.position) / (w_old + w_new)
        desc = n * np.asarray(o.descriptor, np.float64) + np.asarray(lm.descriptor, np.float64)
        o.descriptor = (desc / max(np.linalg.norm(desc), 1e-12)).astype(np.float32)
        o.confidence = (o.confidence * n + lm.confidence) / (n + 1)
        o.observations = n + lm.observations
        if lm.confidence > self._best[j]:
            self._best[j] = lm.confidence
            o.label, o.text, o.box = lm.label, lm.text, lm.box


def fragment_of(short: str, long: str) -> bool:
    """True when normalised ``short`` occurs in normalised ``long`` (one edit allowed when it has
    three or more characters) and is shorter than it."""
    a, b = normalize_text(short), normalize_text(long)
    if not a or len(a) >= len(b):
        return False
    if len(a) < 3:
        return a in b
    row = [0] * (len(b) + 1)  # semi-global edit distance: a may start and end anywhere in b
    for i, ca in enumerate(a, 1):
        prev, row[0] = row[0], i
        for j, cb in enumerate(b, 1):
            prev, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, prev + (ca != cb))
    return min(row) <= 1


def _copy(lm: Landmark) -> Landmark:
    return Landmark(
        kind=lm.kind,
        label=lm.label,
        position=np.array(lm.position, np.float64),
        descriptor=np.array(lm.descriptor, np.float32),
        confidence=lm.confidence,
        stamp=lm.stamp,
        keyframe=lm.keyframe,
        frame_id=lm.frame_id,
        observations=lm.observations,
        text=lm.text,
        box=lm.box,
        source=lm.source,
    )


def landmark_to_dict(lm: Landmark, i: int) -> dict:
    return {
        "id": i,
        "kind": lm.kind,
        "label": lm.label,
        "text": lm.text,
        "position": [float(v) for v in lm.position],
        "frame_id": lm.frame_id,
        "descriptor": [round(float(v), 7) for v in lm.descriptor],
        "confidence": float(lm.confidence),
        "observations": int(lm.observations),
        "stamp": float(lm.stamp),
        "keyframe": int(lm.keyframe),
        "box": None if lm.box is None else [float(v) for v in lm.box],
        "source": lm.source,
    }


def save_landmarks(path: str | Path, landmarks, *, descriptor_params: dict | None = None) -> None:
    """Write ``landmarks.json`` atomically (see the module doc for the format)."""
    from mapweave.io.atomic import atomic_write_text

    doc = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "descriptor": descriptor_params,
        "landmarks": [landmark_to_dict(lm, i) for i, lm in enumerate(landmarks)],
    }
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")


@dataclass
class LandmarkFile:
    landmarks: list[Landmark]
    descriptor_params: dict | None


def load_landmarks(path: str | Path) -> LandmarkFile:
    """Read ``landmarks.json``; any malformed part raises InputError naming file and field."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"cannot read landmarks file ({e.strerror})", path=path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"not valid JSON ({e})", path=path) from None
    return parse_landmarks(doc, path)


def parse_landmarks(doc, path: Path) -> LandmarkFile:
    """Validate a decoded landmarks document (see the module doc)."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(
            f"not a mapweave landmarks file (expected format {FORMAT!r})", path=path, field="format"
        )
    check_format_version(
        doc.get("format_version"), FORMAT_VERSION, path=path, what="landmarks file"
    )
    params, items = doc.get("descriptor"), doc.get("landmarks")
    if params is not None and not isinstance(params, dict):
        raise InputError("expected an object or null", path=path, field="descriptor")
    if not isinstance(items, list):
        raise InputError("expected a list", path=path, field="landmarks")
    out = [_parse_one(item, path, f"landmarks[{i}]") for i, item in enumerate(items)]
    dims = {len(lm.descriptor) for lm in out}
    if len(dims) > 1:
        raise InputError(
            f"descriptors of different lengths {sorted(dims)}",
            path=path,
            field="landmarks[].descriptor",
        )
    return LandmarkFile(out, params)


def _field(item: dict, key: str, kinds, path: Path, where: str):
    if key not in item:
        raise InputError("missing", path=path, field=f"{where}.{key}")
    v = item[key]
    if not isinstance(v, kinds) or isinstance(v, bool):  # JSON true/false is never a number
        raise InputError(
            f"expected {getattr(kinds, '__name__', kinds)}, got {v!r:.40}",
            path=path,
            field=f"{where}.{key}",
        )
    return v


def _vector(item: dict, key: str, n: int | None, path: Path, where: str) -> np.ndarray:
    v = _field(item, key, list, path, where)
    arr = np.asarray(v, dtype=object)
    ok = arr.ndim == 1 and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
    if not ok or (n is not None and len(v) != n) or not np.all(np.isfinite(np.asarray(v, float))):
        want = f"{n} finite numbers" if n else "a list of finite numbers"
        raise InputError(f"expected {want}", path=path, field=f"{where}.{key}")
    return np.asarray(v, dtype=np.float64)


def _parse_one(item, path: Path, where: str) -> Landmark:
    if not isinstance(item, dict):
        raise InputError("expected an object", path=path, field=where)
    kind = _field(item, "kind", str, path, where)
    if kind not in KINDS:
        raise InputError(f"expected one of {KINDS}, got {kind!r}", path=path, field=f"{where}.kind")
    conf = float(_field(item, "confidence", int | float, path, where))
    if not 0.0 <= conf <= 1.0:
        raise InputError(
            f"expected a value in [0, 1], got {conf}", path=path, field=f"{where}.confidence"
        )
    obs = _field(item, "observations", int, path, where)
    if obs < 1:
        raise InputError(f"expected >= 1, got {obs}", path=path, field=f"{where}.observations")
    box = item.get("box")
    if box is not None:
        box = tuple(_vector(item, "box", 4, path, where))
    source = item.get("source", "lidar")
    if source not in SOURCES:
        raise InputError(
            f"expected one of {SOURCES}, got {source!r:.40}", path=path, field=f"{where}.source"
        )
    return Landmark(
        kind=kind,
        label=_field(item, "label", str, path, where),
        position=_vector(item, "position", 3, path, where),
        descriptor=_vector(item, "descriptor", None, path, where).astype(np.float32),
        confidence=conf,
        stamp=float(_field(item, "stamp", int | float, path, where)),
        keyframe=_field(item, "keyframe", int, path, where),
        frame_id=str(item.get("frame_id", "map")),
        observations=obs,
        text=str(item.get("text", "")),
        box=box,
        source=source,
    )
