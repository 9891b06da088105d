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

Real data (issue 17; rows skipped, with the reason on stderr, when
``../shared/data/semantickitti/sequences/00`` is absent): the three real HDL-64E scans with
their SemanticKITTI labels, raw ids in cityscapes19 terms (:mod:`mapweave.eval.kitti_labels`),
scored per point over the nine classes the scans hold (road, sidewalk, building, fence, pole,
traffic sign, vegetation incl. trunk, terrain, car):

* ``segmentation_kitti_<model>_miou`` / ``_iou_<class>``: (a) the simulator-trained model for
  the HDL-64E (the shipped model ``map`` picks for these scans, ``urban_hdl64``; the VLP-16
  ``urban`` while none fits: the row's ``model`` and ``picked`` say which) on all three
  scans, beside issue 17's targets (IoU >= 0.6 road, >= 0.4 building, >= 0.4 vegetation,
  >= 0.3 car; mIoU >= 0.35 stretch); classes without a target are compared with the VLP-16
  ``urban`` model in the same run;
* ``segmentation_kitti_<model>_finetuned_miou``: (b) the same model fine-tuned on scan 0's
  labels (``mapweave train-seg ROOT --init MODEL``) and tested on scans 1-2, beside (a) on
  scans 1-2. Scans 1-2 lie 0.7 and 1.4 m from scan 0: a smoke figure for the label ->
  fine-tune loop, not evidence of generalization. Skipped (stderr) while ``train-seg`` has no
  ``--init`` or torch is missing;
* ``segmentation_kitti_scans_per_second``: a 64-beam scan (~124 k points), 2 onnxruntime
  threads; target 10 scans/s on 2 cores (issue 17); with ``scans_per_cpu_second`` (the
  load-independent figure), ``load_average`` and ``cpu_ms_per_step`` (rows, projection,
  network, backprojection: CPU ms a scan);
* ``segmentation_kitti_map_voxel_agreement``: ``mapweave map`` on the folder with the model
  (every scan integrated), its voxels' classes against the scans' labels
  (:func:`mapweave.eval.voxel_labels.map_label_agreement`), beside the same map built from
  the scans' own labels (``--point-seg labels``: the ceiling, < 1 only where fused evidence
  of three scans disagrees at class borders).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import result

SEED = 11  # held out: training used seeds 1-4, validation seed 5
POLARSEG_MIOU, POLARSEG_FPS = 0.9443, 50.11
PAPER = "PolarSeg, paper 003 Table 5 (real garage data, GPU)"
KITTI = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "data"
    / "semantickitti"
    / "sequences"
    / "00"
)
#: issue 17's firm targets for (a) on real HDL-64E scans, and the stretch mIoU
KITTI_TARGETS = {"road": 0.6, "building": 0.4, "vegetation": 0.4, "car": 0.3}
KITTI_MIOU_STRETCH, KITTI_FPS_TARGET = 0.35, 10.0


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
    """(scans per wall second, scans per CPU second of this process), best of ``repeat``;
    ``seg``: a PointSegmenter, or a callable segmenting one scan dict.

    Wall time grows with other load on the shared cores; the CPU figure does not: on two
    idle cores the wall rate is at least the CPU rate (both threads' time is counted)."""
    one = seg if callable(seg) else lambda s: seg.probabilities(s["points"], s["intensity"])
    wall = cpu = np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for s in scans:
            one(s)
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
    return rows + kitti_rows(quick)


def _skip(why: str) -> list[dict]:
    print(f"bench_segmentation: {why}", file=sys.stderr)
    return []


def kitti_model(scan) -> tuple[str, str]:
    """(model, how it was picked): the shipped model ``map`` picks for the scan's sensor and
    cityscapes19 (:func:`~mapweave.perception.point_segmenter.choose_model`, ``auto``), else
    the VLP-16 ``urban`` (the figure before a model for the sensor existed)."""
    from mapweave.perception.point_segmenter import choose_model
    from mapweave.perception.sensor_geometry import estimate_geometry

    choice = choose_model("auto", estimate_geometry(scan.points, scan.ring), "cityscapes19")
    return (choice.model, "auto") if choice.model else ("urban", "fallback: none fits")


def kitti_scans() -> list[dict]:
    """The real scans (the Scan, its points and remission, cityscapes19 truth), [] when
    absent."""
    from mapweave.eval.kitti_labels import to_cityscapes
    from mapweave.io.kitti import KittiSequenceReader

    if not (KITTI / "labels").is_dir():
        return []
    r = KittiSequenceReader(KITTI)
    out = []
    for i in range(len(r)):
        s = r[i]
        out.append(
            dict(
                scan=s,
                points=s.points,
                intensity=s.intensity,
                raw=s.labels,
                truth=to_cityscapes(s.labels, "raw"),
            )
        )
    return out


