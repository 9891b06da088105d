"""Label sets as data: names, ids and colours, with built-ins loaded from ``data/labelsets.yaml``.

Built-ins: ``cityscapes19`` (image segmentation), ``garage8`` (the indoor-garage classes) and
``semantickitti`` (its 19 training classes, with the raw-id ``learning_map``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np

from mapweave.errors import InputError

#: The newest label-set file version this reader knows (``data/labelsets.yaml`` carries it).
FORMAT_VERSION = 1


@dataclass(frozen=True)
class LabelSet:
    """An ordered set of classes. ``ids[i]`` is the id of class ``names[i]``."""

    name: str
    ids: tuple[int, ...]
    names: tuple[str, ...]
    colors: tuple[tuple[int, int, int], ...]
    ignore: frozenset[int] = frozenset()
    learning_map: dict[int, int] = field(default_factory=dict)
    raw_names: dict[int, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def num_classes(self) -> int:
        """Classes that count (ignored ids excluded)."""
        return sum(1 for i in self.ids if i not in self.ignore)

    @property
    def valid_ids(self) -> tuple[int, ...]:
        return tuple(i for i in self.ids if i not in self.ignore)

    def id_of(self, name: str) -> int:
        try:
            return self.ids[self.names.index(name)]
        except ValueError:
            raise InputError(
                f"class {name!r} is not in label set {self.name!r} (known: {', '.join(self.names)})"
            ) from None

    def name_of(self, class_id: int) -> str:
        try:
            return self.names[self.ids.index(int(class_id))]
        except ValueError:
            return f"unknown-{class_id}"

    def color_lut(self, size: int | None = None) -> np.ndarray:
        """A (size, 3) uint8 table mapping class id to colour (unknown ids black)."""
        n = size or (max(self.ids) + 1)
        lut = np.zeros((n, 3), dtype=np.uint8)
        for i, c in zip(self.ids, self.colors, strict=True):
            if i < n:
                lut[i] = c
        return lut

    def map_raw(self, raw: np.ndarray) -> np.ndarray:
        """Map raw ids (e.g. SemanticKITTI's) to training ids with ``learning_map``; unknown → 0."""
        if not self.learning_map:
            return np.asarray(raw)
        raw = np.asarray(raw).astype(np.int64)
        lut = np.zeros(max(max(self.learning_map), int(raw.max(initial=0))) + 1, dtype=np.int32)
        for k, v in self.learning_map.items():
            lut[k] = v
        return lut[raw]

    def canonical_raw(self) -> dict[int, int]:
        """Training id -> the raw id written for a point relabelled to that class: the smallest
        raw id that ``learning_map`` maps to it and whose raw name is not a ``moving-`` one
        (car -> 10, not 252); the smallest raw id at all when every one is ``moving-``."""
        out: dict[int, int] = {}
        for raw in sorted(self.learning_map, key=lambda r: (self._is_moving(r), r)):
            out.setdefault(self.learning_map[raw], raw)
        return out

    def _is_moving(self, raw: int) -> bool:
        return self.raw_names.get(raw, "").startswith("moving-")

    def to_raw(self, ids: np.ndarray, original: np.ndarray | None = None) -> np.ndarray:
        """Label-set ids back to raw ids (the inverse of :meth:`map_raw`), int64.

        Where ``original`` (the raw ids the points were read with) maps to the same id, the
        original raw id is kept (a moving-car stays 252); elsewhere the id's
        :meth:`canonical_raw`. Negative ids (unlabelled) count as 0 (SemanticKITTI's
        "unlabeled"). An id that no raw id maps to is an InputError.
        """
        ids = np.maximum(np.asarray(ids, np.int64), 0)
        canon = self.canonical_raw()
        missing = sorted(set(np.unique(ids).tolist()) - set(canon))
        if missing:
            raise InputError(
                f"label set {self.name!r}: no raw id maps to class id(s) {missing}",
                field="learning_map",
            )
        lut = np.zeros(max(canon) + 1, np.int64)
        lut[list(canon)] = list(canon.values())
        raw = lut[ids]
        if original is not None:
            original = np.asarray(original, np.int64).reshape(ids.shape)
            keep = self.map_raw(original) == ids
            raw[keep] = original[keep]
        return raw

    @staticmethod
    def from_dict(name: str, d: dict) -> LabelSet:
        try:
            classes = d["classes"]
            ids = tuple(int(c[0]) for c in classes)
            names = tuple(str(c[1]) for c in classes)
            colors = tuple(tuple(int(v) for v in c[2]) for c in classes)
        except (KeyError, IndexError, TypeError, ValueError) as e:
            raise InputError(
                f"label set {name!r}: each class must be [id, name, [r, g, b]] ({e})",
                field="classes",
            ) from None
        if len(set(ids)) != len(ids):
            raise InputError(f"label set {name!r} has duplicated ids", field="classes")
        return LabelSet(
            name=name,
            ids=ids,
            names=names,
            colors=colors,
            ignore=frozenset(int(i) for i in d.get("ignore", [])),
            learning_map={int(k): int(v) for k, v in d.get("learning_map", {}).items()},
            raw_names={int(k): str(v) for k, v in d.get("raw_names", {}).items()},
        )

    @staticmethod
    def from_file(path: str | Path, name: str | None = None) -> LabelSet:
        """Load a label set from a YAML file (either a single set or a ``labelsets:`` mapping)."""
        import yaml

        from mapweave.io.textfile import read_text

        path = Path(path)
        try:
            doc = yaml.safe_load(read_text(path, what="label set file"))
        except yaml.YAMLError as e:
            raise InputError(f"cannot read label set: {e}", path=path) from None
        if not isinstance(doc, dict):
            raise InputError("expected a mapping", path=path)
        if "format_version" in doc:  # the built-in file has one; a user's may leave it out
            from mapweave.io.versions import check_format_version

            check_format_version(doc["format_version"], FORMAT_VERSION, path=path, what="labels")
        if "labelsets" in doc:
            sets = doc["labelsets"]
            key = name or next(iter(sets))
            if key not in sets:
                raise InputError(f"no label set {key!r} (has {', '.join(sets)})", path=path)
            return LabelSet.from_dict(key, sets[key])
        return LabelSet.from_dict(name or path.stem, doc)


@cache
def builtin(name: str) -> LabelSet:
    """One of the built-in label sets: cityscapes19, garage8, semantickitti."""
    import yaml

    text = resources.files("mapweave").joinpath("data/labelsets.yaml").read_text()
    sets = yaml.safe_load(text)["labelsets"]
    if name not in sets:
        raise InputError(f"unknown label set {name!r}; built-ins: {', '.join(sets)}")
    return LabelSet.from_dict(name, sets[name])


def load_labelset(spec: str | Path) -> LabelSet:
    """A built-in name or a path to a YAML file."""
    p = Path(spec)
    if p.suffix in (".yaml", ".yml", ".json") or p.exists():
        return LabelSet.from_file(p)
    return builtin(str(spec))
