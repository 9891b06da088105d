"""``mapweave fuse SESSION... --out DIR``: the global map of several agents' sessions.

DIR is a run folder (docs/run_folder.md) plus the fusion state, so ``mapweave report DIR``
works and ``--update`` can add sessions later without redoing the others::

    DIR/map.ply              fused voxels: x, y, z float32, label int32 (-1 none), red/green/blue
    DIR/global_map.npz       native global map (format mapweave.global_map) + DIR/messages/*.mwmp
    DIR/agents/<a>/trajectory.tum   every scan pose in the global frame (the first agent's
                             origin); gt.tum = the simulator's world ground truth when known
    DIR/graph.json           the pose graph (agents' keyframe poses, all edges)
    DIR/mission.json         format, sessions fused (absolute paths), arrival order
    DIR/summary.json         stages, fusion metrics and, with ground truth, the evaluation
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

FORMAT = "mapweave.mission"
FORMAT_VERSION = 1


def register(app: typer.Typer) -> None:
    app.command("fuse")(fuse_command)


def fuse_command(
    sessions: Annotated[list[Path], typer.Argument(help="Session folders (mapweave map).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Run folder to write.")],
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace DIR.")] = False,
    update: Annotated[
        bool,
        typer.Option(
            "--update", help="Add the sessions to the global map already in DIR (incremental)."
        ),
    ] = False,
) -> None:
    """Match, register, optimise and EM-fuse the sessions' maps into one global map."""
    from mapweave.commands._common import get_config
    from mapweave.io.outputs import RUN, check_output
    from mapweave.pipeline.mission import MissionPipeline

    check_output(out, RUN, inputs=sessions, overwrite=overwrite, update=update)
    cfg = get_config()
    previous = load_previous(out, cfg) if update and out.exists() else None
    with progress_bar() as prog:
        res = MissionPipeline(cfg).run_mission(sessions, progress=prog, previous=previous)
    metrics = evaluate(res)
    write_run(out, res, metrics, name=out.name, overwrite=overwrite)
    print_table(res, metrics)
    typer.echo(f"wrote {out}")


def progress_bar():
    """A context manager yielding ``progress(step, done, total)`` on a rich bar."""
    from contextlib import contextmanager

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    @contextmanager
    def bar():
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            transient=True,
        ) as p:
            tasks: dict[str, int] = {}

            def prog(step, done, total):
                if step not in tasks:
                    tasks[step] = p.add_task(step, total=total)
                p.update(tasks[step], completed=done, total=total)

            yield prog

    return bar()


def load_previous(out: Path, cfg):
    """The state of an earlier ``fuse`` in ``out`` (agents, pose graph, global map)."""
    from types import SimpleNamespace

    from mapweave.errors import InputError
    from mapweave.fusion.em_fusion import EMVoxelFusion
    from mapweave.fusion.global_map import GlobalMap
    from mapweave.graph.pose_graph import MultiAgentPoseGraph
    from mapweave.io.versions import check_format_version, read_json
    from mapweave.pipeline.mission import AgentMap

    f = out / "mission.json"
    if not f.is_file():
        raise InputError("not a fuse output folder (no mission.json)", path=out)
    doc = read_json(f, what="mission file")
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"expected {FORMAT}", path=f, field="format")
    check_format_version(doc.get("format_version"), FORMAT_VERSION, path=f, what="mission file")
    if not isinstance(doc.get("sessions"), list):
        raise InputError("expected a list of session folders", path=f, field="sessions")
    agents = [AgentMap.load(p) for p in doc["sessions"]]
    graph = MultiAgentPoseGraph.from_config(cfg.graph)
    graph.load_dict(read_json(out / "graph.json", what="pose graph file"))
    vs = agents[0].submaps().voxel_size
    gmap = GlobalMap.load(out, EMVoxelFusion.from_config(cfg.fusion, voxel=vs))
    return SimpleNamespace(agents=agents, graph=graph, global_map=gmap)


