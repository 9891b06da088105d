"""Several agents end to end: an :class:`AgentPipeline` maps each agent, then collaborative fusion.

:meth:`MissionPipeline.run_mission` reads as its steps: map (or load) every agent's session,
pick the keyframe pairs worth registering across agents, register them (landmarks first,
geometry as the fallback), solve the multi-agent pose graph, re-render each agent's submaps
under its optimised keyframe poses (no scan is re-integrated), send each local map as a compact
message and fuse the messages into the :class:`GlobalMap` in arrival order (paper 004 eq. 10).

Every agent's map is a :class:`~mapweave.pipeline.local_map.LocalMap` loaded from its session
(a sensor input is mapped into ``sessions_dir`` first).

Candidate pairs (paper 000 §3.4, :func:`mapweave.fusion.places.ranked_candidates`, docs/fusion.md
"Candidate pairs"): the semantic keyframe matcher pairs keyframes sharing landmarks
(``landmarks``); a place descriptor of each keyframe's local submap cloud
(:func:`mapweave.fusion.places.place_descriptors`: ring keys and a Scan Context matrix of heights
above the local ground, each part normalised on its own, plus the submap's class histogram when
there are classes) adds each keyframe's ``place_candidates`` most similar partners by
``semantics`` (geometry and classes) and by ``geometry`` alone, as ``mission.place_gate`` lets
them: ``"all"`` (default) for every keyframe, ``"without_landmarks"`` only pairs in which a
keyframe holds no landmark, ``"none"`` no place pairs (the paper: only semantically matching
keyframes are registered). Landmark pairs come first, then the place pairs by rank; at most
``max_registrations`` pairs per agent pair go on to registration. ``PairMatching`` keeps the
count per source, how many were registered, accepted and verified, and, with ground truth, the
true overlaps kept.
Every accepted pair is refined on the local submaps around its two keyframes
(:class:`mapweave.fusion.keyframe_registration.SubmapRefinement`, ``submap_neighbours``
keyframes each side) and then enters the graph with the tighter ``refined_sigma_*`` noise; a
pair rejected only for its single scans' fitness but with the feature consensus
(``min_feature_inliers``) is judged on those submaps instead (two sensors' single scans overlap
little).

An accepted edge is *verified* (:func:`mapweave.fusion.keyframe_registration.verify_edges`,
docs/fusion.md "Verified edges") when a second edge of the same agent pair agrees with it within
``verify_agree_m`` / ``verify_agree_deg``, or its own fitness and feature inliers reach
``verify_min_fitness`` / ``verify_min_inliers``; in the pose graph a verified edge counts as
``min_support`` agreeing edges, so one verified edge can place an agent and one unverified edge
cannot. An agent whose map cannot be anchored to the first agent is reported in
``MissionResult.unanchored`` with the reason (``unanchored_why``) and not fused. Evaluation
against simulator ground truth is :mod:`mapweave.eval.mission` (it reads files; this module
does not).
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
from mapweave.fusion.keyframe_registration import feature_inliers, verify_edges
from mapweave.fusion.places import SOURCES, PlaceDescriptors, place_descriptors, ranked_candidates
from mapweave.geometry import inv, transform_points
from mapweave.pipeline.agent import AgentPipeline, Evaluate, agent_name, pipeline_options
from mapweave.pipeline.local_map import LocalMap
from mapweave.pipeline.session import is_session, load_local_map

log = logging.getLogger(__name__)

Transport = Callable[[list[tuple[str, bytes]]], list[tuple[str, bytes]]]
Progress = Callable[[str, int, int | None], None]  # (step, done, total)


@dataclass
class PairMatching:
    """Candidate keyframe pairs of two agents, where they came from, what became of them."""

    a: str
    b: str
    pairs: np.ndarray  # (M, 2) keyframe ids (a, b)
    exhaustive: int
    semantic: int  # of the pairs, those the landmark matcher proposed
    sources: np.ndarray | None = None  # (M,) which source proposed each pair (places.SOURCES)
    registered: int = 0
    accepted: int = 0
    verified: int = 0
    true_overlaps: int | None = None
    kept_overlaps: int | None = None
    true_by: dict | None = None  # per source, the candidates that are true overlaps (with GT)
    #: the accepted edges' keyframes and evidence: i, j, fitness, inliers, method, verified
    edges: list[dict] = field(default_factory=list)
    #: the rest of the ranking (and its sources): registered in turn only while the pair has
    #: no verified edge, within ``max_registrations``; those registered join ``pairs``
    reserve: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))
    reserve_sources: np.ndarray = field(default_factory=lambda: np.zeros(0, object))
    _true: np.ndarray | None = None  # (Ka, Kb) true overlaps (with ground truth)

    def candidates_by(self) -> dict[str, int]:
        """``{"landmarks": n, "semantics": n, "geometry": n}``: the candidates per source."""
        src = np.asarray(self.sources if self.sources is not None else [], dtype=object)
        return {s: int(np.sum(src == s)) for s in SOURCES}

    def as_dict(self) -> dict:
        return {
            "a": self.a,
            "b": self.b,
            "candidates": int(len(self.pairs)),
            "candidates_by": self.candidates_by(),
            "registered": self.registered,
            "accepted": self.accepted,
            "verified": self.verified,
            "exhaustive": self.exhaustive,
            "semantic": self.semantic,
            "saved_fraction": 1 - len(self.pairs) / self.exhaustive if self.exhaustive else 0,
            "true_overlaps": self.true_overlaps,
            "kept_overlaps": self.kept_overlaps,
            "true_by": self.true_by,
            "edges": self.edges,
        }


@dataclass
class MissionResult:
    """What fusion produced; poses are in the global frame (the first agent's origin)."""

    agents: list[LocalMap]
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
    #: per unanchored agent, why it could not be placed (:func:`unanchored_reasons`)
    unanchored_why: dict[str, str] = field(default_factory=dict)

    def keyframe_poses(self, agent: str) -> dict[int, np.ndarray]:
        return {k: T for (a, k), T in self.solution.poses.items() if a == agent}

    def trajectory(self, agent: LocalMap):
        """Every scan pose in the global frame: odometry corrected by its keyframe's shift."""
        from mapweave.types import Trajectory

        traj = agent.trajectory
        kf_poses = self.keyframe_poses(agent.agent)
        poses, frames = agent.poses, np.asarray(agent.keyframe_frames)
        corr = np.array([kf_poses[k] @ inv(poses[k]) for k in range(len(poses))])
        idx = np.clip(
            np.searchsorted(frames, np.arange(len(traj)), side="right") - 1, 0, len(corr) - 1
        )
        return Trajectory(traj.stamps, corr[idx] @ traj.poses)


class MissionPipeline:
    """Maps every agent (its :attr:`agent_pipeline` run per sensor input, or an existing
    session) and fuses them.

    The agent pipeline's options (``perception``, ``every_frame``, ``label_every``,
    ``max_frames``, ...) are the keyword arguments, completed from ``cfg.pipeline`` as for
    :meth:`AgentPipeline.from_config`; ``evaluate`` is its evaluation step (figures against the
    input's ground truth in each session written). ``transport`` carries the map messages
    (default: delivered as sent)."""

    def __init__(
        self,
        cfg: MapweaveConfig | None = None,
        *,
        transport: Transport | None = None,
        evaluate: Evaluate | None = None,
        registrations: dict | None = None,
        fusion_wrapper: Callable | None = None,
        run_each: Callable | None = None,
        **kwargs,
    ) -> None:
        self.cfg = cfg or MapweaveConfig()
        #: ``fusion -> fusion``: where the global map's EM fusion runs (identity: here; e.g.
        #: :func:`mapweave.pipeline.dask_fusion.wrapper`: tile by tile on a dask cluster)
        self.fusion_wrapper = fusion_wrapper or (lambda fusion: fusion)
        #: ``run_each(fn, jobs) -> [fn(*job) for job in jobs]``: how per-agent work (the
        #: re-rendering of each agent's map) runs; e.g. on a dask cluster, one task per agent
        self.run_each = run_each or (lambda fn, jobs: [fn(*job) for job in jobs])
        #: keyframe registrations kept across runs (the live server's: a pair whose clouds,
        #: local clouds and landmarks are unchanged is not registered again), or None
        self.registrations = registrations
        #: The one agent pipeline that maps each sensor input in turn (named per agent).
        self.agent_pipeline = AgentPipeline(
            self.cfg, evaluate=evaluate, **pipeline_options(self.cfg, kwargs)
        )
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
            unanchored_reasons(sol.unanchored, matchings, edges, getattr(self, "_best", {})),
        )

    def fuse_placed(self, agents: list[LocalMap], sol) -> tuple[dict, object, dict]:
        """The last two steps of :meth:`run_mission` alone: render and fuse ``agents`` under an
        existing pose solution ``sol`` (a ``PoseGraphResult`` holding every keyframe), with no
        matching, registration or optimisation (the live server's fast path). Returns
        (local maps, global map, bytes sent)."""
        self.mtimer = {}
        local = self._render(agents, sol)
        gmap, sent = self._exchange(agents, local, sol, None)
        return local, gmap, sent

    # ----------------------------------------------------------------- agents
    def _sessions(self, inputs, sessions_dir) -> list[LocalMap]:
        """Each input's local map as its session stores it (a sensor input is mapped into
        ``sessions_dir`` first; its submaps, just written, are not read back)."""
        out = []
        for i, path in enumerate(inputs):
            path, submaps = Path(path), None
            if not is_session(path):
                path, mapped = self._map_agent(path, sessions_dir)
                submaps = mapped.submaps
            out.append(load_local_map(path, submaps=submaps))
            self._progress("agents", i + 1, len(inputs))
        return out

    def _map_agent(self, path: Path, sessions_dir) -> tuple[Path, LocalMap]:
        """Map a sensor input with the agent pipeline: (its session folder, the local map)."""
        if sessions_dir is None:
            raise InputError(
                "not a session folder (and no folder to map sensor input into)", path=path
            )
        name = agent_name(path)
        out = Path(sessions_dir) / name
        t0 = time.perf_counter()
        self.agent_pipeline.agent = name

        def prog(done, total):
            self._progress(f"map {name}", done, total)

        result = self.agent_pipeline.run(path, out, progress=prog)
        self.mtimer[f"map:{name}"] = time.perf_counter() - t0
        return out, result

    def _check_agents(self, agents: list[LocalMap]) -> None:
        names = [a.agent for a in agents]
        if len(set(names)) != len(names):
            raise InputError(f"agent names must be unique, got {names}", field="agent")
        # a session without classes (no label set: LiDAR-only, no model fitted its scanner)
        # adds occupancy only, so it fuses with labelled ones
        sets = {a.labelset for a in agents} - {None}
        if len(sets) > 1:
            detail = ", ".join(f"{a.agent}: {a.labelset}" for a in agents)
            raise InputError(
                f"sessions use different label sets ({detail}); fuse maps of one label set",
                path=agents[-1].session.path,
                field="labelset",
            )
        ncls = {a.submaps.num_classes for a in agents}
        if len(ncls) > 1:
            raise InputError(
                f"sessions' maps have different class counts {sorted(ncls)}",
                path=agents[-1].session.path,
                field="submaps",
            )

    # ----------------------------------------------------------------- matching
    def _match(self, agents: list[LocalMap], n_old: int) -> list[PairMatching]:
        t0 = time.perf_counter()
        desc = [_place_descriptors(a, self.cfg.mission.submap_neighbours) for a in agents]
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
        lm = KeyframeMatcher.from_config(self.cfg.fusion).match(la, lb).pairs
        sims = da.similarity(db)
        has = (np.array([len(x) > 0 for x in la], bool), np.array([len(x) > 0 for x in lb], bool))
        opts = dict(gate=m.place_gate, min_similarity=m.place_min_similarity)
        cand = ranked_candidates(
            lm, sims, *has, per_keyframe=m.place_candidates, limit=m.max_registrations, **opts
        )
        # the rest of the ranking, registered only while the pair has no verified edge
        rest = ranked_candidates(lm, sims, *has, per_keyframe=max(len(da), len(db)), **opts)
        first = {tuple(p) for p in cand.pairs.tolist()}
        keep = [k for k, p in enumerate(rest.pairs.tolist()) if tuple(p) not in first]
        keep = keep[: max(m.max_registrations - len(cand.pairs), 0)]
        pm = PairMatching(
            a.agent, b.agent, cand.pairs, len(da) * len(db), int(len(lm)), cand.sources
        )
        pm.reserve, pm.reserve_sources = rest.pairs[keep], rest.sources[keep]
        _count_overlaps(pm, a, b, m.overlap_m)
        return pm

    # ----------------------------------------------------------------- registration
    def _register(self, agents, matchings) -> tuple[list[dict], int]:
        from mapweave.fusion.keyframe_registration import KeyframeRegistration, SubmapRefinement

        t0 = time.perf_counter()
        # the fusion section's registration, accepted by the mission's inter-agent thresholds
        reg = KeyframeRegistration.from_config(self.cfg.fusion, accept=self.cfg.mission)
        refine = SubmapRefinement(reg.semantic.refiner)
        by = {a.agent: a for a in agents}
        lm_cache = {
            a.agent: keyframe_landmarks(a, self.cfg.mission.landmark_range_m) for a in agents
        }
        total = sum(len(m.pairs) for m in matchings)
        edges = []
        self._done, self._total, self._best = 0, total, {}
        for m in matchings:
            A, B = by[m.a], by[m.b]
            found = [self._register_pair(reg, refine, m, A, B, i, j, lm_cache) for i, j in m.pairs]
            found = [e for e in found if e is not None]
            self._verify(m, found, A, B)
            extra = []  # no verified edge yet: go on down the ranking, one pair at a time
            for k, (i, j) in enumerate(m.reserve):
                if m.verified:
                    break
                extra.append(k)
                e = self._register_pair(reg, refine, m, A, B, i, j, lm_cache)
                if e is not None:
                    found.append(e)
                    self._verify(m, found, A, B)
            if extra:
                m.pairs = np.concatenate([m.pairs, m.reserve[extra]])
                m.sources = np.concatenate([m.sources, m.reserve_sources[extra]])
                _recount_overlaps(m)
            m.edges = [
                {"i": e["a"][1], "j": e["b"][1], "verified": e["verified"]}
                | {k: e[k] for k in ("fitness", "rmse", "inliers", "method")}
                for e in found
            ]
            edges += [e for e in found if e["verified"] != "conflict"]
        n_reg = sum(m.registered for m in matchings)
        self.mtimer["registration"] = time.perf_counter() - t0
        log.info("mission: %d of %d registrations accepted", len(edges), n_reg)
        return edges, n_reg

    def _register_pair(self, reg, refine, m: PairMatching, A, B, i, j, lm_cache) -> dict | None:
        """Register keyframe j of B into keyframe i of A; the edge if accepted (refined on the
        local submaps), else None."""
        i, j = int(i), int(j)
        n = self.cfg.mission.submap_neighbours
        key = None if self.registrations is None else _pair_key(m, A, B, i, j, n, lm_cache)
        if key is not None and key in self.registrations:
            first, res = self.registrations[key]
        else:
            first = reg.register(B.cloud(j)[0], A.cloud(i)[0], lm_cache[m.b][j], lm_cache[m.a][i])
            res = first
            if n > 0 and (
                res.accepted or feature_inliers(res) >= self.cfg.mission.min_feature_inliers
            ):
                # a pose with the feature consensus whose single scans overlap too little for
                # the fitness test (two sensors of different patterns) is judged on the local
                # submaps
                res = refine.refine(B.local_cloud(j, n), A.local_cloud(i, n), res)
            if key is not None:
                self.registrations[key] = (first, res)
        self._done += 1
        m.registered += 1
        self._progress("register", self._done, max(self._total, self._done))
        self._keep_best(m, first)
        if not res.accepted:
            return None
        return self._edge(m.a, i, m.b, j, res)

    def _verify(self, m: PairMatching, found: list[dict], A, B) -> None:
        """Mark ``found`` verified or not (:func:`verify_edges`); counts into ``m``."""
        mc = self.cfg.mission
        m.accepted = len(found)
        m.verified = verify_edges(
            found,
            A.poses,
            B.poses,
            agree_m=mc.verify_agree_m,
            agree_rad=np.deg2rad(mc.verify_agree_deg),
            min_fitness=mc.verify_min_fitness,
            min_inliers=mc.verify_min_inliers,
        )

    def _keep_best(self, m: PairMatching, res) -> None:
        """The best rejected-or-accepted evidence of an agent pair (for the unanchored reason)."""
        key = (m.a, m.b)
        ev = {"fitness": float(res.fitness), "inliers": feature_inliers(res)}
        old = self._best.get(key)
        if old is None or (ev["fitness"], ev["inliers"]) > (old["fitness"], old["inliers"]):
            self._best[key] = ev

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
            "inliers": feature_inliers(res),
            "method": res.method,
            "sigma_t": m.refined_sigma_m if refined else None,
            "sigma_r": m.refined_sigma_rad if refined else None,
            "verified": None,
        }

    # ----------------------------------------------------------------- pose graph
    def _odometry_noise(self, a: LocalMap) -> np.ndarray | None:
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
            np.asarray(a.keyframe_frames),
            deg[0],
            deg[1],
            sigma_t=g.odom_constrained_sigma_m,
            sigma_r=g.odom_constrained_sigma_rad,
            sigma_weak=g.odom_degenerate_sigma_m,
            startup=deg[2],
            startup_sigmas=(g.odom_sigma_m, g.odom_sigma_rad),
        )

    def _optimise(self, agents, edges, previous):
        from mapweave.graph.incremental import IncrementalPoseGraph
        from mapweave.graph.pose_graph import EdgeKind, PoseEdge

        t0 = time.perf_counter()
        graph = (
            previous.graph
            if previous is not None
            else IncrementalPoseGraph.from_config(self.cfg.graph)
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
                    verified=e.get("verified") in ("agreement", "evidence"),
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
        t0 = time.perf_counter()
        jobs = []
        for a in agents:
            T_go = sol.T_global_origin[a.agent]
            poses = {k: inv(T_go) @ sol.poses[(a.agent, k)] for k in range(len(a.poses))}
            jobs.append((a.submaps, poses))
        maps = self.run_each(render_agent, jobs)
        self.mtimer["render"] = time.perf_counter() - t0
        return {a.agent: m for a, m in zip(agents, maps, strict=True)}

    def _exchange(self, agents, local, sol, previous):
        """Encode each anchored agent's map, pass it through the transport, fuse on arrival."""
        from mapweave.fusion.em_fusion import EMVoxelFusion
        from mapweave.fusion.global_map import GlobalMap, message_agent
        from mapweave.fusion.messages import MapMessage, encode_message
        from mapweave.fusion.registration import LandmarkSet

        t0 = time.perf_counter()
        vs = agents[0].submaps.voxel_size
        gmap = (
            previous.global_map
            if previous is not None
            else GlobalMap(
                EMVoxelFusion.from_config(
                    self.cfg.fusion, voxel=vs, semantic_model=agents[0].submaps.semantic_model
                )
            )
        )
        gmap.fusion = self.fusion_wrapper(gmap.fusion)
        outbox = []
        for a in agents:
            if a.agent in sol.unanchored or a.agent in gmap.messages:
                continue
            lms = LandmarkSet.from_landmarks(a.landmarks)
            msg = MapMessage(
                a.agent,
                0,
                vs,
                local[a.agent],
                lms if len(lms) else None,
                np.array([lm.observations for lm in a.landmarks], float) if len(lms) else None,
            )
            outbox.append((a.agent, encode_message(msg, self.cfg.fusion.top_k_classes)))
        sent: dict[str, int] = {}
        for agent, data in outbox:
            sent[agent] = sent.get(agent, 0) + len(data)
        for _, data in self.transport(outbox):
            agent = message_agent(data)
            if agent in sol.T_global_origin:
                gmap.receive(data, sol.T_global_origin[agent])
        fused = {a: sol.T_global_origin[a] for a in gmap.order if a in sol.T_global_origin}
        gmap.replace_transforms(fused)
        self.mtimer["fusion"] = time.perf_counter() - t0
        return gmap, sent


def _pair_key(m: PairMatching, A, B, i: int, j: int, n: int, lm_cache) -> tuple:
    """What a keyframe pair's registration depends on: the agents, keyframes and a digest of
    both clouds, both local clouds (``n`` neighbours) and both landmark sets."""
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    arrays = [B.cloud(j)[0], A.cloud(i)[0]]
    if n > 0:
        arrays += [B.local_cloud(j, n), A.local_cloud(i, n)]
    for lm in (lm_cache[m.b][j], lm_cache[m.a][i]):
        arrays += [lm.positions, lm.descriptors]
    for x in arrays:
        h.update(np.ascontiguousarray(x).tobytes())
    for lm in (lm_cache[m.b][j], lm_cache[m.a][i]):
        h.update("\n".join(map(str, lm.classes)).encode())
    return (m.a, i, m.b, j, h.hexdigest())


def render_agent(submaps, poses: dict[int, np.ndarray]):
    """One agent's map for :meth:`MissionPipeline._render`: its submaps rendered under
    ``poses`` (keyframe -> pose in its origin frame), snapped to its lattice with the class
    evidence of voxels sharing a cell combined (a ``VoxelMapArrays``)."""
    from mapweave.fusion.em_fusion import EMVoxelFusion, VoxelMapArrays

    r = submaps.render(poses)
    snap = EMVoxelFusion(voxel=submaps.voxel_size, class_model=submaps.semantic_model)
    return snap.to_lattice(
        VoxelMapArrays(r.points, r.occupancy, r.probabilities), np.eye(4), combine=True
    )


def _place_descriptors(a: LocalMap, neighbours: int) -> PlaceDescriptors:
    """The place descriptor of each of ``a``'s keyframes (:mod:`mapweave.fusion.places`) on
    its local submap cloud (``neighbours`` keyframes each side merged)."""
    sc, n = a.submaps, len(a.poses)
    clouds = (a.local_cloud(k, neighbours, cache=False) for k in range(n))
    labels = (sc.submaps[k].occupied().labels if k in sc else None for k in range(n))
    return place_descriptors(clouds, labels, sc.num_classes)


def keyframe_landmarks(a: LocalMap, radius: float) -> list:
    """Per keyframe, the agent's landmarks within ``radius`` of it, in the keyframe frame
    (landmarks are stored merged in the origin frame; visibility by distance is approximate)."""
    from mapweave.fusion.registration import LandmarkSet

    full = LandmarkSet.from_landmarks(a.landmarks)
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


def world_ground_truth(a: LocalMap):
    """The simulator's ``gt_lidar.tum`` (world frame) beside the agent's bag, or None.

    When the session has ground truth (``agents/<agent>/gt.tum``) but its recorded input
    cannot be found, a warning names the path (once per session): the evaluation is skipped."""
    from mapweave.io.trajectory import read_tum

    f = a.input_path.parent / "gt_lidar.tum"
    if f.is_file():
        return read_tum(f)
    if a.session is None:  # a map just built: no session to look beside
        return None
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


def _count_overlaps(pm: PairMatching, a: LocalMap, b: LocalMap, radius: float) -> None:
    """True overlaps: keyframe pairs whose true positions are within ``radius`` (with GT)."""
    ga, gb = world_ground_truth(a), world_ground_truth(b)
    if ga is None or gb is None:
        return
    pa = ga.poses[np.minimum(np.asarray(a.keyframe_frames), len(ga) - 1), :3, 3]
    pb = gb.poses[np.minimum(np.asarray(b.keyframe_frames), len(gb) - 1), :3, 3]
    true = np.linalg.norm(pa[:, None] - pb[None], axis=2) < radius
    pm.true_overlaps = int(true.sum())
    pm._true = true
    _recount_overlaps(pm)


def _recount_overlaps(pm: PairMatching) -> None:
    """``kept_overlaps`` and ``true_by`` of ``pm``'s pairs (with ground truth only)."""
    if pm._true is None:
        return
    hit = pm._true[pm.pairs[:, 0], pm.pairs[:, 1]] if len(pm.pairs) else np.zeros(0, bool)
    pm.kept_overlaps = int(hit.sum())
    src = np.asarray(pm.sources if pm.sources is not None else [], dtype=object)
    pm.true_by = {s: int(np.sum(hit[src == s])) for s in SOURCES} if len(src) == len(hit) else None


def unanchored_reasons(
    unanchored, matchings: list[PairMatching], edges: list[dict], best: dict
) -> dict[str, str]:
    """Why each unanchored agent stayed so, from what became of its agent pairs: no candidate
    pairs, none accepted (the best evidence seen), or accepted edges none of which is verified
    (docs/fusion.md "Verified edges"), or only edges to agents that are unanchored too."""
    out = {}
    for agent in unanchored:
        ms = [m for m in matchings if agent in (m.a, m.b)]
        mine = [e for e in edges if agent in (e["a"][0], e["b"][0])]
        if not ms or not any(len(m.pairs) for m in ms):
            out[agent] = "no candidate keyframe pairs"
        elif not mine:
            ev = [best[(m.a, m.b)] for m in ms if (m.a, m.b) in best]
            top = max(ev, key=lambda e: (e["fitness"], e["inliers"])) if ev else None
            out[agent] = f"{sum(m.registered for m in ms)} registered, none accepted" + (
                f" (best fitness {top['fitness']:.2f}, {top['inliers']} feature inliers)"
                if top
                else ""
            )
        elif not any(e.get("verified") not in (None, "conflict") for e in mine):
            out[agent] = (
                f"{len(mine)} accepted edges, none verified (no second edge agreeing, "
                "evidence below the single-edge thresholds)"
            )
        else:
            out[agent] = "its verified edges disagree or lead only to unanchored agents"
    return out
