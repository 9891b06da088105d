"""The runner: a fresh workspace a case, the command in-process or in a subprocess, the checks.

:func:`run_case` builds a case's inputs, snapshots the workspace, runs the command and compares
(exit code, message, no traceback, no user file lost, nothing half-written, no temp left).
"""

from __future__ import annotations

import contextlib
import fnmatch
import hashlib
import importlib.util
import io
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from bench.faults.case import Case, Result
from bench.faults.fixtures import Fixtures
from mapweave.io.outputs import MARKER  # in every folder mapweave writes: the folder is complete

#: Output holding one of these is not clean whatever else it says.
FORBIDDEN = ("Traceback (most recent call last)", "np.float64(", "np.int64(", "np.float32(")
#: Wide, so that rich never wraps a file name (matching also ignores whitespace).
COLUMNS = "1000"


class Workspace:
    """A fresh folder for one case; steps put inputs here (links to fixtures, then edits)."""

    def __init__(self, root: Path, fx: Fixtures):
        self.root, self.fx = Path(root), fx
        self.keep: list = []  # objects held open while the command runs (e.g. a bound socket)

    def path(self, rel: str) -> Path:
        return self.root / rel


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


def check_output(case: Case, code: int | None, out: str, root: Path) -> list[str]:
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


def check_files(case: Case, before: dict, after: dict, failed: bool) -> tuple[list, list]:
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
    reasons = check_output(case, code, out, ws.root)
    after = _snapshot(ws.root)
    failed = code is None or code != 0
    more, lost = check_files(case, before, after, failed)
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
