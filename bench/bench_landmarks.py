"""Text landmarks on the simulated mission (issue 5 targets) and perception time per keyframe.

Data: the simulator's urban-canyon mission, simulated here (or read from the folder named by
``MAPWEAVE_BENCH_MISSION``, which must hold a mission simulated with the same spec; its camera is
read from its mission.json). Quick: two agents of 25 s simulated, the pipeline run on ``uav1``
only (it flies past the hall's signs); full: the default mission (3 agents, 60 s each), every
agent. **Camera**: 1024 x 768 at the default 80 deg (f = 610 px; a 1 MP camera, as on real
mapping rigs) instead of MissionSpec's 512 x 384 default: at 512 x 384 a 0.4 m plate at 14 m is
9 px tall (digits ~6 px) and rapidocr reads none of the passed house numbers nor the 0.4 m
street-name plates (measured: full recall 1/7 at 512 x 384 against 5/7 at 1024 x 768, same
code). The 1 MP camera costs simulation time (default mission 566 s wall against 307 s at
load 2.5-4) and bag size (4.4 GB against 1.2 GB), which is why it is not MissionSpec's default.
Each agent goes through the real ``AgentPipeline`` with perception on (OCR on keyframe images
only: the keyframe count is a row; boxes placed with the LiDAR scans 2 s before to 6 s after
the image, :mod:`mapweave.perception.support`; lines without LiDAR support triangulated from
the rays of their keyframe and of 2x crops of the frames 0.5 s and 1 s before it,
:mod:`mapweave.perception.triangulation`, ``neighbours`` and ``triangulate`` rows) and its
session is scored by
:func:`mapweave.sim.landmark_truth.evaluate_sim_session` (a sign is *passed* when seen whole,
unoccluded, from its front within 15 m at a keyframe, with the ground-truth camera pose).
Counts are pooled over agents before the ratios are taken.

Reference values: the issue's targets (recall >= 0.8, median position error <= 0.5 m,
precision >= 0.95). Stage times (mean wall ms per keyframe image; ``perception_cpu`` is process
CPU seconds of all threads, the load-independent figure; 2 onnxruntime threads) are compared
with the mean sensor time between keyframes: perception keeps up with the mission when the
per-keyframe total is below it. Wall times grow with the machine's load (a row gives the load
average at the end of the run).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from bench.common import result

STAGES = (
    "preprocess", "ocr", "detector", "fiducials", "support", "localize", "merge", "neighbours",
    "triangulate",
)  # fmt: skip
TARGETS = {"recall": 0.8, "error": 0.5, "precision": 0.95}


CAMERA = {"camera_width": 1024, "camera_height": 768}  # see the module doc


def _spec(quick: bool):
    from mapweave.sim.mission import MissionSpec

    if quick:
        return MissionSpec(agents=2, duration=25.0, workers=1, **CAMERA)
    return MissionSpec(workers=2, **CAMERA)


def _mission(quick: bool, tmp: Path) -> Path:
    from mapweave.sim.mission import simulate_mission

    given = os.environ.get("MAPWEAVE_BENCH_MISSION")
    if given:
        return Path(given)
    simulate_mission(_spec(quick), tmp / "mission")
    return tmp / "mission"


def _run_agent(mission: Path, agent: str, out: Path):
    """(pipeline, evaluation) of one agent's bag with perception on keyframes."""
    from mapweave.config import MapweaveConfig
    from mapweave.pipeline.agent import AgentPipeline
    from mapweave.sim.landmark_truth import evaluate_sim_session

    cfg = MapweaveConfig()
    cfg.landmarks.detector.fiducials = "DICT_APRILTAG_36h11"  # time the fiducial stage too
    pipe = AgentPipeline.from_config(cfg, agent=agent, perception=True)
    res = pipe.run(mission / agent / "bag", out / agent, overwrite=True)
    sensor_s = float(res.trajectory.stamps[-1] - res.trajectory.stamps[0])
    return pipe, evaluate_sim_session(out / agent, mission), sensor_s


def run(quick: bool) -> list[dict]:
    agents = ["uav1"] if quick else ["uav0", "uav1", "uav2"]
    with tempfile.TemporaryDirectory(prefix="bench_landmarks_") as tmp:
        mission = _mission(quick, Path(tmp))
        runs = [_run_agent(mission, a, Path(tmp) / "sessions") for a in agents]
        cam = json.loads((mission / "mission.json").read_text())["sensors"]["camera"]
        demo = _demo_rows(Path(tmp) / "demo")
    return _rows(runs, quick, f"{cam['width']}x{cam['height']}") + demo


