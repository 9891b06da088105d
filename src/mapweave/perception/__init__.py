"""Perception: what the camera adds to the LiDAR.

Modules (import them directly; this package imports nothing at load time):
``projection`` (semantic point cloud, paper 004 eq. (4)), ``segmentation_source`` (pluggable
per-pixel class probabilities), ``preprocess``, ``ocr``, ``detection``, ``fiducials``,
``descriptor`` and ``landmarks`` (semantic landmarks), ``support`` (LiDAR around an image),
``triangulation``, ``text_triangulator`` and ``neighbours`` (text without LiDAR support
placed from camera rays) and ``stage`` (the pipeline's landmark stage).
"""
