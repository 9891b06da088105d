"""What the app does on each GUI/pointer message, without a browser (typed state + actions).

:class:`AppController` owns the :class:`~mapweave.ui.edits.EditModel` and the
:class:`ViewState`; the viser layer (:mod:`.app`) forwards widget values and pointer events
here and redraws from :meth:`AppController.display`. Everything here is unit-testable.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.labels import LabelSet
from mapweave.ui.edits import EditModel, LoopProposal
from mapweave.ui.labels_store import voxel_representatives, world_points
from mapweave.ui.selection import CameraView, Filters, box_mask, brush_mask, lasso_mask

log = logging.getLogger(__name__)


UNLABELLED_RGB = (196, 160, 110)  # tan: distinct from the built-in sets' greys


AGENT_RGB = np.array(
    [[230, 120, 30], [40, 120, 230], [60, 180, 75], [200, 50, 160], [120, 90, 40], [0, 170, 170]],
    np.uint8,
)


class ColorBy(StrEnum):
    CLASS = "class"
    AGENT = "agent"
    HEIGHT = "height"
    INTENSITY = "intensity"


class SelectMode(StrEnum):
    OFF = "off"
    BOX = "box"
    LASSO = "lasso"
    BRUSH = "brush"
    PICK = "pick keyframes"


@dataclass
class ViewState:
    """The GUI's state: colouring, filters, selection tool, pending proposal."""

    color_by: ColorBy = ColorBy.CLASS
    filters: Filters = field(default_factory=Filters)
    mode: SelectMode = SelectMode.OFF
    class_id: int = 0
    brush_radius: float = 0.05
    lasso: list[tuple[float, float]] = field(default_factory=list)
    proposal: LoopProposal | None = None
    display_voxel: float = 0.1
    display_budget: int = 300_000


@dataclass
class Display:
    """Decimated points to draw (positions, colours) and the full-res indices they stand for."""

    points: np.ndarray
    colors: np.ndarray
    indices: np.ndarray


class AppController:
    """Actions of the app on an edit model (world points cached per pose revision)."""

    def __init__(self, model: EditModel, lut: np.ndarray | None = None) -> None:
        self.model = model
        self.view = ViewState()
        self.lut = lut if lut is not None else _default_lut()
        self._xyz: np.ndarray | None = None
        self._xyz_poses: np.ndarray | None = None
        self._display_key: tuple | None = None
        self._display_idx = np.zeros(0, np.int64)

    # -- map --------------------------------------------------------------------------------
    def xyz(self) -> np.ndarray:
        """Full-resolution world points for the current poses (recomputed after pose edits)."""
        if self._xyz is None or not np.array_equal(self._xyz_poses, self.model.poses):
            self._xyz = world_points(self.model.frames.points, self.model.poses)
            self._xyz_poses = self.model.poses.copy()
        return self._xyz

    def visible(self) -> np.ndarray:
        return self.view.filters.mask(self.xyz())

    def display(self) -> Display:
        """Voxel-decimated visible points with colours (labels stay full resolution).

        The decimation is cached per pose state and filter settings, so recolouring and
        labelling redraw without re-voxelising.
        """
        xyz = self.xyz()
        key = (id(xyz), repr(self.view.filters), self.view.display_voxel, self.view.display_budget)
        if self._display_key != key:
            vis = np.flatnonzero(self.visible())
            sub = voxel_representatives(xyz[vis], self.view.display_voxel, self.view.display_budget)
            self._display_idx, self._display_key = vis[sub], key
        keep = self._display_idx
        return Display(xyz[keep], self.colors(keep), keep)

    def colors(self, idx: np.ndarray) -> np.ndarray:
        m, cb = self.model, self.view.color_by
        if cb is ColorBy.CLASS:
            lab = m.labels.flat[idx]
            out = np.tile(np.array([UNLABELLED_RGB], np.uint8), (len(idx), 1))
            ok = (lab >= 0) & (lab < len(self.lut))
            out[ok] = self.lut[lab[ok]]
            return out
        if cb is ColorBy.AGENT:
            f = m.frames
            agent_id = np.array([f.agents.index(a) for a in f.frame_agent])
            per_point = np.repeat(agent_id, f.sizes)[idx]
            return AGENT_RGB[per_point % len(AGENT_RGB)]
        if cb is ColorBy.HEIGHT:
            v = self.xyz()[idx, 2]
        else:
            v = np.concatenate(m.frames.intensity)[idx]
        return _ramp(v)

    # -- selection --------------------------------------------------------------------------
    def select(self, cam: CameraView, *, box=None, polygon=None, brush=None) -> np.ndarray:
        """Full-resolution indices of visible points inside the screen shape."""
        mask = self.visible()
        if mask.all():  # no filter: skip a copy of the whole map
            vis, uv_front = np.arange(len(mask)), cam.project(self.xyz())
        else:
            vis = np.flatnonzero(mask)
            uv_front = cam.project(self.xyz()[vis])
        uv, front = uv_front
        if box is not None:
            mask = box_mask(uv, front, *box)
        elif polygon is not None:
            mask = lasso_mask(uv, front, polygon)
        elif brush is not None:
            mask = brush_mask(uv, front, brush, self.view.brush_radius, cam.aspect)
        else:
            raise InputError("select needs a box, polygon or brush centre", field="selection")
        return vis[mask]

    def label(self, cam: CameraView, **shape) -> int:
        """Selects and assigns the current class; returns how many points changed."""
        return self.model.assign_labels(self.select(cam, **shape), self.view.class_id)

    def lasso_point(self, uv) -> None:
        self.view.lasso.append((float(uv[0]), float(uv[1])))

    def close_lasso(self, cam: CameraView) -> int:
        poly, self.view.lasso = self.view.lasso, []
        return self.label(cam, polygon=poly)

    # -- pose graph -------------------------------------------------------------------------
    def pick_keyframe(self, ray_origin, ray_direction, max_distance: float = 2.0) -> int | None:
        """The keyframe nearest to a click ray (within ``max_distance`` m of it, in front)."""
        o = np.asarray(ray_origin, float)
        d = np.asarray(ray_direction, float)
        d = d / np.linalg.norm(d)
        rel = self.model.poses[:, :3, 3] - o
        along = rel @ d
        dist = np.linalg.norm(rel - along[:, None] * d, axis=1)
        dist[along <= 0] = np.inf
        k = int(np.argmin(dist))
        return k if dist[k] <= max_distance else None

    def propose(self, a: int, b: int) -> LoopProposal:
        self.view.proposal = self.model.propose_loop(a, b)
        return self.view.proposal

    def accept(self) -> int:
        if self.view.proposal is None:
            raise InputError("no loop proposal to accept", field="proposal")
        p, self.view.proposal = self.view.proposal, None
        return self.model.accept(p)

    def reject(self) -> None:
        self.view.proposal = None


