"""Training of :class:`.model.RangeSegNet` (torch, CPU) with the shared loop :func:`.fit.fit`.

Loss: cross-entropy on pixels (each pixel = its nearest point), class weights ``1/sqrt(freq)``
normalised to mean 1, ignored pixels (empty, ignore ids) left out. AdamW with a one-cycle
learning-rate schedule. Augmentation per batch: a random yaw (a circular shift of the columns
with the x/y channels rotated to match, exact up to the column quantisation) and a random
left-right mirror (y -> -y, columns reversed; off by at most one column). Validation after each
epoch scores the *points* (pixel probabilities back-projected by
:func:`mapweave.perception.range_projection.backproject`) with
:func:`mapweave.eval.segmentation.evaluate`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from mapweave.eval.segmentation import SegmentationResult, evaluate
from mapweave.learning.dataset import IGNORE, Frames
from mapweave.learning.fit import Epoch, FitOptions, fit
from mapweave.learning.model import RangeSegNet
from mapweave.perception.range_projection import backproject

log = logging.getLogger(__name__)


@dataclass
class TrainOptions:
    epochs: int = 8
    batch_size: int = 8
    lr: float = 4e-3
    weight_decay: float = 1e-4
    width: int = 8
    seed: int = 0
    threads: int = 1


@dataclass
class TrainResult:
    model: RangeSegNet
    history: list[dict] = field(default_factory=list)  # per epoch: loss, miou, seconds
    best: SegmentationResult | None = None
    seconds: float = 0.0


def class_weights(targets: np.ndarray, num_classes: int) -> torch.Tensor:
    counts = np.bincount(targets[targets >= 0].ravel(), minlength=num_classes).astype(float)
    w = 1.0 / np.sqrt(np.maximum(counts, 1.0))
    w[counts == 0] = 0.0
    return torch.tensor(w / w[w > 0].mean(), dtype=torch.float32)


def augment(
    x: torch.Tensor, y: torch.Tensor, rng: np.random.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random yaw + mirror of a batch (B, 6, H, W) / (B, H, W)."""
    W = x.shape[-1]
    k = int(rng.integers(W))
    theta = -2.0 * math.pi * k / W  # columns grow clockwise: +k columns = -k steps of yaw
    x, y = torch.roll(x, k, dims=-1), torch.roll(y, k, dims=-1)
    c, s = math.cos(theta), math.sin(theta)
    px, py = x[:, 1].clone(), x[:, 2].clone()
    x[:, 1], x[:, 2] = c * px - s * py, s * px + c * py
    if rng.random() < 0.5:
        x, y = torch.flip(x, dims=[-1]), torch.flip(y, dims=[-1])
        x[:, 2] = -x[:, 2]
    return x, y


def predict_pixels(model: RangeSegNet, inputs: np.ndarray, batch: int = 8) -> np.ndarray:
    """Softmax probabilities (F, C, H, W) of projected frames."""
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(inputs), batch):
            out.append(F.softmax(model(torch.from_numpy(inputs[i : i + batch])), 1).numpy())
    return np.concatenate(out)


def validate(model: RangeSegNet, frames: Frames, class_names: list[str]) -> SegmentationResult:
    """Point-level scores on frames loaded with ``keep_points``."""
    C = model.num_classes
    probs = predict_pixels(model, frames.inputs)
    gts, preds = [], []
    for p, fp in zip(probs, frames.points, strict=True):
        preds.append(backproject(p, fp["proj"]).argmax(1))
        gts.append(np.where(fp["labels"] == IGNORE, C, fp["labels"]))
    return evaluate(
        np.concatenate(gts),
        np.concatenate(preds),
        C + 1,
        ignore=[C],
        class_names=[*class_names, "ignored"],
    )


def train(
    train_frames: Frames,
    val_frames: Frames,
    num_classes: int,
    class_names: list[str],
    opts: TrainOptions,
    *,
    on_step: Callable[[int, int, float], None] | None = None,
    on_epoch: Callable[[dict], None] | None = None,
    init: RangeSegNet | None = None,
) -> TrainResult:
    """Train, validate each epoch, return the epoch with the best validation mIoU. ``init``:
    a model to fine-tune (its batch norms kept frozen), else a fresh one of ``opts.width``."""
    torch.set_num_threads(opts.threads)
    torch.manual_seed(opts.seed)
    rng = np.random.default_rng(opts.seed)
    channels = train_frames.inputs.shape[1]
    model = RangeSegNet(num_classes, channels, width=opts.width) if init is None else init
    weights = class_weights(train_frames.targets, num_classes)

    def batch(idx: np.ndarray, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.from_numpy(train_frames.inputs[idx])
        y = torch.from_numpy(train_frames.targets[idx])
        return augment(x, y, rng)

    def loss(xy: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, float]:
        value = F.cross_entropy(model(xy[0]), xy[1], weight=weights, ignore_index=IGNORE)
        return value, value.item()

    def score() -> tuple[float, SegmentationResult]:
        s = validate(model, val_frames, class_names)
        return s.miou, s

    def record(e: Epoch) -> dict:
        return dict(epoch=e.number, loss=float(np.mean(e.steps)), miou=e.metric, seconds=e.seconds)

    fit_opts = FitOptions(opts.epochs, opts.batch_size, opts.lr, opts.weight_decay, 0.15,
                          frozen_norm=init is not None)  # fmt: skip
    res = fit(model, len(train_frames.inputs), batch, loss, score, record, fit_opts, rng,
              on_step=on_step, on_epoch=on_epoch)  # fmt: skip
    return TrainResult(model, res.history, res.best.scores, res.seconds)
