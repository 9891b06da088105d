"""Bad input and interruption at the CLI entry, the browser app, register and perceive.

Each test runs the bad case and checks the exit code, that the message names the file or the
option, that there is no traceback and that nothing of the user's was lost or half-written.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mapweave.cli import app, main
from mapweave.errors import InputError

MAPWEAVE = Path(sys.executable).with_name("mapweave")  # the installed entry-point script


def _script() -> list[str]:
    if not MAPWEAVE.is_file():
        pytest.skip(f"no installed mapweave script beside {sys.executable}")
    return [str(MAPWEAVE)]


def _interrupt(args: list[str], sig: int, started, timeout: float = 60.0):
    """Run the installed ``mapweave ARGS``, send ``sig`` once ``started()``; (rc, stderr)."""
    proc = subprocess.Popen(
        _script() + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        t0 = time.monotonic()
        while not started() and proc.poll() is None and time.monotonic() - t0 < timeout:
            time.sleep(0.05)
        assert proc.poll() is None, "finished before it could be interrupted"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


# -- defect 2: Ctrl-C / SIGTERM --------------------------------------------------------------


@pytest.mark.parametrize(
    ("sig", "code", "word"),
    [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
)
def test_signal_stops_a_running_command_cleanly(tmp_path, sig, code, word):
    """simulate, interrupted while it writes: exit 128+signal, one line, no folder left over."""
    (tmp_path / "keep.txt").write_text("mine")
    out = tmp_path / "mission"

    def writing() -> bool:  # the atomic writer's hidden temp folder exists: mid-work
        return any(p.name.startswith(".mission.") for p in tmp_path.iterdir())

    rc, err = _interrupt(["simulate", "--quick", "--agents", "1", "--out", str(out)], sig, writing)
    assert rc == code, err
    assert err.strip().splitlines()[-1] == word
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]  # nothing half-written
    assert (tmp_path / "keep.txt").read_text() == "mine"


def test_interrupt_in_process_returns_130(capsys):
    """A SIGINT while a command runs: main returns 130 and says so (not 0), handlers restored."""

    def sleepy() -> None:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)  # the handler raises before this ends

    before = signal.getsignal(signal.SIGINT)
    _with_command("sleepy", sleepy)
    try:
        assert main(["sleepy"]) == 130
    finally:
        _drop_command("sleepy")
    assert capsys.readouterr().err.strip() == "interrupted"
    assert signal.getsignal(signal.SIGINT) is before


def _with_command(name, fn):
    app.command(name)(fn)


def _drop_command(name):
    app.registered_commands[:] = [c for c in app.registered_commands if c.name != name]


def test_exit_codes_pass_through(capsys):
    import typer

    def quits(code: int = 0) -> None:
        raise typer.Exit(code)

    _with_command("quits", quits)
    try:
        assert main(["quits", "--code", "3"]) == 3
        assert main(["quits"]) == 0
    finally:
        _drop_command("quits")
    assert main(["--version"]) == 0
    assert main(["--no-such-option"]) == 2
    assert "No such option" in capsys.readouterr().err
    assert main(["info", str(Path("/nonexistent/input"))]) == 2
    assert "/nonexistent/input" in capsys.readouterr().err


# -- defect 20: -v is a flag, user errors exit 2 ---------------------------------------------


def test_os_error_on_a_file_is_a_user_error(tmp_path, capsys):
    """The system refusing a file the user named: exit 2 and one line, not a crash (1)."""
    folder = tmp_path / "a folder"
    folder.mkdir()

    def reads(path: Path) -> None:
        path.read_text()  # IsADirectoryError, with the file name

    def crashes() -> None:
        raise OSError("no file involved")  # no file name: a bug, keeps its traceback

    _with_command("reads", reads)
    _with_command("crashes", crashes)
    try:
        assert main(["reads", str(folder)]) == 2
        assert capsys.readouterr().err.strip() == f"error: {folder}: Is a directory"
        with pytest.raises(OSError, match="no file involved"):
            main(["crashes"])
    finally:
        _drop_command("reads")
        _drop_command("crashes")


def test_verbose_is_a_counted_flag(capsys):
    assert main(["--help"]) == 0
    line = next(s for s in capsys.readouterr().out.splitlines() if "--verbose" in s)
    assert "<int>" not in line and "[default" not in line
    assert main(["-v", "--version"]) == 0
    assert main(["-vv", "--version"]) == 0


def test_mapweave_errors_are_user_errors():
    from mapweave.errors import MapweaveError

    assert MapweaveError("x").exit_code == 2  # 1 is a crash (a traceback), never a user error


# -- defects 3, 6, 12: the browser app's address, token and ATE ------------------------------


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str) -> tuple[int, bytes]:
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


@pytest.fixture(scope="module")
def short_session(tmp_path_factory) -> Path:
    """A session of 2 keyframes with ground truth: too few to SE(3)-align for an ATE."""
    import ui_world

    folder = tmp_path_factory.mktemp("cli_faults") / "session"
    ui_world.write_session(folder, n=2)
    return folder


def _listing(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize(
    ("host", "port", "field", "words"),
    [
        ("999.1.1.1", 8801, "--host", "not an IPv4 address"),
        ("192.0.2.1", 8801, "--host", "not an address of this machine"),
        ("no-such-host.invalid", 8801, "--host", "cannot resolve"),
        ("127.0.0.1", 70000, "--port", "0..65535"),
    ],
)
def test_ui_bad_address_fails_fast(short_session, capsys, host, port, field, words):
    before = _listing(short_session)
    t0 = time.monotonic()
    rc = main(["ui", str(short_session), "--host", host, "--port", str(port)])
    err = capsys.readouterr().err
    assert rc == 2 and time.monotonic() - t0 < 15
    assert f"[{field}]" in err and words in err and "Traceback" not in err
    assert _listing(short_session) == before


def test_ui_bad_every_and_edits_fail_before_serving(short_session, tmp_path, capsys):
    before = _listing(short_session)
    assert main(["ui", str(short_session), "--every", "0", "--port", "0"]) == 2
    assert "[--every]: must be 1 or more" in capsys.readouterr().err
    afile = tmp_path / "afile"
    afile.write_text("mine")
    edits = afile / "edits"
    assert main(["ui", str(short_session), "--edits", str(edits), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert f"{edits / 'ui_edits.json'} [--edits]: cannot save edits" in err
    assert f"{afile} is not a folder" in err and "Traceback" not in err
    assert afile.read_text() == "mine" and _listing(short_session) == before


def test_host_resolving_to_an_address_this_machine_lacks(monkeypatch):
    """localhost -> ::1 on a machine without IPv6: the address it has is used, by number."""
    import socket

    from mapweave.ui.gate import listen_address

    fake = [
        (socket.AF_INET, socket.SOCK_STREAM, 6, "", ("192.0.2.1", 0)),  # not this machine's
        (socket.AF_INET, socket.SOCK_STREAM, 6, "", ("127.0.0.1", 0)),
    ]
    monkeypatch.setattr(socket, "getaddrinfo", lambda *a, **k: fake)
    a = listen_address("myname", 0)
    assert a.bind_host == "127.0.0.1" and a.loopback and len(a.addresses) == 1
    monkeypatch.setattr(socket, "getaddrinfo", lambda *a, **k: fake[:1])
    with pytest.raises(InputError, match="not an address of this machine"):
        listen_address("myname", 0)


def test_ui_taken_port_is_an_error_naming_it(short_session, capsys):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc = main(["ui", str(short_session), "--port", str(port)])
    err = capsys.readouterr().err
    assert rc == 2 and "[--port]" in err and f"port {port}" in err and "in use" in err


def test_ui_opens_with_too_few_keyframes_for_ate(short_session):
    """Defect 6: 2 keyframes + ground truth: the app opens and shows ATE n/a."""
    from mapweave.ui.app import serve

    port = _free_port()
    server, app = serve(short_session, port=port)
    try:
        assert app.url == f"http://127.0.0.1:{port}/" and app.gate is None
        assert app.ctl.model.ate_rmse() is None
        assert "ATE RMSE: n/a" in app.status.content
        status, html = _get(app.url)
        assert status == 200 and b"<html" in html.lower()
    finally:
        app.stop()


def test_ui_save_that_the_system_refuses_is_shown_not_raised(short_session, tmp_path):
    from mapweave.ui.app import serve

    server, app = serve(short_session, port=0, edits=tmp_path / "edits")
    try:
        blocker = tmp_path / "blocker"
        blocker.write_text("mine")
        app.save_dir = blocker / "edits"  # the folder became impossible after the start
        app._run(app._save)
        assert "**error:**" in app.status.content and "blocker" in app.status.content
        assert blocker.read_text() == "mine"
        app.save_dir = tmp_path / "edits"
        app._run(app._save)
        assert (tmp_path / "edits" / "ui_edits.json").is_file()
    finally:
        app.stop()


def test_ui_command_serves_short_session_and_ctrl_c_exits_130(short_session):
    """The installed script: banner with the URL, HTTP answers, SIGINT: 130 'interrupted'."""
    port = _free_port()

    def answering() -> bool:
        try:
            return _get(f"http://127.0.0.1:{port}/")[0] == 200
        except OSError:
            return False

    rc, err = _interrupt(["ui", str(short_session), "--port", str(port)], signal.SIGINT, answering)
    assert rc == 130 and "interrupted" in err and "Traceback" not in err
    assert "warning" not in err  # loopback: no token, no warning


def test_ui_non_loopback_host_needs_the_token(short_session):
    """Defect 12: off loopback, only the printed URL (with its token) reaches the app."""
    import asyncio

    import viser
    import websockets.asyncio.client as ws_client
    from websockets.exceptions import InvalidStatus

    from mapweave.ui.app import serve

    port = _free_port()
    server, app = serve(short_session, host="0.0.0.0", port=port)
    try:
        assert app.gate is not None
        token = app.url.rstrip("/").rsplit("/", 1)[1]
        assert len(token) >= 16 and app.url.endswith(f":{port}/{token}/")
        base = f"http://127.0.0.1:{port}"
        assert _get(base + "/")[0] == 403
        assert _get(base + "/index.html")[0] == 403
        assert _get(f"{base}/{token[:-1]}x/")[0] == 403
        status, html = _get(f"{base}/{token}/")
        assert status == 200 and b"<html" in html.lower()

        protocol = [f"viser-v{viser.__version__}"]

        async def handshake(path: str) -> bytes | str:
            async with ws_client.connect(
                f"ws://127.0.0.1:{port}{path}", subprotocols=protocol, max_size=None
            ) as ws:
                return await asyncio.wait_for(ws.recv(), 10)

        with pytest.raises(InvalidStatus) as e:
            asyncio.run(handshake("/"))
        assert e.value.response.status_code == 403
        assert asyncio.run(handshake(f"/{token}"))  # viser's first message comes through
    finally:
        app.stop()
    assert _listing(short_session).keys() >= {"manifest.json", "agents/uav0/gt.tum"}


def test_ui_command_warns_and_prints_the_token_url(short_session):
    port = _free_port()
    proc = subprocess.Popen(
        _script() + ["ui", str(short_session), "--host", "0.0.0.0", "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()  # the banner, once serving
        assert "open http://" in line, proc.stderr.read() if proc.poll() is not None else line
        url = line.split("open ", 1)[1].split()[0]
        token = url.rstrip("/").rsplit("/", 1)[1]
        assert _get(f"http://127.0.0.1:{port}/")[0] == 403
        assert _get(f"http://127.0.0.1:{port}/{token}/")[0] == 200
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    assert "warning: --host 0.0.0.0" in err and "token" in err and "not encrypted" in err


# -- defect 7: register reads KITTI scans ------------------------------------------------------


def test_register_kitti_bin_scans(semantickitti_seq, capsys):
    import json

    velodyne = semantickitti_seq / "velodyne"
    a, b = velodyne / "000001.bin", velodyne / "000000.bin"
    assert main(["register", str(a), str(b), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    T = doc["T_tgt_src"]
    # ground truth (poses.txt): 0.86 m forward, under 0.2 deg; this checks the loading, not
    # the registration's accuracy
    assert doc["accepted"] and 0.4 < T[0][3] < 1.2 and abs(T[1][3]) < 0.2
    assert abs(T[0][1]) < 0.02


def test_register_bad_kitti_bin_names_the_file(tmp_path, capsys):
    whole = tmp_path / "scan.bin"
    whole.write_bytes(b"\0" * 16 * 100)
    cut = tmp_path / "cut.bin"
    cut.write_bytes(b"\0" * (16 * 100 + 3))
    assert main(["register", str(cut), str(whole)]) == 2
    err = capsys.readouterr().err
    assert str(cut) in err and "not a multiple of 16" in err and "Traceback" not in err
    missing = tmp_path / "missing.bin"
    assert main(["register", str(missing), str(whole)]) == 2
    assert f"{missing}: no such scan file" in capsys.readouterr().err
    assert cut.stat().st_size == 16 * 100 + 3 and whole.stat().st_size == 1600


def test_register_refuses_clouds_too_small_to_register(tmp_path, capsys):
    import numpy as np

    rng = np.random.default_rng(0)
    good = tmp_path / "good.bin"
    rng.uniform(-10, 10, (500, 4)).astype("<f4").tofile(good)
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    few = tmp_path / "few.npz"
    np.savez(few, points=rng.uniform(-1, 1, (3, 3)))
    nan = tmp_path / "nan.bin"
    np.full((500, 4), np.nan, "<f4").tofile(nan)
    for bad, words in (
        (empty, "has 0 points"),
        (few, "has 3 points"),
        (nan, "has 0 points"),  # the KITTI reader drops NaN points (with a warning)
    ):
        assert main(["register", str(bad), str(good)]) == 2
        err = capsys.readouterr().err
        assert f"{bad} [points]: {words}; registration needs at least 100" in err, err
        assert main(["register", str(good), str(bad)]) == 2  # either side
        assert str(bad) in capsys.readouterr().err


# -- defect 19 and 20: perceive's image size limit, a folder given as an image -----------------


def _png_header_only(path: Path, width: int, height: int) -> Path:
    """A PNG whose header claims width x height but holds no pixel data: decoding it fails,
    so an error about its size shows the size was checked before decoding."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    body = chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b"")
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + body)
    return path


