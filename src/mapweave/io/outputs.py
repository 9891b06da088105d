"""Where a command may write: checked before any work, marked when written, cleaned after a crash.

Every command that writes calls :func:`check_output` before it reads its input, so a bad
``--out`` fails at once (exit 2) instead of after minutes of work, and mapweave never deletes
anything it did not write:

- an output that is, contains or lies inside one of the inputs is refused (paths resolved,
  symlinks too), with or without ``--overwrite`` (a file output may be a new file in an
  input folder: that changes none of the input's files);
- an existing output needs ``--overwrite`` (or ``fuse --update``), and even then a folder is
  replaced only when it is empty or mapweave wrote it: it carries the marker file
  :data:`MARKER` naming the same format, or it is recognisably one written before the marker
  existed (:attr:`OutputKind.legacy`: a session by its ``manifest.json``, a fuse run folder or a
  simulated mission by its ``mission.json``, a dataset export by ``mapweave_export.json``);
- a file output must not be an existing folder, and the folder it goes into must be writable
  (checked with a probe file, removed at once);
- hidden temp siblings that a killed mapweave left beside the output (``.NAME.PID.xxxx.tmp``
  being built, ``.NAME.old-PID`` being replaced) are removed when their process is gone, each
  named in a warning; an ``.old`` folder whose replacement never arrived is put back instead.

The marker is written by :func:`mapweave.io.atomic.atomic_dir`, the one place output folders
are made: ``NAME/.mapweave.json`` = ``{"format": "mapweave.session", "format_version": 1,
"mapweave_version": "..."}``.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from mapweave.errors import InputError

log = logging.getLogger(__name__)

MARKER = ".mapweave.json"


def _json_format(name: str, key: str, value: str) -> Callable[[Path], bool]:
    """A legacy recogniser: ``folder/name`` is a JSON object whose ``key`` is ``value``."""

    def recognise(folder: Path) -> bool:
        try:
            doc = json.loads((folder / name).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError):
            return False
        return isinstance(doc, dict) and doc.get(key) == value

    return recognise


def _never(folder: Path) -> bool:
    return False


@dataclass(frozen=True)
class OutputKind:
    """What an output is: a name for messages, the marker's format and version, and how a
    folder of this kind written before the marker existed is recognised."""

    name: str
    format: str
    version: int = 1
    legacy: Callable[[Path], bool] = _never

    @property
    def is_file(self) -> bool:
        return self.format == FILE_FORMAT


FILE_FORMAT = "file"
FILE = OutputKind("file", FILE_FORMAT)
FOLDER = OutputKind("mapweave folder", "mapweave.folder")
SESSION = OutputKind(
    "session",
    "mapweave.session",
    legacy=_json_format("manifest.json", "format", "mapweave.session"),
)
RUN = OutputKind(
    "fuse run folder",
    "mapweave.mission",
    legacy=_json_format("mission.json", "format", "mapweave.mission"),
)
SIM_MISSION = OutputKind(
    "simulated mission",
    "mapweave.sim_mission",
    legacy=_json_format("mission.json", "kind", "mapweave-sim-mission"),
)
BAG = OutputKind("ROS 2 bag", "mapweave.rosbag2")
DATASET = OutputKind(
    "dataset export",
    "mapweave.semantickitti_export",
    legacy=_json_format("mapweave_export.json", "format", "mapweave.semantickitti_export"),
)


def _legacy_demo_work(folder: Path) -> bool:
    """``mapweave demo``'s ``.NAME.work`` before the marker: only ``mission`` (a simulated
    mission) and ``sessions`` in it."""
    names = {p.name for p in folder.iterdir()}
    return (
        bool(names)
        and names <= {"mission", "sessions"}
        and ("mission" not in names or SIM_MISSION.legacy(folder / "mission"))
    )


DEMO_WORK = OutputKind("demo work folder", "mapweave.demo_work", legacy=_legacy_demo_work)
KINDS = (FOLDER, SESSION, RUN, SIM_MISSION, BAG, DATASET, DEMO_WORK)


# ----------------------------------------------------------------------------- the marker
def marker_text(kind: OutputKind) -> str:
    """The content of ``kind``'s marker file: its format and version and mapweave's version,
    one JSON line (written by :func:`mapweave.io.atomic.write_marker`)."""
    doc = {"format": kind.format, "format_version": kind.version, "mapweave_version": _version()}
    return json.dumps(doc) + "\n"


def written_kind(folder: str | Path) -> OutputKind | None:
    """The kind of output mapweave wrote at ``folder`` (by its marker, else by the legacy
    recognisers), or None for anything else (also for an unknown or corrupt marker)."""
    folder = Path(folder)
    if not folder.is_dir():
        return None
    try:
        doc = json.loads((folder / MARKER).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        doc = None
    if isinstance(doc, dict):
        return next((k for k in KINDS if k.format == doc.get("format")), None)
    return next((k for k in KINDS if k.legacy(folder)), None)


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("mapweave")
    except Exception:  # noqa: BLE001 - not installed as a distribution (source checkout)
        return "unknown"


# ----------------------------------------------------------------------------- the check
def check_output(
    out: str | Path,
    kind: OutputKind,
    *,
    inputs: Iterable[str | Path] = (),
    overwrite: bool = False,
    update: bool | None = None,
) -> Path:
    """Refuse (InputError, exit 2) an output that a command must not write; call it before any
    work. Creates nothing (the writability probe is removed at once); removes stale temp
    siblings of ``out`` (see the module docstring).

    ``overwrite``: an existing output of the same kind may be replaced. ``update``: an
    existing folder of the same kind is added to in place (``fuse --update``; None: the
    command has no such option). A file output
    (``kind`` :data:`FILE`) may replace an existing file (it is written atomically). Returns
    ``out`` unchanged."""
    out = Path(out)
    _refuse_inputs(out, inputs, new_file_inside_ok=kind.is_file)
    if kind.is_file:
        if out.is_dir():
            raise InputError("is a folder; expected the path of a file to write", path=out)
    elif out.exists() or out.is_symlink():
        _check_existing_folder(out, kind, overwrite=overwrite, update=update)
    _check_writable(out)
    clean_stale(out)
    return out


def _refuse_inputs(out: Path, inputs: Iterable[str | Path], *, new_file_inside_ok: bool) -> None:
    """An output that is, contains or lies inside an input would destroy it (or, replaced,
    delete it). A new file inside an input folder (``new_file_inside_ok``) changes nothing
    of the input's files: allowed; an existing one there is refused."""
    target = Path(os.path.realpath(out))
    for inp in inputs:
        src = Path(os.path.realpath(inp))
        if target == src:
            how = "is the input"
        elif target in src.parents:
            how = f"contains the input {inp}"
        elif src in target.parents and not (new_file_inside_ok and not target.exists()):
            how = f"lies inside the input {inp}"
        else:
            continue
        raise InputError(f"output {how}; choose a path outside the inputs", path=out)


