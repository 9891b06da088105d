"""Bayesian semantic voxel maps (paper 004, IV-B): occupancy by eq. (8), classes by eq. (9),
free space by ray casting, submaps anchored at keyframes, versioned .npz files.

Importing mapweave sets ``OMP_WAIT_POLICY=PASSIVE`` unless it is already set. Numba's
OpenMP threading layer (libgomp) otherwise lets an idle worker spin for ~300k ``pause``
iterations after every parallel region (a few per scan): on a machine whose cores are busy
with other work the spinning worker takes the core the main thread needs, and 2 threads ran
slower than 1 (KITTI bench at load 5: 514 ms with spinning, 251-326 ms passive, 245 ms with one
thread). libgomp reads the variable once, when it is loaded (numba's first parallel call), so
the package's ``__init__`` sets it before any stage can run parallel code.
"""

from mapweave.mapping.raycast import traverse
from mapweave.mapping.storage import load_map, load_submaps, save_map, save_submaps
from mapweave.mapping.submaps import RenderedMap, SubmapCollection, merge_maps
from mapweave.mapping.voxel_map import SemanticVoxelMap, VoxelMapParams, VoxelQuery, map_kwargs

__all__ = [
    "RenderedMap",
    "SemanticVoxelMap",
    "SubmapCollection",
    "VoxelMapParams",
    "VoxelQuery",
    "load_map",
    "load_submaps",
    "map_kwargs",
    "merge_maps",
    "save_map",
    "save_submaps",
    "traverse",
]
