"""(image, label image) pairs from the simulator camera, for the image segmenter.

One sequence = one (scenario, seed, agent) flight of :mod:`.simflights` (the scene of ``seed``,
the agent's flight plan) and one camera frame
every ``every`` seconds, rendered exactly as a mission renders them
(:meth:`mapweave.sim.agent.AgentRecorder.render_frame`: shading, auto-exposure, noise) with
the world's class of each pixel (``cityscapes19`` in the urban canyon, ``garage8`` in the
garage). Frames are downscaled by ``scale`` (RGB by area averaging, labels by taking the
top-left pixel of each block: approximate at class edges). Different seeds give different
scenes, so a train/validation split by seed (:func:`split_by_seed`) never shares a scene.

Layout: ``OUT/imageseg_data.json`` (format ``mapweave.imageseg_data``: the sequence table)
and ``OUT/<scenario>_s<seed>_a<agent>.npz`` (``images`` (F, h, w, 3) uint8, ``labels``
(F, h, w) uint8 label-set ids, ``stamps`` (F,)), all written atomically. numpy only.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_write_npz, atomic_write_text
from mapweave.io.npzfile import load_npz
from mapweave.learning.simflights import Flight, flight, write_flights

log = logging.getLogger(__name__)
FORMAT = "mapweave.imageseg_data"
FORMAT_VERSION = 1


def downscale(image: np.ndarray, labels: np.ndarray, scale: int) -> tuple[np.ndarray, np.ndarray]:
    """RGB by area averaging, labels by block top-left pixel; sizes divided by ``scale``."""
    if scale == 1:
        return image, labels
    import cv2

    h, w = labels.shape[0] // scale, labels.shape[1] // scale
    img = cv2.resize(image[: h * scale, : w * scale], (w, h), interpolation=cv2.INTER_AREA)
    return img, labels[: h * scale : scale, : w * scale : scale]


def simulate_frames(
    scenario: str,
    seed: int,
    agent: int,
    *,
    duration: float = 30.0,
    every: float = 1.0,
    scale: int = 2,
    agents: int = 3,
) -> dict:
    """Frames of one agent: ``images`` (F, h, w, 3), ``labels`` (F, h, w), ``stamps``, label set."""
    return frames(flight(scenario, seed, agent, agents=agents, duration=duration), every, scale)


def frames(fl: Flight, every: float, scale: int) -> dict:
    """A camera frame and its label image every ``every`` seconds of a flight, downscaled."""
    from mapweave.geometry import inv
    from mapweave.sim.camera import AutoExposure, pixel_rays

    rec, camera = fl.rec, fl.sensors.camera
    rays, fix, exposure = pixel_rays(camera), inv(camera.T_cam_lidar), AutoExposure()
    images, labels, stamps = [], [], []
    for k, tc in enumerate(np.arange(0.0, fl.traj.duration - 1e-9, every)):
        frame = rec.render_frame(float(tc), rays, fix, exposure, rec.rng(2, k))
        img, lab = downscale(frame.image, frame.labels, scale)
        images.append(img)
        labels.append(lab)
        stamps.append(float(tc))
    return dict(
        images=np.stack(images),
        labels=np.stack(labels).astype(np.uint8),
        stamps=np.asarray(stamps),
        labelset=fl.scene.world.labelset,
    )


def sequence_name(scenario: str, seed: int, agent: int) -> str:
    return f"{scenario}_s{seed}_a{agent}"


def write_dataset(
    out: str | Path,
    scenario: str,
    seeds: Sequence[int],
    *,
    agents: int = 3,
    duration: float = 30.0,
    every: float = 1.0,
    scale: int = 2,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """Simulate ``len(seeds) * agents`` sequences into ``OUT``; returns the sequence table."""
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)

    def write(number: int, fl: Flight) -> dict:
        d = frames(fl, every, scale)
        name = sequence_name(scenario, fl.seed, fl.agent)
        atomic_write_npz(
            root / f"{name}.npz",
            compresslevel=6,
            format_version=np.array(FORMAT_VERSION),
            images=d["images"],
            labels=d["labels"],
            stamps=d["stamps"],
        )
        log.info("%s: %d frames", name, len(d["images"]))
        return dict(
            name=name,
            scenario=scenario,
            seed=int(fl.seed),
            agent=fl.agent,
            frames=len(d["images"]),
            labelset=d["labelset"],
        )

    table = write_flights(
        scenario, seeds, write, agents=agents, duration=duration, progress=progress
    )
    meta = dict(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        duration=duration,
        every=every,
        scale=scale,
        sequences=table,
    )
    atomic_write_text(root / "imageseg_data.json", json.dumps(meta, indent=1) + "\n")
    return table


@dataclass
class ImageFrames:
    """Loaded frames: ``images`` (F, h, w, 3) uint8, ``labels`` (F, h, w) label-set ids."""

    images: np.ndarray
    labels: np.ndarray
    sequences: list[str]  # the sequence of each frame
    labelset: str


def read_table(root: str | Path) -> dict:
    path = Path(root) / "imageseg_data.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"not a readable image-segmentation dataset ({e})", path=path) from e
    if meta.get("format") != FORMAT:
        raise InputError(f"expected format {FORMAT!r}", path=path, field="format")
    return meta


def load_frames(root: str | Path, seeds: Sequence[int] | None = None) -> ImageFrames:
    """The frames of the sequences of ``seeds`` (all when None)."""
    root = Path(root)
    rows = [r for r in read_table(root)["sequences"] if seeds is None or r["seed"] in seeds]
    if not rows:
        raise InputError(f"no sequences for seeds {list(seeds or [])}", path=root, field="seed")
    sets = {r["labelset"] for r in rows}
    if len(sets) != 1:
        raise InputError(f"sequences of different label sets {sorted(sets)}", path=root)
    images, labels, names = [], [], []
    for r in rows:
        z = load_npz(root / f"{r['name']}.npz", required=("images", "labels"), what="sequence")
        images.append(z["images"])
        labels.append(z["labels"])
        names += [r["name"]] * len(images[-1])
    return ImageFrames(np.concatenate(images), np.concatenate(labels), names, sets.pop())


def split_by_seed(root: str | Path, val_seeds: Sequence[int]) -> tuple[ImageFrames, ImageFrames]:
    """(train, val): every sequence of a validation seed goes to val, never single frames."""
    seeds = sorted({r["seed"] for r in read_table(root)["sequences"]})
    train = [s for s in seeds if s not in set(val_seeds)]
    missing = sorted(set(val_seeds) - set(seeds))
    if missing or not train:
        raise InputError(
            f"validation seeds {list(val_seeds)} must be among the dataset's {seeds} and leave "
            "at least one training seed",
            path=root,
            field="val",
        )
    return load_frames(root, train), load_frames(root, val_seeds)
