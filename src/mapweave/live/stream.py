"""An agent's session cut into parts (:mod:`.protocol`) in recorded time order.

:func:`session_parts` reads a session folder (docs/session_format.md) and returns its parts,
each with the sensor time at which it exists (``release``, seconds after the first scan) and
its send priority:

- ``START`` at 0 s; ``VOXELS`` k once keyframe k's submap is complete (the last scan before
  keyframe k+1, or the last scan); ``CLOUD`` k at keyframe k's scan; ``END`` after the last scan.
- Priority among released parts (:meth:`Part.priority`): the start, then new voxels (a
  keyframe's submap is final once the next keyframe starts it own, so every VOXELS part is new
  voxels), keyframes with landmarks before the others, older before newer; then clouds in the
  same order; the end last, once nothing else is pending.

The submap of a VOXELS part holds its occupied voxels only (occupancy > 0.5, the voxels the
mission renders and fuses; free space stays with the agent), exactly as stored: log-odds and
class rows are not quantised, so the server's fusion equals an offline ``fuse`` of the
session once every part is in. The END part carries the session's own manifest, trajectory,
landmarks and diagnostics files, so the server's copy of a completed session is the agent's.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.live.protocol import Kind, pack_part
from mapweave.pipeline.session import Session, is_session

_RANK = {Kind.START: 0, Kind.VOXELS: 1, Kind.CLOUD: 2, Kind.END: 3}


@dataclass
class Part:
    seq: int
    kind: Kind
    key: int
    body: bytes
    release: float  # sensor seconds after the first scan
    landmarks: int = 0

    def priority(self) -> tuple:
        return (_RANK[self.kind], self.landmarks == 0, self.release, self.seq)


def session_parts(path: str | Path) -> list[Part]:
    """The parts of the session folder ``path``, by sequence number (see the module doc)."""
    path = Path(path)
    if not is_session(path):
        raise InputError("not a session folder (no manifest.json of mapweave.session)", path=path)
    s = Session.load(path)
    table = sorted(s.keyframes, key=lambda k: int(k["id"]))
    if not table:
        raise InputError("session has no keyframes", path=path, field="keyframes")
    header, lines = _tum_lines(path / "trajectory.tum")
    stamps = s.trajectory.stamps
    t0 = float(stamps[0])
    diag = s.diagnostics() or []
    lm_doc = json.loads((path / "landmarks.json").read_text(encoding="utf-8"))
    landmarks = lm_doc.get("landmarks", [])
    frames = [int(k["frame"]) for k in table] + [len(lines)]
    manifest = {k: v for k, v in s.manifest.items() if k != "keyframes"}
    parts = [
        Part(
            0,
            Kind.START,
            0,
            pack_part(
                {
                    "manifest": manifest,
                    "config": s.config_text(),
                    "tum_header": header,
                    "landmarks_doc": {k: v for k, v in lm_doc.items() if k != "landmarks"},
                }
            ),
            0.0,
        )
    ]
    for i, entry in enumerate(table):
        k = int(entry["id"])
        lo, hi = (0 if i == 0 else frames[i]), frames[i + 1]
        mine = [lm for lm in landmarks if int(lm.get("keyframe", -1)) == k]
        head = {
            "entry": entry,
            "trajectory": lines[lo:hi],
            "diagnostics": diag[lo:hi],
            "landmarks": mine,
        }
        blobs = {"submap": _occupied_submap(path / entry["submap"])} if "submap" in entry else {}
        done = float(stamps[min(hi, len(stamps)) - 1]) - t0
        parts.append(Part(len(parts), Kind.VOXELS, k, pack_part(head, blobs), done, len(mine)))
        cloud = (path / entry["cloud"]).read_bytes()
        at = float(stamps[min(frames[i], len(stamps) - 1)]) - t0
        parts.append(
            Part(len(parts), Kind.CLOUD, k, pack_part({}, {"cloud": cloud}), at, len(mine))
        )
    end = {
        name: (path / name).read_text(encoding="utf-8")
        for name in ("manifest.json", "trajectory.tum", "keyframes.tum", "landmarks.json")
        + ("diagnostics.json",)
        if (path / name).is_file()
    }
    parts.append(Part(len(parts), Kind.END, 0, pack_part({"files": end}), float(stamps[-1]) - t0))
    return parts


def _tum_lines(f: Path) -> tuple[list[str], list[str]]:
    """(comment lines, data lines) of a TUM file, as written."""
    head, data = [], []
    for line in f.read_text(encoding="utf-8").splitlines():
        if not line.strip():
            continue
        (head if line.lstrip().startswith("#") else data).append(line)
    return head, data


def _occupied_submap(f: Path) -> bytes:
    """The submap file ``f`` reduced to its occupied voxels (log-odds > 0), as file bytes.

    The arrays are read as stored (no hash table is built for the free voxels, most of the
    file) and the occupied ones written back through :func:`mapweave.mapping.storage.save_map`."""
    from mapweave.io.npzfile import load_npz
    from mapweave.mapping.storage import FORMAT_MAP, save_map
    from mapweave.mapping.voxel_map import SemanticVoxelMap

    d = load_npz(f, required=("meta", "keys", "log_odds", "sem_index", "sem_rows"), what="submap")
    if str(d.get("format", "")) != FORMAT_MAP:
        raise InputError(f"expected a {FORMAT_MAP} file", path=f, field="format")
    meta = json.loads(str(d["meta"]))
    keep = np.asarray(d["log_odds"]) > 0
    rows = np.asarray(d["sem_index"])[keep]
    used = np.unique(rows[rows >= 0])
    remap = np.full(max(len(d["sem_rows"]), 1), -1, np.int64)
    remap[used] = np.arange(len(used))
    out = SemanticVoxelMap(meta["voxel_size"], meta["num_classes"], **meta["params"])
    out.load_state(
        np.asarray(d["keys"])[keep],
        np.asarray(d["log_odds"])[keep],
        np.where(rows >= 0, remap[np.maximum(rows, 0)], -1),
        np.asarray(d["sem_rows"])[used],
    )
    out.scans = int(d.get("scans", 0))
    with tempfile.TemporaryDirectory(prefix="mapweave-live-") as tmp:
        save_map(Path(tmp) / "submap.npz", out)
        return (Path(tmp) / "submap.npz").read_bytes()
