"""Training and ONNX export of :class:`.model.ImageSegNet` (torch, CPU).

The loop is :func:`.fit.fit`. Loss: pixel cross-entropy with class weights ``1/sqrt(freq)``
(:func:`.train.class_weights`), pixels of ignored ids left out. AdamW with a one-cycle schedule.
Each sample is a random ``crop`` of a training frame (full frames cost ~3x more per step on CPU;
the network is fully convolutional, so it runs on whole frames afterwards), mirrored left-right
with probability 1/2 and photometrically jittered (a gain in [0.6, 1.4] and a gamma in [0.75,
1.33] on the [0, 1] image, like the simulator's auto-exposure swings). Validation after each
epoch scores whole validation frames with :func:`mapweave.eval.segmentation.evaluate`; the epoch
with the best mIoU is kept.

Export: the graph includes the softmax: input ``image`` (B, 3, H, W) float32, RGB in [0, 1]
minus ``mean`` over ``std`` (per channel, from the training images, in the metadata), output
``probs`` (B, C, H, W). The metadata ``<model>.json`` (format ``mapweave.imagesegmodel``)
names the label set, the label-set id and name of each output channel, the input size and
normalisation and the training record. Both files are written atomically.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mapweave.eval.segmentation import SegmentationResult, evaluate
from mapweave.io.atomic import atomic_write_bytes, atomic_write_text
from mapweave.learning.dataset import IGNORE
from mapweave.learning.export import OPSET, _WithSoftmax
from mapweave.learning.fit import Epoch, FitOptions, fit
from mapweave.learning.model import ImageSegNet
from mapweave.learning.train import class_weights

log = logging.getLogger(__name__)
FORMAT = "mapweave.imagesegmodel"
FORMAT_VERSION = 1


@dataclass
class ImageTrainOptions:
    epochs: int = 8
    batch_size: int = 16
    crop: tuple[int, int] = (128, 128)  # (h, w)
    lr: float = 4e-3
    weight_decay: float = 1e-4
    width: int = 16
    seed: int = 0
    threads: int = 2


@dataclass
class ImageTrainResult:
    model: ImageSegNet
    mean: np.ndarray
    std: np.ndarray
    history: list[dict] = field(default_factory=list)  # per epoch: loss, miou, seconds
    best: SegmentationResult | None = None
    seconds: float = 0.0


def normalise(images: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """(F, h, w, 3) uint8 -> (F, 3, h, w) float32 network input."""
    x = images.astype(np.float32) / 255.0
    return np.ascontiguousarray(((x - mean) / std).transpose(0, 3, 1, 2))


def _batch(images, targets, idx, crop, rng) -> tuple[torch.Tensor, torch.Tensor]:
    """Random crops, mirrors and exposure jitter of frames ``idx`` -> (B, 3, h, w) in [0, 1]."""
    ch, cw = crop
    H, W = targets.shape[1:]
    xs, ys = [], []
    for i in idx:
        r, c = int(rng.integers(H - ch + 1)), int(rng.integers(W - cw + 1))
        x = images[i, r : r + ch, c : c + cw].astype(np.float32) / 255.0
        y = targets[i, r : r + ch, c : c + cw]
        if rng.random() < 0.5:
            x, y = x[:, ::-1], y[:, ::-1]
        x = np.clip(x * rng.uniform(0.6, 1.4), 0, 1) ** math.exp(rng.uniform(-0.29, 0.29))
        xs.append(x.transpose(2, 0, 1))
        ys.append(y)
    return torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ys))


def predict(model: ImageSegNet, inputs: np.ndarray, batch: int = 8) -> np.ndarray:
    """argmax training id (F, h, w) of normalised inputs (F, 3, h, w)."""
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(inputs), batch):
            out.append(model(torch.from_numpy(inputs[i : i + batch])).argmax(1).numpy())
    return np.concatenate(out)


def score(pred: np.ndarray, targets: np.ndarray, class_names: list[str]) -> SegmentationResult:
    """Pixel scores; ``targets`` hold training ids or IGNORE."""
    C = len(class_names)
    gt = np.where(targets == IGNORE, C, targets)
    return evaluate(gt, pred, C + 1, ignore=[C], class_names=[*class_names, "ignored"])


def train_imageseg(
    train_images: np.ndarray,
    train_targets: np.ndarray,
    val_images: np.ndarray,
    val_targets: np.ndarray,
    class_names: list[str],
    opts: ImageTrainOptions,
    *,
    on_epoch: Callable[[dict], None] | None = None,
) -> ImageTrainResult:
    """Train on (F, h, w, 3) uint8 images and (F, h, w) training ids; keep the best epoch."""
    torch.set_num_threads(opts.threads)
    torch.manual_seed(opts.seed)
    rng = np.random.default_rng(opts.seed)
    C = len(class_names)
    model = ImageSegNet(C, width=opts.width)
    pix = train_images.reshape(-1, 3)[::97].astype(np.float64) / 255.0
    mean, std = pix.mean(0).astype(np.float32), pix.std(0).astype(np.float32) + 1e-3
    m_t, s_t = torch.from_numpy(mean)[:, None, None], torch.from_numpy(std)[:, None, None]
    val_in = normalise(val_images, mean, std)
    weights = class_weights(train_targets, C)

    def batch(idx: np.ndarray, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        return _batch(train_images, train_targets, idx, opts.crop, rng)

    def loss(xy: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, float]:
        x, y = xy
        value = F.cross_entropy(model((x - m_t) / s_t), y, weight=weights, ignore_index=IGNORE)
        return value, value.item()

    def validate() -> tuple[float, SegmentationResult]:
        sc = score(predict(model, val_in), val_targets, class_names)
        return sc.miou, sc

    def record(e: Epoch) -> dict:
        return dict(
            epoch=e.number,
            loss=round(float(np.mean(e.steps)), 4),
            miou=round(e.metric, 4),
            seconds=round(e.seconds, 1),
        )

    fit_opts = FitOptions(opts.epochs, opts.batch_size, opts.lr, opts.weight_decay, 0.15)
    res = fit(model, len(train_images), batch, loss, validate, record, fit_opts, rng,
              on_epoch=on_epoch)  # fmt: skip
    return ImageTrainResult(model, mean, std, res.history, res.best.scores, res.seconds)


def export_imageseg(
    res: ImageTrainResult,
    out: str | Path,
    size: tuple[int, int],
    *,
    labelset: str,
    class_ids: list[int],
    class_names: list[str],
    training: dict,
) -> Path:
    """Write ``out`` (.onnx, input fixed to ``size`` = (h, w)) and its metadata; returns the
    metadata path."""
    import io
    import warnings

    out = Path(out)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            _WithSoftmax(res.model).eval(),
            (torch.zeros(1, 3, *size),),
            buf,
            input_names=["image"],
            output_names=["probs"],
            opset_version=OPSET,
            dynamo=False,
            dynamic_axes={"image": {0: "batch"}, "probs": {0: "batch"}},
        )
    meta = dict(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        model=out.name,
        architecture=f"ImageSegNet(width={res.model.width})",
        parameters=int(sum(p.numel() for p in res.model.parameters())),
        labelset=labelset,
        class_ids=list(map(int, class_ids)),
        class_names=list(class_names),
        input=dict(
            name="image",
            layout="NCHW",
            height=int(size[0]),
            width=int(size[1]),
            channels="RGB",
            scale=1.0 / 255.0,
            mean=[round(float(v), 6) for v in res.mean],
            std=[round(float(v), 6) for v in res.std],
        ),
        output=dict(name="probs", layout="NCHW", softmax=True),
        opset=OPSET,
        torch=torch.__version__,
        training=training,
    )
    atomic_write_bytes(out, buf.getvalue())
    meta_path = out.with_suffix(".json")
    atomic_write_text(meta_path, json.dumps(meta, indent=1) + "\n")
    return meta_path