def export_poses(model: EditModel, path: str | Path, fmt: str = "tum") -> Path:
    """Corrected frame poses as a TUM or KITTI trajectory file (atomic)."""
    from mapweave.io.trajectory import write_trajectory
    from mapweave.types import Trajectory

    write_trajectory(path, Trajectory(model.frames.stamps, model.poses), fmt)
    return Path(path)


def export_dataset(model: EditModel, out: str | Path, *, overwrite: bool = False) -> Path:
    """The SemanticKITTI-layout dataset of the corrected, labelled frames (labels read as raw
    ids are written back as raw ids: unchanged points keep theirs, with their instance)."""
    from mapweave.io.semantickitti import export_semantickitti

    f = model.frames
    return export_semantickitti(
        out,
        f.points,
        f.intensity,
        model.poses,
        [model.labels.frame(i) for i in range(len(f))],
        f.stamps,
        labelset=f.labelset,
        overwrite=overwrite,
        instances=f.instances,
        to_raw=None if f.raw_labelset is None else f.raw_labelset.to_raw,
        raw_labels=f.raw_labels,
    )


def class_counts(model: EditModel, ls: LabelSet) -> dict[str, int]:
    """Points per class of ``ls`` that has any (label-set ids, so training ids of a
    SemanticKITTI input; an id the set lacks counts under ``unknown-ID``), most first."""
    lab = model.labels.flat
    ids, counts = np.unique(lab[lab >= 0], return_counts=True)
    order = np.argsort(-counts, kind="stable")
    return {ls.name_of(int(ids[k])): int(counts[k]) for k in order}


def _ramp(v: np.ndarray) -> np.ndarray:
    """A blue->green->red colour ramp over the 2-98 % range of ``v``."""
    if len(v) == 0:
        return np.zeros((0, 3), np.uint8)
    lo, hi = np.percentile(v, [2, 98])
    t = np.clip((v - lo) / max(hi - lo, 1e-9), 0, 1)
    rgb = np.column_stack(
        [np.clip(2 * t - 1, 0, 1), 1 - np.abs(2 * t - 1), np.clip(1 - 2 * t, 0, 1)]
    )
    return (rgb * 255).astype(np.uint8)


def _default_lut() -> np.ndarray:
    rng = np.random.default_rng(7)
    return rng.integers(40, 255, (256, 3)).astype(np.uint8)
