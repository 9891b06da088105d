"""Incremental pose graph: gtsam ISAM2 for edges that arrive one at a time.

The browser app's pose edits, ``fuse --update`` and a live fusion server add (or remove) a few
edges between solves. :class:`IncrementalPoseGraph` is a
:class:`~mapweave.graph.pose_graph.MultiAgentPoseGraph` (same agents, edges, noise models,
robust kernels, agent attachment and result) whose :meth:`~IncrementalPoseGraph.optimize`
hands only what changed since the last solve to ISAM2 (Kaess et al., 2012): the new factors,
the new nodes' initial guesses (as the batch solve would start them) and the indices of the
removed factors. The Bayes tree re-eliminates only the cliques those touch, so a loop
closure on a long chain costs a fraction of a batch solve.

One ISAM2 update is one Gauss-Newton step from the current linearisation point; a loop closure
moves many poses far, so ``optimize`` repeats the update (relinearising what moved more than
``relinearize_threshold``) until the error stops falling (``rel_tol``), nothing is relinearised
any more or ``max_updates`` calls are made: the result then equals the batch
Levenberg-Marquardt solve within a few millimetres on the tests' loops
(tests/test_pose_graph_incremental.py; both solvers stop short of the exact optimum by their
relative tolerance, 1e-5). Approximation:
ISAM2 is a Gauss-Newton (not Levenberg-Marquardt) method with partial relinearisation; with a
robust kernel on an edge whose first residual is huge (Cauchy weight ~1e-4) it needs several
updates to converge where batch LM needs several iterations.

The batch LM solve is kept, and used, where the incremental one cannot follow the graph:

* the first solve (ISAM2 then starts from the batch solution);
* ``robust="gnc"`` (graduated non-convexity re-weights the whole graph: always batch);
* an agent already solved changes its component's frame (an unanchored component joins the
  anchored one, or removing an edge detaches an agent): its poses must be re-initialised;
* a graph Gauss-Newton cannot solve (a node left without constraints, e.g. the app removed an
  odometry edge: LM's damping copes, ISAM2 reports an indeterminate system);
* :meth:`~IncrementalPoseGraph.optimize_batch`, a full solve on request.

``last_solver`` says which one the last :meth:`optimize` used.
"""

from __future__ import annotations

import logging

import numpy as np

from mapweave.graph.pose_graph import MultiAgentPoseGraph, PoseGraphResult

log = logging.getLogger(__name__)


