"""The run folder that every stage writes into and ``mapweave report`` reads (docs/run_folder.md).

::

    RUN/
      summary.json               format_version, name, created, labelset, stages, metrics
      agents/<name>/trajectory.tum   estimated poses of one agent (TUM)
      agents/<name>/gt.tum           its ground truth, when known (TUM)
      map.ply | map.npz          the (fused) map: x, y, z, label [, intensity]
      eval/<metric>.json         optional metric outputs (same JSON as ``mapweave eval --json``)
      report.html                written by ``mapweave report RUN``

Everything but ``summary.json`` is optional; a missing part is simply left out of the report.
:func:`write_summary` / :func:`add_stage_timing` / :func:`add_metrics` are what stages call.

A fused mission's run folder (``mapweave fuse`` and ``mapweave demo``) is written in one place,
:func:`write_run`, and adds the fusion state (``global_map.npz``, ``messages/``, ``graph.json``,
``mission.json``) that :func:`load_previous` reads back for ``fuse --update``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from mapweave.errors import InputError
from mapweave.io.atomic import atomic_write_text
from mapweave.io.versions import check_format_version, read_json
from mapweave.types import Trajectory

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
SUMMARY = "summary.json"


@dataclass
class AgentData:
    name: str
    estimate: Trajectory | None = None
    ground_truth: Trajectory | None = None


@dataclass
class RunData:
    """What a run folder holds, loaded."""

    path: Path
    summary: dict
    agents: list[AgentData] = field(default_factory=list)
    map_points: np.ndarray | None = None
    map_labels: np.ndarray | None = None
    evals: dict[str, dict] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return str(self.summary.get("name") or self.path.name)


def new_summary(name: str, labelset: str | None = None) -> dict:
    return {
        "format_version": FORMAT_VERSION,
        "name": name,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "labelset": labelset,
        "stages": [],
        "metrics": {},
    }


def read_summary(run: str | Path) -> dict:
    path = Path(run) / SUMMARY
    if not path.is_file():
        raise InputError(f"not a run folder: no {SUMMARY}", path=Path(run))
    doc = read_json(path, what="run summary")
    if not isinstance(doc, dict):
        raise InputError("expected a JSON object", path=path)
    check_format_version(doc.get("format_version"), FORMAT_VERSION, path=path, what="run summary")
    for key, kind in (("stages", list), ("metrics", dict)):
        if not isinstance(doc.setdefault(key, kind()), kind):
            raise InputError(f"must be a {kind.__name__}", path=path, field=key)
    return doc


def write_summary(run: str | Path, summary: dict) -> Path:
    path = Path(run) / SUMMARY
    summary = {"format_version": FORMAT_VERSION, **summary}
    atomic_write_text(path, json.dumps(summary, indent=2, default=float) + "\n")
    return path


def add_stage_timing(run: str | Path, stage: str, seconds: float, agent: str | None = None):
    """Append one stage's wall time to ``summary.json`` (created when absent)."""
    run = Path(run)
    doc = read_summary(run) if (run / SUMMARY).is_file() else new_summary(run.name)
    doc["stages"].append({"name": stage, "agent": agent, "seconds": float(seconds)})
    write_summary(run, doc)


def add_metrics(run: str | Path, key: str, values: dict) -> None:
    """Store ``values`` under ``metrics[key]`` in ``summary.json``."""
    run = Path(run)
    doc = read_summary(run) if (run / SUMMARY).is_file() else new_summary(run.name)
    doc["metrics"][key] = values
    write_summary(run, doc)


def load_run(run: str | Path) -> RunData:
    """Read a run folder (only ``summary.json`` is required)."""
    from mapweave.io.trajectory import read_tum

    run = Path(run)
    data = RunData(run, read_summary(run))
    agents_dir = run / "agents"
    if agents_dir.is_dir():
        for d in sorted(p for p in agents_dir.iterdir() if p.is_dir()):
            est, gt = d / "trajectory.tum", d / "gt.tum"
            data.agents.append(
                AgentData(
                    d.name,
                    read_tum(est) if est.is_file() else None,
                    read_tum(gt) if gt.is_file() else None,
                )
            )
    data.map_points, data.map_labels = _load_map(run)
    eval_dir = run / "eval"
    if eval_dir.is_dir():
        for f in sorted(eval_dir.glob("*.json")):
            data.evals[f.stem] = read_json(f, what="evaluation file")
    return data


def _load_map(run: Path):
    from mapweave.eval.files import read_cloud

    for name in ("map.npz", "map.ply", "map.pcd"):
        p = run / name
        if p.is_file():
            fields = read_cloud(p)
            labels = fields.get("label", fields.get("labels"))
            return fields["points"], None if labels is None else np.asarray(labels).astype(int)
    return None, None


# ----------------------------------------------------------- fused missions (fuse, demo)
#: ``mission.json`` of a fused mission's run folder: the sessions fused and their order
MISSION_FORMAT = "mapweave.mission"
MISSION_FORMAT_VERSION = 1


