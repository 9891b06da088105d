"""LiDAR point segmentation with onnxruntime: points -> per-point class probabilities (N, C).

:class:`PointSegmenter` loads an ONNX range-image model and the metadata beside it
(``<model>.json``, format ``mapweave.segmodel``, written by :mod:`mapweave.learning.export`):
the label set, the label-set id of each output channel and the input projection. A scan is
projected (:func:`mapweave.perception.range_projection.project`), run through the network and the
pixel probabilities are back-projected to every point with a range-consistent neighbourhood
vote (:func:`~mapweave.perception.range_projection.backproject`; fixes "bleeding" of a near
object's class onto the points hidden behind it in the same pixel). No torch is imported.

Shipped models (:func:`shipped_models`): every ``mapweave/models/<name>_rangenet.onnx`` with
its metadata, e.g. ``garage`` (garage8, 7 classes) and ``urban`` (cityscapes19), both for a
16-beam LiDAR (VLP-16, +-15 deg), trained on simulator scans (see docs/learning.md). A model's
metadata says which sensor it serves (``sensor``: pattern, rows, field of view; a model written
before that field existed serves the spinning sensor of its ``input.projection``):
:func:`choose_model` picks the shipped model that fits a scan's
:class:`~mapweave.perception.sensor_geometry.SensorGeometry` and the label set in use
(``model="auto"``), or says why a named model does not fit.

Calibration: a model whose metadata holds ``calibration: {temperature, ece_before, ece_after,
world_seeds}`` (``scripts/calibrate_segmenters.py``: fitted on simulator worlds the model was
not trained on, on the per-point output) has its per-point probabilities tempered,
``softmax(log p / T)`` after the back-projection
(:func:`mapweave.perception.temperature.apply_temperature`): what is calibrated is what
mapping's eq. (9) receives. Where the calibration also holds ``confusion`` (the soft confusion
matrix on the held-out data: p(output k | true class j), :func:`.temperature.soft_confusion`),
the rows are turned into class likelihoods under that measurement model
(:func:`.temperature.confusion_likelihood`): a LiDAR model used off its training domain (the
demo's UAV Mid-360 with a model trained on street-level drives calls 81 % of the road "car")
then reports what its outputs mean on held-out worlds, and how weakly they discriminate.

Point-side segmentation sources mirror the camera-side registry of
:mod:`mapweave.perception.segmentation_source`: a :class:`PointSegmentationSource` gives
``probabilities(scan) -> (N, C)`` in the label set's id order ``class_ids``;
:func:`register_point_source` / :func:`point_source_from_config` pick one by name from the
``point_segmentation`` config section (``onnx``: this segmenter; ``labels``: the scan's own
labels through a confusion model, for tests and the simulator; ``none``: no point source).
"""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from mapweave.errors import ConfigError, InputError
from mapweave.labels import LabelSet, load_labelset
from mapweave.perception.onnx_session import load_model_json
from mapweave.perception.range_projection import ProjectionSpec, backproject, project
from mapweave.perception.sensor_geometry import SensorGeometry
from mapweave.perception.temperature import (
    apply_temperature,
    confusion_likelihood,
    confusion_of,
    temperature_of,
)
from mapweave.types import Scan

log = logging.getLogger(__name__)
FORMAT = "mapweave.segmodel"
FORMAT_VERSION = 1  # the newest model metadata version this reader knows
#: Shipped model files are ``mapweave/models/<name><SUFFIX>`` (+ ``.json``).
SUFFIX = "_rangenet.onnx"
#: The ``point_segmentation.model`` value that picks the shipped model fitting the input.
AUTO = "auto"


def shipped_models() -> dict[str, Path]:
    """Name -> path of every range-image model shipped in ``mapweave/models`` (the files that
    are there, so a newly shipped model needs no code change)."""
    folder = resources.files("mapweave") / "models"
    names = sorted(p.name for p in folder.iterdir() if p.name.endswith(SUFFIX))
    return {n[: -len(SUFFIX)]: Path(str(folder / n)) for n in names}


def shipped_model(name: str) -> Path:
    """Path of a model shipped in ``mapweave/models`` (e.g. ``garage`` or ``urban``)."""
    models = shipped_models()
    if name not in models:
        raise InputError(
            f"unknown shipped model {name!r} (known: {', '.join(models)})", field="model"
        )
    return models[name]


