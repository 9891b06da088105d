"""Evaluation: trajectory errors, marker distances, map quality, segmentation and fusion metrics.

Submodules are imported on demand (``from mapweave.eval.trajectory import ate``) so that
importing :mod:`mapweave.eval` stays cheap. Every function here takes arrays or
:class:`~mapweave.types.Trajectory` objects and returns result dataclasses; reading files and
printing tables is left to :mod:`mapweave.commands.eval_cmd` and the report.
"""
