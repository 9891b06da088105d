"""Evaluation: trajectory errors, marker distances, map quality, segmentation and fusion metrics.

Submodules are imported on demand (``from mapweave.eval.trajectory import ate``) so that
importing :mod:`mapweave.eval` stays cheap. Every function here takes arrays or
:class:`~mapweave.types.Trajectory` objects and returns result dataclasses; reading files and
printing tables is left to :mod:`mapweave.commands.eval_cmd` and the report.
"""

from __future__ import annotations


def check_number(
    value, field: str, *, gt: float | None = None, ge: float | None = None, le: float | None = None
) -> float:
    """``value`` as a float, guaranteed finite and within the given bounds; else InputError
    naming ``field`` and the allowed range (the metrics' parameters from the command line)."""
    import math

    from mapweave.errors import InputError

    v = float(value)
    lo = f"> {gt:g}" if gt is not None else f">= {ge:g}" if ge is not None else ""
    hi = f"<= {le:g}" if le is not None else ""
    want = " and ".join(x for x in (lo, hi) if x) or "finite"
    if (
        not math.isfinite(v)
        or (gt is not None and not v > gt)
        or (ge is not None and not v >= ge)
        or (le is not None and not v <= le)
    ):
        raise InputError(f"{field} must be {want}, got {value}", field=field)
    return v
