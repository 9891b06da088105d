"""PLY files: read and write the vertex element (ascii, binary_little_endian, binary_big_endian).

The vertex element may hold any scalar properties in any order; elements before it (rare) are
skipped when they have only scalar properties, and elements after it (faces, ...) are ignored.
Implemented with numpy structured dtypes (no plyfile dependency).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_open

FORMAT_VERSION = 1
ENCODINGS = ("ascii", "binary_little_endian", "binary_big_endian")
_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_NAMES = {
    "i1": "char",
    "u1": "uchar",
    "i2": "short",
    "u2": "ushort",
    "i4": "int",
    "u4": "uint",
    "f4": "float",
    "f8": "double",
}


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list[tuple[str, str]] = field(default_factory=list)  # (name, numpy code)
    has_list: bool = False


@dataclass
class PlyHeader:
    encoding: str
    elements: list[PlyElement]
    comments: list[str]
    data_offset: int

    def vertex(self, path: Path) -> tuple[PlyElement, int]:
        """The vertex element and its position among the elements."""
        for i, e in enumerate(self.elements):
            if e.name == "vertex":
                return e, i
        raise InputError("PLY file has no 'vertex' element", path=path, field="element")


def _err(path: Path, msg: str, n: int) -> InputError:
    return InputError(f"corrupt PLY header: {msg}", path=path, field=f"header line {n}")


def parse_header(raw: bytes, path: Path) -> PlyHeader:
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise InputError("not a PLY file (no 'ply' magic or no end_header)", path=path)
    nl = raw.find(b"\n", end)
    offset = len(raw) if nl < 0 else nl + 1
    lines = raw[:end].decode("ascii", "replace").splitlines()
    encoding, elements, comments = None, [], []
    for n, line in enumerate(lines[1:], start=2):
        tok = line.split()
        if not tok or tok[0] in ("obj_info",):
            continue
        if tok[0] == "comment":
            comments.append(line[len("comment") :].strip())
        elif tok[0] == "format":
            if len(tok) < 2 or tok[1] not in ENCODINGS:
                raise _err(path, f"unknown format {line!r}", n)
            encoding = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise _err(path, f"malformed element line {line!r}", n)
            elements.append(PlyElement(tok[1], int(tok[2])))
        elif tok[0] == "property":
            if not elements:
                raise _err(path, "property before any element", n)
            if len(tok) >= 2 and tok[1] == "list":
                elements[-1].has_list = True
                continue
            if len(tok) != 3 or tok[1] not in _TYPES:
                raise _err(path, f"unsupported property {line!r}", n)
            elements[-1].properties.append((tok[2], _TYPES[tok[1]]))
        else:
            raise _err(path, f"unknown keyword {tok[0]!r}", n)
    if encoding is None:
        raise InputError("corrupt PLY header: no format line", path=path, field="format")
    return PlyHeader(encoding, elements, comments, offset)


def read_ply_header(path: str | Path) -> PlyHeader:
    path = Path(path)
    with path.open("rb") as f:
        return parse_header(f.read(16384), path)


def _dtype(elem: PlyElement, order: str) -> np.dtype:
    return np.dtype([(name, order + code) for name, code in elem.properties])


def _skip_bytes(hdr: PlyHeader, upto: int, path: Path) -> int:
    """Bytes taken by the (binary, scalar-only) elements before element ``upto``."""
    skipped = 0
    for e in hdr.elements[:upto]:
        if e.has_list:
            raise InputError(
                f"element {e.name!r} with list properties before 'vertex' is not supported",
                path=path,
                field="element",
            )
        skipped += e.count * _dtype(e, "<").itemsize
    return skipped


def read_ply(path: str | Path) -> dict[str, np.ndarray]:
    """The vertex properties of a PLY file: name -> (N,) array (native byte order)."""
    path = Path(path)
    raw = path.read_bytes()
    hdr = parse_header(raw, path)
    vert, pos = hdr.vertex(path)
    if vert.has_list:
        raise InputError(
            "list properties in the vertex element are not supported", path=path, field="vertex"
        )
    body = raw[hdr.data_offset :]
    if hdr.encoding == "ascii":
        lines = body.split(b"\n")
        first = sum(e.count for e in hdr.elements[:pos])
        rows = lines[first : first + vert.count]
        if len(rows) < vert.count or (rows and not rows[-1].strip()):
            raise InputError(
                f"ascii data truncated: fewer than {vert.count} vertex lines",
                path=path,
                field="vertex",
            )
        tokens = b" ".join(rows).split()
        if len(tokens) != vert.count * len(vert.properties):
            raise InputError(
                f"ascii vertex data holds {len(tokens)} values, expected "
                f"{vert.count} x {len(vert.properties)}",
                path=path,
                field="vertex",
            )
        table = np.array(tokens, dtype=bytes).reshape(vert.count, len(vert.properties))
        out = {}
        for k, (name, code) in enumerate(vert.properties):
            try:
                out[name] = table[:, k].astype("f8" if code[0] == "f" else code).astype(code)
            except ValueError as e:
                raise InputError(f"bad value: {e}", path=path, field=name) from e
        return out
    order = "<" if hdr.encoding == "binary_little_endian" else ">"
    dt = _dtype(vert, order)
    start = _skip_bytes(hdr, pos, path)
    need = start + vert.count * dt.itemsize
    if len(body) < need:
        raise InputError(
            f"binary data truncated: {len(body)} of {need} bytes", path=path, field="vertex"
        )
    table = np.frombuffer(body, dtype=dt, count=vert.count, offset=start)
    return {name: table[name].astype(code) for name, code in vert.properties}


def write_ply(
    path: str | Path,
    fields: dict[str, np.ndarray],
    encoding: str = "binary_little_endian",
    comments: tuple[str, ...] = (),
) -> None:
    """Write equal-length (N,) arrays as the vertex element of a PLY file."""
    if encoding not in ENCODINGS:
        raise InputError(f"unknown PLY encoding {encoding!r} (expected {ENCODINGS})", path=path)
    arrays = {k: np.asarray(v) for k, v in fields.items()}
    arrays = {k: v.astype(np.uint8) if v.dtype == bool else v for k, v in arrays.items()}
    lengths = {len(v) for v in arrays.values()}
    if len(lengths) != 1 or any(v.ndim != 1 for v in arrays.values()):
        raise InputError("PLY vertex properties must be (N,) arrays of one length", path=path)
    n = lengths.pop()
    for k, v in arrays.items():
        if v.dtype.str[1:] not in _NAMES:
            raise InputError(f"cannot store dtype {v.dtype} in PLY", path=path, field=k)
    head = ["ply", f"format {encoding} 1.0", f"comment mapweave format {FORMAT_VERSION}"]
    head += [f"comment {c}" for c in comments]
    head.append(f"element vertex {n}")
    head += [f"property {_NAMES[v.dtype.str[1:]]} {k}" for k, v in arrays.items()]
    head.append("end_header")
    with atomic_open(path, "wb") as f:
        f.write(("\n".join(head) + "\n").encode("ascii"))
        f.write(_encode(arrays, encoding, n))


def _encode(arrays: dict[str, np.ndarray], encoding: str, n: int) -> bytes:
    if encoding == "ascii":
        text = None
        for v in arrays.values():
            fmt = {4: "%.9g", 8: "%.17g"}[v.itemsize] if v.dtype.kind == "f" else "%d"
            col = np.char.mod(fmt, v)
            text = col if text is None else np.char.add(np.char.add(text, " "), col)
        return ("\n".join(text.tolist()) + "\n").encode("ascii") if n else b""
    order = "<" if encoding == "binary_little_endian" else ">"
    dt = np.dtype([(k, order + v.dtype.str[1:]) for k, v in arrays.items()])
    table = np.empty(n, dtype=dt)
    for k, v in arrays.items():
        table[k] = v
    return table.tobytes()
