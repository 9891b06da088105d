"""The server's inbox: chunks persisted as they arrive, assembled into parts, parts into
partial session folders the mission pipeline fuses.

Layout under the server's ``DIR/live/`` (every file written atomically, so a server killed at
any instant restarts with every chunk it acknowledged)::

    chunks/<agent>/<seq>.<chunk>.bin   chunks of parts not yet complete (the encoded chunk)
    parts/<agent>/<seq>.<kind>.<key>.<crc32>.part   complete parts (the part body)
    sessions/<agent>/                  the agent's partial session, rebuilt from the parts

A partial session holds the longest prefix of keyframes 0..n-1 whose VOXELS parts are in
(keyframe ids are consecutive in a session). A keyframe whose CLOUD part is not in yet gets a
provisional cloud: its submap's occupied voxel centres (keyframe frame), replaced when the real
cloud arrives; :meth:`Inbox.provisional` lists them. Once the END part and every keyframe are
in, the session's own manifest, trajectory, landmarks and diagnostics files replace the
rebuilt ones: the copy equals the agent's session for everything fusion reads.
"""

from __future__ import annotations

import json
import logging
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_write_bytes, atomic_write_npz, atomic_write_text
from mapweave.live.protocol import Chunk, Kind, decode_chunk, encode_chunk, unpack_part

log = logging.getLogger(__name__)


@dataclass
class AgentInbox:
    parts: dict[int, tuple[Kind, int, bytes]] = field(default_factory=dict)
    chunks: dict[int, dict[int, Chunk]] = field(default_factory=dict)
    real_clouds: set[int] = field(default_factory=set)  # keyframes whose real cloud is written
    written: int = 0  # keyframes in the session folder
    final: bool = False


