"""``mapweave demo``: simulate the 3-UAV urban-canyon mission, map each agent, fuse, report.

Default: the scenario's own three routes (``--duration`` seconds each, 320x240 camera). Their
take-off points are 70+ m apart; uav2 meets uav0 on 2ND AVE and uav1 on MAIN ST after ~25 s
of flight, so much shorter missions have no overlap; ``--quick`` therefore flies short routes
in one street instead (:data:`QUICK_ROUTES`: take-offs 12 m apart, towards each other, 4 s).

Evaluation against the simulator's ground truth (files the pipeline never reads: world poses,
the world's primitives, marker positions): per-agent ATE of odometry and of the fused
global-frame trajectories after one common SE(3) alignment, relative agent transform errors,
voxel label accuracy on the overlap before/after fusion (overlap = voxels occupied in two or
more agents' maps; true class = class of the nearest world surface to the voxel centre, at
most ``label_samples`` overlap voxels: sampled), also restricted to the co-labelled overlap
(voxels two or more agents' cameras labelled: the only ones fusion can change), and
marker pair distances measured in the fused keyframe clouds (eval.markers).
"""

from __future__ import annotations

import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated

import typer

QUICK_ROUTES = [
    [(0, 0, 0.2), (0, 0, 4), (14, 0, 5)],
    [(12, -2, 0.2), (12, -2, 4), (0, -2, 5)],
    [(6, 2, 0.2), (6, 2, 4), (-4, 2, 5)],
]


def register(app: typer.Typer) -> None:
    app.command("demo")(demo_command)


def demo_command(
    quick: Annotated[bool, typer.Option("--quick", help="Short routes, 4 s per agent.")] = False,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Run folder (default ./runs/demo-<timestamp>)."),
    ] = None,
    seed: Annotated[int, typer.Option(help="World and noise seed.")] = 0,
    agents: Annotated[int, typer.Option(help="Number of UAVs.")] = 3,
    duration: Annotated[float, typer.Option(help="Seconds per agent (default mission).")] = 40.0,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace an existing run folder of a demo/fuse.")
    ] = False,
) -> None:
    """Simulate, map every agent, fuse, evaluate against ground truth, write the HTML report."""
    from mapweave.commands._common import get_config
    from mapweave.commands.fuse import evaluate, print_table, progress_bar, write_run
    from mapweave.config import check_settings
    from mapweave.io.outputs import RUN, check_output
    from mapweave.pipeline.mission import MissionPipeline

    check_settings("sim", agents=agents, seed=seed, duration=duration)  # before any work
    t0 = time.perf_counter()
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    out = out or Path("runs") / f"demo-{stamp}"
    check_output(out, RUN, overwrite=overwrite)  # before any work
    cfg = get_config(demo_overrides(quick))
    work = fresh_work_folder(out)
    mission = work / "mission"
    with progress_bar() as prog:
        simulate(mission, quick=quick, seed=seed, agents=agents, duration=duration, progress=prog)
        bags = sorted(mission.glob("*/bag"))
        pipe = MissionPipeline(cfg)
        res = pipe.run_mission(bags, work / "sessions", progress=prog)
    metrics = evaluate(res)
    metrics.update(ground_truth_maps(res, mission))
    metrics["wall_s"] = time.perf_counter() - t0
    write_run(out, res, metrics, name=out.name, overwrite=overwrite)
    print_table(res, metrics)
    _print_maps(metrics)
    from mapweave.report.render import write_report

    html = write_report(out)
    typer.echo(f"report: {html}")
    typer.echo(f"demo took {metrics['wall_s']:.1f} s")


def demo_overrides(quick: bool) -> dict:
    """The demo's config overrides (applied after a ``--config`` file; ``MAPWEAVE__*``
    variables still override them): perception off (OCR / detection landmarks cost seconds
    per keyframe on 2 cores); every scan between keyframes labels the voxels of its
    keyframe's submap (``pipeline.label_every: 1``: the simulator's label images cost ~3 ms
    a scan, and with one labelled view per voxel and agent two agents that disagree tie at
    the camera's fixed confidence, which fusion cannot resolve); for ``--quick`` keyframes by
    time as well (its 4 s flights cover a few metres)."""
    out: dict = {"pipeline": {"perception": False, "label_every": 1}}
    if quick:
        out["sync"] = {"keyframe_interval": 1.0}
    return out


