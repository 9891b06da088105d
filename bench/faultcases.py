"""The bad-input and fault sweep (issue 15): a catalogue of cases and the runner that checks them.

One case = a command line, the steps that build its inputs in a fresh workspace (from small
fixtures built once, :func:`build_fixtures`), the exit code it must end with (2 for bad input,
130 for Ctrl-C, 143 for SIGTERM, 0 for a good input that must keep working) and the fragments
its output must hold (the file or field it names). :func:`run_case` runs it and checks, beyond
the exit code and the message:

* no ``Traceback`` and no numpy repr (``np.float64(...)``) in the output;
* every file that was in the workspace before is still there, byte for byte (unless the case
  says which may change);
* after a failure nothing new is left (no half-written output); after a success every new
  folder carries mapweave's marker (it is complete); never a hidden temp folder
  (``.NAME.*.tmp`` / ``.NAME.old-*``) left behind.

Commands run in-process through :func:`mapweave.cli.main` (output captured; an alarm bounds a
hang) where that is equivalent: most cases, at about 0.1 s each against 2-3 s for a new
interpreter. Signals (Ctrl-C, SIGTERM, kill -9), the served browser app, a working directory, a
memory cap and work an alarm cannot stop run in a subprocess (``python -m mapweave``, or the
console script's entry ``mapweave.cli:main`` through ``-c`` while the package has no
``__main__``).

Used by ``tests/faults/`` (one test a case) and ``python -m bench faults`` (counts, a row in
bench/results.json). ``Case.defect`` names the issue-15 defect a case reproduces; ``Case.note``
says why an expectation is what it is where that was a choice.
"""

from __future__ import annotations

import contextlib
import fnmatch
import hashlib
import importlib.util
import io
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
import traceback
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from mapweave.io.outputs import MARKER  # in every folder mapweave writes: the folder is complete

#: Output holding one of these is not clean whatever else it says.
FORBIDDEN = ("Traceback (most recent call last)", "np.float64(", "np.int64(", "np.float32(")
#: Wide, so that rich never wraps a file name (matching also ignores whitespace).
COLUMNS = "1000"
Step = Callable[["Workspace"], None]


# =============================================================================== fixtures
@dataclass(frozen=True)
class Fixtures:
    """Small real inputs, built once per run in ``root`` (never modified by a case: workspaces
    get hard links, and every step that changes a file replaces it)."""

    root: Path

    def __getitem__(self, name: str) -> Path:
        return self.root / name


