"""Temperature calibration of the shipped segmenters on simulator worlds they never saw.

:func:`image_samples` / :func:`point_samples` render held-out simulator data exactly as a
mission or the sensor models' training drives do (:mod:`.simflights`, :mod:`.simrandom`), run
the model at temperature 1 (its own softmax) and return (probabilities, true column) pairs of
what mapping's eq. (9) receives: camera pixels at the network's output resolution (sky pixels
left out: no LiDAR return comes from the sky, so they never reach a voxel), and LiDAR points
after the back-projection. :func:`calibrate` fits the temperature
(:func:`mapweave.perception.temperature.fit_temperature`) and returns the model JSON's
``calibration`` entry: ``{temperature, ece_before, ece_after, nll_before, nll_after,
samples, world_seeds, scenario, lidar, reliability_before, reliability_after}``;
:func:`write_calibration` stores it in the model's metadata (atomic).

Where each model is calibrated (:func:`plan`): the image segmenters and the LiDAR models that
serve the simulator's missions (VLP-16 ``urban``/``garage``, ``urban_mid360``, the demo's UAV
LiDAR) on their scenario's missions; the ground-vehicle models (``urban_hdl64``,
``urban_os1_64``) on randomized residential drives like their training data. The world seeds
must be none the model was trained or validated on (:func:`training_seeds`; refused
otherwise), nor the demo's (0), the benchmarks' (11) or the tests' (23).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_write_text
from mapweave.perception.temperature import (
    CONFUSION_PRIOR,
    apply_temperature,
    confusion_likelihood,
    fit_temperature,
    nll,
    reliability,
    soft_confusion,
)

log = logging.getLogger(__name__)
#: World seeds no shipped model trained or validated on, and not the demo's, bench's or tests'.
DEFAULT_SEEDS = (13, 14)
RESERVED_SEEDS = {0: "the demo", 11: "the benchmarks", 23: "the tests"}
MAX_SAMPLES = 400_000  # subsampled beyond this (seeded), the fit needs far fewer
#: Models for real sensors whose simulator-fitted temperature is recorded but not applied
#: (``temperature`` 1, ``temperature_sim`` the fit): on the real SemanticKITTI sample (seq 00,
#: 3 scans, 348 k points) urban_hdl64's simulator fit T = 0.686 raised the ECE from 0.035 to
#: 0.102 and the NLL from 1.10 to 1.20 nats (the raw model is near calibrated there: T 1.08);
#: urban_os1_64 (the same recipe, no labelled real scans here) is treated alike.
REAL_SENSOR_MODELS = ("urban_hdl64", "urban_os1_64")
#: A LiDAR model's measurement model is kept (and applied) only when its likelihood's argmax
#: beats the tempered outputs' on held-out samples by more than this: a model used off its
#: training domain (urban_mid360 on the demo's UAV flights: +0.26); on its own domain it
#: changes nothing worth the risk of carrying simulator confusions onto real scans.
CONFUSION_MIN_GAIN = 0.02


@dataclass
class Plan:
    """How one model is calibrated: ``kind`` (image | point), scenario, LiDAR preset (point
    models), and whether the data are mission flights or randomized drives."""

    name: str
    kind: str
    scenario: str
    lidar: str | None = None
    randomized: bool = False


_LIDAR_OF = {"urban": "vlp16", "garage": "vlp16", "urban_mid360": "mid360"}
_GROUND = {"urban_hdl64": "hdl64", "urban_os1_64": "os1-64"}


def plan(kind: str, name: str, meta: dict) -> Plan:
    """The calibration data of shipped model ``name`` (``kind`` image or point)."""
    scenario = "garage" if meta.get("labelset") == "garage8" else "urban-canyon"
    if kind == "image":
        return Plan(name, kind, scenario)
    if name in _GROUND:
        return Plan(name, kind, "residential", _GROUND[name], True)
    if name not in _LIDAR_OF:
        raise InputError(f"no calibration plan for point model {name!r}", field="model")
    return Plan(name, kind, scenario, _LIDAR_OF[name])


def training_seeds(meta: dict) -> set[int]:
    """World seeds a model's metadata says it was trained or validated on."""
    t = meta.get("training") or {}
    if not isinstance(t, dict):
        return set()
    seeds = set()
    for key in ("world_seeds", "train_seeds", "val_seeds"):
        seeds |= {int(s) for s in t.get(key) or []}
    if not seeds and t.get("train_sequences"):  # VLP-16 models: train-seg-data's seeds 1-5
        seeds = {1, 2, 3, 4, 5}
    return seeds