def model_sensor(meta: dict) -> SensorGeometry:
    """The sensor a model serves: its metadata's ``sensor``, else (older models) a spinning
    LiDAR with the rows and field of view of its ``input.projection``."""
    if "sensor" in meta:
        return SensorGeometry.from_dict({**meta["sensor"], "source": "model"})
    spec = meta["input"]["projection"]
    return SensorGeometry(
        "spinning", int(spec["rows"]), spec["fov_up_deg"], spec["fov_down_deg"], "model"
    )


def read_metadata(model: Path) -> dict:
    """The ``<model>.json`` beside an ONNX model, checked."""
    path = model.with_suffix(".json")
    if not path.is_file():
        raise InputError(
            f"no metadata file {path.name} beside the model (label set, input "
            "layout; written by mapweave train-seg)",
            path=path,
        )
    meta = load_model_json(path, FORMAT, FORMAT_VERSION)
    for key in ("class_ids", "input", "labelset"):
        if key not in meta:
            raise InputError(f"missing {key!r}", path=path, field=key)
    return meta


@dataclass
class ModelChoice:
    """What :func:`choose_model` decided: ``model`` (a shipped name or a path; None: no shipped
    model fits, the map gets camera classes only), ``info`` (what was chosen and why, for the
    log) and ``warning`` (for the user, None when the model fits)."""

    model: str | None
    info: str
    warning: str | None = None


def _fitting(geometry: SensorGeometry, labelset: str | None) -> tuple[list[str], list[str]]:
    """(names of the shipped models that fit, one 'name: why not' per other model)."""
    fits, others = [], []
    for name, path in shipped_models().items():
        meta = read_metadata(path)
        why = geometry.mismatch(model_sensor(meta))
        if why is None and labelset is not None and meta["labelset"] != labelset:
            why = f"label set {meta['labelset']}, not {labelset}"
        if why is None:
            fits.append(name)
        else:
            others.append(f"{name}: {why}")
    return fits, others


def choose_model(model: str, geometry: SensorGeometry, labelset: str | None = None) -> ModelChoice:
    """The point segmentation model for a scan of ``geometry`` under the label set in use
    (``labelset``; None = any).

    ``model="auto"``: the one shipped model that fits (sensor and label set); none -> a choice
    of None with a warning naming the geometry seen and why each shipped model does not fit;
    several -> :class:`InputError` naming them (pick one by name, or set the label set). A
    named model (shipped or a path) is kept; a warning says when its sensor is not the scan's
    (different rows, field of view or pattern: its labels will be poor)."""
    seen = f"the input's LiDAR: {geometry.describe()}"
    fits, others = _fitting(geometry, labelset)
    if model == AUTO:
        if len(fits) == 1:
            return ModelChoice(fits[0], f"point segmentation model {fits[0]!r} fits {seen}")
        if not fits:
            return ModelChoice(
                None,
                f"no shipped point segmentation model fits {seen}",
                f"no shipped LiDAR segmentation model fits {seen} (" + "; ".join(others)
                + "): no LiDAR classes (camera classes only); train one with mapweave "
                "train-seg and pass --segmenter MODEL.onnx",
            )  # fmt: skip
        raise InputError(
            f"several shipped LiDAR segmentation models fit {seen}: {', '.join(fits)}; "
            "pick one (--segmenter NAME) or set the label set (point_segmentation.label_map)",
            field="point_segmentation.model",
        )
    path = shipped_model(model) if model in shipped_models() else Path(model)
    if not path.is_file():
        raise InputError(
            "model file not found: expected an .onnx path or a shipped model name "
            f"({', '.join([AUTO, *shipped_models()])})",
            path=path,
            field="point_segmentation.model",
        )
    sensor = model_sensor(read_metadata(path))
    why = geometry.mismatch(sensor)
    if why is None:
        return ModelChoice(model, f"point segmentation model {model!r} fits {seen}")
    hint = f" (shipped models that fit: {', '.join(fits)})" if fits else ""
    return ModelChoice(
        model,
        f"point segmentation model {model!r} does not fit {seen}",
        f"point segmentation model {model!r} serves {sensor.describe()}, not {seen}: {why}; "
        f"its LiDAR classes will be poor{hint}",
    )


