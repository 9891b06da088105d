"""``mapweave train-seg-data SCENARIO OUT``: labelled simulator LiDAR scans for ``train-seg``.

Simulates ``--agents`` flights of each ``--seed``'s scene (LiDAR only, every ``--stride``-th
sweep, the world's class of each point; ``--randomize``: domain-randomized ground drives,
:mod:`mapweave.learning.simrandom`) into ``OUT/sequences/NN`` in the SemanticKITTI layout
(the training data of the shipped LiDAR segmenters; see docs/learning.md), plus
``OUT/mapweave_simdata.json`` naming each sequence's scenario, seed and agent. numpy only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

SEEDS = (1, 2, 3, 4, 5)  # the shipped models' training seeds (11: bench, 23: tests held out)


def register(app: typer.Typer) -> None:
    app.command("train-seg-data")(train_seg_data)


def train_seg_data(
    scenario: Annotated[str, typer.Argument(help="garage | urban-canyon | sparse | residential.")],
    out: Annotated[Path, typer.Argument(help="Dataset folder to create.")],
    seed: Annotated[
        list[int] | None,
        typer.Option(min=0, help="Scene seed; repeat for several (default 1 2 3 4 5)."),
    ] = None,
    agents: Annotated[int, typer.Option(min=1, max=64, help="Agents (sequences) per seed.")] = 3,
    duration: Annotated[
        float, typer.Option(min=0.5, max=3600.0, help="Seconds per flight.")
    ] = 20.0,
    stride: Annotated[int, typer.Option(min=1, max=1000, help="Keep every n-th sweep.")] = 4,
    lidar: Annotated[str, typer.Option(help="vlp16 | hdl64 | os1-64 | mid360.")] = "vlp16",
    overwrite: Annotated[bool, typer.Option(help="Replace the sequences of OUT.")] = False,
    randomize: Annotated[
        bool,
        typer.Option(
            help="Domain randomization for real scanners: instead of the agents' flights, "
            "duration*rate/stride sweeps per sequence from a car on the scene's streets "
            "(residential, urban-canyon) with random mounting height/tilt, noise, dropout, "
            "beam calibration and remission model (docs/learning.md)."
        ),
    ] = False,
    foliage_depth: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=3.0,
            help="With --randomize: returns from foliage lie up to this mean depth (m, "
            "exponential, drawn per sweep in [0, VALUE]) inside the crown (0: on its hull).",
        ),
    ] = 0.0,
    mount_height: Annotated[
        tuple[float, float],
        typer.Option(
            min=0.2,
            max=10.0,
            help="With --randomize: the LiDAR's height above the road is drawn uniformly in "
            "[LO, HI] m per sweep (a car-mounted HDL-64E: 1.6 1.95; KITTI's is 1.73).",
        ),
    ] = (1.4, 2.1),
) -> None:
    """Simulate labelled LiDAR training sequences; print the sequence table."""
    from mapweave.errors import InputError
    from mapweave.io.outputs import FOLDER, check_output
    from mapweave.learning.simdata import write_dataset
    from mapweave.learning.simrandom import Randomization
    from mapweave.sim.lidar import lidar_model
    from mapweave.sim.scenarios import SCENARIOS

    if scenario not in SCENARIOS:
        raise InputError(
            f"unknown scenario {scenario!r} (known: {', '.join(SCENARIOS)})", field="scenario"
        )
    lidar_model(lidar)  # an unknown name is refused here, before any work
    lo, hi = (float(v) for v in mount_height)
    if lo > hi:
        raise InputError(
            f"--mount-height {lo} {hi}: expected LO <= HI (m above the road)",
            field="--mount-height",
        )
    if out.exists() and not (overwrite and out.is_dir()):
        check_output(out, FOLDER)  # a file, or a folder without --overwrite: before any work
    table = write_dataset(
        out,
        scenario,
        list(seed or SEEDS),
        agents=agents,
        duration=duration,
        stride=stride,
        lidar=lidar,
        overwrite=overwrite,
        randomize=Randomization(foliage_depth=(0.0, foliage_depth), height=(lo, hi))
        if randomize
        else None,
    )
    for row in table:
        typer.echo(
            f"{out}/sequences/{row['sequence']}: {row['scenario']} seed {row['seed']} "
            f"agent {row['agent']}, {row['frames']} scans ({row['labelset']})"
        )
