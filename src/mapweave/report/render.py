"""One self-contained HTML report of a run folder: inline CSS, figures as base64 PNG, no network.

Sections: summary, trajectories (ATE/RPE per agent against its ground truth, with a top-view
plot), the map coloured by class (with MME/MPV when asked), every metric stored in
``summary.json`` or ``eval/*.json`` as tables, and per-stage timings. A small inline script
records script errors into ``<pre id="report-errors">`` so a headless browser test can see them.
"""

from __future__ import annotations

import base64
import html
import logging
import math
from pathlib import Path

from mapweave.io.atomic import atomic_write_text
from mapweave.report import figures
from mapweave.report.calibration_section import calibration_section
from mapweave.report.run_folder import RunData, load_run

log = logging.getLogger(__name__)

FORMAT_VERSION = 1

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:2rem auto;max-width:70rem;
color:#222;padding:0 1rem}h1{margin-bottom:.2rem}h2{border-bottom:2px solid #ddd;padding-bottom:
.2rem;margin-top:2rem}table{border-collapse:collapse;margin:.6rem 0 1rem}th,td{border:1px solid
#ccc;padding:.25rem .6rem;text-align:right}th{background:#f3f3f3}td.k,th.k{text-align:left}
img{max-width:100%;height:auto;border:1px solid #eee}.oracle{background:#b00020;color:#fff;
padding:.6rem 1rem;font-weight:bold;border-radius:4px}.muted{color:#777}.grid{display:flex;
flex-wrap:wrap;gap:1rem}.grid figure{margin:0;flex:1 1 28rem}#report-errors:empty{display:none}
"""

ERROR_HOOK = """<script>
(function(){var out=document.getElementById('report-errors');
function note(m){out.textContent+=m+'\\n';}
window.addEventListener('error',function(e){note('error: '+e.message);});
window.addEventListener('unhandledrejection',function(e){note('rejection: '+e.reason);});
document.documentElement.dataset.reportLoaded='1';})();
</script>"""


def _e(x) -> str:
    return html.escape(str(x))


def _fmt(v) -> str:
    if isinstance(v, bool) or v is None:
        return "-" if v is None else str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        return f"{v:.4g}" if abs(v) >= 1e4 or (v != 0 and abs(v) < 1e-3) else f"{v:.4f}"
    if isinstance(v, list | tuple) and all(not isinstance(x, dict | list) for x in v):
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<figure><img alt="{_e(alt)}" src="data:image/png;base64,{data}"></figure>'


def _kv_table(d: dict) -> str:
    rows = "".join(
        f'<tr><td class="k">{_e(k)}</td><td>{_e(_fmt(v))}</td></tr>' for k, v in d.items()
    )
    return f"<table>{rows}</table>"


def _rows_table(rows: list[dict]) -> str:
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    head = "".join(f"<th>{_e(c)}</th>" for c in cols)
    body = "".join(
        "<tr>" + "".join(f"<td>{_e(_fmt(r.get(c)))}</td>" for c in cols) + "</tr>" for r in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def render_value(title: str, value, level: int = 3) -> str:
    """A metric block: scalars as a key/value table, lists of records as a table, recursively."""
    h = f"<h{min(level, 6)}>{_e(title)}</h{min(level, 6)}>"
    if isinstance(value, dict):
        flat = {
            k: v
            for k, v in value.items()
            if not isinstance(v, dict | list)
            or (isinstance(v, list) and not any(isinstance(x, dict | list) for x in v))
        }
        parts = [_kv_table(flat)] if flat else []
        parts += [render_value(k, v, level + 1) for k, v in value.items() if k not in flat]
        return h + "".join(parts)
    if isinstance(value, list) and value and all(isinstance(x, dict) for x in value):
        return h + _rows_table(value)
    return h + f"<p>{_e(_fmt(value))}</p>"


def _trajectory_section(run: RunData) -> str:
    from mapweave.errors import InputError
    from mapweave.eval.trajectory import Alignment, ate, rpe

    if not run.agents:
        return ""
    rows, plots = [], []
    for a in run.agents:
        row = {"agent": a.name, "poses": 0 if a.estimate is None else len(a.estimate)}
        aligned = None
        if a.estimate is not None and a.ground_truth is not None:
            try:
                res = ate(a.ground_truth, a.estimate, align=Alignment.se3, max_diff=0.02)
                rel = rpe(a.ground_truth, a.estimate, delta=1)
                row.update(
                    {
                        "ATE rmse (m)": res.stats.rmse,
                        "ATE mean (m)": res.stats.mean,
                        "ATE max (m)": res.stats.max,
                        "RPE rmse (m/frame)": rel.stats.rmse,
                        "matched": res.matched,
                    }
                )
                aligned = a.estimate.poses[:, :3, 3] @ res.T_align[:3, :3].T + res.T_align[:3, 3]
            except InputError as e:
                row["note"] = e.bare_message
        elif a.ground_truth is None:
            row["note"] = "no ground truth"
        rows.append(row)
        plots.append(
            _img(
                figures.trajectory_plot(a.name, a.estimate, a.ground_truth, aligned),
                f"trajectory of {a.name}",
            )
        )
    return (
        "<h2>Trajectories</h2>"
        + _rows_table(rows)
        + '<p class="muted">ATE after SE(3) Umeyama alignment; RPE over consecutive poses.</p>'
        + f'<div class="grid">{"".join(plots)}</div>'
    )


def _map_section(run: RunData, map_quality: bool) -> str:
    if run.map_points is None:
        return ""
    from mapweave.labels import load_labelset

    ls = None
    if run.map_labels is not None:
        try:
            ls = load_labelset(run.summary.get("labelset") or "garage8")
        except Exception as e:  # noqa: BLE001 - a bad label set only loses the colours
            log.warning("label set not usable (%s); colouring by height", e)
    out = "<h2>Map</h2>" + _img(
        figures.map_topdown(run.map_points, run.map_labels, ls), "map, top view"
    )
    if map_quality:
        from mapweave.eval.map_quality import map_quality_table

        rows = [q.to_dict() for q in map_quality_table(run.map_points)]
        out += render_value("Map quality (MME / MPV)", rows, 3)
    return out


def _timings_section(stages: list[dict]) -> str:
    if not stages:
        return ""
    total = sum(float(s.get("seconds", 0.0)) for s in stages)
    return (
        "<h2>Timings</h2>"
        + _rows_table(stages)
        + f"<p>total: {_e(_fmt(total))} s</p>"
        + _img(figures.timings_bar(stages), "timings")
    )


def oracle_banner(semantics) -> str:
    """The banner of a run whose classes came from ground truth (``metrics.semantics.oracle``,
    docs/run_folder.md), else nothing."""
    if not isinstance(semantics, dict) or not semantics.get("oracle"):
        return ""
    src = f"image: {semantics.get('image', '?')}, lidar: {semantics.get('lidar', '?')}"
    return (
        '<p class="oracle" id="oracle-banner">ground-truth semantics: the classes of this map '
        f"come from the simulator's labels ({_e(src)}); an upper bound, not what a robot's "
        "segmenters give</p>"
    )


def render_report(run: RunData, *, map_quality: bool = False) -> str:
    """The report of a loaded run as one HTML string."""
    s = run.summary
    head = {
        "run": run.name,
        "created": s.get("created", "-"),
        "label set": s.get("labelset"),
        "agents": len(run.agents),
        "map points": None if run.map_points is None else len(run.map_points),
    }
    metrics = "".join(render_value(k, v) for k, v in s.get("metrics", {}).items())
    metrics += "".join(render_value(k, v) for k, v in run.evals.items())
    body = [
        f"<h1>mapweave report: {_e(run.name)}</h1>",
        '<pre id="report-errors"></pre>',
        oracle_banner(s.get("metrics", {}).get("semantics")),
        _kv_table(head),
        _trajectory_section(run),
        _map_section(run, map_quality),
        "<h2>Metrics</h2>" + metrics if metrics else "",
        calibration_section(s.get("metrics", {}).get("semantics")),
        _timings_section(s.get("stages", [])),
    ]
    return (
        "<!DOCTYPE html>\n"
        f"<!-- mapweave report format {FORMAT_VERSION} -->\n"
        '<html lang="en"><head><meta charset="utf-8">'
        f"<title>mapweave report: {_e(run.name)}</title><style>{CSS}</style></head>"
        f"<body>{''.join(body)}{ERROR_HOOK}</body></html>\n"
    )


def write_report(
    run_dir: str | Path, out: str | Path | None = None, *, map_quality: bool = False
) -> Path:
    """Render ``RUN/report.html`` (or ``out``) atomically and return its path."""
    run = load_run(run_dir)
    path = Path(out) if out is not None else Path(run_dir) / "report.html"
    atomic_write_text(path, render_report(run, map_quality=map_quality))
    log.info("report written to %s", path)
    return path
