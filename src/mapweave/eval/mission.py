"""A fused mission against the simulator's ground truth: one :class:`MissionEvaluation`.

``MissionEvaluation.from_result(res)`` holds the fusion figures of a
:class:`~mapweave.pipeline.mission.MissionResult` (matching, registrations, exchange) and, when
every agent's ground truth is known (the simulator's ``gt_lidar.tum`` beside its bag), the
per-agent trajectory errors and the inter-agent edge errors. The demo adds the ground-truth
map checks (:func:`label_accuracy`, :func:`marker_errors`; the world itself is read in
:mod:`mapweave.sim.truth`). ``as_dict()`` is the ``metrics.fusion`` section of the run folder's
``summary.json`` (docs/run_folder.md), which ``fuse``, ``demo`` and the report share.

Ground truth (world poses, primitives, marker positions) is never read by the pipeline; only
here and in the simulator's truth module.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mapweave.errors import MapweaveError
from mapweave.eval.fusion import exchange_summary, fusion_stats
from mapweave.eval.markers import detect_markers, match_markers, pair_errors, summarize
from mapweave.eval.trajectory import Alignment, alignment_transform, ate, matched_pair
from mapweave.geometry import inv, pose_distance, transform_points
from mapweave.types import Trajectory

#: ``surface_class(points) -> (class id, distance)``: the true class of the nearest world
#: surface to each point (world frame) and its distance.
SurfaceClass = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass
class MissionEvaluation:
    """A fused mission's figures; the ground-truth parts are None where unknown.

    The fields are the keys of :meth:`as_dict` in its order (the run folder's metrics)."""

    matching: list[dict]
    registrations: dict[str, int]
    unanchored: list[str]
    global_map_voxels: int
    global_map_version: int
    exchange: dict
    #: per unanchored agent, why it could not be placed (no candidates, none accepted, ...)
    unanchored_why: dict[str, str] | None = None
    #: per agent: odometry and global ATE, relative-origin errors (with ground truth)
    agents: list[dict] | None = None
    #: accepted inter-agent edges against ground truth (:func:`edge_errors`)
    edges: dict | None = None
    #: voxel label accuracy on the overlap before/after fusion (:func:`label_accuracy`)
    labels: dict | None = None
    #: marker pair distances in the fused keyframe clouds (:func:`marker_errors`)
    markers: dict | None = None
    #: the whole run's wall time (the demo)
    wall_s: float | None = None

    @classmethod
    def from_result(cls, res) -> MissionEvaluation:
        """Fusion figures; with simulator ground truth also ATE and relative transform errors."""
        from mapweave.pipeline.mission import world_ground_truth

        exchange = exchange_summary(
            res.bytes_sent, {a.agent: a.raw_bytes for a in res.agents if a.raw_bytes}
        )
        exchange["per_agent_ratio"] = {
            a.agent: res.bytes_sent.get(a.agent, 0) / a.raw_bytes for a in res.agents if a.raw_bytes
        }
        ev = cls(
            matching=[m.as_dict() for m in res.matchings],
            registrations={
                "tried": res.registrations,
                "accepted": len(res.edges),
                "outliers": len(res.solution.outlier_edges),
            },
            unanchored=res.unanchored,
            unanchored_why=dict(res.unanchored_why),
            global_map_voxels=len(res.global_map),
            global_map_version=res.global_map.version,
            exchange=exchange,
        )
        gts = {a.agent: world_ground_truth(a) for a in res.agents}
        if any(g is None for g in gts.values()):
            return ev
        ev.agents = agent_errors(res, gts)
        ev.edges = edge_errors(res, gts)
        return ev

    def as_dict(self) -> dict:
        """The metrics as JSON-ready data: every known field, in field order."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if getattr(self, f.name) is not None
        }


def agent_errors(res, gts: dict[str, Trajectory]) -> list[dict]:
    """Per anchored agent: odometry ATE, global ATE (also with true inter-agent edges) and the
    errors of its estimated origin relative to the first agent's (see the row's comments)."""
    W = {a.agent: true_world_origin(gts[a.agent], a.trajectory) for a in res.agents}
    W0 = W[res.agents[0].agent]
    bound_sol = true_edge_solution(res, gts)
    bound = global_ates(res, gts, bound_sol)
    rows = []
    for a, glob in global_ates(res, gts).items():
        A = next(x for x in res.agents if x.agent == a)
        odo = ate(gts[a], A.trajectory, max_diff=0.02).stats.rmse
        est_rel = inv(res.T_global_origin[res.agents[0].agent]) @ res.T_global_origin[a]
        dt, dr = pose_distance(est_rel, inv(W0) @ W[a])
        F = [gts[x.agent].poses[0] @ inv(x.trajectory.poses[0]) for x in (res.agents[0], A)]
        dt0, dr0 = pose_distance(est_rel, inv(F[0]) @ F[1])
        true_rel = inv(W0) @ W[a]
        # the same relative origin from the graph solved with ground-truth inter-agent edges:
        # the part of the error that the agents' odometry drift leaves (no registration error)
        Tb = bound_sol.T_global_origin
        bound_rel = inv(Tb[res.agents[0].agent]) @ Tb.get(a, np.full((4, 4), np.nan))
        dtb, drb = pose_distance(bound_rel, true_rel)
        p_meet = meeting_point(res, A)
        rows.append(
            {
                "agent": a,
                "odometry_ate_m": float(odo),
                "global_ate_m": glob,
                "global_ate_true_edges_m": bound.get(a),
                "relative_t_err_m": float(dt),
                "relative_r_err_deg": float(np.rad2deg(dr)),
                # the same against the origins at the first scan (gt[0] @ inv(odom[0]))
                "relative_t_err_first_pose_m": float(dt0),
                "relative_r_err_first_pose_deg": float(np.rad2deg(dr0)),
                "relative_t_err_true_edges_m": float(dtb),
                "relative_r_err_true_edges_deg": float(np.rad2deg(drb)),
                # translation error of the relative transform at the agent's meeting keyframes
                # (centroid of its keyframes in accepted inter-agent edges), not at its origin:
                # there a rotation error does not grow with the take-off's distance
                "relative_t_err_at_meeting_m": (
                    float(np.linalg.norm((est_rel - true_rel)[:3] @ np.r_[p_meet, 1.0]))
                    if p_meet is not None
                    else None
                ),
            }
        )
    return rows


def global_ates(res, gts, solution=None) -> dict[str, float]:
    """ATE (m) of every anchored agent's global-frame trajectory after ONE SE(3) alignment
    fitted to all anchored agents' poses together; ``solution`` replaces the mission's."""
    if solution is not None:
        res = dataclasses.replace(res, solution=solution)
    anchored = [a for a in res.agents if a.agent not in res.solution.unanchored]
    pairs = [matched_pair(gts[a.agent], res.trajectory(a), 0.02) for a in anchored]
    refs = [r.poses for r, _ in pairs]
    ests = [e.poses for _, e in pairs]
    T, _ = alignment_transform(np.concatenate(refs), np.concatenate(ests), Alignment.se3)
    return {
        a.agent: float(np.sqrt(np.mean(np.sum(((T @ e)[:, :3, 3] - r[:, :3, 3]) ** 2, axis=1))))
        for a, r, e in zip(anchored, refs, ests, strict=True)
    }


def true_edge_solution(res, gts, false_m: float = 1.0):
    """The mission's pose graph re-solved with every true inter-agent edge (within
    ``false_m`` of the truth) replaced by its ground-truth value and the false ones removed:
    what the global ATE would be with perfect registration, i.e. the part of the global error
    that the agents' own odometry leaves (diagnostic; needs ground truth)."""
    from mapweave.graph.pose_graph import EdgeKind

    by = {a.agent: a for a in res.agents}
    g = copy.copy(res.graph)  # shallow: new edge objects, own caches; res.graph untouched
    g.edges = {eid: copy.copy(e) for eid, e in res.graph.edges.items()}
    g._noise_cache = {}
    for eid, e in list(g.edges.items()):
        if e.kind != EdgeKind.INTER_AGENT:
            continue
        pa = gts[e.a[0]].poses[min(int(by[e.a[0]].keyframe_frames[e.a[1]]), len(gts[e.a[0]]) - 1)]
        pb = gts[e.b[0]].poses[min(int(by[e.b[0]].keyframe_frames[e.b[1]]), len(gts[e.b[0]]) - 1)]
        true = inv(pa) @ pb
        if pose_distance(e.T_a_b, true)[0] > false_m:
            g.remove_edge(eid)
        else:
            e.T_a_b = true
    return g.optimize()