def load_previous(out: Path, cfg):
    """The state of an earlier ``fuse`` in ``out`` (agents, pose graph, global map)."""
    from types import SimpleNamespace

    from mapweave.fusion.em_fusion import EMVoxelFusion
    from mapweave.fusion.global_map import GlobalMap
    from mapweave.graph.incremental import IncrementalPoseGraph
    from mapweave.pipeline.session import load_local_map

    f = out / "mission.json"
    if not f.is_file():
        raise InputError("not a fuse output folder (no mission.json)", path=out)
    doc = read_json(f, what="mission file")
    if not isinstance(doc, dict) or doc.get("format") != MISSION_FORMAT:
        raise InputError(f"expected {MISSION_FORMAT}", path=f, field="format")
    check_format_version(
        doc.get("format_version"), MISSION_FORMAT_VERSION, path=f, what="mission file"
    )
    if not isinstance(doc.get("sessions"), list):
        raise InputError("expected a list of session folders", path=f, field="sessions")
    agents = [load_local_map(p) for p in doc["sessions"]]
    graph = IncrementalPoseGraph.from_config(cfg.graph)  # its first solve is batch LM
    graph.load_dict(read_json(out / "graph.json", what="pose graph file"))
    vs = agents[0].submaps.voxel_size
    model = agents[0].submaps.semantic_model
    gmap = GlobalMap.load(
        out, EMVoxelFusion.from_config(cfg.fusion, voxel=vs, semantic_model=model)
    )
    return SimpleNamespace(agents=agents, graph=graph, global_map=gmap)


def write_run(out: Path, res, metrics: dict, *, name: str, overwrite: bool = False) -> None:
    """A fused mission's run folder (``mapweave fuse``'s layout: map.ply, global_map.npz +
    messages/, agents/<a>/trajectory.tum and gt.tum, graph.json, mission.json, summary.json
    with ``metrics.fusion`` = ``metrics``); fresh folders appear complete or not at all.

    An existing run folder is updated in place (``--update``: each file replaced atomically)
    unless ``overwrite``; with it, only a run folder mapweave wrote is replaced."""
    from mapweave.io.atomic import atomic_dir, write_marker
    from mapweave.io.outputs import RUN, check_replaceable

    if out.exists() and (out / "mission.json").is_file() and not overwrite:
        check_replaceable(out, RUN)
        write_marker(out, RUN)  # a run folder written before the marker existed gets it
        _write_files(out, res, metrics, name)
        return
    with atomic_dir(out, kind=RUN, overwrite=overwrite) as tmp:
        _write_files(tmp, res, metrics, name)


def _write_files(folder: Path, res, metrics: dict, name: str) -> None:
    from mapweave.io.ply import write_ply
    from mapweave.io.trajectory import write_tum
    from mapweave.pipeline.mission import world_ground_truth

    gm = res.global_map
    labelset = next((a.labelset for a in res.agents if a.labelset is not None), None)
    gm.save(folder)
    v = gm.voxels
    if v is not None and len(v):
        C = v.class_probs.shape[1]
        labelled = v.class_probs.max(axis=1) > 1.0 / C + 1e-3
        label = np.where(labelled, v.labels, -1).astype(np.int32)
        rgb = _colours(labelset, label)
        write_ply(
            folder / "map.ply",
            {
                "x": v.centers[:, 0].astype(np.float32),
                "y": v.centers[:, 1].astype(np.float32),
                "z": v.centers[:, 2].astype(np.float32),
                "label": label,
                "red": rgb[:, 0],
                "green": rgb[:, 1],
                "blue": rgb[:, 2],
            },
        )
    for a in res.agents:
        if a.agent in res.unanchored:
            continue
        write_tum(folder / "agents" / a.agent / "trajectory.tum", res.trajectory(a))
        gt = world_ground_truth(a)
        if gt is not None:
            write_tum(folder / "agents" / a.agent / "gt.tum", gt)
    atomic_write_text(folder / "graph.json", json.dumps(res.graph.to_dict()))
    atomic_write_text(
        folder / "mission.json",
        json.dumps(
            {
                "format": MISSION_FORMAT,
                "format_version": MISSION_FORMAT_VERSION,
                "sessions": [str(a.session.path.resolve()) for a in res.agents],
                "order": gm.order,
                "unanchored": res.unanchored,
            },
            indent=2,
        ),
    )
    summary = new_summary(name, labelset)
    summary["stages"] = [
        {"name": k, "agent": None, "seconds": float(s)} for k, s in res.timings.items()
    ]
    summary["metrics"] = {"semantics": _semantics(res.agents), "fusion": metrics}
    write_summary(folder, summary)


def _semantics(agents) -> dict:
    """``metrics.semantics`` of the fused map: the sessions' combined (oracle if any is)."""
    from mapweave.pipeline.session import combined_semantics

    return combined_semantics([a.semantics for a in agents], [a.agent for a in agents])


def _colours(labelset: str | None, label: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours of the labels in ``labelset`` (grey for -1 and unknown ids)."""
    from mapweave.labels import load_labelset

    out = np.full((len(label), 3), 128, np.uint8)
    if labelset:
        lut = np.asarray(load_labelset(labelset).color_lut(), np.uint8)
        ok = (label >= 0) & (label < len(lut))
        out[ok] = lut[label[ok]]
    return out


def fresh_work_folder(out: Path) -> Path:
    """The demo's scratch folder ``.NAME.work`` beside ``out``, new and empty but for its
    marker: the simulated mission and the agents' sessions go there and stay after the run
    (the run folder's ``mission.json`` names the sessions, for ``fuse --update``). One left by
    an earlier demo of the same ``out`` is removed first (with a warning when ``out`` does not
    exist: that demo was interrupted); a folder of that name the demo did not make is an
    InputError (:func:`mapweave.io.outputs.check_replaceable`)."""
    import shutil

    from mapweave.io.atomic import write_marker
    from mapweave.io.outputs import DEMO_WORK, check_replaceable

    work = out.parent / f".{out.name}.work"
    if work.exists():
        if not work.is_dir():
            raise InputError("demo work path exists and is not a folder", path=work)
        check_replaceable(work, DEMO_WORK)
        if not out.exists():
            log.warning("removed %s, left by an interrupted demo", work)
        shutil.rmtree(work)
    work.mkdir(parents=True)
    write_marker(work, DEMO_WORK)
    return work
