"""``train-seg`` end to end: find sequences, split, load, train, export (no printing here).

:func:`train_from_datasets` is what ``mapweave train-seg`` calls (the plan, then
:func:`train_segmentation`); progress reaches the caller through callbacks (``on_plan(plan)``,
``on_load(n)``, ``on_step(epoch, batch, loss)``, ``on_epoch(record)``).
"""

from __future__ import annotations

import json
import logging
import shlex
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from mapweave.errors import InputError
from mapweave.labels import load_labelset
from mapweave.learning import require_torch
from mapweave.learning.dataset import (
    class_ids,
    count_frames,
    find_sequences,
    load_frames,
    split_sequences,
)
from mapweave.perception.range_projection import ProjectionSpec

log = logging.getLogger(__name__)


@dataclass
class Plan:
    """What will be trained on: sequences of each split, frame counts, label set."""

    train: list
    val: list
    labelset: object
    train_frames: int
    val_frames: int


def guess_labelset(seqs) -> str | None:
    """The label set named by a sequence's ``mapweave_export.json`` (the simulator's export)."""
    names = set()
    for s in seqs:
        meta = s.path / "mapweave_export.json"
        if meta.is_file():
            try:
                names.add(json.loads(meta.read_text()).get("labelset"))
            except (OSError, ValueError) as e:
                raise InputError(f"unreadable ({e})", path=meta) from e
    names.discard(None)
    if len(names) > 1:
        raise InputError(
            f"sequences carry different label sets {sorted(names)}; pass --labelset",
            field="labelset",
        )
    return names.pop() if names else None


def plan(datasets: Sequence[str | Path], val: Sequence[str] | None, labelset: str | None) -> Plan:
    seqs = find_sequences(datasets)
    train, valid = split_sequences(seqs, val)
    name = labelset or guess_labelset(seqs)
    if name is None:
        raise InputError(
            "no label set given and none recorded in the sequences; pass "
            "--labelset (garage8, cityscapes19, semantickitti or a YAML file)",
            field="labelset",
        )
    return Plan(train, valid, load_labelset(name), count_frames(train), count_frames(valid))


def train_segmentation(
    p: Plan,
    out: str | Path,
    opts,
    spec: ProjectionSpec,
    *,
    command: str,
    on_load: Callable[[int], None] | None = None,
    on_step=None,
    on_epoch=None,
) -> dict:
    """Train on ``p`` and export to ``out``; returns the metadata's training record."""
    from mapweave.learning.export import export_model
    from mapweave.learning.train import train

    t0 = time.perf_counter()
    ls = p.labelset
    ids = class_ids(ls)
    names = [ls.name_of(i) for i in ids]
    tr = load_frames(p.train, ls, spec, progress=on_load)
    va = load_frames(p.val, ls, spec, keep_points=True, progress=on_load)
    res = train(tr, va, len(ids), names, opts, on_step=on_step, on_epoch=on_epoch)
    best = res.best
    record = dict(
        train_sequences=[s.key for s in p.train],
        val_sequences=[s.key for s in p.val],
        train_frames=len(tr.inputs),
        val_frames=len(va.inputs),
        datasets=sorted({str(s.root) for s in p.train + p.val}),
        epochs=opts.epochs,
        batch_size=opts.batch_size,
        lr=opts.lr,
        seed=opts.seed,
        threads=opts.threads,
        history=res.history,
        val_miou=best.miou,
        val_iou={k: v for k, v in best.to_dict()["iou"].items() if k != "ignored"},
        seconds=round(time.perf_counter() - t0, 1),
        command=command,
    )
    export_model(
        res.model, out, spec, labelset=ls.name, class_ids=ids, class_names=names, training=record
    )
    return record


def seg_command(datasets: Sequence[str | Path], out: str | Path, val: Sequence[str] | None,
                labelset: str, spec: ProjectionSpec, opts) -> str:  # fmt: skip
    """The ``mapweave train-seg`` command line of a run, every option spelled out (recorded in
    the model's metadata)."""
    return shlex.join(
        [
            "mapweave",
            "train-seg",
            *map(str, datasets),
            "--out",
            str(out),
            "--epochs",
            str(opts.epochs),
            *sum((["--val", v] for v in val or []), []),
            "--labelset",
            labelset,
            "--width",
            str(opts.width),
            "--cols",
            str(spec.cols),
            "--rows",
            str(spec.rows),
            "--fov-up",
            str(spec.fov_up_deg),
            "--fov-down",
            str(spec.fov_down_deg),
            "--batch-size",
            str(opts.batch_size),
            "--lr",
            str(opts.lr),
            "--seed",
            str(opts.seed),
            "--threads",
            str(opts.threads),
        ]
    )


def train_from_datasets(
    datasets: Sequence[str | Path],
    out: str | Path,
    spec: ProjectionSpec,
    *,
    val: Sequence[str] | None,
    labelset: str | None,
    epochs: int,
    batch_size: int,
    lr: float,
    width: int,
    seed: int,
    threads: int,
    on_plan: Callable[[Plan], None] | None = None,
    on_load: Callable[[int], None] | None = None,
    on_step=None,
    on_epoch=None,
) -> dict:
    """Plan (the datasets' sequences and split: input errors before torch is asked for), then
    train and export; returns the metadata's training record."""
    p = plan(datasets, val, labelset)
    require_torch("train-seg")
    from mapweave.learning.train import TrainOptions

    if on_plan:
        on_plan(p)
    opts = TrainOptions(
        epochs=epochs, batch_size=batch_size, lr=lr, width=width, seed=seed, threads=threads
    )
    command = seg_command(datasets, out, val, p.labelset.name, spec, opts)
    return train_segmentation(
        p, out, opts, spec, command=command, on_load=on_load, on_step=on_step, on_epoch=on_epoch
    )