@pytest.mark.parametrize(
    ("width", "height", "shown"),
    [(20000, 20000, "20000x20000 = 400.0 megapixels"), (8000, 7000, "8000x7000")],
)
def test_perceive_refuses_huge_image_before_decoding(tmp_path, capsys, width, height, shown):
    img = _png_header_only(tmp_path / "huge.png", width, height)
    t0 = time.monotonic()
    assert main(["perceive", str(img), "--no-ocr"]) == 2
    err = capsys.readouterr().err
    assert time.monotonic() - t0 < 10
    assert f"{img} [size]" in err and shown in err and "limit of 50 megapixels" in err
    assert "Traceback" not in err and img.is_file()


def test_image_limit_applies_to_every_image_reader(tmp_path):
    import cv2
    import numpy as np

    from mapweave.io import images, kitti

    img = _png_header_only(tmp_path / "huge.png", 8000, 8000)
    for read in (images.read_image_rgb, kitti.read_image_rgb):
        with pytest.raises(InputError, match="64.0 megapixels"):
            read(img)
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.full((30, 40, 3), (10, 20, 30), np.uint8))  # BGR on disk
    assert images.image_size(small) == (40, 30)
    rgb = kitti.read_image_rgb(small)
    assert rgb.shape == (30, 40, 3) and tuple(rgb[0, 0]) == (30, 20, 10)
    with pytest.raises(InputError, match="40x30 = 0.0 megapixels"):
        images.read_image_rgb(small, max_pixels=1000)