def evaluate(res) -> dict:
    """Fusion figures; with simulator ground truth also ATE and relative transform errors."""
    import numpy as np

    from mapweave.eval.fusion import exchange_summary
    from mapweave.eval.trajectory import ate
    from mapweave.geometry import inv, pose_distance
    from mapweave.pipeline.mission import world_ground_truth

    out = {
        "matching": [m.as_dict() for m in res.matchings],
        "registrations": {
            "tried": res.registrations,
            "accepted": len(res.edges),
            "outliers": len(res.solution.outlier_edges),
        },
        "unanchored": res.unanchored,
        "global_map_voxels": len(res.global_map),
        "global_map_version": res.global_map.version,
        "exchange": exchange_summary(
            res.bytes_sent, {a.agent: a.raw_bytes for a in res.agents if a.raw_bytes}
        ),
    }
    out["exchange"]["per_agent_ratio"] = {
        a.agent: res.bytes_sent.get(a.agent, 0) / a.raw_bytes for a in res.agents if a.raw_bytes
    }
    gts = {a.agent: world_ground_truth(a) for a in res.agents}
    if any(g is None for g in gts.values()):
        return out
    W = {a.agent: true_world_origin(gts[a.agent], a.session.trajectory) for a in res.agents}
    W0 = W[res.agents[0].agent]
    bound_sol = true_edge_solution(res, gts)
    bound = global_ates(res, gts, bound_sol)
    rows = []
    for a, glob in global_ates(res, gts).items():
        A = next(x for x in res.agents if x.agent == a)
        odo = ate(gts[a], A.session.trajectory, max_diff=0.02).stats.rmse
        est_rel = inv(res.T_global_origin[res.agents[0].agent]) @ res.T_global_origin[a]
        dt, dr = pose_distance(est_rel, inv(W0) @ W[a])
        F = [gts[x.agent].poses[0] @ inv(x.session.trajectory.poses[0]) for x in (res.agents[0], A)]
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
    out["agents"] = rows
    out["edges"] = edge_errors(res, gts)
    return out


def global_ates(res, gts, solution=None) -> dict[str, float]:
    """ATE (m) of every anchored agent's global-frame trajectory after ONE SE(3) alignment
    fitted to all anchored agents' poses together; ``solution`` replaces the mission's."""
    import dataclasses

    import numpy as np

    from mapweave.eval.trajectory import Alignment, alignment_transform, matched_pair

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
    import copy

    from mapweave.geometry import inv, pose_distance
    from mapweave.graph.pose_graph import EdgeKind

    by = {a.agent: a for a in res.agents}
    g = copy.copy(res.graph)  # shallow: new edge objects, own caches; res.graph untouched
    g.edges = {eid: copy.copy(e) for eid, e in res.graph.edges.items()}
    g._noise_cache = {}
    for eid, e in list(g.edges.items()):
        if e.kind != EdgeKind.INTER_AGENT:
            continue
        pa = gts[e.a[0]].poses[min(int(by[e.a[0]].frames[e.a[1]]), len(gts[e.a[0]]) - 1)]
        pb = gts[e.b[0]].poses[min(int(by[e.b[0]].frames[e.b[1]]), len(gts[e.b[0]]) - 1)]
        true = inv(pa) @ pb
        if pose_distance(e.T_a_b, true)[0] > false_m:
            g.remove_edge(eid)
        else:
            e.T_a_b = true
    return g.optimize()


def meeting_point(res, agent_map):
    """Centroid (3,) of an agent's keyframes that take part in accepted inter-agent edges, in
    its origin frame; None when it has none."""
    import numpy as np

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
    from mapweave.eval.trajectory import Alignment, alignment_transform, matched_pair

    r, e = matched_pair(gt, traj, 0.02)
    T, _ = alignment_transform(r.poses, e.poses, Alignment.se3)
    return T


def edge_errors(res, gts, false_m: float = 1.0) -> dict:
    """Accepted inter-agent edges against ground truth: the true ones' translation/rotation
    errors (median, max), how many are false (more than ``false_m`` off) and how many of the
    false ones the robust pose graph marked as outliers (``false_outliers``: a false edge it
    did not mark pulls the maps apart)."""
    import numpy as np

    from mapweave.geometry import inv, pose_distance

    by = {a.agent: a for a in res.agents}
    outliers = {
        (tuple(res.graph.edges[i].a), tuple(res.graph.edges[i].b))
        for i in res.solution.outlier_edges
        if i in res.graph.edges
    }

    def gt_pose(agent: str, k: int):
        g = gts[agent]
        return g.poses[min(int(by[agent].frames[k]), len(g) - 1)]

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


def write_run(out: Path, res, metrics: dict, *, name: str, overwrite: bool = False) -> None:
    """All DIR files (see the module docstring); fresh folders appear complete or not at all.

    An existing run folder is updated in place (``--update``: each file replaced atomically)
    unless ``overwrite``; with it, only a run folder mapweave wrote is replaced."""
    from mapweave.io.atomic import atomic_dir, write_marker
    from mapweave.io.outputs import RUN, check_replaceable

    if out.exists() and (out / "mission.json").is_file() and not overwrite:
        check_replaceable(out, RUN)
        write_marker(out, RUN)  # a run folder written before the marker existed gets it
        _write_files(out, res, metrics, name)
        return
    with atomic_dir(out, kind=RUN, overwrite=overwrite) as tmp:
        _write_files(tmp, res, metrics, name)


