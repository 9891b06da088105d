"""The one reader of ``.npz`` files (keyframe clouds, maps, submaps, label exports, datasets).

:func:`load_npz` reads every array eagerly, so a truncated or corrupt archive (``BadZipFile``,
``EOFError``, a zlib error, a short member) fails here, as an :class:`InputError` naming the file
and, where one is to blame, the array -- never later as a traceback in the middle of a stage.
"""

from __future__ import annotations

import zipfile
import zlib
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from mapweave.errors import InputError

#: What a damaged archive raises somewhere inside numpy / zipfile / zlib.
_CORRUPT = (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, KeyError)

#: dtype kinds accepted for a ``dtypes`` entry: "f" float, "i" signed, "u" unsigned, "b" bool,
#: "U"/"S" strings; a kind string like "iu" accepts either.
DTYPE_KINDS = {"float": "f", "int": "iu", "bool": "b", "str": "US", "number": "fiub"}


def load_npz(
    path: str | Path,
    *,
    required: Iterable[str] = (),
    dtypes: Mapping[str, str] | None = None,
    what: str = ".npz file",
    newest_version: int | None = None,
) -> dict[str, np.ndarray]:
    """All arrays of the ``.npz`` at ``path`` as a dict (no pickles).

    Guarantees: the file exists and is a complete archive (else ``InputError(path=path)``);
    every name in ``required`` is present (else ``InputError(field=NAME)``); every array named in
    ``dtypes`` has that kind -- one of :data:`DTYPE_KINDS` (``"float"``, ``"int"``, ``"bool"``,
    ``"str"``, ``"number"``) -- else ``InputError(field=NAME)``. With ``newest_version``, a
    ``format_version`` array newer than it is refused
    (:func:`mapweave.io.versions.check_format_version`). ``what`` words the messages
    ("keyframe cloud", "global map").
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found", path=path)
    field = None
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {}
            for field in z.files:
                data[field] = z[field]
    except _CORRUPT as e:
        detail = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        where = f" (array {field!r})" if field else ""
        raise InputError(
            f"not a readable {what}: truncated or corrupt{where} ({detail})",
            path=path,
            field=field,
        ) from None
    if newest_version is not None and "format_version" in data:
        from mapweave.io.versions import check_format_version

        check_format_version(data["format_version"], newest_version, path=path, what=what)
    require_arrays(data, required, path=path, what=what)
    check_dtypes(data, dtypes or {}, path=path)
    return data


def require_arrays(data: Mapping, names: Iterable[str], *, path: Path, what: str) -> None:
    """InputError(field=first missing) unless every one of ``names`` is in ``data``."""
    missing = [k for k in names if k not in data]
    if missing:
        raise InputError(
            f"{what} lacks the array(s) {', '.join(missing)}", path=path, field=missing[0]
        )


def check_dtypes(data: Mapping, dtypes: Mapping[str, str], *, path: Path) -> None:
    """InputError(field=NAME) for an array of ``data`` whose dtype is not of its kind."""
    for k, kind in dtypes.items():
        if k not in data:
            continue
        kinds = DTYPE_KINDS[kind]
        if data[k].dtype.kind not in kinds:
            raise InputError(
                f"array {k!r} has dtype {data[k].dtype}, expected {kind}", path=path, field=k
            )
