"""A fused mission end to end into a run folder: ``mapweave fuse`` and ``mapweave demo``.

:func:`run_fuse` fuses mapped sessions (optionally onto an earlier fuse in the same folder);
:func:`run_demo` simulates the demo's mission, maps every agent, fuses, evaluates against the
simulator's ground truth and writes the HTML report. Both evaluate with
:class:`~mapweave.eval.mission.MissionEvaluation` and write the run folder with
:func:`~mapweave.report.run_folder.write_run`; they log, never print (the commands print the
tables).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from mapweave.eval.mission import MissionEvaluation
from mapweave.report.run_folder import fresh_work_folder, load_previous, write_run

#: ``progress(step, done, total)``
Progress = Callable[[str, int, int], None]


@dataclass
class MissionRun:
    """What a fused mission's run produced."""

    #: the :class:`~mapweave.pipeline.mission.MissionResult`
    result: object
    evaluation: MissionEvaluation
    #: the run folder
    out: Path
    #: the HTML report (the demo writes one)
    report: Path | None = None


def run_fuse(
    out: Path,
    sessions: Sequence[Path],
    cfg,
    *,
    update: bool = False,
    overwrite: bool = False,
    progress: Progress | None = None,
    scheduler: str = "local",
    address: str | None = None,
) -> MissionRun:
    """Match, register, optimise and EM-fuse the sessions' maps into the run folder ``out``;
    with ``update`` (and ``out`` there) onto the global map an earlier fuse left in it.
    ``scheduler="dask"``: the voxel fusion runs tile by tile on the dask cluster at
    ``address`` (default: a LocalCluster here; :mod:`mapweave.pipeline.dask_fusion`)."""
    from mapweave.pipeline.mission import MissionPipeline

    previous = load_previous(out, cfg) if update and out.exists() else None
    if scheduler == "dask":
        from mapweave.pipeline.dask_fusion import dask_client, gathered, run_each, wrapper

        with dask_client(address) as client:
            pipe = MissionPipeline(cfg, fusion_wrapper=wrapper(client), run_each=run_each(client))
            res = gathered(pipe.run_mission(sessions, progress=progress, previous=previous))
    else:
        res = MissionPipeline(cfg).run_mission(sessions, progress=progress, previous=previous)
    ev = MissionEvaluation.from_result(res)
    write_run(out, res, ev.as_dict(), name=out.name, overwrite=overwrite)
    return MissionRun(res, ev, out)


def demo_overrides(quick: bool) -> dict:
    """The demo's config overrides (applied after a ``--config`` file; ``MAPWEAVE__*``
    variables still override them): landmarks on (paper 000 §3.2-3.4: OCR on the keyframe
    images of the demo's 640 x 480 camera, its text detector at the image's own resolution,
    ``landmarks.ocr.det_min_side: 480`` instead of upsampling to 736, which halves its cost,
    one onnxruntime thread in the landmark worker beside mapping; keyframes sharing one
    landmark are candidates, ``fusion.match_min_shared: 1``, as the demo's 4 s quick flights
    read one or two signs, at most 2 per keyframe, ``fusion.match_max_candidates: 2`` (every
    quick keyframe pair of uav1 and uav2 shares CAFE LUNA: with 5, 16 registrations where 12
    do): docs/landmarks.md "In the demo"); every scan between keyframes
    labels the voxels of its
    keyframe's submap (``pipeline.label_every: 1``: the simulator's label images cost ~3 ms
    a scan, and with one labelled view per voxel and agent two agents that disagree tie at
    the camera's fixed confidence, which fusion cannot resolve); for ``--quick`` keyframes by
    time as well (its 4 s flights cover a few metres)."""
    from mapweave.sim.routes import DEMO_CAMERA

    out: dict = {
        "pipeline": {"perception": True, "label_every": 1},
        "landmarks": {"ocr": {"det_min_side": DEMO_CAMERA[1], "threads": 1}},
        "fusion": {"match_min_shared": 1, "match_max_candidates": 2},
    }
    if quick:
        out["sync"] = {"keyframe_interval": 1.0}
    return out


def run_demo(
    out: Path,
    cfg,
    *,
    quick: bool,
    seed: int,
    agents: int,
    duration: float,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> MissionRun:
    """Simulate the demo's mission (:func:`mapweave.sim.routes.simulate_demo`) in a fresh work
    folder beside ``out``, map every agent, fuse, evaluate against the simulator's ground truth
    (also the maps: :func:`mapweave.sim.truth.ground_truth_maps`), write the run folder ``out``
    and its HTML report. ``cfg`` should carry :func:`demo_overrides`."""
    from mapweave.eval.local_map import add_ate
    from mapweave.pipeline.mission import MissionPipeline
    from mapweave.report.render import write_report
    from mapweave.sim.routes import DEMO_CAMERA, simulate_demo
    from mapweave.sim.truth import ground_truth_maps

    t0 = time.perf_counter()
    work = fresh_work_folder(out)
    mission = work / "mission"
    simulate_demo(
        mission,
        quick=quick,
        seed=seed,
        agents=agents,
        duration=duration,
        progress=progress,
        camera=DEMO_CAMERA,
        image_format="jpeg",
    )
    bags = sorted(mission.glob("*/bag"))
    res = MissionPipeline(cfg, evaluate=add_ate).run_mission(
        bags, work / "sessions", progress=progress
    )
    ev = MissionEvaluation.from_result(res)
    maps = ground_truth_maps(res, mission)
    ev.labels, ev.markers = maps["labels"], maps["markers"]
    ev.wall_s = time.perf_counter() - t0
    write_run(out, res, ev.as_dict(), name=out.name, overwrite=overwrite)
    return MissionRun(res, ev, out, write_report(out))