def meeting_point(res, agent_map):
    """Centroid (3,) of an agent's keyframes that take part in accepted inter-agent edges, in
    its origin frame; None when it has none."""
    ks = {
        k
        for e in res.edges
        for (ag, k), (other, _) in ((e["a"], e["b"]), (e["b"], e["a"]))
        if ag == agent_map.agent and other != ag
    }
    if not ks:
        return None
    return np.mean([agent_map.poses[k][:3, 3] for k in sorted(ks)], axis=0)


def true_world_origin(gt, traj):
    """True ``T_world_origin`` of an agent's odometry frame: the SE(3) alignment of its whole
    odometry trajectory to the ground truth (the ATE alignment). Not ``gt[0]``, nor
    ``gt[0] @ inv(odom[0])``: the odometry's first pose is not the identity and carries its
    start-up levelling, 0.3-0.4 degrees off the following poses on the simulator, which over
    a 100 m baseline between take-off points reads as decimetres of relative error."""
    r, e = matched_pair(gt, traj, 0.02)
    T, _ = alignment_transform(r.poses, e.poses, Alignment.se3)
    return T


def edge_errors(res, gts, false_m: float = 1.0) -> dict:
    """Accepted inter-agent edges against ground truth: the true ones' translation/rotation
    errors (median, max), how many are false (more than ``false_m`` off) and how many of the
    false ones the robust pose graph marked as outliers (``false_outliers``: a false edge it
    did not mark pulls the maps apart)."""
    by = {a.agent: a for a in res.agents}
    outliers = {
        (tuple(res.graph.edges[i].a), tuple(res.graph.edges[i].b))
        for i in res.solution.outlier_edges
        if i in res.graph.edges
    }

    def gt_pose(agent: str, k: int):
        g = gts[agent]
        return g.poses[min(int(by[agent].keyframe_frames[k]), len(g) - 1)]

    errs = []
    for e in res.edges:
        (a, i), (b, j) = e["a"], e["b"]
        dt, dr = pose_distance(e["T_a_b"], inv(gt_pose(a, i)) @ gt_pose(b, j))
        errs.append((dt, np.rad2deg(dr), "submap" in e["method"], (tuple(e["a"]), tuple(e["b"]))))
    ok = [x for x in errs if x[0] <= false_m]
    false = [x for x in errs if x[0] > false_m]
    out = {
        "accepted": len(errs),
        "false": len(false),
        "false_outliers": sum(x[3] in outliers for x in false),
    }
    if ok:
        t, r = np.array([x[0] for x in ok]), np.array([x[1] for x in ok])
        out.update(
            true_t_err_median_m=float(np.median(t)),
            true_t_err_max_m=float(t.max()),
            true_r_err_median_deg=float(np.median(r)),
            true_r_err_max_deg=float(r.max()),
            refined=int(sum(x[2] for x in ok)),
        )
    return out


