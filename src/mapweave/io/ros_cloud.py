"""sensor_msgs/PointCloud2 ⇄ :class:`~mapweave.types.Scan`, vectorised with numpy structured dtypes.

Decoding handles any field layout: offsets, datatypes INT8..FLOAT64, ``count`` > 1 (first element
used), padding in ``point_step``, ``row_step`` padding of organised (height > 1) clouds, and
big-endian data. Points with a non-finite coordinate are dropped.

Per-point time (the first field named ``t``, ``time``, ``timestamp``, ``time_stamp``,
``offset_time``, ``timeoffset`` or ``time_offset``) is normalised to seconds by this rule
(see :func:`normalise_times`): the *unit* is the coarsest of s, ms, us, ns for which the spread
of the values within the sweep (max - min) is at most ``max_sweep`` — 1.5 times the topic's
message period when the reader knows it, else 1 s: Ouster ``t`` (uint32 ns, spread ~1e8 at
10 Hz) → ns, Livox ``offset_time`` (uint32 ns, also in 100 Hz packets) → ns, Velodyne ``time``
(float32 s, spread ~0.1) → s. When all points share one value the unit falls back on the type
(integers ns, floats s). The values are *absolute* when, in that unit, their minimum is closer
to the header stamp than to zero (Hesai ``timestamp``, float64 epoch seconds); otherwise they
are relative to the header stamp. ``Scan.stamp`` is the header stamp, or the earliest point time
when the header stamp is zero; ``Scan.time_offsets`` are relative to it.

Both choices are heuristics: a time field whose sweep spread is far below the message period in
its unit (e.g. integer microseconds over less than ~1/1000 of the period) is read in a coarser
unit, and a relative field whose values all lie far from zero is taken for absolute when the
header stamp is nearer.
"""

from __future__ import annotations

import logging

import numpy as np

from mapweave.errors import InputError
from mapweave.io.ros_msgs import (
    POINTFIELD_CODES,
    POINTFIELD_DTYPES,
    header_msg,
    ns_to_seconds,
    typestore,
)
from mapweave.types import Scan

log = logging.getLogger(__name__)

TIME_FIELDS = ("t", "time", "timestamp", "time_stamp", "offset_time", "timeoffset", "time_offset")
INTENSITY_FIELDS = ("intensity", "reflectivity", "i")
RING_FIELDS = ("ring", "channel", "line", "laser_id")
LABEL_FIELDS = ("label",)
SCALES = (1, 1_000, 1_000_000, 1_000_000_000)  # ticks per second of s, ms, us, ns


# -- encoding (writer) ----------------------------------------------------------------------
def cloud_msg(ns: int, scan: Scan, frame_id: str):
    """PointCloud2 with float32 x, y, z, intensity, t (s from the header stamp), uint16 label, ring.

    ``intensity``, ``t``, ``label`` and ``ring`` are present only when the scan has them; the
    time offsets are stored as float32 (~0.1 us resolution over a 1 s sweep).
    """
    cols: list[tuple[str, str, np.ndarray]] = [
        ("x", "f4", scan.points[:, 0]),
        ("y", "f4", scan.points[:, 1]),
        ("z", "f4", scan.points[:, 2]),
    ]
    if scan.intensity is not None:
        cols.append(("intensity", "f4", scan.intensity))
    if scan.time_offsets is not None:
        cols.append(("t", "f4", scan.time_offsets))
    for name, arr in (("label", scan.labels), ("ring", scan.ring)):
        if arr is not None:
            arr = np.asarray(arr)
            if len(arr) and (arr.min() < 0 or arr.max() > 65535):
                raise InputError(
                    "values must fit uint16 to be written to PointCloud2", field=f"Scan.{name}"
                )
            cols.append((name, "u2", arr))
    offsets, off = [], 0
    for _, typ, _ in cols:
        offsets.append(off)
        off += np.dtype(typ).itemsize
    step = (off + 3) // 4 * 4  # pad to 4-byte alignment
    dtype = np.dtype(
        {
            "names": [c[0] for c in cols],
            "formats": ["<" + c[1] for c in cols],
            "offsets": offsets,
            "itemsize": step,
        }
    )
    rec = np.zeros(len(scan), dtype=dtype)
    for name, _, arr in cols:
        rec[name] = arr
    t = typestore().types
    fields = [
        t["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=POINTFIELD_CODES[ty], count=1)
        for (n, ty, _), o in zip(cols, offsets, strict=True)
    ]
    return t["sensor_msgs/msg/PointCloud2"](
        header=header_msg(ns, frame_id),
        height=1,
        width=len(scan),
        fields=fields,
        is_bigendian=False,
        point_step=step,
        row_step=step * len(scan),
        data=rec.view(np.uint8).reshape(-1),
        is_dense=bool(np.isfinite(scan.points).all()),
    )


# -- decoding (reader) ----------------------------------------------------------------------
def cloud_dtype(msg, where: str) -> np.dtype:
    """The structured dtype of one point, from the message's PointFields."""
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        base = POINTFIELD_DTYPES.get(int(f.datatype))
        if base is None:
            raise InputError(
                f"field {f.name!r} has unknown PointField datatype {f.datatype}", field=where
            )
        if f.name in names or not f.name:
            continue
        if f.offset + np.dtype(base).itemsize * max(f.count, 1) > msg.point_step:
            raise InputError(
                f"field {f.name!r} (offset {f.offset}) does not fit in point_step {msg.point_step}",
                field=where,
            )
        names.append(f.name)
        formats.append(order + base)
        offsets.append(int(f.offset))
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": int(msg.point_step)}
    )


