"""``mapweave agent``: one agent streaming its session to the live server (docs/live.md).

:meth:`LiveAgent.run` reads as its steps:

1. cut the session into parts (:func:`~mapweave.live.stream.session_parts`); a bag is mapped
   into a session first (the agent pipeline runs below real time on a 2-core machine, so a bag
   is not mapped while it streams: see docs/live.md),
2. ask the server what it holds of this agent already (a rejoining agent sends only the rest),
3. until every part is acknowledged: take the released part of highest priority (``--rate
   realtime``: a part is released at its recorded time after the start; ``max``: all at once),
   wait for the token bucket, send its next unacknowledged chunk as a query and read the
   acknowledgement; a chunk without one (lost, or the server down) or refused (corrupt) is
   sent again, a refused part whole,
4. the summary: bytes per interval, the most bytes in any 10 s, chunks resent, faults injected.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mapweave.live.budget import ByteLog, TokenBucket
from mapweave.live.link import FaultyLink, open_session
from mapweave.live.protocol import INGEST, STATUS, Kind, encode_chunk, split_part
from mapweave.live.stream import Part, session_parts

log = logging.getLogger(__name__)

#: ``progress(agent, parts acknowledged, parts, bytes sent)``
Progress = Callable[[str, int, int, int], None]


@dataclass
class AgentStats:
    sent_chunks: int = 0
    resent_chunks: int = 0
    unanswered: int = 0  # queries without a reply (lost, server down)
    refused: int = 0  # the server refused the chunk (corrupt) or its part (CRC)
    skipped_parts: int = 0  # held by the server already (rejoin)
    log: ByteLog = field(default_factory=ByteLog)


class LiveAgent:
    def __init__(
        self,
        agent: str,
        budget: float,
        *,
        realtime: bool = True,
        ack_timeout: float = 2.0,
        link: FaultyLink | None = None,
        interval: float = 1.0,
        stop_after: float | None = None,
    ) -> None:
        self.agent, self.budget, self.realtime = agent, float(budget), realtime
        self.ack_timeout, self.link, self.interval = ack_timeout, link, interval
        self._wait = ack_timeout  # the current ack wait (backs off while none come)
        self.bucket = TokenBucket(self.budget)
        self.chunk_size = int(max(512, min(64 * 1024, self.bucket.capacity / 2)))
        self.stats = AgentStats()
        self.stop_after = stop_after  # test bench: drop out after that many seconds

    def run(
        self, zenoh, session_path: Path, connect: str, progress: Progress | None = None
    ) -> dict:
        parts = session_parts(session_path)  # step 1
        z = open_session(zenoh, connect=connect)
        try:
            acked = self._held(z, parts)  # step 2
            self._stream(z, parts, acked, progress or (lambda *a: None))  # step 3
        finally:
            z.close()
        return self.summary(parts, acked, session_path)  # step 4

    # ----------------------------------------------------------------- steps
    def _held(self, z, parts: list[Part]) -> dict[int, set[int]]:
        """Per part seq, the chunk indices the server holds (all of them for complete parts)."""
        chunks = {
            p.seq: split_part(self.agent, p.seq, p.kind, p.key, p.body, self.chunk_size)
            for p in parts
        }
        self._chunks = chunks
        acked: dict[int, set[int]] = {p.seq: set() for p in parts}
        for r in z.get(STATUS.format(agent=self.agent), timeout=self.ack_timeout):
            if r.ok is None:
                continue
            held = json.loads(r.ok.payload.to_bytes())
            for s in held.get("parts", []):
                if s in acked:
                    acked[s] = set(range(len(chunks[s])))
                    self.stats.skipped_parts += 1
            for s, h in held.get("chunks", {}).items():
                if int(s) in acked and h.get("count") == len(chunks[int(s)]):
                    acked[int(s)] |= set(h.get("have", []))
        return acked

    def _stream(self, z, parts: list[Part], acked, progress: Progress) -> None:
        t0 = time.monotonic()
        self.stats.log = ByteLog(t0)
        tried: set[tuple[int, int]] = set()
        last_log = t0
        while True:
            now = time.monotonic() - t0
            if self.stop_after is not None and now > self.stop_after:
                log.warning("agent %s: dropping out after %.1f s (test bench)", self.agent, now)
                return
            todo = [p for p in parts if len(acked[p.seq]) < len(self._chunks[p.seq])]
            if not todo:
                return
            ready = [p for p in todo if not self.realtime or p.release <= now]
            ready = [p for p in ready if p.kind != Kind.END or len(todo) == 1]  # END goes last
            if not ready:
                time.sleep(min(0.05, max(0.0, min(p.release for p in todo) - now)))
                continue
            part = min(ready, key=Part.priority)
            c = next(c for c in self._chunks[part.seq] if c.index not in acked[part.seq])
            data = encode_chunk(c)
            time.sleep(self.bucket.delay(len(data)))
            if (c.seq, c.index) in tried:
                self.stats.resent_chunks += 1
            tried.add((c.seq, c.index))
            for frame in self.link.apply(data) if self.link else [data]:
                self.bucket.take(len(frame))
                self.stats.log.add(len(frame))
                self.stats.sent_chunks += 1
                self._send(z, frame, acked)
            done = sum(len(acked[p.seq]) == len(self._chunks[p.seq]) for p in parts)
            progress(self.agent, done, len(parts), self.stats.log.total)
            if time.monotonic() - last_log >= self.interval:
                last_log = time.monotonic()
                per = self.stats.log.per_interval(self.interval)
                log.info("agent %s: %d B in the last interval", self.agent, per[-1] if per else 0)

    def _send(self, z, frame: bytes, acked) -> None:
        """One chunk as a query; its ack marks it (or its part) done. No reply doubles the
        wait for the next one (up to 16x ``ack_timeout``: a server busy fusing or restarting
        is not flooded with copies); a reply brings it back to ``ack_timeout``."""
        got = False
        wait = self._wait
        for r in z.get(INGEST.format(agent=self.agent), payload=frame, timeout=wait):
            if r.ok is None:
                continue
            got = True
            a = json.loads(r.ok.payload.to_bytes())
            seq = a.get("seq")
            if a.get("ok") and seq in acked:
                acked[seq].add(int(a["chunk"]))
                if a.get("complete"):
                    acked[seq] = set(range(len(self._chunks[seq])))
            else:
                self.stats.refused += 1
                if a.get("resend_part") and seq in acked:
                    acked[seq] = set()
        if not got:
            self.stats.unanswered += 1
        self._wait = self.ack_timeout if got else min(2 * wait, 16 * self.ack_timeout)

    def summary(self, parts, acked, session_path: Path) -> dict:
        lg = self.stats.log
        wall = (lg.times[-1] if lg.times else 0.0) or 1e-9
        sensor = max((p.release for p in parts), default=0.0)
        done = sum(len(acked[p.seq]) == len(self._chunks[p.seq]) for p in parts)
        return {
            "agent": self.agent,
            "session": str(session_path),
            "parts": len(parts),
            "parts_acknowledged": done,
            "complete": done == len(parts),
            "budget_bytes_s": self.budget,
            "bytes_sent": lg.total,
            "session_part_bytes": sum(len(p.body) for p in parts),
            "bytes_per_interval": lg.per_interval(self.interval),
            "interval_s": self.interval,
            "max_10s_bytes": lg.max_window(10.0),
            "max_10s_allowed": 1.1 * 10 * self.budget,
            "chunks_sent": self.stats.sent_chunks,
            "chunks_resent": self.stats.resent_chunks,
            "unanswered": self.stats.unanswered,
            "refused": self.stats.refused,
            "parts_already_held": self.stats.skipped_parts,
            "injected": dict(self.link.counts) if self.link else {},
            "stream_s": wall,
            "sensor_s": sensor,
            "rate": "realtime" if self.realtime else "max",
        }


def prepare_input(path: Path, cfg, *, agent: str | None, work: Path | None) -> tuple[Path, dict]:
    """(session folder to stream, notes): ``path`` itself when it is a session; a sensor input
    (bag, folder) is first mapped by the agent pipeline into ``work/<agent>`` (not while it
    streams: the pipeline's real-time factor is reported in the notes, docs/live.md)."""
    from mapweave.errors import InputError
    from mapweave.pipeline.agent import AgentPipeline, agent_name
    from mapweave.pipeline.session import is_session

    path = Path(path)
    if is_session(path):
        return path, {"mapped": False}
    if not path.exists():
        raise InputError("input not found (expected a session folder or a bag)", path=path)
    if work is None:
        raise InputError("a bag is mapped before it streams: give --work FOLDER", path=path)
    name = agent or agent_name(path)
    pipe = AgentPipeline.from_config(cfg, agent=name)
    local = pipe.run(path, Path(work) / name)
    return Path(work) / name, {
        "mapped": True,
        "mapping_wall_s": local.wall_s,
        "sensor_s": local.duration,
        "mapping_realtime_factor": local.realtime_factor,
    }
