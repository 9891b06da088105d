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
