"""Shared fixtures. Real data lives in ../shared/data and is read in place, never copied."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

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
