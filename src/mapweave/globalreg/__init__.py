"""Geometry-only global registration shared by the stages: FPFH features (:mod:`.fpfh`),
RANSAC and pairwise-consistency pruning (:mod:`.robust`), and the coarse alignment built from
them (:mod:`.coarse`). Arrays in, arrays out; used by the odometry's recovery and by fusion's
keyframe registration (:mod:`mapweave.fusion.global_registration`)."""
