"""LiDAR point segmentation (paper 003 §3.3, §4.2): mIoU on held-out simulator scans, speed.

The shipped ONNX models (``mapweave/models``: garage, urban; onnxruntime, 2 threads) on scans
of a simulator seed never used in training or validation (seed 11; training used 1-4,
validation 5; docs/learning.md). Scores are per point, 16-beam VLP-16 scans, with
:func:`mapweave.eval.segmentation.evaluate` (classes absent from both truth and prediction
left out; garage: the 7 classes, noise ignored).

References: paper 003 Table 5, PolarSeg on real underground-garage data (RS-16): mIoU 94.43 %,
50.11 scans/s on an RTX 2080 Ti GPU — different data and hardware, so the ratio is indicative
only. In the same run, the nearest-pixel back-projection (each point takes its own pixel's
class, no range-consistent vote) is the baseline of the post-processing rows.
"""

from __future__ import annotations

import time

import numpy as np

from bench.common import result

SEED = 11  # held out: training used seeds 1-4, validation seed 5
POLARSEG_MIOU, POLARSEG_FPS = 0.9443, 50.11
PAPER = "PolarSeg, paper 003 Table 5 (real garage data, GPU)"


def held_out_scans(scenario: str, quick: bool) -> list[dict]:
    from mapweave.learning.simdata import simulate_sequence

    scans = []
    for agent in (0,) if quick else (0, 1, 2):
        d = simulate_sequence(
            scenario, SEED, agent, duration=8.0 if quick else 20.0, stride=8 if quick else 4
        )
        scans += [
            dict(points=p, intensity=i, labels=lab)
            for p, i, lab in zip(d["points"], d["intensity"], d["labels"], strict=True)
        ]
    return scans


def score(seg, scans: list[dict], *, window=(3, 5)) -> float:
    """Point mIoU of ``seg`` (its label set) over ``scans``; ``window=(1, 1)`` with a huge
    ``range_sigma`` is the nearest-pixel back-projection."""
    from mapweave.eval.segmentation import evaluate
    from mapweave.learning.dataset import IGNORE, to_training

    C = seg.num_classes
    gts, preds = [], []
    for s in scans:
        p = seg.probabilities(s["points"], s["intensity"])
        preds.append(p.argmax(1))
        t = to_training(s["labels"], seg.labelset)
        gts.append(np.where(t == IGNORE, C, t))
    res = evaluate(np.concatenate(gts), np.concatenate(preds), C + 1, ignore=[C])
    return res.miou


def scans_per_second(seg, scans: list[dict], repeat: int) -> tuple[float, float]:
    """(scans per wall second, scans per CPU second of this process), best of ``repeat``.

    Wall time grows with other load on the shared cores; the CPU figure does not: on two
    idle cores the wall rate is at least the CPU rate (both threads' time is counted)."""
    wall = cpu = np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for s in scans:
            seg.probabilities(s["points"], s["intensity"])
        wall = min(wall, (time.perf_counter() - t0) / len(scans))
        cpu = min(cpu, (time.process_time() - c0) / len(scans))
    return 1.0 / wall, 1.0 / cpu


def run(quick: bool) -> list[dict]:
    from mapweave.perception.point_segmenter import PointSegmenter

    rows = []
    for name, scenario in (("garage", "garage"), ("urban", "urban-canyon")):
        seg = PointSegmenter(name, threads=2)
        scans = held_out_scans(scenario, quick)
        miou = score(seg, scans)
        plain = PointSegmenter(name, threads=2, window=(1, 1), range_sigma=1e9)
        base = score(plain, scans)
        rows.append(
            result(
                f"segmentation_{name}_miou",
                miou,
                "fraction",
                PAPER,
                POLARSEG_MIOU,
                scans=len(scans),
                seed=SEED,
            )
        )
        rows.append(
            result(
                f"segmentation_{name}_miou_vs_nearest_pixel",
                miou,
                "fraction",
                "nearest-pixel back-projection (same model, same run)",
                base,
            )
        )
        if name == "garage":
            fps, cpu_fps = scans_per_second(seg, scans[:20], 1 if quick else 3)
            npts = int(np.mean([len(s["points"]) for s in scans]))
            rows.append(
                result(
                    "segmentation_scans_per_second",
                    fps,
                    "scans/s",
                    PAPER + "; target 20 on 2 cores",
                    POLARSEG_FPS,
                    threads=2,
                    points_per_scan=npts,
                )
            )
            rows.append(
                result(
                    "segmentation_scans_per_cpu_second",
                    cpu_fps,
                    "scans/cpu-s",
                    PAPER + "; target 20 on 2 cores",
                    POLARSEG_FPS,
                    threads=2,
                    points_per_scan=npts,
                )
            )
    return rows
