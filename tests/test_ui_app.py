"""Controller and viser layer without a browser: display decimation, tools, handlers, HTTP."""

from __future__ import annotations

import socket
import urllib.request

import numpy as np
import pytest

import ui_world
from mapweave.errors import InputError
from mapweave.ui.controller import AppController, ColorBy
from mapweave.ui.edits import EditModel
from mapweave.ui.frames import load_frames
from mapweave.ui.selection import CameraView
from missions import copy_of


@pytest.fixture(scope="module")
def session(ui_session):
    """(folder, truth) of the 10-frame hall session, shared and read-only (tests/conftest.py):
    a test that saves or exports into it works on its own copy."""
    return ui_session(10)


def _top_down(height=20.0):
    """Looking straight down from (0, 0, height): camera z = world -z, camera y = world -y."""
    return CameraView(np.diag([1.0, -1.0, -1.0]), np.array([0, 0, height]), np.pi / 2, 1.0)


def test_display_is_decimated_and_coloured(session):
    folder, _ = session
    ctl = AppController(EditModel(load_frames(folder)))
    ctl.view.display_budget = 5000
    d = ctl.display()
    assert 0 < len(d.points) <= 5000 < len(ctl.model.labels)
    np.testing.assert_allclose(d.points, ctl.xyz()[d.indices])
    for cb in ColorBy:
        ctl.view.color_by = cb
        c = ctl.colors(d.indices)
        assert c.shape == (len(d.indices), 3) and c.dtype == np.uint8


def test_tools_label_the_right_world_region(session):
    folder, _ = session
    ctl = AppController(EditModel(load_frames(folder)))
    cam = _top_down()
    # fov 90, aspect 1, height 20: screen u = 0.5 + x / (2 (20 - z)); the box u, v in
    # [0.5, 0.75] is x in [0, 10 - z/2], y in [-(10 - z/2), 0] (v grows towards -y)
    ctl.view.class_id = 5
    n = ctl.label(cam, box=((0.5, 0.5), (0.75, 0.75)))
    xyz = ctl.xyz()
    sel = ctl.model.labels.flat == 5
    assert n == sel.sum() > 0
    w = xyz[sel]
    assert (w[:, 0] >= -1e-4).all() and (w[:, 1] <= 1e-4).all()
    assert (w[:, 0] <= 10 - w[:, 2] / 2 + 1e-3).all()
    # lasso triangle and brush disc through the controller
    ctl.view.class_id = 3
    for uv in [(0.2, 0.2), (0.4, 0.2), (0.2, 0.4)]:
        ctl.lasso_point(uv)
    assert ctl.close_lasso(cam) > 0 and ctl.view.lasso == []
    ctl.view.brush_radius = 0.02
    ctl.view.class_id = 4
    assert ctl.label(cam, brush=(0.5, 0.3)) > 0
    with pytest.raises(InputError):
        ctl.select(cam)


def test_pick_keyframe_by_ray(session):
    folder, _ = session
    ctl = AppController(EditModel(load_frames(folder)))
    P = ctl.model.poses[:, :3, 3]
    # a ray straight down onto keyframe 4 from 10 m above it
    assert ctl.pick_keyframe(P[4] + [0, 0, 10], (0, 0, -1)) == 4
    assert ctl.pick_keyframe(P[4] + [0, 0, 10], (0, 0, 1)) is None  # behind the camera
    assert ctl.pick_keyframe(P[4] + [50, 50, 10], (0, 0, -1)) is None  # misses everything


def test_filters_limit_selection(session):
    folder, _ = session
    ctl = AppController(EditModel(load_frames(folder)))
    ctl.view.filters.hide_ground = True
    idx = ctl.select(_top_down(), box=((0, 0), (1, 1)))
    assert len(idx) and (ctl.xyz()[idx, 2] > 0.1).all()


def test_app_handlers_and_http(session, tmp_path):
    from mapweave.ui.app import serve

    folder = copy_of(session[0], tmp_path)  # poses and edits are saved into the session
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server, app = serve(folder, port=port, export_dir=tmp_path / "exp")
    try:
        html = urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=10).read()
        assert b"<html" in html.lower()
        ate0 = app.ctl.model.ate_rmse()
        app._run(app._propose)
        app._run(app.ctl.accept)
        assert app.ctl.model.ate_rmse() < ate0
        assert "manual 1" in app.status.content
        app._run(app.ctl.accept)  # nothing to accept: an error in the panel, not a crash
        assert "error" in app.status.content
        app.pose_fmt.value = "kitti"
        app._run(app._export_poses)
        assert (folder / "corrected_keyframes.kitti").is_file()
        app._run(app._save)
        assert (folder / "ui_edits.json").is_file()
        app._run(app._export_dataset)
        assert (tmp_path / "exp" / "labels" / "000009.label").is_file()
        app.mode.value = "box"
        app.mode.value = "lasso"
        app.mode.value = "pick keyframes"
        app.mode.value = "off"
    finally:
        server.stop()


def test_cli_help():
    from typer.testing import CliRunner

    from mapweave.cli import app

    r = CliRunner().invoke(app, ["ui", "--help"])
    assert r.exit_code == 0 and "--host" in r.output and "127.0.0.1" in r.output


def test_two_sessions_served_together(session, tmp_path):
    from mapweave.ui.app import serve
    from mapweave.ui.controller import AGENT_RGB

    folder = copy_of(session[0], tmp_path)  # edits are saved beside the first session
    ui_world.write_session(tmp_path / "s2", n=5, agent="uav1")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server, app = serve([folder, tmp_path / "s2"], port=port)
    try:
        f = app.ctl.model.frames
        assert f.agents == ["uav0", "uav1"] and len(f) == 15
        assert app.save_dir == folder.with_name(folder.name + ".mapweave-edits")
        app.ctl.view.color_by = ColorBy.AGENT
        c = app.ctl.colors(np.array([0, len(app.ctl.model.labels) - 1]))
        np.testing.assert_array_equal(c, AGENT_RGB[:2])
        app._run(app._save)
        assert (app.save_dir / "ui_edits.json").is_file()
    finally:
        server.stop()


def test_cli_serves_and_bad_input_is_clean(session, tmp_path):
    """`mapweave ui SESSION --port P` answers HTTP on 127.0.0.1; a bad input exits cleanly."""
    import subprocess
    import sys
    import time

    folder, _ = session
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code = "import sys; from mapweave.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "ui", str(folder), "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        t0, ok = time.time(), False
        while time.time() - t0 < 60 and not ok and proc.poll() is None:
            try:
                ok = (
                    b"<html"
                    in urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=2).read().lower()
                )
            except OSError:
                time.sleep(0.5)
        assert ok, proc.stdout.read() if proc.poll() is not None else "no answer"
    finally:
        proc.terminate()
        proc.wait(10)
    bad = subprocess.run(
        [sys.executable, "-c", code, "ui", str(tmp_path / "nothing")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode != 0 and "Traceback" not in bad.stderr + bad.stdout
