"""Rebuild the shipped image segmenters (what ``mapweave train-imageseg`` calls).

For each scenario (``urban``: the urban canyon, cityscapes19; ``garage``: garage8): render
seeds ``SEEDS`` (3 agents each, 30 s flights, one camera frame per second, downscaled 2x to
256 x 192: 90 frames per seed) into ``WORK/<name>`` (:mod:`.imageseg_data`), train on all
seeds but the last and validate on the last one (a split by seed, so by scene), and write
``OUT/<name>_imageseg.onnx`` + ``.json``. Seeds 11 (bench) and 23 (tests) are held out of
both. Needs torch (the ``learn`` extra); the figures (minutes on the shared 2-core machine)
are in the metadata's ``training`` record.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path

from mapweave.errors import InputError
from mapweave.learning import require_torch

SCENARIOS = {"urban": "urban-canyon", "garage": "garage"}
SEEDS = {"urban": (1, 2, 3, 4, 5, 6, 7, 8, 9), "garage": (1, 2, 3, 4, 5)}
EPOCHS = {"urban": 10, "garage": 5}
SIZE = (192, 256)  # (h, w) = the simulator camera (384 x 512) downscaled 2x
HELD_OUT = (11, 23)

log = logging.getLogger(__name__)


def build(name: str, work: Path, out: Path, epochs: int, threads: int, command: str) -> dict:
    """Render (if not there yet), train and export one model; returns the training record."""
    from mapweave.labels import load_labelset
    from mapweave.learning.dataset import class_ids, to_training
    from mapweave.learning.imageseg_data import read_table, split_by_seed, write_dataset
    from mapweave.learning.imageseg_train import ImageTrainOptions, export_imageseg, train_imageseg

    t0, data, seeds = time.perf_counter(), work / name, SEEDS[name]
    if not (data / "imageseg_data.json").is_file():
        write_dataset(data, SCENARIOS[name], seeds, agents=3, duration=30.0, every=1.0, scale=2)
    t_data = time.perf_counter() - t0
    tr, va = split_by_seed(data, seeds[-1:])
    ls = load_labelset(tr.labelset)
    ids = class_ids(ls)
    names = [ls.name_of(i) for i in ids]
    opts = ImageTrainOptions(epochs=epochs, threads=threads)
    res = train_imageseg(
        tr.images, to_training(tr.labels, ls), va.images, to_training(va.labels, ls), names, opts
    )
    record = dict(
        scenario=SCENARIOS[name],
        train_seeds=list(seeds[:-1]),
        val_seeds=list(seeds[-1:]),
        held_out_seeds=list(HELD_OUT),
        train_frames=len(tr.images),
        val_frames=len(va.images),
        dataset={k: v for k, v in read_table(data).items() if k in ("duration", "every", "scale")},
        epochs=opts.epochs,
        batch_size=opts.batch_size,
        crop=list(opts.crop),
        lr=opts.lr,
        seed=opts.seed,
        threads=opts.threads,
        history=res.history,
        val_miou=round(res.best.miou, 4),
        val_accuracy=round(res.best.accuracy, 4),
        val_iou={k: round(v, 4) for k, v in res.best.per_class().items() if v == v},
        data_seconds=round(t_data, 1),
        train_seconds=round(res.seconds, 1),
        command=command,
    )
    export_imageseg(
        res,
        out / f"{name}_imageseg.onnx",
        SIZE,
        labelset=ls.name,
        class_ids=ids,
        class_names=names,
        training=record,
    )
    return record


def shipped_dir() -> Path:
    """The package's ``models`` folder, where the shipped models live."""
    return Path(__file__).parents[1] / "models"


def build_shipped(
    work: str | Path,
    out: str | Path | None = None,
    *,
    only: Sequence[str] | None = None,
    epochs: int | None = None,
    threads: int = 2,
    command: str,
) -> dict[str, dict]:
    """Render (if not there yet), train and export the image segmenters ``only`` (default:
    all of :data:`SCENARIOS`) into ``out`` (default: :func:`shipped_dir`); ``{name: training
    record}``. ``epochs`` None: :data:`EPOCHS`; ``command`` goes into the records."""
    names = sorted(SCENARIOS) if not only else list(dict.fromkeys(only))
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise InputError(
            f"unknown model {unknown[0]!r} (known: {', '.join(sorted(SCENARIOS))})", field="--only"
        )
    require_torch("train-imageseg")
    out = shipped_dir() if out is None else Path(out)
    records = {}
    for name in names:
        rec = build(name, Path(work), out, epochs or EPOCHS[name], threads, command)
        log.info("%s: val mIoU %.4f after %.0f s of training", name, rec["val_miou"],
                 rec["train_seconds"])  # fmt: skip
        records[name] = rec
    return records
