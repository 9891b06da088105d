"""The one training loop of the three networks (range-image and image segmenters, detector).

:func:`fit` trains for ``epochs`` passes over shuffled mini-batches with AdamW and a one-cycle
learning rate, validates after every epoch and ends with the state of the epoch whose
validation metric was best (strictly better than the best before it, so the first of equal
epochs wins). What differs between the tasks comes in as functions:

- ``batch(idx, rng)``: the training batch of sample indices ``idx`` (augmentation included);
- ``loss(batch)``: the loss tensor and what to keep of it per step (a float, a list of parts);
- ``validate()``: ``(metric, scores)`` after an epoch (the model is put in eval mode there);
- ``record(epoch)``: the history row of an :class:`Epoch`.

A cut run continues from a :class:`Resume` (the detector's checkpoints,
:mod:`.detector_checkpoint`; ``after_epoch`` is where a trainer writes them). The random
generator ``rng`` is drawn from in a fixed order (the epoch's permutation, then each batch),
so a seeded run repeats. Needs torch (the ``learn`` extra).
"""

from __future__ import annotations

import copy
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

log = logging.getLogger(__name__)


@dataclass
class FitOptions:
    """Epochs, batch size, peak learning rate, AdamW weight decay, the one-cycle schedule's
    warm-up share ``pct_start``; ``drop_last`` leaves out an epoch's last partial batch;
    ``frozen_norm`` keeps every batch norm in eval mode while training (its scale and shift
    still learn, its statistics stay: fine-tuning from an exported model, whose statistics
    are folded into the convolutions, :func:`mapweave.learning.export.load_onnx_weights`)."""

    epochs: int
    batch_size: int
    lr: float
    weight_decay: float = 1e-4
    pct_start: float = 0.15
    drop_last: bool = False
    frozen_norm: bool = False

    def steps_per_epoch(self, n: int) -> int:
        return n // self.batch_size if self.drop_last else math.ceil(n / self.batch_size)


@dataclass
class Epoch:
    """What one epoch gave: its number (1-based), the ``loss`` records of its steps, its wall
    time (training and validation) and ``validate()``'s metric and scores."""

    number: int
    steps: list
    seconds: float
    metric: float
    scores: Any


@dataclass
class Best:
    """The best epoch so far: its metric, number, the kept module's state and its scores
    (None when it was found before a resume)."""

    metric: float
    epoch: int
    state: dict
    scores: Any = None


@dataclass
class Resume:
    """A run to continue: epochs done, history, best epoch, and the optimiser and schedule
    states (None: a fresh schedule over the remaining epochs, when other epochs are planned)."""

    done: int
    history: list[dict]
    best: Best | None
    opt_state: dict | None = None
    sched_state: dict | None = None


@dataclass
class FitResult:
    history: list[dict]
    best: Best
    seconds: float


def fit(
    model: nn.Module,
    n: int,
    batch: Callable[[np.ndarray, np.random.Generator], Any],
    loss: Callable[[Any], tuple[torch.Tensor, Any]],
    validate: Callable[[], tuple[float, Any]],
    record: Callable[[Epoch], dict],
    opts: FitOptions,
    rng: np.random.Generator,
    *,
    keep: nn.Module | None = None,
    resume: Resume | None = None,
    on_step: Callable[[int, int, Any], None] | None = None,
    on_epoch: Callable[[dict], None] | None = None,
    on_best: Callable[[list[dict], Any], None] | None = None,
    after_epoch: Callable[..., None] | None = None,
) -> FitResult:
    """Train ``model``'s parameters on ``n`` samples; returns the history and the best epoch,
    whose state is loaded into ``keep`` (default ``model``; a wrapper such as the detector's
    decoding head) and left in eval mode.

    Callbacks: ``on_step(epoch_index, step, loss record)`` (0-based epoch, 1-based step),
    ``on_epoch(row)``, ``on_best(history, scores)`` when the metric improves, and
    ``after_epoch(number, history, best, optimiser, schedule)`` last in every epoch."""
    keep = model if keep is None else keep
    done = 0 if resume is None else resume.done
    history = [] if resume is None else resume.history
    best = None if resume is None else resume.best
    optim = torch.optim.AdamW(model.parameters(), lr=opts.lr, weight_decay=opts.weight_decay)
    total = max(opts.epochs - done, 1) * opts.steps_per_epoch(n)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        optim, opts.lr, total_steps=total, pct_start=opts.pct_start
    )
    if resume is not None and resume.opt_state is not None:
        optim.load_state_dict(resume.opt_state)
        sched.load_state_dict(resume.sched_state)
    end = n - opts.batch_size + 1 if opts.drop_last else n
    t_start = time.perf_counter()
    for e in range(done, opts.epochs):
        # 1. one pass over the shuffled training samples
        t0, steps = time.perf_counter(), []
        model.train()
        if opts.frozen_norm:
            for m in model.modules():
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.eval()
        order = rng.permutation(n)
        for b, start in enumerate(range(0, end, opts.batch_size)):
            value, kept = loss(batch(order[start : start + opts.batch_size], rng))
            optim.zero_grad()
            value.backward()
            optim.step()
            sched.step()
            steps.append(kept)
            if on_step:
                on_step(e, b + 1, kept)
        # 2. validation, the history row
        metric, scores = validate()
        row = record(Epoch(e + 1, steps, time.perf_counter() - t0, metric, scores))
        history.append(row)
        # 3. keep the best epoch's state
        if best is None or metric > best.metric:
            best = Best(metric, e + 1, copy.deepcopy(keep.state_dict()), scores)
            if on_best:
                on_best(history, scores)
        log.info("epoch %d/%d: %s", e + 1, opts.epochs, json.dumps(row, default=str))
        if on_epoch:
            on_epoch(row)
        if after_epoch:
            after_epoch(e + 1, history, best, optim, sched)
    keep.load_state_dict(best.state)
    keep.eval()
    return FitResult(history, best, time.perf_counter() - t_start)