def kitti_source(model, scans: list[dict]):
    """The point source ``map`` runs for ``model`` on these scans: an OnnxPointSource told
    the sensor geometry of the first scan (image rows from the sensor's beams when the model
    has its rows; :meth:`~mapweave.perception.point_segmenter.OnnxPointSource.use_sensor`)."""
    from mapweave.perception.point_segmenter import OnnxPointSource, PointSegmenter
    from mapweave.perception.sensor_geometry import estimate_geometry

    src = OnnxPointSource(PointSegmenter(model, threads=2))
    first = scans[0]["scan"]
    src.use_sensor(estimate_geometry(first.points, first.ring))
    return src


def kitti_scores(src, scans: list[dict]):
    """Per-class scores (:func:`mapweave.eval.kitti_labels.score_classes`) of the source."""
    from mapweave.eval.kitti_labels import score_classes, to_cityscapes

    space = src.segmenter.labelset.name  # cityscapes19, or semantickitti's training ids
    ids = np.asarray(src.class_ids)
    pred = [to_cityscapes(ids[src.probabilities(s["scan"]).argmax(1)], space) for s in scans]
    return score_classes(np.concatenate([s["truth"] for s in scans]), np.concatenate(pred))


def kitti_speed_row(src, scans: list[dict], name: str, repeat: int) -> dict:
    """``segmentation_kitti_scans_per_second`` of the point source ``map`` runs, with the
    CPU rate, the load average and the CPU ms a scan of each step (``rows``: each point's beam
    row; ``projection``; ``network``: onnxruntime, both threads; ``backprojection`` with its
    3 x 5 range vote; the sensor-geometry estimate is made once, before), from the fastest of
    ``repeat`` passes."""
    import os

    fps, cpu_fps = scans_per_second(lambda s: src.probabilities(s["scan"]), scans, repeat)
    best: dict[str, float] = {}
    for _ in range(repeat):
        times: dict[str, float] = {}
        for s in scans:
            src.probabilities(s["scan"], times=times)
        if not best or sum(times.values()) < sum(best.values()):
            best = times
    steps = {k: round(1e3 * v / len(scans), 1) for k, v in best.items() if k != "sensor_geometry"}
    return result(
        "segmentation_kitti_scans_per_second",
        fps,
        "scans/s",
        f"issue 17 target on 2 cores ({PAPER}: {POLARSEG_FPS})",
        KITTI_FPS_TARGET,
        threads=2,
        points_per_scan=int(np.mean([len(s["points"]) for s in scans])),
        scans_per_cpu_second=cpu_fps,
        cpu_ms_per_step=steps,
        load_average=round(os.getloadavg()[0], 2),
        model=name,
    )


def kitti_rows(quick: bool) -> list[dict]:
    scans = kitti_scans()
    if not scans:
        return _skip(f"real-data rows skipped: no labelled scans in {KITTI}")
    model, picked = kitti_model(scans[0]["scan"])
    name = str(model)
    src = kitti_source(model, scans)
    base = kitti_scores(kitti_source("urban", scans), scans)
    res = kitti_scores(src, scans)
    extra = dict(
        model=name, picked=picked, scans=len(scans), points=res.points, accuracy=res.accuracy
    )
    rows = [
        result(
            f"segmentation_kitti_{name}_miou",
            res.miou,
            "fraction",
            "issue 17 stretch target, 9 classes of real SemanticKITTI 00 (VLP-16 urban "
            f"in this run: {base.miou:.3f})",
            KITTI_MIOU_STRETCH,
            iou=res.iou,
            urban_vlp16_iou=base.iou,
            **extra,
        )
    ]
    for cls, v in res.iou.items():
        tgt = KITTI_TARGETS.get(cls)
        ref = "issue 17 firm target" if tgt else "VLP-16 urban model, same scans, same run"
        rows.append(
            result(
                f"segmentation_kitti_{name}_iou_{cls.replace(' ', '_')}",
                v,
                "fraction",
                ref,
                tgt if tgt else base.iou[cls],
                urban_vlp16=base.iou[cls],
                **extra,
            )
        )
    rows.append(kitti_speed_row(src, scans, name, 1 if quick else 3))
    rows += finetune_rows(model, name, scans, quick)
    rows += map_agreement_rows(model, name)
    return rows


