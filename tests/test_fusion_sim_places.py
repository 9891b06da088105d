"""Issue 22 on the simulator: agents without classes or landmarks, flying at different heights
with different LiDARs, are matched by geometry alone and anchored.

Two drones on one street of the urban canyon, towards each other: uav0 with an Ouster OS1-64
at 9 m, uav1 with a Livox Mid-360 (non-repetitive pattern) at 2.5 m. Mapped with no
perception (no landmarks), no LiDAR point segmentation and the simulator's label images
removed, so the maps have no classes. ``max_registrations`` is below the number of keyframe
pairs, so the ranking decides which are registered. Ground truth (the simulator's poses) is
read only by the evaluation."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.slow

ROUTES = [[(16, -2, 0.2), (16, -2, 9), (0, -2, 9)], [(8, 1.5, 0.2), (8, 1.5, 2.5), (-4, 1.5, 2.5)]]
LIDARS = ["os1-64", "mid360"]


def test_classless_agents_at_different_heights_and_sensors_are_anchored(tmp_path):
    """Every candidate from geometry, no false edge, uav1 anchored through edges verified by
    agreement; the accepted edges within 5 cm / 0.5 deg of the truth and both global
    trajectories within 5 cm (ATE). Measured: 6 of 16 pairs registered (all true overlaps, all
    from geometry), 3 accepted, 3 verified by agreement (fitness 0.55-0.56, 12-33 inliers:
    below the single-edge bar), edges 1.9 / 2.5 mm and 0.026 / 0.035 deg (median / max),
    global ATE 1.5 and 3.5 mm."""
    from mapweave.config import MapweaveConfig
    from mapweave.eval.mission import MissionEvaluation
    from mapweave.pipeline.agent import AgentPipeline
    from mapweave.pipeline.mission import MissionPipeline
    from mapweave.sim.routes import simulate_routes

    mission = simulate_routes(tmp_path / "mission", ROUTES, 4.0, lidars=LIDARS)
    for p in mission.rglob("label_images.npz"):
        p.unlink()  # no classes from the camera either
    cfg = MapweaveConfig()
    cfg.sync.keyframe_interval = 1.0
    cfg.point_segmentation.source = "none"
    cfg.mapping.segmentation.source = "labels"  # without label images: no classes (under test)
    cfg.mission.max_registrations = 6
    sessions = []
    for k in range(len(ROUTES)):
        out = tmp_path / f"uav{k}"
        AgentPipeline(cfg, agent=f"uav{k}", perception=False).run(mission / f"uav{k}" / "bag", out)
        sessions.append(out)
    res = MissionPipeline(cfg, perception=False).run_mission(sessions)
    ev = MissionEvaluation.from_result(res).as_dict()
    for a in res.agents:  # no landmarks, no class evidence in any submap
        assert len(a.landmarks) == 0
        assert all(np.all(sm.occupied().labels < 0) for sm in a.submaps.submaps.values())
    (m,) = ev["matching"]
    assert m["exhaustive"] > cfg.mission.max_registrations == m["candidates"]
    assert m["candidates_by"] == {"landmarks": 0, "semantics": 0, "geometry": 6}
    assert m["true_overlaps"] > 0 and m["kept_overlaps"] >= 1
    assert ev["unanchored"] == [] and m["verified"] >= 1
    ed = ev["edges"]  # every accepted edge against the simulator's keyframe poses
    assert ed["false"] == 0 and ed["true_t_err_max_m"] < 0.05 and ed["true_r_err_max_deg"] < 0.5
    # both trajectories in the global frame, one SE(3) alignment for the two together (the
    # origin-to-origin figure is ill-conditioned here: each 4 s flight is nearly a line)
    for row in ev["agents"]:
        assert row["global_ate_m"] < 0.05, row