class PointSegmenter:
    """An ONNX range-image segmenter. ``model``: a path or a shipped name (default ``garage``).

    ``labelset`` (a name, YAML path or LabelSet) is checked against the model's: the class
    names of the output channels must match, otherwise :class:`InputError`. ``threads`` is
    onnxruntime's intra-op thread count. ``temperature`` replaces the metadata's calibration
    temperature (1.0: the network's own probabilities, what calibration fits on) and drops its
    ``confusion`` measurement model; None keeps both.
    """

    def __init__(
        self,
        model: str | Path = "garage",
        *,
        labelset: str | Path | LabelSet | None = None,
        threads: int = 2,
        window: tuple[int, int] = (3, 5),
        range_sigma: float = 0.3,
        temperature: float | None = None,
    ):
        path = shipped_model(str(model)) if str(model) in shipped_models() else Path(model)
        if not path.is_file():
            raise InputError(
                "model file not found: expected an .onnx path or a shipped model name "
                f"({', '.join(shipped_models())})",
                path=path,
            )
        self.path, self.meta = path, read_metadata(path)
        self.spec = ProjectionSpec(**self.meta["input"]["projection"])
        self.class_ids = [int(i) for i in self.meta["class_ids"]]
        self.labelset = self._check_labels(labelset)
        self.window, self.range_sigma = tuple(window), float(range_sigma)
        meta_t = {"calibration": {"temperature": temperature}} if temperature is not None else None
        self.temperature = temperature_of(meta_t or self.meta, self.path.with_suffix(".json"))
        self.confusion = (
            None
            if temperature is not None  # an explicit temperature: the network's own rows
            else confusion_of(self.meta, len(self.class_ids), self.path.with_suffix(".json"))
        )
        self.session = self._open(threads)

    @property
    def num_classes(self) -> int:
        return len(self.class_ids)

    @property
    def sensor(self) -> SensorGeometry:
        """The sensor geometry the model serves (:func:`model_sensor`)."""
        return model_sensor(self.meta)

    def _check_labels(self, labelset) -> LabelSet:
        mine = load_labelset(self.meta["labelset"])
        if labelset is None:
            return mine
        theirs = labelset if isinstance(labelset, LabelSet) else load_labelset(labelset)
        want = [mine.name_of(i) for i in self.class_ids]
        missing = [i for i in self.class_ids if i not in theirs.ids]
        got = [theirs.name_of(i) for i in self.class_ids if i not in missing]
        if missing or got != want:
            raise InputError(
                f"label map {theirs.name!r} does not match the model's "
                f"{mine.name!r}: output classes {want}, the label map has "
                f"{[theirs.name_of(i) for i in theirs.ids]}",
                path=self.path.with_suffix(".json"),
                field="class_ids",
            )
        return theirs

    def _open(self, threads: int):
        from mapweave.perception.onnx_session import open_onnx

        sess = open_onnx(self.path, threads)
        inp, out = sess.get_inputs()[0], sess.get_outputs()[0]
        shape = [d if isinstance(d, int) else None for d in inp.shape]
        want = [None, 6, self.spec.rows, self.spec.cols]
        if len(shape) != 4 or shape[1:] != want[1:]:
            raise InputError(
                f"model input {inp.name} has shape {inp.shape}, the metadata "
                f"says (B, 6, {self.spec.rows}, {self.spec.cols})",
                path=self.path,
                field="input",
            )
        ch = out.shape[1] if len(out.shape) == 4 else None
        if isinstance(ch, int) and ch != self.num_classes:
            raise InputError(
                f"model outputs {ch} classes, the metadata names {self.num_classes}",
                path=self.path,
                field="class_ids",
            )
        self._in, self._out = inp.name, out.name
        return sess

    def probabilities(
        self,
        points: np.ndarray,
        intensity: np.ndarray | None = None,
        rows: np.ndarray | None = None,
        *,
        times: dict[str, float] | None = None,
    ) -> np.ndarray:
        """(N, C) float32 per-point class probabilities (rows sum to one); column ``k`` is
        label-set id ``class_ids[k]``. ``rows``: each point's image row from the sensor's
        beams (:meth:`.sensor_geometry.SensorGeometry.rows_of`), else eq. (1)'s. ``times``:
        a dict that gets the CPU seconds (``time.process_time``, all threads) of each step
        added: ``projection``, ``network``, ``backprojection``."""
        c0 = time.process_time()
        proj = project(points, intensity, self.spec, rows)
        if len(proj.row) == 0:
            return np.zeros((0, self.num_classes), np.float32)
        c1 = time.process_time()
        probs = self.session.run([self._out], {self._in: proj.image[None]})[0][0]
        c2 = time.process_time()
        if probs.shape[0] != self.num_classes:
            raise InputError(
                f"model returned {probs.shape[0]} classes, expected {self.num_classes}",
                path=self.path,
                field="probs",
            )
        out = backproject(probs, proj, window=self.window, range_sigma=self.range_sigma)
        out = apply_temperature(out, self.temperature, axis=1)
        if self.confusion is not None:
            out = confusion_likelihood(out, self.confusion)
        if times is not None:
            for k, v in (("projection", c1 - c0), ("network", c2 - c1)):
                times[k] = times.get(k, 0.0) + v
            times["backprojection"] = times.get("backprojection", 0.0) + time.process_time() - c2
        return out

    def predict(self, points: np.ndarray, intensity: np.ndarray | None = None) -> np.ndarray:
        """(N,) int64 label-set ids of the most probable class."""
        return np.asarray(self.class_ids)[self.probabilities(points, intensity).argmax(1)]