def fresh_work_folder(out: Path) -> Path:
    """The demo's scratch folder ``.NAME.work`` beside ``out``, new and empty but for its
    marker: the simulated mission and the agents' sessions go there and stay after the run
    (the run folder's ``mission.json`` names the sessions, for ``fuse --update``). One left by
    an earlier demo of the same ``out`` is removed first (with a warning when ``out`` does not
    exist: that demo was interrupted); a folder of that name the demo did not make is an
    InputError (:func:`mapweave.io.outputs.check_replaceable`)."""
    import logging
    import shutil

    from mapweave.errors import InputError
    from mapweave.io.atomic import write_marker
    from mapweave.io.outputs import DEMO_WORK, check_replaceable

    work = out.parent / f".{out.name}.work"
    if work.exists():
        if not work.is_dir():
            raise InputError("demo work path exists and is not a folder", path=work)
        check_replaceable(work, DEMO_WORK)
        if not out.exists():
            logging.getLogger(__name__).warning("removed %s, left by an interrupted demo", work)
        shutil.rmtree(work)
    work.mkdir(parents=True)
    write_marker(work, DEMO_WORK)
    return work


def simulate(
    folder: Path, *, quick: bool, seed: int, agents: int, duration: float, progress=None
) -> None:
    """The mission folder ``folder`` (new): the default scenario, or the quick routes (same
    layout)."""
    if not quick:
        from mapweave.sim.mission import MissionSpec, simulate_mission

        spec = MissionSpec(
            agents=agents, seed=seed, duration=duration, camera_width=320, camera_height=240
        )

        def prog(done, total):
            if progress:
                progress("simulate", sum(done), total * len(done))

        simulate_mission(spec, folder, progress=prog)
        return
    simulate_routes(folder, QUICK_ROUTES[:agents], 4.0, seed, progress)


def simulate_routes(folder: Path, routes, duration: float, seed: int = 0, progress=None) -> Path:
    """A mission folder (``mapweave simulate``'s layout) of custom routes in the urban canyon."""
    import json

    import numpy as np

    from mapweave.io.atomic import atomic_dir, atomic_write_text
    from mapweave.io.outputs import SIM_MISSION
    from mapweave.io.ros2_writer import Ros2BagWriter
    from mapweave.sim.agent import AgentRecorder
    from mapweave.sim.mission import T0, MissionSpec, _write_world_files, sensors_for
    from mapweave.sim.scenarios import build_scene
    from mapweave.sim.trajectory import SplineTrajectory

    spec = MissionSpec(
        duration=duration, camera_width=320, camera_height=240, agents=len(routes), seed=seed
    )
    scene = build_scene("urban-canyon", seed)
    names = [f"uav{i}" for i in range(len(routes))]
    with atomic_dir(folder, kind=SIM_MISSION) as tmp:
        for i, (name, wp) in enumerate(zip(names, routes, strict=True)):
            traj = SplineTrajectory.from_route(np.array(wp, float), 3.0, duration)
            sensors = sensors_for(scene, spec)
            rec = AgentRecorder(scene.world, traj, sensors, seed=seed, index=i, t0=T0)
            with Ros2BagWriter(tmp / name / "bag", storage="mcap") as bag:
                gt = rec.record(bag, None)
            rec.write_ground_truth(tmp / name, gt)
            if progress:
                progress("simulate", i + 1, len(routes))
        _write_world_files(tmp, scene)
        atomic_write_text(
            tmp / "mission.json",
            json.dumps(
                {
                    "format_version": 1,
                    "kind": "mapweave-sim-mission",
                    "scenario": "urban-canyon",
                    "seed": seed,
                    "agents": [{"name": n, "bag": f"{n}/bag"} for n in names],
                }
            ),
        )
    return folder


