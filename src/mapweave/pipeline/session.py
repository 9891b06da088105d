"""The session folder of one agent's run (``mapweave map INPUT --out SESSION``): write and load.

Layout (docs/session_format.md)::

    SESSION/manifest.json       format, format_version, mapweave version, input, kind, agent,
                                created, counts, stage timings, keyframe table, ATE, notes
    SESSION/config.yaml         the effective configuration (mapweave.config.dump_config)
    SESSION/trajectory.tum      T_world_lidar of every scan
    SESSION/keyframes.tum       T_world_lidar of the keyframes
    SESSION/keyframes/NNNNNN.npz  points (N, 3) float32, intensity (N,), T_world_lidar, stamp
    SESSION/submaps/NNNNNN.npz  the keyframe's SemanticVoxelMap (mapping.storage.save_map),
                                anchored at its keyframe pose (manifest keyframes[i].anchor)
    SESSION/landmarks.json      perception's landmarks.json (world frame)
    SESSION/diagnostics.json    per-frame odometry diagnostics (degeneracy, lost, IMU gaps)
    SESSION/summary.json, agents/<agent>/trajectory.tum [, gt.tum], map.npz
                                the run-folder files ``mapweave report`` reads (docs/run_folder.md)

The folder is built with :func:`mapweave.io.atomic.atomic_dir`: it appears complete or not at all.
:func:`write_session` stores a :class:`~mapweave.pipeline.local_map.LocalMap`;
:class:`Session` reads the folder's files (the manifest checked, clouds and submaps on demand)
and :func:`load_local_map` gives the local map back.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.fusion.messages import check_agent_name
from mapweave.io.atomic import atomic_dir, atomic_write_npz, atomic_write_text
from mapweave.io.npzfile import load_npz
from mapweave.io.outputs import SESSION
from mapweave.io.versions import check_format_version
from mapweave.pipeline.local_map import LocalMap, diagnostics_rows, size_of
from mapweave.types import Keyframe, Trajectory

FORMAT = "mapweave.session"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"


def is_session(path: str | Path) -> bool:
    """A folder holding a session manifest (cheap check, for ``mapweave info``)."""
    p = Path(path)
    return p.is_dir() and (p / MANIFEST).is_file()


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("mapweave")
    except Exception:  # noqa: BLE001 - not installed as a distribution (source checkout)
        return "unknown"


def _save_npz(path: Path, **arrays) -> None:
    atomic_write_npz(path, format_version=np.array(FORMAT_VERSION), **arrays)


def write_session(path: str | Path, result: LocalMap, cfg, *, overwrite: bool = False) -> Path:
    """Write a :class:`~mapweave.pipeline.local_map.LocalMap` (with the configuration ``cfg``
    it was built with) as a session folder at ``path``.

    ``overwrite`` replaces only an earlier session (see :func:`mapweave.io.atomic.atomic_dir`).
    """
    from mapweave.config import dump_config
    from mapweave.io.trajectory import write_tum

    path = Path(path)
    with atomic_dir(path, kind=SESSION, overwrite=overwrite) as tmp:
        write_tum(tmp / "trajectory.tum", result.trajectory)
        kf_traj = _keyframe_trajectory(result)
        write_tum(tmp / "keyframes.tum", kf_traj)
        table = [_write_keyframe(tmp, result, kf) for kf in result.keyframes]
        _write_submaps(tmp, result)
        _write_landmarks(tmp, result)
        atomic_write_text(tmp / "config.yaml", dump_config(cfg))
        atomic_write_text(tmp / "diagnostics.json", json.dumps(_diagnostics(result), indent=1))
        atomic_write_text(tmp / MANIFEST, json.dumps(_manifest(result, table), indent=2))
        write_run_files(tmp, result)
    return path


def _keyframe_trajectory(result: LocalMap) -> Trajectory:
    kfs = result.keyframes
    return Trajectory(
        np.array([k.stamp for k in kfs]), np.array([k.T_world_lidar for k in kfs]).reshape(-1, 4, 4)
    )


def _write_keyframe(folder: Path, result: LocalMap, kf: Keyframe) -> dict:
    name = f"keyframes/{kf.index:06d}.npz"
    scan = kf.scan
    inten = scan.intensity if scan.intensity is not None else np.zeros(len(scan), np.float32)
    _save_npz(
        folder / name,
        points=scan.points,
        intensity=inten,
        T_world_lidar=kf.T_world_lidar,
        stamp=np.array(kf.stamp),
    )
    image = None
    if kf.image is not None:
        image = {
            "topic": result.image_topic,
            "stamp": float(kf.image.stamp),
            "source": _absolute(result.input_path),
        }
    entry = {
        "id": kf.index,
        "frame": int(result.keyframe_frames[kf.index]),
        "stamp": float(kf.stamp),
        "cloud": name,
        "points": len(scan),
        "image": image,
        "landmarks": len(kf.landmarks),
        "anchor": np.asarray(kf.T_world_lidar).tolist(),
    }
    if result.submaps is not None and kf.index in result.submaps:
        entry["submap"] = f"submaps/{kf.index:06d}.npz"
    return entry


def _write_submaps(folder: Path, result: LocalMap) -> None:
    from mapweave.mapping.storage import save_map

    if result.submaps is None:
        return
    for kf, m in result.submaps.submaps.items():
        save_map(folder / f"submaps/{kf:06d}.npz", m)


def _write_landmarks(folder: Path, result: LocalMap) -> None:
    from mapweave.perception.landmarks import save_landmarks

    save_landmarks(folder / "landmarks.json", result.landmarks)


def _diagnostics(result: LocalMap) -> dict:
    return {
        "format": "mapweave.diagnostics",
        "format_version": FORMAT_VERSION,
        "notes": list(result.notes),
        "frames": diagnostics_rows(result.diagnostics),
    }


def _absolute(p) -> str:
    """The input path as recorded: absolute (symlinks kept, ``..`` folded), so that the
    session finds its input (and the ground truth beside it) from any working folder."""
    import os

    return os.path.abspath(p)


def _manifest(result: LocalMap, table: list[dict]) -> dict:
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "mapweave_version": _version(),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "agent": result.agent,
        "input": _absolute(result.input_path),
        "kind": result.kind,
        "labelset": result.labelset,
        "counts": {
            "frames": result.frames,
            "keyframes": len(result.keyframes),
            "submaps": 0 if result.submaps is None else len(result.submaps),
            "landmarks": len(result.landmarks),
            "integrated_frames": result.integrated_frames,
            "label_only_frames": result.label_only_frames,
            "labelled_points": result.labelled_points,
            "degenerate_frames": len(result.degenerate_frames),
            "failed_frames": len(result.failed_frames),
            "recovered_frames": len(result.recovered_frames),
        },
        "duration_s": result.duration,
        "wall_s": result.wall_s,
        "realtime_factor": result.realtime_factor,
        "timings": {k: float(v) for k, v in result.timings.items()},
        "ate": result.ate,
        "metrics": {"semantics": result.semantics} if result.semantics else {},
        "notes": list(result.notes),
        "keyframes": table,
    }


def write_run_files(folder: Path, result: LocalMap) -> None:
    """The run-folder part (docs/run_folder.md) so ``mapweave report SESSION`` works."""
    from mapweave.io.trajectory import write_tum

    agent = folder / "agents" / result.agent
    write_tum(agent / "trajectory.tum", result.trajectory)
    if result.ground_truth is not None:
        write_tum(agent / "gt.tum", result.ground_truth)
    summary = {
        "format_version": 1,
        "name": result.agent,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "labelset": result.labelset,
        "stages": [
            {"name": k, "agent": result.agent, "seconds": float(v)}
            for k, v in result.timings.items()
        ],
        "metrics": {
            "run": {
                "frames": result.frames,
                "keyframes": len(result.keyframes),
                "realtime_factor": round(result.realtime_factor, 3),
                "degenerate_frames": len(result.degenerate_frames),
            }
        },
    }
    if result.semantics:
        summary["metrics"]["semantics"] = result.semantics
    if result.ate:
        summary["metrics"]["ate"] = result.ate
    if result.submaps is not None and len(result.submaps):
        rendered = result.submaps.render()
        _save_npz(
            folder / "map.npz",
            points=rendered.points.astype(np.float32),
            label=rendered.labels.astype(np.int32),
        )
    atomic_write_text(folder / "summary.json", json.dumps(summary, indent=2))


@dataclass
class Session:
    """A session folder's files: the checked manifest, the trajectories, and the keyframe
    clouds, submaps, landmarks and diagnostics read on demand. :meth:`local_map` gives the
    local map it stores."""

    path: Path
    manifest: dict
    trajectory: Trajectory
    keyframe_trajectory: Trajectory

    @classmethod
    def load(cls, path: str | Path) -> Session:
        from mapweave.io.trajectory import read_tum

        path = Path(path)
        manifest = read_manifest(path)
        traj = read_tum(path / "trajectory.tum")
        kf = path / "keyframes.tum"
        kf_traj = (
            read_tum(kf)
            if kf.is_file() and kf.stat().st_size
            else Trajectory(np.zeros(0), np.zeros((0, 4, 4)))
        )
        return cls(path, manifest, traj, kf_traj)

    @property
    def agent(self) -> str:
        return self.manifest["agent"]

    @property
    def keyframes(self) -> list[dict]:
        return self.manifest["keyframes"]

    def keyframe_poses(self) -> dict[int, np.ndarray]:
        return {int(k["id"]): np.asarray(k["anchor"], float) for k in self.keyframes}

    def keyframe_cloud(self, i: int) -> dict[str, np.ndarray]:
        f = self.path / self.keyframes[i]["cloud"]  # checked inside the folder by read_manifest
        return load_npz(
            f,
            required=("points",),
            dtypes={"points": "number"},
            what="keyframe cloud",
            newest_version=FORMAT_VERSION,
        )

    def missing_files(self) -> list[str]:
        """The files the manifest lists (keyframe clouds, submaps) that are not in the folder,
        as manifest-relative names, in table order."""
        return [
            k[key]
            for k in self.keyframes
            for key in FILE_FIELDS
            if key in k and not (self.path / k[key]).is_file()
        ]

    def submaps(self):
        """The SubmapCollection (each submap at its keyframe anchor)."""
        from mapweave.mapping.storage import load_map
        from mapweave.mapping.submaps import SubmapCollection
        from mapweave.mapping.voxel_map import map_kwargs

        sc = None
        for k in self.keyframes:
            if "submap" not in k:
                continue
            m = load_map(self.path / k["submap"])
            if sc is None:
                sc = SubmapCollection(
                    voxel_size=m.voxel_size, num_classes=m.num_classes, **m.params
                )
            sc.anchors[int(k["id"])] = np.asarray(k["anchor"], float)
            sc.submaps[int(k["id"])] = m
        if sc is None:
            from mapweave.config import MapweaveConfig

            sc = SubmapCollection(**map_kwargs(MapweaveConfig()))
        return sc

    def landmarks(self) -> list:
        from mapweave.perception.landmarks import load_landmarks

        return load_landmarks(self.path / "landmarks.json").landmarks

    def input_path(self) -> Path:
        """The session's input: absolute as recorded; a relative path (sessions written
        before inputs were recorded absolute: relative to the folder ``map`` ran in) is looked
        up from the current folder, then from each folder above the session; the first that
        exists, else the path as recorded."""
        raw = str(self.manifest.get("input") or "")
        p = Path(raw)
        if p.is_absolute() or not raw:
            return p
        bases = [Path.cwd(), *Path(self.path).resolve().parents]
        return next((b / p for b in bases if (b / p).exists()), p)

    def local_map(self, *, submaps=None, with_submaps: bool = True) -> LocalMap:
        """The stored local map: trajectory, keyframe poses (their clouds read on demand),
        submaps, landmarks and the manifest's figures. ``submaps``, when given, is used instead
        of reading them (the collection this session was just written from);
        ``with_submaps=False`` leaves them unread (``submaps`` None: for a use of keyframes
        and landmarks only). ``ground_truth`` is not read back (``agents/<agent>/gt.tum`` is
        the run folder's)."""
        table = sorted(self.keyframes, key=lambda k: int(k["id"]))
        if not table:
            raise InputError("session has no keyframes", path=self.path, field="keyframes")
        poses = np.array([np.asarray(k["anchor"], float) for k in table]).reshape(-1, 4, 4)
        keyframes = [
            Keyframe(index=int(k["id"]), stamp=float(k.get("stamp", np.nan)), T_world_lidar=T)
            for k, T in zip(table, poses, strict=True)
        ]
        m, counts = self.manifest, self.manifest["counts"]
        topics = [k["image"]["topic"] for k in table if isinstance(k.get("image"), dict)]
        input_path = self.input_path()
        return LocalMap(
            agent=self.agent,
            input_path=input_path,
            kind=m.get("kind", "unknown"),
            trajectory=self.trajectory,
            keyframes=keyframes,
            keyframe_frames=[int(k["frame"]) for k in table],
            submaps=submaps if submaps is not None or not with_submaps else self.submaps(),
            landmarks=self.landmarks(),
            diagnostics=[],
            timings=dict(m.get("timings") or {}),
            notes=list(m.get("notes") or []),
            labelset=m.get("labelset"),
            image_topic=topics[0] if topics else None,
            integrated_frames=int(counts.get("integrated_frames", 0)),
            label_only_frames=int(counts.get("label_only_frames", 0)),
            labelled_points=int(counts.get("labelled_points", 0)),
            wall_s=float(m.get("wall_s") or 0.0),
            ate=m.get("ate"),
            semantics=self.semantics(),
            session=self,
            raw_bytes=size_of(input_path),
        )

    def semantics(self) -> dict | None:
        """``metrics.semantics`` of the manifest; for a session written before the record, what
        its config.yaml says (the ground-truth ``labels`` sources were the defaults then), or
        None when that cannot be read either."""
        rec = (self.manifest.get("metrics") or {}).get("semantics")
        if isinstance(rec, dict):
            return rec
        import yaml

        try:
            cfg = yaml.safe_load(self.config_text()) or {}
            seg = cfg.get("mapping", {}).get("segmentation", {})
            pts = cfg.get("point_segmentation", {})
        except (OSError, yaml.YAMLError, AttributeError):
            return None
        image = "labels" if seg.get("source", "labels") == "labels" else seg.get("model")
        lidar = {"labels": "labels", "onnx": pts.get("model")}.get(pts.get("source"), "none")
        if not self.manifest.get("labelset"):  # no class source ran
            image = lidar = "none"
        return semantics_entry({"image": image or "none", "lidar": lidar or "none"})

    def config_text(self) -> str:
        return (self.path / "config.yaml").read_text()

    def diagnostics(self) -> list[dict] | None:
        """The per-frame odometry diagnostics (diagnostics.json ``frames``), None for a session
        without the file."""
        f = self.path / "diagnostics.json"
        if not f.is_file():
            return None
        try:
            doc = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise InputError(f"corrupt diagnostics ({e})", path=f) from None
        if not isinstance(doc, dict) or doc.get("format") != "mapweave.diagnostics":
            raise InputError(
                "not mapweave diagnostics ('mapweave.diagnostics' expected)", path=f, field="format"
            )
        if not isinstance(doc.get("frames"), list):
            raise InputError("diagnostics lack a 'frames' list", path=f, field="frames")
        return doc["frames"]


def semantics_entry(sources: dict) -> dict:
    """``metrics.semantics`` of a run: ``{"image": model | "labels" | "none", "lidar": ...,
    "oracle": bool}``; oracle when either class source is the simulator's ground truth."""
    image, lidar = str(sources.get("image", "none")), str(sources.get("lidar", "none"))
    return {"image": image, "lidar": lidar, "oracle": "labels" in (image, lidar)}


def combined_semantics(entries: list[dict | None], agents: list[str] | None = None) -> dict:
    """The ``metrics.semantics`` of a fused map: each of image / lidar the sessions' common
    value (their distinct values joined by ", " when they differ; "unknown" for a session
    without a record), oracle when any session is; ``agents`` (names, in order) adds
    ``per_agent``."""
    known = [e or {"image": "unknown", "lidar": "unknown", "oracle": False} for e in entries]
    out: dict = {}
    for key in ("image", "lidar"):
        values = sorted({str(e.get(key, "unknown")) for e in known})
        out[key] = values[0] if len(values) == 1 else ", ".join(values)
    out["oracle"] = any(bool(e.get("oracle")) for e in known)
    if agents is not None:
        out["per_agent"] = dict(zip(agents, known, strict=True))
    return out


def load_local_map(path: str | Path, *, submaps=None, with_submaps: bool = True) -> LocalMap:
    """The local map stored in the session folder ``path`` (:meth:`Session.local_map`)."""
    return Session.load(path).local_map(submaps=submaps, with_submaps=with_submaps)


def read_manifest(path: Path) -> dict:
    """The manifest of a session folder, checked for format and version."""
    f = Path(path) / MANIFEST
    if not f.is_file():
        raise InputError("not a session folder (no manifest.json)", path=path)
    try:
        doc = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"corrupt manifest ({e})", path=f) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(
            f"not a mapweave session manifest (format {FORMAT!r} expected)", path=f, field="format"
        )
    check_format_version(doc.get("format_version"), FORMAT_VERSION, path=f, what="session")
    for key in ("agent", "keyframes", "counts"):
        if key not in doc:
            raise InputError(f"manifest lacks {key!r}", path=f, field=key)
    check_agent_name(doc["agent"], path=f, field="agent")  # it names files of runs
    _check_keyframe_table(doc["keyframes"], Path(path), f)
    return doc


