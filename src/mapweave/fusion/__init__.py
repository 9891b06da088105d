"""Multi-agent fusion: registration between agents, EM voxel association, map exchange.

Modules: :mod:`.registration` (semantic-weighted landmark registration, paper 000 eq. 1-2),
:mod:`.global_registration` (geometry-only FPFH + RANSAC), :mod:`.em_fusion` (paper 004
§IV-C), :mod:`.messages` (versioned, checksummed map messages), :mod:`.cloud` (shared helpers).
"""
