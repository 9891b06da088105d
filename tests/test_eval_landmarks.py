"""Text-landmark evaluation against simulator signs: hand-computed matches, a hand-built world."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.eval.landmarks import edit_distance, eval_text, score_text_landmarks
from mapweave.geometry import make_pose
from mapweave.sim.camera import pinhole
from mapweave.sim.landmark_truth import passed_signs
from mapweave.sim.world import World


def test_edit_distance_and_normalisation():
    assert edit_distance("kitten", "sitting") == 3
    assert edit_distance("", "ab") == 2
    assert edit_distance("mainst", "mainst") == 0
    assert eval_text("Main St.") == "mainst"
    assert eval_text("Café 3O") == "cafe3o"  # accents go, O/0 confusion is not folded
    assert edit_distance(eval_text("3O"), eval_text("30")) == 1


def test_score_hand_values():
    signs = np.array([[0.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0]])
    texts = ["MAIN ST", "BAKERY", "30"]
    lms = np.array(
        [
            [0.3, 0, 0],  # MAIN ST, 0.3 m off
            [10.0, 0.5, 0],  # BAKFRY (one substitution), 0.5 m off
            [10.0, 0, 0.2],  # the same sign read again, not merged
            [20.0, 0, 0],  # wrong text on the unpassed sign
            [5.0, 0, 0],  # MAIN ST 5 m away from any MAIN ST sign
        ]
    )
    s = score_text_landmarks(
        lms, ["main st", "BAKFRY", "Bakery", "BO", "MAIN ST"], signs, texts, [0, 1]
    )
    assert (s.passed, s.found, s.recall) == (2, 2, 1.0)
    assert s.matches == {0: 0, 1: 2}  # the closer of the two BAKERY landmarks
    assert s.median_error == pytest.approx((0.3 + 0.2) / 2)
    assert (s.landmarks, s.correct, s.precision) == (5, 3, 0.6)
    assert s.duplicates == 1 and s.wrong == [3, 4]


def test_score_nothing_found_and_bad_input():
    s = score_text_landmarks(np.zeros((0, 3)), [], np.zeros((1, 3)), ["A"], [0])
    assert s.recall == 0.0 and np.isnan(s.median_error) and np.isnan(s.precision)
    with pytest.raises(InputError):
        score_text_landmarks(np.zeros((1, 3)), [], np.zeros((1, 3)), ["A"], [0])
    with pytest.raises(InputError):
        score_text_landmarks(np.zeros((0, 3)), [], np.zeros((1, 3)), ["A"], [3])


def _world_with_sign():
    """A 1 x 0.5 m sign at the origin facing -x, and a 1 m box 4 m in front of it at y = 6."""
    w = World()
    w.add_quad((0, 0, 2), (-1, 0, 0), (0, -1, 0), 0.5, 0.25, 1, "sign", instance=7)
    w.add_box((-4.5, 5.5, 0), (-3.5, 6.5, 4), 2, "concrete", instance=8)
    w.add_box((-50, -50, -1), (50, 50, -0.9), 0, "asphalt")  # ground, far below
    sign = dict(position=[0.0, 0, 2], facing=[-1.0, 0, 0], size=[1.0, 0.5], instance=7)
    return w, [sign]


def _looking_at(eye, target):
    """Optical-frame pose at ``eye`` looking at ``target`` (z forward, y down)."""
    z = np.subtract(target, eye).astype(float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0, 1])
    x /= np.linalg.norm(x)
    return make_pose(np.stack([x, np.cross(z, x), z], axis=1), eye)


def test_passed_signs_distance_side_view_and_occlusion():
    world, signs = _world_with_sign()
    cam = pinhole(320, 240, 80.0, np.eye(4))
    target = (0, 0, 2)
    poses = {
        "front 10 m": _looking_at((-10, 0, 2), target),
        "front 20 m": _looking_at((-20, 0, 2), target),
        "behind": _looking_at((10, 0, 2), target),
        "occluded": _looking_at((-8, 12, 2), target),  # the box is on the line of sight
        "looking away": _looking_at((-10, 0, 2), (-20, 0, 2)),
    }
    for name, T in poses.items():
        views = passed_signs(world, signs, cam, T[None])
        assert (len(views) == 1) == (name == "front 10 m"), name
    views = passed_signs(world, signs, cam, np.stack(list(poses.values())))
    assert len(views) == 1 and views[0].keyframe == 0
    assert views[0].distance == pytest.approx(10.0)
    assert views[0].text_px == pytest.approx(cam.K[1, 1] * 0.5 / 10.0)


def test_passed_signs_needs_the_whole_plate_in_view():
    world, signs = _world_with_sign()
    cam = pinhole(320, 240, 80.0, np.eye(4))
    # the centre is 39.5 deg off the axis (inside the 40 deg half-FOV); the near edge is not
    T = _looking_at((-10, 0, 2), (-10 + np.cos(np.radians(39.5)), np.sin(np.radians(-39.5)), 2))
    assert passed_signs(world, signs, cam, T[None]) == []


@pytest.mark.slow
def test_short_simulated_flight_end_to_end(tmp_path):
    """uav1's first 12 s through the real pipeline with OCR on keyframes, scored against the
    world's signs. Loose: the wiring, the stage timers, and no wildly wrong landmark."""
    from mapweave.config import MapweaveConfig
    from mapweave.pipeline.agent import AgentPipeline
    from mapweave.sim.landmark_truth import evaluate_sim_session
    from mapweave.sim.mission import MissionSpec, simulate_mission

    mission = tmp_path / "mission"
    simulate_mission(MissionSpec(agents=2, duration=12.0, workers=1), mission)
    pipe = AgentPipeline(MapweaveConfig(), agent="uav1", perception=True)
    pipe.run(mission / "uav1" / "bag", tmp_path / "S")
    ev = evaluate_sim_session(tmp_path / "S", mission)
    stage = pipe.landmark_stage
    assert ev.keyframes == len(pipe.keyframes) == stage.images > 0
    assert {"preprocess", "ocr"} <= set(stage.stage_wall) and stage.stage_cpu["ocr"] > 0
    s = ev.score
    assert s.passed == len(ev.views) and all(v.distance <= 15.0 for v in ev.views)
    assert np.all(s.errors <= 2.0)
    assert s.landmarks == 0 or s.precision >= 0.5
    # the session's map frame is the agent's origin frame up to drift: alignment ~ T_world_origin
    assert np.linalg.norm(ev.T_world_map[:3, 3] - [134.0, -2.0, 0.2]) < 0.5
