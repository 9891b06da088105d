"""Image semantic segmentation with onnxruntime: an RGB frame -> (h, w, C) class probabilities.

:class:`OnnxImageSegmenter` is the ``onnx`` :class:`~.segmentation_source.SegmentationSource`:
it runs a segmentation network (input (1, 3, H, W) float32, output (1, K, h, w) per-pixel
scores) and returns a probability map whose column ``c`` is label-set id ``c`` of the
session (``num_classes`` columns, the map's ``mapping.num_classes``), which
:class:`~.projection.SemanticProjector` reads (a map at another resolution than the camera is
sampled at scaled positions). No torch is imported.

Where the model's description comes from:

- a shipped model (:data:`SHIPPED`: ``urban`` = cityscapes19, trained on simulator
  urban-canyon frames; ``garage`` = garage8, trained on simulator garage frames; both
  rebuilt by ``mapweave train-imageseg``, :mod:`mapweave.learning.imageseg_run`) or any model with a
  ``<model>.json`` beside it (format ``mapweave.imagesegmodel``, written by
  :mod:`mapweave.learning.imageseg_train`): label set, channel ids, input size, normalisation.
  A ``label_map`` given as well must name the same classes (otherwise :class:`InputError`).
- a user model: ``label_map`` is required, a text file (one class name per output channel) or
  a YAML/JSON file ``{names: [...], labelset: cityscapes19, mean: [r, g, b], std: [r, g, b],
  softmax: auto}``. Names are classes of ``labelset`` (default cityscapes19); a channel named
  ``ignore`` (or null) is dropped and the rest renormalised. ``mean``/``std`` apply to RGB in
  [0, 1] (default 0 and 1). ``softmax``: ``true`` = the outputs are logits, ``false`` = already
  probabilities, ``auto`` (default) = probabilities when they are in [0, 1] and sum to one.

The frame is resized (area averaging) to the model's input size when that is fixed; a model
with dynamic height and width gets the frame at its own size.

Calibration: a model whose metadata holds ``calibration: {temperature, ece_before, ece_after,
world_seeds}`` (written by ``scripts/calibrate_segmenters.py``, fitted on simulator worlds the
model was not trained on) has its probabilities tempered at inference,
``softmax(logits / T)`` (:func:`mapweave.perception.temperature.apply_temperature`); a user
model's label map may give ``temperature`` likewise (default 1: as the model outputs them).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.labels import LabelSet, load_labelset
from mapweave.perception.onnx_session import load_model_json
from mapweave.perception.segmentation_source import SegmentationSource
from mapweave.perception.temperature import apply_temperature, temperature_of
from mapweave.types import CameraFrame

log = logging.getLogger(__name__)
FORMAT = "mapweave.imagesegmodel"
FORMAT_VERSION = 1  # the newest model metadata version this reader knows
SHIPPED = {"urban": "urban_imageseg.onnx", "garage": "garage_imageseg.onnx"}


@dataclass
class ImageModelSpec:
    """What a model's channels mean and how its input is prepared."""

    labelset: LabelSet
    channel_ids: list[int | None]  # label-set id of each output channel, None = dropped
    mean: np.ndarray  # (3,) on RGB in [0, 1]
    std: np.ndarray
    softmax: str = "auto"  # "true" | "false" | "auto"
    size: tuple[int, int] | None = None  # (h, w) from the metadata, None: from the graph
    temperature: float = 1.0  # calibration: probabilities are softmax(logits / temperature)

    @property
    def names(self) -> list[str | None]:
        return [None if i is None else self.labelset.name_of(i) for i in self.channel_ids]


def shipped_image_model(name: str) -> Path:
    """Path of a shipped image segmenter (``urban``, ``garage``)."""
    if name not in SHIPPED:
        raise InputError(
            f"unknown shipped image model {name!r} (known: {', '.join(SHIPPED)})", field="model"
        )
    path = Path(str(resources.files("mapweave") / "models" / SHIPPED[name]))
    if not path.is_file():
        raise InputError(
            f"image model {name!r} is not in this installation (build it with mapweave "
            f"train-imageseg --only {name})",
            path=path,
            field="model",
        )
    return path


def _vec3(value, path: Path, field: str, default: float) -> np.ndarray:
    v = np.asarray(default if value is None else value, dtype=np.float32).reshape(-1)
    if v.size == 1:
        v = np.repeat(v, 3)
    if v.size != 3 or not np.all(np.isfinite(v)) or (field == "std" and np.any(v <= 0)):
        raise InputError(
            f"expected 3 finite numbers (positive for std), got {value!r}", path=path, field=field
        )
    return v


