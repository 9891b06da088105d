"""Opening bags with ``rosbags``: errors turned into InputError, cut-off MCAP files recovered.

:func:`open_bag` returns a ``rosbags.highlevel.AnyReader`` (or, for an MCAP file cut off while
recording, a :class:`RecoveredMcap` with the same small interface: ``connections``,
``start_time``, ``end_time``, ``messages(connections)``, ``deserialize(raw, msgtype)``,
``close()``).

What rosbags does with damaged input, and what we do:

- MCAP without its footer (cut off): rosbags refuses to open it ("File end magic is invalid").
  We find the end of the last complete top-level record (a 9-byte op + length walk), then let
  rosbags' own sequential scanner read up to there. Messages inside a chunk that was cut
  are lost; everything before it is read. A warning says so.
- ROS 1 bag cut off (index missing or damaged): rosbags cannot read unindexed ROS 1 bags, so
  this is an InputError naming the file and suggesting ``rosbag reindex``.
- sqlite3 (.db3) damaged: sqlite reports "database disk image is malformed"; an InputError.
"""

from __future__ import annotations

import logging
import struct
from pathlib import Path

from mapweave.errors import InputError

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"


def _storage_files(path: Path) -> list[Path]:
    if path.is_dir():
        return sorted(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
    return [path]


def open_bag(path: Path):
    """An opened AnyReader (or RecoveredMcap) for ``path``; InputError when unreadable."""
    from rosbags.highlevel import AnyReader, AnyReaderError

    from mapweave.io.registry import is_ros1_bag
    from mapweave.io.ros_msgs import typestore

    if is_ros1_bag(path) and path.suffix != ".bag":
        raise InputError(
            "this ROS 1 bag needs the .bag suffix to be read by rosbags; rename it", path=path
        )
    try:
        reader = AnyReader([path], default_typestore=typestore())
        reader.open()
        return reader
    except (AnyReaderError, FileNotFoundError, OSError) as err:
        reason = str(err)
    files = _storage_files(path)
    mcaps = [f for f in files if f.suffix == ".mcap"]
    if len(mcaps) == 1 and "end magic" in reason:
        return RecoveredMcap(mcaps[0])
    if path.suffix == ".bag" or (path.is_file() and not path.suffix):
        raise InputError(
            f"ROS 1 bag cannot be read by rosbags ({reason}); if it was cut off "
            "while recording its index is missing: run `rosbag reindex` on it",
            path=path,
        )
    if any(f.suffix == ".db3" for f in files) and "malformed" in reason:
        raise InputError(
            f"sqlite3 storage is damaged or cut off; rosbags cannot read it ({reason})", path=path
        )
    raise InputError(f"bag cannot be read by rosbags ({reason})", path=path)


def last_complete_record(bio, data_start: int, size: int) -> int:
    """Byte offset just after the last complete top-level MCAP record at or after data_start."""
    pos = data_start
    while pos + 9 <= size:
        bio.seek(pos)
        op_len = bio.read(9)
        (length,) = struct.unpack("<Q", op_len[1:9])
        if op_len[0] == 0 or pos + 9 + length > size:
            break
        pos += 9 + length
    return pos


class RecoveredMcap:
    """Read a cut-off MCAP file up to its last complete record, with rosbags' scanner.

    Uses rosbags' ``McapReader`` internals (``_open``, ``meta_scan``, ``messages_scan``; checked
    against rosbags 0.11). Messages are deserialised with the ROS 2 Humble typestore, which
    holds every message type mapweave decodes.
    """

    def __init__(self, path: Path):
        from rosbags.rosbag2.errors import ReaderError
        from rosbags.rosbag2.storage_mcap import McapReader

        from mapweave.io.ros_msgs import typestore

        self.path = path
        self._store = typestore()
        self._mcap = McapReader(path)
        self._mcap.bio = path.open("rb")
        try:
            self._mcap._open()
        except ReaderError as err:
            if self._mcap.data_start == 0:
                self.close()
                raise InputError(f"MCAP file cannot be read ({err})", path=path) from None
        size = path.stat().st_size
        self._mcap.data_end = last_complete_record(self._mcap.bio, self._mcap.data_start, size)
        try:
            self._mcap.meta_scan()
        except (ReaderError, ValueError, struct.error) as err:
            self.close()
            raise InputError(f"cut-off MCAP file could not be scanned ({err})", path=path) from None
        stats = self._mcap.statistics
        counts = stats.channel_message_counts
        self.connections = [
            c._replace(msgcount=counts.get(c.id, 0)) for c in self._mcap.connections
        ]
        self.start_time = stats.start_time if stats.message_count else 0
        self.end_time = stats.end_time + 1 if stats.message_count else 0
        self.message_count = stats.message_count
        self.note = (
            f"file is cut off (no MCAP footer): read {stats.message_count} messages in "
            f"the first {self._mcap.data_end} of {size} bytes; the rest is lost"
        )
        log.warning("%s: %s", path, self.note)

    @property
    def duration(self) -> int:
        return max(0, self.end_time - self.start_time)

    def messages(self, connections=()):
        conns = connections or self.connections
        yield from self._mcap.messages_scan(conns)

    def deserialize(self, raw: bytes, msgtype: str):
        return self._store.deserialize_cdr(raw, msgtype)

    def close(self) -> None:
        if self._mcap.bio is not None:
            self._mcap.bio.close()
            self._mcap.bio = None
