"""PCD (Point Cloud Library) files: read and write ascii, binary and binary_compressed.

Fields may come in any order with types F (float 2/4/8), U and I (1/2/4/8 bytes) and COUNT > 1
(returned as (N, COUNT) arrays); padding fields named ``_`` are skipped. ``binary_compressed``
data is LZF-compressed and stored field by field (all of field 0, then all of field 1, ...);
the LZF codec here is a small numba loop (compiled on first use).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_open

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
ENCODINGS = ("ascii", "binary", "binary_compressed")
_TYPES = {
    ("F", 2): "f2",
    ("F", 4): "f4",
    ("F", 8): "f8",
    ("U", 1): "u1",
    ("U", 2): "u2",
    ("U", 4): "u4",
    ("U", 8): "u8",
    ("I", 1): "i1",
    ("I", 2): "i2",
    ("I", 4): "i4",
    ("I", 8): "i8",
}
_REQUIRED = ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT", "POINTS", "DATA")
_MAX_HEADER_LINES = 64


@dataclass
class PcdHeader:
    fields: list[str]
    sizes: list[int]
    types: list[str]
    counts: list[int]
    width: int
    height: int
    points: int
    data: str
    viewpoint: list[float] = field(default_factory=lambda: [0, 0, 0, 1, 0, 0, 0])
    data_offset: int = 0  # byte offset of the data after the DATA line

    def dtype(self) -> np.dtype:
        """Little-endian structured dtype of one point; padding fields get unique names."""
        names, formats = [], []
        for i, (name, size, typ, count) in enumerate(
            zip(self.fields, self.sizes, self.types, self.counts, strict=True)
        ):
            names.append(f"_pad{i}" if name == "_" else name)
            base = "<" + _TYPES[(typ, size)]
            formats.append((base, (count,)) if count > 1 else base)
        return np.dtype({"names": names, "formats": formats})


def _header_error(path, msg, key=None):
    return InputError(f"corrupt PCD header: {msg}", path=path, field=key)


def _ints(path, key, values) -> list[int]:
    try:
        return [int(v) for v in values]
    except ValueError as e:
        raise _header_error(path, f"{key} must be integers, got {' '.join(values)}", key) from e


def parse_header(raw: bytes, path: Path) -> PcdHeader:
    """Parse the text header at the start of ``raw`` (the whole file or its first bytes)."""
    entries: dict[str, list[str]] = {}
    offset = 0
    for _ in range(_MAX_HEADER_LINES):
        end = raw.find(b"\n", offset)
        if end < 0:
            raise _header_error(path, "ends before a DATA line")
        line = raw[offset:end].decode("ascii", "replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        entries[key.upper()] = values
        if key.upper() == "DATA":
            break
    for key in _REQUIRED:
        if key not in entries:
            raise _header_error(path, f"missing {key} line", key)
    names = entries["FIELDS"]
    n = len(names)
    sizes = _ints(path, "SIZE", entries["SIZE"])
    types = [t.upper() for t in entries["TYPE"]]
    counts = _ints(path, "COUNT", entries.get("COUNT", ["1"] * n))
    for key, vals in (("SIZE", sizes), ("TYPE", types), ("COUNT", counts)):
        if len(vals) != n:
            raise _header_error(path, f"{len(vals)} {key} entries for {n} FIELDS", key)
    for name, size, typ in zip(names, sizes, types, strict=True):
        if (typ, size) not in _TYPES:
            raise _header_error(
                path, f"field {name!r} has unsupported TYPE {typ} SIZE {size}", "TYPE"
            )
    (width,), (height,), (points,) = (
        _ints(path, k, entries[k][:1] or ["x"]) for k in ("WIDTH", "HEIGHT", "POINTS")
    )
    if width * height != points:
        raise _header_error(path, f"POINTS {points} != WIDTH*HEIGHT {width * height}", "POINTS")
    data = (entries["DATA"] or [""])[0].lower()
    if data not in ENCODINGS:
        raise _header_error(path, f"DATA {data!r} is not one of {ENCODINGS}", "DATA")
    vp = [float(v) for v in entries.get("VIEWPOINT", [0, 0, 0, 1, 0, 0, 0])]
    return PcdHeader(names, sizes, types, counts, width, height, points, data, vp, offset)


def read_pcd_header(path: str | Path) -> PcdHeader:
    """The header only (cheap: reads the first few kB)."""
    path = Path(path)
    with path.open("rb") as f:
        return parse_header(f.read(8192), path)


def _decode_ascii(body: bytes, hdr: PcdHeader, dt: np.dtype, path: Path) -> np.ndarray:
    tokens = np.array(body.split())
    width = sum(hdr.counts)
    if tokens.size != hdr.points * width:
        raise InputError(
            f"ascii data holds {tokens.size} values, header promises "
            f"{hdr.points} points x {width} values",
            path=path,
            field="DATA",
        )
    table = tokens.reshape(hdr.points, width)
    out = np.empty(hdr.points, dtype=dt)
    col = 0
    for name, count in zip(dt.names, hdr.counts, strict=True):
        kind = dt[name].base
        try:
            vals = table[:, col : col + count].astype(np.float64 if kind.kind == "f" else kind)
        except ValueError as e:
            raise InputError(f"bad value in field {name!r}: {e}", path=path, field=name) from e
        out[name] = vals if count > 1 else vals[:, 0]
        col += count
    return out


def _decode_compressed(body: bytes, hdr: PcdHeader, dt: np.dtype, path: Path) -> np.ndarray:
    if len(body) < 8:
        raise InputError("binary_compressed data is truncated (no size words)", path=path)
    csize, usize = np.frombuffer(body[:8], dtype="<u4")
    if len(body) < 8 + csize:
        raise InputError(
            f"binary_compressed data truncated: {len(body) - 8} of {csize} bytes",
            path=path,
            field="DATA",
        )
    if usize != hdr.points * dt.itemsize:
        raise InputError(
            f"uncompressed size {usize} != {hdr.points} points x {dt.itemsize} bytes",
            path=path,
            field="DATA",
        )
    raw = lzf_decompress(np.frombuffer(body, np.uint8, int(csize), 8), int(usize))
    if raw is None:
        raise InputError("LZF data is corrupt", path=path, field="DATA")
    out = np.empty(hdr.points, dtype=dt)
    start = 0
    for name in dt.names:
        nbytes = dt[name].itemsize * hdr.points
        out[name] = raw[start : start + nbytes].view(dt[name].base).reshape(out[name].shape)
        start += nbytes
    return out


def read_pcd(path: str | Path) -> dict[str, np.ndarray]:
    """All non-padding fields of a PCD file: name -> (N,) or (N, COUNT) array."""
    path = Path(path)
    raw = path.read_bytes()
    hdr = parse_header(raw, path)
    dt = hdr.dtype()
    body = raw[hdr.data_offset :]
    if hdr.data == "ascii":
        table = _decode_ascii(body, hdr, dt, path)
    elif hdr.data == "binary":
        need = hdr.points * dt.itemsize
        if len(body) < need:
            raise InputError(
                f"binary data truncated: {len(body)} of {need} bytes "
                f"({hdr.points} points x {dt.itemsize})",
                path=path,
                field="DATA",
            )
        table = np.frombuffer(body, dtype=dt, count=hdr.points)
    else:
        table = _decode_compressed(body, hdr, dt, path)
    return {n: table[n].copy() for n in dt.names if not n.startswith("_pad")}  # own, writable


def _field_spec(name: str, arr: np.ndarray) -> tuple[str, int, str, int]:
    kind = {"f": "F", "u": "U", "i": "I", "b": "U"}.get(arr.dtype.kind)
    if kind is None or (kind, arr.dtype.itemsize) not in _TYPES:
        raise InputError(f"cannot store dtype {arr.dtype} in PCD", field=name)
    return name, arr.dtype.itemsize, kind, 1 if arr.ndim == 1 else arr.shape[1]


def write_pcd(
    path: str | Path,
    fields: dict[str, np.ndarray],
    encoding: str = "binary",
    viewpoint=(0, 0, 0, 1, 0, 0, 0),
) -> None:
    """Write equal-length arrays (N,) or (N, COUNT) as an unorganised PCD (HEIGHT 1)."""
    if encoding not in ENCODINGS:
        raise InputError(f"unknown PCD encoding {encoding!r} (expected {ENCODINGS})", path=path)
    arrays = {k: np.asarray(v) for k, v in fields.items()}
    arrays = {k: v.astype(np.uint8) if v.dtype == bool else v for k, v in arrays.items()}
    n = {len(v) for v in arrays.values()}
    if len(n) != 1 or any(v.ndim not in (1, 2) for v in arrays.values()):
        raise InputError("PCD fields must be (N,) or (N, COUNT) arrays of one length N", path=path)
    n = n.pop()
    specs = [_field_spec(k, v) for k, v in arrays.items()]
    head = [
        "# .PCD v0.7 - Point Cloud Data file format",
        f"# written by mapweave (format {FORMAT_VERSION})",
        "VERSION 0.7",
        "FIELDS " + " ".join(s[0] for s in specs),
        "SIZE " + " ".join(str(s[1]) for s in specs),
        "TYPE " + " ".join(s[2] for s in specs),
        "COUNT " + " ".join(str(s[3]) for s in specs),
        f"WIDTH {n}",
        "HEIGHT 1",
        "VIEWPOINT " + " ".join(f"{v:g}" for v in viewpoint),
        f"POINTS {n}",
        f"DATA {encoding}",
    ]
    header = ("\n".join(head) + "\n").encode("ascii")
    with atomic_open(path, "wb") as f:
        f.write(header)
        f.write(_encode(arrays, specs, encoding, n))


def _encode(arrays: dict[str, np.ndarray], specs, encoding: str, n: int) -> bytes:
    columns = [arrays[s[0]].astype("<" + _TYPES[(s[2], s[1])]).reshape(n, s[3]) for s in specs]
    if encoding == "ascii":
        text = None
        for c in columns:
            fmt = {4: "%.9g", 8: "%.17g", 2: "%.5g"}[c.itemsize] if c.dtype.kind == "f" else "%d"
            for k in range(c.shape[1]):
                col = np.char.mod(fmt, c[:, k])
                text = col if text is None else np.char.add(np.char.add(text, " "), col)
        return ("\n".join(text.tolist()) + "\n").encode("ascii") if n else b""
    if encoding == "binary":
        dt = np.dtype([(f"f{i}", c.dtype, (c.shape[1],)) for i, c in enumerate(columns)])
        table = np.empty(n, dtype=dt)
        for i, c in enumerate(columns):
            table[f"f{i}"] = c
        return table.tobytes()
    raw = np.frombuffer(b"".join(c.tobytes() for c in columns), dtype=np.uint8)
    packed = lzf_compress(raw)
    return np.array([len(packed), len(raw)], dtype="<u4").tobytes() + packed.tobytes()


# -- LZF (liblzf format: literal runs of <= 32 bytes, back references of 3..264 bytes) --------
_LZF_CACHE: dict[str, object] = {}


def _lzf_kernels():
    """Compile the LZF loops with numba once per process (cached on disk by numba)."""
    if not _LZF_CACHE:
        import numba

        _LZF_CACHE["dec"] = numba.njit(cache=True)(_lzf_decompress_loop)
        _LZF_CACHE["enc"] = numba.njit(cache=True)(_lzf_compress_loop)
    return _LZF_CACHE["dec"], _LZF_CACHE["enc"]


def _lzf_decompress_loop(src, out):  # pragma: no cover - runs compiled
    """Decode ``src`` into ``out``; returns the bytes written, or -1 on corrupt input."""
    ip, op, n, m = 0, 0, len(src), len(out)
    while ip < n:
        ctrl = src[ip]
        ip += 1
        if ctrl < 32:
            length = ctrl + 1
            if ip + length > n or op + length > m:
                return -1
            out[op : op + length] = src[ip : ip + length]
            ip += length
            op += length
        else:
            length = ctrl >> 5
            if length == 7:
                if ip >= n:
                    return -1
                length += src[ip]
                ip += 1
            if ip >= n:
                return -1
            ref = op - ((ctrl & 0x1F) << 8) - src[ip] - 1
            ip += 1
            length += 2
            if ref < 0 or op + length > m:
                return -1
            for k in range(length):  # byte by byte: source and target may overlap
                out[op + k] = out[ref + k]
            op += length
    return op


def _lzf_compress_loop(src, out):  # pragma: no cover - runs compiled
    """Greedy LZF with a 3-byte hash table; returns the compressed length.

    ``op`` always leaves one byte free before the pending literal run for its control byte.
    """
    n = len(src)
    htab = np.full(1 << 14, -1, np.int64)
    ip, op, lit = 0, 1, 0
    while ip < n:
        ref, off = -1, 0
        if ip + 2 < n:
            h = (np.int64(src[ip]) << 16) | (np.int64(src[ip + 1]) << 8) | src[ip + 2]
            h = ((h * 2654435761) >> 18) & 0x3FFF
            ref = htab[h]
            htab[h] = ip
            off = ip - ref - 1
        if (
            ref >= 0
            and off < 8192
            and src[ref] == src[ip]
            and src[ref + 1] == src[ip + 1]
            and src[ref + 2] == src[ip + 2]
        ):
            maxlen = min(264, n - ip)
            length = 3
            while length < maxlen and src[ref + length] == src[ip + length]:
                length += 1
            if lit:
                out[op - lit - 1] = lit - 1
            else:
                op -= 1  # drop the unused control byte
            code = length - 2
            if code < 7:
                out[op] = (code << 5) | (off >> 8)
                op += 1
            else:
                out[op] = (7 << 5) | (off >> 8)
                out[op + 1] = code - 7
                op += 2
            out[op] = off & 0xFF
            op += 2  # the match's last byte, then room for the next control byte
            lit = 0
            ip += length
        else:
            out[op] = src[ip]
            op += 1
            lit += 1
            ip += 1
            if lit == 32:
                out[op - lit - 1] = 31
                lit = 0
                op += 1
    if lit:
        out[op - lit - 1] = lit - 1
    else:
        op -= 1
    return op


def lzf_decompress(src: np.ndarray, size: int) -> np.ndarray | None:
    """Decompress LZF bytes to exactly ``size`` bytes; None when the data is corrupt."""
    dec, _ = _lzf_kernels()
    out = np.empty(size, np.uint8)
    src = np.require(src, np.uint8, ["C", "W"])  # one compiled signature (writable C array)
    return out if dec(src, out) == size else None


def lzf_compress(src: np.ndarray) -> np.ndarray:
    """LZF-compress a uint8 array (never more than ``n + n/32 + 1`` bytes)."""
    _, enc = _lzf_kernels()
    src = np.require(src, np.uint8, ["C", "W"])
    out = np.empty(len(src) + len(src) // 32 + 16, np.uint8)
    return out[: enc(src, out)].copy()
