"""Bayesian semantic voxel maps (paper 004 IV-B): occupancy eq. (8), classes eq. (9), submaps."""

from mapweave.mapping.voxel_map import SemanticVoxelMap, VoxelQuery

__all__ = ["SemanticVoxelMap", "VoxelQuery"]