def _has_init() -> str | None:
    """Why ``train-seg --init`` cannot run here, or None."""
    try:
        import torch  # noqa: F401
    except Exception as e:  # noqa: BLE001 - a broken torch install is as good as none
        return f"torch unavailable ({type(e).__name__}: {e})"
    help_text = subprocess.run(
        [sys.executable, "-m", "mapweave", "train-seg", "--help"],
        capture_output=True,
        text=True,
        env=_env(),
        check=False,
    ).stdout
    return None if "--init" in help_text else "mapweave train-seg has no --init option yet"


def _env() -> dict:
    import os

    return {**os.environ, "COLUMNS": "200", "OMP_NUM_THREADS": "2"}


def finetune_rows(model, name: str, scans: list[dict], quick: bool) -> list[dict]:
    """(b): fine-tuned on scan 0's labels (its label set's ids), tested on scans 1-2."""
    from mapweave.io.semantickitti import export_semantickitti
    from mapweave.perception.point_segmenter import PointSegmenter

    why = _has_init()
    if why:
        return _skip(f"fine-tune row skipped: {why}")
    seg = PointSegmenter(model, threads=2)
    s0 = scans[0]
    # the scan's labels in the model's label set (raw ids for semantickitti, as the UI exports)
    train = s0["raw"] if seg.labelset.learning_map else s0["truth"]
    epochs = 8 if quick else 24  # one scan: one step an epoch
    with tempfile.TemporaryDirectory(prefix="mapweave-ft-") as tmp:
        root = Path(tmp) / "ds"
        for seq in ("00", "01"):  # 01 = scan 0 again: the best epoch is picked on scan 0
            export_semantickitti(
                root / "sequences" / seq,
                [s0["points"]],
                [s0["intensity"]],
                np.eye(4)[None],
                [train],
                np.zeros(1),
                labelset=seg.labelset.name,
            )
        out = Path(tmp) / "ft.onnx"
        cmd = [
            sys.executable,
            "-m",
            "mapweave",
            "train-seg",
            str(root),
            "--init",
            str(model),
            "--out",
            str(out),
            "--epochs",
            str(epochs),
            "--batch-size",
            "1",
            "--val",
            "01",
            "--threads",
            "2",
        ]
        t0 = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True, env=_env(), check=False)
        wall = time.perf_counter() - t0
        if done.returncode != 0:
            tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
            return _skip(f"fine-tune failed (exit {done.returncode}): {' | '.join(tail)}")
        ft = kitti_scores(kitti_source(out, scans), scans[1:])
    before = kitti_scores(kitti_source(model, scans), scans[1:])
    return [
        result(
            f"segmentation_kitti_{name}_finetuned_miou",
            ft.miou,
            "fraction",
            f"{name} before fine-tuning, scans 1-2, same run (smoke figure: scans 1-2 lie "
            "0.7 and 1.4 m from scan 0)",
            before.miou,
            iou=ft.iou,
            iou_before=before.iou,
            epochs=epochs,
            finetune_seconds=wall,
            model=name,
        )
    ]


def map_agreement_rows(model, name: str) -> list[dict]:
    """``mapweave map`` on the real folder with ``model``, voxel labels against the scans'."""
    from mapweave.config import MapweaveConfig
    from mapweave.eval.kitti_labels import KITTI_SEQ00_CLASSES
    from mapweave.eval.voxel_labels import map_label_agreement
    from mapweave.pipeline.agent import AgentPipeline

    out = {}
    with tempfile.TemporaryDirectory(prefix="mapweave-map-") as tmp:
        for key, section in (
            ("model", {"source": "onnx", "model": str(model)}),
            ("labels", {"source": "labels"}),
        ):
            cfg = MapweaveConfig()
            cfg.odometry.use_imu, cfg.sync.expect_imu = False, False
            for k, v in section.items():
                setattr(cfg.point_segmentation, k, v)
            pipe = AgentPipeline.from_config(cfg, mapping=True, every_frame=True, perception=False)
            pipe.run(KITTI, out=Path(tmp) / key)
            classes = KITTI_SEQ00_CLASSES if key == "model" else None
            out[key] = map_label_agreement(Path(tmp) / key, classes=classes)
    m, ceiling = out["model"], out["labels"]
    return [
        result(
            "segmentation_kitti_map_voxel_agreement",
            m.agreement,
            "fraction",
            "the same map from the scans' own labels (--point-seg labels), same run",
            ceiling.agreement,
            model=name,
            voxels=m.voxels_compared,
            coverage=m.coverage,
            point_agreement=m.point_agreement,
            voxel_iou=m.classes.iou if m.classes else None,
            voxel_miou=m.classes.miou if m.classes else None,
            per_class_agreement=m.per_class_agreement,
        )
    ]
