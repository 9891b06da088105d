"""``mapweave serve``: the live fusion server (docs/live.md).

:class:`LiveServer` answers two zenoh queryables: ``mapweave/live/ingest/<agent>`` takes one
chunk per query (persisted in the :class:`~mapweave.live.inbox.Inbox` before the
acknowledgement goes back, so an acknowledged chunk survives ``kill -9``) and
``mapweave/live/status/<agent>`` tells a (re)joining agent what is held already.

:meth:`LiveServer.run` is the fusion loop. Whenever parts have completed it makes a new
version of the global map: it brings the partial session of every agent with new parts up to
date, fuses, writes the run folder in place (``fuse``'s files, each replaced atomically),
persists its own state (``live/state.json``: version, arrival order, counts, latencies) and
publishes the version, every agent's keyframe poses and the compact global map. Two passes:

- **full**: the mission pipeline over all agents' partial sessions in their order of first
  arrival (keyframe matching, registration, pose graph: a new agent is placed as ``fuse``
  places it, new inter-agent edges re-optimise the graph; EM fusion of eq. 10 in arrival
  order) and the evaluation (ground truth only when the inputs carry it). Registrations of
  keyframe pairs whose clouds, local clouds and landmarks did not change are kept.
- **fast** (:meth:`LiveServer._fast`): when every agent was in the last full pass, its new
  keyframes are placed by their odometry from their last optimised keyframe and only
  rendering and EM fusion run; a full pass is then started in the background on a copy of the
  sessions, and becomes the next version (or the base of the next fast one).

The last version, once every agent's session is complete, is a full pass: it equals an offline
``fuse`` of the same sessions in the same order. The latency from a part's arrival to the
first persisted version holding it is measured (``latency_s`` in the state).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.errors import InputError, MapweaveError
from mapweave.io.atomic import atomic_write_text, write_marker
from mapweave.live.inbox import Inbox
from mapweave.live.link import open_session
from mapweave.live.protocol import INGEST, MAP, POSES, STATUS, VERSION_KEY, ack, decode_chunk

log = logging.getLogger(__name__)

STATE_FORMAT = "mapweave.live_server"


@dataclass
class ServerStats:
    chunks: int = 0
    bytes: int = 0
    duplicates: int = 0
    corrupt: int = 0
    bad_parts: int = 0
    parts: int = 0
    fusions: int = 0
    failed_fusions: int = 0
    arrivals: dict = field(default_factory=dict)  # agent -> [[t, bytes], ...] (wall time)


class LiveServer:
    def __init__(self, out: str | Path, cfg, *, evaluate: bool = True) -> None:
        from mapweave.io.outputs import RUN

        self.out, self.cfg, self.evaluate = Path(out), cfg, evaluate
        self.out.mkdir(parents=True, exist_ok=True)
        if not (self.out / "mission.json").is_file():
            write_marker(self.out, RUN)
            self._write_empty_run()
        self.inbox = Inbox(self.out / "live")
        self.lock = threading.Lock()
        self.events: queue.Queue = queue.Queue()
        self.stats = ServerStats()
        st = self._read_state()
        self.version = int(st.get("version", 0))
        self.order: list[str] = list(st.get("order", []))
        self.latency: list[float] = list(st.get("latency_s", []))
        self.fused_parts: dict[str, int] = dict(st.get("fused_parts", {}))
        earlier = bool(st) or bool(self.inbox.agents)
        self.restarts = int(st.get("restarts", 0)) + 1 if earlier else 0
        for a in sorted(self.inbox.agents):  # parts persisted by an earlier run, not yet fused
            if a not in self.order:
                self.order.append(a)
        self.session = None
        self._registrations: dict = {}  # keyframe pairs registered by earlier versions
        self._last = None  # the last full pass's MissionResult (the fast path's base)
        self._full_counts: dict | None = None  # the parts the last full pass fused
        self._full_due = False
        self._full_thread: threading.Thread | None = None
        self._full_result = None
        self._waiting: list[tuple[str, float]] = []  # arrivals of agents not fused yet

    # ----------------------------------------------------------------- zenoh side
    def open(self, zenoh, listen: str) -> None:
        self.session = open_session(zenoh, listen=listen)
        self._q = [
            self.session.declare_queryable(INGEST.format(agent="*"), self._on_chunk),
            self.session.declare_queryable(STATUS.format(agent="*"), self._on_status),
        ]
        self._pub_version = self.session.declare_publisher(VERSION_KEY)
        self._pub_map = self.session.declare_publisher(MAP)
        self._write_state()

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None

    def _on_chunk(self, query) -> None:
        data = query.payload.to_bytes() if query.payload is not None else b""
        reply = self.ingest(data, time.time())
        query.reply(query.key_expr, reply)

    def _on_status(self, query) -> None:
        agent = str(query.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            held = self.inbox.held(agent)
        query.reply(query.key_expr, json.dumps(held | {"version": self.version}).encode())

    def ingest(self, data: bytes, t: float) -> bytes:
        """One chunk in: persisted and acknowledged, or refused (corrupt, bad part)."""
        self.stats.chunks += 1
        self.stats.bytes += len(data)
        try:
            c = decode_chunk(data)
        except InputError as e:
            self.stats.corrupt += 1
            return ack(False, error=str(e))
        self.stats.arrivals.setdefault(c.agent, []).append([t, len(data)])
        with self.lock:
            try:
                new, complete = self.inbox.take(c)
            except InputError as e:
                self.stats.bad_parts += 1
                return ack(False, c, error=str(e), resend_part=True)
            if not new:
                self.stats.duplicates += 1
            elif complete:
                self.stats.parts += 1
                if c.agent not in self.order:
                    self.order.append(c.agent)
                self.events.put((c.agent, t))
        return ack(True, c, complete=complete, version=self.version)

    # ----------------------------------------------------------------- fusion loop
    def run(self, *, expect: int | None = None, stop: threading.Event | None = None) -> None:
        """Fuse as parts complete, until ``stop`` is set or (``expect``) that many agents'
        sessions are complete and fused by a full pass."""
        stop = stop or threading.Event()
        if any(self._pending()):
            self.events.put((None, time.time()))  # parts from before a restart
        while not stop.is_set():
            try:
                arrivals = [self.events.get(timeout=0.2)]
                while not self.events.empty():
                    arrivals.append(self.events.get_nowait())
                self.fuse_once([(a, t) for a, t in arrivals if a is not None])
            except queue.Empty:
                pass
            self._collect_full()
            self._start_full()
            if expect is not None and self.finished(expect):
                break
        if self._full_thread is not None:
            self._full_thread.join()

    def finished(self, expect: int) -> bool:
        """``expect`` agents complete, everything fused, the last version a full pass."""
        return (
            self.complete_agents() >= expect
            and not any(self._pending())
            and self._full_thread is None
            and self._full_counts == self.fused_parts
        )

    def complete_agents(self) -> int:
        return sum(box.final for box in self.inbox.agents.values())

    def _pending(self):
        with self.lock:
            return [len(self.inbox.agents[a].parts) != self.fused_parts.get(a) for a in self.order]

    def fuse_once(self, arrivals: list[tuple[str, float]]) -> None:
        """A new version of every part that completed before now: the fast path (new
        keyframes of agents already placed, under the last full pass's poses) when it applies,
        else a full pass."""
        with self.lock:
            order = list(self.order)
            counts = {a: len(self.inbox.agents[a].parts) for a in order}
            paths = [p for p in (self.inbox.session(a) for a in order) if p is not None]
            provisional = {a: self.inbox.provisional(a) for a in order}
        if not paths:
            return
        try:
            res = self._fast(paths) if self._last is not None else None
            fast = res is not None
            if not fast:
                res, metrics = self._fuse(paths)
                self._last, self._full_counts = res, counts
            else:
                metrics, self._full_due = {}, True
        except MapweaveError as e:
            self.stats.failed_fusions += 1
            log.warning(
                "live: fusion of version %d failed, kept the last one: %s", self.version + 1, e
            )
            return
        self._commit(res, metrics, counts, provisional, arrivals, fast=fast)

    def _commit(self, res, metrics, counts, provisional, arrivals, *, fast: bool) -> None:
        """Write the version (run folder, state), publish it, record the latencies."""
        from mapweave.report.run_folder import write_run

        self.version += 1
        self.stats.fusions += 1
        self.fused_parts = counts
        metrics["live"] = {"version": self.version, "provisional_clouds": provisional}
        metrics["live"] |= {k: self.summary()[k] for k in ("order", "fused_parts", "dropped")}
        metrics["live"]["pass"] = "fast" if fast else "full"
        write_run(self.out, res, metrics, name=self.out.name)
        done = time.time()
        fused = {a.agent for a in res.agents} - set(res.unanchored)
        waiting = self._waiting + list(arrivals)
        self.latency += [done - t for a, t in waiting if a in fused]
        self._waiting = [(a, t) for a, t in waiting if a not in fused]
        self._write_state(provisional)
        self._publish(res)
        log.info(
            "live: version %d (%s pass; %s), latency %s",
            self.version,
            "fast" if fast else "full",
            ", ".join(f"{a} {n} parts" for a, n in counts.items()),
            f"{max(done - t for _, t in arrivals):.2f} s" if arrivals else "-",
        )

    def _fuse(self, paths: list[Path]):
        """A full pass: the mission pipeline over the partial sessions (and the evaluation)."""
        from mapweave.eval.mission import MissionEvaluation
        from mapweave.pipeline.mission import MissionPipeline

        res = MissionPipeline(self.cfg, registrations=self._registrations).run_mission(paths)
        ev = MissionEvaluation.from_result(res) if self.evaluate else None
        return res, (ev.as_dict() if ev is not None else {})

    def _fast(self, paths: list[Path]):
        """The fast path over the agents of the last full pass (an agent new since waits for
        the next full pass, which places it), or None where it does not apply.

        Keyframes the last full pass optimised keep its poses; a newer keyframe of the same
        agent is placed by the agent's odometry from its last optimised keyframe
        (``T_k = T_last @ inv(odo_last) @ odo_k``). Then only rendering and EM fusion run
        (:meth:`MissionPipeline.fuse_placed`); matching, registration and the pose graph wait
        for the next full pass, which runs in the background."""
        from mapweave.geometry import inv
        from mapweave.graph.pose_graph import PoseGraphResult
        from mapweave.pipeline.mission import MissionPipeline, MissionResult
        from mapweave.pipeline.session import load_local_map

        last = self._last
        placed = [a.agent for a in last.agents]
        by = {p.name: p for p in paths}
        if not set(placed) <= set(by):
            return None
        agents = [load_local_map(by[a]) for a in placed]  # newcomers wait for a full pass
        if len(agents) < len(paths):
            self._full_due = True
        old = last.solution
        poses = dict(old.poses)
        for a in agents:  # (an unanchored agent's poses are in its component's frame)
            known = [k for k in range(len(a.poses)) if (a.agent, k) in poses]
            if not known:
                return None
            k0 = max(known)
            for k in range(k0 + 1, len(a.poses)):
                poses[(a.agent, k)] = poses[(a.agent, k0)] @ inv(a.poses[k0]) @ a.poses[k]
        sol = PoseGraphResult(poses, dict(old.T_global_origin), old.components, old.unanchored)
        pipe = MissionPipeline(self.cfg)
        local, gmap, sent = pipe.fuse_placed(agents, sol)
        return MissionResult(
            agents, last.matchings, last.edges, last.registrations, last.graph, sol, gmap,
            dict(sol.T_global_origin), list(sol.unanchored), sent, dict(pipe.mtimer), local,
            dict(last.unanchored_why),
        )  # fmt: skip

    def _start_full(self) -> None:
        """A full pass in the background when a fast version is newer than the last full
        one: on a copy of the partial sessions (``live/snapshot/``), so parts arriving
        meanwhile do not change its input."""
        import shutil

        if not self._full_due or self._full_thread is not None:
            return
        self._full_due = False
        with self.lock:
            order = list(self.order)
            counts = {a: len(self.inbox.agents[a].parts) for a in order}
            paths = []
            for a in order:
                src = self.inbox.session(a)
                if src is None:
                    continue
                dst = self.out / "live" / "snapshot" / a
                shutil.rmtree(dst, ignore_errors=True)
                paths.append(Path(shutil.copytree(src, dst)))

        def full():
            try:
                self._full_result = (*self._fuse(paths), counts)
            except MapweaveError as e:
                self.stats.failed_fusions += 1
                log.warning("live: background full pass failed: %s", e)
                self._full_result = None

        self._full_thread = threading.Thread(target=full, daemon=True)
        self._full_thread.start()

    def _collect_full(self) -> None:
        """A finished background pass becomes the base of the fast path; on the data fused
        now it is itself the next version (exact), else a fast pass goes on top of it."""
        if self._full_thread is None or self._full_thread.is_alive():
            return
        self._full_thread, result = None, self._full_result
        if result is None:
            self._full_due = True
            return
        res, metrics, counts = result
        self._last, self._full_counts = res, counts
        with self.lock:
            now = {a: len(self.inbox.agents[a].parts) for a in self.order}
            provisional = {a: self.inbox.provisional(a) for a in self.order}
        if now == counts:
            self._commit(res, metrics, counts, provisional, [], fast=False)
        else:
            self.events.put((None, time.time()))

    def _publish(self, res) -> None:
        if self.session is None:
            return
        from mapweave.fusion.messages import MapMessage, encode_message

        doc = {"version": self.version, "order": self.order, "unanchored": res.unanchored}
        self._pub_version.put(json.dumps(doc).encode())
        for a in res.agents:
            if a.agent in res.unanchored:
                continue
            poses = {int(k): np.asarray(T).tolist() for k, T in res.keyframe_poses(a.agent).items()}
            self.session.put(POSES.format(agent=a.agent), json.dumps(poses).encode())
        gm = res.global_map
        if gm.voxels is not None and len(gm.voxels):
            msg = MapMessage("global", self.version, float(gm.fusion.voxel), gm.voxels)
            try:
                self._pub_map.put(encode_message(msg, self.cfg.fusion.top_k_classes))
            except InputError as e:
                log.warning("live: global map not published: %s", e)

    # ----------------------------------------------------------------- state
    def summary(self) -> dict:
        from mapweave.live.budget import max_window

        s = self.stats
        lat = np.asarray(self.latency, float)
        return {
            "format": STATE_FORMAT,
            "format_version": 1,
            "version": self.version,
            "order": self.order,
            "restarts": self.restarts,
            "fused_parts": self.fused_parts,
            "complete_agents": self.complete_agents(),
            "dropped": {
                "corrupt_chunks": s.corrupt,
                "duplicate_chunks": s.duplicates,
                "bad_parts": s.bad_parts,
                "failed_fusions": s.failed_fusions,
            },
            "received": {"chunks": s.chunks, "bytes": s.bytes, "parts": s.parts},
            "max_10s_bytes": {
                a: max_window([t for t, _ in v], [n for _, n in v]) for a, v in s.arrivals.items()
            },
            "arrivals": s.arrivals,
            "latency_s": self.latency,
            "latency_summary": (
                {"median": float(np.median(lat)), "max": float(lat.max()), "count": len(lat)}
                if len(lat)
                else None
            ),
        }

    def _write_state(self, provisional: dict | None = None) -> None:
        doc = self.summary() | {"provisional_clouds": provisional or {}}
        atomic_write_text(self.out / "live" / "state.json", json.dumps(doc, indent=1))

    def _read_state(self) -> dict:
        f = self.out / "live" / "state.json"
        if not f.is_file():
            return {}
        try:
            doc = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as e:
            raise InputError(f"corrupt live server state ({e})", path=f) from None
        if not isinstance(doc, dict) or doc.get("format") != STATE_FORMAT:
            raise InputError(f"not a {STATE_FORMAT} state file", path=f, field="format")
        return doc

    def _write_empty_run(self) -> None:
        from mapweave.report.run_folder import MISSION_FORMAT, MISSION_FORMAT_VERSION

        doc = {"format": MISSION_FORMAT, "format_version": MISSION_FORMAT_VERSION}
        doc |= {"sessions": [], "order": [], "unanchored": []}
        atomic_write_text(self.out / "mission.json", json.dumps(doc, indent=2))
