"""Local maps exchanged between agents as compact, versioned, checksummed binary messages.

Layout (little endian)::

    header  36 B: magic "MWMP" | version u16 | kind u16 | agent id 16 B (UTF-8, NUL padded)
                  | sequence u32 | payload length u32 | CRC32 u32 (of header with CRC = 0
                  and the payload)
    payload zlib-compressed: voxel size f32 | classes u16 | top-k u8 | voxels u32
                  | landmarks u32 | descriptor dim u16 | T_agent_map 16 x f64
                  | voxel keys: sorted lattice keys, delta-encoded u64
                  | occupancy u8 (p * 255) | top-k class ids u8 | top-k probabilities u8
                  | landmark positions f32 x 3 | descriptors f16 | observations u16
                  | class names (UTF-8, newline separated; u32 length first)

Class probabilities are approximate after decoding: the top-k values are quantised to 1/255
and the remaining probability mass is spread evenly over the other classes. Voxel centres
are exact lattice centres. Every message is a full snapshot of the agent's local map, so a
lost message costs only freshness: :class:`MapReceiver` keeps the newest snapshot per agent,
ignores duplicated or older sequence numbers, counts gaps and rejects corrupt messages
without touching its state; an agent that drops out keeps its last good snapshot.
"""

from __future__ import annotations

import logging
import re
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

from mapweave.errors import InputError
from mapweave.fusion.em_fusion import VoxelMapArrays
from mapweave.fusion.lattice import cell_index, centers_of, check_on_lattice, decode, encode
from mapweave.fusion.registration import LandmarkSet
from mapweave.io.versions import check_format_version

log = logging.getLogger(__name__)

MAGIC = b"MWMP"
VERSION = 1
KIND_LOCAL_MAP = 1
_HEADER = struct.Struct("<4sHH16sIII")
_META = struct.Struct("<fHBIIH16d")


#: Bytes of the header's agent id field: the longest agent name (UTF-8).
AGENT_ID_BYTES = 16
_AGENT_NAME = re.compile(r"\w[\w.-]*")
AGENT_NAME_RULE = (
    f"1-{AGENT_ID_BYTES} UTF-8 bytes of letters, digits, '_', '-' and '.', "
    "starting with a letter, digit or '_'"
)


def check_agent_name(name, *, path=None, field: str = "agent") -> str:
    """``name`` if it is a valid agent name, else InputError naming ``path`` and ``field``.

    An agent name is a file and folder name (``agents/NAME/``, ``messages/NAME.mwmp``) and a
    message header's id, so it is one plain path component (no '/', not '.' or '..', not
    hidden) that fits :data:`AGENT_ID_BYTES`."""
    if (
        not isinstance(name, str)
        or _AGENT_NAME.fullmatch(name) is None
        or len(name.encode("utf-8")) > AGENT_ID_BYTES
    ):
        raise InputError(
            f"agent name must be {AGENT_NAME_RULE}; got {name!r}", path=path, field=field
        )
    return name


def agent_name_like(text: str, default: str = "agent") -> str:
    """A valid agent name made from ``text`` (an input's file name): other characters become
    '_', a leading '.' or '-' is dropped, and it is cut to :data:`AGENT_ID_BYTES` bytes."""
    name = re.sub(r"[^\w.-]", "_", text).lstrip(".-")
    name = name.encode("utf-8")[:AGENT_ID_BYTES].decode("utf-8", errors="ignore")
    return name if _AGENT_NAME.fullmatch(name) else default


@dataclass
class MapMessage:
    """One agent's local map snapshot as sent (centres in the agent's map frame)."""

    agent: str
    seq: int
    voxel_size: float
    voxels: VoxelMapArrays
    landmarks: LandmarkSet | None = None
    landmark_obs: np.ndarray | None = None
    T_agent_map: np.ndarray = field(default_factory=lambda: np.eye(4))
    nbytes: int = 0


