"""``mapweave simulate``: a synthetic multi-agent mission as ROS 2 bags plus ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

QUICK = dict(duration=4.0, camera_width=320, camera_height=240)


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate)


def simulate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Mission folder to create.")],
    scenario: Annotated[
        str | None, typer.Option(help="urban-canyon (default) | sparse | garage | residential.")
    ] = None,
    agents: Annotated[int | None, typer.Option(help="Number of agents (default 3).")] = None,
    seed: Annotated[int | None, typer.Option(help="World and noise seed (default 0).")] = None,
    duration: Annotated[float | None, typer.Option(help="Seconds per agent (default 60).")] = None,
    lidar: Annotated[
        str | None, typer.Option(help="vlp16 | hdl64 | os1-64 | mid360 (default: the scenario's).")
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(help="Parallel processes (default: one per agent, at most 2 per core)."),
    ] = None,
    quick: Annotated[
        bool,
        typer.Option(
            "--quick", help="Short mission (4 s per agent, 320x240 camera) for smoke tests."
        ),
    ] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing folder.")] = False,
) -> None:
    """Simulate agents flying a synthetic world; write one ROS 2 bag (mcap) per agent and the
    ground truth (trajectories, origins, labels, markers, signs) beside them."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from mapweave.commands._common import get_config
    from mapweave.config import check_settings
    from mapweave.errors import InputError
    from mapweave.io.outputs import SIM_MISSION, check_output
    from mapweave.sim.mission import MissionSpec, simulate_mission

    check_settings("sim", agents=agents, seed=seed, duration=duration, workers=workers)
    if workers is not None and workers < 1:
        raise InputError(
            f"--workers must be at least 1, got {workers} (leave it out for one per agent)",
            field="--workers",
        )
    check_output(out, SIM_MISSION, overwrite=overwrite)  # before any work
    cfg = get_config().sim
    base = {
        **(QUICK if quick else {}),
        "scenario": scenario,
        "agents": agents,
        "seed": seed,
        "lidar": lidar,
        "workers": workers,
    }
    if duration is not None:
        base["duration"] = duration
    spec = MissionSpec.from_config(cfg, **base)
    console = Console(stderr=True)
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} sweeps"),
        TimeElapsedColumn(),
        console=console,
    ) as bar:
        tasks: list[int] = []

        def progress(done: list[int], total: int) -> None:
            if not tasks:
                tasks.extend(bar.add_task(f"agent {i}", total=total) for i in range(len(done)))
            for t, d in zip(tasks, done, strict=True):
                bar.update(t, completed=d)

        manifest = simulate_mission(spec, out, overwrite=overwrite, progress=progress)
    names = ", ".join(a["name"] for a in manifest["agents"])
    typer.echo(
        f"{out}: {manifest['scenario']} seed {manifest['seed']}, agents {names}, "
        f"{manifest['duration']:.1f} s each, simulated in {manifest['wall_time_s']:.1f} s"
    )
