"""End to end in a real headless Chromium (Selenium + Debian's chromedriver).

The browser clicks the GUI buttons (Propose loop, Accept, Export dataset) and drags the
rectangle selection on the canvas; widget values the test does not need to type (the
selection mode and class dropdowns) are set on the server-side handles while the browser is
connected, which viser pushes to the page exactly like a user's change. Screenshots go to
tests/artifacts/ui/ (printed).
"""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import ui_world  # noqa: E402
from conftest import CHROMIUM_FLAGS  # noqa: E402

CHROMIUM, DRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
HEIGHT = 15.0  # top-down camera height for the labelling step (m)
PEDESTRIAN, ROAD = 2, 3  # garage8 ids of the classes the test paints
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts" / "ui"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (Path(CHROMIUM).exists() and Path(DRIVER).exists()),
        reason="chromium / chromedriver not installed "
        "(scripts/install-test-deps.sh or apt-get install chromium-driver)",
    ),
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout=30.0, what="condition"):
    t0 = time.time()
    while time.time() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture()
def browser(tmp_path):
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium not installed")
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in (
        *CHROMIUM_FLAGS,
        "--window-size=1400,900",
        f"--user-data-dir={tmp_path / 'chrome'}",
        "--enable-unsafe-swiftshader",
        "--use-angle=swiftshader",
    ):
        opts.add_argument(a)
    drv = webdriver.Chrome(service=Service(DRIVER), options=opts)
    # swiftshader renders the 3-D scene on the CPU: on a loaded 2-core machine one script call
    # (scrollIntoView) took over selenium's default 30 s; the waits in the tests bound the rest
    drv.set_script_timeout(180)
    drv.set_page_load_timeout(180)
    # and one click's HTTP round trip to chromedriver took over selenium's 120 s at load 21
    drv.command_executor.client_config.timeout = 300
    yield drv
    drv.quit()


def _shot(drv, name: str) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    p = ARTIFACTS / f"{name}.png"
    drv.save_screenshot(str(p))
    print(f"screenshot: {p}")
    return p


def _click_button(drv, label: str) -> None:
    from selenium.webdriver.common.by import By

    btn = _wait(
        lambda: [
            b
            for b in drv.find_elements(By.TAG_NAME, "button")
            if b.text.strip() == label and b.is_displayed()
        ],
        20,
        label,
    )[0]
    drv.execute_script("arguments[0].scrollIntoView({block: 'center'});", btn)
    btn.click()


def test_browser_loop_closure_and_labelling(tmp_path, browser):
    from mapweave.io.kitti import KittiSequenceReader
    from mapweave.ui.app import serve

    truth = ui_world.write_session(tmp_path / "session", n=40)
    server, app = serve(tmp_path / "session", port=_free_port(), export_dir=tmp_path / "export")
    try:
        drv = browser
        drv.get(f"http://127.0.0.1:{server.get_port()}")
        client = _wait(lambda: next(iter(server.get_clients().values()), None), 30, "client")
        _wait(lambda: client.camera.update_timestamp > 0, 30, "camera state")
        time.sleep(3)
        _shot(drv, "01_loaded")
        m = app.ctl.model
        ate0 = m.ate_rmse()

        # pose-graph correction through the GUI buttons (keyframes A=0, B=39 are the defaults)
        _click_button(drv, "Propose loop")
        _wait(lambda: app.ctl.view.proposal is not None, 30, "proposal")
        _click_button(drv, "Accept")
        _wait(lambda: any(e.kind == "manual" for e in m.graph.edges.values()), 30, "manual edge")
        with app.lock:  # the action (re-optimisation + redraw) has finished
            ate1 = m.ate_rmse()
        print(f"ATE RMSE before {ate0:.3f} m, after the loop closure {ate1:.3f} m")
        assert ate1 < 0.5 * ate0
        time.sleep(2)
        _shot(drv, "02_loop_closed")
        assert "manual 1" in drv.page_source

        # labelling: top-down camera, box mode, class "column", drag a rectangle on the canvas
        client.camera.position = (0.0, 0.0, HEIGHT)
        client.camera.look_at = (0.0, 0.0, 0.0)
        client.camera.up_direction = (0.0, 1.0, 0.0)
        time.sleep(1.5)
        app.cls.value = "pedestrian"
        app.mode.value = "box"
        time.sleep(1.0)
        _drag_box(drv, (0.4, 0.4), (0.6, 0.6))
        _wait(lambda: (m.labels.flat >= 0).sum() > 0, 20, "labelled points")
        time.sleep(2)
        _shot(drv, "03_labelled")
        n_lab = int((m.labels.flat == PEDESTRIAN).sum())

        # brush: one real click on the canvas paints a disc with class "road"
        app.cls.value = "road"
        app.mode.value = "brush"
        time.sleep(1.0)
        _click_canvas(drv, (0.3, 0.5))
        _wait(lambda: (m.labels.flat == ROAD).sum() > 0, 20, "brushed points")
        with app.lock:
            assert (m.labels.flat == PEDESTRIAN).sum() == n_lab  # the disc is off the box
        _click_button(drv, "Export dataset")
        _wait(lambda: (tmp_path / "export" / "poses.txt").is_file(), 60, "export")
        _shot(drv, "04_exported")

        half = HEIGHT * np.tan(client.camera.fov / 2) * 0.2 * max(client.camera.aspect, 1.0)
        r = KittiSequenceReader(tmp_path / "export")
        assert len(r) == 40
        got = 0
        for i in range(len(r)):
            s = r[i]
            lab = s.labels == PEDESTRIAN
            np.testing.assert_array_equal(lab, m.labels.frame(i) == PEDESTRIAN)
            got += int(lab.sum())
            # true world positions of the labelled points lie under the box: the middle fifth
            # of a top-down pinhole view from HEIGHT m spans at most (HEIGHT - z) tan(fov/2)
            # * 0.2 (* aspect across) about the centre, widest at z = 0; + residual drift
            w = truth["clouds"][i][lab] @ truth["gt"][i][:3, :3].T + truth["gt"][i][:3, 3]
            assert (np.abs(w[:, :2]) < half + 0.4).all()
        assert got == n_lab > 100
    finally:
        server.stop()


def _drag_box(drv, lo, hi) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    canvas = max(
        drv.find_elements(By.TAG_NAME, "canvas"), key=lambda c: c.size["width"] * c.size["height"]
    )
    w, h = canvas.size["width"], canvas.size["height"]

    def off(u, v):
        return int((u - 0.5) * w), int((v - 0.5) * h)

    a = ActionChains(drv)
    a.move_to_element_with_offset(canvas, *off(*lo)).click_and_hold()
    for k in range(1, 6):
        t = k / 5
        a.move_to_element_with_offset(
            canvas, *off(lo[0] + t * (hi[0] - lo[0]), lo[1] + t * (hi[1] - lo[1]))
        )
    a.release().perform()


def _click_canvas(drv, uv) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    canvas = max(
        drv.find_elements(By.TAG_NAME, "canvas"), key=lambda c: c.size["width"] * c.size["height"]
    )
    w, h = canvas.size["width"], canvas.size["height"]
    ActionChains(drv).move_to_element_with_offset(
        canvas, int((uv[0] - 0.5) * w), int((uv[1] - 0.5) * h)
    ).click().perform()
