"""Several agents end to end: one :class:`AgentPipeline` per agent, then collaborative fusion.

:meth:`MissionPipeline.run` reads as its steps: map (or load) every agent's session, pick the
keyframe pairs worth registering across agents, register them (landmarks first, geometry as the
fallback), solve the multi-agent pose graph, re-render each agent's submaps under its optimised
keyframe poses (no scan is re-integrated), send each local map as a compact message and fuse
the messages into the :class:`GlobalMap` in arrival order (paper 004 eq. 10).

Candidate pairs (paper 000 §3.4): the semantic keyframe matcher pairs keyframes sharing
landmarks; keyframes without landmarks are paired by a cheap place descriptor (a yaw-invariant
ring key of the keyframe cloud's height per range ring, as in Scan Context, concatenated with
the submap's class histogram): each keyframe keeps its ``place_candidates`` most similar
partners, and at most ``max_registrations`` pairs per agent pair go on to registration. The
saving against exhaustive matching and, with ground truth, the true overlaps kept are reported.
Every accepted pair is refined on the local submaps around its two keyframes
(:class:`mapweave.fusion.keyframe_registration.SubmapRefinement`, ``submap_neighbours``
keyframes each side) and then enters the graph with the tighter ``refined_sigma_*`` noise.

An agent whose map cannot be anchored to the first agent (too few agreeing inter-agent edges)
is reported in ``MissionResult.unanchored`` and not fused. Evaluation against simulator ground
truth is :func:`mapweave.commands.demo.evaluate` (it reads files; this module does not).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.config import MapweaveConfig
from mapweave.errors import InputError
from mapweave.geometry import inv, transform_points
from mapweave.pipeline.agent import AgentPipeline, pipeline_options
from mapweave.pipeline.session import Session, is_session

log = logging.getLogger(__name__)

Transport = Callable[[list[tuple[str, bytes]]], list[tuple[str, bytes]]]
Progress = Callable[[str, int, int | None], None]  # (step, done, total)


@dataclass
class AgentMap:
    """One agent's session as the fusion needs it (keyframe poses in its origin frame)."""

    agent: str
    session: Session
    poses: np.ndarray  # (K, 4, 4) T_origin_kf, by keyframe id
    frames: np.ndarray  # (K,) trajectory index of each keyframe
    labelset: str | None
    raw_bytes: int | None
    _clouds: dict = field(default_factory=dict, repr=False)

    @classmethod
    def load(cls, path: str | Path) -> AgentMap:
        s = Session.load(path)
        kfs = sorted(s.keyframes, key=lambda k: int(k["id"]))
        if not kfs:
            raise InputError("session has no keyframes", path=path, field="keyframes")
        poses = np.array([np.asarray(k["anchor"], float) for k in kfs]).reshape(-1, 4, 4)
        a = cls(
            s.agent,
            s,
            poses,
            np.array([int(k["frame"]) for k in kfs]),
            s.manifest.get("labelset"),
            None,
        )
        a.raw_bytes = _size_of(a.input_path)  # the input as found (see input_path)
        return a

    def cloud(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(points (N, 3) in the keyframe frame, intensity (N,))."""
        if k not in self._clouds:
            c = self.session.keyframe_cloud(k)
            self._clouds[k] = (np.asarray(c["points"], float), np.asarray(c["intensity"]))
        return self._clouds[k]

    def local_cloud(self, k: int, neighbours: int) -> np.ndarray:
        """Keyframe ``k``'s cloud merged with the clouds of up to ``neighbours`` keyframes on
        each side, placed in ``k``'s frame by this agent's odometry poses (so only as exact as
        the odometry over that stretch: millimetres to a few centimetres on the simulator).

        Keyframe 0 is never merged with the others: the odometry's first pose carries its
        start-up levelling, measured 0.3-0.4 degrees off the following poses on the simulator
        (against 0.01 degrees between later keyframes), which would tilt the merged cloud."""
        key = ("local", k, neighbours)
        if key not in self._clouds:
            lo, hi = max(1, k - neighbours), min(len(self.poses), k + neighbours + 1)
            if k == 0:
                lo, hi = 0, 1
            T_k = inv(self.poses[k])
            self._clouds[key] = np.concatenate(
                [transform_points(T_k @ self.poses[j], self.cloud(j)[0]) for j in range(lo, hi)]
            )
        return self._clouds[key]

    def degeneracy(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray] | None:
        """Per scan of the session: (degenerate flags (F,), weak axes (F, 3) in the odometry
        frame, NaN where none was computed, or None for sessions that did not store them,
        start-up flags (F,): the odometry's ``init`` frames); None without a diagnostics
        file."""
        frames = self.session.diagnostics()
        if frames is None:
            return None
        try:
            flags = np.array([bool(d["degenerate"]) for d in frames], dtype=bool)
            init = np.array([d.get("mode") == "init" for d in frames], dtype=bool)
            if not all("weak_direction" in d for d in frames):
                return flags, None, init
            weak = np.array(
                [d["weak_direction"] or [np.nan] * 3 for d in frames], dtype=np.float64
            ).reshape(len(frames), 3)
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(
                f"malformed diagnostics ({err})",
                path=self.session.path / "diagnostics.json",
                field="frames",
            ) from None
        return flags, weak, init

    def submaps(self):
        """The session's SubmapCollection (loaded once)."""
        if "submaps" not in self._clouds:
            self._clouds["submaps"] = self.session.submaps()
        return self._clouds["submaps"]

    @property
    def input_path(self) -> Path:
        """The session's input: absolute as recorded; a relative path (sessions written
        before inputs were recorded absolute: relative to the folder ``map`` ran in) is looked
        up from the current folder, then from each folder above the session; the first that
        exists, else the path as recorded."""
        raw = str(self.session.manifest.get("input") or "")
        p = Path(raw)
        if p.is_absolute() or not raw:
            return p
        bases = [Path.cwd(), *Path(self.session.path).resolve().parents]
        return next((b / p for b in bases if (b / p).exists()), p)


def _size_of(p: Path) -> int | None:
    if p.is_file():
        return p.stat().st_size
    if p.is_dir():
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    return None


@dataclass
class PairMatching:
    """Candidate keyframe pairs of two agents and how they compare with exhaustive matching."""

    a: str
    b: str
    pairs: np.ndarray  # (M, 2) keyframe ids (a, b)
    exhaustive: int
    semantic: int  # of the pairs, those the landmark matcher proposed
    true_overlaps: int | None = None
    kept_overlaps: int | None = None

    def as_dict(self) -> dict:
        return {
            "a": self.a,
            "b": self.b,
            "candidates": int(len(self.pairs)),
            "exhaustive": self.exhaustive,
            "semantic": self.semantic,
            "saved_fraction": 1 - len(self.pairs) / self.exhaustive if self.exhaustive else 0,
            "true_overlaps": self.true_overlaps,
            "kept_overlaps": self.kept_overlaps,
        }


@dataclass
class MissionResult:
    """What fusion produced; poses are in the global frame (the first agent's origin)."""

    agents: list[AgentMap]
    matchings: list[PairMatching]
    edges: list[dict]  # accepted inter-agent registrations
    registrations: int
    graph: object  # MultiAgentPoseGraph
    solution: object  # PoseGraphResult
    global_map: object  # GlobalMap
    T_global_origin: dict[str, np.ndarray]
    unanchored: list[str]
    bytes_sent: dict[str, int]
    timings: dict[str, float]
    local_maps: dict[str, object] = field(default_factory=dict)  # VoxelMapArrays, origin frame

    def keyframe_poses(self, agent: str) -> dict[int, np.ndarray]:
        return {k: T for (a, k), T in self.solution.poses.items() if a == agent}

    def trajectory(self, agent: AgentMap):
        """Every scan pose in the global frame: odometry corrected by its keyframe's shift."""
        from mapweave.types import Trajectory

        traj = agent.session.trajectory
        kf_poses = self.keyframe_poses(agent.agent)
        corr = np.array([kf_poses[k] @ inv(agent.poses[k]) for k in range(len(agent.poses))])
        idx = np.clip(
            np.searchsorted(agent.frames, np.arange(len(traj)), side="right") - 1, 0, len(corr) - 1
        )
        return Trajectory(traj.stamps, corr[idx] @ traj.poses)


class MissionPipeline(AgentPipeline):
    """Maps every agent (an :class:`AgentPipeline` run per bag, or an existing session) and
    fuses them; the single-agent steps are inherited, the mission steps are added.

    The agents' options (``perception``, ``every_frame``) come from ``cfg.pipeline`` unless
    passed here, as for :meth:`AgentPipeline.from_config`."""

    def __init__(
        self,
        cfg: MapweaveConfig | None = None,
        *,
        transport: Transport | None = None,
        **kwargs,
    ) -> None:
        cfg = cfg or MapweaveConfig()
        super().__init__(cfg, **pipeline_options(cfg, kwargs))
        self.transport = transport or (lambda msgs: msgs)

    # ----------------------------------------------------------------- the steps
    def run_mission(
        self,
        inputs: list[str | Path],
        sessions_dir: str | Path | None = None,
        *,
        progress: Progress | None = None,
        previous=None,
    ) -> MissionResult:
        """Fuse ``inputs`` (sessions, or sensor inputs mapped into ``sessions_dir``).

        ``previous``: a :class:`MissionResult`-like state (agents, graph, global map) to extend
        incrementally with the new inputs (paper 000's dynamic update)."""
        self._progress = progress or (lambda step, done, total: None)
        self.mtimer: dict[str, float] = {}
        old = list(previous.agents) if previous is not None else []
        new = self._sessions(inputs, sessions_dir)
        agents = old + new
        self._check_agents(agents)
        matchings = self._match(agents, len(old))
        edges, n_reg = self._register(agents, matchings)
        graph, sol = self._optimise(agents, edges, previous)
        local = self._render(agents, sol)
        gmap, sent = self._exchange(agents, local, sol, previous)
        return MissionResult(
            agents,
            matchings,
            edges,
            n_reg,
            graph,
            sol,
            gmap,
            {a.agent: sol.T_global_origin[a.agent] for a in agents},
            list(sol.unanchored),
            sent,
            dict(self.mtimer),
            local,
        )

    # ----------------------------------------------------------------- agents
    def _sessions(self, inputs, sessions_dir) -> list[AgentMap]:
        out = []
        for i, path in enumerate(inputs):
            path, mapped = Path(path), None
            if not is_session(path):
                path, mapped = self._map_agent(path, sessions_dir)
            a = AgentMap.load(path)
            if mapped is not None and mapped.submaps is not None:  # skip re-reading them
                a._clouds["submaps"] = mapped.submaps
            out.append(a)
            self._progress("agents", i + 1, len(inputs))
        return out

    def _map_agent(self, path: Path, sessions_dir):
        """Run the inherited single-agent steps on a sensor input: (session, AgentResult)."""
        if sessions_dir is None:
            raise InputError(
                "not a session folder (and no folder to map sensor input into)", path=path
            )
        from mapweave.pipeline.agent import _agent_name

        name = _agent_name(path)
        out = Path(sessions_dir) / name
        t0 = time.perf_counter()
        self.agent = name

        def prog(done, total):
            self._progress(f"map {name}", done, total)

        result = self.run(path, out, progress=prog)
        self.mtimer[f"map:{name}"] = time.perf_counter() - t0
        return out, result

    def _check_agents(self, agents: list[AgentMap]) -> None:
        names = [a.agent for a in agents]
        if len(set(names)) != len(names):
            raise InputError(f"agent names must be unique, got {names}", field="agent")
        sets = {a.labelset for a in agents}
        if len(sets) > 1:
            detail = ", ".join(f"{a.agent}: {a.labelset}" for a in agents)
            raise InputError(
                f"sessions use different label sets ({detail}); fuse maps of one label set",
                path=agents[-1].session.path,
                field="labelset",
            )
        ncls = {a.submaps().num_classes for a in agents}
        if len(ncls) > 1:
            raise InputError(
                f"sessions' maps have different class counts {sorted(ncls)}",
                path=agents[-1].session.path,
                field="submaps",
            )

    # ----------------------------------------------------------------- matching
    def _match(self, agents: list[AgentMap], n_old: int) -> list[PairMatching]:
        t0 = time.perf_counter()
        desc = [place_descriptors(a) for a in agents]
        lms = [keyframe_landmarks(a, self.cfg.mission.landmark_range_m) for a in agents]
        out = []
        for j in range(max(1, n_old), len(agents)):
            for i in range(j):
                out.append(self._match_pair(agents[i], agents[j], desc[i], desc[j], lms[i], lms[j]))
        self.mtimer["matching"] = time.perf_counter() - t0
        return out

    def _match_pair(self, a, b, da, db, la, lb) -> PairMatching:
        from mapweave.fusion.keyframe_matching import KeyframeMatcher

        m = self.cfg.mission
        sem = KeyframeMatcher.from_config(self.cfg.fusion).match(la, lb).pairs
        sim = da @ db.T
        k = min(m.place_candidates, sim.shape[1])
        top = np.argsort(-sim, axis=1)[:, :k]
        rows = np.repeat(np.arange(len(da)), k)
        place = np.column_stack([rows, top.ravel()])
        place = place[sim[place[:, 0], place[:, 1]] >= m.place_min_similarity]
        place = place[np.argsort(-sim[place[:, 0], place[:, 1]], kind="stable")]
        allp = np.concatenate([sem.reshape(-1, 2), place]).astype(int)
        _, first = np.unique(allp, axis=0, return_index=True)
        pairs = allp[np.sort(first)][: m.max_registrations]
        pm = PairMatching(a.agent, b.agent, pairs, len(da) * len(db), int(len(sem)))
        _count_overlaps(pm, a, b, m.overlap_m)
        return pm

    # ----------------------------------------------------------------- registration
    def _register(self, agents, matchings) -> tuple[list[dict], int]:
        from mapweave.fusion.keyframe_registration import KeyframeRegistration, SubmapRefinement

        t0 = time.perf_counter()
        m = self.cfg.mission  # inter-agent acceptance (single scans overlap less than loops)
        reg = KeyframeRegistration.from_config(
            self.cfg.fusion.model_copy(
                update={"min_feature_inliers": m.min_feature_inliers, "min_fitness": m.min_fitness}
            )
        )
        refine = SubmapRefinement(reg.semantic.refiner)
        by = {a.agent: a for a in agents}
        lm_cache = {
            a.agent: keyframe_landmarks(a, self.cfg.mission.landmark_range_m) for a in agents
        }
        total = sum(len(m.pairs) for m in matchings)
        edges, done = [], 0
        for m in matchings:
            A, B = by[m.a], by[m.b]
            for i, j in m.pairs:
                i, j = int(i), int(j)
                res = reg.register(B.cloud(j)[0], A.cloud(i)[0], lm_cache[m.b][j], lm_cache[m.a][i])
                done += 1
                self._progress("register", done, total)
                if not res.accepted:
                    continue
                if self.cfg.mission.submap_neighbours > 0:
                    n = self.cfg.mission.submap_neighbours
                    res = refine.refine(B.local_cloud(j, n), A.local_cloud(i, n), res)
                edges.append(self._edge(m.a, i, m.b, j, res))
        self.mtimer["registration"] = time.perf_counter() - t0
        log.info("mission: %d of %d registrations accepted", len(edges), total)
        return edges, total

    def _edge(self, a: str, i: int, b: str, j: int, res) -> dict:
        """An accepted registration as an inter-agent edge; a submap-refined one carries the
        tighter ``refined_sigma_*`` noise, others the graph's loop-closure default."""
        refined = bool(res.info.get("refined"))
        m = self.cfg.mission
        return {
            "a": [a, i],
            "b": [b, j],
            "T_a_b": res.T_tgt_src,
            "fitness": float(res.fitness),
            "rmse": float(res.inlier_rmse),
            "method": res.method,
            "sigma_t": m.refined_sigma_m if refined else None,
            "sigma_r": m.refined_sigma_rad if refined else None,
        }

    # ----------------------------------------------------------------- pose graph
    def _odometry_noise(self, a: AgentMap) -> np.ndarray | None:
        """Per-edge odometry covariances from the session's degeneracy diagnostics
        (:mod:`mapweave.graph.odometry_noise`), or None (the graph's fixed sigmas).

        Defaults measured on the default simulated mission against ground truth: edges of
        well-registered scans are off by 1-2 mm per axis and under 0.5 mrad (sigmas 10 mm,
        1 mrad leave room for what the simulator does not model); along the weak (vertical)
        axis, 2-5 mm rms per degenerate scan's square root (5 mm). Edges out of the start-up
        scan keep the fixed ``odom_sigma_*`` (its levelling error, 6-7 mrad, is far beyond
        1 mrad)."""
        g = self.cfg.graph
        deg = a.degeneracy() if g.odom_noise == "diagnostics" else None
        if deg is None:
            return None
        from mapweave.graph.odometry_noise import odometry_covariances

        return odometry_covariances(
            a.poses,
            a.frames,
            deg[0],
            deg[1],
            sigma_t=g.odom_constrained_sigma_m,
            sigma_r=g.odom_constrained_sigma_rad,
            sigma_weak=g.odom_degenerate_sigma_m,
            startup=deg[2],
            startup_sigmas=(g.odom_sigma_m, g.odom_sigma_rad),
        )

    def _optimise(self, agents, edges, previous):
        from mapweave.graph.pose_graph import EdgeKind, MultiAgentPoseGraph, PoseEdge

        t0 = time.perf_counter()
        graph = (
            previous.graph
            if previous is not None
            else MultiAgentPoseGraph.from_config(self.cfg.graph)
        )
        for a in agents:
            if a.agent not in graph.agents:
                graph.add_agent(a.agent, a.poses, covariances=self._odometry_noise(a))
        for e in edges:
            graph.add_edge(
                PoseEdge(
                    tuple(e["a"]),
                    tuple(e["b"]),
                    e["T_a_b"],
                    EdgeKind.INTER_AGENT,
                    e.get("sigma_t"),
                    e.get("sigma_r"),
                )
            )
        sol = graph.optimize()
        self.mtimer["pose_graph"] = time.perf_counter() - t0
        if sol.unanchored:
            log.warning(
                "mission: agents %s could not be anchored to %s (not fused)",
                sol.unanchored,
                agents[0].agent,
            )
        return graph, sol

    # ----------------------------------------------------------------- maps
    def _render(self, agents, sol) -> dict:
        """Each agent's occupied submap voxels under its optimised poses, in its own origin
        frame, snapped to its lattice. Of voxels sharing a cell the most occupied one's
        occupancy stays, and their class probabilities are multiplied (each submap is its own
        observations, so keeping one submap's voxel threw the others' class evidence away and
        left every label at one submap's confidence); free voxels are not evidence-summed as
        ``SubmapCollection.merge`` would, which costs seconds per million free voxels."""
        from mapweave.fusion.em_fusion import EMVoxelFusion, VoxelMapArrays

        t0 = time.perf_counter()
        out = {}
        for a in agents:
            T_go = sol.T_global_origin[a.agent]
            poses = {k: inv(T_go) @ sol.poses[(a.agent, k)] for k in range(len(a.poses))}
            r = a.submaps().render(poses)
            snap = EMVoxelFusion(voxel=a.submaps().voxel_size)
            out[a.agent] = snap.to_lattice(
                VoxelMapArrays(r.points, r.occupancy, r.probabilities), np.eye(4), combine=True
            )
        self.mtimer["render"] = time.perf_counter() - t0
        return out

    def _exchange(self, agents, local, sol, previous):
        """Encode each anchored agent's map, pass it through the transport, fuse on arrival."""
        from mapweave.fusion.em_fusion import EMVoxelFusion
        from mapweave.fusion.global_map import GlobalMap
        from mapweave.fusion.messages import MapMessage, encode_message
        from mapweave.fusion.registration import LandmarkSet

        t0 = time.perf_counter()
        vs = agents[0].submaps().voxel_size
        gmap = (
            previous.global_map
            if previous is not None
            else GlobalMap(EMVoxelFusion.from_config(self.cfg.fusion, voxel=vs))
        )
        outbox = []
        for a in agents:
            if a.agent in sol.unanchored or a.agent in gmap.messages:
                continue
            lms = LandmarkSet.from_landmarks(a.session.landmarks())
            msg = MapMessage(
                a.agent,
                0,
                vs,
                local[a.agent],
                lms if len(lms) else None,
                np.array([lm.observations for lm in a.session.landmarks()], float)
                if len(lms)
                else None,
            )
            outbox.append((a.agent, encode_message(msg, self.cfg.fusion.top_k_classes)))
        sent: dict[str, int] = {}
        for agent, data in outbox:
            sent[agent] = sent.get(agent, 0) + len(data)
        for _, data in self.transport(outbox):
            agent = _agent_of(data)
            if agent in sol.T_global_origin:
                gmap.receive(data, sol.T_global_origin[agent])
        fused = {a: sol.T_global_origin[a] for a in gmap.order if a in sol.T_global_origin}
        gmap.replace_transforms(fused)
        self.mtimer["fusion"] = time.perf_counter() - t0
        return gmap, sent


def _agent_of(data: bytes) -> str:
    return data[8:24].rstrip(b"\0").decode("utf-8", errors="replace") if len(data) >= 24 else ""


# --------------------------------------------------------------------- descriptors
def place_descriptors(
    a: AgentMap, rings: int = 20, sectors: int = 60, max_range: float = 40.0
) -> np.ndarray:
    """(K, rings + C) unit rows: ring key of the max height per (ring, sector) cell averaged
    over sectors (yaw-invariant), then the class histogram of the keyframe's submap."""
    sc = a.submaps()
    rows = []
    for k in range(len(a.poses)):
        p = a.cloud(k)[0]
        r = np.hypot(p[:, 0], p[:, 1])
        ok = r < max_range
        ri = np.minimum((r[ok] / max_range * rings).astype(int), rings - 1)
        si = ((np.arctan2(p[ok, 1], p[ok, 0]) + np.pi) / (2 * np.pi) * sectors).astype(
            int
        ) % sectors
        h = np.full(rings * sectors, 0.0)
        np.maximum.at(h, ri * sectors + si, np.clip(p[ok, 2] + 5.0, 0, None))
        ring = h.reshape(rings, sectors).mean(axis=1)
        hist = np.zeros(sc.num_classes)
        if k in sc:
            lab = sc.submaps[k].occupied().labels
            hist = np.bincount(lab[lab >= 0], minlength=sc.num_classes)[: sc.num_classes]
        rows.append(np.concatenate([_unit(ring), _unit(hist.astype(float))]) / np.sqrt(2))
    return np.array(rows)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def keyframe_landmarks(a: AgentMap, radius: float) -> list:
    """Per keyframe, the agent's landmarks within ``radius`` of it, in the keyframe frame
    (landmarks are stored merged in the origin frame; visibility by distance is approximate)."""
    from mapweave.fusion.registration import LandmarkSet

    lms = a.session.landmarks()
    full = LandmarkSet.from_landmarks(lms)
    out = []
    for T in a.poses:
        near = (
            np.linalg.norm(full.positions - T[:3, 3], axis=1) < radius
            if len(full)
            else np.zeros(0, bool)
        )
        out.append(
            LandmarkSet(
                transform_points(inv(T), full.positions[near]),
                full.descriptors[near],
                full.classes[near],
            )
        )
    return out


_WARNED_NO_INPUT: set[Path] = set()


def world_ground_truth(a: AgentMap):
    """The simulator's ``gt_lidar.tum`` (world frame) beside the agent's bag, or None.

    When the session has ground truth (``agents/<agent>/gt.tum``) but its recorded input
    cannot be found, a warning names the path (once per session): the evaluation is skipped."""
    from mapweave.io.trajectory import read_tum

    f = a.input_path.parent / "gt_lidar.tum"
    if f.is_file():
        return read_tum(f)
    has_gt = (a.session.path / "agents" / a.agent / "gt.tum").is_file()
    if has_gt and not a.input_path.exists() and a.session.path not in _WARNED_NO_INPUT:
        _WARNED_NO_INPUT.add(a.session.path)
        log.warning(
            "%s: its input %s (manifest.json 'input') is not found, so its ground truth "
            "is not either: fusion is not evaluated against ground truth",
            a.session.path,
            a.input_path,
        )
    return None


def _count_overlaps(pm: PairMatching, a: AgentMap, b: AgentMap, radius: float) -> None:
    """True overlaps: keyframe pairs whose true positions are within ``radius`` (with GT)."""
    ga, gb = world_ground_truth(a), world_ground_truth(b)
    if ga is None or gb is None:
        return
    pa = ga.poses[np.minimum(a.frames, len(ga) - 1), :3, 3]
    pb = gb.poses[np.minimum(b.frames, len(gb) - 1), :3, 3]
    true = np.linalg.norm(pa[:, None] - pb[None], axis=2) < radius
    pm.true_overlaps = int(true.sum())
    pm.kept_overlaps = int(true[pm.pairs[:, 0], pm.pairs[:, 1]].sum()) if len(pm.pairs) else 0
