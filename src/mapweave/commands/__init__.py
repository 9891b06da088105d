"""CLI commands, one module each; every module has ``register(app)``.

Modules here import only typer and the standard library at top level; heavy imports go inside
the command functions so ``mapweave --help`` stays instant. To add a command, add its module
to ``COMMAND_MODULES`` (the order is the order of ``--help``).
"""

from mapweave.commands import (
    config_cmd,
    demo,
    eval_cmd,
    fuse,
    info,
    localize,
    map_cmd,
    odometry,
    perceive,
    register,
    report,
    simulate,
    train_seg,
    ui,
)

COMMAND_MODULES = [info, config_cmd, eval_cmd, perceive, report, simulate, odometry, map_cmd,
                   localize, ui, fuse, register, demo, train_seg]