def _demo_rows(tmp: Path) -> list[dict]:
    """The demo's landmark cost (issue 16 item 3): ``demo --quick``'s mission (3 agents x 4 s,
    the demo's 640 x 480 JPEG camera) mapped with the demo's configuration, its text detector
    at the image's 480 px, against the default 736 px (rapidocr's own upsampling) on the same
    bags in the same run. CPU seconds per keyframe of the landmark stages (the worker thread's,
    one onnxruntime thread: all of OCR's CPU) and the text landmarks each found."""
    from mapweave.config import load_config
    from mapweave.pipeline.agent import AgentPipeline
    from mapweave.report.mission_run import demo_overrides
    from mapweave.sim.routes import DEMO_CAMERA, simulate_demo

    simulate_demo(
        tmp / "mission", quick=True, seed=0, agents=3, duration=4.0, camera=DEMO_CAMERA,
        image_format="jpeg",
    )  # fmt: skip
    out = {}
    for side in (DEMO_CAMERA[1], 736):
        cfg = load_config(None, demo_overrides(True), environ={})
        cfg.landmarks.ocr.det_min_side = side
        cpu = images = texts = 0
        for bag in sorted((tmp / "mission").glob("*/bag")):
            pipe = AgentPipeline.from_config(cfg, agent=bag.parent.name, perception=True)
            res = pipe.run(bag)
            st = pipe.landmark_stage
            cpu += sum(v for k, v in st.stage_cpu.items() if k != "support")
            images += st.images
            texts += sum(lm.kind == "text" for lm in res.landmarks)
        out[side] = (cpu / max(images, 1), images, texts)
    (cpu, images, texts), (ref, _, ref_texts) = out[DEMO_CAMERA[1]], out[736]
    ref_name = "det_min_side 736 (default), same bags"
    return [
        result("landmarks_demo_cpu_per_keyframe", cpu, "cpu-s", ref_name, ref,
               keyframes=images, load_average=os.getloadavg()[0]),
        result("landmarks_demo_text_landmarks", texts, "count", ref_name, ref_texts),
    ]  # fmt: skip


def _rows(runs, quick: bool, camera: str) -> list[dict]:
    passed = sum(ev.score.passed for _, ev, _ in runs)
    found = sum(ev.score.found for _, ev, _ in runs)
    n_lm = sum(ev.score.landmarks for _, ev, _ in runs)
    correct = sum(ev.score.correct for _, ev, _ in runs)
    errors = np.concatenate([ev.score.errors for _, ev, _ in runs])
    images = sum(p.landmark_stage.images for p, _, _ in runs)
    keyframes = sum(len(p.keyframes) for p, _, _ in runs)
    sensor_s = sum(s for _, _, s in runs)
    tag = "quick: uav1 25 s" if quick else "default mission, 3 agents x 60 s"
    tag += f", camera {camera}"
    ref = f"issue 5 target ({tag})"
    rows = [
        result("landmarks_text_recall", found / passed if passed else math.nan, "fraction", ref,
               TARGETS["recall"], passed_signs=passed, found=found),
        result("landmarks_median_position_error",
               float(np.median(errors)) if len(errors) else math.nan, "m", ref, TARGETS["error"]),
        result("landmarks_text_precision", correct / n_lm if n_lm else math.nan, "fraction", ref,
               TARGETS["precision"], text_landmarks=n_lm, correct=correct),
        result("landmarks_keyframe_images", images, "count", "keyframes", keyframes),
    ]  # fmt: skip
    interval = sensor_s / max(keyframes, 1)
    wall = {s: sum(p.landmark_stage.stage_wall.get(s, 0.0) for p, _, _ in runs) for s in STAGES}
    cpu = sum(sum(p.landmark_stage.stage_cpu.values()) for p, _, _ in runs)
    per = max(images, 1)
    for s in STAGES:
        rows.append(
            result(f"landmarks_{s}_time", 1e3 * wall[s] / per, "ms", "keyframe interval (ms)",
                   1e3 * interval)
        )  # fmt: skip
    rows.append(
        result("landmarks_perception_time", 1e3 * sum(wall.values()) / per, "ms",
               "keyframe interval (ms)", 1e3 * interval)
    )  # fmt: skip
    ocr_cpu = sum(p.landmark_stage.stage_cpu.get("ocr", 0.0) for p, _, _ in runs)
    rows.append(
        result("landmarks_ocr_cpu", 1e3 * ocr_cpu / per, "cpu-ms", "keyframe interval (ms)",
               1e3 * interval)
    )  # fmt: skip
    rows.append(
        result("landmarks_perception_cpu", 1e3 * cpu / per, "cpu-ms", "keyframe interval (ms)",
               1e3 * interval, load_average=os.getloadavg()[0])
    )  # fmt: skip
    return rows


if __name__ == "__main__":
    import sys

    for r in run(quick="--full" not in sys.argv):
        print(r)
