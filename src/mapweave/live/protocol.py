"""The live wire format: parts of an agent's session, cut into checksummed chunks.

A *part* is one piece of a session (:class:`Kind`): ``START`` (the manifest without its
keyframes, the config), ``VOXELS`` k (keyframe k's manifest row, its trajectory and diagnostics
rows, the landmarks first seen in it and its submap's occupied voxels, exact), ``CLOUD`` k (the
keyframe's stored cloud file, exact) and ``END`` (the session's final manifest, trajectory,
landmarks and diagnostics files). A part's body is a small container (:func:`pack_part`):
a JSON header and named binary blobs, zlib-compressed.

A part travels as chunks of at most the agent's chunk size. Chunk layout (little endian)::

    header 52 B: magic "MWLC" | version u16 | kind u8 | pad u8 | agent 16 B (UTF-8, NUL padded)
                 | part seq u32 | key u32 (keyframe id) | chunk u16 | chunks u16
                 | part length u32 | part CRC32 u32 | payload length u32 | CRC32 u32 (of the
                 header with CRC = 0 and the payload)
    payload      bytes [chunk * size, ...) of the compressed part

The server checks every chunk's CRC and, once a part's chunks are all in, the part's CRC:
a corrupt chunk is refused (and sent again), a duplicated one acknowledged and ignored.

Key expressions (zenoh): :data:`INGEST` ``mapweave/live/ingest/<agent>`` (a query carrying one
chunk; the reply is the acknowledgement, :func:`ack`), :data:`STATUS`
``mapweave/live/status/<agent>`` (a query; the reply lists the parts the server holds, so a
rejoining agent sends only the rest), and what the server publishes: :data:`VERSION`
(JSON), :data:`POSES` ``mapweave/live/poses/<agent>`` (JSON keyframe poses, global frame) and
:data:`MAP` (the compact global map as a map message, :mod:`mapweave.fusion.messages`).
"""

from __future__ import annotations

import enum
import json
import struct
import zlib
from dataclasses import dataclass

from mapweave.errors import InputError
from mapweave.fusion.messages import AGENT_ID_BYTES, check_agent_name

MAGIC = b"MWLC"
VERSION = 1
_CHUNK = struct.Struct("<4sHBx16sIIHHIIII")
HEADER_BYTES = _CHUNK.size

PREFIX = "mapweave/live"
INGEST = PREFIX + "/ingest/{agent}"
STATUS = PREFIX + "/status/{agent}"
VERSION_KEY = PREFIX + "/version"
POSES = PREFIX + "/poses/{agent}"
MAP = PREFIX + "/map"


class Kind(enum.IntEnum):
    START = 1
    VOXELS = 2
    CLOUD = 3
    END = 4


@dataclass(frozen=True)
class Chunk:
    agent: str
    seq: int  # the part's index in the agent's stream
    kind: Kind
    key: int  # keyframe id (0 for START / END)
    index: int
    count: int
    part_len: int
    part_crc: int
    data: bytes

    @property
    def part_id(self) -> tuple[str, int]:
        return self.agent, self.seq


def encode_chunk(c: Chunk) -> bytes:
    agent = check_agent_name(c.agent).encode("utf-8")
    head = _CHUNK.pack(
        MAGIC, VERSION, int(c.kind), agent, c.seq, c.key, c.index, c.count,
        c.part_len, c.part_crc, len(c.data), 0,
    )  # fmt: skip
    crc = zlib.crc32(c.data, zlib.crc32(head))
    return head[:-4] + struct.pack("<I", crc) + c.data


def decode_chunk(data: bytes) -> Chunk:
    """The chunk in ``data``; InputError naming the field on a bad magic, version, length or
    checksum."""
    if len(data) < HEADER_BYTES:
        raise InputError(
            f"chunk truncated: {len(data)} of {HEADER_BYTES} header bytes", field="header"
        )
    magic, ver, kind, agent, seq, key, idx, count, plen, pcrc, n, crc = _CHUNK.unpack_from(data)
    if magic != MAGIC:
        raise InputError(f"not a live chunk (magic {magic!r}, expected {MAGIC!r})", field="magic")
    if ver != VERSION:
        raise InputError(f"live chunk version {ver}, expected {VERSION}", field="version")
    payload = data[HEADER_BYTES:]
    if len(payload) != n:
        raise InputError(f"payload has {len(payload)} bytes, header says {n}", field="payload")
    zeroed = data[: HEADER_BYTES - 4] + b"\0\0\0\0"
    if zlib.crc32(payload, zlib.crc32(zeroed)) != crc:
        raise InputError("checksum mismatch (corrupt chunk)", field="crc32")
    if kind not in Kind._value2member_map_ or not 0 <= idx < count:
        raise InputError(f"bad kind {kind} or chunk {idx} of {count}", field="kind")
    name = agent.rstrip(b"\0").decode("utf-8", errors="replace")
    check_agent_name(name, field="agent")
    return Chunk(name, seq, Kind(kind), key, idx, count, plen, pcrc, bytes(payload))


def split_part(agent: str, seq: int, kind: Kind, key: int, body: bytes, size: int) -> list[Chunk]:
    """``body`` (a packed part) as chunks of at most ``size`` payload bytes."""
    size = max(int(size), 1)
    n = max(1, -(-len(body) // size))
    crc = zlib.crc32(body)
    return [
        Chunk(agent, seq, kind, key, i, n, len(body), crc, body[i * size : (i + 1) * size])
        for i in range(n)
    ]


def pack_part(header: dict, blobs: dict[str, bytes] | None = None) -> bytes:
    """A part body: u32 JSON length, JSON header (with the blob names and sizes), the blobs;
    zlib-compressed."""
    blobs = blobs or {}
    head = dict(header, blobs=[[k, len(v)] for k, v in blobs.items()])
    raw = json.dumps(head).encode("utf-8")
    return zlib.compress(struct.pack("<I", len(raw)) + raw + b"".join(blobs.values()), 6)


def unpack_part(body: bytes) -> tuple[dict, dict[str, bytes]]:
    """(header, blobs) of a part body; InputError when it is malformed."""
    try:
        raw = zlib.decompress(body)
        (n,) = struct.unpack_from("<I", raw)
        head = json.loads(raw[4 : 4 + n].decode("utf-8"))
        blobs, off = {}, 4 + n
        for name, size in head.pop("blobs"):
            if off + size > len(raw):
                raise ValueError("blob past the end")
            blobs[name] = raw[off : off + size]
            off += size
    except (zlib.error, struct.error, ValueError, KeyError, TypeError) as e:
        raise InputError(f"malformed part ({e})", field="part") from None
    return head, blobs


def ack(
    ok: bool,
    c: Chunk | None = None,
    *,
    complete: bool = False,
    error: str | None = None,
    resend_part: bool = False,
    version: int = 0,
) -> bytes:
    """The server's reply to one chunk ``c`` (None when it could not be decoded): taken
    (persisted) or refused (``error``; ``resend_part``: its whole part must be sent again),
    whether its part is now complete, and the global map version."""
    doc = {"ok": ok, "complete": complete, "error": error, "resend_part": resend_part}
    doc |= {"seq": None if c is None else c.seq, "chunk": None if c is None else c.index}
    return json.dumps(doc | {"version": version}).encode("utf-8")


assert AGENT_ID_BYTES == 16  # the header's agent field (``16s``)