def _write_files(folder: Path, res, metrics: dict, name: str) -> None:
    import json

    import numpy as np

    from mapweave.io.atomic import atomic_write_text
    from mapweave.io.ply import write_ply
    from mapweave.io.trajectory import write_tum
    from mapweave.pipeline.mission import world_ground_truth
    from mapweave.report.run_folder import new_summary, write_summary

    gm = res.global_map
    labelset = res.agents[0].labelset
    gm.save(folder)
    v = gm.voxels
    if v is not None and len(v):
        C = v.class_probs.shape[1]
        labelled = v.class_probs.max(axis=1) > 1.0 / C + 1e-3
        label = np.where(labelled, v.labels, -1).astype(np.int32)
        rgb = _colours(labelset, label)
        write_ply(
            folder / "map.ply",
            {
                "x": v.centers[:, 0].astype(np.float32),
                "y": v.centers[:, 1].astype(np.float32),
                "z": v.centers[:, 2].astype(np.float32),
                "label": label,
                "red": rgb[:, 0],
                "green": rgb[:, 1],
                "blue": rgb[:, 2],
            },
        )
    for a in res.agents:
        if a.agent in res.unanchored:
            continue
        write_tum(folder / "agents" / a.agent / "trajectory.tum", res.trajectory(a))
        gt = world_ground_truth(a)
        if gt is not None:
            write_tum(folder / "agents" / a.agent / "gt.tum", gt)
    atomic_write_text(folder / "graph.json", json.dumps(res.graph.to_dict()))
    atomic_write_text(
        folder / "mission.json",
        json.dumps(
            {
                "format": FORMAT,
                "format_version": FORMAT_VERSION,
                "sessions": [str(a.session.path.resolve()) for a in res.agents],
                "order": gm.order,
                "unanchored": res.unanchored,
            },
            indent=2,
        ),
    )
    summary = new_summary(name, labelset)
    summary["stages"] = [
        {"name": k, "agent": None, "seconds": float(s)} for k, s in res.timings.items()
    ]
    summary["metrics"] = {"fusion": metrics}
    write_summary(folder, summary)


def _colours(labelset: str | None, label):
    import numpy as np

    from mapweave.labels import load_labelset

    out = np.full((len(label), 3), 128, np.uint8)
    if labelset:
        lut = np.asarray(load_labelset(labelset).color_lut(), np.uint8)
        ok = (label >= 0) & (label < len(lut))
        out[ok] = lut[label[ok]]
    return out


def print_table(res, metrics: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title="fusion")
    for c in (
        "agent",
        "odometry ATE (m)",
        "global ATE (m)",
        "with true edges (m)",
        "rel. t err (m)",
        "rel. r err (deg)",
        "rel. t at meeting (m)",
        "rel. t/r, true edges",
        "bytes sent",
        "of raw",
    ):
        t.add_column(c)
    ev = {r["agent"]: r for r in metrics.get("agents", [])}
    ratio = metrics["exchange"].get("per_agent_ratio", {})
    for a in res.agents:
        r = ev.get(a.agent, {})
        t.add_row(
            a.agent + (" (unanchored)" if a.agent in res.unanchored else ""),
            *(
                f"{r[k]:.3f}" if r.get(k) is not None else "-"
                for k in (
                    "odometry_ate_m",
                    "global_ate_m",
                    "global_ate_true_edges_m",
                    "relative_t_err_m",
                    "relative_r_err_deg",
                    "relative_t_err_at_meeting_m",
                )
            ),
            (
                f"{r['relative_t_err_true_edges_m']:.3f} / {r['relative_r_err_true_edges_deg']:.2f}"
                if r.get("relative_t_err_true_edges_m") is not None
                else "-"
            ),
            str(res.bytes_sent.get(a.agent, 0)),
            f"{100 * ratio[a.agent]:.2f} %" if a.agent in ratio else "-",
        )
    Console().print(t)
    ed = metrics.get("edges", {})
    if "true_t_err_median_m" in ed:
        Console().print(
            f"inter-agent edges: {ed['accepted']} accepted, {ed['false']} false; true ones "
            f"off by {ed['true_t_err_median_m']:.4f} m median ({ed['true_t_err_max_m']:.4f} max),"
            f" {ed['true_r_err_median_deg']:.3f} deg ({ed['true_r_err_max_deg']:.3f} max);"
            f" {ed['refined']} refined on submaps"
        )
    for m in metrics["matching"]:
        Console().print(
            f"{m['a']}-{m['b']}: {m['candidates']} of {m['exhaustive']} pairs "
            f"registered (saved {100 * m['saved_fraction']:.0f} %), true overlaps "
            f"kept {m['kept_overlaps']}/{m['true_overlaps']}"
        )
