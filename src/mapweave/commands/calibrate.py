"""``mapweave calibrate INPUT --out calib.yaml``: refine the camera-LiDAR extrinsic, target-less."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate_command)


def calibrate_command(
    input: Annotated[
        Path, typer.Argument(help="Bag with camera + LiDAR, or KITTI object frames folder.")
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", help="calib.yaml to write (the before/after picture goes beside it)."
        ),
    ],
    init: Annotated[
        Path | None,
        typer.Option(
            "--init",
            help="First guess: a YAML file with T_cam_lidar (4x4 nested list) and optionally "
            "time_offset (s); default: the input's own extrinsic.",
        ),
    ] = None,
    frames: Annotated[
        str | None,
        typer.Option(
            "--frames",
            help="Camera frames to use, e.g. 0,2,5 (default: all). Frames whose input "
            "calibrations differ (KITTI frames of different drives) must be calibrated apart.",
        ),
    ] = None,
    max_frames: Annotated[
        int | None, typer.Option("--max-frames", min=1, help="Read at most N scans.")
    ] = None,
    every: Annotated[
        int,
        typer.Option(
            "--every", min=1, help="Bags: use the synced image of every N-th scan (default 1)."
        ),
    ] = 1,
    translation: Annotated[
        bool,
        typer.Option(
            "--translation",
            help="Also refine the translation (held at the first guess by default: weakly "
            "observable from edges, see docs/calibration.md).",
        ),
    ] = False,
    time_offset: Annotated[
        bool,
        typer.Option(
            "--time-offset",
            help="Also estimate the camera's time offset (bags: the LiDAR must move; with the "
            "translation held it absorbs the translation's error, see docs/calibration.md).",
        ),
    ] = False,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace OUT and its picture.")
    ] = False,
) -> None:
    """Refine T_cam_lidar (rotation; translation and camera time offset when asked) from LiDAR
    depth and intensity edges against image edges over several frames; see docs/calibration.md."""
    from rich.console import Console
    from rich.table import Table

    from mapweave.errors import InputError
    from mapweave.geometry import rotation_angle
    from mapweave.io.calibration_file import (
        Calibration,
        read_calibration,
        write_calibration,
        write_png,
    )
    from mapweave.io.outputs import FILE, check_output
    from mapweave.perception.calibration import before_after
    from mapweave.pipeline.calibration import calibrate_input

    picture = out.with_name(out.stem + "_overlay.png")
    for path in (out, picture):  # before any work
        if path.exists() and not overwrite:
            raise InputError("exists (pass --overwrite to replace it)", path=path, field="--out")
        check_output(path, FILE, inputs=[input] + ([init] if init else []))
    start = read_calibration(init) if init is not None else None
    chosen = _frame_list(frames)
    run = calibrate_input(
        input,
        T_init=None if start is None else start.T_cam_lidar,
        time_offset=0.0 if start is None else start.time_offset,
        estimate_time=time_offset,
        estimate_translation=translation,
        frames=chosen,
        max_frames=max_frames,
        every=every,
    )
    res = run.result
    extra = {
        "residual_px": {"before": _num(res.residual_px_init), "after": _num(res.residual_px)},
        "score": {"before": _num(res.score_init), "after": _num(res.score)},
        "time_offset_estimated": res.time_estimated,
        "translation_estimated": translation,
        "frames": res.frames,
        "edge_points": res.edge_points,
        "input": str(input),
        "overlay": picture.name,
    }
    write_calibration(out, Calibration(res.T_cam_lidar, res.time_offset, extra))
    write_png(
        picture,
        before_after(
            run.overlay_image, run.overlay_points, run.camera.K, res.T_init, res.T_cam_lidar
        ),
    )
    D = res.T_cam_lidar @ _inv(res.T_init)
    table = Table(title=f"calibrate: {res.frames} frames, {res.edge_points} edge points")
    table.add_column("")
    table.add_column("before", justify="right")
    table.add_column("after", justify="right")
    table.add_row("residual (px)", f"{res.residual_px_init:.2f}", f"{res.residual_px:.2f}")
    table.add_row("edge score", f"{res.score_init:.4f}", f"{res.score:.4f}")
    table.add_row("time offset (s)", f"{res.time_offset_init:.4f}", f"{res.time_offset:.4f}")
    Console().print(table)
    deg = float(rotation_angle(D[:3, :3])) * 180 / 3.141592653589793
    print(f"correction: {deg:.3f} deg, {100 * float((D[:3, 3] ** 2).sum() ** 0.5):.2f} cm")
    print(f"wrote {out} and {picture}")


def _frame_list(text: str | None) -> list[int] | None:
    from mapweave.errors import InputError

    if text is None:
        return None
    try:
        out = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise InputError(
            f"expected frame numbers like 0,2,5; got {text!r}", field="--frames"
        ) from None
    if not out or min(out) < 0:
        raise InputError(f"expected frame numbers >= 0; got {text!r}", field="--frames")
    return out


def _num(v: float) -> float | None:
    return None if v != v else round(float(v), 6)  # NaN -> null


def _inv(T):
    from mapweave.geometry import inv

    return inv(T)