def test_perceive_classes_with_a_builtin_detector_is_refused(tmp_path, capsys):
    import cv2
    import numpy as np

    img = tmp_path / "img.png"
    cv2.imwrite(str(img), np.zeros((48, 64, 3), np.uint8))
    names = tmp_path / "nope.txt"
    argv = ["perceive", str(img), "--no-ocr", "--detector", "builtin:urban_detector"]
    assert main([*argv, "--classes", str(names)]) == 2  # was silently ignored
    err = capsys.readouterr().err
    assert f"{names} [--classes]: builtin:urban_detector has its own class names" in err


def test_perceive_folder_says_what_it_expects(tmp_path, capsys):
    assert main(["perceive", str(tmp_path), "--no-ocr"]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path}: is a folder; expected an image file" in err
    assert main(["perceive", str(tmp_path / "none.png"), "--no-ocr"]) == 2
    assert "image file not found" in capsys.readouterr().err


# -- defect 20: numbers in messages are plain numbers ------------------------------------------


def test_messages_print_plain_numbers(tmp_path, capsys):
    import numpy as np

    from mapweave.errors import ConfigError, InputError, plain_numbers

    bad = tmp_path / "bad.tum"
    bad.write_text("1.0 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n")
    good = tmp_path / "good.tum"
    good.write_text("".join(f"{t}.0 {t} 0 0 0 0 0 1\n" for t in range(5)))
    assert main(["eval", "ate", str(bad), str(good)]) == 2
    err = capsys.readouterr().err
    assert f"{bad} [line 2]: timestamp 0.5 does not increase" in err and "np." not in err
    # any message formatting numpy scalars with !r, alone or in a tuple, reads as numbers
    x, n = np.float64(0.25), np.int64(3)
    assert str(InputError(f"got {x!r} and {(x, n, np.True_)}", path="f")) == (
        "f: got 0.25 and (0.25, 3, True)"
    )
    assert str(ConfigError(f"{np.float32(1.5)!r}")) == "1.5"
    assert plain_numbers("np.float64(nan) np.uint8(7)") == "nan 7"


@pytest.mark.parametrize(
    ("opt", "field"),
    [
        (["--batch-size", "0"], "--batch-size"),
        (["--epochs", "0"], "--epochs"),
        (["--lr", "nan"], "--lr"),
        (["--lr", "0"], "--lr"),
        (["--fov-up", "-20"], "--fov-up"),
        (["--rows", "1"], "--rows"),
    ],
)
def test_train_seg_options_out_of_range_refused_before_any_work(tmp_path, capsys, opt, field):
    """``--batch-size 0`` divided by zero once torch was there; NaN passes click's ranges."""
    code = main(["train-seg", str(tmp_path), "--out", str(tmp_path / "m.onnx"), *opt])
    err = capsys.readouterr().err
    assert code == 2 and field in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_python_dash_m_mapweave_runs_the_cli():
    r = subprocess.run(
        [sys.executable, "-m", "mapweave", "--version"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0 and r.stdout.startswith("mapweave ")