def encode_message(msg: MapMessage, top_k: int = 3) -> bytes:
    """Serialise ``msg``; its voxel centres must lie on the lattice of ``voxel_size``."""
    agent = check_agent_name(msg.agent).encode("utf-8")
    v, C = msg.voxels, msg.voxels.class_probs.shape[1]
    if C > 256:
        raise InputError(f"at most 256 classes fit a message, got {C}", field="class_probs")
    k = int(min(top_k, C))
    check_on_lattice(v.centers, msg.voxel_size, "voxels.centers")
    keys = encode(cell_index(v.centers, msg.voxel_size))
    order = np.argsort(keys)
    keys = keys[order]
    if len(keys) > 1 and np.any(np.diff(keys) == 0):
        raise InputError("two voxels share one lattice cell", field="voxels")
    q = v.class_probs[order]
    top = np.argsort(-q, axis=1)[:, :k].astype(np.uint8)
    top_p = np.take_along_axis(q, top.astype(np.int64), 1)
    lm = (
        msg.landmarks
        if msg.landmarks is not None
        else LandmarkSet(np.zeros((0, 3)), np.zeros((0, 1)), np.zeros(0, dtype=str))
    )
    obs = np.ones(len(lm)) if msg.landmark_obs is None else msg.landmark_obs
    names = "\n".join(lm.classes.tolist()).encode("utf-8")
    parts = [
        _META.pack(
            msg.voxel_size,
            C,
            k,
            len(keys),
            len(lm),
            lm.descriptors.shape[1],
            *np.asarray(msg.T_agent_map, dtype=np.float64).ravel(),
        ),
        np.diff(keys, prepend=np.int64(0)).astype("<u8").tobytes(),
        _quantise(v.occupancy[order]).tobytes(),
        top.tobytes(),
        _quantise(top_p).tobytes(),
        lm.positions.astype("<f4").tobytes(),
        lm.descriptors.astype("<f2").tobytes(),
        np.clip(obs, 0, 65535).astype("<u2").tobytes(),
        struct.pack("<I", len(names)),
        names,
    ]
    payload = zlib.compress(b"".join(parts), 6)
    header = _HEADER.pack(MAGIC, VERSION, KIND_LOCAL_MAP, agent, msg.seq, len(payload), 0)
    crc = zlib.crc32(payload, zlib.crc32(header))
    return header[:-4] + struct.pack("<I", crc) + payload


def decode_message(data: bytes) -> MapMessage:
    """Parse a message; raises InputError on a wrong magic/version, bad CRC or truncation."""
    if len(data) < _HEADER.size:
        raise InputError(
            f"message truncated: {len(data)} bytes, header needs {_HEADER.size}", field="header"
        )
    magic, version, kind, agent, seq, length, crc = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise InputError(f"not a map message (magic {magic!r})", field="magic")
    check_format_version(version, VERSION, path=None, field="version", what="map message")
    if kind != KIND_LOCAL_MAP:
        raise InputError(
            f"unsupported message version {version} kind {kind}; expected "
            f"{VERSION}/{KIND_LOCAL_MAP}",
            field="version",
        )
    payload = data[_HEADER.size :]
    if len(payload) != length:
        raise InputError(f"payload has {len(payload)} bytes, header says {length}", field="payload")
    zeroed = data[: _HEADER.size - 4] + b"\0\0\0\0"
    if zlib.crc32(payload, zlib.crc32(zeroed)) != crc:
        raise InputError("checksum mismatch (corrupt message)", field="crc32")
    try:
        msg = _parse_payload(zlib.decompress(payload))
    except (zlib.error, struct.error, ValueError) as e:
        raise InputError(f"malformed payload ({e})", field="payload") from None
    msg.agent = agent.rstrip(b"\0").decode("utf-8", errors="replace")
    msg.seq, msg.nbytes = seq, len(data)
    return msg


