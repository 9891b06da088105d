"""Perception: what the camera adds to the LiDAR.

Modules (import them directly; this package imports nothing at load time):
``projection`` (semantic point cloud, paper 004 eq. (4)), ``segmentation_source`` (pluggable
per-pixel class probabilities) and ``source_registry`` (the sources by name), ``preprocess``,
``ocr``, ``detection``, ``fiducials``, ``detectors`` (the configured ones),
``descriptor`` and ``landmarks`` (semantic landmarks), ``support`` (LiDAR around an image),
``triangulation``, ``text_triangulator`` and ``neighbours`` (text without LiDAR support
placed from camera rays) and ``stage`` (the pipeline's landmark stage).
"""
