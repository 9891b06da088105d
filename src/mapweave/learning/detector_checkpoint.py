"""Resumable detector training: the torch state of a run, written after every epoch.

A checkpoint (format ``mapweave.detckpt``, a ``torch.save`` file) holds the model, optimiser
and learning-rate schedule states, the epochs done and planned, the per-epoch history, the
best epoch's validation mAP, number and model state, and the numpy and torch random states,
so ``mapweave train-detector --resume`` continues a cut run where it
stopped (the batches then differ from an uncut run only by the data-loader order already
drawn). Also the network width and input size, which a resumed run must match. Needs torch.
"""

from __future__ import annotations

import io
import logging
from pathlib import Path

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_write_bytes
from mapweave.io.versions import check_format_version

log = logging.getLogger(__name__)
FORMAT, FORMAT_VERSION = "mapweave.detckpt", 1


def save(path: str | Path, *, head, opt, sched, rng, epoch: int, epochs: int, history: list,
         best: tuple | None, config: dict) -> None:  # fmt: skip
    """Write the state of a run after ``epoch`` (1-based) of ``epochs`` to ``path``."""
    import torch

    state = dict(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        config=config,
        epoch=epoch,
        epochs=epochs,
        history=history,
        best=None if best is None else dict(map50=best[0], epoch=best[1], state=best[2]),
        model=head.state_dict(),
        opt=opt.state_dict(),
        sched=sched.state_dict(),
        numpy_rng=rng.bit_generator.state,
        torch_rng=torch.get_rng_state(),
    )
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def load(path: str | Path, config: dict) -> dict:
    """A checkpoint's state; raises InputError naming ``path`` when it is not one or was
    written for another network (``config``: width and input size must match)."""
    import torch

    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except (OSError, RuntimeError, EOFError) as e:
        raise InputError(f"cannot read the training checkpoint ({e})", path=path) from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise InputError(f"not a {FORMAT} checkpoint", path=path, field="format")
    check_format_version(state.get("format_version"), FORMAT_VERSION, path=path, what="checkpoint")
    for key, want in config.items():
        got = state["config"].get(key)
        if got != want:
            raise InputError(f"checkpoint has {key}={got}, this run {want}", path=path,
                             field=f"config.{key}")  # fmt: skip
    log.info("resuming %s after epoch %d of %d", path, state["epoch"], state["epochs"])
    return state
