"""The edit model behind the app: pose-graph corrections and labels with one undo/redo history.

Every user action is a :class:`Edit` (add/remove edge, set labels) applied through
:meth:`EditModel.apply`; :meth:`undo`/:meth:`redo` walk the history. Pose edits re-optimise the
graph (gtsam; :class:`mapweave.graph.incremental.IncrementalPoseGraph`: an ISAM2 update with
the one edge added or removed, not a batch solve) and update
:attr:`EditModel.poses`; labels are stored per frame point (:mod:`.labels_store`), so they
follow the poses. A loop closure is proposed by refining the current relative pose of two
frames with small_gicp on their clouds (:meth:`propose_loop`) and becomes a ``manual`` edge
when accepted.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from mapweave.errors import InputError
from mapweave.geometry import inv, pose_distance
from mapweave.graph.incremental import IncrementalPoseGraph
from mapweave.graph.pose_graph import EdgeKind, MultiAgentPoseGraph, PoseEdge
from mapweave.ui.frames import FrameSet
from mapweave.ui.labels_store import LabelChange, LabelStore

log = logging.getLogger(__name__)


@dataclass
class LoopProposal:
    """A proposed edge ``T_a_b`` between frames a and b, with its registration quality."""

    a: int
    b: int
    T_a_b: np.ndarray
    T_init: np.ndarray
    fitness: float
    inlier_rmse: float
    converged: bool
    correction_m: float
    correction_rad: float


@dataclass
class Edit:
    """One undoable action: ``kind`` in {add_edge, remove_edge, label}."""

    kind: str
    edge: PoseEdge | None = None
    change: LabelChange | None = None
    edge_id: int | None = None
    description: str = ""


@dataclass
class RegistrationParams:
    """small_gicp settings for loop proposals (metres)."""

    downsample: float = 0.25
    max_correspondence: float = 2.0
    max_iterations: int = 50
    fitness_threshold: float = 0.3


class EditModel:
    """Frames + pose graph + labels, with undo/redo."""

    def __init__(
        self,
        frames: FrameSet,
        *,
        graph: MultiAgentPoseGraph | None = None,
        registration: RegistrationParams | None = None,
    ) -> None:
        self.frames = frames
        self.reg = registration or RegistrationParams()
        # min_support=1: one accepted inter-agent edge is enough to attach an agent
        self.graph = graph or IncrementalPoseGraph(robust="none", min_support=1)
        for agent in frames.agents:
            if agent not in self.graph.agents:
                self.graph.add_agent(agent, frames.poses[frames.frames_of(agent)])
        if set(self.graph.agents) != set(frames.agents):
            raise InputError(
                f"saved pose graph has agents {sorted(self.graph.agents)}, the "
                f"input {sorted(frames.agents)}",
                field="graph.agents",
            )
        self.poses = frames.poses.copy()
        self.labels = LabelStore(frames.sizes, frames.labels)
        self.undo_stack: list[Edit] = []
        self.redo_stack: list[Edit] = []
        self.revision = 0
        self.last_optimize_s = 0.0

    @classmethod
    def restore(
        cls, frames: FrameSet, doc: dict | None, labels: list[np.ndarray] | None, **kwargs
    ) -> EditModel:
        """A model resumed from :func:`mapweave.ui.export.load_edits` output."""
        graph = None
        if doc is not None:
            graph = IncrementalPoseGraph(robust="none", min_support=1)
            graph.load_dict(doc["graph"])
        if labels is not None:
            frames.labels = labels
        m = cls(frames, graph=graph, **kwargs)
        if doc is not None:
            m.poses = np.asarray(doc["poses"], float).reshape(-1, 4, 4)
        return m

    # -- pose graph -------------------------------------------------------------------------
    def node(self, i: int) -> tuple[str, int]:
        if not 0 <= i < len(self.frames):
            raise InputError(f"frame {i} out of range (0..{len(self.frames) - 1})", field="frame")
        return (self.frames.frame_agent[i], int(self.frames.local_index[i]))

    def edges(self) -> list[PoseEdge]:
        return sorted(self.graph.edges.values(), key=lambda e: e.id)

    def propose_loop(self, a: int, b: int, global_init: bool | None = None) -> LoopProposal:
        """Registers frame b's cloud onto frame a's, starting from their current relative pose.

        With ``global_init`` (default: when a and b belong to agents not yet linked, whose
        relative placement is unknown) the start comes from geometry-only global
        registration (:class:`mapweave.fusion.global_registration.GlobalRegistration`, FPFH +
        RANSAC) instead of the current poses.
        """
        from mapweave.fusion.cloud import alignment_fitness, gicp_refine

        na, nb = self.node(a), self.node(b)
        if a == b:
            raise InputError("a loop closure needs two different frames", field="frame")
        T0 = inv(self.poses[a]) @ self.poses[b]
        tgt = self.frames.points[a].astype(np.float64)
        src = self.frames.points[b].astype(np.float64)
        if global_init is None:
            global_init = na[0] != nb[0] and not self._linked(na[0], nb[0])
        if global_init:
            from mapweave.fusion.global_registration import GlobalRegistration

            T0 = GlobalRegistration().register(src, tgt).T_tgt_src
        T, ok = gicp_refine(
            tgt,
            src,
            T0,
            downsample=self.reg.downsample,
            max_correspondence=self.reg.max_correspondence,
            max_iterations=self.reg.max_iterations,
        )
        fit = alignment_fitness(tgt, src, T, threshold=max(2 * self.reg.downsample, 0.2))
        dt, dr = pose_distance(T0, T)
        return LoopProposal(a, b, T, T0, fit.fitness, fit.inlier_rmse, ok, dt, dr)

    def _linked(self, x: str, y: str) -> bool:
        return any({e.a[0], e.b[0]} == {x, y} for e in self.graph.edges.values())

    def accept(self, p: LoopProposal) -> int:
        """Adds the proposal as a manual edge; returns its id."""
        edge = PoseEdge(self.node(p.a), self.node(p.b), p.T_a_b, EdgeKind.MANUAL)
        if edge.a[0] != edge.b[0]:
            edge.kind = EdgeKind.INTER_AGENT
            edge.sigma_t, edge.sigma_r = self.graph.odom_sigmas  # trusted like odometry
        self.apply(Edit("add_edge", edge=edge, description=f"loop {p.a}-{p.b}"))
        return edge.id

    def remove_edge(self, edge_id: int) -> None:
        if edge_id not in self.graph.edges:
            raise InputError(f"no edge with id {edge_id}", field="edge")
        self.apply(
            Edit(
                "remove_edge",
                edge=self.graph.edges[edge_id],
                edge_id=edge_id,
                description=f"remove edge {edge_id}",
            )
        )

    def optimize(self) -> None:
        """Re-solves the graph and updates :attr:`poses` (frames of ``frames.agent``)."""
        import time

        t0 = time.perf_counter()
        res = self.graph.optimize()
        self.poses = np.array([res.poses[self.node(i)] for i in range(len(self.frames))])
        self.last_optimize_s = time.perf_counter() - t0

    # -- labels -----------------------------------------------------------------------------
    def assign_labels(self, indices: np.ndarray, class_id: int) -> int:
        """Sets ``class_id`` on global point indices; returns how many points changed."""
        change = self.labels.assign(indices, class_id)
        if len(change.indices):
            self._push(Edit("label", change=change, description=f"label {len(change.indices)}"))
        return int(len(change.indices))

    # -- history ----------------------------------------------------------------------------
    def apply(self, edit: Edit) -> None:
        self._do(edit)
        self._push(edit)

    def _push(self, edit: Edit) -> None:
        self.undo_stack.append(edit)
        self.redo_stack.clear()
        self.revision += 1

    def undo(self) -> Edit | None:
        if not self.undo_stack:
            return None
        edit = self.undo_stack.pop()
        self._undo(edit)
        self.redo_stack.append(edit)
        self.revision += 1
        return edit

    def redo(self) -> Edit | None:
        if not self.redo_stack:
            return None
        edit = self.redo_stack.pop()
        self._do(edit)
        self.undo_stack.append(edit)
        self.revision += 1
        return edit

    def _do(self, edit: Edit) -> None:
        if edit.kind == "add_edge":
            self.graph.add_edge(edit.edge)
            self.optimize()
        elif edit.kind == "remove_edge":
            self.graph.remove_edge(edit.edge.id)
            self.optimize()
        elif edit.kind == "label":
            self.labels.reapply(edit.change)

    def _undo(self, edit: Edit) -> None:
        if edit.kind == "add_edge":
            self.graph.remove_edge(edit.edge.id)
            self.optimize()
        elif edit.kind == "remove_edge":
            self.graph.add_edge(edit.edge)
            self.optimize()
        elif edit.kind == "label":
            self.labels.revert(edit.change)

    # -- evaluation -------------------------------------------------------------------------
    def ate_rmse(self) -> float | None:
        """ATE RMSE (m) of the current frame poses against ground truth, over all agents.

        Each agent is SE(3)-aligned to its own ground truth (evo's convention), so this does
        not measure how well agents are placed relative to each other. None (the panel's
        "n/a") when there is no ground truth or any agent's ATE cannot be computed (fewer
        than 3 non-collinear matched positions, no matching stamps): a pooled value that left
        an agent out would read as covering it.
        """
        from mapweave.eval.trajectory import ate
        from mapweave.types import Trajectory

        sse = count = 0.0
        for agent, gt in self.frames.ground_truths.items():
            idx = self.frames.frames_of(agent)
            est = Trajectory(self.frames.stamps[idx], self.poses[idx])
            try:
                res = ate(gt, est, max_diff=0.02)
            except InputError as e:
                log.debug("ATE n/a: agent %s: %s", agent, e)
                return None
            sse, count = sse + res.stats.sse, count + res.stats.count
        return float(np.sqrt(sse / count)) if count else None


@dataclass
class Summary:
    """State shown in the GUI status panel."""

    frames: int
    points: int
    edges: dict[str, int] = field(default_factory=dict)
    labelled: int = 0
    ate_rmse: float | None = None
    undo: int = 0
    redo: int = 0


def summarize(m: EditModel) -> Summary:
    kinds: dict[str, int] = {}
    for e in m.graph.edges.values():
        kinds[e.kind.value] = kinds.get(e.kind.value, 0) + 1
    return Summary(
        len(m.frames),
        len(m.labels),
        kinds,
        int((m.labels.flat >= 0).sum()),
        m.ate_rmse(),
        len(m.undo_stack),
        len(m.redo_stack),
    )
