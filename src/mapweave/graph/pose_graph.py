"""Multi-agent pose graph over keyframes, optimised with gtsam.

Each agent brings keyframe poses ``T_origin_kf`` in its own odometry frame (origins unknown to
each other) and odometry edges between consecutive keyframes. Loop, inter-agent and manual
edges carry measured relative poses ``T_a_b``. The first agent added fixes the global frame
(one prior on its first keyframe). Other agents are attached through their inter-agent edges:
each edge proposes a ``T_global_origin`` and the proposal with the most agreeing edges (at least
``min_support``) initialises the agent, so one false match cannot place an agent; an edge
marked ``verified`` (it passed the mission's consistency test: a second keyframe pair agreeing
within 10 cm / 1 deg, or fitness and feature inliers above thresholds measured on real and
simulated pairs, :func:`mapweave.fusion.keyframe_registration.verify_edges`) counts as
``min_support`` edges on its own. Agents that
cannot be attached form their own components (each with its own prior) and are reported as
unanchored; edges between components are not used.

Loop and inter-agent edges get a robust kernel (Cauchy or Huber) or the whole graph is solved
with graduated non-convexity (GNC, odometry and priors marked as known inliers); after the
solve, edges whose whitened residual exceeds ``outlier_chi2`` are reported as outliers.
Manual edges are trusted (Gaussian). Odometry edges carry the fixed odometry sigmas or a
per-edge covariance (:mod:`mapweave.graph.odometry_noise`: inflated along the axis the
odometry flagged degenerate). Re-optimising after ``add_agent`` is a batch LM on the
whole graph warm-started from the previous solution (see bench/bench_fusion.py for timings).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from mapweave.errors import InputError
from mapweave.geometry import inv, pose_distance

log = logging.getLogger(__name__)


class EdgeKind(StrEnum):
    ODOMETRY = "odometry"
    LOOP = "loop"
    INTER_AGENT = "inter_agent"
    MANUAL = "manual"


NodeId = tuple[str, int]


@dataclass
class PoseEdge:
    """Relative pose measurement ``T_a_b`` (pose of node b in node a's frame).

    ``covariance``: an optional full (6, 6) covariance in gtsam's Pose3 tangent order
    (rotation, translation) in node b's frame; it replaces ``sigma_t``/``sigma_r``."""

    a: NodeId
    b: NodeId
    T_a_b: np.ndarray
    kind: EdgeKind
    sigma_t: float | None = None
    sigma_r: float | None = None
    id: int = -1
    covariance: np.ndarray | None = None
    #: passed the mission's consistency test (a second agreeing edge, or strong evidence on its
    #: own): it counts as ``min_support`` agreeing edges when an agent is attached
    verified: bool = False


@dataclass
class PoseGraphResult:
    """Optimised poses per node, per-agent ``T_global_origin`` and what was not trusted.

    Poses of agents in ``unanchored`` components are in the frame of their component's first
    agent, not in the global frame.
    """

    poses: dict[NodeId, np.ndarray]
    T_global_origin: dict[str, np.ndarray]
    components: list[list[str]]
    unanchored: list[str]
    outlier_edges: list[int] = field(default_factory=list)
    unused_edges: list[int] = field(default_factory=list)
    error: float = 0.0


class MultiAgentPoseGraph:
    """Keyframes of several agents plus edges; :meth:`optimize` solves the whole graph."""

    def __init__(
        self,
        *,
        odom_sigma_t: float = 0.05,
        odom_sigma_r: float = 0.005,
        loop_sigma_t: float = 0.1,
        loop_sigma_r: float = 0.01,
        robust: str = "cauchy",
        robust_k: float = 1.0,
        max_iterations: int = 100,
        min_support: int = 2,
        consensus_t: float = 1.0,
        consensus_r: float = np.deg2rad(3.0),
        outlier_chi2: float = 25.0,
    ) -> None:
        if robust not in ("none", "huber", "cauchy", "gnc"):
            raise InputError(
                f"unknown robust kernel {robust!r}; expected none/huber/cauchy/gnc",
                field="graph.robust",
            )
        self.odom_sigmas = (odom_sigma_t, odom_sigma_r)
        self.loop_sigmas = (loop_sigma_t, loop_sigma_r)
        self.robust, self.robust_k = robust, robust_k
        self.max_iterations = max_iterations
        self.min_support = min_support
        self.consensus = (consensus_t, consensus_r)
        self.outlier_chi2 = outlier_chi2
        self.agents: dict[str, np.ndarray] = {}
        self.edges: dict[int, PoseEdge] = {}
        self._next_id = 0
        self._estimate: dict[NodeId, np.ndarray] = {}
        self._frame_of: dict[str, str] = {}  # agent -> first agent of its component last solve
        self._agent_index: dict[str, int] = {}
        self._noise_cache: dict[tuple, object] = {}

    @classmethod
    def from_config(cls, cfg, **kwargs) -> MultiAgentPoseGraph:
        """From a :class:`mapweave.config.GraphConfig` (plus a subclass's keyword arguments,
        e.g. :class:`mapweave.graph.incremental.IncrementalPoseGraph`'s ISAM2 settings)."""
        return cls(
            odom_sigma_t=cfg.odom_sigma_m,
            odom_sigma_r=cfg.odom_sigma_rad,
            loop_sigma_t=cfg.loop_sigma_m,
            loop_sigma_r=cfg.loop_sigma_rad,
            robust=cfg.robust,
            robust_k=cfg.robust_k,
            max_iterations=cfg.max_iterations,
            **kwargs,
        )

    # -- building ---------------------------------------------------------------------------
    def add_agent(
        self,
        agent: str,
        poses: np.ndarray,
        odometry: bool = True,
        covariances: np.ndarray | None = None,
    ) -> list[int]:
        """Keyframe poses ``T_origin_kf`` (N, 4, 4) of a new agent; adds odometry edges, with
        per-edge (N-1, 6, 6) ``covariances`` (see :class:`PoseEdge`) or the default sigmas."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
            raise InputError(
                f"agent {agent!r}: poses must be (N, 4, 4), got {poses.shape}", field="poses"
            )
        if covariances is not None:
            covariances = np.asarray(covariances, dtype=np.float64)
            if covariances.shape != (len(poses) - 1, 6, 6):
                raise InputError(
                    f"agent {agent!r}: covariances must be ({len(poses) - 1}, 6, 6), "
                    f"got {covariances.shape}",
                    field="covariances",
                )
        if agent in self.agents:
            raise InputError(f"agent {agent!r} is already in the graph", field="agent")
        self.agents[agent] = poses
        self._agent_index[agent] = len(self._agent_index) + 1
        if not odometry:
            return []
        rel = inv(poses[:-1]) @ poses[1:]
        cov = [None] * len(rel) if covariances is None else list(covariances)
        return [
            self.add_edge(
                PoseEdge((agent, k), (agent, k + 1), rel[k], EdgeKind.ODOMETRY, covariance=cov[k])
            )
            for k in range(len(rel))
        ]

    def add_edge(self, edge: PoseEdge) -> int:
        """Adds an edge (its nodes must exist) and returns its id."""
        for agent, kf in (edge.a, edge.b):
            if agent not in self.agents or not 0 <= kf < len(self.agents[agent]):
                raise InputError(f"edge node ({agent!r}, {kf}) is not in the graph", field="edge")
        edge.kind = EdgeKind(edge.kind)
        edge.T_a_b = np.asarray(edge.T_a_b, dtype=np.float64).reshape(4, 4)
        edge.id = self._next_id
        self._next_id += 1
        self.edges[edge.id] = edge
        return edge.id

    def remove_edge(self, edge_id: int) -> None:
        if self.edges.pop(edge_id, None) is None:
            raise InputError(f"no edge with id {edge_id}", field="edge")

    # -- plain data (for session files and the UI; the caller writes it atomically) ----------
    FORMAT_VERSION = 1

    def to_dict(self) -> dict:
        """Agents' odometry poses and all edges as JSON-compatible data with a format version."""
        return {
            "format_version": self.FORMAT_VERSION,
            "agents": {a: p.tolist() for a, p in self.agents.items()},
            "edges": [
                {
                    "id": e.id,
                    "a": list(e.a),
                    "b": list(e.b),
                    "T_a_b": e.T_a_b.tolist(),
                    "kind": e.kind.value,
                    "sigma_t": e.sigma_t,
                    "sigma_r": e.sigma_r,
                    "covariance": None if e.covariance is None else e.covariance.tolist(),
                    "verified": e.verified,
                }
                for e in self.edges.values()
            ],
        }

    def load_dict(self, data: dict) -> None:
        """Adds the agents and edges of :meth:`to_dict` output (edge ids are kept)."""
        from mapweave.io.versions import check_format_version

        if not isinstance(data, dict):
            raise InputError("a pose graph must be a JSON object", field="format_version")
        check_format_version(
            data.get("format_version"), self.FORMAT_VERSION, path=None, what="pose graph"
        )
        try:
            for agent, poses in data["agents"].items():
                self.add_agent(agent, np.asarray(poses, dtype=np.float64), odometry=False)
            for e in data["edges"]:
                edge = PoseEdge(
                    (e["a"][0], int(e["a"][1])),
                    (e["b"][0], int(e["b"][1])),
                    np.asarray(e["T_a_b"]),
                    EdgeKind(e["kind"]),
                    e.get("sigma_t"),
                    e.get("sigma_r"),
                    covariance=_covariance(e.get("covariance")),
                    verified=bool(e.get("verified", False)),
                )
                self.add_edge(edge)
                del self.edges[edge.id]
                edge.id = int(e["id"])
                self.edges[edge.id] = edge
                self._next_id = max(self._next_id, edge.id + 1)
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(f"malformed pose graph data ({err})", field="edges") from None

    # -- solving ----------------------------------------------------------------------------
    def optimize(self) -> PoseGraphResult:
        """Attach agents, build the gtsam graph and solve it; warm-starts from the last solve."""
        components, T_init = self._attach_agents()
        comp_of = {a: c for c, members in enumerate(components) for a in members}
        used = [e for e in self.edges.values() if comp_of[e.a[0]] == comp_of[e.b[0]]]
        unused = [e.id for e in self.edges.values() if comp_of[e.a[0]] != comp_of[e.b[0]]]
        frame_of = {a: c[0] for c in components for a in c}
        values = self._initial_values(T_init, frame_of)
        graph, robust_ids, known_inliers = self._build_graph(components, used)
        result_values = self._solve(graph, values, known_inliers)
        res = self._result(graph, result_values, components, frame_of, used, unused, robust_ids)
        self._solved(graph, result_values, components, frame_of, used)
        return res

    def _result(self, graph, values, components, frame_of, used, unused, robust_ids):
        """The :class:`PoseGraphResult` of solved ``values``; keeps them as the warm start."""
        poses = self._poses(values)
        self._estimate, self._frame_of = poses, frame_of
        T_go = {a: poses[(a, 0)] @ inv(p[0]) for a, p in self.agents.items()}
        return PoseGraphResult(
            poses=poses,
            T_global_origin=T_go,
            components=components,
            unanchored=[a for c in components[1:] for a in c],
            outlier_edges=self._outliers([e for e in used if e.id in robust_ids], poses),
            unused_edges=unused,
            error=float(graph.error(values)),
        )

    def _solved(self, graph, values, components, frame_of, used) -> None:
        """Called after each batch solve (the incremental solver starts from it)."""

    def _poses(self, values) -> dict[NodeId, np.ndarray]:
        """Every node's pose (4, 4) from gtsam ``values`` holding exactly the graph's nodes
        (their keys sort as :meth:`_nodes` lists them: agent index, then keyframe)."""
        import gtsam

        flat = gtsam.utilities.extractPose3(values)  # rows: R row-major (9), t (3)
        T = np.zeros((len(flat), 4, 4))
        T[:, :3, :3] = flat[:, :9].reshape(-1, 3, 3)
        T[:, :3, 3] = flat[:, 9:]
        T[:, 3, 3] = 1.0
        return dict(zip(self._nodes(), T, strict=True))

    def _nodes(self):
        return [(a, k) for a, p in self.agents.items() for k in range(len(p))]

    def _key(self, node: NodeId) -> int:
        return self._agent_index[node[0]] << 32 | node[1]

    def _attach_agents(self) -> tuple[list[list[str]], dict[str, np.ndarray]]:
        """Components of agents and an initial ``T_global_origin`` for each (see module doc)."""
        pending = list(self.agents)
        components: list[list[str]] = []
        T_init: dict[str, np.ndarray] = {}
        while pending:
            first = pending.pop(0)
            comp, T_init[first] = [first], np.eye(4)
            grown = True
            while grown and pending:
                grown = False
                for agent in list(pending):
                    T, support = self._consensus(agent, comp, T_init)
                    if support >= self.min_support:
                        comp.append(agent)
                        pending.remove(agent)
                        T_init[agent] = T
                        grown = True
            components.append(comp)
        return components, T_init

    def _consensus(self, agent: str, comp: list[str], T_init: dict) -> tuple[np.ndarray, int]:
        """Most-supported ``T_global_origin`` of ``agent`` proposed by edges into ``comp``."""
        props, verified = [], []
        for e in self.edges.values():
            if e.a[0] == agent and e.b[0] in comp:
                (_, ka), (b, kb), T_ab = e.a, e.b, inv(e.T_a_b)
            elif e.b[0] == agent and e.a[0] in comp:
                (_, ka), (b, kb), T_ab = e.b, e.a, e.T_a_b
            else:
                continue
            # T_g_origin = T_g_b @ T_b_agentkf @ inv(T_origin_agentkf)
            props.append(T_init[b] @ self.agents[b][kb] @ T_ab @ inv(self.agents[agent][ka]))
            verified.append(e.verified)
        if not props:
            return np.eye(4), 0
        bonus = max(self.min_support - 1, 0)
        support = [
            sum(self._agree(P, Q) * (1 + bonus * v) for Q, v in zip(props, verified, strict=True))
            for P in props
        ]
        best = int(np.argmax(support))
        return props[best], support[best]

    def _agree(self, P: np.ndarray, Q: np.ndarray) -> bool:
        dt, dr = pose_distance(P, Q)
        return dt < self.consensus[0] and dr < self.consensus[1]

    def _initial_values(self, T_init: dict, frame_of: dict):
        """Last solution where the agent stays in the same frame, else ``T_init`` @ odometry."""
        import gtsam

        values = gtsam.Values()
        for agent, poses in self.agents.items():
            warm = self._frame_of.get(agent) == frame_of[agent]
            for k, T in enumerate(poses):
                guess = self._estimate.get((agent, k)) if warm else None
                if guess is None:
                    guess = T_init[agent] @ T
                values.insert(self._key((agent, k)), gtsam.Pose3(guess))
        return values

    def _noise(self, edge: PoseEdge):
        import gtsam

        default = self.odom_sigmas if edge.kind == EdgeKind.ODOMETRY else self.loop_sigmas
        st = edge.sigma_t if edge.sigma_t is not None else default[0]
        sr = edge.sigma_r if edge.sigma_r is not None else default[1]
        robust = edge.kind in (EdgeKind.LOOP, EdgeKind.INTER_AGENT)
        cov = edge.covariance
        key = (st, sr, robust) if cov is None else (cov.tobytes(), robust)
        if key not in self._noise_cache:
            if cov is None:
                model = gtsam.noiseModel.Diagonal.Sigmas(np.array([sr, sr, sr, st, st, st]))
            else:
                model = gtsam.noiseModel.Gaussian.Covariance(cov)
            if robust and self.robust not in ("none", "gnc"):
                est = gtsam.noiseModel.mEstimator
                kernel = (est.Cauchy if self.robust == "cauchy" else est.Huber).Create(
                    self.robust_k
                )
                model = gtsam.noiseModel.Robust.Create(kernel, model)
            self._noise_cache[key] = model
        return self._noise_cache[key], robust

    def _build_graph(self, components, edges):
        import gtsam

        graph = gtsam.NonlinearFactorGraph()
        prior = gtsam.noiseModel.Diagonal.Sigmas(np.full(6, 1e-6))
        known_inliers = []
        for comp in components:
            known_inliers.append(graph.size())
            first = comp[0]
            anchor = self.agents[first][0]
            if self._frame_of.get(first) == first:
                anchor = self._estimate.get((first, 0), anchor)
            graph.add(gtsam.PriorFactorPose3(self._key((first, 0)), gtsam.Pose3(anchor), prior))
        robust_ids = set()
        for e in edges:
            noise, robust = self._noise(e)
            if robust:
                robust_ids.add(e.id)
            else:
                known_inliers.append(graph.size())
            graph.add(
                gtsam.BetweenFactorPose3(
                    self._key(e.a), self._key(e.b), gtsam.Pose3(e.T_a_b), noise
                )
            )
        return graph, robust_ids, known_inliers

    def _solve(self, graph, values, known_inliers):
        import gtsam

        lm = gtsam.LevenbergMarquardtParams()
        lm.setMaxIterations(self.max_iterations)
        if self.robust != "gnc":
            return gtsam.LevenbergMarquardtOptimizer(graph, values, lm).optimize()
        params = gtsam.GncLMParams(lm)
        params.setKnownInliers(known_inliers)
        return gtsam.GncLMOptimizer(graph, values, params).optimize()

    def _outliers(self, edges: list[PoseEdge], poses: dict) -> list[int]:
        """Ids of robust edges whose whitened squared residual exceeds ``outlier_chi2``."""
        from mapweave.geometry import se3_log

        out = []
        for e in edges:
            D = inv(e.T_a_b) @ inv(poses[e.a]) @ poses[e.b]
            xi = se3_log(D)
            st = e.sigma_t if e.sigma_t is not None else self.loop_sigmas[0]
            sr = e.sigma_r if e.sigma_r is not None else self.loop_sigmas[1]
            chi2 = float(np.sum((xi[:3] / st) ** 2) + np.sum((xi[3:] / sr) ** 2))
            if chi2 > self.outlier_chi2:
                out.append(e.id)
        return out


def _covariance(data) -> np.ndarray | None:
    """A stored edge covariance as a symmetric positive-definite (6, 6) array (or None)."""
    if data is None:
        return None
    C = np.asarray(data, dtype=np.float64)
    if C.shape != (6, 6) or not np.allclose(C, C.T) or np.linalg.eigvalsh(C)[0] <= 0:
        raise ValueError(f"edge covariance must be symmetric positive-definite 6x6, got {C}")
    return C
