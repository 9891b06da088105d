"""The simulated missions and sessions several test modules share, and their per-run cache.

What is built (the parameters are the tests' ground-truth set-ups: the figures measured in the
tests' docstrings hold for exactly these):

- :func:`tiny_mission`: two drones in the urban canyon taking off 20 m apart on the same street
  and flying towards each other's start for 4 s (:data:`ROUTES`); test_mission maps it
  (:func:`mission_config`) and fuses the two sessions.
- :data:`SHORT_SPEC`: one drone, 1.5 s, 160 x 120 camera (test_sim_mission's bag checks).
- :func:`canyon_bag`: bench/bench_pipeline's one-drone 2.5 s mission at 320 x 240, mapped with
  30 % wrong label pixels (:func:`noisy_config`) by test_pipeline; test_imageseg maps it too.
- UI sessions: :func:`ui_world.write_session` of ``n`` frames (test_ui_app, _export, _model).

How: :func:`shared` builds a folder (and a picklable value, e.g. the ground truth or an
in-memory result) once per test run. ``pytest -n 2`` runs each session-scoped fixture once per
worker, so the result is kept on disk under the run's base temporary folder, which the xdist
workers share, behind a file lock: the first worker builds, the second waits and reads it.
Every worker gets its own unpickled copy of the value. The folder is read-only for the tests:
a test that writes into it works on :func:`copy_of` it, and the fixture's teardown fails if a
file of the folder was added, removed or rewritten.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]

#: test_mission's two routes (x, y, z waypoints), one drone each
ROUTES = {
    "uav0": [(0, 0, 0.2), (0, 0, 4), (14, 0, 5)],
    "uav1": [(12, -2, 0.2), (12, -2, 4), (0, -2, 5)],
}

#: test_sim_mission's mission (:class:`mapweave.sim.mission.MissionSpec` fields)
SHORT_SPEC = dict(
    scenario="urban-canyon",
    agents=1,
    seed=0,
    duration=1.5,
    camera_width=160,
    camera_height=120,
    workers=1,
)


# ------------------------------------------------------------------ what is built


def tiny_mission(out: Path, duration: float = 4.0) -> Path:
    """A 2-agent mission folder (``mapweave simulate``'s layout) of :data:`ROUTES`."""
    from mapweave.sim.routes import simulate_routes

    return simulate_routes(out, list(ROUTES.values()), duration)


def mission_config():
    """The config test_mission maps and fuses the tiny mission with.

    Ground-truth semantics on purpose (issue 16): test_mission checks the mechanics of
    matching, registration, the pose graph and EM fusion, whose figures its docstrings give
    for the label images (``--image-seg labels``) and no LiDAR classes; what a user gets with
    the learned default is test_demo_quick_end_to_end's and bench_mission's."""
    from mapweave.config import MapweaveConfig

    cfg = MapweaveConfig()
    cfg.sync.keyframe_interval = 1.0  # short flight: keyframes by time as well
    cfg.mapping.segmentation.source = "labels"  # an oracle, on purpose (above)
    cfg.point_segmentation.source = "none"
    return cfg


def map_agents(mission: Path, out: Path) -> list[Path]:
    """Each agent of ``mission`` mapped (no perception) into the session ``out / agent``."""
    from mapweave.pipeline.agent import AgentPipeline

    paths = []
    for name in ROUTES:
        AgentPipeline(mission_config(), agent=name, perception=False).run(
            mission / name / "bag", out / name
        )
        paths.append(out / name)
    return paths


def canyon_bag(folder: Path) -> Path:
    """bench_pipeline's 2.5 s one-drone mission in ``folder / "mission"``; its agent's bag."""
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    from bench.bench_pipeline import simulate

    return simulate(folder / "mission", duration=2.5)


def noisy_config():
    """test_pipeline's mapping config: 30 % of the label-image pixels wrong.

    The label images through a known confusion model on purpose (issue 16): test_pipeline
    checks eq. (9)'s gain over a source of known error rate, which needs that source; no
    LiDAR classes, so every class comes from it."""
    from mapweave.config import MapweaveConfig

    cfg = MapweaveConfig()
    cfg.mapping.segmentation.source = "labels"  # an oracle made noisy, on purpose (above)
    cfg.point_segmentation.source = "none"
    cfg.mapping.segmentation.error_rate = 0.3
    # eq. (9) as printed: this source's errors are drawn anew in every frame, so repeated views
    # are independent evidence, which the viewpoint weighting (made for a model's correlated
    # mistakes) would discount: measured 0.758 with it against 0.688 for the source
    cfg.mapping.semantic_view_angle_deg = 0.0
    cfg.sync.keyframe_interval = 1.0  # the drone climbs slowly at first: keyframes by time
    return cfg


# ------------------------------------------------------------------ the per-run cache


def run_folder(factory: pytest.TempPathFactory) -> Path:
    """The folder of this test run's shared fixtures: the base temporary folder, or under
    xdist its parent (the controller's, which every worker's ``popen-gwN`` sits in). New for
    each run, so nothing built by an earlier run (other code) is ever reused."""
    base = factory.getbasetemp()
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "shared-fixtures"
    root.mkdir(parents=True, exist_ok=True)
    return root


def _files(folder: Path) -> dict[str, list[int]]:
    """Relative path -> (size, mtime in ns) of every file under ``folder``."""
    if not folder.exists():
        return {}
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            st = p.stat()
            out[p.relative_to(folder).as_posix()] = [st.st_size, st.st_mtime_ns]
    return out


@contextmanager
def shared(
    factory: pytest.TempPathFactory, name: str, build: Callable[[Path], Any]
) -> Iterator[tuple[Path, Any]]:
    """``(folder, value)``: ``value = build(folder)`` run once per test run (``folder`` does
    not exist yet; ``build`` may create it or not), then read back by everyone.

    On leaving, fails the fixture if the folder's files changed: tests must not write into it
    (use :func:`copy_of`)."""
    from filelock import FileLock

    root = run_folder(factory)
    folder, done, listing = root / name, root / f"{name}.pickle", root / f"{name}.files.json"
    with FileLock(root / f"{name}.lock"):
        if not done.exists():
            if folder.exists():  # left by a build that failed: start again
                shutil.rmtree(folder)
            value = build(folder)
            listing.write_text(json.dumps(_files(folder)))
            tmp = done.with_suffix(".tmp")
            tmp.write_bytes(pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))
            tmp.replace(done)  # last: its presence means the build is complete
    yield folder, pickle.loads(done.read_bytes())
    if _files(folder) != json.loads(listing.read_text()):
        pytest.fail(f"a test wrote into the shared fixture folder {folder}; use copy_of()")


def copy_of(path: Path, tmp_path: Path) -> Path:
    """A private copy of a shared fixture folder, ``tmp_path / path.name``, to write into."""
    return Path(shutil.copytree(path, tmp_path / path.name))
