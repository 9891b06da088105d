"""The simulator's ground truth for a fused mission's maps: the world a mission folder was
simulated in, the true class of its surfaces and the marker positions.

:func:`ground_truth_maps` reads a mission folder (``mapweave simulate``'s layout:
``mission.json``, ``markers.json``) and hands the world's truth to the array-level checks of
:mod:`mapweave.eval.mission` (label accuracy on the overlap, marker pair distances), which know
nothing of the simulator.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mapweave.eval.mission import label_accuracy, marker_errors, world_from_global
from mapweave.sim import raycast
from mapweave.sim.world import World


def ground_truth_maps(res, mission: Path, label_samples: int = 20000) -> dict:
    """``{"labels": ..., "markers": ...}`` of a fused mission simulated in ``mission``: voxel
    label accuracy on the overlap before/after fusion (at most ``label_samples`` overlap
    voxels) and marker pair distances in the fused keyframe clouds."""
    from mapweave.pipeline.mission import world_ground_truth
    from mapweave.sim.scenarios import build_scene

    doc = json.loads((mission / "mission.json").read_text())
    world = build_scene(doc.get("scenario", "urban-canyon"), int(doc.get("seed", 0))).world
    gts = {a.agent: world_ground_truth(a) for a in res.agents}
    T_wg = world_from_global(res, gts)

    def surface_class(points):
        return nearest_surface_class(world, points)

    out = {"labels": label_accuracy(res, surface_class, T_wg, label_samples)}
    markers_doc = json.loads((mission / "markers.json").read_text())
    out["markers"] = marker_errors(res, markers_doc, T_wg)
    return out


def nearest_surface_class(world: World, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(class id, distance) of the nearest world primitive to each point (brute force)."""
    a = world.finalize()
    kinds, params, classes = a["kinds"], a["params"], a["classes"]
    best = np.full(len(points), np.inf)
    cls = np.full(len(points), -1, np.int64)
    fns = (
        (0, raycast._dist_box),
        (1, raycast._dist_cylinder),
        (2, raycast._dist_sphere),
        (3, raycast._dist_quad),
    )
    for s in range(0, len(points), 1024):
        p = points[s : s + 1024, None, :]
        for kind, fn in fns:
            ids = np.flatnonzero(kinds == kind)
            if not len(ids):
                continue
            d = fn(p, params[ids][None])
            j = d.argmin(axis=1)
            dj = d[np.arange(len(j)), j]
            better = dj < best[s : s + 1024]
            best[s : s + 1024][better] = dj[better]
            cls[s : s + 1024][better] = classes[ids[j[better]]]
    return cls, best
