"""Train, validate and export the shipped image detector (``mapweave/models/urban_detector``).

Run ``mapweave train-detector`` (:func:`train_shipped`).

Reproduces ``mapweave/models/urban_detector.{onnx,names,json}``: renders the detector frames
(:mod:`.detector_data`) of the canyon seeds 1-4 (training) and 5 (validation) at the input size
(``--input``, default the camera's full 384 x 512: signs and poles are only a few pixels wide)
into ``--work`` as ``train_HxW.npz`` / ``val_HxW.npz`` (kept, so a rerun only trains), trains
:class:`.detector_model.TinyCenterNet` with AdamW and a one-cycle learning rate, logs the
validation mAP@0.5 and per-class AP after every epoch, keeps the epoch with the best validation
mAP, and exports it with the in-graph YOLOv8-layout decoding (also after every improving epoch,
should the run be cut). The torch state is saved after every epoch next to the data
(``--work/<out stem>_HxW.pt``); ``--resume`` continues from it (:mod:`.detector_checkpoint`).
Seeds 11 (bench) and 23 (tests) are never rendered here. Augmentation: horizontal flip, a random
zoom of 0.75-1.3 about a random point, a 128 x 192 crop (grey 114 outside; boxes clipped, a box
keeping under half its area becomes difficult) placed uniformly or, for a share ``--focus`` of
the crops, around a random sign or pole (class-balanced sampling of the rare small classes), and
a random exposure gain with per-channel jitter. The heatmap loss is weighted per class
(``--class-weight``, default 2 for sign and pole, 1.5 person, 1 car). Training on crops cuts the
cost to an eighth; the fully convolutional network then runs on the whole input. Needs torch
(the ``learn`` extra).
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.learning.detector_data import CLASSES, MIN_BOX_AREA, read_dataset, write_dataset
from mapweave.learning.detector_eval import evaluate, mean_ap

log = logging.getLogger(__name__)
INPUT_HW = (384, 512)  # the 512 x 384 camera at full resolution (signs and poles are small)
CROP_HW = (128, 192)  # training crops (the network is fully convolutional): an eighth the cost
FOCUS = ("traffic sign", "pole")  # classes that balanced crops are centred on
CLASS_WEIGHT = (2.0, 1.0, 2.0, 1.5)  # heatmap loss weight per class of CLASSES
TRAIN_SEEDS, VAL_SEEDS = (1, 2, 3, 4), (5,)
META_FORMAT, META_VERSION = "mapweave.detmodel", 1


def augment(img: np.ndarray, boxes: np.ndarray, rng: np.random.Generator, crop_hw=CROP_HW,
            focus: float = 0.0):  # fmt: skip
    """A randomly flipped, zoomed, cropped (to ``crop_hw``) and re-exposed copy of (image, box
    rows); with probability ``focus`` the crop is placed around a random non-difficult box of
    a :data:`FOCUS` class (class-balanced sampling), else uniformly; see the module doc."""
    import cv2

    h, w = img.shape[:2]
    b = boxes.copy()
    if rng.random() < 0.5:
        img = img[:, ::-1]
        b[:, [0, 2]] = w - b[:, [2, 0]]
    s = float(np.exp(rng.uniform(np.log(0.75), np.log(1.3))))
    cx, cy = rng.uniform(0.3, 0.7) * w, rng.uniform(0.3, 0.7) * h
    ch, cw = crop_hw
    ox, oy = rng.uniform(0, w - cw), rng.uniform(0, h - ch)
    rare = np.isin(b[:, 4], [CLASSES.index(c) for c in FOCUS]) & (b[:, 5] == 0)
    if rare.any() and rng.random() < focus:
        x0, y0, x1, y1 = b[rng.choice(np.flatnonzero(rare)), :4]
        ox = s * (x0 + x1) / 2 + cx * (1 - s) - rng.uniform(0.2, 0.8) * cw
        oy = s * (y0 + y1) / 2 + cy * (1 - s) - rng.uniform(0.2, 0.8) * ch
    tx, ty = cx * (1 - s) - ox, cy * (1 - s) - oy
    M = np.array([[s, 0, tx], [0, s, ty]])
    img = cv2.warpAffine(np.ascontiguousarray(img), M, (cw, ch), borderValue=(114, 114, 114))
    area0 = np.prod(b[:, 2:4] - b[:, 0:2], axis=1) * s * s
    b[:, 0:4] = b[:, 0:4] * s + np.array([tx, ty, tx, ty])
    b[:, 0:4] = np.clip(b[:, 0:4], 0, [cw, ch, cw, ch])
    area = np.prod(np.clip(b[:, 2:4] - b[:, 0:2], 0, None), axis=1)
    b[:, 5] = np.where(area < 0.5 * area0, 1.0, b[:, 5])
    b = b[area > 4.0]
    gain = rng.uniform(0.55, 1.35) * rng.uniform(0.9, 1.1, size=3)
    img = np.clip(img.astype(np.float32) * gain, 0, 255).astype(np.uint8)
    return img, b


def _batch(images, boxes, idx, rng, crop_hw=CROP_HW, focus: float = 0.0):
    """A training batch of augmented crops and their stacked targets."""
    import torch

    from mapweave.learning.detector_model import STRIDE, targets

    ims, tg = [], []
    grid = (crop_hw[0] // STRIDE, crop_hw[1] // STRIDE)
    for i in idx:
        img, b = augment(images[i], boxes[i], rng, crop_hw, focus)
        ims.append(np.ascontiguousarray(img))
        tg.append(targets(b, len(CLASSES), grid))
    x = torch.from_numpy(np.stack(ims)).permute(0, 3, 1, 2).float() / 255.0
    return x, {k: torch.from_numpy(np.stack([t[k] for t in tg])) for k in tg[0]}


def predict(head, images: np.ndarray, *, min_score: float = 0.05, nms_iou: float = 0.45):
    """Per image (boxes xyxy, scores, classes) in model pixels, decoded as the ONNX detector."""
    import torch

    from mapweave.perception.detection import decode_yolo, nms_per_class

    head.eval()
    out = []
    with torch.no_grad():
        for s in range(0, len(images), 32):
            x = torch.from_numpy(np.ascontiguousarray(images[s : s + 32])).permute(0, 3, 1, 2)
            for o in head(x.float() / 255.0).numpy():
                b, sc, c = decode_yolo(o[None], len(CLASSES), "v8")
                m = sc >= min_score
                k = nms_per_class(b[m], sc[m], c[m], nms_iou)
                out.append((b[m][k], sc[m][k], c[m][k]))
    return out


def validate(head, data: dict, score_threshold: float = 0.5):
    """Per-class :class:`~.detector_eval.ClassScore` on ``data`` (a read dataset)."""
    gts = [(b[:, :4], b[:, 4].astype(int), b[:, 5] > 0) for b in data["boxes"]]
    return evaluate(
        predict(head, data["images"]), gts, len(CLASSES), score_threshold=score_threshold
    )


def train(train_data: dict, val_data: dict, *, epochs: int, batch: int = 16, lr: float = 3e-3,
          width: int = 16, seed: int = 0, threads: int = 2, crop_hw=CROP_HW, input_hw=None,
          focus: float = 0.0, class_weight=None, checkpoint=None, resume: bool = False,
          on_best=None):  # fmt: skip
    """The best-validation-mAP model (a :class:`YoloHead`), the per-epoch history and the best
    epoch; ``on_best(head, history, scores)`` is called whenever validation mAP improves.

    The loop is :func:`.fit.fit` (AdamW, one-cycle learning rate with a 10 % warm-up, the last
    partial batch left out). ``checkpoint`` (a path): the run's state is written there after
    every epoch (:mod:`.detector_checkpoint`); with ``resume`` a run found there is continued.
    Resumed with the same ``epochs`` it goes on exactly; with other ``epochs`` (say more) the
    weights and history are kept and a fresh one-cycle schedule spans the remaining epochs."""
    import torch

    from mapweave.learning import detector_checkpoint as ckpt
    from mapweave.learning.detector_model import TinyCenterNet, YoloHead, loss
    from mapweave.learning.fit import Best, FitOptions, Resume, fit

    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    rng = np.random.default_rng(seed)
    input_hw = tuple(val_data["images"].shape[1:3]) if input_hw is None else tuple(input_hw)
    head = YoloHead(TinyCenterNet(len(CLASSES), width), input_hw)
    n = len(train_data["images"])
    config = dict(width=width, input_hw=list(input_hw), classes=list(CLASSES))
    state = (
        ckpt.load(checkpoint, config)
        if resume and checkpoint and Path(checkpoint).is_file()
        else None
    )
    start = None
    if state is not None:
        head.load_state_dict(state["model"])
        b = state["best"]
        same = state["epochs"] == epochs  # same plan: the schedule goes on where it stopped
        start = Resume(
            state["epoch"],
            state["history"],
            None if b is None else Best(b["map50"], b["epoch"], b["state"]),
            state["opt"] if same else None,
            state["sched"] if same else None,
        )
        rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
    log.info("training on %d frames, epochs %d-%d", n, (start.done if start else 0) + 1, epochs)

    def make_batch(idx: np.ndarray, rng: np.random.Generator):
        return _batch(train_data["images"], train_data["boxes"], idx, rng, crop_hw, focus)

    def step_loss(b) -> tuple:
        total, p = loss(head.model(b[0]), b[1], class_weight)
        return total, [p["hm"], p["wh"], p["off"]]

    def score() -> tuple[float, list]:
        scores = validate(head, val_data)
        m = _num(mean_ap(scores))
        return (-1.0 if m is None else m), scores

    def save(number: int, history: list, best: Best, opt, sched) -> None:
        ckpt.save(checkpoint, head=head, opt=opt, sched=sched, rng=rng, epoch=number,
                  epochs=epochs, history=history, best=(best.metric, best.epoch, best.state),
                  config=config)  # fmt: skip

    opts = FitOptions(epochs, batch, lr, weight_decay=1e-4, pct_start=0.1, drop_last=True)
    res = fit(head.model, n, make_batch, step_loss, score, _record, opts, rng, keep=head,
              resume=start, after_epoch=save if checkpoint else None,
              on_best=None if on_best is None else lambda h, sc: on_best(head, h, sc))  # fmt: skip
    return head, res.history, res.best.epoch


def _record(e) -> dict:
    """The history row of a :class:`.fit.Epoch`: mean loss parts, validation mAP and AP."""
    return dict(
        epoch=e.number,
        seconds=round(e.seconds, 1),
        loss=dict(zip(("hm", "wh", "off"), np.round(np.mean(e.steps, 0), 4).tolist(), strict=True)),
        val_map50=_num(mean_ap(e.scores)),
        val_ap50={c: _num(s.ap) for c, s in zip(CLASSES, e.scores, strict=True)},
    )


def _num(x: float, digits: int = 4) -> float | None:
    """``x`` rounded, or None (JSON null) when it is not a number (no detections, no truth)."""
    return None if x is None or not np.isfinite(x) else round(float(x), digits)


def onnx_bytes(head) -> bytes:
    """The ONNX graph of ``head`` at its input size (its grid buffers fix it)."""
    import io
    import warnings

    import torch

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            head.eval(),
            (torch.zeros(1, 3, *_input_hw(head)),),
            buf,
            input_names=["images"],
            output_names=["output"],
            opset_version=17,
            dynamo=False,
        )
    return buf.getvalue()


def _input_hw(head) -> tuple[int, int]:
    from mapweave.learning.detector_model import STRIDE

    return head.gy.shape[1] * STRIDE, head.gx.shape[2] * STRIDE


def export(head, out: Path, training: dict, val_scores) -> Path:
    """Write ``out`` (.onnx), ``.names`` (one class per line) and ``.json`` metadata."""
    from mapweave.io.atomic import atomic_write_bytes, atomic_write_text

    out = Path(out)
    atomic_write_bytes(out, onnx_bytes(head))
    atomic_write_text(out.with_suffix(".names"), "\n".join(CLASSES) + "\n")
    meta = dict(
        format=META_FORMAT,
        format_version=META_VERSION,
        model=out.name,
        names=out.with_suffix(".names").name,
        architecture=f"TinyCenterNet(width={head.model.width}) + YOLOv8-layout decoding",
        parameters=int(sum(p.numel() for p in head.model.parameters())),
        classes=list(CLASSES),
        input=dict(
            name="images",
            layout="NCHW",
            height=_input_hw(head)[0],
            width=_input_hw(head)[1],
            scale="RGB / 255, letterboxed with grey 114",
        ),  # fmt: skip
        output=dict(name="output", layout="v8", shape=[1, 4 + len(CLASSES), "cells"]),
        min_score=0.5,
        validation={
            c: dict(
                ap50=_num(s.ap),
                precision=_num(s.precision),
                recall=_num(s.recall),
                n_gt=s.n_gt,
            )  # fmt: skip
            for c, s in zip(CLASSES, val_scores, strict=True)
        },
        validation_map50=_num(mean_ap(val_scores)),
        training=training,
        reproduce="mapweave train-detector",
    )
    atomic_write_text(out.with_suffix(".json"), json.dumps(meta, indent=1, allow_nan=False))
    return out.with_suffix(".json")


def _dataset(path: Path, seeds, input_hw) -> dict:
    if not path.is_file():
        log.info("rendering %s (seeds %s)", path, list(seeds))
        write_dataset(path, seeds, input_hw)
    data = read_dataset(path)
    if tuple(data["header"]["input_hw"]) != tuple(input_hw):
        raise InputError(f"rendered at {data['header']['input_hw']}, expected {list(input_hw)}",
                         path=path, field="header.input_hw")  # fmt: skip
    return mark_small(data)


def mark_small(data: dict) -> dict:
    """Boxes under :data:`~.detector_data.MIN_BOX_AREA` (at camera scale) marked difficult,
    whatever rule the dataset file was rendered with (its images are letterboxed at a known
    scale: the camera's 384 rows to ``input_hw`` rows)."""
    scale = data["header"]["input_hw"][0] / 384.0
    for b in data["boxes"]:
        area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
        b[:, 5] = np.where(area < MIN_BOX_AREA * scale**2, 1.0, b[:, 5])
    return data


def train_shipped(
    work: str | Path,
    out: str | Path | None = None,
    *,
    epochs: int = 15,
    width: int = 12,
    batch: int = 16,
    lr: float = 5e-3,
    input_hw: tuple[int, int] = INPUT_HW,
    crop_hw: tuple[int, int] = CROP_HW,
    focus: float = 0.5,
    class_weight: tuple[float, ...] = CLASS_WEIGHT,
    resume: bool = False,
    threads: int = 2,
) -> tuple[Path, float]:
    """Render (if not there yet) the frames of :data:`TRAIN_SEEDS` / :data:`VAL_SEEDS` into
    ``work``, train, and export the detector to ``out`` (default: the shipped
    ``mapweave/models/urban_detector.onnx``; also after every improving epoch, should the run
    be cut). Returns the metadata path and the validation mAP@0.5."""
    from mapweave.learning import require_torch

    require_torch("train-detector")
    work = Path(work)
    out = Path(__file__).parents[1] / "models" / "urban_detector.onnx" if out is None else Path(out)
    t0, c0 = time.perf_counter(), time.process_time()
    hw = tuple(input_hw)
    tag = f"{hw[0]}x{hw[1]}"
    tr = _dataset(work / f"train_{tag}.npz", TRAIN_SEEDS, hw)
    va = _dataset(work / f"val_{tag}.npz", VAL_SEEDS, hw)
    t_train = time.perf_counter()

    def training(history: list, best: int) -> dict:
        return dict(
            scenario="urban-canyon",
            train_seeds=list(TRAIN_SEEDS),
            val_seeds=list(VAL_SEEDS),
            held_out_seeds={"bench": 11, "tests": 23},
            train_frames=len(tr["images"]),
            val_frames=len(va["images"]),
            frames=tr["header"]["frame_kwargs"] or "detector_data.flight_frames defaults",
            epochs=epochs,
            best_epoch=best,
            batch=batch,
            lr=lr,
            crop_hw=list(crop_hw),
            focus=focus,
            class_weight=list(class_weight),
            threads=threads,
            train_wall_seconds=round(time.perf_counter() - t_train, 1),
            wall_seconds=round(time.perf_counter() - t0, 1),
            cpu_seconds=round(time.process_time() - c0, 1),
            load_average=round(os.getloadavg()[0], 2),
            history=history,
        )

    def checkpoint(head, history, scores) -> None:  # the best so far, should the run be cut
        export(head, out, training(history, len(history)), scores)

    head, history, best = train(tr, va, epochs=epochs, batch=batch, lr=lr, width=width,
                                threads=threads, crop_hw=tuple(crop_hw), input_hw=hw,
                                focus=focus, class_weight=list(class_weight), on_best=checkpoint,
                                checkpoint=work / f"{out.stem}_{tag}.pt",
                                resume=resume)  # fmt: skip
    scores = validate(head, va)
    meta = export(head, out, training(history, best), scores)
    log.info("wrote %s and %s (val mAP@0.5 %.3f)", out, meta, mean_ap(scores))
    return meta, mean_ap(scores)
