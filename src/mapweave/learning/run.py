"""``train-seg`` end to end: find sequences, split, load, train, export (no printing here).

:func:`train_from_datasets` is what ``mapweave train-seg`` calls (the plan, then
:func:`train_segmentation`); progress reaches the caller through callbacks (``on_plan(plan)``,
``on_load(n)``, ``on_step(epoch, batch, loss)``, ``on_epoch(record)``).

Fine-tuning (``init``: a shipped model's name or an .onnx path with its metadata): the weights
come from the ONNX file (:func:`mapweave.learning.export.load_onnx_weights`), the projection,
width, label set and classes from its metadata. The dataset's labels must be in the model's
label set, or in one with a stated correspondence to it (SemanticKITTI raw ids -> cityscapes19:
:mod:`mapweave.eval.kitti_labels`); anything else is an InputError. A dataset of a single
sequence (one labelled map exported from the browser app) is allowed then: it trains and
validates on the same scans, and the record says so (``val_is_train``; a smoke figure, not a
held-out score).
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
from mapweave.labels import LabelSet, load_labelset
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


@dataclass
class Init:
    """The model a run fine-tunes: as named, its file and its metadata."""

    name: str
    path: Path
    meta: dict

    @property
    def spec(self) -> ProjectionSpec:
        return ProjectionSpec(**self.meta["input"]["projection"])

    @property
    def labelset(self) -> LabelSet:
        return load_labelset(self.meta["labelset"])


def resolve_init(init: str) -> Init:
    """A shipped model's name or an .onnx path (+ its metadata), else InputError."""
    from mapweave.perception.point_segmenter import read_metadata, shipped_model, shipped_models

    shipped = shipped_models()
    path = shipped_model(init) if init in shipped else Path(init)
    if not path.is_file():
        raise InputError(
            f"no such model (a shipped name: {', '.join(shipped)}, or an .onnx file)",
            path=path,
            field="--init",
        )
    return Init(init, path, read_metadata(path))


def label_conversion(data: LabelSet, init: Init):
    """The dataset's label ids -> the init model's (None: the same set), else InputError."""
    model = init.labelset
    want = [int(i) for i in init.meta["class_ids"]]
    if class_ids(model) != want:
        raise InputError(
            f"the model's class_ids {want} are not its label set {model.name!r}'s valid ids",
            path=init.path.with_suffix(".json"),
            field="class_ids",
        )
    if data.name == model.name:
        return None
    if (data.name, model.name) == ("semantickitti", "cityscapes19"):
        from mapweave.eval.kitti_labels import to_cityscapes

        return lambda ids: to_cityscapes(ids, "raw")
    raise InputError(
        f"the dataset's label set {data.name!r} is not the model's {model.name!r} and no "
        "correspondence between them is known (only semantickitti -> cityscapes19); "
        "fine-tune a model of the dataset's label set",
        path=init.path.with_suffix(".json"),
        field="labelset",
    )