PROB_STEP = 1.0 / 255  # quantisation step of the probabilities a message carries (u8)


def _quantise(p: np.ndarray) -> np.ndarray:
    return np.round(np.clip(p, 0, 1) * 255).astype(np.uint8)


def _parse_payload(raw: bytes) -> MapMessage:
    vs, C, k, n, m, D, *T = _META.unpack_from(raw)
    off = _META.size

    def take(dtype, count):
        nonlocal off
        size = np.dtype(dtype).itemsize * count
        if off + size > len(raw):
            raise ValueError("payload shorter than its counts")
        arr = np.frombuffer(raw, dtype=dtype, count=count, offset=off)
        off += size
        return arr

    keys = np.cumsum(take("<u8", n).astype(np.int64))
    occ = take("u1", n).astype(np.float32) / 255
    top = take("u1", n * k).reshape(n, k).astype(np.int64)
    top_p = take("u1", n * k).reshape(n, k).astype(np.float32) / 255
    if top.size and top.max() >= C:
        raise ValueError("class id out of range")
    probs = _expand_top_k(top, top_p, C)
    pos = take("<f4", 3 * m).reshape(m, 3).astype(np.float64)
    desc = take("<f2", D * m).reshape(m, D).astype(np.float32)
    obs = take("<u2", m).astype(np.float64)
    (name_len,) = struct.unpack_from("<I", raw, off)
    names = raw[off + 4 : off + 4 + name_len].decode("utf-8").split("\n") if m else []
    if len(names) != m:
        raise ValueError("landmark class names do not match the count")
    voxels = VoxelMapArrays(centers_of(decode(keys), vs), occ, probs)
    landmarks = LandmarkSet(pos, desc, np.array(names, dtype=str)) if m else None
    return MapMessage(
        "",
        0,
        float(vs),
        voxels,
        landmarks,
        obs if m else None,
        np.array(T, dtype=np.float64).reshape(4, 4),
    )


def _expand_top_k(top: np.ndarray, top_p: np.ndarray, C: int) -> np.ndarray:
    """Full (n, C) distributions: top-k values, the rest of the mass spread evenly."""
    n, k = top.shape
    rest = np.clip(1.0 - top_p.sum(axis=1, keepdims=True), 0, None) / max(C - k, 1)
    probs = np.repeat(rest, C, axis=1).astype(np.float32)
    np.put_along_axis(probs, top, top_p, axis=1)
    return probs / np.maximum(probs.sum(axis=1, keepdims=True), 1e-12)


@dataclass
class ReceiverStats:
    received: int = 0
    accepted: int = 0
    duplicates: int = 0
    corrupt: int = 0
    lost: int = 0  # sequence numbers skipped
    bytes: dict[str, int] = field(default_factory=dict)


class MapReceiver:
    """Keeps the newest valid snapshot per agent, in order of first arrival (eq. 10's π)."""

    def __init__(self) -> None:
        self.latest: dict[str, MapMessage] = {}
        self.stats = ReceiverStats()

    def receive(self, data: bytes) -> MapMessage | None:
        """The decoded message when it is new; None for corrupt, duplicated or old ones."""
        self.stats.received += 1
        try:
            msg = decode_message(data)
        except InputError as e:
            self.stats.corrupt += 1
            log.warning("rejected a map message: %s", e)
            return None
        self.stats.bytes[msg.agent] = self.stats.bytes.get(msg.agent, 0) + len(data)
        prev = self.latest.get(msg.agent)
        if prev is not None and msg.seq <= prev.seq:
            self.stats.duplicates += 1
            return None
        self.stats.lost += msg.seq - (prev.seq + 1 if prev is not None else 0)
        self.stats.accepted += 1
        self.latest[msg.agent] = msg
        return msg

    def snapshots(self) -> list[MapMessage]:
        """Newest snapshot of every agent heard from, in order of first arrival."""
        return list(self.latest.values())
