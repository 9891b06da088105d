"""``mapweave demo``: simulate the 3-UAV urban-canyon mission, map each agent, fuse, report.

Default: the scenario's own three routes (``--duration`` seconds each, 640x480 camera, JPEG in
the bags, landmarks on: docs/landmarks.md "In the demo"). Their
take-off points are 70+ m apart; uav2 meets uav0 on 2ND AVE and uav1 on MAIN ST after ~25 s
of flight, so much shorter missions have no overlap; ``--quick`` therefore flies short routes
in one street instead (:data:`mapweave.sim.routes.QUICK_ROUTES`: take-offs 12 m apart, towards
each other, 4 s).

Evaluation against the simulator's ground truth (files the pipeline never reads: world poses,
the world's primitives, marker positions): per-agent ATE of odometry and of the fused
global-frame trajectories after one common SE(3) alignment, relative agent transform errors,
voxel label accuracy on the overlap before/after fusion (overlap = voxels occupied in two or
more agents' maps; true class = class of the nearest world surface to the voxel centre, at
most ``label_samples`` overlap voxels: sampled), also restricted to the co-labelled overlap
(voxels two or more agents' cameras labelled: the only ones fusion can change), and
marker pair distances measured in the fused keyframe clouds (eval.markers).

The work is :func:`mapweave.report.mission_run.run_demo` (evaluation:
:mod:`mapweave.eval.mission`, :mod:`mapweave.sim.truth`); this module parses and prints.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from mapweave.eval.mission import MissionEvaluation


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
    live: Annotated[
        bool,
        typer.Option(
            "--live",
            help="Each agent a separate process streaming to a local mapweave serve "
            "(loopback); checks the result against an offline fuse (docs/live.md).",
        ),
    ] = False,
    budget: Annotated[
        str, typer.Option("--budget", help="With --live: each agent's byte budget.")
    ] = "20kB/s",
    image_seg: Annotated[
        str | None,
        typer.Option(
            "--image-seg",
            help="Camera segmentation: auto (default: the shipped urban segmenter) | urban | "
            "MODEL.onnx | labels (ground truth label images: an oracle, said in every output).",
        ),
    ] = None,
    point_seg: Annotated[
        str | None,
        typer.Option(
            "--point-seg",
            help="LiDAR segmentation: onnx (default: the shipped model that fits the scan) | "
            "labels (ground truth: an oracle, said in every output) | none.",
        ),
    ] = None,
) -> None:
    """Simulate, map every agent, fuse, evaluate against ground truth, write the HTML report."""
    from mapweave.commands._common import (
        get_config,
        image_seg_overrides,
        mission_semantics,
        point_seg_overrides,
        print_semantics,
        progress_bar,
    )
    from mapweave.commands.fuse import print_table
    from mapweave.config import check_settings
    from mapweave.io.outputs import RUN, check_output
    from mapweave.report.mission_run import demo_overrides, run_demo

    check_settings("sim", agents=agents, seed=seed, duration=duration)  # before any work
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    out = out or Path("runs") / f"demo-{stamp}"
    check_output(out, RUN, overwrite=overwrite)  # before any work
    overrides = demo_overrides(quick)
    overrides.update(point_seg_overrides(point_seg, None))
    overrides.update(image_seg_overrides(image_seg, None))
    cfg = get_config(overrides)
    if live:  # the live path: serve + one agent process each (mapweave.live.demo)
        from mapweave.live.demo import print_live, run_live_demo

        kw = dict(quick=quick, seed=seed, agents=agents, duration=duration, budget=budget)
        return print_live(run_live_demo(out, cfg, **kw, echo=typer.echo), typer.echo)
    with progress_bar() as prog:
        run = run_demo(
            out,
            cfg,
            quick=quick,
            seed=seed,
            agents=agents,
            duration=duration,
            overwrite=overwrite,
            progress=prog,
        )
    print_table(run.result, run.evaluation)
    _print_maps(run.evaluation)
    print_semantics(mission_semantics(run.result))
    typer.echo(f"report: {run.report}")
    typer.echo(f"demo took {run.evaluation.wall_s:.1f} s")


def _print_maps(ev: MissionEvaluation) -> None:
    """The label accuracy tables (overlap, co-labelled overlap) and the marker errors."""
    from rich.console import Console
    from rich.table import Table

    lab = ev.labels or {}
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
    mk = ev.markers or {}
    if "summary" in mk:
        Console().print(f"markers: {mk['matched']} matched, pair errors {mk['summary']}")
