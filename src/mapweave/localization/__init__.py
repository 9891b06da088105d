"""Semantic range images and Monte-Carlo localization against a prior map (paper 003 §3.4).

- :mod:`.range_image`: range and label per pixel, nearest point per pixel, by the spherical
  projection of eq. (1) (:mod:`mapweave.perception.range_projection`);
- :mod:`.render`: expected images from a prior map (2.5D grid, ray casting in numba);
- :mod:`.mcl`: MCL over (x, y, yaw) with the observation model of eq. (2);
- :mod:`.relocalization`: periodic relocalization correcting odometry drift;
- :mod:`.prior`: prior maps from labelled point clouds and session folders;
- :mod:`.semantics`: the query scans' labels (the LiDAR segmenter, or ground truth on request);
- :mod:`.sequence` / :mod:`.files`: a scan sequence / a recorded input localized in a map.

A labelled box garage with an analytic 16-beam LiDAR for tests is
:mod:`mapweave.sim.analytic_garage`.
"""