def world_from_global(res, gts: dict[str, Trajectory]) -> np.ndarray:
    """``T_world_global``: the mission's global frame (the first agent's origin) in the
    simulator's world, from that agent's ground truth at its first scan."""
    first = res.agents[0].agent
    return gts[first].poses[0] @ np.linalg.inv(res.T_global_origin[first])


def label_accuracy(res, surface_class: SurfaceClass, T_wg, n_max: int) -> dict:
    """Voxel label accuracy on the overlap before/after fusion (overlap = voxels occupied in
    two or more agents' maps; true class = ``surface_class`` of the voxel centre in the world,
    valid within one voxel; at most ``n_max`` overlap voxels: sampled), also restricted to the
    co-labelled overlap (voxels two or more agents' cameras labelled: the only ones fusion can
    change). Empty when fewer than two agents were fused."""
    from mapweave.fusion.lattice import cell_index, encode
    from mapweave.fusion.messages import PROB_STEP

    g = res.global_map.voxels
    fus = res.global_map.fusion
    if g is None or len(res.global_map.order) < 2:
        return {}
    gkeys = encode(cell_index(g.centers, fus.voxel))
    C = g.class_probs.shape[1]
    per, seen, labelled = {}, np.zeros(len(g), int), np.zeros(len(g), int)
    for a in res.global_map.order:
        lat = fus.to_lattice(res.local_maps[a], res.global_map.placed(a))
        keys = encode(cell_index(lat.centers, fus.voxel))
        _, ig, il = np.intersect1d(gkeys, keys, return_indices=True)
        lab = lat.class_probs[il].max(axis=1) > 1.0 / C + 1e-3
        per[a] = (ig[lab], lat.class_probs[il][lab])
        seen[ig] += 1
        labelled[ig[lab]] += 1
    overlap = np.flatnonzero(seen >= 2)
    rng = np.random.default_rng(0)
    if len(overlap) > n_max:
        overlap = np.sort(rng.choice(overlap, n_max, replace=False))
    truth, dist = surface_class(transform_points(T_wg, g.centers[overlap]))
    valid = dist < fus.voxel
    truth_of = dict(zip(overlap[valid].tolist(), truth[valid].tolist(), strict=True))
    rows, co_rows = [], []
    for a, (ig, q) in per.items():
        sel = np.array([i in truth_of for i in ig], bool)
        if not sel.any():
            continue
        for out, keep in ((rows, sel), (co_rows, sel & (labelled[ig] >= 2))):
            if not keep.any():
                continue
            idx, qa = ig[keep], q[keep]
            gt = np.array([truth_of[i] for i in idx])
            qf = g.class_probs[idx]
            s = fusion_stats(
                qa.argmax(1), qa.max(1), qf.argmax(1), qf.max(1), gt, tolerance=PROB_STEP
            )
            out.append({"agent": a, **s.to_dict()})
    return {
        "overlap_voxels": int((seen >= 2).sum()),
        "co_labelled_voxels": int((labelled >= 2).sum()),
        "evaluated": int(valid.sum()),
        "per_agent": rows,
        "per_agent_co_labelled": co_rows,
    }


