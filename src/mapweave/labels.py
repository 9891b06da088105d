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