def plan(
    datasets: Sequence[str | Path],
    val: Sequence[str] | None,
    labelset: str | None,
    *,
    single_ok: bool = False,
) -> Plan:
    """Sequences, split and label set; ``single_ok``: one sequence trains and validates."""
    seqs = find_sequences(datasets)
    if single_ok and len(seqs) == 1 and not val:
        train, valid = list(seqs), list(seqs)
    else:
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
    init: Init | None = None,
    beam_rows: bool | None = None,
) -> dict:
    """Train on ``p`` (from ``init``'s weights, in its label set, when given) and export to
    ``out``; returns the metadata's training record. ``beam_rows``: image rows from each
    sequence's beams (as ``map`` infers) instead of eq. (1)'s elevation rows; None = beam rows
    only when fine-tuning (``init``): fresh sim-trained models transfer better on eq. (1)'s rows
    (measured, docs/learning.md "Trained on the rows it is run on")."""
    from mapweave.learning.export import export_model, load_onnx_weights
    from mapweave.learning.train import train

    t0 = time.perf_counter()
    convert = None if init is None else label_conversion(p.labelset, init)
    ls = p.labelset if init is None else init.labelset
    ids = class_ids(ls)
    names = [ls.name_of(i) for i in ids]
    rows = init is not None if beam_rows is None else bool(beam_rows)
    tr = load_frames(p.train, ls, spec, progress=on_load, convert=convert, sensor_rows=rows)
    va = load_frames(p.val, ls, spec, keep_points=True, progress=on_load, convert=convert,
                     sensor_rows=rows)  # fmt: skip
    start = None if init is None else load_onnx_weights(init.path, init.meta)
    res = train(tr, va, len(ids), names, opts, on_step=on_step, on_epoch=on_epoch, init=start)
    best = res.best
    record = dict(
        init=None if init is None else init.name,
        val_is_train=p.val == p.train,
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
    export_model(res.model, out, spec, labelset=ls.name, class_ids=ids, class_names=names,
                 training=record, pattern=_pattern(p, init))  # fmt: skip
    return record


def sensor_spec(p: Plan, cols: int | None = None) -> ProjectionSpec:
    """The projection that suits the sensor of the first training scan
    (:meth:`mapweave.perception.sensor_geometry.SensorGeometry.projection`: one row per beam
    over its field of view, 1024 columns; livox: ~one point a pixel), else InputError when the
    network cannot take it (rows must be even)."""
    from mapweave.io.kitti import KittiSequenceReader
    from mapweave.perception.sensor_geometry import estimate_geometry

    scan = KittiSequenceReader(p.train[0].path)[0]
    g = estimate_geometry(scan.points, scan.ring)
    spec = g.projection(cols)
    log.info("train-seg: the sensor of %s: %s -> %s", p.train[0].key, g.describe(), spec)
    if spec.rows % 2:
        raise InputError(
            f"the sensor of {p.train[0].key} has {spec.rows} rows ({g.describe()}); the network "
            "needs an even number: pass --rows/--fov-up/--fov-down",
            field="--sensor-projection",
        )
    return spec


def _pattern(p: Plan, init: Init | None) -> str:
    """The scan pattern the model serves: the init model's, else the first training scan's
    (:func:`mapweave.perception.sensor_geometry.estimate_geometry`)."""
    from mapweave.io.kitti import KittiSequenceReader
    from mapweave.perception.point_segmenter import model_sensor
    from mapweave.perception.sensor_geometry import estimate_geometry

    if init is not None:
        return model_sensor(init.meta).pattern
    scan = KittiSequenceReader(p.train[0].path)[0]
    return estimate_geometry(scan.points, scan.ring).pattern


def seg_command(datasets: Sequence[str | Path], out: str | Path, val: Sequence[str] | None,
                labelset: str, spec: ProjectionSpec, opts,
                init: str | None = None) -> str:  # fmt: skip
    """The ``mapweave train-seg`` command line of a run, every option spelled out (recorded in
    the model's metadata; with ``init``, the options the init model fixes are left out)."""
    if init is not None:
        return shlex.join(
            ["mapweave", "train-seg", *map(str, datasets), "--out", str(out), "--init", init,
             "--epochs", str(opts.epochs), *sum((["--val", v] for v in val or []), []),
             "--labelset", labelset, "--batch-size", str(opts.batch_size), "--lr", str(opts.lr),
             "--seed", str(opts.seed), "--threads", str(opts.threads)]
        )  # fmt: skip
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
    spec: ProjectionSpec | None,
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
    init: str | None = None,
    sensor_cols: int | None = None,
    beam_rows: bool | None = None,
) -> dict:
    """Plan (the datasets' sequences and split: input errors before torch is asked for), then
    train and export; returns the metadata's training record. ``init``: fine-tune that model
    (``spec`` and ``width`` then come from it: pass None); no ``init`` and ``spec`` None: the
    projection that suits the first training scan's sensor (:func:`sensor_spec`, with
    ``sensor_cols`` columns when given)."""
    start = None if init is None else resolve_init(init)
    p = plan(datasets, val, labelset, single_ok=start is not None)
    if start is not None:
        from mapweave.learning.export import architecture_width

        label_conversion(p.labelset, start)  # before any work
        spec, width = start.spec, architecture_width(start.meta, start.path)
    elif spec is None:
        spec = sensor_spec(p, sensor_cols)
    require_torch("train-seg")
    from mapweave.learning.train import TrainOptions

    if on_plan:
        on_plan(p)
    opts = TrainOptions(
        epochs=epochs, batch_size=batch_size, lr=lr, width=width, seed=seed, threads=threads
    )
    command = seg_command(datasets, out, val, p.labelset.name, spec, opts, init)
    return train_segmentation(p, out, opts, spec, command=command, on_load=on_load,
                              on_step=on_step, on_epoch=on_epoch, init=start,
                              beam_rows=beam_rows)  # fmt: skip