# -- point-side segmentation sources -------------------------------------------------------
class PointSegmentationSource(ABC):
    """Per-point class probabilities of a scan; column k is label-set id ``class_ids[k]``."""

    class_ids: list[int]

    @property
    def num_classes(self) -> int:
        return len(self.class_ids)

    @abstractmethod
    def probabilities(self, scan: Scan) -> np.ndarray:
        """(N, C) float32, each row summing to one."""

    def use_sensor(self, geometry: SensorGeometry) -> str | None:
        """Told the input's sensor geometry (the pipeline's first-scan estimate); returns a
        line for the log about what that changes, None when nothing (the default)."""
        return None


class OnnxPointSource(PointSegmentationSource):
    """A :class:`PointSegmenter` on each scan's points and intensities. The sensor's geometry
    is estimated from the first scan (unless ``sensor_rows`` is False or :meth:`use_sensor`
    was told one); when it has a beam table with the model's rows, the image rows are the
    sensor's beams (:meth:`.sensor_geometry.SensorGeometry.rows_of`), else eq. (1)'s."""

    def __init__(self, segmenter: PointSegmenter, *, sensor_rows: bool = True):
        self.segmenter, self.class_ids = segmenter, segmenter.class_ids
        self.sensor: SensorGeometry | None = None
        self._estimate = sensor_rows

    def use_sensor(self, geometry: SensorGeometry) -> str | None:
        self._estimate = False
        if geometry.rows != self.segmenter.spec.rows or not geometry.ring_rows:
            self.sensor = None
            return None
        self.sensor = geometry
        return f"range-image rows from the sensor's {geometry.rows} beams ({geometry.source})"

    def probabilities(self, scan: Scan, *, times: dict[str, float] | None = None) -> np.ndarray:
        """``times``: as :meth:`PointSegmenter.probabilities`'s, plus ``sensor_geometry``
        (the estimate, first scan only) and ``rows`` (each point's beam row)."""
        c0 = time.process_time()
        if self._estimate:
            from mapweave.perception.sensor_geometry import estimate_geometry

            line = self.use_sensor(estimate_geometry(scan.points, scan.ring))
            if line:
                log.info("point segmentation: %s", line)
        c1 = time.process_time()
        rows = None if self.sensor is None else self.sensor.rows_of(scan.points, scan.ring)
        if times is not None:
            times["sensor_geometry"] = times.get("sensor_geometry", 0.0) + c1 - c0
            times["rows"] = times.get("rows", 0.0) + time.process_time() - c1
        return self.segmenter.probabilities(scan.points, scan.intensity, rows, times=times)