def _check_existing_folder(
    out: Path, kind: OutputKind, *, overwrite: bool, update: bool | None
) -> None:
    if not out.is_dir():
        raise InputError(f"exists and is not a folder; expected a {kind.name} folder", path=out)
    if not (overwrite or update):
        how = "use --overwrite to replace it" + (
            " or --update to add to it" if update is not None else ""
        )
        raise InputError(f"output folder already exists ({how})", path=out)
    check_replaceable(out, kind)


def check_replaceable(folder: Path, kind: OutputKind) -> None:
    """An existing ``folder`` may be replaced by a ``kind`` output: it is empty, or mapweave
    wrote it as that kind; else InputError (nothing of the user's is ever deleted)."""
    if not any(folder.iterdir()):
        return
    found = written_kind(folder)
    if found is None:
        raise InputError(
            f"is not a folder mapweave wrote (no {MARKER} marker, not a {kind.name}); "
            "refusing to replace it: choose a new or empty folder",
            path=folder,
        )
    if found != kind:
        raise InputError(
            f"holds a mapweave {found.name}, not a {kind.name}; refusing to replace it",
            path=folder,
        )


def _check_writable(out: Path) -> None:
    """The nearest existing folder above ``out`` is a folder we may create entries in (a
    probe file is made there and removed at once)."""
    parent = Path(os.path.abspath(out)).parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"cannot write here: {parent} is not a folder", path=out)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"cannot write here: no write permission in {parent}", path=out)
    try:  # os.access is not the whole story (root, read-only or special file systems)
        fd, probe = tempfile.mkstemp(dir=parent, prefix=temp_prefix(out), suffix=".tmp")
    except OSError as e:
        raise InputError(f"cannot write in {parent} ({e.strerror})", path=out) from None
    os.close(fd)
    os.unlink(probe)


# ----------------------------------------------------------------------------- stale temps
def temp_prefix(path: str | Path) -> str:
    """Name prefix of a temp sibling of ``path`` built by this process: ``.NAME.PID.``."""
    return f".{Path(path).name}.{os.getpid()}."


def old_name(path: str | Path) -> Path:
    """Where an output being replaced is moved while the new one is renamed into place."""
    path = Path(path)
    return path.with_name(f".{path.name}.old-{os.getpid()}")


def clean_stale(out: str | Path) -> list[Path]:
    """Remove the temp siblings of ``out`` that a dead mapweave process left; returns them.

    ``.NAME.PID.xxxx.tmp`` (a folder or file being built) is removed once process PID is
    gone; ``.NAME.old-PID`` (the previous output, moved aside during a replacement) is removed
    when ``out`` exists and renamed back to ``out`` when it does not (the replacement never
    arrived). Temps without a PID (older mapweave) are only reported. Each one is named in a
    warning."""
    out = Path(out)
    parent = out.parent if str(out.parent) else Path(".")
    try:
        names = os.listdir(parent)
    except OSError:
        return []
    pat = re.compile(re.escape(f".{out.name}.") + r"(?:(\d+)\.[^/]*\.tmp|old-(\d+)|([^/.]+)\.tmp)$")
    done = []
    for name in sorted(names):
        m = pat.match(name)
        if m is None:
            continue
        p = parent / name
        tmp_pid, old_pid, legacy = m.groups()
        if legacy is not None:
            log.warning("stale temp %s left by an older mapweave; remove it by hand", p)
        elif not _alive(int(tmp_pid or old_pid)):
            _clean_one(p, out, is_old=old_pid is not None)
            done.append(p)
    return done


def _clean_one(p: Path, out: Path, *, is_old: bool) -> None:
    if is_old and not (out.exists() or out.is_symlink()):
        os.replace(p, out)
        log.warning("restored %s from %s (a replacement was interrupted)", out, p)
        return
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        p.unlink(missing_ok=True)
    log.warning("removed %s, left by an interrupted mapweave run", p)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True  # another user's process (or not a pid): leave it alone
    return True