class IncrementalPoseGraph(MultiAgentPoseGraph):
    """:class:`MultiAgentPoseGraph` solved by ISAM2 updates between full batch solves.

    ``relinearize_threshold``: ISAM2 relinearises a variable whose step exceeds it (rad / m of
    the Pose3 tangent); ``max_updates``: ISAM2 update calls per :meth:`optimize` at most;
    ``rel_tol``: the updates stop once one lowers the graph's error by less than this fraction
    (batch LM's default relative tolerance is 1e-5). ``max_updates=1`` is one Gauss-Newton
    step per :meth:`optimize` (what gtsam's own ISAM2 update does); later calls, even without
    new edges, continue from there, so a live server may spread convergence over messages.
    The other keyword arguments are :class:`MultiAgentPoseGraph`'s.
    """

    def __init__(
        self,
        *,
        relinearize_threshold: float = 0.001,
        max_updates: int = 30,
        rel_tol: float = 1e-5,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        self.rel_tol = rel_tol
        self.relinearize_threshold = relinearize_threshold
        self.max_updates = max(int(max_updates), 1)
        self.last_solver = "none"
        self.last_updates = 0
        self._isam = None
        self._factor_of: dict[int, int] = {}  # edge id -> ISAM2 factor index
        self._removed: list[int] = []  # ISAM2 factor indices of edges removed since
        self._in_isam: set = set()  # nodes ISAM2 holds

    def __getstate__(self) -> dict:
        """Picklable (a mission result is cached, sent to workers): without the ISAM2 state,
        so the next solve after unpickling is a batch solve."""
        state = self.__dict__.copy()
        state.update(_isam=None, _factor_of={}, _removed=[], _in_isam=set(), _noise_cache={})
        return state

    def remove_edge(self, edge_id: int) -> None:
        super().remove_edge(edge_id)
        if edge_id in self._factor_of:
            self._removed.append(self._factor_of.pop(edge_id))

    # -- solving ----------------------------------------------------------------------------
    def optimize_batch(self) -> PoseGraphResult:
        """A full batch LM solve; the incremental solver restarts from its solution."""
        self.last_solver, self.last_updates = "batch", 0
        return MultiAgentPoseGraph.optimize(self)

    def optimize(self) -> PoseGraphResult:
        """ISAM2 update with what changed since the last solve, or a batch solve where the
        incremental one cannot follow (module docstring)."""
        if self._isam is None or self.robust == "gnc":
            return self.optimize_batch()
        components, T_init = self._attach_agents()
        frame_of = {a: c[0] for c in components for a in c}
        moved = [a for a in self._frame_of if self._frame_of[a] != frame_of.get(a)]
        if moved:
            log.info("pose graph: %s changed frame; batch solve", moved)
            return self.optimize_batch()
        comp_of = {a: c for c, members in enumerate(components) for a in members}
        used = [e for e in self.edges.values() if comp_of[e.a[0]] == comp_of[e.b[0]]]
        unused = [e.id for e in self.edges.values() if comp_of[e.a[0]] != comp_of[e.b[0]]]
        graph, values, new_edges, robust_ids = self._changes(components, T_init, used)
        try:
            values = self._update(graph, values, new_edges)
        except RuntimeError as e:  # gtsam: an indeterminate system (GN has no damping)
            log.info("pose graph: ISAM2 update failed, batch solve: %s", e)
            self._isam = None
            return self.optimize_batch()
        self.last_solver = "incremental"
        return self._result(
            self._isam.getFactorsUnsafe(), values, components, frame_of, used, unused, robust_ids
        )

    def _changes(self, components, T_init, used):
        """New factors (priors of new components, edges not yet in ISAM2), the new nodes'
        initial values, the new edges in factor order and the ids of robust used edges."""
        import gtsam

        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        prior = gtsam.noiseModel.Diagonal.Sigmas(np.full(6, 1e-6))
        for comp in components:
            first = comp[0]
            if (first, 0) not in self._in_isam:  # a new component: its own prior
                key = self._key((first, 0))
                graph.add(gtsam.PriorFactorPose3(key, gtsam.Pose3(self.agents[first][0]), prior))
        for node in self._nodes():
            if node not in self._in_isam:
                values.insert(
                    self._key(node), gtsam.Pose3(T_init[node[0]] @ self.agents[node[0]][node[1]])
                )
        new_edges, robust_ids = [], set()
        for e in used:
            noise, robust = self._noise(e)
            if robust:
                robust_ids.add(e.id)
            if e.id in self._factor_of:
                continue
            new_edges.append((graph.size(), e.id))
            graph.add(
                gtsam.BetweenFactorPose3(
                    self._key(e.a), self._key(e.b), gtsam.Pose3(e.T_a_b), noise
                )
            )
        return graph, values, new_edges, robust_ids

    def _update(self, graph, values, new_edges):
        """ISAM2 updates until nothing is relinearised (or ``max_updates``); the estimate."""
        import gtsam

        result = self._isam.update(graph, values, gtsam.KeyVector(self._removed))
        self._removed = []
        indices = result.getNewFactorsIndices()
        for pos, edge_id in new_edges:
            self._factor_of[edge_id] = int(indices[pos])
        self._in_isam.update(self._nodes())
        factors, estimate = self._isam.getFactorsUnsafe(), self._isam.calculateEstimate()
        error, n = factors.error(estimate), 1
        while n < self.max_updates:
            n += 1
            relinearized = self._isam.update().getVariablesRelinearized()
            estimate = self._isam.calculateEstimate()
            before, error = error, factors.error(estimate)
            if relinearized == 0 or before - error < self.rel_tol * before:
                break
        self.last_updates = n
        if estimate.size() != len(self._in_isam):  # ISAM2 dropped an unconstrained node
            raise RuntimeError("a node without constraints left the ISAM2 estimate")
        return estimate

    def _solved(self, graph, values, components, frame_of, used) -> None:
        """After a batch solve: a fresh ISAM2 linearised at its solution (factor order as
        :meth:`_build_graph` adds them: one prior per component, then ``used``)."""
        import gtsam

        if self.robust == "gnc":
            return
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.relinearize_threshold)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        try:
            indices = self._isam.update(graph, values).getNewFactorsIndices()
        except RuntimeError:  # an under-constrained node (batch LM's damping solved it):
            self._isam = None  # the next solve is batch again
            return
        self._factor_of = {e.id: int(indices[len(components) + i]) for i, e in enumerate(used)}
        self._removed = []
        self._in_isam = set(self._nodes())