#: The keyframe-table entries that name a file inside the session folder.
FILE_FIELDS = ("cloud", "submap")


def _check_keyframe_table(table, folder: Path, manifest: Path) -> None:
    """Every keyframe entry is an object with an id and an anchor, and every file it names
    (:data:`FILE_FIELDS`) is a relative path that stays inside ``folder``; else InputError
    naming the manifest field (``keyframes[3].cloud``)."""
    if not isinstance(table, list):
        raise InputError("expected a list of keyframes", path=manifest, field="keyframes")
    for i, k in enumerate(table):
        if not isinstance(k, dict) or "id" not in k or "anchor" not in k or "cloud" not in k:
            raise InputError(
                "each keyframe needs 'id', 'anchor' and 'cloud'", path=manifest,
                field=f"keyframes[{i}]",
            )  # fmt: skip
        for key in FILE_FIELDS:
            if key in k:
                inside_session(folder, k[key], manifest=manifest, field=f"keyframes[{i}].{key}")


def inside_session(folder: Path, rel, *, manifest: Path, field: str) -> Path:
    """``folder / rel``, guaranteed to be inside the session ``folder`` (symlinks resolved).

    An absolute path, a non-string, or one that climbs out (``../../etc/passwd``) raises
    InputError naming the manifest and ``field``; the file itself need not exist.
    """
    if not isinstance(rel, str) or not rel:
        raise InputError(f"expected a file name, found {rel!r}", path=manifest, field=field)
    root = folder.resolve()
    target = (root / rel).resolve()
    if Path(rel).is_absolute() or not target.is_relative_to(root):
        raise InputError(
            f"path {rel!r} leaves the session folder; only files inside it are read",
            path=manifest,
            field=field,
        )
    return folder / rel
