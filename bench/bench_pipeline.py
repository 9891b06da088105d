"""`mapweave map` on one simulated agent: real-time factor, and voxel label accuracy with a noisy
segmentation source against the source's own per-point accuracy.

Data: a short simulated urban-canyon mission (one agent; :mod:`mapweave.sim`), written once per
run. The real-time factor is sensor time / wall time (and / CPU time of the process, for a shared
machine) of ``AgentPipeline.run`` with the default
configuration (keyframe scans integrated, no perception: OCR is timed by its own benchmark),
reference 2.0 (the issue's target; "faster than the sensor" on 2 cores). The label figure runs
with ``--every-frame`` and a LabelImageSource with 30 % of the pixels given a wrong class;
ground truth is the simulator's per-point labels (read here only, never by the pipeline): each
voxel's truth is the majority label of the true points falling in it (placed with the estimated
poses), the source's accuracy is that of the labels the projection hands to each point.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import machine


def simulate(folder: Path, duration: float, width: int = 320, height: int = 240) -> Path:
    """One-agent mission; returns the agent's bag folder."""
    from mapweave.sim.mission import MissionSpec, simulate_mission

    simulate_mission(
        MissionSpec(
            scenario="urban-canyon",
            agents=1,
            duration=duration,
            camera_width=width,
            camera_height=height,
            workers=1,
        ),
        folder,
        overwrite=True,
    )
    return folder / "uav0" / "bag"


def gt_points(bag: Path, traj) -> tuple[np.ndarray, np.ndarray, list]:
    """Every scan's points in the estimate's world frame (per-point time, estimated poses),
    their true labels (the simulator's labels.npz) and the raw scans."""
    from mapweave.io import open_input

    with np.load(bag.parent / "labels.npz") as z:
        labels, counts = z["labels"].astype(np.int64), z["counts"]
    starts = np.r_[0, np.cumsum(counts)]
    pts, lab, scans = [], [], []
    with open_input(bag) as reader:
        for k, scan in enumerate(reader.scans()):
            if k >= len(traj):
                break
            scans.append(scan)
            T = traj.interpolate(scan.stamp + scan.time_offsets)
            p = np.einsum("nij,nj->ni", T[:, :3, :3], scan.points.astype(float)) + T[:, :3, 3]
            pts.append(p)
            lab.append(labels[starts[k] : starts[k + 1]])
    return np.concatenate(pts), np.concatenate(lab), scans


def voxel_label_accuracy(voxel_map, points: np.ndarray, labels: np.ndarray) -> tuple[float, int]:
    """(accuracy, voxels compared): labelled occupied voxels whose argmax class equals the
    majority true label of the points in them."""
    keys = voxel_map.keys_of(points)
    order = np.lexsort((labels, keys))
    k, lab = keys[order], labels[order]
    start = np.flatnonzero(np.r_[True, (k[1:] != k[:-1]) | (lab[1:] != lab[:-1])])
    cnt = np.diff(np.r_[start, len(k)])
    vk, vl = k[start], lab[start]  # (voxel, label) groups, sorted by voxel
    best = np.lexsort((-cnt, vk))  # per voxel, the most frequent label first
    first = np.r_[True, vk[best][1:] != vk[best][:-1]]
    gt_keys, gt_lab = vk[best][first], vl[best][first]
    q = voxel_map.occupied()
    m = q.labels >= 0
    qk, ql = q.keys[m], q.labels[m]
    idx = np.searchsorted(gt_keys, qk)
    ok = (idx < len(gt_keys)) & (gt_keys[np.minimum(idx, len(gt_keys) - 1)] == qk)
    if not ok.any():
        return 0.0, 0
    return float(np.mean(gt_lab[idx[ok]] == ql[ok])), int(ok.sum())


def source_point_accuracy(bag: Path, scans: list, labels_per_scan: list, cfg) -> float:
    """Per-point accuracy of the segmentation source as the projection applies it (points at
    the scan time; the camera is 23 ms later, an approximation of the pipeline's step)."""
    from mapweave.io import open_input
    from mapweave.perception.projection import SemanticProjector
    from mapweave.perception.source_registry import source_from_config
    from mapweave.types import CameraFrame

    with np.load(bag.parent / "label_images.npz") as z:
        stamps, images = z["stamps"], z["labels"]
    with open_input(bag) as reader:
        cam = reader.camera_model()
    source, proj = source_from_config(cfg), SemanticProjector.from_config(cfg)
    hits = total = 0
    for k, (scan, lab) in enumerate(zip(scans, labels_per_scan, strict=True)):
        i = int(np.argmin(np.abs(stamps - scan.stamp)))
        if abs(stamps[i] - scan.stamp) > 0.06:
            continue
        frame = CameraFrame(
            stamps[i], np.zeros((*images[i].shape, 3), np.uint8), cam, labels=images[i], index=k
        )
        cloud = proj.label(scan.points, cam, source.probabilities(frame))
        hits += int((cloud.labels[cloud.mask] == lab[cloud.mask]).sum())
        total += int(cloud.mask.sum())
    return hits / max(total, 1)


def _row(name, value, unit, reference, ref_value):
    return {
        "name": name,
        "value": value,
        "unit": unit,
        "reference": reference,
        "reference_value": ref_value,
        "ratio": value / ref_value if ref_value else None,
        "machine": machine(),
    }


def run(quick: bool) -> list[dict]:
    from mapweave.config import MapweaveConfig
    from mapweave.eval.local_map import add_ate
    from mapweave.pipeline.agent import AgentPipeline

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        bag = simulate(Path(tmp) / "mission", 4.0 if quick else 12.0)
        AgentPipeline(MapweaveConfig(), perception=False, max_frames=3).run(bag)  # JIT warm-up
        t0, c0 = time.perf_counter(), time.process_time()
        res = AgentPipeline(MapweaveConfig(), perception=False, evaluate=add_ate).run(
            bag, Path(tmp) / "s1"
        )
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        rows.append(
            _row("map_realtime_factor", res.duration / wall, "x", "sensor rate (issue target)", 2.0)
        )
        # CPU seconds of this process: the figure on a machine shared with other jobs
        rows.append(
            _row(
                "map_realtime_factor_cpu_time",
                res.duration / cpu,
                "x",
                "sensor rate (issue target)",
                2.0,
            )
        )
        for stage, sec in res.timings.items():
            rows.append(
                _row(
                    f"map_stage_{stage}_per_frame",
                    sec / res.frames * 1e3,
                    "ms",
                    "sensor period",
                    100.0,
                )
            )
        cfg = MapweaveConfig()
        cfg.mapping.segmentation.error_rate = 0.3
        noisy = AgentPipeline(cfg, perception=False, every_frame=True).run(bag)
        pts, lab, scans = gt_points(bag, noisy.trajectory)
        acc, n = voxel_label_accuracy(noisy.submaps.merge(), pts, lab)
        counts = [len(s) for s in scans]
        per_scan = np.split(lab, np.cumsum(counts)[:-1])
        src = source_point_accuracy(bag, scans, per_scan, cfg)
        rows.append(
            _row(
                "voxel_label_accuracy_noisy30",
                acc,
                "fraction",
                "segmentation source per-point accuracy",
                src,
            )
        )
        rows.append(_row("voxels_compared", float(n), "voxels", "none", 0.0))
    return rows


if __name__ == "__main__":
    for r in run(quick=True):
        print(r)
