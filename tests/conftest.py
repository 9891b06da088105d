"""Shared fixtures. Real data lives in ../shared/data and is read in place, never copied; the
simulated missions and sessions are built once per test run (tests/missions.py)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import ExitStack
from functools import partial
from pathlib import Path

import pytest

import missions

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("MAPWEAVE_SHARED_DATA", REPO.parent / "shared" / "data"))


#: Flags for headless Chromium on a machine with no network: no sandbox (root), no GPU, and
#: none of the background connections a closed network would refuse.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def shared_path(*parts: str) -> Path:
    """Path under ../shared/data, skipping the test (with the reason) when it is absent."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real data not available: {p} (only in the development checkout)")
    return p


@pytest.fixture
def semantickitti_seq() -> Path:
    return shared_path("semantickitti", "sequences", "00")


@pytest.fixture
def kitti_object() -> Path:
    return shared_path("kitti_object", "training")


@pytest.fixture
def ouster_bag() -> Path:
    return shared_path("ouster", "512x10_raw.bag")


def look_at(eye, target):
    """T_world_cam (optical: x right, y down, z forward) at ``eye`` looking at ``target``."""
    import numpy as np

    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = eye
    return T


# ------------------------------------------------------------------ shared simulated data
# Built once per test run, also under pytest -n 2 (tests/missions.py); read-only for the tests.


@pytest.fixture(scope="session")
def mission(tmp_path_factory) -> Iterator[Path]:
    """test_mission's tiny mission folder (missions.tiny_mission: two drones, 4 s)."""
    with missions.shared(tmp_path_factory, "tiny-mission", missions.tiny_mission) as (m, _):
        yield m


@pytest.fixture(scope="session")
def sessions(mission, tmp_path_factory) -> Iterator[list[Path]]:
    """The tiny mission's two agents mapped (missions.map_agents): their session folders."""
    build = partial(missions.map_agents, mission)
    with missions.shared(tmp_path_factory, "tiny-sessions", build) as (_, paths):
        yield paths


@pytest.fixture(scope="session")
def fused(sessions, tmp_path_factory):
    """The tiny mission's two sessions fused: the ``MissionResult`` (read-only)."""

    def build(_folder: Path):
        from mapweave.pipeline.mission import MissionPipeline

        return MissionPipeline(missions.mission_config()).run_mission(sessions)

    with missions.shared(tmp_path_factory, "tiny-fused", build) as (_, result):
        yield result


@pytest.fixture(scope="session")
def short_mission(tmp_path_factory) -> Iterator[tuple[Path, dict]]:
    """test_sim_mission's mission (missions.SHORT_SPEC): (folder, its manifest)."""

    def build(folder: Path) -> dict:
        from mapweave.sim.mission import MissionSpec, simulate_mission

        return simulate_mission(MissionSpec(**missions.SHORT_SPEC), folder)

    with missions.shared(tmp_path_factory, "short-mission", build) as (folder, manifest):
        yield folder, manifest


@pytest.fixture(scope="session")
def sim_bag(tmp_path_factory) -> Iterator[Path]:
    """The bag of bench_pipeline's 2.5 s one-drone mission (missions.canyon_bag)."""
    with missions.shared(tmp_path_factory, "canyon-bag", missions.canyon_bag) as (_, bag):
        yield bag


@pytest.fixture(scope="session")
def noisy_run(sim_bag, tmp_path_factory):
    """(config, local map, session folder): ``sim_bag`` mapped with every scan integrated and
    30 % of the label-image pixels wrong (missions.noisy_config), the session written."""

    def build(folder: Path):
        from mapweave.eval.local_map import add_ate
        from mapweave.pipeline.agent import AgentPipeline

        pipe = AgentPipeline(
            missions.noisy_config(), perception=False, every_frame=True, evaluate=add_ate
        )
        return pipe.run(sim_bag, folder / "S")

    with missions.shared(tmp_path_factory, "noisy-run", build) as (folder, res):
        yield missions.noisy_config(), res, folder / "S"


@pytest.fixture(scope="session")
def ui_session(tmp_path_factory):
    """``n -> (folder, truth)``: the UI tests' synthetic hall session of ``n`` frames
    (ui_world.write_session), each ``n`` built once."""
    import ui_world

    with ExitStack() as stack:
        made: dict[int, tuple[Path, dict]] = {}

        def get(n: int) -> tuple[Path, dict]:
            if n not in made:
                build = partial(ui_world.write_session, n=n)
                made[n] = stack.enter_context(
                    missions.shared(tmp_path_factory, f"ui-session-{n}", build)
                )
            return made[n]

        yield get
