"""``from_config`` factories: a MappingConfig section -> constructor arguments."""

from __future__ import annotations

from mapweave.mapping.submaps import SubmapCollection
from mapweave.mapping.voxel_map import SemanticVoxelMap

_MAP_FIELDS = (
    "voxel_size",
    "num_classes",
    "p_hit",
    "p_miss",
    "p_min",
    "p_max",
    "max_range",
    "min_range",
    "discretize",
    "max_ray_collisions",
    "semantic_model",
    "point_fusion",
    "semantic_floor",
    "likelihood_eps",
)


def map_kwargs(cfg) -> dict:
    """SemanticVoxelMap arguments of a MappingConfig (or of a MapweaveConfig's ``mapping``)."""
    section = getattr(cfg, "mapping", cfg)
    return {name: getattr(section, name) for name in _MAP_FIELDS}


def voxel_map_from_config(cfg) -> SemanticVoxelMap:
    return SemanticVoxelMap(**map_kwargs(cfg))


def submaps_from_config(cfg) -> SubmapCollection:
    return SubmapCollection(**map_kwargs(cfg))
