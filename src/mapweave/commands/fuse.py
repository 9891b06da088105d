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

The work is :func:`mapweave.report.mission_run.run_fuse`; this module parses and prints.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from mapweave.eval.mission import MissionEvaluation


class Scheduler(StrEnum):
    LOCAL = "local"
    DASK = "dask"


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
    scheduler: Annotated[
        Scheduler,
        typer.Option(
            "--scheduler",
            help="Where voxel fusion runs: 'local' (this process) or 'dask' (tile by tile on a "
            "dask cluster; needs the cluster extra; same map). docs/dask.md.",
        ),
    ] = Scheduler.LOCAL,
    address: Annotated[
        str | None,
        typer.Option(
            "--address",
            help="With --scheduler dask: the scheduler, e.g. tcp://host:8786 (default: a "
            "LocalCluster of one worker process per core on this machine).",
        ),
    ] = None,
) -> None:
    """Match, register, optimise and EM-fuse the sessions' maps into one global map."""
    from mapweave.commands._common import (
        get_config,
        mission_semantics,
        print_semantics,
        progress_bar,
    )
    from mapweave.io.outputs import RUN, check_output
    from mapweave.report.mission_run import run_fuse

    if address and scheduler is Scheduler.LOCAL:
        raise typer.BadParameter("needs --scheduler dask", param_hint="--address")
    check_output(out, RUN, inputs=sessions, overwrite=overwrite, update=update)
    cfg = get_config()
    with progress_bar() as prog:
        run = run_fuse(
            out,
            sessions,
            cfg,
            update=update,
            overwrite=overwrite,
            progress=prog,
            scheduler=scheduler.value,
            address=address,
        )
    print_table(run.result, run.evaluation)
    print_semantics(mission_semantics(run.result))  # oracle banner (issue 16)
    typer.echo(f"wrote {out}")


def print_table(res, ev: MissionEvaluation) -> None:
    """The fusion table of a mission (one row per agent), its edge errors and matching."""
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
    rows = {r["agent"]: r for r in ev.agents or []}
    ratio = ev.exchange.get("per_agent_ratio", {})
    for a in res.agents:
        r = rows.get(a.agent, {})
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
    ed = ev.edges or {}
    if "true_t_err_median_m" in ed:
        Console().print(
            f"inter-agent edges: {ed['accepted']} accepted, {ed['false']} false; true ones "
            f"off by {ed['true_t_err_median_m']:.4f} m median ({ed['true_t_err_max_m']:.4f} max),"
            f" {ed['true_r_err_median_deg']:.3f} deg ({ed['true_r_err_max_deg']:.3f} max);"
            f" {ed['refined']} refined on submaps"
        )
    for m in ev.matching:
        by = m.get("candidates_by") or {}
        src = ", ".join(f"{n} {k}" for k, n in by.items() if n)
        kept = (
            f", true overlaps kept {m['kept_overlaps']}/{m['true_overlaps']}"
            if m.get("true_overlaps") is not None
            else ""
        )
        Console().print(
            f"{m['a']}-{m['b']}: {m['candidates']} candidates of {m['exhaustive']} pairs"
            f" ({src or 'none'}; saved {100 * m['saved_fraction']:.0f} %), "
            f"{m.get('registered', 0)} registered, {m.get('accepted', 0)} accepted, "
            f"{m.get('verified', 0)} verified{kept}"
        )
    for agent, why in (ev.unanchored_why or {}).items():
        Console().print(f"{agent} unanchored: {why}")
