"""Configuration: nested pydantic sections, one per stage, with defaults.

Sources, later ones win: the defaults below, an optional YAML file (``--config FILE``), then
environment overrides ``MAPWEAVE__<SECTION>__<FIELD>=value`` (values parsed as YAML, so
``MAPWEAVE__IO__MAX_RANGE=80`` gives a float). ``mapweave config dump`` prints the result.

Core algorithms never see these objects: each stage has a ``from_config(cfg)`` factory that
passes plain arguments to its constructor.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from mapweave.errors import ConfigError

ENV_PREFIX = "MAPWEAVE__"

# Mode settings are Literals: pydantic checks them and a wrong value's message lists the
# choices. Modes whose choices a stage's plain-argument constructor also names are declared
# once here and imported by that stage (mapping/voxel_map.py) for its type hints and checks.
# Settings naming an entry of a registry a user can extend (segmentation and point sources,
# simulator scenarios and LiDAR models) stay strings, checked by the registry, which lists
# the names it knows.
SemanticModel = Literal["categorical", "binary"]
"""Eq. (9) as one categorical variable per voxel, or as printed (per-class binary odds)."""
PointFusion = Literal["mean", "product"]
"""Points of one scan in one voxel: one observation (likelihoods averaged), or independent."""

# What a registration needs to be accepted, bounds declared once: the fusion section's pair
# decides for ``mapweave register``, the mission section's for a mission's inter-agent edges.
MinFitness = Annotated[float, Field(ge=0, le=1)]
MinFeatureInliers = Annotated[int, Field(ge=3, le=1_000_000)]


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class IoConfig(Section):
    """Readers: topic choice and point filtering at the boundary."""

    lidar_topic: str | None = Field(None, description="PointCloud2 topic; auto when unambiguous")
    imu_topic: str | None = Field(None, description="Imu topic; auto when unambiguous")
    camera_topic: str | None = Field(None, description="Image topic; auto when unambiguous")
    min_range: float = Field(0.0, ge=0, le=1000, description="drop points nearer than this (m)")
    max_range: float = Field(
        0.0, ge=0, le=10_000, description="drop points farther than this (m); 0 = keep"
    )


class FusionConfig(Section):
    """Registration between agents, EM voxel association, map fusion (000 §3.4, 004 §IV-C).

    Every registration setting of a mission is read here except its acceptance:
    ``min_fitness`` / ``min_feature_inliers`` accept a pairwise registration (``mapweave
    register``), while a mission (``demo``, ``fuse``) accepts its inter-agent keyframe edges by
    :class:`MissionConfig`'s settings of the same names
    (``KeyframeRegistration.from_config(fusion, accept=mission)``).
    """

    min_similarity: float = Field(0.5, ge=-1, le=1, description="landmark cosine to pair")
    match_min_similarity: float = Field(
        0.8, ge=-1, le=1, description="keyframe matching: landmark similarity"
    )
    match_min_shared: int = Field(
        2, ge=1, le=1000, description="keyframe matching: shared landmarks"
    )
    match_max_candidates: int = Field(
        5, ge=1, le=1000, description="candidate partners per keyframe"
    )
    landmark_inlier_m: float = Field(1.0, gt=0, le=100, description="landmark RANSAC inlier (m)")
    ransac_iterations: int = Field(
        500, ge=1, le=10_000_000, description="RANSAC hypotheses (landmark or FPFH)"
    )
    min_landmark_inliers: int = Field(
        3, ge=3, le=100_000, description="landmark inliers needed to accept"
    )
    landmark_solver: Literal["lm", "trf_soft_l1"] = Field(
        "lm",
        description="eq. (1) of paper 000 on the RANSAC inliers: 'lm' Levenberg-Marquardt on "
        "the semantically weighted squares (no robust loss); 'trf_soft_l1' the trust-region "
        "solver with a soft-L1 loss (before issue 24; docs/fusion.md)",
    )
    landmark_pose: Literal["seed", "final"] = Field(
        "seed",
        description="the eq. (1) landmark pose: 'seed' starts the cloud GICP (and the mission's "
        "submap refinement); 'final' is kept as the registration's result, the clouds only "
        "accept it by their fitness (docs/fusion.md)",
    )
    gicp_downsample_m: float = Field(0.25, gt=0, le=100, description="small_gicp downsampling (m)")
    gicp_max_corr_m: float = Field(
        1.0, gt=0, le=100, description="small_gicp max correspondence (m)"
    )
    fitness_distance_m: float = Field(
        0.5, gt=0, le=100, description="NN distance counted as inlier (m)"
    )
    min_fitness: MinFitness = Field(0.3, description="inlier ratio needed to accept")
    max_rmse_m: float = Field(0.3, gt=0, le=100, description="inlier RMSE allowed to accept (m)")
    fpfh_voxel_m: float = Field(
        0.75, gt=0, le=100, description="voxel size for FPFH global registration"
    )
    min_feature_inliers: MinFeatureInliers = Field(
        30, description="FPFH RANSAC inliers needed to accept"
    )
    em_radius_m: float = Field(0.3, gt=0, le=100, description="EM candidate search radius (m)")
    em_sigma_m: float = Field(0.1, gt=0, le=100, description="EM position sigma (m)")
    em_sigma_occ: float = Field(0.3, gt=0, le=100, description="EM occupancy sigma")
    em_label_penalty: float = Field(1.0, ge=0, le=1e6, description="EM cost of a label mismatch")
    em_iterations: int = Field(3, ge=0, le=1000, description="EM alignment refinement iterations")
    em_association: Literal["cell", "em"] = Field(
        "cell",
        description="EM fusion pairs: 'cell' fuses an incoming voxel with the global voxel of "
        "its own lattice cell; 'em' with the argmin of eq. (14) of paper 004 among the voxels "
        "within em_radius_m (a free own cell is 'no match' at cost (em_radius_m/em_sigma_m)^2); "
        "either way, unpaired voxels are added, none dropped (docs/fusion.md)",
    )
    em_align: bool = Field(
        True,
        description="EM fusion: the rigid alignment correction step before association "
        "(em_iterations hard-EM Umeyama steps; not in paper 004, docs/fusion.md)",
    )
    class_fusion: Literal["model", "categorical", "binary"] = Field(
        "model",
        description="EM fusion, eq. (19) of paper 004: 'model' fuses class probabilities in the "
        "local maps' class model (mapping.semantic_model: categorical = normalised product, "
        "binary = per-class odds as printed); 'categorical' / 'binary' force one (mixing "
        "models is what the code did before issue 24; docs/fusion.md)",
    )
    top_k_classes: int = Field(3, ge=1, le=1000, description="classes kept per voxel in messages")
    seed: int = Field(0, ge=0, le=2**32 - 1, description="random seed for RANSAC")


class GraphConfig(Section):
    """Multi-agent pose graph (gtsam) with robust loop and inter-agent edges."""

    odom_sigma_m: float = Field(0.05, gt=0, le=1000, description="odometry translation sigma (m)")
    odom_sigma_rad: float = Field(0.005, gt=0, le=10, description="odometry rotation sigma (rad)")
    odom_noise: Literal["fixed", "diagnostics"] = Field(
        "diagnostics",
        description="odometry edge noise: the fixed odom_sigma_* for every edge, or (sessions "
        "with diagnostics) odom_constrained_sigma_* inflated along the weak axis of the scans "
        "the odometry flagged degenerate",
    )
    odom_constrained_sigma_m: float = Field(
        0.01, gt=0, le=1000, description="diagnostics mode: odometry translation sigma per edge (m)"
    )
    odom_constrained_sigma_rad: float = Field(
        0.001, gt=0, le=10, description="diagnostics mode: odometry rotation sigma per edge (rad)"
    )
    odom_degenerate_sigma_m: float = Field(
        0.005,
        gt=0,
        le=1000,
        description="random-walk sigma per degenerate scan along its weak axis (m)",
    )
    loop_sigma_m: float = Field(
        0.1, gt=0, le=1000, description="loop / inter-agent translation sigma (m)"
    )
    loop_sigma_rad: float = Field(
        0.01, gt=0, le=10, description="loop / inter-agent rotation sigma (rad)"
    )
    robust: Literal["none", "huber", "cauchy", "gnc"] = Field("cauchy", description="robust kernel")
    robust_k: float = Field(1.0, gt=0, le=1000, description="robust kernel width (whitened units)")
    max_iterations: int = Field(100, ge=1, le=100_000, description="Levenberg-Marquardt iterations")


class PreprocessConfig(Section):
    """Image preprocessing before OCR and detection (paper 000 §3.2)."""

    equalize: Literal["none", "clahe", "global"] = Field(
        "clahe",
        description="histogram equalisation of the LAB L channel",
    )
    clahe_clip: float = Field(2.0, gt=0, le=1000, description="CLAHE contrast clip limit")
    clahe_tiles: int = Field(8, ge=1, le=256, description="CLAHE tiles per image side")
    blur_sigma: float = Field(
        0.0, ge=0, le=100, description="Gaussian smoothing sigma (px); 0 = off"
    )


class OcrConfig(Section):
    """Text recognition: engine, confidence threshold."""

    engine: Literal["rapidocr", "tesseract"] = Field("rapidocr", description="OCR engine")
    min_confidence: float = Field(0.6, ge=0, le=1, description="keep text read above this")
    script: Literal["latin", "any"] = Field(
        "latin", description="keep lines in this script (latin | any)"
    )
    box_threshold: float = Field(0.5, ge=0, le=1, description="text-detector box score threshold")
    threads: int = Field(2, ge=1, le=256, description="inference threads")
    det_min_side: int = Field(
        736, ge=32, le=16_384, description="text detector upsamples to this short side"
    )
    tesseract_lang: str = Field("eng", description="Tesseract language(s), e.g. eng+fra")


class DetectorConfig(Section):
    """Object detection: a user ONNX (YOLO-style) model and/or fiducial markers."""

    model: str | None = Field(None, description="ONNX model file; None = no object detector")
    classes: str | None = Field(None, description="class names file (.txt or .yaml)")
    layout: Literal["auto", "v5", "v8"] = Field("auto", description="YOLO output layout")
    input_size: int = Field(
        640, ge=32, le=16_384, description="letterbox size when the model is dynamic"
    )
    min_score: float = Field(0.5, ge=0, le=1, description="keep detections above this")
    nms_iou: float = Field(0.45, gt=0, le=1, description="class-wise NMS IoU threshold")
    threads: int = Field(2, ge=1, le=256, description="inference threads")
    fiducials: str | None = Field(
        None, description="ArUco/AprilTag dictionary name, e.g. DICT_APRILTAG_36h11; None = off"
    )


class TriangulationConfig(Section):
    """Text lines without LiDAR support placed from the rays of several keyframes."""

    enabled: bool = Field(True, description="triangulate text that no LiDAR return supports")
    min_parallax_deg: float = Field(3.0, gt=0, le=180, description="largest ray angle needed (deg)")
    max_residual_px: float = Field(
        3.0, gt=0, le=10_000, description="reprojection residual per view (px)"
    )
    min_depth: float = Field(
        1.0, ge=0, le=1000, description="nearest accepted depth in each camera (m)"
    )
    max_depth: float = Field(30.0, gt=0, le=100_000, description="farthest accepted depth (m)")
    max_size_ratio: float = Field(
        1.5,
        ge=1,
        le=100,
        description="text heights implied by box height x depth may differ this much",
    )
    attach_distance: float = Field(
        0.5, ge=0, le=100, description="rays this close to a LiDAR landmark of the text join it (m)"
    )
    confidence_scale: float = Field(
        0.5, gt=0, le=1, description="a triangulated landmark's confidence = OCR mean x this"
    )
    neighbour_offsets: list[Annotated[float, Field(ge=-60, le=60)]] = Field(
        [0.5, 1.0], description="crops of the frames this long before a keyframe are read (s)"
    )
    crop_scale: float = Field(2.0, ge=1, le=16, description="crops are upsampled this much for OCR")


class LandmarksConfig(Section):
    """Semantic landmarks from images: preprocessing, OCR, detection, 3D position, merging."""

    preprocess: PreprocessConfig = PreprocessConfig()
    ocr: OcrConfig = OcrConfig()
    detector: DetectorConfig = DetectorConfig()
    text_dim: int = Field(256, ge=16, le=1_048_576, description="descriptor bins for text n-grams")
    class_dim: int = Field(64, ge=4, le=1_048_576, description="descriptor bins for the class")
    depth_gap: float = Field(
        0.6, gt=0, le=100, description="depth gap separating clusters in a box (m)"
    )
    min_points: int = Field(
        3, ge=1, le=10_000_000, description="LiDAR points a depth cluster needs"
    )
    min_fraction: float = Field(
        0.25, ge=0, le=1, description="... and this share of the box's points (thin occluders)"
    )
    box_shrink: float = Field(0.1, ge=0, lt=0.5, description="box margin ignored on each side")
    text_border_px: float = Field(
        2.0,
        ge=-10_000,
        le=10_000,
        description="drop text lines this close to the image border (cut signs); <0 = keep",
    )
    text_min_confidence: float = Field(
        0.8, ge=0, le=1, description="OCR confidence a text line needs to become a landmark"
    )
    merge_similarity: float = Field(0.8, ge=-1, le=1, description="descriptor cosine to merge")
    merge_distance: float = Field(1.5, gt=0, le=1000, description="distance to merge sightings (m)")
    merge_fragments: bool = Field(
        True, description="a text read partly ('OKS') joins the nearby full reading ('BOOKS')"
    )
    support_before: float = Field(
        2.0,
        ge=0,
        le=3600,
        description="LiDAR scans this long before a keyframe image place its boxes (s)",
    )
    support_after: float = Field(
        6.0, ge=0, le=3600, description="... and this long after it (placement waits for them) (s)"
    )
    support_voxel: float = Field(
        0.1,
        ge=0,
        le=100,
        description="buffered points count once per voxel of this size (m); 0 = all",
    )
    occluder_margin: float = Field(
        0.5,
        ge=-1000,
        le=1000,
        description="drop text with a nearer object within this many box heights; <0 = keep",
    )
    facade_fallback: bool = Field(
        False, description="house numbers without LiDAR returns are placed on the wall around"
    )
    triangulation: TriangulationConfig = TriangulationConfig()


class SyncConfig(Section):
    """Temporal alignment of LiDAR/IMU/camera and keyframe selection (mapweave.sync)."""

    camera_tolerance: float = Field(
        0.05, ge=0, le=60, description="max |camera - scan mid-time| (s)"
    )
    imu_wait: float = Field(0.05, ge=0, le=60, description="wait this long past a scan for IMU (s)")
    max_imu_gap: float = Field(0.05, gt=0, le=3600, description="IMU hole reported as a gap (s)")
    max_scan_gap: float = Field(
        0.5, gt=0, le=86_400, description="pause between scans reported (s)"
    )
    expect_imu: bool = Field(True, description="warn when scans come without IMU")
    keyframe_distance: float = Field(
        5.0, ge=0, le=100_000, description="new keyframe after this (m); 0 off"
    )
    keyframe_rotation_deg: float = Field(
        30.0, ge=0, le=360, description="... or this turn (deg); 0 off"
    )
    keyframe_interval: float = Field(
        0.0, ge=0, le=86_400, description="... or this time (s); 0 off"
    )


class OdometryConfig(Section):
    """LiDAR(-inertial) odometry (mapweave.odometry): ESKF + small_gicp VGICP local map."""

    use_imu: bool = Field(True, description="fuse IMU when present; false = LiDAR-only")
    min_range: float = Field(1.0, ge=0, le=1000, description="drop points nearer than this (m)")
    max_range: float = Field(
        100.0, gt=0, le=10_000, description="drop points farther than this (m)"
    )
    downsample: float = Field(0.5, gt=0, le=100, description="scan voxel downsampling (m)")
    map_voxel: float = Field(0.5, gt=0, le=100, description="local-map VGICP voxel size (m)")
    coarse_factor: float = Field(
        3.0, ge=1, le=100, description="coarse-stage voxel = map_voxel * this"
    )
    map_horizon: int = Field(
        30, ge=1, le=10_000_000, description="frames a voxel survives unseen (LRU)"
    )
    max_iterations: int = Field(5, ge=1, le=1000, description="iterated-EKF iterations per frame")
    max_correspondence: float = Field(
        1.0, gt=0, le=1000, description="VGICP max correspondence (m)"
    )
    lidar_info_scale: float = Field(1.0, gt=0, le=1e6, description="scale on the VGICP Hessian")
    degeneracy_ratio: float = Field(
        0.01,
        gt=0,
        le=1,
        description="min/max Hessian eigenvalue below "
        "this (per translation/rotation block) = degenerate",
    )
    registration_cost: Literal["gicp", "plane"] = Field(
        "gicp",
        description="the filter update's LiDAR cost: small_gicp's VGICP, or point-to-plane on "
        "the local map's voxel normals (FAST-LIO2-like; no in-plane terms, see "
        "mapweave.odometry.plane_cost for when each is better)",
    )
    gyro_noise: float = Field(2e-3, gt=0, le=1000, description="gyro white noise (rad/s/sqrt(Hz))")
    accel_noise: float = Field(
        2e-2, gt=0, le=1000, description="accel white noise (m/s^2/sqrt(Hz))"
    )
    gyro_bias_walk: float = Field(1e-4, gt=0, le=1000, description="gyro bias random walk")
    accel_bias_walk: float = Field(1e-3, gt=0, le=1000, description="accel bias random walk")
    gravity: float = Field(9.81, gt=0, le=100, description="gravity magnitude (m/s^2)")
    cv_trans_sigma: float = Field(
        1.0,
        gt=0,
        le=1000,
        description="LiDAR-only: motion-model translation sigma per second (m/s)",
    )
    cv_rot_sigma: float = Field(0.5, gt=0, le=100, description="LiDAR-only: rotation sigma (rad/s)")
    max_frame_gap: float = Field(
        1.0, gt=0, le=86_400, description="longer pauses reset the motion prior"
    )
    T_imu_lidar: list[Annotated[float, Field(ge=-1e4, le=1e4)]] | None = Field(
        None,
        min_length=16,
        max_length=16,
        description="16 row-major values; None = identity (or from the input's calibration)",
    )
    threads: int = Field(1, ge=1, le=256, description="small_gicp threads")
    recovery: bool = Field(
        True,
        description="search a failed registration again from other initial guesses "
        "(docs/odometry.md); false = detect and record only",
    )
    fail_relative: float = Field(
        0.8,
        gt=0,
        le=1,
        description="a scan fails when its fitness (fraction of points with a map "
        "correspondence) is under this x the median of the last accepted scans",
    )
    fail_min_fitness: float = Field(
        0.3, ge=0, le=1, description="... or under this fitness (the first scans)"
    )
    recovery_yaw_step_deg: float = Field(
        20.0, gt=0, le=180, description="recovery: yaw search step around the prediction (deg)"
    )
    recovery_yaw_max_deg: float = Field(
        100.0, ge=0, le=180, description="recovery: yaw search range each side (deg)"
    )
    recovery_tilt_deg: list[Annotated[float, Field(gt=0, le=90)]] = Field(
        [20.0, 40.0],
        max_length=10,
        description="recovery: pitch and roll offsets tried each side (deg; [] = none)",
    )
    recovery_global: bool = Field(
        True,
        description="recovery: FPFH + RANSAC against the local map when no guess passes",
    )


class ProjectionConfig(Section):
    """Semantic point cloud (mapweave.perception.projection): points -> image labels."""

    zbuffer_cell: int = Field(4, ge=1, le=1024, description="z-buffer cell size (pixels)")
    zbuffer_neighbourhood: int = Field(
        1,
        ge=0,
        le=64,
        description="cells each side a point's depth is compared against (0 = own cell only)",
    )
    depth_tolerance: float = Field(
        0.05,
        ge=0,
        le=10,
        description="visible if depth <= nearest * (1 + this) + depth_tolerance_abs",
    )
    depth_tolerance_abs: float = Field(0.2, ge=0, le=1000, description="absolute depth slack (m)")
    min_depth: float = Field(
        0.1, gt=0, le=1000, description="ignore points nearer to the camera (m)"
    )


class SegmentationConfig(Section):
    """Camera segmentation source. Default 'onnx' with model 'auto': the shipped image
    segmenter of the scene's label set (mapweave.perception.image_segmenter; urban for
    cityscapes19, garage for garage8). 'labels' = the simulator's ground-truth label images
    through a confusion model (an oracle: outputs say so, metrics.semantics)."""

    source: str = Field("onnx", description="onnx | labels (ground truth: simulator only)")
    error_rate: float = Field(0.0, ge=0, le=1, description="labels: pixels given a wrong class")
    confidence: float = Field(0.7, gt=0, le=1, description="labels: probability on the class")
    seed: int = Field(0, ge=0, le=2**32 - 1, description="labels: noise seed")
    model: str | None = Field(
        "auto",
        description="onnx: auto (the shipped model of the scene's label set: "
        "point_segmentation.label_map, else the simulator's files beside the input, else "
        "cityscapes19), a shipped model (urban, garage) or an .onnx path; None = auto",
    )
    label_map: str | None = Field(
        None, description="onnx: class name per output channel (text or YAML file)"
    )
    threads: int = Field(2, ge=1, le=256, description="onnx: onnxruntime threads")


class PointSegmentationConfig(Section):
    """LiDAR point segmentation (mapweave.perception.point_segmenter): scans -> (N, C)."""

    source: str = Field(
        "onnx",
        description="onnx (default: the shipped model that fits the scan, model auto) | none | "
        "labels (ground truth: the scans' label field or the simulator's labels.npz through a "
        "confusion model)",
    )
    model: str = Field(
        "auto",
        description="onnx: auto (the shipped model that fits the input's LiDAR and label "
        "set), a shipped model's name (garage, urban, ...) or an .onnx path",
    )
    label_map: str | None = Field(
        None,
        description="the scene's label set, checked against the models' (labels: the set "
        "whose valid ids are the classes); None = from the input, else cityscapes19",
    )
    threads: int = Field(2, ge=1, le=256, description="onnxruntime threads")
    error_rate: float = Field(0.0, ge=0, le=1, description="labels: points given a wrong class")
    confidence: float = Field(0.7, gt=0, le=1, description="labels: probability on the class")
    seed: int = Field(0, ge=0, le=2**32 - 1, description="labels: noise seed")


class MappingConfig(Section):
    """Semantic voxel submaps (mapweave.mapping): eq. (8) occupancy, eq. (9) classes."""

    voxel_size: float = Field(0.2, ge=0.01, le=10, description="voxel edge (m)")
    num_classes: int = Field(19, ge=1, le=1024, description="classes per voxel")
    p_hit: float = Field(0.7, gt=0.5, lt=1, description="occupancy of a hit")
    p_miss: float = Field(0.4, gt=0, lt=0.5, description="occupancy of a pass-through")
    p_min: float = Field(0.12, gt=0, lt=0.5, description="occupancy clamp, low")
    p_max: float = Field(0.97, gt=0.5, lt=1, description="occupancy clamp, high")
    max_range: float = Field(
        50.0, ge=0, le=10_000, description="rays truncated here (m); 0 = unlimited"
    )
    min_range: float = Field(0.0, ge=0, le=1000, description="points nearer are ignored (m)")
    discretize: bool = Field(False, description="one ray per end voxel (approximate, faster)")
    max_ray_collisions: int = Field(
        0,
        ge=0,
        le=10_000_000,
        description="stop a ray after this many voxels "
        "already freed in the scan (approximate); 0 = exact",
    )
    semantic_model: SemanticModel = Field(
        "categorical", description="categorical | binary (eq. 9 as printed, per-class odds)"
    )
    point_fusion: PointFusion = Field(
        "mean", description="points of a scan in one voxel: mean | product"
    )
    semantic_floor: float = Field(20.0, gt=0, le=31, description="class log-probability clamp")
    likelihood_eps: float = Field(1e-3, gt=0, lt=0.5, description="class likelihood floor")
    semantic_view_angle_deg: float = Field(
        5.0,
        ge=0,
        le=180,
        description="eq. 9 evidence of a voxel weighted by the angle (deg) between its last "
        "viewpoint and this one, over this (repeated views count less; docs/fusion.md); 0 = off",
    )
    projection: ProjectionConfig = ProjectionConfig()
    segmentation: SegmentationConfig = SegmentationConfig()


class MissionConfig(Section):
    """Multi-agent mission: which keyframe pairs to register, ground-truth overlap radius.

    ``min_feature_inliers`` / ``min_fitness`` decide which inter-agent keyframe registrations
    become edges, in place of the fusion section's pair (which accepts ``mapweave register``):
    single scans overlap less than the clouds of a pairwise registration, so fewer FPFH inliers
    (8, not 30) but a better fit (0.45, not 0.3) are asked. Everything else about the
    registration is the fusion section's.
    """

    landmark_range_m: float = Field(
        25.0, gt=0, le=100_000, description="landmarks seen from a keyframe (m)"
    )
    place_candidates: int = Field(
        2, ge=0, le=1000, description="place-descriptor partners per keyframe"
    )
    place_min_similarity: float = Field(
        0.0,
        ge=-1,
        le=1,
        description="place similarity (mean of the descriptor parts' cosines, 0-1) to pair; "
        "0 = rank only (docs/fusion.md 'Candidate pairs')",
    )
    place_gate: Literal["all", "without_landmarks", "none"] = Field(
        "all",
        description="keyframes paired by place descriptor: all, those without landmarks, "
        "none (paper 000 §3.4: semantic pairs only)",
    )
    max_registrations: int = Field(
        24, ge=1, le=10_000_000, description="registrations per agent pair"
    )
    overlap_m: float = Field(
        15.0, gt=0, le=100_000, description="true overlap: keyframes this close (m)"
    )
    min_feature_inliers: MinFeatureInliers = Field(
        8, description="inter-agent FPFH inliers to accept"
    )
    min_fitness: MinFitness = Field(0.45, description="inter-agent cloud fitness to accept")
    submap_neighbours: int = Field(
        1, ge=0, le=1000, description="keyframes each side merged to refine an edge on (0 = off)"
    )
    verify_agree_m: float = Field(
        0.1, gt=0, le=1000, description="verified: a second edge agreeing within this (m)"
    )
    verify_agree_deg: float = Field(
        1.0, gt=0, le=180, description="verified: a second edge agreeing within this (deg)"
    )
    verify_min_fitness: float = Field(
        0.8, ge=0, le=1, description="verified alone: fitness at least this (docs/fusion.md)"
    )
    verify_min_inliers: int = Field(
        30, ge=0, le=10_000_000, description="verified alone: feature inliers at least this"
    )
    refined_sigma_m: float = Field(0.02, gt=0, le=1000, description="submap-refined edge sigma (m)")
    refined_sigma_rad: float = Field(
        0.002, gt=0, le=10, description="submap-refined edge sigma (rad)"
    )


class SimConfig(Section):
    """Simulator (mapweave.sim): scenario, agents, sensors, IMU noise (Kalibr units)."""

    scenario: str = Field("urban-canyon", description="urban-canyon | sparse | garage")
    agents: int = Field(3, ge=1, le=64, description="number of agents")
    seed: int = Field(0, ge=0, le=2**32 - 1, description="world and noise seed")
    duration: float = Field(60.0, ge=0.2, le=86_400, description="seconds per agent")
    lidar: str | None = Field(
        None, description="vlp16 | hdl64 | os1-64 | mid360; None = the scenario's default"
    )
    camera_width: int = Field(512, ge=16, le=8192, description="image width (px)")
    camera_height: int = Field(384, ge=16, le=8192, description="image height (px)")
    camera_hfov_deg: float = Field(80.0, gt=10, lt=170, description="horizontal field of view")
    camera_rate: float = Field(10.0, gt=0, le=1000, description="frames per second (<= LiDAR rate)")
    camera_offset: float = Field(0.023, ge=0, lt=0.1, description="camera stamp - sweep stamp")
    imu_rate: float = Field(200.0, gt=0, le=100_000, description="IMU samples per second")
    imu_gyro_noise: float = Field(2.0e-4, ge=0, le=10, description="rad/s/sqrt(Hz)")
    imu_accel_noise: float = Field(2.0e-3, ge=0, le=100, description="m/s^2/sqrt(Hz)")
    imu_gyro_bias_walk: float = Field(2.0e-5, ge=0, le=10, description="rad/s^2/sqrt(Hz)")
    imu_accel_bias_walk: float = Field(3.0e-4, ge=0, le=100, description="m/s^3/sqrt(Hz)")
    imu_gyro_bias_init: float = Field(2.0e-3, ge=0, le=10, description="initial gyro bias sigma")
    imu_accel_bias_init: float = Field(2.0e-2, ge=0, le=100, description="initial accel bias sigma")
    workers: int = Field(
        0,
        ge=0,
        le=1024,
        description="processes running agents in parallel; 0 = one "
        "per agent, at most 2 per CPU core",
    )


class LocalizationConfig(Section):
    """Semantic range-image Monte-Carlo localization and periodic relocalization (paper 003)."""

    mode: Literal["semantic", "range", "labels"] = Field(
        "semantic",
        description="observation model: semantic (labels + range_weight x range), range only, "
        "or labels (paper 003 eq. 2 as printed: label images only, mean over every compared "
        "pixel; docs/localization.md)",
    )
    rows: int = Field(16, ge=1, le=4096, description="range-image rows (beams)")
    cols: int = Field(1800, ge=8, le=1_000_000, description="range-image columns")
    fov_up_deg: float = Field(
        15.0, ge=-90, le=90, description="upper edge of the vertical FOV (deg)"
    )
    fov_down_deg: float = Field(
        -15.0, ge=-90, le=90, description="lower edge of the vertical FOV (deg)"
    )
    sensor_height: float = Field(
        0.45, ge=-1000, le=1000, description="LiDAR height above the map frame (m)"
    )
    particles: int = Field(
        10000, ge=10, le=100_000_000, description="particles for global localization"
    )
    min_particles: int = Field(
        1000, ge=10, le=100_000_000, description="fewest particles KLD sampling keeps"
    )
    sample_columns: int = Field(
        32, ge=1, le=1_000_000, description="image columns compared per scan"
    )
    row_step: int = Field(2, ge=1, le=4096, description="compare every n-th row")
    coarse_columns: int = Field(
        6, ge=1, le=1_000_000, description="columns compared while particles are many"
    )
    coarse_row_step: int = Field(1, ge=1, le=4096, description="row step while particles are many")
    coarse_above: int = Field(
        2000, ge=1, le=100_000_000, description="coarse pixels above this many particles"
    )
    coarse_cell: int = Field(
        2, ge=1, le=1024, description="map cells merged per side for the coarse pixels (1 = none)"
    )
    max_range: float = Field(30.0, gt=0, le=10_000, description="ranges compared up to this (m)")
    range_clip: float = Field(
        1.0, gt=0, le=1000, description="range difference clipped at this (m)"
    )
    range_weight: float = Field(
        1.0, ge=0, le=1e6, description="weight of the range term in semantic mode"
    )
    label_scale: float = Field(
        0.0, ge=0, le=1e6, description="0: label mismatch; >0: |index diff| / this"
    )
    labelset: str | None = Field(
        None,
        description="label set of the map's and scans' labels (built-in name or YAML path); "
        "None: the input's own (a SemanticKITTI folder: semantickitti raw ids), else garage8",
    )
    ignore_labels: list[Annotated[int, Field(ge=0, le=2**32 - 1)]] | None = Field(
        None,
        description="observed labels not compared; None: the label set's noise/unlabelled "
        "classes (garage8 7, cityscapes19 255, semantickitti raw 0 1 52 99)",
    )
    sigma: float = Field(0.05, gt=0, le=1e6, description="likelihood exp(-d / sigma)")
    labels_sigma: float = Field(
        0.01,
        gt=0,
        le=1e6,
        description="sigma of mode labels (its d has no range term and averages over empty "
        "pixels too, so it is smaller; docs/localization.md)",
    )
    motion_noise: list[Annotated[float, Field(ge=0, le=10)]] = Field(
        [0.05, 0.05, 0.02, 0.005],
        min_length=4,
        max_length=4,
        description="trans/m, rot/rad, trans floor m, rot floor rad",
    )
    ess_threshold: float = Field(0.5, gt=0, le=1, description="resample below this ESS fraction")
    min_ess: float = Field(
        250.0, gt=0, le=100_000_000, description="temper a scan's likelihood below this ESS"
    )
    kld_epsilon: float = Field(0.05, gt=0, le=1, description="KLD sampling error bound")
    roughen: float = Field(
        0.2, ge=0, le=100, description="roughening jitter after resampling (Gordon)"
    )
    converge_xy: float = Field(
        0.2, gt=0, le=10_000, description="converged: position spread below (m)"
    )
    converge_yaw_deg: float = Field(1.5, gt=0, le=180, description="... and yaw spread below (deg)")
    converge_updates: int = Field(
        2, ge=1, le=1_000_000, description="... for this many scans in a row"
    )
    grid_cell: float = Field(0.25, gt=0, le=100, description="prior-map grid cell (m)")
    grid_dz: float = Field(0.1, gt=0, le=100, description="prior-map height level (m)")
    relocalize_period: float = Field(
        10.0, gt=0, le=86_400, description="back-end relocalization period (s)"
    )
    scans_per_fix: int = Field(3, ge=1, le=10_000, description="scans a relocalization uses")
    tracking_particles: int = Field(
        1000, ge=10, le=100_000_000, description="particles of a relocalization"
    )
    relocalize_search: Literal["local", "global"] = Field(
        "local",
        description="each relocalization: 'local' tracking MCL around the corrected pose "
        "(scans_per_fix scans, tracking_particles); 'global' search over the whole map "
        "(paper 003 Table 7, `particles`, up to relocalize_global_scans scans; "
        "docs/localization.md)",
    )
    relocalize_global_scans: int = Field(
        30, ge=1, le=1_000_000, description="most scans a global relocalization may use"
    )
    seed: int = Field(0, ge=0, le=2**32 - 1, description="random seed")


class PipelineConfig(Section):
    """One agent end to end (mapweave.pipeline.agent.AgentPipeline, ``mapweave map``)."""

    perception: bool = Field(
        True,
        description="landmarks (OCR, detectors) on keyframe images "
        "when the input has a calibrated camera",
    )
    every_frame: bool = Field(
        False, description="integrate every scan into the submaps (default: keyframe scans only)"
    )
    label_every: int = Field(
        0,
        ge=0,
        le=1_000_000,
        description="N > 0: every N-th scan that is not integrated still adds its class "
        "evidence to the voxels its keyframe's submap holds (no occupancy update); 0 = off",
    )


class MapweaveConfig(Section):
    """The whole configuration. Stages add their section here as they arrive."""

    io: IoConfig = IoConfig()
    fusion: FusionConfig = FusionConfig()
    graph: GraphConfig = GraphConfig()
    landmarks: LandmarksConfig = LandmarksConfig()
    sync: SyncConfig = SyncConfig()
    odometry: OdometryConfig = OdometryConfig()
    localization: LocalizationConfig = LocalizationConfig()
    mapping: MappingConfig = MappingConfig()
    point_segmentation: PointSegmentationConfig = PointSegmentationConfig()
    sim: SimConfig = SimConfig()
    mission: MissionConfig = MissionConfig()
    pipeline: PipelineConfig = PipelineConfig()


def _deep_update(base: dict, update: Mapping) -> dict:
    for k, v in update.items():
        if isinstance(v, Mapping) and isinstance(base.get(k), dict):
            _deep_update(base[k], v)
        else:
            base[k] = v
    return base


def env_overrides(environ: Mapping[str, str] | None = None) -> dict:
    """Nested dict of ``MAPWEAVE__SECTION__FIELD`` variables (keys lower-cased)."""
    import yaml

    environ = os.environ if environ is None else environ
    out: dict[str, Any] = {}
    for key, raw in environ.items():
        if not key.startswith(ENV_PREFIX):
            continue
        parts = [p.lower() for p in key[len(ENV_PREFIX) :].split("__") if p]
        if not parts:
            continue
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            value = raw
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return out


def load_config(
    path: str | Path | None = None,
    overrides: Mapping | None = None,
    environ: Mapping[str, str] | None = None,
) -> MapweaveConfig:
    """Defaults, then the YAML file at ``path``, then ``overrides``, then the environment."""
    import yaml

    data: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        from mapweave.io.textfile import read_text

        try:
            loaded = yaml.safe_load(read_text(path, what="configuration file")) or {}
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: not valid YAML ({e})") from None
        if not isinstance(loaded, dict):
            raise ConfigError(f"{path}: expected a mapping of sections at the top level")
        _deep_update(data, loaded)
    if overrides:
        _deep_update(data, overrides)
    env = env_overrides(environ)
    _deep_update(data, env)
    try:
        return MapweaveConfig.model_validate(data)
    except ValidationError as e:
        where = f"{path}: " if path else ""
        msgs = "; ".join(_describe(err, env) for err in e.errors())
        raise ConfigError(f"{where}invalid configuration: {msgs}") from None


def check_settings(section: str, **values) -> None:
    """Command-line values of ``section``'s settings (None = not given) checked against the
    same bounds as the configuration: ConfigError naming ``section.field``, the value and the
    allowed range (``simulate --duration nan``)."""
    model = MapweaveConfig.model_fields[section].annotation
    try:
        model.model_validate({k: v for k, v in values.items() if v is not None})
    except ValidationError as e:
        errors = [{**err, "loc": (section, *err["loc"])} for err in e.errors()]
        msgs = "; ".join(_describe(x, {}) for x in errors)
        raise ConfigError(f"invalid option: {msgs}") from None


def _describe(err: dict, env: Mapping) -> str:
    """One validation error as ``setting = value (from ENV_VAR): what is wrong; allowed RANGE``
    (the variable named when the environment set the value)."""
    loc = [str(p) for p in err["loc"]]
    node: Any = env
    for p in loc:
        node = node.get(p, _MISSING) if isinstance(node, Mapping) else _MISSING
    text = ".".join(loc)
    value = err.get("input", _MISSING)
    if value is not _MISSING and not isinstance(value, Mapping):
        text += f" = {value}" if isinstance(value, str) and value.strip() else f" = {value!r}"
    if node is not _MISSING:
        text += f" (from {ENV_PREFIX}{'__'.join(p.upper() for p in loc)})"
    text += f": {err['msg']}"
    allowed = allowed_range(loc)
    return text + (f"; allowed {allowed}" if allowed else "")


_MISSING = object()


def allowed_range(loc: list[str]) -> str | None:
    """The documented range of the setting at ``loc`` (``['mapping', 'voxel_size']``), as
    ``[0.01, 10]`` / ``(0, 100]``, with its unit when the description gives one; None when the
    setting is not a bounded number."""
    import annotated_types as at

    model: type[BaseModel] = MapweaveConfig
    field = None
    for p in loc:
        field = model.model_fields.get(p) if model is not None else None
        if field is None:
            return None
        ann = field.annotation
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    lo = hi = None
    for m in field.metadata:
        if isinstance(m, at.Gt):
            lo = f"({_num(m.gt)}"
        elif isinstance(m, at.Ge):
            lo = f"[{_num(m.ge)}"
        elif isinstance(m, at.Lt):
            hi = f"{_num(m.lt)})"
        elif isinstance(m, at.Le):
            hi = f"{_num(m.le)}]"
    if lo is None and hi is None:
        return None
    unit = _unit(field.description or "")
    return f"{lo or '(-inf'}, {hi or 'inf)'}" + (f" {unit}" if unit else "")


def _num(v: float) -> str:
    """A bound as a plain number: 10, 0.01, 4294967295."""
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


def _unit(description: str) -> str | None:
    """The unit a field description ends with, e.g. ``(m)`` -> ``m``."""
    import re

    m = re.search(r"\(([a-zA-Z/^0-9.()]+)\)\s*$", description)
    return m.group(1) if m and m.group(1) in _UNITS else None


_UNITS = {"m", "s", "deg", "rad", "px", "m/s", "rad/s", "m/s^2", "pixels"}


def dump_config(cfg: MapweaveConfig) -> str:
    """The effective configuration as YAML (what a session folder stores)."""
    import yaml

    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