def _scene(rng, n: int = 6000):
    """A 30 x 12 m hall: floor, four walls, four boxes (world frame, metres)."""
    import numpy as np

    parts = [np.c_[rng.uniform([-5, -6], [25, 6], (n, 2)), np.zeros(n)]]
    for y in (-6.0, 6.0):
        g = rng.uniform([-5, 0], [25, 4], (n // 2, 2))
        parts.append(np.c_[g[:, 0], np.full(len(g), y), g[:, 1]])
    for x in (-5.0, 25.0):
        g = rng.uniform([-6, 0], [6, 4], (n // 4, 2))
        parts.append(np.c_[np.full(len(g), x), g])
    for cx, cy in ((3, 2), (8, -3), (13, 3), (18, -2)):
        parts.append(rng.uniform([cx - 0.5, cy - 0.5, 0], [cx + 0.5, cy + 0.5, 1.5], (n // 8, 3)))
    return np.concatenate(parts)


def write_sequence(seq: Path, scans: int = 6, step: float = 0.5, points: int = 6000) -> Path:
    """A KITTI/SemanticKITTI sequence of a LiDAR moving along x in :func:`_scene`: velodyne/,
    labels/ (raw id 40, road), times.txt, poses.txt (identity ``Tr``) and calib.txt."""
    import numpy as np

    rng = np.random.default_rng(0)
    world = _scene(rng, points)
    (seq / "velodyne").mkdir(parents=True)
    (seq / "labels").mkdir()
    poses = []
    for i in range(scans):
        t = np.array([i * step, 0.0, 1.0])
        p = world - t
        p = p[np.linalg.norm(p, axis=1) < 30] + rng.normal(0, 0.01, (1, 3))
        np.c_[p, rng.uniform(0, 1, len(p))].astype("<f4").tofile(seq / "velodyne" / f"{i:06d}.bin")
        np.full(len(p), 40, "<u4").tofile(seq / "labels" / f"{i:06d}.label")
        poses.append(" ".join(f"{v:.6f}" for v in np.c_[np.eye(3), t].ravel()))
    (seq / "poses.txt").write_text("\n".join(poses) + "\n")
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6f}\n" for i in range(scans)))
    (seq / "calib.txt").write_text("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    return seq


def _tum_from_poses(seq: Path) -> str:
    """The sequence's poses.txt as TUM lines (the LiDAR frame: ``Tr`` is the identity)."""
    rows = []
    for k, line in enumerate(seq.joinpath("poses.txt").read_text().split("\n")):
        if line.strip():
            v = [float(x) for x in line.split()]
            rows.append(f"{0.1 * k:.6f} {v[3]} {v[7]} {v[11]} 0 0 0 1")
    return "\n".join(rows) + "\n"


def _huge_png(path: Path, side: int = 20000) -> None:
    """A valid all-black ``side`` x ``side`` greyscale PNG (about 0.6 MB on disk, 400 MB
    decoded), written as a stream so building it costs no memory."""
    import struct

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    z = zlib.compressobj(9)
    rows = (b"\x00" * (side + 1)) * 100
    body = b"".join(z.compress(rows) for _ in range(side // 100)) + z.flush()
    head = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", head) + chunk(b"IDAT", body) + chunk(b"IEND", b"")
    )


def _marker_cloud(fx: Path) -> None:
    """icloud.ply: a floor (intensity 20) with four bright tape markers (intensity 250) at
    known places; markers.json (format 1) and distances.csv name them."""
    import numpy as np

    from mapweave.io.ply import write_ply

    rng = np.random.default_rng(1)
    floor = np.c_[rng.uniform(0, 10, (4000, 2)), np.zeros(4000)]
    centres = np.array([[1.0, 1, 0], [8, 1, 0], [8, 8, 0], [1, 8, 0]])
    tape = np.concatenate([c + rng.normal(0, 0.02, (40, 3)) for c in centres])
    pts = np.concatenate([floor, tape]).astype(np.float32)
    inten = np.r_[np.full(len(floor), 20.0), np.full(len(tape), 250.0)].astype(np.float32)
    write_ply(
        fx / "icloud.ply", {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "intensity": inten}
    )
    names = ["M1", "M2", "M3", "M4"]
    doc = {
        "format_version": 1,
        "markers": [
            {"name": n, "position": c.tolist()} for n, c in zip(names, centres, strict=True)
        ],
        "pairs": [["M1", "M2"], ["M2", "M3"], ["M1", "M3"]],
    }
    (fx / "markers.json").write_text(json.dumps(doc, indent=1))
    (fx / "distances.csv").write_text("name_a,name_b,distance_m\nM1,M2,7.0\nM2,M3,7.0\n")


def _run_quietly(argv: list[str], cwd: Path | None = None) -> None:
    """``mapweave ARGV`` in-process for a fixture; its output only shown if it fails."""
    from mapweave.cli import main

    buf = io.StringIO()
    old = Path.cwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            code = main(argv)
    finally:
        os.chdir(old)
    if code != 0:
        raise RuntimeError(f"fixture `mapweave {' '.join(argv)}` exited {code}:\n{buf.getvalue()}")


def build_fixtures(root: Path) -> Fixtures:
    """Build every fixture in ``root`` (once: a stamp file marks a complete build). ~15 s."""
    root = Path(root)
    if (root / ".complete").is_file():
        return Fixtures(root)
    root.mkdir(parents=True, exist_ok=True)
    seq = write_sequence(root / "agent" / "seq")
    (root / "agent" / "gt_lidar.tum").write_text(_tum_from_poses(seq))  # simulator-style GT
    write_sequence(root / "longseq", scans=150, step=0.2, points=2500)
    _run_quietly(["map", str(seq), "--out", str(root / "sess"), "--no-perception"])
    _run_quietly(["fuse", str(root / "sess"), "--out", str(root / "run")])
    # a ROS 2 bag (mcap) with LiDAR, IMU, camera: one simulated agent, 4 s
    _run_quietly(["simulate", "--quick", "--agents", "1", "--out", str(root / "mission")])
    _clouds(root)
    _sequence_files(root, seq)
    _point_folder(seq, root / "pcds")
    _marker_cloud(root)
    _image(root / "img.png")
    _huge_png(root / "huge.png")
    (root / ".complete").write_text("ok\n")
    return Fixtures(root)


def _clouds(root: Path) -> None:
    """cloud.ply (the fused map.ply: label -1 = unlabelled), lmap.ply (all labelled), and the
    same points as cloud.npz and cloud.pcd (x, y, z only)."""
    import numpy as np

    from mapweave.eval.files import read_cloud
    from mapweave.io.pcd import write_pcd

    shutil.copyfile(root / "run" / "map.ply", root / "cloud.ply")
    _labelled_map(root / "cloud.ply", root / "lmap.ply")
    pts = read_cloud(root / "cloud.ply")["points"].astype(np.float32)
    np.savez(root / "cloud.npz", points=pts)
    write_pcd(root / "cloud.pcd", {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]})


def _point_folder(seq: Path, out: Path, scans: int = 4) -> None:
    """A PCD folder (one binary .pcd a scan: x, y, z, intensity) of the sequence's scans."""
    import numpy as np

    from mapweave.io.pcd import write_pcd

    out.mkdir()
    for i in range(scans):
        a = np.fromfile(seq / "velodyne" / f"{i:06d}.bin", "<f4").reshape(-1, 4)
        fields = {"x": a[:, 0], "y": a[:, 1], "z": a[:, 2], "intensity": a[:, 3]}
        write_pcd(out / f"{i:06d}.pcd", fields)


def _sequence_files(root: Path, seq: Path) -> None:
    """Single files taken from the sequence and its session: two scans, trajectories (TUM,
    KITTI), label files and folders."""
    for k in (0, 1):
        shutil.copyfile(seq / "velodyne" / f"{k:06d}.bin", root / f"scan{k}.bin")
    shutil.copyfile(root / "sess" / "trajectory.tum", root / "est.tum")
    (root / "ref.tum").write_text(_tum_from_poses(seq))
    shutil.copyfile(seq / "poses.txt", root / "ref.kitti")
    for d in ("gtl", "predl"):
        shutil.copytree(seq / "labels", root / d)
    for name in ("gt.label", "pred.label"):
        shutil.copyfile(seq / "labels" / "000000.label", root / name)


def _labelled_map(src: Path, dst: Path) -> None:
    """The fused map with every voxel labelled (unlabelled -1 -> 0)."""
    import numpy as np

    from mapweave.io.ply import read_ply, write_ply

    f = read_ply(src)
    f["label"] = np.maximum(np.asarray(f["label"]), 0).astype(np.int32)
    write_ply(dst, f)


def _image(path: Path) -> None:
    import cv2
    import numpy as np

    img = np.full((96, 128, 3), 200, np.uint8)
    cv2.rectangle(img, (20, 20), (60, 70), (30, 30, 220), -1)
    cv2.imwrite(str(path), img)


# ============================================================================== workspace
class Workspace:
    """A fresh folder for one case; steps put inputs here (links to fixtures, then edits)."""

    def __init__(self, root: Path, fx: Fixtures):
        self.root, self.fx = Path(root), fx
        self.keep: list = []  # objects held open while the command runs (e.g. a bound socket)

    def path(self, rel: str) -> Path:
        return self.root / rel


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:  # another file system
        shutil.copy2(src, dst)


def _link_tree(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.is_dir():
        shutil.copytree(src, dst, copy_function=_link_or_copy)
    else:
        _link_or_copy(src, dst)


def _replace(path: Path, data: bytes) -> None:
    """Write ``data`` to a NEW file at ``path`` (never through a hard link to a fixture)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_file() or path.is_symlink():
        path.unlink()
    path.write_bytes(data)


# -- steps: each returns a function of the workspace ----------------------------------------------
def use(name: str, as_: str | None = None) -> Step:
    """Link fixture ``name`` into the workspace (as ``as_``)."""
    return lambda ws: _link_tree(ws.fx[name], ws.path(as_ or Path(name).name))


def text(rel: str, content: str) -> Step:
    return lambda ws: _replace(ws.path(rel), content.encode())


def data(rel: str, content: bytes) -> Step:
    return lambda ws: _replace(ws.path(rel), content)


def mkdir(rel: str, files: Iterable[str] = ()) -> Step:
    """A folder (with empty ``files`` in it)."""

    def step(ws: Workspace) -> None:
        ws.path(rel).mkdir(parents=True, exist_ok=True)
        for f in files:
            _replace(ws.path(rel) / f, b"user data\n")

    return step


def delete(rel: str) -> Step:
    def step(ws: Workspace) -> None:
        p = ws.path(rel)
        shutil.rmtree(p) if p.is_dir() else p.unlink()

    return step


def truncate(rel: str, keep: float | int = 0.5) -> Step:
    """Cut a file to ``keep`` bytes (int) or that fraction of its size (float)."""

    def step(ws: Workspace) -> None:
        raw = ws.path(rel).read_bytes()
        n = keep if isinstance(keep, int) else int(len(raw) * keep)
        _replace(ws.path(rel), raw[:n])

    return step


def append(rel: str, extra: bytes) -> Step:
    return lambda ws: _replace(ws.path(rel), ws.path(rel).read_bytes() + extra)


def edit_text(rel: str, fn: Callable[[str], str]) -> Step:
    return lambda ws: _replace(ws.path(rel), fn(ws.path(rel).read_text()).encode())


def edit_json(rel: str, fn: Callable[[object], object]) -> Step:
    """Replace a JSON file by ``fn(doc)`` (``fn`` may change ``doc`` in place and return None)."""

    def step(ws: Workspace) -> None:
        doc = json.loads(ws.path(rel).read_text())
        new = fn(doc)
        body = json.dumps(doc if new is None else new, indent=1, allow_nan=True)
        _replace(ws.path(rel), body.encode())

    return step


def edit_npz(rel: str, fn: Callable[[dict], dict]) -> Step:
    """Replace an .npz by ``fn(arrays)`` (a dict of numpy arrays)."""

    def step(ws: Workspace) -> None:
        import numpy as np

        with np.load(ws.path(rel), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        buf = io.BytesIO()
        np.savez(buf, **fn(arrays))
        _replace(ws.path(rel), buf.getvalue())

    return step


def symlink(rel: str, target: str) -> Step:
    """``rel`` becomes a symbolic link to ``target`` (``{ws}`` = the workspace)."""

    def step(ws: Workspace) -> None:
        p = ws.path(rel)
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()
        p.parent.mkdir(parents=True, exist_ok=True)
        p.symlink_to(target.replace("{ws}", str(ws.root)))

    return step


def stale(rel: str) -> Step:
    """A temp folder as a process killed by ``kill -9`` left it (a day old, a dead PID)."""

    def step(ws: Workspace) -> None:
        p = ws.path(rel)
        p.mkdir(parents=True)
        (p / "half.npz").write_bytes(b"PK\x03\x04 half-written")
        old = time.time() - 86400
        for q in (p / "half.npz", p):
            os.utime(q, (old, old))

    return step


def killed(line: str, when: str, timeout: float = 60.0) -> Step:
    """Run ``mapweave LINE`` and ``kill -9`` it once the workspace glob ``when`` matches (what
    a crash or an OOM kill leaves behind)."""

    def step(ws: Workspace) -> None:
        argv = shlex.split(line.replace("{ws}", str(ws.root)))
        proc = subprocess.Popen(
            [*entry_command(), *argv],
            cwd=ws.root,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        t0 = time.monotonic()
        while proc.poll() is None and not any(ws.root.glob(when)):
            if time.monotonic() - t0 > timeout:
                break
            time.sleep(0.05)
        proc.kill()
        proc.wait()
        if not any(ws.root.glob(when)):
            raise RuntimeError(f"`mapweave {line}` left no {when} to clean up")

    return step


def bound_port(port: int) -> Step:
    """Hold ``port`` on 127.0.0.1 while the command runs (a port already in use)."""

    def step(ws: Workspace) -> None:
        import socket

        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
        s.listen(1)
        ws.keep.append(s)

    return step


# =================================================================================== cases
@dataclass(frozen=True)
class Case:
    """One bad input or fault. ``argv`` items may hold ``{ws}`` (the workspace folder).

    ``exit``: the exit code (or the codes) that are right. ``expect``: fragments the output
    must hold (compared without case and whitespace); ``forbid``: fragments it must not hold.
    ``may_change``: workspace globs of files that may change or appear (also after a failure).
    ``{ws}`` in ``expect``/``forbid`` is the workspace too.
    ``interrupt``: send SIGINT (``stop_signal``) this many seconds after start, or as soon as
    the output holds ``interrupt_on`` or a path matches ``interrupt_on_file`` (the first).
    ``check(ws, output)``: further reasons.
    ``note``: why the expectation is what it is, where that is a choice.
    """

    name: str
    argv: tuple[str, ...]
    make: tuple[Step, ...] = ()
    exit: int | tuple[int, ...] = 2
    expect: tuple[str, ...] = ()
    forbid: tuple[str, ...] = ()
    defect: int | None = None
    env: dict[str, str] = field(default_factory=dict)
    cwd: str | None = None
    may_change: tuple[str, ...] = ()
    interrupt: float | None = None
    interrupt_on: str | None = None
    interrupt_on_file: str | None = None  # ... or once this workspace glob matches a path
    timeout: float = 90.0
    subprocess: bool = False
    check: Callable[[Workspace, str], list[str]] | None = None
    note: str = ""
    slow: bool = False  # over ~10 s (pytest -m "not slow" leaves it out)
    stop_signal: str = "SIGINT"  # what the interrupt sends (SIGTERM: exit 143, "terminated")
    memory_gb: float | None = None  # address-space cap of the subprocess (RLIMIT_AS)
    plain_folders: tuple[str, ...] = ()  # new folders that are only parents (no marker)

    @property
    def command(self) -> str:
        """The mapweave command (``eval`` for its subcommands), past the global options."""
        words = [a for a in self.argv if not a.startswith("-") and "{ws}" not in a]
        return words[0] if words else ""

    @property
    def exits(self) -> tuple[int, ...]:
        return self.exit if isinstance(self.exit, tuple) else (self.exit,)

    @property
    def needs_subprocess(self) -> bool:
        return bool(self.subprocess or self.stops or self.cwd or self.memory_gb)

    @property
    def stops(self) -> bool:
        """The runner sends a signal (an interrupt, a kill)."""
        return bool(self.interrupt or self.interrupt_on or self.interrupt_on_file)


@dataclass
class Result:
    """What one case did and why it is not clean (``reasons`` empty = clean)."""

    name: str
    code: int | None
    seconds: float
    output: str
    reasons: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)

    @property
    def clean(self) -> bool:
        return not self.reasons

    def describe(self) -> str:
        tail = "\n".join(line.rstrip() for line in self.output.strip().splitlines()[-12:])
        return f"{self.name}: " + "; ".join(self.reasons) + f"\n--- output (tail) ---\n{tail}"


# ================================================================================== runner
def _snapshot(root: Path) -> dict[str, str]:
    """Workspace-relative path -> sha256 of every file ('/' for a folder)."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_symlink() or not p.is_file():
            out[rel] = "/" if p.is_dir() else "?"
        else:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _norm(s: str) -> str:
    return re.sub(r"[\s│┃]+", "", s).lower()


def _temp_name(part: str) -> bool:
    return part.startswith(".") and (part.endswith(".tmp") or ".old-" in part)


def _is_temp(rel: str) -> bool:
    """A hidden temp file or folder (``.NAME.*.tmp``, ``.NAME.old-PID``) or inside one."""
    return any(_temp_name(part) for part in rel.split("/"))


def _temp_prefix(rel: str) -> str:
    parts = rel.split("/")
    k = next(i for i, part in enumerate(parts) if _temp_name(part))
    return "/".join(parts[: k + 1])


class _Alarm(BaseException):
    """Raised in the case's frame when its in-process run passes its timeout."""


@contextlib.contextmanager
def _environment(env: dict[str, str]):
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _in_process(argv: list[str], env: dict[str, str], timeout: float) -> tuple[int | None, str]:
    """``mapweave.cli.main(argv)`` with stdout+stderr captured; (None, output) on a timeout."""
    from mapweave import cli

    buf = io.StringIO()

    def alarm(signum, frame):
        raise _Alarm()

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    cli.state.config_path, cli.state.verbose = None, 0
    try:
        with (
            _environment({"COLUMNS": COLUMNS, **env}),
            contextlib.redirect_stdout(buf),
            contextlib.redirect_stderr(buf),
        ):
            try:
                code = cli.main(argv)
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else 1
            except _Alarm:
                code = None
            except Exception:  # a crash: what a user would see is the traceback
                traceback.print_exc(file=buf)
                code = 1
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    return code, buf.getvalue()


def entry_command() -> list[str]:
    """How a subprocess runs mapweave: ``python -m mapweave`` when the package has a
    ``__main__``, else the console script's own entry (``mapweave.cli:main``) through ``-c``."""
    if importlib.util.find_spec("mapweave.__main__") is not None:
        return [sys.executable, "-m", "mapweave"]
    boot = "import sys; from mapweave.cli import main; sys.exit(main(sys.argv[1:]))"
    return [sys.executable, "-c", boot]


def _subprocess(case: Case, argv: list[str], cwd: Path, ws: Path) -> tuple[int | None, str]:
    """Run in a new interpreter in ``cwd``; the case's signal when it asks (``ws``: its
    workspace, where ``interrupt_on_file`` looks); (None, output) on a timeout."""
    env = {**os.environ, "COLUMNS": COLUMNS, "PYTHONUNBUFFERED": "1", **case.env}
    if case.memory_gb is not None:  # thread pools reserve address space per core: one thread
        env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    proc = subprocess.Popen(
        [*entry_command(), *argv],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        preexec_fn=None if case.memory_gb is None else _memory_cap(case.memory_gb),
    )
    chunks: list[str] = []
    reader = threading.Thread(
        target=lambda: chunks.extend(
            iter(lambda: proc.stdout.readline().decode(errors="replace"), "")
        ),
        daemon=True,
    )
    reader.start()
    t0, sent = time.monotonic(), False
    while proc.poll() is None:
        now = time.monotonic() - t0
        if now > case.timeout:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            reader.join(2)
            return None, "".join(chunks)
        due = case.interrupt is not None and now >= case.interrupt
        seen = case.interrupt_on is not None and _norm(case.interrupt_on) in _norm("".join(chunks))
        made = case.interrupt_on_file is not None and any(ws.glob(case.interrupt_on_file))
        if not sent and (due or seen or made):
            proc.send_signal(getattr(signal, case.stop_signal))
            sent = True
        time.sleep(0.05)
    reader.join(5)
    out = "".join(chunks)
    if case.stops and not sent:
        out += "\n[faultcases: the command ended before the interrupt was sent]"
    return proc.returncode, out


def _memory_cap(gb: float) -> Callable[[], None]:
    """A preexec_fn capping the child's address space: a runaway read fails, not the machine."""

    def cap() -> None:
        import resource

        limit = int(gb * 1024**3)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    return cap


def _checks(case: Case, code: int | None, out: str, root: Path) -> list[str]:
    """Exit code, forbidden text, and the fragments (``{ws}`` = ``root``) of one run."""
    reasons = []
    if code is None:
        reasons.append(f"no exit within {case.timeout:g} s (hang)")
    elif code not in case.exits:
        want = " or ".join(map(str, case.exits))
        reasons.append(f"exit {code}, expected {want}")
    if "[faultcases:" in out:
        reasons.append("ended before the interrupt")
    for bad in FORBIDDEN:
        if bad in out:
            reasons.append("traceback" if "Traceback" in bad else f"prints {bad}...)")
    flat = _norm(out)
    for frag in case.expect:
        if _norm(frag.replace("{ws}", str(root))) not in flat:
            reasons.append(f"output lacks {frag!r}")
    for frag in case.forbid:
        if _norm(frag.replace("{ws}", str(root))) in flat:
            reasons.append(f"output has {frag!r}")
    return reasons


def _allowed(rel: str, globs: tuple[str, ...]) -> bool:
    return any(fnmatch.fnmatch(rel, g) or rel.startswith(g.rstrip("*/") + "/") for g in globs)


def _file_checks(case: Case, before: dict, after: dict, failed: bool) -> tuple[list, list]:
    """(reasons, lost files): pre-existing files gone or changed; new files after a failure;
    hidden temp folders anywhere."""
    reasons, lost = [], []
    for rel, digest in before.items():
        if _allowed(rel, case.may_change) or digest == "/" or _is_temp(rel):
            continue
        if rel not in after:
            lost.append(rel)
        elif after[rel] != digest:
            lost.append(rel)
    if lost:
        reasons.append(f"{len(lost)} user files lost or changed (e.g. {lost[0]})")
    gone_dirs = [r for r, d in before.items() if d == "/" and r not in after]
    gone_dirs = [r for r in gone_dirs if not _allowed(r, case.may_change) and not _is_temp(r)]
    if gone_dirs:
        reasons.append(f"folder removed: {gone_dirs[0]}")
    temps = sorted({_temp_prefix(r) for r in after if _is_temp(r)})
    temps = [t for t in temps if not _allowed(t, case.may_change)]
    if temps:
        reasons.append(f"temp left: {temps[0]}")
    if failed:
        new = [r for r in after if r not in before and not _allowed(r, case.may_change)]
        new = [r for r in new if not _is_temp(r)]
        if new:
            reasons.append(f"wrote {new[0]} although it failed")
    else:  # a folder mapweave wrote is complete: it carries its marker
        made = [r for r, d in after.items() if d == "/" and "/" not in r and r not in before]
        unmarked = [r for r in made if not _is_temp(r) and f"{r}/{MARKER}" not in after]
        unmarked = [r for r in unmarked if r not in case.plain_folders]
        if unmarked:
            reasons.append(f"new folder {unmarked[0]} has no {MARKER}")
    return reasons, lost


def run_case(case: Case, fx: Fixtures, workdir: Path) -> Result:
    """Build the case's inputs in ``workdir`` (a fresh, empty folder), run it, check it."""
    ws = Workspace(Path(workdir), fx)
    ws.root.mkdir(parents=True, exist_ok=True)
    for step in case.make:
        step(ws)
    argv = [a.replace("{ws}", str(ws.root)) for a in case.argv]
    before = _snapshot(ws.root)
    t0 = time.perf_counter()
    try:
        if case.needs_subprocess:
            cwd = Path(case.cwd.replace("{ws}", str(ws.root))) if case.cwd else ws.root
            code, out = _subprocess(case, argv, cwd, ws.root)
        else:
            code, out = _in_process(argv, case.env, case.timeout)
    finally:
        for held in ws.keep:
            held.close()
    seconds = time.perf_counter() - t0
    reasons = _checks(case, code, out, ws.root)
    after = _snapshot(ws.root)
    failed = code is None or code != 0
    more, lost = _file_checks(case, before, after, failed)
    reasons += more
    if case.check is not None and not reasons:
        reasons += case.check(ws, out)
    return Result(case.name, code, seconds, out, reasons, lost)


def run_all(
    cases: list[Case], fx: Fixtures, workdir: Path, progress: Callable | None = None
) -> list[Result]:
    """Every case in its own ``workdir/NNN`` folder (removed after a clean run)."""
    results = []
    for k, case in enumerate(cases):
        d = Path(workdir) / f"{k:03d}"
        r = run_case(case, fx, d)
        if r.clean:
            shutil.rmtree(d, ignore_errors=True)
        results.append(r)
        if progress is not None:
            progress(case, r)
    return results


# ================================================================================ catalogue
W = "{ws}"
SEQ, SESS, RUN = use("agent/seq"), use("sess"), use("run")
NAN_ROW = "0.5 nan 0 0 0 0 0 1\n"


def C(name: str, line: str, *make: Step, expect: str | tuple[str, ...] = (), **kw) -> Case:
    """A case from its command line as typed (split like a shell; ``{ws}`` is the workspace)
    and the steps that make its inputs."""
    expect = (expect,) if isinstance(expect, str) else tuple(expect)
    return Case(name, tuple(shlex.split(line)), make, expect=expect, **kw)


def _folder_complete(rel: str, marker: str) -> Callable[[Workspace, str], list[str]]:
    """A check: ``rel`` was written and holds ``marker`` (its manifest / summary)."""

    def check(ws: Workspace, out: str) -> list[str]:
        return [] if ws.path(rel).joinpath(marker).is_file() else [f"{rel}/{marker} not written"]

    return check


def _json_has(rel: str, *keys: str) -> Callable[[Workspace, str], list[str]]:
    """A check: the JSON file ``rel`` holds the nested key path ``keys``."""

    def check(ws: Workspace, out: str) -> list[str]:
        try:
            doc = json.loads(ws.path(rel).read_text())
            for k in keys:
                doc = doc[k]
        except (OSError, ValueError, KeyError, TypeError):
            return [f"{rel} lacks {'.'.join(keys)}"]
        return []

    return check


def _token_url(ws: Workspace, out: str) -> list[str]:
    """A check: the printed URL carries a token path (``http://HOST:PORT/TOKEN/``)."""
    if re.search(r"http://[^/\s]+:\d+/[A-Za-z0-9_-]{16,}", out):
        return []
    return ["the printed URL has no token"]


def _manifest_edit(fn) -> Step:
    return edit_json("sess/manifest.json", fn)


def _kf(doc, key, value):
    doc["keyframes"][0][key] = value


def _common_path_cases(cmd: str, after: str = "", what: str = "") -> list[Case]:
    """The input of ``cmd`` missing, empty, or garbage (``what``: its suffix)."""
    p = cmd.replace(" ", "-")
    return [
        C(f"{p}-missing-input", f"{cmd} {W}/nope{what} {after}", expect=f"nope{what}"),
        C(
            f"{p}-empty-file",
            f"{cmd} {W}/empty{what} {after}",
            text(f"empty{what}", ""),
            expect=f"empty{what}",
        ),
        C(
            f"{p}-garbage-file",
            f"{cmd} {W}/junk{what} {after}",
            data(f"junk{what}", os.urandom(3000)),
            expect=f"junk{what}",
        ),
    ]


# -- info -----------------------------------------------------------------------------------------
def _info_cases() -> list[Case]:
    cases = _common_path_cases("info")
    cases += [
        C("info-empty-folder", "info {ws}/emptydir", mkdir("emptydir"), expect="emptydir"),
        C("info-good-sequence", "info {ws}/seq", SEQ, exit=0, expect="kitti"),
        C("info-good-session", "info {ws}/sess", SESS, exit=0, expect="seq"),
        C("info-good-session-json", "info {ws}/sess --json", SESS, exit=0),
        C(
            "info-truncated-scan",
            "info {ws}/seq",
            SEQ,
            append("seq/velodyne/000003.bin", b"\0\0\0"),
            exit=(0, 2),
            expect=("000003.bin", "truncated"),
            defect=21,
            note="info may report (exit 0) or refuse (exit 2); it must name the scan as truncated",
        ),
        C(
            "info-session-deleted-submap",
            "info {ws}/sess",
            SESS,
            delete("sess/submaps/000000.npz"),
            expect="000000.npz",
            defect=16,
        ),
        C(
            "info-session-deleted-keyframe",
            "info {ws}/sess",
            SESS,
            delete("sess/keyframes/000000.npz"),
            expect="000000.npz",
            defect=16,
        ),
        C(
            "info-session-path-escapes",
            "info {ws}/sess",
            SESS,
            _manifest_edit(lambda d: _kf(d, "cloud", "../../../../etc/passwd")),
            expect="etc/passwd",
            defect=16,
        ),
        C(
            "info-session-absolute-path",
            "info {ws}/sess",
            SESS,
            _manifest_edit(lambda d: _kf(d, "submap", "/etc/passwd")),
            expect="/etc/passwd",
            defect=16,
        ),
        C(
            "info-session-symlink-escapes",
            "info {ws}/sess",
            SESS,
            symlink("sess/submaps/000000.npz", "/etc/hostname"),
            expect="000000.npz",
            defect=16,
            note="a file the manifest names is a link leading out of the session",
        ),
        C(
            "info-session-manifest-not-json",
            "info {ws}/sess",
            SESS,
            text("sess/manifest.json", "{not json"),
            expect="manifest.json",
        ),
        C(
            "info-session-manifest-empty",
            "info {ws}/sess",
            SESS,
            text("sess/manifest.json", ""),
            expect="manifest.json",
        ),
        C(
            "info-session-manifest-list",
            "info {ws}/sess",
            SESS,
            text("sess/manifest.json", "[1, 2]"),
            expect="manifest.json",
        ),
        C(
            "info-session-future-version",
            "info {ws}/sess",
            SESS,
            _manifest_edit(lambda d: d.update(format_version=99)),
            expect=("manifest.json", "99"),
            defect=18,
        ),
        C(
            "info-session-missing-counts",
            "info {ws}/sess",
            SESS,
            _manifest_edit(lambda d: d.pop("counts")),
            expect="manifest.json",
        ),
        C(
            "info-session-keyframes-not-list",
            "info {ws}/sess",
            SESS,
            _manifest_edit(lambda d: d.update(keyframes=7)),
            expect=("manifest.json", "keyframes"),
        ),
        C(
            "info-sequence-short-times",
            "info {ws}/seq",
            SEQ,
            text("seq/times.txt", "0.0\n0.1\n"),
            expect="times.txt",
        ),
        C(
            "info-sequence-bad-times",
            "info {ws}/seq",
            SEQ,
            text("seq/times.txt", "a\nb\nc\nd\ne\nf\n"),
            expect="times.txt",
        ),
        C(
            "info-sequence-no-scans",
            "info {ws}/seq",
            SEQ,
            delete("seq/velodyne"),
            mkdir("seq/velodyne"),
            expect="velodyne",
        ),
        C(
            "info-bag-not-a-bag",
            "info {ws}/x.bag",
            data("x.bag", b"#ROSBAG V2.0\n" + os.urandom(500)),
            expect="x.bag",
        ),
        C(
            "info-mcap-truncated",
            "info {ws}/x.mcap",
            data("x.mcap", b"\x89MCAP0\r\n" + os.urandom(200)),
            expect="x.mcap",
        ),
    ]
    return cases


# -- odometry -------------------------------------------------------------------------------------
def _odometry_cases() -> list[Case]:
    cases = _common_path_cases("odometry", f"--out {W}/t.tum")
    cases += [
        C(
            "odometry-good",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            exit=0,
            may_change=("t.tum",),
        ),
        C(
            "odometry-out-parents-made",
            "odometry {ws}/seq --out {ws}/a/b/t.tum --format kitti",
            SEQ,
            exit=0,
            may_change=("a",),
            plain_folders=("a",),
            check=lambda ws, out: [] if ws.path("a/b/t.tum").is_file() else ["no a/b/t.tum"],
        ),
        C(
            "odometry-out-existing-dir",
            "odometry {ws}/seq --out {ws}/outdir",
            SEQ,
            mkdir("outdir", ["keep.txt"]),
            expect="outdir",
            defect=5,
        ),
        C(
            "odometry-out-under-a-file",
            "odometry {ws}/seq --out {ws}/afile/t.tum",
            SEQ,
            text("afile", "x"),
            expect="afile",
            defect=5,
        ),
        C(
            "odometry-out-in-proc",
            "odometry {ws}/seq --out /proc/mapweave-t.tum",
            SEQ,
            expect="/proc",
            defect=5,
        ),
        C(
            "odometry-out-is-a-scan",
            "odometry {ws}/seq --out {ws}/seq/velodyne/000000.bin",
            SEQ,
            expect="000000.bin",
            defect=1,
        ),
        C(
            "odometry-out-is-poses",
            "odometry {ws}/seq --out {ws}/seq/poses.txt",
            SEQ,
            expect="poses.txt",
            defect=1,
        ),
        C(
            "odometry-bad-format",
            "odometry {ws}/seq --out {ws}/t.tum --format xyz",
            SEQ,
            expect="--format",
        ),
        C(
            "odometry-max-frames-0",
            "odometry {ws}/seq --out {ws}/t.tum --max-frames 0",
            SEQ,
            expect="--max-frames",
        ),
        C(
            "odometry-max-frames-text",
            "odometry {ws}/seq --out {ws}/t.tum --max-frames x",
            SEQ,
            expect="--max-frames",
        ),
        C(
            "odometry-truncated-scan",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            append("seq/velodyne/000003.bin", b"\0\0\0"),
            expect="000003.bin",
        ),
        C(
            "odometry-label-size-mismatch",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            truncate("seq/labels/000002.label", 400),
            expect="000002.label",
        ),
        C(
            "odometry-times-decreasing",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            text("seq/times.txt", "0.5\n0.4\n0.3\n0.2\n0.1\n0.0\n"),
            expect="times.txt",
        ),
        C(
            "odometry-times-nan",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            text("seq/times.txt", "0\n0.1\nnan\n0.3\n0.4\n0.5\n"),
            expect="times.txt",
        ),
        C(
            "odometry-short-poses",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            edit_text("seq/poses.txt", lambda s: s.splitlines()[0] + "\n"),
            exit=0,
            may_change=("t.tum",),
            expect="poses.txt",
            forbid=(": :",),
            defect=17,
            note="a warning naming poses.txt (1 pose for 6 scans); no stray ': :'",
        ),
        C(
            "odometry-garbage-poses",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            text("seq/poses.txt", "1 2 3\n"),
            exit=(0, 2),
            may_change=("t.tum",),
            expect="poses.txt",
            note="poses.txt only serves the evaluation: a warning (exit 0) or a refusal (exit 2)",
        ),
        C(
            "odometry-env-bad-value",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            env={"MAPWEAVE__ODOMETRY__MAX_RANGE": "far"},
            expect="max_range",
        ),
        C(
            "odometry-env-unknown-field",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            env={"MAPWEAVE__ODOMETRY__NO_SUCH_FIELD": "1"},
            expect="no_such_field",
        ),
        C(
            "odometry-interrupt",
            "odometry {ws}/seq --out {ws}/t.tum",
            use("longseq", "seq"),
            exit=130,
            expect="interrupted",
            interrupt_on="LiDAR-only",  # the first scan is in: the work has begun
            interrupt=20.0,
            timeout=120,
            defect=2,
        ),
        C(
            "odometry-sigterm",
            "odometry {ws}/seq --out {ws}/t.tum",
            use("longseq", "seq"),
            exit=143,
            expect="terminated",
            interrupt_on="LiDAR-only",
            interrupt=20.0,
            timeout=120,
            stop_signal="SIGTERM",
        ),
        C(
            "odometry-verbose-flag",
            "-vv odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            exit=0,
            may_change=("t.tum",),
            defect=20,
        ),
    ]
    return cases


# -- map ------------------------------------------------------------------------------------------
def _map_cases() -> list[Case]:
    m = f"map {W}/seq --no-perception --out"
    cases = _common_path_cases("map", f"--out {W}/s")
    cases += [
        C(
            "map-good",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            exit=0,
            may_change=("s",),
            check=_folder_complete("s", "manifest.json"),
        ),
        C(
            "map-out-parent-of-input-overwrite",
            "map {ws}/n/seq --no-perception --out {ws}/n --overwrite",
            use("agent/seq", "n/seq"),
            mkdir("n", ["keep.txt"]),
            expect="{ws}/n",
            defect=1,
        ),
        C(
            "map-out-is-input-overwrite",
            "map {ws}/seq --no-perception --out {ws}/seq --overwrite",
            SEQ,
            expect="seq",
            defect=1,
        ),
        C(
            "map-out-inside-input",
            "map {ws}/seq --no-perception --out {ws}/seq/s",
            SEQ,
            expect="seq",
            defect=1,
        ),
        C(
            "map-out-inside-input-overwrite",
            "map {ws}/seq --no-perception --out {ws}/seq/velodyne --overwrite",
            SEQ,
            expect="velodyne",
            defect=1,
        ),
        C(
            "map-out-foreign-folder-overwrite",
            "map {ws}/seq --no-perception --out {ws}/photos --overwrite",
            SEQ,
            mkdir("photos", ["a.jpg", "b.jpg"]),
            expect="photos",
            defect=1,
        ),
        C(
            "map-out-existing-session",
            "map {ws}/seq --no-perception --out {ws}/sess",
            SEQ,
            SESS,
            expect=("sess", "--overwrite"),
        ),
        C(
            "map-out-existing-session-overwrite",
            "map {ws}/seq --no-perception --out {ws}/sess --overwrite",
            SEQ,
            SESS,
            exit=0,
            may_change=("sess",),
            check=_folder_complete("sess", "manifest.json"),
        ),
        C(
            "map-out-existing-file",
            "map {ws}/seq --no-perception --out {ws}/afile --overwrite",
            SEQ,
            text("afile", "precious\n"),
            expect="afile",
            defect=1,
        ),
        C(
            "map-out-under-a-file",
            "map {ws}/seq --no-perception --out {ws}/afile/s",
            SEQ,
            text("afile", "x"),
            expect="afile",
            defect=5,
        ),
        C(
            "map-out-in-proc",
            "map {ws}/seq --no-perception --out /proc/mapweave-s",
            SEQ,
            expect="/proc",
            defect=5,
        ),
        C(
            "map-label-every-negative",
            "map {ws}/seq --no-perception --out {ws}/s --label-every -1",
            SEQ,
            expect="--label-every",
        ),
        C(
            "map-point-seg-unknown",
            "map {ws}/seq --no-perception --out {ws}/s --point-seg magic",
            SEQ,
            expect="--point-seg",
        ),
        C(
            "map-segmenter-with-labels",
            "map {ws}/seq --no-perception --out {ws}/s --point-seg labels --segmenter garage",
            SEQ,
            expect="--point-seg",
        ),
        C(
            "map-segmenter-missing-file",
            "map {ws}/seq --no-perception --out {ws}/s --segmenter {ws}/nope.onnx",
            SEQ,
            expect="nope.onnx",
        ),
        C(
            "map-segmenter-garbage-onnx",
            "map {ws}/seq --no-perception --out {ws}/s --segmenter {ws}/junk.onnx",
            SEQ,
            data("junk.onnx", os.urandom(2000)),
            expect="junk.",
        ),
        C(
            "map-image-seg-missing-model",
            "map {ws}/seq --no-perception --out {ws}/s --image-seg {ws}/nope.onnx",
            SEQ,
            expect="nope.onnx",
        ),
        C(
            "map-image-label-map-alone",
            "map {ws}/seq --no-perception --out {ws}/s --image-label-map {ws}/labels.txt",
            SEQ,
            text("labels.txt", "road\n"),
            expect="--image-seg",
        ),
        C(
            "map-max-frames-0",
            "map {ws}/seq --no-perception --out {ws}/s --max-frames 0",
            SEQ,
            expect="--max-frames",
        ),
        C(
            "map-truncated-scan",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            append("seq/velodyne/000003.bin", b"\0\0\0"),
            expect="000003.bin",
        ),
        C(
            "map-empty-scan-file",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            text("seq/velodyne/000002.bin", ""),
            exit=(0, 2),
            may_change=("s",),
            expect="000002.bin",
            note="an empty scan may be skipped with a warning naming it, or refused",
        ),
        C(
            "map-label-size-mismatch",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            truncate("seq/labels/000001.label", 400),
            expect="000001.label",
        ),
        C(
            "map-label-not-multiple-of-4",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            append("seq/labels/000001.label", b"\0"),
            expect="000001.label",
        ),
        C(
            "map-short-times",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            text("seq/times.txt", "0\n0.1\n"),
            expect="times.txt",
        ),
        C(
            "map-point-seg-labels-semantickitti",
            "map {ws}/seq --no-perception --out {ws}/s --point-seg labels",
            SEQ,
            exit=0,
            may_change=("s",),
            forbid=("occupancy only",),
            check=lambda ws, out: (
                []
                if "semantickitti" in ws.path("s/manifest.json").read_text()
                else ["the session's label set is not semantickitti"]
            ),
            defect=10,
        ),
        C(
            "map-stale-temp-cleaned",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            stale(".s.4999999.k9x2a1.tmp"),
            exit=0,
            may_change=("s",),
            expect=".s.4999999.k9x2a1.tmp",
            check=_folder_complete("s", "manifest.json"),
            defect=13,
            note="a temp folder of a dead process (PID 4999999) beside the same output is "
            "removed and named in the output",
        ),
        C(
            "map-stale-old-cleaned",
            "map {ws}/seq --no-perception --out {ws}/sess --overwrite",
            SEQ,
            SESS,
            stale(".sess.old-4999999"),
            exit=0,
            may_change=("sess",),
            expect=".sess.old-4999999",
            check=_folder_complete("sess", "manifest.json"),
            defect=13,
        ),
        C(
            "map-stale-legacy-temp-reported",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            stale(".s.k9x2a1.tmp"),
            exit=0,
            may_change=("s", ".s.k9x2a1.tmp"),
            expect=".s.k9x2a1.tmp",
            check=_folder_complete("s", "manifest.json"),
            defect=13,
            note="a temp without a PID (older mapweave) cannot be known dead: reported, kept",
        ),
        C(
            "map-interrupt",
            "map {ws}/seq --no-perception --out {ws}/s",
            use("longseq", "seq"),
            exit=130,
            expect="interrupted",
            interrupt_on="LiDAR-only",  # the first scan is in: the work has begun
            interrupt=20.0,
            timeout=120,
            defect=2,
        ),
        C(
            "map-sigterm",
            "map {ws}/seq --no-perception --out {ws}/s",
            use("longseq", "seq"),
            exit=143,
            expect="terminated",
            interrupt_on="LiDAR-only",
            interrupt=20.0,
            timeout=120,
            stop_signal="SIGTERM",
            note="SIGTERM (a scheduler, docker stop) unwinds like Ctrl-C: no partial session",
        ),
        C(
            "map-out-symlink-to-input-overwrite",
            "map {ws}/seq --no-perception --out {ws}/link --overwrite",
            SEQ,
            symlink("link", "{ws}/seq"),
            expect="{ws}/link",
            defect=1,
            note="an output that is a symbolic link to the input is the input",
        ),
        C(
            "map-out-symlink-to-foreign-overwrite",
            "map {ws}/seq --no-perception --out {ws}/link --overwrite",
            SEQ,
            mkdir("photos", ["a.jpg"]),
            symlink("link", "{ws}/photos"),
            expect="{ws}/link",
            defect=1,
        ),
        C(
            "map-out-dot-overwrite",
            "map {ws}/seq --no-perception --out . --overwrite",
            SEQ,
            mkdir("notes", ["todo.txt"]),
            cwd="{ws}",
            expect="{ws}",
            defect=1,
            note="'--out .' from the folder that holds the input (and your notes) is refused",
        ),
        C(
            "map-out-parents-made",
            "map {ws}/seq --no-perception --out {ws}/x/y/s",
            SEQ,
            exit=0,
            may_change=("x",),
            plain_folders=("x",),
            check=_folder_complete("x/y/s", "manifest.json"),
        ),
        C(
            "map-out-with-spaces-and-unicode",
            "map {ws}/seq --no-perception --out '{ws}/my map ü'",
            SEQ,
            exit=0,
            may_change=("my map ü",),
            check=_folder_complete("my map ü", "manifest.json"),
        ),
        C(
            "map-agent-name-escapes",
            "map {ws}/seq --no-perception --out {ws}/s --agent ../../evil",
            SEQ,
            expect="agent",
            note="the agent name becomes a folder name (agents/<agent>/): '../../evil' wrote "
            "evil/trajectory.tum beside the session; a name must be one plain path component",
        ),
        C(
            "map-agent-name-with-slash",
            "map {ws}/seq --no-perception --out {ws}/s --agent a/b",
            SEQ,
            expect="agent",
        ),
        C(
            "map-agent-name-empty",
            "map {ws}/seq --no-perception --out {ws}/s --agent ''",
            SEQ,
            expect="agent",
        ),
        C(
            "map-config-missing",
            "--config {ws}/nope.yaml map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            expect="nope.yaml",
        ),
    ]
    for value, why in (
        ("1e308", "huge"),
        ("0", "zero"),
        ("-0.2", "negative"),
        ("nan", "nan"),
        ("inf", "inf"),
        ("abc", "text"),
        ("1e-9", "tiny"),
    ):
        env = {"MAPWEAVE__MAPPING__VOXEL_SIZE": value}
        cases.append(
            C(
                f"map-env-voxel-size-{why}",
                f"{m} {W}/s",
                SEQ,
                env=env,
                expect="voxel_size",
                defect=15,
            )
        )
    for key, value in (
        ("MAPPING__MAX_RANGE", "1e308"),
        ("ODOMETRY__MAX_RANGE", "-5"),
        ("SYNC__KEYFRAME_INTERVAL", "-1"),
    ):
        name, field_ = key.lower().replace("__", "-"), key.split("__")[1].lower()
        env = {f"MAPWEAVE__{key}": value}
        cases.append(C(f"map-env-{name}", f"{m} {W}/s", SEQ, env=env, expect=field_, defect=15))
    return cases


# -- landmarks ------------------------------------------------------------------------------------
def _landmarks_cases() -> list[Case]:
    return [
        C("landmarks-good", "landmarks {ws}/sess", SESS, exit=0),
        C("landmarks-good-json", "landmarks {ws}/sess --json", SESS, exit=0),
        C("landmarks-missing-session", "landmarks {ws}/nope", expect="nope"),
        C("landmarks-not-a-session", "landmarks {ws}/seq", SEQ, expect="seq"),
        C(
            "landmarks-file-missing",
            "landmarks {ws}/sess",
            SESS,
            delete("sess/landmarks.json"),
            expect="landmarks.json",
        ),
        C(
            "landmarks-not-json",
            "landmarks {ws}/sess",
            SESS,
            text("sess/landmarks.json", "{"),
            expect="landmarks.json",
        ),
        C(
            "landmarks-empty-file",
            "landmarks {ws}/sess",
            SESS,
            text("sess/landmarks.json", ""),
            expect="landmarks.json",
        ),
        C(
            "landmarks-a-list",
            "landmarks {ws}/sess",
            SESS,
            text("sess/landmarks.json", "[]"),
            expect="landmarks.json",
        ),
        C(
            "landmarks-future-version",
            "landmarks {ws}/sess",
            SESS,
            edit_json("sess/landmarks.json", lambda d: d.update(format_version=99)),
            expect=("landmarks.json", "99"),
            defect=18,
        ),
        C(
            "landmarks-nan-position",
            "landmarks {ws}/sess",
            SESS,
            edit_json(
                "sess/landmarks.json",
                lambda d: d.update(
                    landmarks=[
                        {
                            "kind": "text",
                            "label": "EXIT",
                            "text": "EXIT",
                            "position": [float("nan"), 0, 0],
                            "confidence": 0.9,
                            "observations": 1,
                            "keyframe": 0,
                            "descriptor": [0.0] * 8,
                        }
                    ]
                ),
            ),
            expect="landmarks.json",
        ),
        C(
            "landmarks-entry-missing-fields",
            "landmarks {ws}/sess",
            SESS,
            edit_json("sess/landmarks.json", lambda d: d.update(landmarks=[{"kind": "text"}])),
            expect=("landmarks.json", "landmarks[0]"),
        ),
        C(
            "landmarks-manifest-missing",
            "landmarks {ws}/sess",
            SESS,
            delete("sess/manifest.json"),
            expect="sess",
        ),
    ]


# -- fuse -----------------------------------------------------------------------------------------
def _fuse_cases() -> list[Case]:
    kf, sm = "sess/keyframes/000000.npz", "sess/submaps/000000.npz"
    cases = [
        C(
            "fuse-good",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            exit=0,
            may_change=("r",),
            check=_folder_complete("r", "summary.json"),
        ),
        C(
            "fuse-out-is-session-overwrite",
            "fuse {ws}/sess --out {ws}/sess --overwrite",
            SESS,
            expect="sess",
            defect=1,
        ),
        C(
            "fuse-out-inside-session",
            "fuse {ws}/sess --out {ws}/sess/r",
            SESS,
            expect="sess",
            defect=1,
        ),
        C(
            "fuse-out-contains-session-overwrite",
            "fuse {ws}/top/sess --out {ws}/top --overwrite",
            use("sess", "top/sess"),
            expect="{ws}/top",
            defect=1,
        ),
        C(
            "fuse-out-foreign-folder-overwrite",
            "fuse {ws}/sess --out {ws}/docs --overwrite",
            SESS,
            mkdir("docs", ["thesis.tex"]),
            expect="docs",
            defect=1,
        ),
        C(
            "fuse-out-existing-run",
            "fuse {ws}/sess --out {ws}/run",
            SESS,
            RUN,
            expect=("{ws}/run", "--overwrite"),
        ),
        C(
            "fuse-out-existing-run-overwrite",
            "fuse {ws}/sess --out {ws}/run --overwrite",
            SESS,
            RUN,
            exit=0,
            may_change=("run",),
            check=_folder_complete("run", "summary.json"),
        ),
        C(
            "fuse-out-under-a-file",
            "fuse {ws}/sess --out {ws}/afile/r",
            SESS,
            text("afile", "x"),
            expect="afile",
            defect=5,
        ),
        C(
            "fuse-out-in-proc",
            "fuse {ws}/sess --out /proc/mapweave-r",
            SESS,
            expect="/proc",
            defect=5,
        ),
        C("fuse-missing-session", "fuse {ws}/nope --out {ws}/r", expect="nope"),
        C("fuse-not-a-session", "fuse {ws}/seq --out {ws}/r", SEQ, expect="seq"),
        C("fuse-a-file", "fuse {ws}/afile --out {ws}/r", text("afile", "x"), expect="afile"),
        C(
            "fuse-truncated-keyframe",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            truncate(kf),
            expect="000000.npz",
            defect=4,
        ),
        C(
            "fuse-truncated-submap",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            truncate(sm),
            expect="000000.npz",
            defect=4,
        ),
        C(
            "fuse-empty-keyframe",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            text(kf, ""),
            expect="000000.npz",
            defect=4,
        ),
        C(
            "fuse-garbage-submap",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            data(sm, os.urandom(999)),
            expect="000000.npz",
            defect=4,
        ),
        C(
            "fuse-deleted-keyframe",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            delete(kf),
            expect="000000.npz",
        ),
        C(
            "fuse-deleted-submap",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            delete(sm),
            expect="000000.npz",
        ),
        C(
            "fuse-keyframe-missing-points",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            edit_npz(kf, lambda a: {k: v for k, v in a.items() if k != "points"}),
            expect=("000000.npz", "points"),
        ),
        C(
            "fuse-keyframe-nan-points",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            edit_npz(kf, lambda a: {**a, "points": a["points"] * float("nan")}),
            exit=(0, 2),
            may_change=("r",),
            note="non-finite keyframe points: dropped, or refused naming the file",
        ),
        C(
            "fuse-manifest-future-version",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            _manifest_edit(lambda d: d.update(format_version=99)),
            expect=("manifest.json", "99"),
            defect=18,
        ),
        C(
            "fuse-manifest-path-escapes",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            _manifest_edit(lambda d: _kf(d, "cloud", "../../../../etc/passwd")),
            expect="etc/passwd",
            defect=16,
        ),
        C(
            "fuse-manifest-absolute-path",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            _manifest_edit(lambda d: _kf(d, "submap", "/etc/hostname")),
            expect="/etc/hostname",
            defect=16,
        ),
        C(
            "fuse-manifest-agent-escapes",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            _manifest_edit(lambda d: d.update(agent="../../evil")),
            expect=("manifest.json", "agent"),
            defect=16,
            note="the agent name is a folder and file name in the run (agents/<agent>/, "
            "messages/<agent>.mwmp): '../../evil' wrote evil/ and evil.mwmp outside the run",
        ),
        C(
            "fuse-session-without-keyframes",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            _manifest_edit(lambda d: d.update(keyframes=[])),
            expect=("sess", "keyframes"),
        ),
        C(
            "fuse-manifest-not-json",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            text("sess/manifest.json", "nope"),
            expect="manifest.json",
        ),
        C(
            "fuse-manifest-wrong-format",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            _manifest_edit(lambda d: d.update(format="something.else")),
            expect="manifest.json",
        ),
        C(
            "fuse-trajectory-garbage",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            text("sess/trajectory.tum", "1 2 3\n"),
            expect="trajectory.tum",
        ),
        C(
            "fuse-keyframes-tum-nan",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            text("sess/keyframes.tum", NAN_ROW),
            expect="keyframes.tum",
        ),
        C(
            "fuse-config-yaml-garbage",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            text("sess/config.yaml", "mapping: [unclosed\n"),
            exit=(0, 2),
            may_change=("r",),
            note="the session's config.yaml is a record of the run: fuse need not read it",
        ),
        C(
            "fuse-same-session-twice",
            "fuse {ws}/sess {ws}/sess --out {ws}/r",
            SESS,
            expect="seq",
            note="one agent's session twice is a user mistake, not a second agent",
        ),
        C(
            "fuse-update-not-a-run",
            "fuse {ws}/sess --out {ws}/seq --update",
            SESS,
            SEQ,
            expect="seq",
        ),
        C(
            "fuse-update-same-session-again",
            "fuse {ws}/sess --out {ws}/run --update",
            SESS,
            RUN,
            expect="seq",
            note="the run already holds agent seq: adding it again is refused, the run unchanged",
        ),
        C(
            "fuse-update-mission-future-version",
            "fuse {ws}/sess --out {ws}/run --update",
            SESS,
            RUN,
            edit_json("run/mission.json", lambda d: d.update(format_version=99)),
            expect="mission.json",
            defect=18,
        ),
        C(
            "fuse-update-mission-not-json",
            "fuse {ws}/sess --out {ws}/run --update",
            SESS,
            RUN,
            text("run/mission.json", "{"),
            expect="mission.json",
        ),
        C(
            "fuse-update-mission-missing-session",
            "fuse {ws}/sess --out {ws}/run --update",
            SESS,
            RUN,
            edit_json("run/mission.json", lambda d: d.update(sessions=["/nonexistent/s"])),
            expect="/nonexistent/s",
        ),
        C(
            "fuse-update-truncated-global-map",
            "fuse {ws}/sess --out {ws}/run --update",
            SESS,
            RUN,
            truncate("run/global_map.npz"),
            expect="global_map.npz",
            defect=4,
        ),
        C(
            "fuse-update-corrupt-message",
            "fuse {ws}/sess --out {ws}/run --update",
            SESS,
            RUN,
            data("run/messages/seq.mwmp", b"MWMP broken"),
            expect="seq.mwmp",
        ),
        C(
            "fuse-update-graph-not-json",
            "fuse {ws}/sess --out {ws}/run --update",
            SESS,
            RUN,
            text("run/graph.json", "["),
            expect="graph.json",
        ),
        C(
            "fuse-update-graph-missing",
            "fuse {ws}/sess --out {ws}/run --update",
            SESS,
            RUN,
            delete("run/graph.json"),
            expect="graph.json",
        ),
        C(
            "fuse-stale-temp-cleaned",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            stale(".r.4999999.a8c1.tmp"),
            exit=0,
            may_change=("r",),
            expect=".r.4999999.a8c1.tmp",
            check=_folder_complete("r", "summary.json"),
            defect=13,
        ),
        C(
            "fuse-from-root-finds-ground-truth",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            cwd="/",
            exit=0,
            may_change=("r",),
            check=_json_has("r/summary.json", "metrics", "fusion", "agents"),
            defect=9,
            note="run from /, the evaluation against the simulator-style ground truth is kept",
        ),
        C(
            "fuse-legacy-relative-input-from-root",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            use("agent"),
            _manifest_edit(lambda d: d.update(input="agent/seq")),
            cwd="/",
            exit=0,
            may_change=("r",),
            check=_json_has("r/summary.json", "metrics", "fusion", "agents"),
            defect=9,
            note="an older session recorded its input as typed (relative to where map ran, here "
            "the folder above the session): run from / the ground truth is still found",
        ),
        C(
            "fuse-legacy-relative-input-lost-warns",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            _manifest_edit(lambda d: d.update(input="gone/seq")),
            cwd="/",
            exit=0,
            may_change=("r",),
            expect=("gone/seq", "ground truth"),
            defect=9,
            note="the input (and so the ground truth) cannot be found: a warning says so",
        ),
        C(
            "fuse-env-bad-fusion-value",
            "fuse {ws}/sess --out {ws}/r",
            SESS,
            env={"MAPWEAVE__FUSION__EM_RADIUS_M": "-1"},
            expect="em_radius_m",
            defect=15,
        ),
    ]
    return cases


# -- register -------------------------------------------------------------------------------------
def _register_cases() -> list[Case]:
    s0, s1 = use("scan0.bin"), use("scan1.bin")
    cases = _common_path_cases("register", f"{W}/scan1.bin", what=".ply")
    cases = [
        Case(c.name, c.argv, (s1, *c.make), expect=c.expect) for c in cases
    ]  # the target exists: the bad source is what must be named
    cases += [
        C(
            "register-kitti-bins",
            "register {ws}/scan0.bin {ws}/scan1.bin",
            s0,
            s1,
            exit=0,
            defect=7,
        ),
        C(
            "register-kitti-bins-json",
            "register {ws}/scan0.bin {ws}/scan1.bin --json",
            s0,
            s1,
            exit=0,
            defect=7,
        ),
        C(
            "register-bin-not-multiple-of-16",
            "register {ws}/scan0.bin {ws}/scan1.bin",
            s0,
            s1,
            append("scan0.bin", b"\0\0\0"),
            expect="scan0.bin",
        ),
        C(
            "register-empty-bin",
            "register {ws}/scan0.bin {ws}/scan1.bin",
            text("scan0.bin", ""),
            s1,
            expect="scan0.bin",
        ),
        C(
            "register-missing-target",
            "register {ws}/scan0.bin {ws}/nope.bin",
            s0,
            expect="nope.bin",
        ),
        C("register-folder", "register {ws}/d {ws}/scan1.bin", mkdir("d"), s1, expect="{ws}/d"),
        C(
            "register-unknown-suffix",
            "register {ws}/scan0.bin {ws}/scan.xyz",
            s0,
            text("scan.xyz", "1 2 3\n"),
            expect="scan.xyz",
        ),
        C(
            "register-bad-method",
            "register {ws}/scan0.bin {ws}/scan1.bin --method nope",
            s0,
            s1,
            expect="--method",
        ),
        C(
            "register-semantic-without-landmarks",
            "register {ws}/scan0.bin {ws}/scan1.bin --method semantic",
            s0,
            s1,
            expect="--method",
        ),
        C(
            "register-session-keyframe-text",
            "register {ws}/sess:x {ws}/sess:0",
            SESS,
            expect="keyframe",
        ),
        C(
            "register-session-keyframe-range",
            "register {ws}/sess:7 {ws}/sess:0",
            SESS,
            expect="keyframe",
        ),
        C(
            "register-session-keyframe-negative",
            "register {ws}/sess:-1 {ws}/sess:0",
            SESS,
            expect="keyframe",
        ),
        C(
            "register-session-truncated-keyframe",
            "register {ws}/sess:0 {ws}/scan1.bin",
            SESS,
            s1,
            truncate("sess/keyframes/000000.npz"),
            expect="000000.npz",
            defect=4,
        ),
        C(
            "register-truncated-npz",
            "register {ws}/cloud.npz {ws}/scan1.bin",
            use("cloud.npz"),
            s1,
            truncate("cloud.npz"),
            expect="cloud.npz",
            defect=4,
        ),
        C(
            "register-truncated-ply",
            "register {ws}/cloud.ply {ws}/scan1.bin",
            use("cloud.ply"),
            s1,
            truncate("cloud.ply"),
            expect="cloud.ply",
        ),
        C(
            "register-truncated-pcd",
            "register {ws}/cloud.pcd {ws}/scan1.bin",
            use("cloud.pcd"),
            s1,
            truncate("cloud.pcd"),
            expect="cloud.pcd",
        ),
        C(
            "register-nan-points",
            "register {ws}/c.npz {ws}/scan1.bin",
            use("cloud.npz", "c.npz"),
            s1,
            edit_npz("c.npz", lambda a: {"points": a["points"] * float("nan")}),
            expect="c.npz",
        ),
        C(
            "register-three-points",
            "register {ws}/c.npz {ws}/scan1.bin",
            use("cloud.npz", "c.npz"),
            s1,
            edit_npz("c.npz", lambda a: {"points": a["points"][:3]}),
            exit=(0, 2),
            note="too few points to register: refused naming the file, or REJECTED (exit 0)",
        ),
    ]
    return cases


# -- localize -------------------------------------------------------------------------------------
def _localize_cases() -> list[Case]:
    mp = use("lmap.ply", "map.ply")  # labels >= 0: the option checks are what is tested
    cases = [
        C(
            "localize-own-fused-map-range",
            "localize {ws}/map.ply {ws}/seq --mode range --particles 300",
            use("cloud.ply", "map.ply"),
            SEQ,
            exit=0,
            defect=8,
        ),
        C(
            "localize-labelled-map-semantic",
            "localize {ws}/map.ply {ws}/seq --particles 300",
            mp,
            SEQ,
            exit=0,
        ),
        C("localize-missing-map", "localize {ws}/nope.ply {ws}/seq", SEQ, expect="nope.ply"),
        C(
            "localize-garbage-map",
            "localize {ws}/junk.ply {ws}/seq",
            SEQ,
            data("junk.ply", os.urandom(900)),
            expect="junk.ply",
        ),
        C(
            "localize-truncated-map",
            "localize {ws}/map.ply {ws}/seq",
            mp,
            SEQ,
            truncate("map.ply"),
            expect="map.ply",
        ),
        C(
            "localize-map-without-labels",
            "localize {ws}/cloud.pcd {ws}/seq",
            use("cloud.pcd"),
            SEQ,
            expect=("cloud.pcd", "label"),
        ),
        C(
            "localize-nan-map",
            "localize {ws}/m.pcd {ws}/seq --mode range",
            SEQ,
            _nan_pcd("m.pcd"),
            expect="m.pcd",
            defect=11,
        ),
        C("localize-missing-input", "localize {ws}/map.ply {ws}/nope", mp, expect="nope"),
        C(
            "localize-missing-odometry",
            "localize {ws}/map.ply {ws}/seq --odometry {ws}/nope.tum",
            mp,
            SEQ,
            expect="nope.tum",
        ),
        C(
            "localize-garbage-odometry",
            "localize {ws}/map.ply {ws}/seq --odometry {ws}/o.tum",
            mp,
            SEQ,
            text("o.tum", "a b c\n"),
            expect="o.tum",
        ),
        C(
            "localize-particles-0",
            "localize {ws}/map.ply {ws}/seq --particles 0",
            mp,
            SEQ,
            expect="particles",
        ),
        C(
            "localize-particles-negative",
            "localize {ws}/map.ply {ws}/seq --particles -5",
            mp,
            SEQ,
            expect="particles",
        ),
        C("localize-rows-0", "localize {ws}/map.ply {ws}/seq --rows 0", mp, SEQ, expect="rows"),
        C(
            "localize-cols-negative",
            "localize {ws}/map.ply {ws}/seq --cols -8",
            mp,
            SEQ,
            expect="cols",
        ),
        C(
            "localize-sensor-height-nan",
            "localize {ws}/map.ply {ws}/seq --sensor-height nan",
            mp,
            SEQ,
            expect="sensor_height",
        ),
        C(
            "localize-mode-unknown",
            "localize {ws}/map.ply {ws}/seq --mode telepathy",
            mp,
            SEQ,
            expect="--mode",
        ),
        C(
            "localize-max-scans-negative",
            "localize {ws}/map.ply {ws}/seq --max-scans -1",
            mp,
            SEQ,
            expect="max-scans",
        ),
        C(
            "localize-out-under-a-file",
            "localize {ws}/map.ply {ws}/seq --out {ws}/afile/t.tum",
            mp,
            SEQ,
            text("afile", "x"),
            expect="afile",
            defect=5,
        ),
        C(
            "localize-out-existing-dir",
            "localize {ws}/map.ply {ws}/seq --out {ws}/od",
            mp,
            SEQ,
            mkdir("od", ["k"]),
            expect="{ws}/od",
            defect=5,
        ),
        C(
            "localize-out-is-the-map",
            "localize {ws}/map.ply {ws}/seq --out {ws}/map.ply",
            mp,
            SEQ,
            expect="map.ply",
            defect=1,
        ),
        C(
            "localize-semantic-scans-without-labels",
            "localize {ws}/map.ply {ws}/seq",
            mp,
            SEQ,
            delete("seq/labels"),
            expect="labels",
        ),
    ]
    return cases


def _nan_pcd(rel: str) -> Step:
    """An ascii PCD of a few points, one of them NaN."""
    body = "".join(f"{x} {y} 0\n" for x in range(5) for y in range(5)) + "nan 1 0\n"
    head = (
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
        "WIDTH 26\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 26\nDATA ascii\n"
    )
    return text(rel, head + body)


# -- ui (a subprocess: it serves until Ctrl-C) ----------------------------------------------------
def _ui_cases() -> list[Case]:
    # served: Ctrl-C (sent once the URL is printed) stops the app, exit 130 like any command
    opened = dict(interrupt_on="http://", exit=130, timeout=60, subprocess=True)
    sp = dict(timeout=20)  # in-process: checked before the server starts (else: the alarm)
    return [
        C(
            "ui-opens-on-one-keyframe-session",
            "ui {ws}/sess --port 18741",
            SESS,
            expect=("http://", "interrupted"),
            forbid=("cannot align", "--align"),
            defect=6,
            **opened,
            note="fewer than 3 keyframes with ground truth: the app opens (ATE n/a)",
        ),
        C(
            "ui-opens-on-sequence",
            "ui {ws}/seq --port 18742",
            SEQ,
            may_change=("seq.mapweave-edits",),
            expect=("http://", "interrupted"),
            **opened,
        ),
        C(
            "ui-unroutable-host",
            "ui {ws}/sess --port 18743 --host 999.1.1.1",
            SESS,
            expect="999.1.1.1",
            defect=3,
            **sp,
        ),
        C(
            "ui-unknown-host",
            "ui {ws}/sess --port 18744 --host no-such-host.invalid",
            SESS,
            expect="no-such-host.invalid",
            defect=3,
            **sp,
        ),
        C(
            "ui-foreign-address",
            "ui {ws}/sess --port 18745 --host 192.0.2.1",
            SESS,
            expect="192.0.2.1",
            defect=3,
            **sp,
        ),
        C("ui-port-too-big", "ui {ws}/sess --port 70000", SESS, expect="port", **sp),
        C("ui-port-negative", "ui {ws}/sess --port -1", SESS, expect="port", **sp),
        C(
            "ui-port-in-use",
            "ui {ws}/sess --port 18746",
            SESS,
            bound_port(18746),
            expect="18746",
            defect=3,
            **sp,
        ),
        C(
            "ui-any-host-needs-token",
            "ui {ws}/sess --port 18747 --host 0.0.0.0",
            SESS,
            expect=("token", "interrupted"),
            check=_token_url,
            defect=12,
            **opened,
            note="a non-loopback host: a warning, and the printed URL carries a random token",
        ),
        C(
            "ui-truncated-keyframe",
            "ui {ws}/sess --port 18748",
            SESS,
            truncate("sess/keyframes/000000.npz"),
            expect="000000.npz",
            defect=4,
            **sp,
        ),
        C("ui-missing-session", "ui {ws}/nope --port 18752", **sp, expect="nope"),
        C(
            "ui-missing-poses",
            "ui {ws}/seq --port 18753 --poses {ws}/nope.tum",
            SEQ,
            expect="nope.tum",
            **sp,
        ),
        C(
            "ui-unknown-labelset",
            "ui {ws}/sess --port 18749 --labelset klingon",
            SESS,
            expect="klingon",
            **sp,
        ),
        C("ui-every-0", "ui {ws}/seq --port 18754 --every 0", SEQ, expect="every", **sp),
        C(
            "ui-edits-under-a-file",
            "ui {ws}/sess --port 18750 --edits {ws}/afile/e",
            SESS,
            text("afile", "x"),
            expect="afile",
            **sp,
        ),
        C(
            "ui-saved-edits-corrupt",
            "ui {ws}/sess --port 18755",
            SESS,
            text("sess/ui_edits.json", "{"),
            expect="ui_edits.json",
            **sp,
            note="earlier edits that cannot be read: refused, never opened empty (a save "
            "would then overwrite them)",
        ),
        C(
            "ui-saved-edits-future-version",
            "ui {ws}/sess --port 18756",
            SESS,
            text("sess/ui_edits.json", '{"format": "mapweave.ui_edits", "format_version": 99}'),
            expect=("ui_edits.json", "99"),
            defect=18,
            **sp,
        ),
        C(
            "ui-saved-labels-truncated",
            "ui {ws}/sess --port 18757",
            SESS,
            data("sess/ui_labels.npz", b"PK\x03\x04" + bytes(40)),
            expect="ui_labels.npz",
            defect=4,
            **sp,
        ),
        C(
            "ui-manifest-path-escapes",
            "ui {ws}/sess --port 18751",
            SESS,
            _manifest_edit(lambda d: _kf(d, "cloud", "../../../../etc/passwd")),
            expect="etc/passwd",
            defect=16,
            **sp,
        ),
    ]


# -- train-seg ------------------------------------------------------------------------------------
#: Without the learn extra train-seg stops at "needs torch" before it checks training options.
_TORCH = importlib.util.find_spec("torch") is not None


def _train_cases() -> list[Case]:
    ds = (use("agent/seq", "ds/sequences/00"), use("agent/seq", "ds/sequences/01"))
    return [
        C("train-seg-missing-dataset", "train-seg {ws}/nope --out {ws}/m.onnx", expect="nope"),
        C(
            "train-seg-not-a-dataset",
            "train-seg {ws}/d --out {ws}/m.onnx",
            mkdir("d", ["x"]),
            expect="{ws}/d",
        ),
        C(
            "train-seg-cols-not-multiple-of-8",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --cols 1001",
            *ds,
            expect="cols",
        ),
        C(
            "train-seg-rows-odd",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --rows 15",
            *ds,
            expect="rows",
        ),
        C(
            "train-seg-epochs-0",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --epochs 0",
            *ds,
            expect="epochs" if _TORCH else "torch",
        ),
        C(
            "train-seg-batch-0",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --batch-size 0",
            *ds,
            expect="batch" if _TORCH else "torch",
        ),
        C(
            "train-seg-lr-negative",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --lr -1",
            *ds,
            expect="lr" if _TORCH else "torch",
        ),
        C(
            "train-seg-unknown-labelset",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset klingon",
            *ds,
            expect="klingon",
        ),
        C(
            "train-seg-unknown-val",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --val 99",
            *ds,
            expect="99",
        ),
        C(
            "train-seg-out-existing-dir",
            "train-seg {ws}/ds --out {ws}/od --labelset semantickitti",
            *ds,
            mkdir("od", ["k"]),
            expect="{ws}/od",
            defect=5,
        ),
        C(
            "train-seg-out-under-a-file",
            "train-seg {ws}/ds --out {ws}/afile/m.onnx --labelset semantickitti",
            *ds,
            text("afile", "x"),
            expect="afile",
            defect=5,
        ),
        C(
            "train-seg-without-torch-or-runs",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --epochs 1 --cols 64",
            *ds,
            exit=(0, 2),
            may_change=("m.onnx", "m.onnx.json"),
            timeout=120,
            note="without the learn extra: exit 2 naming torch; with it: a tiny model (exit 0)",
        ),
    ]


# -- eval ate / rpe -------------------------------------------------------------------------------
def _trajectory_cases() -> list[Case]:
    ref, est = use("ref.tum"), use("est.tum")
    cases = []
    for sub in ("ate", "rpe"):
        x = f"eval {sub} {W}/ref.tum {W}/est.tum"
        n = f"eval-{sub}"
        cases += [
            C(f"{n}-good", x, ref, est, exit=0),
            C(f"{n}-good-json", f"{x} --json", ref, est, exit=0),
            C(f"{n}-missing-ref", f"eval {sub} {W}/nope.tum {W}/est.tum", est, expect="nope.tum"),
            C(f"{n}-empty-est", x, ref, text("est.tum", ""), expect="est.tum"),
            C(f"{n}-garbage-est", x, ref, text("est.tum", "hello world\n"), expect="est.tum"),
            C(f"{n}-nan-est", x, ref, text("est.tum", NAN_ROW * 3), expect="est.tum"),
            C(f"{n}-folder-est", x, ref, mkdir("est.tum"), expect="est.tum"),
            C(f"{n}-bad-format", f"{x} --format xyz", ref, est, expect="format"),
            C(f"{n}-max-diff-negative", f"{x} --max-diff -1", ref, est, expect=("max", "diff")),
            C(f"{n}-max-diff-nan", f"{x} --max-diff nan", ref, est, expect=("max", "diff")),
            C(f"{n}-offset-nan", f"{x} --offset nan", ref, est, expect="offset"),
            C(
                f"{n}-no-common-stamps",
                f"{x} --offset 1000",
                ref,
                est,
                expect="estimate",
                note="nothing associates: the message says so, naming the estimate",
            ),
        ]
    cases += [
        C(
            "eval-ate-endless-device",
            "eval ate /dev/zero {ws}/est.tum",
            est,
            expect="/dev/zero",
            memory_gb=1.5,
            timeout=30,
            note="a trajectory that never ends is refused, not read into memory until it fails",
        ),
        C(
            "eval-ate-one-pose-est",
            "eval ate {ws}/ref.tum {ws}/est.tum",
            ref,
            est,
            edit_text("est.tum", lambda s: s.splitlines()[0] + "\n"),
            expect="est.tum",
            forbid=(": :",),
            defect=17,
        ),
        C(
            "eval-ate-bad-align",
            "eval ate {ws}/ref.tum {ws}/est.tum --align magic",
            ref,
            est,
            expect="--align",
        ),
        C(
            "eval-ate-kitti-11-numbers",
            "eval ate {ws}/ref.kitti {ws}/est.kitti",
            use("ref.kitti"),
            text("est.kitti", "1 0 0 0 0 1 0 0 0 0 1\n"),
            expect="est.kitti",
        ),
        C(
            "eval-ate-sim3-good",
            "eval ate {ws}/ref.tum {ws}/est.tum --align sim3",
            ref,
            est,
            exit=0,
        ),
        C(
            "eval-ate-unsorted-stamps",
            "eval ate {ws}/ref.tum {ws}/est.tum",
            ref,
            est,
            edit_text("est.tum", lambda s: "\n".join(reversed(s.splitlines())) + "\n"),
            exit=(0, 2),
            note="unsorted stamps: sorted with a note or refused",
        ),
        C(
            "eval-rpe-delta-0",
            "eval rpe {ws}/ref.tum {ws}/est.tum --delta 0",
            ref,
            est,
            expect="delta",
        ),
        C(
            "eval-rpe-delta-negative",
            "eval rpe {ws}/ref.tum {ws}/est.tum --delta -2",
            ref,
            est,
            expect="delta",
        ),
        C(
            "eval-rpe-delta-nan",
            "eval rpe {ws}/ref.tum {ws}/est.tum --delta nan",
            ref,
            est,
            expect="delta",
        ),
        C(
            "eval-rpe-delta-too-big",
            "eval rpe {ws}/ref.tum {ws}/est.tum --delta 1000",
            ref,
            est,
            expect="delta",
        ),
        C(
            "eval-rpe-unit-unknown",
            "eval rpe {ws}/ref.tum {ws}/est.tum --unit parsec",
            ref,
            est,
            expect="unit",
        ),
    ]
    return cases


# -- eval markers ---------------------------------------------------------------------------------
def _markers_cases() -> list[Case]:
    cl, mk = use("icloud.ply"), use("markers.json")

    def marker_edit(fn):
        return edit_json("markers.json", fn)

    return [
        C(
            "eval-markers-good",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            exit=0,
        ),
        C(
            "eval-markers-good-distances",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json "
            "--distances {ws}/distances.csv",
            cl,
            mk,
            use("distances.csv"),
            exit=0,
        ),
        C(
            "eval-markers-nan-position",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d["markers"][0].update(position=[float("nan"), 1, 0])),
            expect="markers.json",
            defect=11,
        ),
        C(
            "eval-markers-nan-cloud",
            "eval markers {ws}/n.pcd --markers {ws}/markers.json",
            mk,
            _nan_intensity_pcd("n.pcd"),
            expect="n.pcd",
            defect=11,
        ),
        C(
            "eval-markers-future-version",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d.update(format_version=99)),
            expect=("markers.json", "99"),
            defect=18,
        ),
        C(
            "eval-markers-version-text",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d.update(format_version="one")),
            expect="markers.json",
            defect=18,
        ),
        C(
            "eval-markers-not-json",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            text("markers.json", "{"),
            expect="markers.json",
        ),
        C(
            "eval-markers-no-list",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            text("markers.json", '{"format_version": 1}'),
            expect=("markers.json", "markers"),
        ),
        C(
            "eval-markers-duplicate-name",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d["markers"][1].update(name="M1")),
            expect=("markers.json", "M1"),
        ),
        C(
            "eval-markers-position-2d",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d["markers"][0].update(position=[1, 2])),
            expect="markers.json",
        ),
        C(
            "eval-markers-pair-unknown",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d.update(pairs=[["M1", "M9"]])),
            expect="M9",
        ),
        C("eval-markers-option-missing", "eval markers {ws}/icloud.ply", cl, expect="markers"),
        C(
            "eval-markers-missing-file",
            "eval markers {ws}/icloud.ply --markers {ws}/nope.json",
            cl,
            expect="nope.json",
        ),
        C(
            "eval-markers-cloud-without-intensity",
            "eval markers {ws}/cloud.pcd --markers {ws}/markers.json",
            use("cloud.pcd"),
            mk,
            expect=("cloud.pcd", "intensity"),
        ),
        C(
            "eval-markers-distances-bad",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --distances {ws}/d.csv",
            cl,
            mk,
            text("d.csv", "a,b\n1\n"),
            expect="d.csv",
        ),
        C(
            "eval-markers-distances-nan",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --distances {ws}/d.csv",
            cl,
            mk,
            text("d.csv", "name_a,name_b,distance_m\nM1,M2,nan\n"),
            expect="d.csv",
        ),
        C(
            "eval-markers-distances-negative",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --distances {ws}/d.csv",
            cl,
            mk,
            text("d.csv", "name_a,name_b,distance_m\nM1,M2,-3\n"),
            expect="d.csv",
        ),
        C(
            "eval-markers-threshold-nan",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --threshold nan",
            cl,
            mk,
            expect="threshold",
        ),
        C(
            "eval-markers-radius-0",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --cluster-radius 0",
            cl,
            mk,
            expect=("cluster", "radius"),
        ),
        C(
            "eval-markers-min-points-0",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --min-points 0",
            cl,
            mk,
            expect=("min", "points"),
        ),
        C(
            "eval-markers-max-distance-negative",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --max-distance -1",
            cl,
            mk,
            expect=("max", "distance"),
        ),
        C(
            "eval-markers-truncated-cloud",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            truncate("icloud.ply"),
            expect="icloud.ply",
        ),
    ]


def _nan_intensity_pcd(rel: str) -> Step:
    rows = (
        "".join(f"{x} {y} 0 20\n" for x in range(6) for y in range(6))
        + "nan 1 0 250\n1 nan 0 nan\n"
    )
    head = (
        "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        "WIDTH 38\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 38\nDATA ascii\n"
    )
    return text(rel, head + rows)


# -- eval map-quality -----------------------------------------------------------------------------
def _map_quality_cases() -> list[Case]:
    cases = _common_path_cases("eval map-quality", what=".ply")
    cases += [
        C(
            "eval-map-quality-good",
            "eval map-quality {ws}/cloud.ply --voxels 0.4",
            use("cloud.ply"),
            exit=0,
        ),
        C(
            "eval-map-quality-good-npz",
            "eval map-quality {ws}/cloud.npz --voxels 0.4",
            use("cloud.npz"),
            exit=0,
        ),
        C(
            "eval-map-quality-nan-cloud",
            "eval map-quality {ws}/n.pcd",
            _nan_pcd("n.pcd"),
            expect="n.pcd",
            forbid=("9223372036854775",),
            defect=11,
        ),
        C(
            "eval-map-quality-truncated-npz",
            "eval map-quality {ws}/cloud.npz",
            use("cloud.npz"),
            truncate("cloud.npz"),
            expect="cloud.npz",
            defect=4,
        ),
        C(
            "eval-map-quality-npz-no-points",
            "eval map-quality {ws}/c.npz",
            use("cloud.npz", "c.npz"),
            edit_npz("c.npz", lambda a: {"xyz": a["points"]}),
            expect="c.npz",
        ),
        C(
            "eval-map-quality-truncated-ply",
            "eval map-quality {ws}/cloud.ply",
            use("cloud.ply"),
            truncate("cloud.ply"),
            expect="cloud.ply",
        ),
        C(
            "eval-map-quality-truncated-pcd",
            "eval map-quality {ws}/cloud.pcd",
            use("cloud.pcd"),
            truncate("cloud.pcd"),
            expect="cloud.pcd",
        ),
        C(
            "eval-map-quality-voxels-text",
            "eval map-quality {ws}/cloud.ply --voxels big",
            use("cloud.ply"),
            expect="voxels",
        ),
        C(
            "eval-map-quality-voxels-0",
            "eval map-quality {ws}/cloud.ply --voxels 0",
            use("cloud.ply"),
            expect="voxels",
        ),
        C(
            "eval-map-quality-voxels-negative",
            "eval map-quality {ws}/cloud.ply --voxels -0.2",
            use("cloud.ply"),
            expect="voxels",
        ),
        C(
            "eval-map-quality-voxels-nan",
            "eval map-quality {ws}/cloud.ply --voxels nan",
            use("cloud.ply"),
            expect="voxels",
        ),
        C(
            "eval-map-quality-radius-0",
            "eval map-quality {ws}/cloud.ply --radius 0",
            use("cloud.ply"),
            expect="radius",
        ),
        C(
            "eval-map-quality-solitary-unknown",
            "eval map-quality {ws}/cloud.ply --solitary x",
            use("cloud.ply"),
            expect="solitary",
        ),
        C(
            "eval-map-quality-huge-coordinates",
            "eval map-quality {ws}/c.npz",
            use("cloud.npz", "c.npz"),
            edit_npz("c.npz", lambda a: {"points": a["points"] * 1e30}),
            expect="c.npz",
        ),
        C(
            "eval-map-quality-empty-cloud",
            "eval map-quality {ws}/c.npz",
            use("cloud.npz", "c.npz"),
            edit_npz("c.npz", lambda a: {"points": a["points"][:0]}),
            expect="c.npz",
        ),
        C(
            "eval-map-quality-unknown-suffix",
            "eval map-quality {ws}/c.xyz",
            text("c.xyz", "1 2 3\n"),
            expect="c.xyz",
        ),
    ]
    return cases


# -- eval miou ------------------------------------------------------------------------------------
def _miou_cases() -> list[Case]:
    g, p = use("gt.label"), use("pred.label")
    return [
        C("eval-miou-good", "eval miou {ws}/gt.label {ws}/pred.label", g, p, exit=0),
        C(
            "eval-miou-good-folders",
            "eval miou {ws}/gtl {ws}/predl",
            use("gtl"),
            use("predl"),
            exit=0,
        ),
        C(
            "eval-miou-label-not-multiple-of-4",
            "eval miou {ws}/gt.label {ws}/pred.label",
            g,
            p,
            append("pred.label", b"\0\0"),
            expect="pred.label",
            defect=14,
        ),
        C(
            "eval-miou-gt-not-multiple-of-4",
            "eval miou {ws}/gt.label {ws}/pred.label",
            g,
            p,
            append("gt.label", b"\0"),
            expect="gt.label",
            defect=14,
        ),
        C(
            "eval-miou-length-mismatch",
            "eval miou {ws}/gt.label {ws}/pred.label",
            g,
            p,
            truncate("pred.label", 4000),
            expect="pred.label",
            defect=14,
        ),
        C(
            "eval-miou-folder-length-mismatch",
            "eval miou {ws}/gtl {ws}/predl",
            use("gtl"),
            use("predl"),
            truncate("predl/000003.label", 800),
            expect="000003.label",
            defect=14,
        ),
        C(
            "eval-miou-folder-missing-prediction",
            "eval miou {ws}/gtl {ws}/predl",
            use("gtl"),
            use("predl"),
            delete("predl/000002.label"),
            expect="000002.label",
        ),
        C(
            "eval-miou-empty-folder",
            "eval miou {ws}/gtl {ws}/predl",
            mkdir("gtl"),
            mkdir("predl"),
            expect="gtl",
        ),
        C(
            "eval-miou-missing-gt",
            "eval miou {ws}/nope.label {ws}/pred.label",
            p,
            expect="nope.label",
        ),
        C(
            "eval-miou-unknown-labelset",
            "eval miou {ws}/gt.label {ws}/pred.label --labelset klingon",
            g,
            p,
            expect="klingon",
        ),
        C(
            "eval-miou-float-npy",
            "eval miou {ws}/g.npy {ws}/p.npy",
            _npy("g.npy", "f"),
            _npy("p.npy", "i"),
            expect="g.npy",
        ),
        C(
            "eval-miou-text-garbage",
            "eval miou {ws}/g.txt {ws}/p.txt",
            text("g.txt", "1\ntwo\n"),
            text("p.txt", "1\n2\n"),
            expect="g.txt",
        ),
        C(
            "eval-miou-empty-files",
            "eval miou {ws}/g.label {ws}/p.label",
            text("g.label", ""),
            text("p.label", ""),
            expect="g.label",
        ),
        C(
            "eval-miou-pred-is-folder",
            "eval miou {ws}/gt.label {ws}/d",
            g,
            mkdir("d"),
            expect="{ws}/d",
        ),
    ]


def _npy(rel: str, kind: str) -> Step:
    def step(ws: Workspace) -> None:
        import numpy as np

        buf = io.BytesIO()
        np.save(buf, np.arange(10, dtype="f8" if kind == "f" else "i8") % 3)
        _replace(ws.path(rel), buf.getvalue())

    return step


# -- report ---------------------------------------------------------------------------------------
def _report_cases() -> list[Case]:
    return [
        C("report-good", "report {ws}/run", RUN, exit=0, may_change=("run/report.html",)),
        C(
            "report-good-session",
            "report {ws}/sess",
            SESS,
            exit=0,
            may_change=("sess/report.html",),
        ),
        C(
            "report-good-out",
            "report {ws}/run --out {ws}/r.html",
            RUN,
            exit=0,
            may_change=("r.html",),
        ),
        C("report-missing-run", "report {ws}/nope", expect="nope"),
        C("report-not-a-run", "report {ws}/d", mkdir("d", ["x.txt"]), expect="{ws}/d"),
        C(
            "report-summary-not-json",
            "report {ws}/run",
            RUN,
            text("run/summary.json", "{"),
            expect="summary.json",
        ),
        C(
            "report-summary-future-version",
            "report {ws}/run",
            RUN,
            edit_json("run/summary.json", lambda d: d.update(format_version=99)),
            expect=("summary.json", "99"),
            defect=18,
        ),
        C(
            "report-summary-a-list",
            "report {ws}/run",
            RUN,
            text("run/summary.json", "[]"),
            expect="summary.json",
        ),
        C(
            "report-truncated-map-ply",
            "report {ws}/run",
            RUN,
            truncate("run/map.ply"),
            expect="map.ply",
        ),
        C(
            "report-session-truncated-map-npz",
            "report {ws}/sess",
            SESS,
            truncate("sess/map.npz"),
            expect="map.npz",
            defect=4,
        ),
        C(
            "report-session-garbage-map-npz",
            "report {ws}/sess",
            SESS,
            data("sess/map.npz", os.urandom(500)),
            expect="map.npz",
            defect=4,
        ),
        C(
            "report-trajectory-garbage",
            "report {ws}/run",
            RUN,
            text("run/agents/seq/trajectory.tum", "x y z\n"),
            expect="trajectory.tum",
        ),
        C(
            "report-trajectory-nan",
            "report {ws}/run",
            RUN,
            text("run/agents/seq/trajectory.tum", NAN_ROW * 3),
            expect="trajectory.tum",
        ),
        C(
            "report-out-under-a-file",
            "report {ws}/run --out {ws}/afile/r.html",
            RUN,
            text("afile", "x"),
            expect="afile",
            defect=5,
        ),
        C(
            "report-out-existing-dir",
            "report {ws}/run --out {ws}/od",
            RUN,
            mkdir("od", ["k"]),
            expect="{ws}/od",
            defect=5,
        ),
        C(
            "report-out-is-summary",
            "report {ws}/run --out {ws}/run/summary.json",
            RUN,
            expect="summary.json",
            defect=1,
        ),
        C(
            "report-map-quality-nan-map",
            "report {ws}/run --map-quality",
            RUN,
            _nan_ply("run/map.ply"),
            exit=(0, 2),
            may_change=("run/report.html",),
            expect="map.ply",
            defect=11,
            note="NaN points in the run's map: the report may leave map quality out with a "
            "note naming map.ply, or refuse",
        ),
    ]


def _nan_ply(rel: str) -> Step:
    def step(ws: Workspace) -> None:
        import numpy as np

        from mapweave.io.ply import read_ply, write_ply

        f = read_ply(ws.path(rel))
        f["x"] = np.asarray(f["x"]).copy()
        f["x"][::7] = np.nan
        ws.path(rel).unlink()
        write_ply(ws.path(rel), f)

    return step


# -- perceive -------------------------------------------------------------------------------------
def _perceive_cases() -> list[Case]:
    im = use("img.png")
    cases = _common_path_cases("perceive", "--no-ocr", what=".png")
    cases += [
        C("perceive-good", "perceive {ws}/img.png --no-ocr", im, exit=0),
        C("perceive-good-json", "perceive {ws}/img.png --no-ocr --json", im, exit=0),
        C(
            "perceive-folder",
            "perceive {ws}/imgs --no-ocr",
            mkdir("imgs"),
            expect="imgs",
            forbid=("file not found",),
            defect=20,
        ),
        C(
            "perceive-huge-image",
            "perceive {ws}/huge.png --no-ocr",
            use("huge.png"),
            exit=(0, 2),
            expect=("huge.png", "megapixels"),
            defect=19,
            subprocess=True,
            timeout=60,
            note="20000x20000: refused above the documented pixel limit (exit 2) or downscaled "
            "with a note saying so (exit 0); either way the output names the file and the limit",
        ),
        C(
            "perceive-huge-header-truncated",
            "perceive {ws}/h.png --no-ocr",
            use("huge.png", "h.png"),
            truncate("h.png", 200),
            expect="h.png",
            defect=19,
            subprocess=True,
            timeout=60,
        ),
        C(
            "perceive-truncated-png",
            "perceive {ws}/t.png --no-ocr",
            use("img.png", "t.png"),
            truncate("t.png", 0.5),
            exit=(0, 2),
            expect="t.png",
            note="OpenCV may decode a cut PNG partly; a refusal or a warning must name it",
        ),
        C("perceive-engine-unknown", "perceive {ws}/img.png --engine magic", im, expect="engine"),
        C(
            "perceive-detector-missing",
            "perceive {ws}/img.png --no-ocr --detector {ws}/nope.onnx",
            im,
            expect="nope.onnx",
        ),
        C(
            "perceive-detector-garbage",
            "perceive {ws}/img.png --no-ocr --detector {ws}/junk.onnx",
            im,
            data("junk.onnx", os.urandom(1500)),
            expect="junk.onnx",
        ),
        C(
            "perceive-builtin-unknown",
            "perceive {ws}/img.png --no-ocr --detector builtin:nope",
            im,
            expect="nope",
        ),
        C(
            "perceive-classes-missing",
            "perceive {ws}/img.png --no-ocr --detector builtin:urban_detector "
            "--classes {ws}/nope.txt",
            im,
            expect="nope.txt",
        ),
        C(
            "perceive-fiducials-unknown",
            "perceive {ws}/img.png --no-ocr --fiducials DICT_NOPE",
            im,
            expect="DICT_NOPE",
        ),
        C(
            "perceive-min-confidence-2",
            "perceive {ws}/img.png --min-confidence 2",
            im,
            expect="min_confidence",
        ),
        C(
            "perceive-min-confidence-nan",
            "perceive {ws}/img.png --min-confidence nan",
            im,
            expect="min_confidence",
        ),
        C(
            "perceive-text-file-named-png",
            "perceive {ws}/a.png --no-ocr",
            text("a.png", "hello"),
            expect="a.png",
        ),
    ]
    return cases


# -- config ---------------------------------------------------------------------------------------
def _config_cases() -> list[Case]:
    yaml_cases = [
        ("invalid-yaml", "mapping: [unclosed\n", "c.yaml"),
        ("a-list", "- 1\n- 2\n", "c.yaml"),
        ("unknown-section", "nosuch:\n  x: 1\n", "nosuch"),
        ("unknown-field", "mapping:\n  nosuch: 1\n", "nosuch"),
        ("negative-voxel", "mapping:\n  voxel_size: -1\n", "voxel_size"),
        ("huge-voxel", "mapping:\n  voxel_size: 1.0e+308\n", "voxel_size"),
        ("text-for-number", "odometry:\n  max_range: far\n", "max_range"),
        ("nan-number", "odometry:\n  max_range: .nan\n", "max_range"),
    ]
    cases = [C("config-dump-good", "config dump", exit=0, expect="mapping")]
    for n, body, frag in yaml_cases:
        defect = 15 if "voxel" in n or "nan" in n else None
        line = f"--config {W}/c.yaml config dump"
        cases.append(C(f"config-file-{n}", line, text("c.yaml", body), expect=frag, defect=defect))
    cases += [
        C(
            "config-file-endless-device",
            "--config /dev/zero config dump",
            expect="/dev/zero",
            memory_gb=1.5,
            timeout=30,
            note="a device that never ends (or a 10 GB file) as --config: refused by size or "
            "kind, not read into memory until it fails (capped at 1.5 GB here)",
        ),
        C("config-file-missing", "--config {ws}/nope.yaml config dump", expect="nope.yaml"),
        C("config-file-folder", "--config {ws}/cd config dump", mkdir("cd"), expect="{ws}/cd"),
        C(
            "config-file-empty",
            "--config {ws}/c.yaml config dump",
            text("c.yaml", ""),
            exit=(0, 2),
            note="an empty YAML file is an empty configuration (defaults) or refused",
        ),
    ]
    env_cases = [
        ("voxel-huge", "MAPWEAVE__MAPPING__VOXEL_SIZE", "1e308", "voxel_size"),
        ("voxel-text", "MAPWEAVE__MAPPING__VOXEL_SIZE", "big", "voxel_size"),
        ("unknown-section", "MAPWEAVE__NOSUCH__X", "1", "nosuch"),
        ("unknown-field", "MAPWEAVE__MAPPING__NOSUCH", "1", "nosuch"),
        ("gravity-negative", "MAPWEAVE__ODOMETRY__GRAVITY", "-9.81", "gravity"),
        ("gravity-huge", "MAPWEAVE__ODOMETRY__GRAVITY", "1e300", "gravity"),
        ("em-sigma-inf", "MAPWEAVE__FUSION__EM_SIGMA_M", "inf", "em_sigma_m"),
        (
            "keyframe-distance-huge",
            "MAPWEAVE__SYNC__KEYFRAME_DISTANCE",
            "1e308",
            "keyframe_distance",
        ),
        ("section-not-a-mapping", "MAPWEAVE__MAPPING", "3", "mapping"),
        ("yaml-garbage", "MAPWEAVE__MAPPING__VOXEL_SIZE", "[1, 2", "voxel_size"),
    ]
    cases += [
        C(f"config-env-{n}", "config dump", env={k: v}, expect=frag, defect=15)
        for n, k, v, frag in env_cases
    ]
    return cases


# -- simulate -------------------------------------------------------------------------------------
def _simulate_cases() -> list[Case]:
    sp = dict(timeout=30)  # in-process: refused before any simulation (else: the alarm)
    cases = [
        C(
            f"simulate-{n}",
            f"simulate --quick --out {W}/m {opt}",
            expect=frag,
            # 100000 agents missed would queue work the alarm cannot stop: a subprocess
            subprocess=n == "agents-huge",
            **sp,
        )
        for n, opt, frag in (
            ("agents-0", "--agents 0", "agents"),
            ("agents-negative", "--agents -2", "agents"),
            ("agents-huge", "--agents 100000", "agents"),
            ("duration-negative", "--duration -1", "duration"),
            ("duration-nan", "--duration nan", "duration"),
            ("duration-inf", "--duration inf", "duration"),
            ("scenario-unknown", "--scenario moon", "moon"),
            ("lidar-unknown", "--lidar hdl9000", "hdl9000"),
            ("workers-0", "--workers 0", "workers"),
            ("seed-text", "--seed abc", "seed"),
            ("seed-negative", "--seed -1", "seed"),
        )
    ]
    cases += [
        C(
            "simulate-out-existing",
            "simulate --quick --out {ws}/m",
            mkdir("m", ["x"]),
            expect="{ws}/m",
            **sp,
        ),
        C(
            "simulate-out-foreign-overwrite",
            "simulate --quick --out {ws}/m --overwrite",
            mkdir("m", ["notes.txt"]),
            expect="{ws}/m",
            defect=1,
            **sp,
        ),
        C(
            "simulate-out-under-a-file",
            "simulate --quick --out {ws}/afile/m",
            text("afile", "x"),
            expect="afile",
            defect=5,
            **sp,
        ),
        C(
            "simulate-out-in-proc",
            "simulate --quick --out /proc/mapweave-m",
            expect="/proc",
            defect=5,
            **sp,
        ),
        C(
            "simulate-out-is-a-file",
            "simulate --quick --out {ws}/afile --overwrite",
            text("afile", "x"),
            expect="afile",
            defect=1,
            **sp,
        ),
        C(
            "simulate-interrupt",
            "simulate --agents 1 --duration 60 --out {ws}/m",
            exit=130,
            expect="interrupted",
            interrupt=7.0,
            timeout=120,
            defect=2,
        ),
        C(
            "simulate-kill-9",
            "simulate --agents 1 --duration 60 --out {ws}/m",
            exit=-9,
            interrupt_on_file=".m.*.tmp",  # the mission folder is being built
            interrupt=20.0,
            timeout=120,
            stop_signal="SIGKILL",
            may_change=(".m.*",),
            defect=13,
            note="kill -9 while the mission is written: its hidden .m.PID.*.tmp stays (nothing "
            "can run; the next run removes it, see map-stale-temp-cleaned), but no m appears",
        ),
        C(
            "simulate-after-kill-9",
            "simulate --quick --agents 1 --out {ws}/m",
            killed("simulate --agents 1 --duration 60 --out {ws}/m", ".m.*.tmp"),
            exit=0,
            may_change=("m",),
            expect=("removed", ".m."),
            check=_folder_complete("m", "mission.json"),
            defect=13,
            note="the run after a kill -9 of the same output removes the dead run's temp folder "
            "and names it",
        ),
        C(
            "simulate-env-bad",
            "simulate --quick --out {ws}/m",
            env={"MAPWEAVE__SIM__NOSUCH": "1"},
            expect="nosuch",
            **sp,
        ),
    ]
    return cases


# -- demo -----------------------------------------------------------------------------------------
def _demo_cases() -> list[Case]:
    sp = dict(timeout=30)  # in-process: refused before any simulation (else: the alarm)
    return [
        C(
            "demo-out-existing",
            "demo --quick --out {ws}/d",
            mkdir("d", ["mine.txt"]),
            expect="{ws}/d",
            defect=1,
            **sp,
        ),
        C(
            "demo-out-existing-empty",
            "demo --quick --out {ws}/d",
            mkdir("d"),
            expect=("{ws}/d", "--overwrite"),
            defect=1,
            **sp,
            note="any existing --out needs --overwrite",
        ),
        C(
            "demo-out-foreign-overwrite",
            "demo --quick --out {ws}/d --overwrite",
            mkdir("d", ["mine.txt"]),
            expect="{ws}/d",
            defect=1,
            **sp,
        ),
        C(
            "demo-out-existing-run",
            "demo --quick --out {ws}/run",
            RUN,
            expect=("{ws}/run", "--overwrite"),
            defect=1,
            **sp,
        ),
        C(
            "demo-out-under-a-file",
            "demo --quick --out {ws}/afile/d",
            text("afile", "x"),
            expect="afile",
            defect=5,
            **sp,
        ),
        C(
            "demo-out-is-a-file",
            "demo --quick --out {ws}/afile",
            text("afile", "x"),
            expect="afile",
            defect=1,
            **sp,
        ),
        C("demo-agents-0", "demo --quick --out {ws}/d --agents 0", expect="agents", **sp),
        C(
            "demo-duration-negative",
            "demo --quick --out {ws}/d --duration -5",
            expect="duration",
            **sp,
        ),
        C("demo-duration-nan", "demo --quick --out {ws}/d --duration nan", expect="duration", **sp),
        C("demo-seed-negative", "demo --quick --out {ws}/d --seed -1", expect="seed", **sp),
        C(
            "demo-interrupt",
            "demo --quick --out {ws}/d",
            exit=130,
            expect="interrupted",
            interrupt=10.0,
            timeout=150,
            may_change=(".d.work",),
            defect=2,
            slow=True,
            note="no run folder and no partial data left; the demo's own work folder .RUN.work "
            "(kept by design for fuse --update, docs/run_folder.md) may stay",
        ),
    ]


# -- the command line itself ----------------------------------------------------------------------
def _cli_cases() -> list[Case]:
    return [
        C("cli-unknown-command", "mapz", expect="mapz"),
        C("cli-unknown-option", "info --nope", expect="--nope"),
        C("cli-verbose-count", "-v config dump", exit=0, defect=20),
        C("cli-verbose-twice", "-vv config dump", exit=0, defect=20),
        C("cli-version", "--version", exit=0, expect="mapweave"),
        C("cli-help", "--help", exit=0, expect="Usage"),
        C("cli-eval-no-subcommand", "eval nope", expect="nope"),
    ]


# -- PCD folders ---------------------------------------------------------------------------------
def _pcd_folder_cases() -> list[Case]:
    pcds = use("pcds")
    head = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
    lying = head + "WIDTH 50\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 50\n"
    lying += "DATA ascii\n1 2 3\n"
    return [
        C("info-good-pcd-folder", "info {ws}/pcds", pcds, exit=0, expect="pcd"),
        C(
            "odometry-good-pcd-folder",
            "odometry {ws}/pcds --out {ws}/t.tum",
            pcds,
            exit=0,
            may_change=("t.tum",),
        ),
        C(
            "odometry-pcd-folder-truncated-scan",
            "odometry {ws}/pcds --out {ws}/t.tum",
            pcds,
            truncate("pcds/000002.pcd"),
            expect="000002.pcd",
        ),
        C(
            "odometry-pcd-folder-header-lies",
            "odometry {ws}/pcds --out {ws}/t.tum",
            pcds,
            text("pcds/000001.pcd", lying),
            expect="000001.pcd",
            note="the header promises 50 points, the body holds 1",
        ),
        C(
            "odometry-pcd-folder-garbage-scan",
            "odometry {ws}/pcds --out {ws}/t.tum",
            pcds,
            data("pcds/000001.pcd", os.urandom(2000)),
            expect="000001.pcd",
        ),
        C(
            "info-pcd-folder-with-other-files",
            "info {ws}/pcds",
            pcds,
            text("pcds/readme.txt", "scans from the garage\n"),
            exit=0,
            note="files that are not scans are left out",
        ),
    ]


# -- ROS 2 bags (the simulator's mcap: LiDAR, IMU, camera) ---------------------------------------
BAG = use("mission/uav0/bag")


def _bag_cases() -> list[Case]:
    mcap, meta = "bag/bag.mcap", "bag/metadata.yaml"
    topics = [
        ("map", "lidar", f"map {W}/bag --out {W}/s --lidar-topic /nope"),
        ("odometry", "imu", f"odometry {W}/bag --out {W}/t.tum --imu-topic /nope"),
        ("map", "camera", f"map {W}/bag --out {W}/s --camera-topic /nope"),
        ("map", "camera_info", f"map {W}/bag --out {W}/s --camera-info-topic /nope"),
    ]
    cases = [
        C(
            f"{cmd}-bag-unknown-{t.replace('_', '-')}-topic",
            line,
            BAG,
            expect=("/nope", f"{t}_topic"),
        )
        for cmd, t, line in topics
    ]
    cases += [
        C("info-good-bag", "info {ws}/bag", BAG, exit=0, expect="/lidar/points"),
        C(
            "info-bag-cut-off",
            "info {ws}/bag",
            BAG,
            truncate(mcap),
            exit=(0, 2),
            expect="cut off",
            note="a bag cut short (no MCAP footer) is read up to the cut, said so, or refused",
        ),
        C("info-bag-without-mcap", "info {ws}/bag", BAG, delete(mcap), expect="bag"),
        C(
            "info-bag-metadata-garbage",
            "info {ws}/bag",
            BAG,
            text(meta, "rosbag2_bagfile_information: [\n"),
            expect="metadata.yaml",
        ),
        C(
            "map-bag-cut-off",
            "map {ws}/bag --out {ws}/s --no-perception",
            BAG,
            truncate(mcap),
            exit=(0, 2),
            may_change=("s",),
            expect="cut off",
            note="the scans before the cut are mapped with a warning that the rest is lost",
        ),
        C(
            "map-bag-interrupt",
            "map {ws}/bag --out {ws}/x",
            BAG,
            exit=130,
            expect="interrupted",
            interrupt_on="IMU not static",  # the first scan is in (printed then)
            interrupt=20.0,
            timeout=120,
            defect=2,
            note="the issue's reproduction: Ctrl-C during map of a bag",
        ),
    ]
    return cases


def catalogue() -> list[Case]:
    """Every case, in command order (names are unique)."""
    cases = [
        *_info_cases(),
        *_odometry_cases(),
        *_map_cases(),
        *_landmarks_cases(),
        *_fuse_cases(),
        *_register_cases(),
        *_localize_cases(),
        *_ui_cases(),
        *_train_cases(),
        *_trajectory_cases(),
        *_markers_cases(),
        *_map_quality_cases(),
        *_miou_cases(),
        *_report_cases(),
        *_perceive_cases(),
        *_config_cases(),
        *_simulate_cases(),
        *_demo_cases(),
        *_cli_cases(),
        *_bag_cases(),
        *_pcd_folder_cases(),
    ]
    names = [c.name for c in cases]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"duplicate case names: {sorted(dup)}")
    return cases


CASES: list[Case] = catalogue()
