"""``mapweave map INPUT --out SESSION``: one agent's semantic map as a session folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mapweave.commands.odometry import (
    CameraTopic,
    ImuTopic,
    LidarTopic,
    MaxFrames,
    MetadataFile,
    NoImu,
    PosesFile,
    Rate,
)


def register(app: typer.Typer) -> None:
    app.command("map")(map_command)


def map_command(
    input: Annotated[Path, typer.Argument(help="Bag, .mcap, KITTI sequence, PCD/PLY folder.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Session folder to write.")],
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace an existing session folder.")
    ] = False,
    every_frame: Annotated[
        bool,
        typer.Option(
            "--every-frame", help="Integrate every scan into the submaps (default: keyframes)."
        ),
    ] = False,
    label_every: Annotated[
        int | None,
        typer.Option(
            "--label-every",
            min=0,
            help="Also add the class evidence of every N-th scan between keyframes to the "
            "voxels their keyframe's submap holds (no occupancy update; 0 = off; default: the "
            "config's pipeline.label_every).",
        ),
    ] = None,
    no_perception: Annotated[
        bool,
        typer.Option("--no-perception", help="No OCR / detection landmarks on keyframe images."),
    ] = False,
    agent: Annotated[
        str | None, typer.Option("--agent", help="Agent name (default: from the input path).")
    ] = None,
    lidar_topic: LidarTopic = None,
    imu_topic: ImuTopic = None,
    camera_topic: CameraTopic = None,
    camera_info_topic: Annotated[
        str | None,
        typer.Option(
            "--camera-info-topic", help="CameraInfo topic (default: beside the image topic)."
        ),
    ] = None,
    no_imu: NoImu = False,
    max_frames: MaxFrames = None,
    rate: Rate = None,
    poses: PosesFile = None,
    metadata: MetadataFile = None,
    point_seg: Annotated[
        str | None,
        typer.Option(
            "--point-seg",
            help="LiDAR point segmentation: onnx (default: the shipped model that fits the "
            "scan) | labels (ground truth: the scans' label field or the simulator's labels.npz; "
            "outputs say oracle) | none (camera classes only).",
        ),
    ] = None,
    segmenter: Annotated[
        str | None,
        typer.Option(
            "--segmenter",
            help="Point segmentation model: auto (the shipped model that fits the input's "
            "LiDAR, found from its first scan, and the label set; none fits: camera classes "
            "only, with a warning) | a shipped name (garage, urban, ...) | MODEL.onnx (implies "
            "--point-seg onnx; default: the config's point_segmentation.model).",
        ),
    ] = None,
    image_seg: Annotated[
        str | None,
        typer.Option(
            "--image-seg",
            help="Camera image segmentation: auto (default: the shipped ONNX segmenter of the "
            "scene's label set) | urban | garage | MODEL.onnx | labels (ground truth: the "
            "simulator's label images; outputs say oracle).",
        ),
    ] = None,
    image_label_map: Annotated[
        Path | None,
        typer.Option(
            "--image-label-map",
            help="Class name per output channel of a user MODEL.onnx (text, YAML or JSON).",
        ),
    ] = None,
    calib: Annotated[
        Path | None,
        typer.Option(
            "--calib",
            help="calib.yaml (mapweave calibrate): its T_cam_lidar and time_offset replace "
            "the input's camera-LiDAR extrinsic (docs/calibration.md).",
        ),
    ] = None,
) -> None:
    """Odometry, keyframes, Bayesian semantic voxel submaps and landmarks -> SESSION folder."""
    from mapweave.commands._common import image_seg_overrides, point_seg_overrides, print_semantics
    from mapweave.commands.odometry import pipeline_config, print_summary, run_with_progress
    from mapweave.eval.local_map import add_ate
    from mapweave.io.calibration_file import read_calibration
    from mapweave.io.outputs import SESSION, check_output
    from mapweave.pipeline.agent import AgentPipeline

    check_output(out, SESSION, inputs=[input], overwrite=overwrite)  # before any work
    calibration = None if calib is None else read_calibration(calib)
    overrides = point_seg_overrides(point_seg, segmenter)
    overrides.update(image_seg_overrides(image_seg, image_label_map))
    cfg = pipeline_config(no_imu, overrides)
    flags = {"perception": False} if no_perception else {}  # else cfg.pipeline decides
    if every_frame:
        flags["every_frame"] = True
    if label_every is not None:
        flags["label_every"] = label_every
    pipe = AgentPipeline.from_config(
        cfg,
        agent=agent,
        mapping=True,
        max_frames=max_frames,
        calibration=calibration,
        **flags,
        reader_options={
            "lidar_topic": lidar_topic,
            "imu_topic": imu_topic,
            "camera_topic": camera_topic,
            "camera_info_topic": camera_info_topic,
            "rate": rate,
            "poses": poses,
            "metadata": metadata,
        },
        evaluate=add_ate,
    )
    result = run_with_progress(pipe, input, out=out, overwrite=overwrite)
    extra = [
        ("submaps", str(0 if result.submaps is None else len(result.submaps))),
        ("integrated scans", str(result.integrated_frames)),
        ("label-only scans", str(result.label_only_frames)),
        ("labelled points", str(result.labelled_points)),
        ("landmarks", str(len(result.landmarks))),
    ]
    print_summary(result, out, extra)
    print_semantics(result.semantics)
