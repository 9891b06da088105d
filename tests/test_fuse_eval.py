"""Mission evaluation helpers (mapweave.eval.mission) on hand-made inputs."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mapweave.eval.mission import meeting_point
from mapweave.geometry import make_pose


def _agent(name, positions):
    return SimpleNamespace(agent=name, poses=np.stack([make_pose(np.eye(3), p) for p in positions]))


def test_meeting_point_is_the_centroid_of_the_agents_edge_keyframes():
    b = _agent("uav1", [(0, 0, 0), (10, 0, 0), (20, 0, 0), (30, 2, 0)])
    res = SimpleNamespace(
        edges=[
            {"a": ["uav0", 4], "b": ["uav1", 2]},
            {"a": ["uav1", 3], "b": ["uav0", 5]},
            {"a": ["uav1", 3], "b": ["uav2", 1]},  # the same keyframe counts once
            {"a": ["uav0", 1], "b": ["uav0", 7]},  # intra-agent: not a meeting
        ]
    )
    np.testing.assert_allclose(meeting_point(res, b), [25.0, 1.0, 0.0])
    assert meeting_point(res, _agent("uav3", [(0, 0, 0)])) is None