# --------------------------------------------------------------------- ground-truth checks
def ground_truth_maps(res, mission: Path, label_samples: int = 20000) -> dict:
    """Label accuracy on the overlap and marker pair distances (see the module docstring)."""
    import json

    from mapweave.pipeline.mission import world_ground_truth
    from mapweave.sim.scenarios import build_scene

    doc = json.loads((mission / "mission.json").read_text())
    world = build_scene(doc.get("scenario", "urban-canyon"), int(doc.get("seed", 0))).world
    gts = {a.agent: world_ground_truth(a) for a in res.agents}
    T_wg = gts[res.agents[0].agent].poses[0] @ __import__("numpy").linalg.inv(
        res.T_global_origin[res.agents[0].agent]
    )
    out = {"labels": _label_accuracy(res, world, T_wg, label_samples)}
    out["markers"] = _markers(res, mission, T_wg)
    return out


def _label_accuracy(res, world, T_wg, n_max: int) -> dict:
    import numpy as np

    from mapweave.eval.fusion import fusion_stats
    from mapweave.fusion.lattice import cell_index, encode
    from mapweave.fusion.messages import PROB_STEP
    from mapweave.geometry import transform_points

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
    truth, dist = nearest_surface_class(world, transform_points(T_wg, g.centers[overlap]))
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


def nearest_surface_class(world, points):
    """(class id, distance) of the nearest world primitive to each point (brute force)."""
    import numpy as np

    from mapweave.sim import raycast

    a = world.finalize()
    kinds, params, classes = a["kinds"], a["params"], a["classes"]
    best = np.full(len(points), np.inf)
    cls = np.full(len(points), -1, np.int64)
    fns = (
        (0, raycast._dist_box),
        (1, raycast._dist_cylinder),
        (2, raycast._dist_sphere),
        (3, raycast._dist_quad),
    )
    for s in range(0, len(points), 1024):
        p = points[s : s + 1024, None, :]
        for kind, fn in fns:
            ids = np.flatnonzero(kinds == kind)
            if not len(ids):
                continue
            d = fn(p, params[ids][None])
            j = d.argmin(axis=1)
            dj = d[np.arange(len(j)), j]
            better = dj < best[s : s + 1024]
            best[s : s + 1024][better] = dj[better]
            cls[s : s + 1024][better] = classes[ids[j[better]]]
    return cls, best


def _markers(res, mission: Path, T_wg, threshold: float = 185.0) -> dict:
    """Markers detected in the keyframe clouds placed by the fused poses; pair errors."""
    import json

    import numpy as np

    from mapweave.errors import MapweaveError
    from mapweave.eval.markers import detect_markers, match_markers, pair_errors, summarize
    from mapweave.geometry import inv, transform_points

    pts, inten = [], []
    for a in res.agents:
        if a.agent in res.unanchored:
            continue
        for k, T in res.keyframe_poses(a.agent).items():
            p, i = a.cloud(k)
            pts.append(transform_points(T, p))
            inten.append(i)
    doc = json.loads((mission / "markers.json").read_text())
    known = {
        m["name"]: transform_points(inv(T_wg), np.array([m["position"]]))[0] for m in doc["markers"]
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
        for p in doc["pair_distances"]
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


def _print_maps(metrics: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    lab = metrics.get("labels", {})
    for key, what in (("per_agent", "overlap"), ("per_agent_co_labelled", "co-labelled overlap")):
        t = Table(
            title=f"voxel labels on the {what} ({lab.get('evaluated', 0)} voxels evaluated)",
            caption="strengthened / weakened: right before and after, probability up / down "
            "by more than the messages' 1/255 quantisation step",
        )
        for c in ("agent", "voxels", "accuracy local", "accuracy fused", "corrected"):
            t.add_column(c)
        for c in ("strengthened", "broken", "weakened"):
            t.add_column(c)
        for r in lab.get(key, []):
            t.add_row(
                r["agent"],
                str(r["voxels"]),
                f"{r['accuracy_before']:.3f}",
                f"{r['accuracy_after']:.3f}",
                *(str(r[k]) for k in ("corrected", "strengthened", "broken", "weakened")),
            )
        Console().print(t)
    mk = metrics.get("markers", {})
    if "summary" in mk:
        Console().print(f"markers: {mk['matched']} matched, pair errors {mk['summary']}")
