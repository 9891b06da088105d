"""Selection geometry (hand-computed cases), filters, label propagation, decimation, export."""

from __future__ import annotations

import numpy as np
import pytest

from mapweave.errors import InputError
from mapweave.ui.labels_store import LabelStore, voxel_representatives, world_points
from mapweave.ui.selection import CameraView, Filters, box_mask, brush_mask, lasso_mask


def _cam(fov=np.pi / 2, aspect=2.0):
    """Camera at the origin looking down +z of the world (identity rotation, OpenCV frame)."""
    return CameraView.from_wxyz((1, 0, 0, 0), (0, 0, 0), fov, aspect)


def test_projection_hand_values():
    # fov 90 deg: tan(45) = 1; a point at (x, y, z) lands at u = 0.5 + x / z / (2 * aspect)
    uv, front = _cam().project(np.array([[0, 0, 1.0], [2, 0, 1], [0, -1, 2], [0, 0, -1]]))
    np.testing.assert_allclose(uv[:3], [[0.5, 0.5], [1.0, 0.5], [0.5, 0.25]])
    np.testing.assert_array_equal(front, [True, True, True, False])


def test_projection_rotated_camera():
    # camera rotated 90 deg about world x: wxyz of R = Rx(90): camera z -> world -y
    s = np.sqrt(0.5)
    cam = CameraView.from_wxyz((s, s, 0, 0), (0, 0, 0), np.pi / 2, 1.0)
    uv, front = cam.project(np.array([[0, -3.0, 0], [0, 3.0, 0]]))
    np.testing.assert_allclose(uv[0], [0.5, 0.5])
    assert front.tolist() == [True, False]


def test_box_lasso_brush():
    uv = np.array([[0.1, 0.1], [0.5, 0.5], [0.95, 0.2], [0.45, 0.8]])
    front = np.array([True, True, True, False])
    assert box_mask(uv, front, (0.6, 0.6), (0.0, 0.0)).tolist() == [True, True, False, False]
    tri = [(0.0, 0.0), (1.0, 0.0), (0.5, 1.0)]  # at y=0.2 spans x 0.1..0.9; at y=0.8 0.4..0.6
    assert lasso_mask(uv, np.ones(4, bool), tri).tolist() == [True, True, False, True]
    assert brush_mask(uv, front, (0.5, 0.55), 0.1).tolist() == [False, True, False, False]
    # aspect 2: a u-offset of 0.1 counts as 0.2 image heights
    assert not brush_mask(np.array([[0.6, 0.5]]), np.ones(1, bool), (0.5, 0.5), 0.15, 2.0)[0]
    with pytest.raises(InputError):
        lasso_mask(uv, front, [(0, 0), (1, 1)])


def test_filters():
    xyz = np.array([[0, 0, 0.0], [0, 0, 1.0], [0, 0, 3.0], [12, 0, 1.0]])
    assert Filters(z_min=0.5, z_max=2).mask(xyz).tolist() == [False, True, False, True]
    f = Filters(hide_ground=True, hide_ceiling=True, ground_margin=0.2)
    assert f.mask(xyz, ground_z=0.0, ceiling_z=3.0).tolist() == [False, True, False, True]
    assert Filters(tile_size=10, tile=(1, 0)).mask(xyz).tolist() == [False, False, False, True]


def test_labels_propagate_through_poses():
    """A label set on a world point lands on the frame point that produced it."""
    p0 = np.array([[1, 0, 0], [2, 0, 0]], np.float32)
    p1 = np.array([[0, 1, 0]], np.float32)
    T1 = np.eye(4)
    T1[:3, 3] = [10, 0, 0]
    poses = np.array([np.eye(4), T1])
    xyz = world_points([p0, p1], poses)
    np.testing.assert_allclose(xyz, [[1, 0, 0], [2, 0, 0], [10, 1, 0]])
    store = LabelStore(np.array([2, 1]))
    hit = np.flatnonzero(xyz[:, 0] > 5)  # select in the world
    store.assign(hit, 7)
    assert store.frame(1).tolist() == [7] and store.frame(0).tolist() == [-1, -1]
    f, j = store.frame_of(np.array([0, 1, 2]))
    assert f.tolist() == [0, 0, 1] and j.tolist() == [0, 1, 0]


def test_voxel_representatives_budget():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 10, (20000, 3))
    idx = voxel_representatives(xyz, 1.0)
    assert len(idx) == 1000  # one per occupied 1 m cell of a 10 m cube, all occupied
    small = voxel_representatives(xyz, 1.0, budget=300)
    assert len(small) <= 300 and len(np.unique(small)) == len(small)