def marker_errors(res, markers_doc: dict, T_wg, threshold: float = 185.0) -> dict:
    """Markers detected in the keyframe clouds placed by the fused poses; pair errors against
    ``markers_doc`` (the simulator's ``markers.json``: world positions, true pair distances)."""
    pts, inten = [], []
    for a in res.agents:
        if a.agent in res.unanchored:
            continue
        for k, T in res.keyframe_poses(a.agent).items():
            p, i = a.cloud(k)
            pts.append(transform_points(T, p))
            inten.append(i)
    known = {
        m["name"]: transform_points(inv(T_wg), np.array([m["position"]]))[0]
        for m in markers_doc["markers"]
    }
    det = detect_markers(
        np.concatenate(pts),
        np.concatenate(inten),
        threshold=threshold,
        cluster_radius=0.15,
        min_points=3,
    )
    try:
        mm = match_markers(det.centroids, known, max_distance=0.75)
    except MapweaveError as e:
        return {"error": str(e)}
    measured = dict(zip(mm.names, mm.positions, strict=True))
    truth = {
        (p["a"], p["b"]): p["distance"]
        for p in markers_doc["pair_distances"]
        if p["a"] in measured and p["b"] in measured
    }
    if not truth:
        return {"detected": len(det), "matched": len(mm.names)}
    rows = pair_errors(measured, truth)
    return {
        "detected": len(det),
        "matched": len(mm.names),
        "summary": summarize(rows),
        "pairs": [r.as_dict() for r in rows],
    }
