"""``mapweave register SRC TGT``: the rigid transform T_tgt_src between two scans or keyframes."""

from __future__ import annotations

from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("register")(register_command)


#: Fewest points a cloud needs to be registered at all.
MIN_POINTS = 100


def _load(spec: str):
    """(points (N, 3), LandmarkSet or None) of a scan file or ``SESSION:KF_INDEX``.

    Guarantees at least :data:`MIN_POINTS` points, all finite (the readers refuse NaN/inf
    clouds or, for KITTI scans, drop those points with a warning), or an InputError naming
    ``spec``.
    """
    from mapweave.errors import InputError

    points, landmarks = _read(spec)
    if len(points) < MIN_POINTS:
        raise InputError(
            f"has {len(points)} points; registration needs at least {MIN_POINTS}",
            path=spec,
            field="points",
        )
    return points, landmarks


def _read(spec: str):
    """(points (N, 3), LandmarkSet or None) as stored in a scan file or ``SESSION:KF_INDEX``."""
    from pathlib import Path

    from mapweave.errors import InputError
    from mapweave.pipeline.session import is_session

    head, _, tail = spec.rpartition(":")
    if head and is_session(head):
        from mapweave.pipeline.mission import keyframe_landmarks
        from mapweave.pipeline.session import load_local_map

        a = load_local_map(head, with_submaps=False)
        try:
            k = int(tail)
        except ValueError:
            raise InputError(
                f"keyframe index must be an integer, got {tail!r}", path=head, field="keyframe"
            ) from None
        if not 0 <= k < len(a.poses):
            raise InputError(
                f"keyframe {k} out of range (session has {len(a.poses)})",
                path=head,
                field="keyframe",
            )
        from mapweave.config import MapweaveConfig

        lms = keyframe_landmarks(a, MapweaveConfig().mission.landmark_range_m)[k]
        return a.cloud(k)[0], lms if len(lms) else None
    path = Path(spec)
    if path.suffix.lower() == ".bin":
        return _read_kitti_scan(path), None
    from mapweave.eval.files import read_cloud

    return read_cloud(path)["points"], None


def _read_kitti_scan(path):
    """Points (N, 3) float64 of a KITTI / SemanticKITTI velodyne ``.bin`` (float32 x, y, z,
    remission), read and size-checked by the KITTI reader; NaN/inf points dropped with a
    warning, as the reader does."""
    from mapweave.errors import InputError
    from mapweave.io.kitti import drop_non_finite, read_velodyne_bin
    from mapweave.types import Scan

    if not path.is_file():
        raise InputError("no such scan file", path=path)
    points, remission = read_velodyne_bin(path)
    return drop_non_finite(Scan(0.0, points, remission), path).points.astype(float)


def register_command(
    src: Annotated[
        str, typer.Argument(help="Source: scan file (PCD/PLY/.bin/.npz) or SESSION:KF_INDEX.")
    ],
    tgt: Annotated[str, typer.Argument(help="Target: same forms as SRC.")],
    method: Annotated[
        str,
        typer.Option("--method", help="auto (landmarks, then geometry) | semantic | geometric."),
    ] = "auto",
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Register SRC onto TGT; prints the 4x4 T_tgt_src and the fitness."""
    import json

    import numpy as np

    from mapweave.commands._common import get_config
    from mapweave.errors import InputError
    from mapweave.fusion.global_registration import GlobalRegistration
    from mapweave.fusion.keyframe_registration import KeyframeRegistration
    from mapweave.fusion.registration import SemanticRegistration

    if method not in ("auto", "semantic", "geometric"):
        raise InputError(
            f"unknown method {method!r}; expected auto, semantic or geometric", field="--method"
        )
    cfg = get_config().fusion
    (ps, ls), (pt, lt) = _load(src), _load(tgt)
    if method == "semantic":
        if ls is None or lt is None:
            raise InputError(
                "semantic registration needs landmarks on both sides "
                "(session keyframes with landmarks)",
                field="--method",
            )
        res = SemanticRegistration.from_config(cfg).register(ls, lt, ps, pt)
    elif method == "geometric":
        res = GlobalRegistration.from_config(cfg).register(ps, pt)
    else:
        res = KeyframeRegistration.from_config(cfg).register(ps, pt, ls, lt)
    doc = {
        "T_tgt_src": np.asarray(res.T_tgt_src).tolist(),
        "fitness": float(res.fitness),
        "inlier_rmse": float(res.inlier_rmse),
        "inliers": int(res.num_inliers),
        "accepted": bool(res.accepted),
        "method": res.method,
    }
    if as_json:
        typer.echo(json.dumps(doc, indent=2))
        return
    typer.echo(np.array2string(np.asarray(res.T_tgt_src), precision=4, suppress_small=True))
    typer.echo(
        f"fitness {res.fitness:.3f}  rmse {res.inlier_rmse:.3f} m  inliers "
        f"{res.num_inliers}  method {res.method}  "
        f"{'accepted' if res.accepted else 'REJECTED'}"
    )
