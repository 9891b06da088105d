"""Edit model: loop proposals on simulated clouds, optimisation, undo/redo, save/restore."""

from __future__ import annotations

import numpy as np
import pytest

import ui_world
from mapweave.errors import InputError
from mapweave.geometry import inv, pose_distance
from mapweave.graph.pose_graph import EdgeKind
from mapweave.ui.edits import EditModel
from mapweave.ui.export import load_edits, save_edits
from mapweave.ui.frames import FrameSet, load_frames


@pytest.fixture(scope="module")
def session(ui_session):
    """(folder, truth) of the 30-frame hall session, shared and read-only (tests/conftest.py)."""
    return ui_session(30)


def test_frames_from_session(session):
    folder, truth = session
    fs = load_frames(folder)
    assert len(fs) == 30 and fs.agent == "uav0" and fs.labelset == "garage8"
    np.testing.assert_allclose(fs.poses, truth["odo"], atol=1e-12)
    np.testing.assert_array_equal(fs.points[3], truth["clouds"][3])
    assert fs.ground_truth is not None and len(fs.ground_truth) == 30


def test_loop_proposal_recovers_true_relative_pose(session):
    folder, truth = session
    m = EditModel(load_frames(folder))
    p = m.propose_loop(0, 29)
    T_true = inv(truth["gt"][0]) @ truth["gt"][29]
    dt0, _ = pose_distance(p.T_init, T_true)
    dt, dr = pose_distance(p.T_a_b, T_true)
    assert dt0 > 0.4  # the drift the proposal starts from
    assert dt < 0.05 and dr < np.deg2rad(0.5)
    assert p.fitness > 0.5 and p.correction_m > 0.4


def test_accept_lowers_ate_and_undo_redo(session):
    folder, _ = session
    m = EditModel(load_frames(folder))
    ate0 = m.ate_rmse()
    eid = m.accept(m.propose_loop(0, 29))
    assert m.graph.edges[eid].kind == EdgeKind.MANUAL
    ate1 = m.ate_rmse()
    assert ate1 < 0.5 * ate0, (ate0, ate1)
    m.undo()
    assert eid not in m.graph.edges
    assert m.ate_rmse() == pytest.approx(ate0, rel=1e-3)
    m.redo()
    assert m.ate_rmse() == pytest.approx(ate1, rel=1e-3)
    assert not m.redo_stack and len(m.undo_stack) == 1


def test_remove_edge_undo(session):
    folder, _ = session
    m = EditModel(load_frames(folder))
    n = len(m.graph.edges)
    first = m.edges()[0]
    m.remove_edge(first.id)
    assert len(m.graph.edges) == n - 1
    m.undo()
    assert len(m.graph.edges) == n
    with pytest.raises(InputError):
        m.remove_edge(10_000)
    with pytest.raises(InputError):
        m.propose_loop(3, 3)


def test_labels_undo_and_history_order(session):
    folder, _ = session
    m = EditModel(load_frames(folder))
    assert m.assign_labels(np.array([0, 1, 2]), 5) == 3
    assert m.assign_labels(np.array([2, 3]), 4) == 2
    np.testing.assert_array_equal(m.labels.flat[:5], [5, 5, 4, 4, -1])
    m.undo()
    np.testing.assert_array_equal(m.labels.flat[:5], [5, 5, 5, -1, -1])
    m.undo()
    assert (m.labels.flat[:5] == -1).all()
    m.redo()
    np.testing.assert_array_equal(m.labels.flat[:5], [5, 5, 5, -1, -1])
    m.assign_labels(np.array([4]), 3)  # a new edit clears the redo history
    assert m.redo() is None


def test_save_and_restore(session, tmp_path):
    folder, _ = session
    m = EditModel(load_frames(folder))
    m.accept(m.propose_loop(0, 29))
    m.assign_labels(np.arange(10), 5)
    save_edits(tmp_path, m)
    doc, labels = load_edits(tmp_path)
    r = EditModel.restore(load_frames(folder), doc, labels)
    np.testing.assert_allclose(r.poses, m.poses)
    assert len(r.graph.edges) == len(m.graph.edges)
    np.testing.assert_array_equal(r.labels.flat, m.labels.flat)
    assert r.ate_rmse() == pytest.approx(m.ate_rmse(), rel=1e-6)


