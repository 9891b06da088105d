"""Evaluation: trajectory errors, marker distances, map quality, segmentation and fusion metrics.

Submodules are imported on demand (``from mapweave.eval.trajectory import ate``) so that
importing :mod:`mapweave.eval` stays cheap. The metrics take arrays or
:class:`~mapweave.types.Trajectory` objects and return result dataclasses; files are read only
by :mod:`mapweave.eval.files` and by :mod:`mapweave.eval.file_metrics` (``mapweave eval``'s
inputs, read, evaluated and laid out as tables); printing is left to the commands and the
report. :mod:`mapweave.eval.mission` evaluates a fused mission
(:class:`~mapweave.eval.mission.MissionEvaluation`).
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