def check_seeds(meta: dict, seeds: Sequence[int], path: Path | None = None) -> None:
    """Refuse world seeds the model saw in training, or that the demo, bench or tests fly."""
    seen = sorted(training_seeds(meta) & {int(s) for s in seeds})
    reserved = [f"{s} ({RESERVED_SEEDS[s]})" for s in seeds if s in RESERVED_SEEDS]
    if seen or reserved or not seeds:
        raise InputError(
            "calibration needs held-out world seeds: "
            + (f"the model was trained on {seen}; " if seen else "")
            + (f"reserved: {', '.join(reserved)}; " if reserved else "")
            + ("none given" if not seeds else f"got {list(seeds)}"),
            path=path,
            field="world_seeds",
        )


def _subsample(p: np.ndarray, y: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    if len(y) <= MAX_SAMPLES:
        return p, y
    keep = np.sort(rng.choice(len(y), MAX_SAMPLES, replace=False))
    return p[keep], y[keep]


def image_samples(
    model: str, seeds: Sequence[int], *, duration: float = 20.0, every: float = 2.0
) -> tuple[np.ndarray, np.ndarray]:
    """(probabilities (N, C), true column (N,)) of camera pixels of ``seeds``' missions."""
    from mapweave.learning.imageseg_data import frames
    from mapweave.learning.simflights import flights
    from mapweave.perception.image_segmenter import OnnxImageSegmenter

    seg = OnnxImageSegmenter(model, temperature=1.0, threads=1)
    C, sky = seg.num_classes, seg.labelset.names.index("sky") if "sky" in seg.labelset.names else -1
    scenario = plan("image", str(model), {"labelset": seg.labelset.name}).scenario
    ps, ys = [], []
    for fl in flights(scenario, seeds, duration=duration):
        d = frames(fl, every, 1)
        for img, lab in zip(d["images"], d["labels"], strict=True):
            p = seg.segment(img)
            h, w = p.shape[:2]
            r = ((np.arange(h) + 0.5) * lab.shape[0] / h).astype(int)
            c = ((np.arange(w) + 0.5) * lab.shape[1] / w).astype(int)
            y = lab[np.ix_(r, c)].astype(np.int64).reshape(-1)
            ok = (y < C) & (y != sky)
            ps.append(p.reshape(-1, C)[ok])
            ys.append(y[ok])
    return _subsample(np.concatenate(ps), np.concatenate(ys), np.random.default_rng(0))


def _point_scans(pl: Plan, seeds: Sequence[int], duration: float, stride: int):
    """(first sweep of a sensor?, points, intensity, ring or None, labels) of each sweep of
    the plan's data (a randomized drive draws a new sensor every sweep)."""
    if pl.randomized:
        from mapweave.learning.simrandom import Randomization, randomized_sweeps
        from mapweave.sim.scenarios import build_scene

        for seed in seeds:
            rng = np.random.default_rng([int(seed), 17])
            d = randomized_sweeps(
                build_scene(pl.scenario, int(seed)), pl.lidar, 30, rng, Randomization()
            )
            for pts, inten, lab in zip(d["points"], d["intensity"], d["labels"], strict=True):
                yield True, pts, inten, None, lab
        return
    from mapweave.learning.simflights import flights
    from mapweave.sim.lidar import simulate_sweep

    for fl in flights(pl.scenario, seeds, duration=duration, lidar=pl.lidar):
        rec, per = fl.rec, 1.0 / fl.rec.s.lidar.rate
        for k in range(0, rec.n, stride):
            sw = simulate_sweep(
                fl.scene.world, rec.s.lidar, rec.lidar_poses, k * per, k, rec.rng(1, k)
            )
            yield k == 0, sw["points"], sw["intensity"], sw["ring"], sw["labels"]


def point_samples(
    model: str, seeds: Sequence[int], *, duration: float = 20.0, stride: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """(probabilities (N, C), true column (N,)) of LiDAR points, as the pipeline's ONNX
    point source gives them (sensor geometry estimated from the first sweep of each flight)."""
    from mapweave.perception.point_segmenter import OnnxPointSource, PointSegmenter
    from mapweave.types import Scan

    seg = PointSegmenter(model, temperature=1.0, threads=1)
    pl = plan("point", str(model), seg.meta)
    lut = np.full(max(seg.class_ids) + 2, -1, np.int64)
    lut[seg.class_ids] = np.arange(len(seg.class_ids))
    ps, ys, source = [], [], None
    for i, (first, pts, inten, ring, lab) in enumerate(_point_scans(pl, seeds, duration, stride)):
        if first or source is None:
            source = OnnxPointSource(seg)  # a new sensor: its geometry estimated again
        p = source.probabilities(Scan(0.0, pts, inten, ring=ring, index=i))
        y = lut[np.clip(np.asarray(lab, np.int64), -1, len(lut) - 1)]
        ok = y >= 0
        ps.append(p[ok])
        ys.append(y[ok])
    return _subsample(np.concatenate(ps), np.concatenate(ys), np.random.default_rng(0))


def calibrate(kind: str, name: str, seeds: Sequence[int] = DEFAULT_SEEDS) -> dict:
    """The ``calibration`` entry of shipped model ``name`` (``kind`` image | point)."""
    meta, path = _metadata(kind, name)
    check_seeds(meta, seeds, path)
    pl = plan(kind, name, meta)
    sampler = image_samples if kind == "image" else point_samples
    p, y = sampler(name, seeds)
    t = fit_temperature(p, y)
    sim_only = kind == "point" and name in REAL_SENSOR_MODELS
    t_sim, t = t, (1.0 if sim_only else t)
    q = apply_temperature(p, t)
    before, after = reliability(p, y), reliability(q, y)
    log.info(
        "%s %s: T = %.3f (fit %.3f), ECE %.4f -> %.4f", kind, name, t, t_sim, before.ece, after.ece
    )
    extra = {}
    if kind == "point":  # the LiDAR models: their measurement model as well
        half = np.arange(len(y)) % 2 == 0  # fitted on one half, scored on the other
        lik = confusion_likelihood(q[~half], soft_confusion(q[half], y[half]))
        gain = float(np.mean(lik.argmax(1) == y[~half]) - np.mean(q[~half].argmax(1) == y[~half]))
        extra = {
            "confusion": np.round(soft_confusion(q, y), 6).tolist()
            if gain > CONFUSION_MIN_GAIN
            else None,
            "confusion_accuracy_gain": round(gain, 5),
            "confusion_prior": CONFUSION_PRIOR,
        }
        log.info("%s: likelihood argmax accuracy gain %+.4f", name, gain)
    return {
        "temperature": round(t, 4),
        "ece_before": round(before.ece, 5),
        "ece_after": round(after.ece, 5),
        "nll_before": round(nll(p, y), 5),
        "nll_after": round(nll(p, y, t), 5),
        "accuracy": round(float(np.mean(p.argmax(1) == y)), 5),
        "samples": int(len(y)),
        "world_seeds": [int(s) for s in seeds],
        "scenario": pl.scenario,
        "lidar": pl.lidar,
        "data": "randomized drives" if pl.randomized else "mission flights",
        "reliability_before": before.to_dict(),
        "reliability_after": after.to_dict(),
        **extra,
        **(
            {
                "temperature_sim": round(t_sim, 4),
                "ece_sim_fit": round(reliability(apply_temperature(p, t_sim), y).ece, 5),
            }
            if sim_only
            else {}
        ),
    }


def _metadata(kind: str, name: str) -> tuple[dict, Path]:
    if kind == "image":
        from mapweave.perception.image_segmenter import shipped_image_model

        path = shipped_image_model(name).with_suffix(".json")
    elif kind == "point":
        from mapweave.perception.point_segmenter import shipped_model

        path = shipped_model(name).with_suffix(".json")
    else:
        raise InputError(f"kind must be image or point, got {kind!r}", field="kind")
    return json.loads(path.read_text()), path


def write_calibration(kind: str, name: str, calibration: dict) -> Path:
    """Store ``calibration`` as the ``calibration`` entry of the model's JSON (atomic)."""
    meta, path = _metadata(kind, name)
    meta["calibration"] = calibration
    atomic_write_text(path, json.dumps(meta, indent=1) + "\n")
    return path