class Inbox:
    """Every agent's received parts under ``folder`` (``DIR/live``), reloaded on start."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.agents: dict[str, AgentInbox] = {}
        self._reload()

    # ----------------------------------------------------------------- arrival
    def take(self, c: Chunk) -> tuple[bool, bool]:
        """Persist chunk ``c``: (new, its part is complete). A duplicate changes nothing; a
        part whose assembled bytes fail its CRC is dropped whole (InputError: send it again)."""
        box = self.agents.setdefault(c.agent, AgentInbox())
        if c.seq in box.parts:
            return False, True
        have = box.chunks.setdefault(c.seq, {})
        if have and any(h.count != c.count or h.part_crc != c.part_crc for h in have.values()):
            for h in have.values():  # the part was cut differently (another budget): restart
                self._chunk_file(h).unlink(missing_ok=True)
            have.clear()
        if c.index in have:
            return False, False
        atomic_write_bytes(self._chunk_file(c), encode_chunk(c))
        have[c.index] = c
        if len(have) < c.count:
            return True, False
        body = b"".join(have[i].data for i in range(c.count))
        del box.chunks[c.seq]
        for i in range(c.count):
            self._chunk_file(have[i]).unlink(missing_ok=True)
        if len(body) != c.part_len or zlib.crc32(body) != c.part_crc:
            raise InputError(
                f"part {c.seq} of {c.agent} fails its CRC; send it again", field="part"
            )
        name = f"{c.seq:06d}.{int(c.kind)}.{c.key}.{c.part_crc:08x}.part"
        atomic_write_bytes(self.folder / "parts" / c.agent / name, body)
        box.parts[c.seq] = (c.kind, c.key, body)
        return True, True

    def held(self, agent: str) -> dict:
        """What the server holds of ``agent``: complete part seqs and chunks of the others."""
        box = self.agents.get(agent, AgentInbox())
        return {
            "parts": sorted(box.parts),
            "chunks": {
                str(s): {"count": next(iter(ch.values())).count, "have": sorted(ch)}
                for s, ch in box.chunks.items()
                if ch
            },
            "final": box.final,
        }

    def _chunk_file(self, c: Chunk) -> Path:
        return self.folder / "chunks" / c.agent / f"{c.seq:06d}.{c.index:05d}.bin"

    def _reload(self) -> None:
        for f in sorted((self.folder / "parts").glob("*/*.part")):
            seq, kind, key, crc = f.name.split(".")[:4]
            body = f.read_bytes()
            if zlib.crc32(body) != int(crc, 16):
                raise InputError("stored part fails its CRC", path=f)
            box = self.agents.setdefault(f.parent.name, AgentInbox())
            box.parts[int(seq)] = (Kind(int(kind)), int(key), body)
        for f in sorted((self.folder / "chunks").glob("*/*.bin")):
            try:
                c = decode_chunk(f.read_bytes())
            except InputError:
                f.unlink()  # cannot happen with atomic writes; a lost chunk is sent again
                continue
            box = self.agents.setdefault(c.agent, AgentInbox())
            if c.seq not in box.parts:
                box.chunks.setdefault(c.seq, {})[c.index] = c

    # ----------------------------------------------------------------- sessions
    def session(self, agent: str) -> Path | None:
        """Bring ``agent``'s partial session folder up to date; its path, or None while it
        holds no keyframe yet."""
        box = self.agents.get(agent)
        if box is None:
            return None
        by = {(k, key): seq for seq, (k, key, _) in box.parts.items()}
        start = by.get((Kind.START, 0))
        if start is None or (Kind.VOXELS, 0) not in by:
            return None
        folder = self.folder / "sessions" / agent
        n = 0
        while (Kind.VOXELS, n) in by:
            n += 1
        heads = [unpack_part(box.parts[by[(Kind.VOXELS, k)]][2]) for k in range(n)]
        for k, (_, blobs) in enumerate(heads[box.written :], start=box.written):
            if "submap" in blobs:
                atomic_write_bytes(folder / f"submaps/{k:06d}.npz", blobs["submap"])
        for k in range(n):
            cloud_seq = by.get((Kind.CLOUD, k))
            if k in box.real_clouds:
                continue
            if cloud_seq is not None:
                _, blobs = unpack_part(box.parts[cloud_seq][2])
                atomic_write_bytes(folder / f"keyframes/{k:06d}.npz", blobs["cloud"])
                box.real_clouds.add(k)
            elif k >= box.written:
                self._provisional_cloud(folder, heads[k][0]["entry"])
        box.written = n
        end = by.get((Kind.END, 0))
        complete = end is not None and n == self._keyframes_of(end, box)
        if complete and len(box.real_clouds) == n:
            files = unpack_part(box.parts[end][2])[0]["files"]
            for name, text in files.items():
                atomic_write_text(folder / name, text)
            box.final = True
        else:
            self._write_prefix(folder, unpack_part(box.parts[start][2])[0], heads, box)
        return folder

    def provisional(self, agent: str) -> list[int]:
        box = self.agents.get(agent, AgentInbox())
        return [k for k in range(box.written) if k not in box.real_clouds]

    @staticmethod
    def _keyframes_of(end_seq: int, box: AgentInbox) -> int:
        manifest = json.loads(unpack_part(box.parts[end_seq][2])[0]["files"]["manifest.json"])
        return len(manifest["keyframes"])

    @staticmethod
    def _provisional_cloud(folder: Path, entry: dict) -> None:
        """Keyframe ``entry``'s cloud stand-in: its submap's occupied voxel centres."""
        from mapweave.mapping.storage import load_map

        k = int(entry["id"])
        sub = folder / f"submaps/{k:06d}.npz"
        pts = load_map(sub).occupied().centers.astype(np.float32) if sub.is_file() else None
        pts = np.zeros((0, 3), np.float32) if pts is None else pts
        atomic_write_npz(
            folder / f"keyframes/{k:06d}.npz",
            format_version=np.array(1),
            points=pts,
            intensity=np.zeros(len(pts), np.float32),
            T_world_lidar=np.asarray(entry["anchor"], float),
            stamp=np.array(float(entry.get("stamp", 0.0))),
        )

    @staticmethod
    def _write_prefix(folder: Path, start: dict, heads: list, box: AgentInbox) -> None:
        """manifest, trajectory, keyframes.tum, landmarks and diagnostics of the prefix."""
        from mapweave.io.trajectory import write_tum
        from mapweave.types import Trajectory

        entries = [dict(h["entry"]) for h, _ in heads]
        manifest = dict(start["manifest"], keyframes=entries)
        counts = dict(manifest.get("counts") or {})
        counts.update(keyframes=len(entries), submaps=sum("submap" in e for e in entries))
        manifest["counts"] = counts
        manifest.setdefault("notes", [])
        lines = [ln for h, _ in heads for ln in h["trajectory"]]
        atomic_write_text(folder / "config.yaml", start["config"])
        atomic_write_text(folder / "trajectory.tum", "\n".join(start["tum_header"] + lines) + "\n")
        write_tum(
            folder / "keyframes.tum",
            Trajectory(
                np.array([float(e.get("stamp", 0.0)) for e in entries]),
                np.array([e["anchor"] for e in entries], float).reshape(-1, 4, 4),
            ),
        )
        lm = dict(start["landmarks_doc"], landmarks=[x for h, _ in heads for x in h["landmarks"]])
        atomic_write_text(folder / "landmarks.json", json.dumps(lm, indent=1))
        diag = {"format": "mapweave.diagnostics", "format_version": 1, "notes": []}
        diag["frames"] = [r for h, _ in heads for r in h["diagnostics"]]
        atomic_write_text(folder / "diagnostics.json", json.dumps(diag))
        atomic_write_text(folder / "manifest.json", json.dumps(manifest, indent=1))
