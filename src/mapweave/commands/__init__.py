"""CLI commands, one module each; every module has ``register(app)``.

Modules here import only typer and the standard library at top level; heavy imports go inside
the command functions so ``mapweave --help`` stays instant. To add a command, add its module
to ``COMMAND_MODULES`` (the order is the order of ``--help``).

A command parses its options, calls one library function and prints. What the commands share
(``get_config``, the top-level options' state, a progress bar) is in :mod:`._common`; no command
imports :mod:`mapweave.cli`, and no library module or test imports a command module.
"""

from mapweave.commands import (
    agent,
    calibrate,
    config_cmd,
    demo,
    eval_cmd,
    fuse,
    info,
    landmarks,
    localize,
    map_cmd,
    odometry,
    perceive,
    register,
    report,
    segment,
    serve,
    simulate,
    train_detector,
    train_imageseg,
    train_seg,
    train_seg_data,
    ui,
)

# The order of --help: the main job first, then the stages in data-flow order, then tools.
COMMAND_MODULES = [
    demo,
    simulate,
    info,
    odometry,
    map_cmd,
    landmarks,
    fuse,
    serve,
    agent,
    register,
    localize,
    ui,
    train_seg,
    train_seg_data,
    train_imageseg,
    train_detector,
    eval_cmd,
    report,
    perceive,
    segment,
    calibrate,
    config_cmd,
]