def cloud_records(msg, where: str) -> np.ndarray:
    """All points of a PointCloud2 as a flat structured array (row padding removed)."""
    dtype = cloud_dtype(msg, where)
    h, w, step, row = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    row = row if row >= w * step else w * step
    if h * w == 0:
        return np.zeros(0, dtype=dtype)
    need = (h - 1) * row + w * step
    if data.size < need:
        raise InputError(
            f"data holds {data.size} bytes, the layout {h}x{w} with point_step "
            f"{step}, row_step {row} needs {need}",
            field=where,
        )
    if row == w * step:
        return np.frombuffer(data[: h * w * step].tobytes(), dtype=dtype)
    rows = np.lib.stride_tricks.as_strided(data, shape=(h, w * step), strides=(row, 1))
    return np.frombuffer(np.ascontiguousarray(rows).tobytes(), dtype=dtype)


def _pick(names, candidates) -> str | None:
    lower = {n.lower(): n for n in names}
    return next((lower[c] for c in candidates if c in lower), None)


def _seconds(value, scale: int, is_int: bool) -> float:
    """``value / scale`` seconds; integers are split first so epoch nanoseconds stay exact."""
    if not is_int:
        return float(value) / scale
    sec, rem = divmod(int(value), scale)
    return sec + rem / scale


def normalise_times(
    values: np.ndarray, header_ns: int, *, max_sweep: float = 1.0
) -> tuple[float, np.ndarray]:
    """(stamp s, offsets s from it) from raw per-point times; the rule is in the module doc."""
    v = np.asarray(values)
    header_s = ns_to_seconds(header_ns)
    if v.size == 0:
        return header_s, np.zeros(0)
    is_int = np.issubdtype(v.dtype, np.integer)
    vmin = v.min()
    rel = (v.astype(np.int64) - np.int64(vmin)) if is_int else (v.astype(np.float64) - vmin)
    spread = float(rel.max())
    if spread > 0:
        scale = next((k for k in SCALES if spread / k <= max_sweep), SCALES[-1])
    else:
        scale = SCALES[-1] if is_int else 1
    rel_s = rel.astype(np.float64) / scale
    vmin_s = _seconds(vmin, scale, is_int)
    if header_ns == 0:
        return vmin_s, rel_s
    if abs(vmin_s - header_s) < abs(vmin_s):  # absolute: closer to the header stamp than to 0
        if is_int:  # exact integer difference to the header stamp
            return header_s, rel_s + (int(vmin) * (10**9 // scale) - header_ns) / 1e9
        return header_s, rel_s + (vmin_s - header_s)
    return header_s, rel_s + vmin_s


def scan_from_cloud(msg, topic: str, index: int = -1, max_sweep: float = 1.0) -> Scan:
    """Decode a PointCloud2 into a Scan (non-finite points dropped with a warning)."""
    rec = cloud_records(msg, topic)
    names = rec.dtype.names or ()
    if not all(c in names for c in ("x", "y", "z")):
        raise InputError(
            f"PointCloud2 has no x/y/z fields (fields: {', '.join(names)})", field=topic
        )
    pts = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float32)
    finite = np.isfinite(rec["x"]) & np.isfinite(rec["y"]) & np.isfinite(rec["z"])
    header_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    if not finite.all():
        log.warning(
            "%s: dropped %d of %d points with NaN/inf coordinates (stamp %.9f)",
            topic,
            int((~finite).sum()),
            len(rec),
            ns_to_seconds(header_ns),
        )
        rec, pts = rec[finite], pts[finite]
    tname = _pick(names, TIME_FIELDS)
    stamp, offsets = ns_to_seconds(header_ns), None
    if tname is not None:
        stamp, offsets = normalise_times(rec[tname], header_ns, max_sweep=max_sweep)
    iname, rname, lname = (_pick(names, c) for c in (INTENSITY_FIELDS, RING_FIELDS, LABEL_FIELDS))
    return Scan(
        stamp=stamp,
        points=pts,
        intensity=None if iname is None else rec[iname].astype(np.float32),
        time_offsets=offsets,
        ring=None if rname is None else rec[rname].astype(np.int32),
        labels=None if lname is None else rec[lname].astype(np.int32),
        frame_id=msg.header.frame_id or "lidar",
        index=index,
    )
