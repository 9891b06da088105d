"""The garage's optional ``loop`` route (Scene.routes): closed, clear of the world, opt-in."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from mapweave.sim.mission import MissionSpec, agent_plans
from mapweave.sim.raycast import distance_to_surfaces
from mapweave.sim.scenarios import build_scene

sys.path.insert(0, str(Path(__file__).resolve().parent))
import sim_session  # noqa: E402


def test_loop_route_comes_back_over_its_start_and_keeps_clear():
    scene, t, T = sim_session.loop_poses()
    p, heading = T[:, :3, 3], T[:, :3, 0]
    assert distance_to_surfaces(scene.world, p[::10]).min() > 0.4  # the robot rides at 0.45 m
    far = np.linalg.norm(p - p[0], axis=1)
    assert far.max() > 70  # around the aisles (the far end is at x = 96, start at x = 20)
    late = np.flatnonzero(t > t[-1] / 2)
    k = late[np.argmin(far[late])]
    assert far[k] < 0.2 and heading[k] @ heading[0] > 0.999  # over the start, same heading
    assert p[-1, 0] - p[0, 0] > 5  # ... and on past it, along the first aisle
    assert abs(p[-1, 1] - p[0, 1]) < 0.1


def test_agents_do_not_fly_the_optional_routes():
    scene = build_scene("garage", 0)
    assert set(scene.routes) == {"loop"}
    names = [p.name for p in agent_plans(scene, 4)]
    assert names == ["ugv0", "ugv1", "ugv2", "ugv3"]
    assert all(p.name != "ugv-loop" for p in agent_plans(scene, MissionSpec(agents=6).agents))
    canyon = build_scene("urban-canyon", 0)
    assert set(canyon.routes) == {"drive"}  # the randomized training drives' street lines
    plans = agent_plans(canyon, MissionSpec(agents=6).agents)
    assert all(p.name != "drive" for p in plans) and len(plans) == 6


def test_drift_is_the_injected_one():
    """Hand-computed: a straight 10 m drive with 1e-3 rad/m extra yaw, +2 % scale."""
    gt = np.array([np.eye(4) for _ in range(11)])
    gt[:, 0, 3] = np.arange(11.0)
    odo = sim_session.drifted(gt, 1e-3, 0.02)
    yaw = np.arctan2(odo[-1][1, 0], odo[-1][0, 0])
    assert abs(yaw - 10e-3) < 1e-12
    # step k moves 1.02 m along the heading after k-1 yaw increments of 1e-3 rad
    exp = sum(1.02 * np.array([np.cos(j * 1e-3), np.sin(j * 1e-3)]) for j in range(10))
    np.testing.assert_allclose(odo[-1][:2, 3], exp, atol=1e-12)