def _ids_of(names: list, ls: LabelSet, path: Path) -> list[int | None]:
    ids: list[int | None] = []
    for k, n in enumerate(names):
        if n is None or str(n).lower() == "ignore":
            ids.append(None)
            continue
        if str(n) not in ls.names:
            raise InputError(
                f"output channel {k} is {n!r}, not a class of label set {ls.name!r} "
                f"(classes: {', '.join(ls.names)}; 'ignore' drops a channel)",
                path=path,
                field="names",
            )
        i = ls.id_of(str(n))
        ids.append(None if i in ls.ignore else i)
    if all(i is None for i in ids):
        raise InputError("every output channel is dropped", path=path, field="names")
    return ids


def read_model_metadata(model: Path) -> ImageModelSpec | None:
    """The ``<model>.json`` beside ``model`` (format ``mapweave.imagesegmodel``), or None."""
    path = model.with_suffix(".json")
    if not path.is_file():
        return None
    meta = load_model_json(path, FORMAT, FORMAT_VERSION)
    try:
        ls, inp = load_labelset(meta["labelset"]), meta["input"]
        ids = [int(i) for i in meta["class_ids"]]
        size = (int(inp["height"]), int(inp["width"]))
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"missing or malformed entry ({e})", path=path, field=str(e)) from e
    bad = [i for i in ids if i not in ls.valid_ids]
    if bad:
        raise InputError(f"class ids {bad} are not in {ls.name!r}", path=path, field="class_ids")
    return ImageModelSpec(
        ls,
        list(ids),
        _vec3(inp.get("mean"), path, "mean", 0.0),
        _vec3(inp.get("std"), path, "std", 1.0),
        "false" if meta.get("output", {}).get("softmax") else "true",
        size,
        temperature_of(meta, path),
    )


def read_label_map(path: str | Path) -> ImageModelSpec:
    """A user model's label map: a names file, or YAML/JSON with names and normalisation."""
    from mapweave.perception.detection import load_class_names

    path = Path(path)
    if not path.is_file():
        raise InputError("label map file not found", path=path, field="label_map")
    extra: dict = {}
    if path.suffix.lower() in (".yaml", ".yml", ".json"):
        import yaml

        try:
            extra = yaml.safe_load(path.read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError) as e:
            raise InputError(f"not valid YAML/JSON ({e})", path=path) from None
        if not isinstance(extra, dict) or "names" not in extra:
            raise InputError("expected a mapping with a 'names' list", path=path, field="names")
        names = extra["names"]
        if not isinstance(names, list) or not names:
            raise InputError("'names' must be a non-empty list", path=path, field="names")
    else:
        names = load_class_names(path)
    ls = load_labelset(extra.get("labelset") or "cityscapes19")
    softmax = str(extra.get("softmax", "auto")).lower()
    if softmax not in ("true", "false", "auto"):
        raise InputError(
            f"expected true, false or auto, got {softmax!r}", path=path, field="softmax"
        )
    return ImageModelSpec(
        ls,
        _ids_of(names, ls, path),
        _vec3(extra.get("mean"), path, "mean", 0.0),
        _vec3(extra.get("std"), path, "std", 1.0),
        softmax,
        temperature=temperature_of({"calibration": extra} if "temperature" in extra else {}, path),
    )


