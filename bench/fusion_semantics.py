"""Does fusion correct the robots' mistakes with learned semantics? (issue 16 item 4)

One simulated ``mapweave demo`` mission (``--quick``'s or the default one, seed 0) is mapped
and fused under several semantic settings, each with the demo's own configuration
(:func:`mapweave.report.mission_run.demo_overrides`) and only the semantics changed; the local
maps are each agent's session map as a run without fusion builds it (fusion never writes back
into them). Scored by :func:`mapweave.eval.mission.label_accuracy` on the co-labelled overlap
(voxels two or more agents labelled), true class from the simulator's world surfaces:

* ``learned``: the shipped camera segmenter (``urban``, calibrated) and the shipped LiDAR
  segmenter that fits the scans (``point_segmentation.model: auto``), with the mapping's
  defaults;
* ``learned_camera``: the camera segmenter alone (no LiDAR classes);
* ``learned_views`` / ``learned_camera_views``: the same with the viewpoint weighting of eq.
  (9) (``mapping.semantic_view_angle_deg`` = :data:`VIEW_ANGLE`);
* ``labels``: the simulator's label images (ground truth, an oracle): the upper bound of the
  camera-only settings; ``labels_lidar``: with the simulator's per-point labels as the LiDAR
  source too (``point_segmentation.source: labels``), the upper bound of ``learned*``.

Target (issue 16): fused >= local + 0.02 for every agent and >= 0.95 absolute. Rows per setting
and agent: fused accuracy against the local map's, corrected against broken voxels; per
setting the smallest gain over the agents against the 0.02 target and the smallest fused
accuracy against 0.95.

``python -m bench.fusion_semantics [--full] [SETTING ...]`` runs it alone and prints the rows.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from bench.common import result

VIEW_ANGLE = 5.0
_CAMERA = {"mapping": {"segmentation": {"source": "onnx", "model": "urban"}}}
_LABELS = {"mapping": {"segmentation": {"source": "labels"}}}
SETTINGS = {
    "learned": (_CAMERA, {"source": "onnx", "model": "auto"}, 0.0),
    "learned_camera": (_CAMERA, {"source": "none"}, 0.0),
    "learned_views": (_CAMERA, {"source": "onnx", "model": "auto"}, VIEW_ANGLE),
    "learned_camera_views": (_CAMERA, {"source": "none"}, VIEW_ANGLE),
    "labels": (_LABELS, {"source": "none"}, 0.0),
    "labels_lidar": (_LABELS, {"source": "labels"}, 0.0),
}
#: What ``python -m bench fusion`` runs (the camera-only variants: ``python -m
#: bench.fusion_semantics learned_camera ...``).
BENCH_SETTINGS = ("learned", "learned_views", "labels_lidar")


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _config(setting: str, quick: bool):
    from mapweave.config import load_config
    from mapweave.report.mission_run import demo_overrides

    image, point, angle = SETTINGS[setting]
    over = _merge(demo_overrides(quick), image)
    over = _merge(
        over, {"point_segmentation": point, "mapping": {"semantic_view_angle_deg": angle}}
    )
    return load_config(None, over)


def evaluate(settings, quick: bool, work: Path):
    """Yields ``(setting, label_accuracy)`` of each setting on one simulated demo mission
    (simulated once, mapped and fused once per setting)."""
    from mapweave.eval.local_map import add_ate
    from mapweave.pipeline.mission import MissionPipeline
    from mapweave.sim.routes import simulate_demo
    from mapweave.sim.truth import ground_truth_maps

    mission = work / "mission"
    simulate_demo(mission, quick=quick, seed=0, agents=3, duration=40.0)
    bags = sorted(mission.glob("*/bag"))
    for s in settings:
        t0 = time.perf_counter()
        res = MissionPipeline(_config(s, quick), evaluate=add_ate).run_mission(
            bags, work / f"sessions_{s}"
        )
        lab = ground_truth_maps(res, mission)["labels"]
        lab["wall_s"] = time.perf_counter() - t0
        yield s, lab


def rows(labels: dict[str, dict], tag: str) -> list[dict]:
    out = []
    for s, lab in labels.items():
        per = lab.get("per_agent_co_labelled", [])
        for r in per:
            name = f"fusion_{tag}_{s}_{r['agent']}_colabelled"
            out += [
                result(
                    f"{name}_accuracy",
                    r["accuracy_after"],
                    "",
                    "local map",
                    r["accuracy_before"],
                    voxels=r["voxels"],
                ),
                result(f"{name}_corrected", r["corrected"], "voxels", "broken", r["broken"]),
            ]
        if per:
            gain = min(r["accuracy_after"] - r["accuracy_before"] for r in per)
            low = min(r["accuracy_after"] for r in per)
            out += [
                result(f"fusion_{tag}_{s}_min_gain", gain, "", "target (issue 16)", 0.02),
                result(f"fusion_{tag}_{s}_min_fused_accuracy", low, "", "target (issue 16)", 0.95),
            ]
    return out


def run(quick: bool, settings=tuple(SETTINGS)) -> list[dict]:
    tag = "demo_quick" if quick else "demo"
    with tempfile.TemporaryDirectory() as tmp:
        return rows(dict(evaluate(settings, quick, Path(tmp))), tag)


def main(argv: list[str]) -> None:
    quick = "--full" not in argv
    settings = tuple(a for a in argv if a != "--full") or tuple(SETTINGS)
    tag = "demo_quick" if quick else "demo"
    with tempfile.TemporaryDirectory() as tmp:
        for s, lab in evaluate(settings, quick, Path(tmp)):
            print(f"{s}: {lab['co_labelled_voxels']} co-labelled voxels, {lab['wall_s']:.0f} s")
            for row in rows({s: lab}, tag):
                extra = f" ({row['voxels']} voxels)" if "voxels" in row else ""
                print(f"  {row['name']}: {row['value']:.4f} vs {row['reference']} "
                      f"{row['reference_value']:.4f}{extra}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