class LabelPointSource(PointSegmentationSource):
    """The scan's own labels as probabilities: ``confidence`` on the labelled class, the rest
    shared; a fraction ``error_rate`` of points (independent, seeded by (seed, scan index))
    reports a uniformly drawn other class; unknown ids give uniform rows. With ``raw_map``
    (a label set's ``learning_map``, e.g. SemanticKITTI's) the scan's raw ids are mapped to
    class ids first."""

    def __init__(
        self,
        class_ids: list[int],
        *,
        error_rate: float = 0.0,
        confidence: float = 0.7,
        seed: int = 0,
        raw_map: LabelSet | None = None,
    ):
        C = len(class_ids)
        if C < 2 or not 0 <= error_rate <= 1 or not 1.0 / C <= confidence <= 1:
            raise InputError(
                f"need >= 2 classes, error_rate in [0, 1], confidence in [1/C, 1] "
                f"(got {C}, {error_rate}, {confidence})",
                field="point_segmentation",
            )
        self.class_ids, self.error_rate, self.seed = list(class_ids), error_rate, seed
        self.raw_map = raw_map if raw_map is not None and raw_map.learning_map else None
        self._lut = np.full(max(class_ids) + 1, C, dtype=np.int64)
        self._lut[self.class_ids] = np.arange(C)
        self._table = np.full((C + 1, C), (1.0 - confidence) / (C - 1), np.float32)
        self._table[np.arange(C), np.arange(C)] = confidence
        self._table[C] = 1.0 / C

    def probabilities(self, scan: Scan) -> np.ndarray:
        if scan.labels is None:
            raise InputError("scan has no labels", field="labels")
        lab = np.asarray(scan.labels, np.int64)
        if self.raw_map is not None:
            lab = self.raw_map.map_raw(lab).astype(np.int64)
        ok = (lab >= 0) & (lab < len(self._lut))
        k = np.where(ok, self._lut[np.clip(lab, 0, len(self._lut) - 1)], self.num_classes)
        if self.error_rate > 0:
            rng = np.random.default_rng([self.seed & 0xFFFFFFFF, max(scan.index, 0)])
            flip = (k < self.num_classes) & (rng.random(len(k)) < self.error_rate)
            k[flip] = (
                k[flip] + rng.integers(1, self.num_classes, int(flip.sum()))
            ) % self.num_classes
        return self._table[k]


POINT_SOURCES: dict[str, Callable[..., PointSegmentationSource | None]] = {}


def register_point_source(
    name: str, builder: Callable[..., PointSegmentationSource | None]
) -> None:
    """Make a source available to :func:`point_source_from_config` (``builder(section)``)."""
    POINT_SOURCES[name] = builder


def _onnx(section) -> PointSegmentationSource:
    if section.model == AUTO:
        raise InputError(
            "point_segmentation.model 'auto' picks a model from the input's scans (the "
            "pipeline does that); outside it, name a model (a shipped name or an .onnx path)",
            field="point_segmentation.model",
        )
    return OnnxPointSource(
        PointSegmenter(section.model, labelset=section.label_map, threads=section.threads)
    )


#: The label set of the ``labels`` source when neither the config nor the input names one.
DEFAULT_LABELS_LABELSET = "garage8"


def _labels(section) -> PointSegmentationSource:
    ls = load_labelset(section.label_map or DEFAULT_LABELS_LABELSET)
    return LabelPointSource(
        sorted(ls.valid_ids),
        error_rate=section.error_rate,
        confidence=section.confidence,
        seed=section.seed,
        raw_map=ls,
    )


register_point_source("onnx", _onnx)
register_point_source("labels", _labels)
register_point_source("none", lambda section: None)


def point_source_from_config(cfg) -> PointSegmentationSource | None:
    """The source named by ``point_segmentation.source`` (MapweaveConfig or the section);
    None for ``none``."""
    section = getattr(cfg, "point_segmentation", cfg)
    try:
        builder = POINT_SOURCES[section.source]
    except KeyError:
        raise ConfigError(
            f"point_segmentation.source: unknown source {section.source!r} "
            f"(known: {', '.join(sorted(POINT_SOURCES))})"
        ) from None
    return builder(section)
