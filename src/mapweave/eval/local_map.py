"""Figures of one agent's local map against the ground truth its input carries.

:func:`add_ate` is what ``mapweave map`` and ``mapweave odometry`` hand the agent pipeline as its
``evaluate`` step (:class:`mapweave.pipeline.agent.AgentPipeline`): the pipeline itself sits
below evaluation and computes no figures.
"""

from __future__ import annotations

from mapweave.errors import InputError
from mapweave.eval.trajectory import ate
from mapweave.pipeline.local_map import LocalMap

#: Largest stamp difference (s) at which an estimated pose is matched to a ground-truth one.
MAX_STAMP_DIFF_S = 0.02


def add_ate(local: LocalMap) -> None:
    """Set ``local.ate`` (the ATE summary, :meth:`mapweave.eval.trajectory.PoseErrorResult.to_dict`)
    when the input gave ground truth and the trajectory has 3 poses or more; a note (in the
    session's manifest) says why when the poses cannot be matched."""
    if local.ground_truth is None or len(local.trajectory) < 3:
        return
    try:
        local.ate = ate(local.ground_truth, local.trajectory, max_diff=MAX_STAMP_DIFF_S).to_dict()
    except InputError as e:
        local.note(f"ATE not computed: {e.bare_message}")
