"""The browser app's interactive steps on large maps (issue 8: responsive for millions of points).

Map: N frames of uniformly random points (3 M points in the full run, 600 k quick) — a worst
case for the voxel decimation, every cell occupied. Measured with the app's own code paths
(:class:`mapweave.ui.controller.AppController`), best of 3:

* display: points drawn after decimation vs the full-resolution map (the reference: sending
  every point, as a viewer without level of detail would), and the decimation's time after a
  pose change (world points rebuilt);
* box selection + label assignment on the full-resolution points, vs the issue's 1-2 s budget;
* pose-graph re-optimisation after accepting a loop, 300 and 1000 keyframes, vs the same budget.
"""

from __future__ import annotations

import numpy as np

from bench.common import best_time, result

BUDGET_S = 2.0  # issue 8: "re-optimise and redraw in a second or two"


def _controller(n_frames: int, per_frame: int):
    from mapweave.ui.controller import AppController
    from mapweave.ui.edits import EditModel
    from mapweave.ui.frames import FrameSet

    rng = np.random.default_rng(0)
    pts = [rng.uniform(-30, 30, (per_frame, 3)).astype(np.float32) for _ in range(n_frames)]
    poses = np.tile(np.eye(4), (n_frames, 1, 1))
    poses[:, 0, 3] = np.arange(n_frames)
    fs = FrameSet(
        "a", np.arange(float(n_frames)), poses, pts, [np.zeros(per_frame, np.float32)] * n_frames
    )
    return AppController(EditModel(fs))


def _display_rows(quick: bool) -> list[dict]:
    from mapweave.ui.selection import CameraView

    ctl = _controller(12 if quick else 60, 50_000)
    n = len(ctl.model.labels)

    def fresh_display():
        ctl.model.poses = ctl.model.poses.copy()
        ctl.model.poses[0, 2, 3] += 1e-3  # a pose edit: world points and LOD rebuilt
        return ctl.display()

    t_disp, d = best_time(fresh_display)
    cam = CameraView(np.diag([1.0, -1.0, -1.0]), np.array([30.0, 0, 80.0]), np.pi / 3, 1.8)
    t_sel, _ = best_time(lambda: ctl.label(cam, box=((0.4, 0.4), (0.6, 0.6))))
    return [
        result(
            "ui.display_points",
            len(d.points),
            "points",
            f"full-resolution map ({n})",
            n,
            map_points=n,
        ),
        result("ui.display_rebuild_s", t_disp, "s", "issue 8 budget", BUDGET_S, map_points=n),
        result("ui.box_label_s", t_sel, "s", "issue 8 budget", BUDGET_S, map_points=n),
    ]


def _optimize_rows() -> list[dict]:
    from mapweave.geometry import inv, make_pose
    from mapweave.ui.edits import EditModel, LoopProposal
    from mapweave.ui.frames import FrameSet

    rows = []
    for n in (300, 1000):
        a = 2 * np.pi * np.arange(n) / (n + 1)
        gt = np.array([make_pose(t=(10 * np.cos(t), 10 * np.sin(t), 0)) for t in a])
        odo = gt.copy()
        odo[:, 0, 3] += 0.002 * np.arange(n)  # drift
        fs = FrameSet(
            "a",
            np.arange(float(n)),
            odo,
            [np.zeros((1, 3), np.float32)] * n,
            [np.zeros(1, np.float32)] * n,
        )
        T = inv(gt[0]) @ gt[-1]

        def accept_undo(m=EditModel(fs), T=T, n=n):
            m.accept(LoopProposal(0, n - 1, T, T, 1.0, 0.0, True, 0.0, 0.0))
            m.undo()

        t, _ = best_time(accept_undo)
        rows.append(result(f"ui.optimize_{n}_keyframes_s", t / 2, "s", "issue 8 budget", BUDGET_S))
    return rows


def run(quick: bool) -> list[dict]:
    return _display_rows(quick) + _optimize_rows()
