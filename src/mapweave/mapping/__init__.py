"""Bayesian semantic voxel maps (paper 004, IV-B): occupancy by eq. (8), classes by eq. (9),
free space by ray casting, submaps anchored at keyframes, versioned .npz files."""

from mapweave.mapping.factory import map_kwargs, submaps_from_config, voxel_map_from_config
from mapweave.mapping.raycast import traverse
from mapweave.mapping.storage import load_map, load_submaps, save_map, save_submaps
from mapweave.mapping.submaps import RenderedMap, SubmapCollection, merge_maps
from mapweave.mapping.voxel_map import SemanticVoxelMap, VoxelQuery

__all__ = [
    "RenderedMap",
    "SemanticVoxelMap",
    "SubmapCollection",
    "VoxelQuery",
    "load_map",
    "load_submaps",
    "map_kwargs",
    "merge_maps",
    "save_map",
    "save_submaps",
    "submaps_from_config",
    "traverse",
    "voxel_map_from_config",
]