def test_optimize_few_hundred_frames_is_interactive():
    """300 frames + a loop re-optimise well inside the 1-2 s budget of the issue."""
    import time

    gt = ui_world.circle_poses(300)
    odo = ui_world.drifted(gt, yaw_per_frame=0.0005, shift_per_frame=(0.002, 0.001, 0))
    pts = [np.zeros((1, 3), np.float32)] * 300
    fs = FrameSet("a", np.arange(300.0), odo, pts, [np.zeros(1, np.float32)] * 300)
    m = EditModel(fs)
    from mapweave.ui.edits import LoopProposal

    T = inv(gt[0]) @ gt[299]
    t0 = time.perf_counter()
    m.accept(LoopProposal(0, 299, T, T, 1.0, 0.0, True, 0.0, 0.0))
    assert time.perf_counter() - t0 < 2.0
    dt, _ = pose_distance(inv(m.poses[0]) @ m.poses[299], T)
    assert dt < 0.05


def test_session_written_by_the_pipeline_writer(tmp_path):
    """A folder from pipeline.session.write_session (what `mapweave map` writes) loads as is."""
    from mapweave.config import MapweaveConfig
    from mapweave.pipeline.local_map import LocalMap
    from mapweave.pipeline.session import write_session
    from mapweave.types import Keyframe, Scan, Trajectory

    gt = ui_world.circle_poses(6)
    odo = ui_world.drifted(gt, yaw_per_frame=0.02)
    clouds, _, inten = ui_world.scans(gt)
    stamps = ui_world.STAMP0 + np.arange(6) * 0.1
    kfs = [
        Keyframe(
            index=i,
            stamp=stamps[i],
            T_world_lidar=odo[i],
            scan=Scan(stamps[i], clouds[i], intensity=inten[i]),
        )
        for i in range(6)
    ]
    res = LocalMap(
        agent="r1",
        input_path=tmp_path / "in",
        kind="point-files",
        trajectory=Trajectory(stamps, odo),
        keyframes=kfs,
        keyframe_frames=list(range(6)),
        submaps=None,
        landmarks=[],
        diagnostics=[],
        timings={},
        ground_truth=Trajectory(stamps, gt),
        wall_s=0.1,
    )
    folder = write_session(tmp_path / "S", res, MapweaveConfig())
    fs = load_frames(folder)
    assert fs.agent == "r1" and len(fs) == 6
    np.testing.assert_allclose(fs.poses, odo, atol=1e-9)
    np.testing.assert_array_equal(fs.points[2], clouds[2])
    m = EditModel(fs)
    ate0 = m.ate_rmse()
    m.accept(m.propose_loop(0, 5))
    assert m.ate_rmse() < ate0


def test_two_agents_joined_by_an_inter_agent_edge():
    """Agent b's frames are in its own origin; one accepted link places it in a's world."""
    from mapweave.ui.frames import merge_frame_sets

    gt_a = ui_world.circle_poses(12)
    off = ui_world.rotz(np.deg2rad(6.0))
    off[:3, 3] = [0.6, -0.4, 0.0]
    gt_b = gt_a[:8] @ off  # b drives a similar arc from a nearby start
    clouds_a, _, ia = ui_world.scans(gt_a)
    clouds_b, _, ib = ui_world.scans(gt_b, seed=2)
    odo_b = inv(gt_b[0]) @ gt_b  # b's odometry frame: its own first pose
    a = FrameSet("a", np.arange(12.0), gt_a, clouds_a, ia)
    b = FrameSet("b", 100 + np.arange(8.0), odo_b, clouds_b, ib)
    fs = merge_frame_sets([a, b])
    assert fs.agents == ["a", "b"] and len(fs) == 20 and fs.frame_of_node(("b", 3)) == 15
    m = EditModel(fs)
    # before: b sits at a's origin frame, ~6.5 m from where it belongs
    err0 = np.linalg.norm(m.poses[12][:3, 3] - gt_b[0][:3, 3])
    p = m.propose_loop(0, 12)
    eid = m.accept(p)
    assert m.graph.edges[eid].kind == EdgeKind.INTER_AGENT
    errs = [pose_distance(m.poses[12 + k], gt_b[k])[0] for k in range(8)]
    assert err0 > 3.0 and max(errs) < 0.05, (err0, errs)
    with pytest.raises(InputError):
        merge_frame_sets([a, a])