def _softmax(x: np.ndarray, axis: int) -> np.ndarray:
    e = np.exp(x - x.max(axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


class OnnxImageSegmenter(SegmentationSource):
    """An ONNX image segmenter. ``model``: a shipped name (``urban``) or an ``.onnx`` path.

    ``num_classes``: columns of the probability map (label-set ids 0..num_classes-1; default:
    the label set's largest valid id + 1). ``threads``: onnxruntime's intra-op threads.
    ``temperature``: replaces the metadata's calibration temperature (1.0 = the raw softmax,
    what the calibration script fits on); None keeps the metadata's.
    """

    def __init__(
        self,
        model: str | Path = "urban",
        *,
        label_map: str | Path | None = None,
        num_classes: int | None = None,
        threads: int = 2,
        temperature: float | None = None,
    ):
        path = shipped_image_model(str(model)) if str(model) in SHIPPED else Path(model)
        if not path.is_file():
            raise InputError("model file not found", path=path, field="model")
        self.path = path
        self.spec = self._spec(path, label_map)
        if temperature is not None:
            self.spec.temperature = temperature_of({"calibration": {"temperature": temperature}})
        self.labelset = self.spec.labelset
        ids = [i for i in self.spec.channel_ids if i is not None]
        self.num_classes = int(num_classes or max(self.labelset.valid_ids) + 1)
        if max(ids) >= self.num_classes:
            raise InputError(
                f"the model's label set {self.labelset.name!r} has class ids up to {max(ids)}; "
                f"the map has {self.num_classes} classes (expected num_classes >= {max(ids) + 1})",
                field="mapping.num_classes",
            )
        self._mix = np.zeros((len(self.spec.channel_ids), self.num_classes), np.float32)
        for k, i in enumerate(self.spec.channel_ids):
            if i is not None:
                self._mix[k, i] = 1.0
        self._dropped = any(i is None for i in self.spec.channel_ids)
        self.session = self._open(threads)

    @staticmethod
    def _spec(path: Path, label_map) -> ImageModelSpec:
        own = read_model_metadata(path)
        if label_map is None:
            if own is None:
                raise InputError(
                    f"a model without {path.with_suffix('.json').name} needs a label map file "
                    "(one class name per output channel)",
                    path=path,
                    field="label_map",
                )
            return own
        theirs = read_label_map(label_map)
        if own is not None and theirs.names != own.names:
            raise InputError(
                f"label map names {theirs.names} but the model's metadata says {own.names}",
                path=label_map,
                field="names",
            )
        return own or theirs

    def _open(self, threads: int):
        from mapweave.perception.onnx_session import open_onnx

        sess = open_onnx(self.path, threads)
        inp, out = sess.get_inputs()[0], sess.get_outputs()[0]
        dims = [d if isinstance(d, int) else None for d in inp.shape]
        if len(dims) != 4 or dims[1] not in (3, None):
            raise InputError(
                f"model input {inp.name} has shape {inp.shape}; expected (B, 3, H, W)",
                path=self.path,
                field="input",
            )
        self.size = (dims[2], dims[3]) if None not in dims[2:] else self.spec.size
        K = out.shape[1] if len(out.shape) == 4 else None
        if isinstance(K, int) and K != len(self.spec.channel_ids):
            raise InputError(
                f"model outputs {K} channels, the label map names {len(self.spec.channel_ids)}",
                path=self.path,
                field="names",
            )
        self._in, self._out = inp.name, out.name
        return sess

    def _prepare(self, image: np.ndarray) -> np.ndarray:
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise InputError(
                f"expected an (H, W, 3) uint8 RGB image, got shape {img.shape} {img.dtype}",
                field="image",
            )
        if self.size is not None and img.shape[:2] != tuple(self.size):
            import cv2

            img = cv2.resize(img, (self.size[1], self.size[0]), interpolation=cv2.INTER_AREA)
        x = (img.astype(np.float32) * (1.0 / 255.0) - self.spec.mean) / self.spec.std
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None])

    def segment(self, image: np.ndarray) -> np.ndarray:
        """(h, w, num_classes) float32 probabilities of an (H, W, 3) uint8 RGB image; column
        ``c`` is label-set id ``c`` (zero for classes the model does not output)."""
        out = np.asarray(self.session.run([self._out], {self._in: self._prepare(image)})[0])
        K = len(self.spec.channel_ids)
        if out.ndim != 4 or out.shape[:2] != (1, K):
            raise InputError(
                f"model returned shape {out.shape}, expected (1, {K}, h, w)",
                path=self.path,
                field="probs",
            )
        p = out[0].transpose(1, 2, 0).astype(np.float32)
        T = self.spec.temperature
        if self._needs_softmax(p):
            p = _softmax(p * np.float32(1.0 / T), axis=2)
        elif T != 1.0:
            p = apply_temperature(p, T, axis=2)
        p = p @ self._mix
        if self._dropped:
            s = p.sum(axis=2, keepdims=True)
            kept = self._mix.max(axis=0)
            p = np.where(s > 1e-6, p / np.maximum(s, 1e-6), kept / kept.sum())
        return p

    def _needs_softmax(self, p: np.ndarray) -> bool:
        if self.spec.softmax != "auto":
            return self.spec.softmax == "true"
        return not (
            p.min() >= -1e-4 and p.max() <= 1 + 1e-4 and np.allclose(p.sum(axis=2), 1.0, atol=1e-3)
        )

    def probabilities(self, frame: CameraFrame) -> np.ndarray:
        return self.segment(frame.image)

    def predict(self, image: np.ndarray) -> np.ndarray:
        """(h, w) int64 label-set id of the most probable class per pixel."""
        return self.segment(image).argmax(axis=2)
