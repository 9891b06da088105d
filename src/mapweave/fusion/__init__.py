"""Multi-agent fusion: which keyframes to register, registration, EM voxel fusion, exchange.

Modules: :mod:`.keyframe_matching` (semantic candidate pairs, paper 000 §3.4),
:mod:`.registration` (semantic-weighted landmark registration, eq. 1-2),
:mod:`.global_registration` (geometry-only FPFH + consistency pruning + RANSAC + GICP),
:mod:`.keyframe_registration` (semantic first, geometry as fallback), :mod:`.em_fusion`
(EM voxel association and Bayesian fusion, paper 004 §IV-C), :mod:`.landmarks` (landmark
merge, eq. 3-4), :mod:`.messages` (versioned, checksummed map messages and a receiver);
helpers: :mod:`.cloud`, :mod:`.fpfh`, :mod:`.robust`, :mod:`.lattice`.
"""
