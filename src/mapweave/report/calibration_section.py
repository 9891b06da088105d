"""The report's "Segmenter calibration" section: reliability diagrams and expected calibration
error of the segmenters a run used (issue 16), from the ``calibration`` entry that
``scripts/calibrate_segmenters.py`` writes into each shipped model's JSON.

Self-contained (its own HTML and figure): the run's ``metrics.semantics`` names the models
(``image``, ``lidar``); a shipped model with a calibration gets a row and a diagram, a path,
``labels`` or ``none`` is skipped, and a run that names no model (or an older run without
``metrics.semantics``) gets no section (:func:`calibration_section` returns "").
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import numpy as np


def shipped_calibrations(names: dict | None = None) -> dict[str, dict]:
    """``kind:name`` -> calibration entry of the shipped models (those ``names`` gives as
    ``image`` / ``lidar`` when given) that have one."""
    from mapweave.perception.image_segmenter import SHIPPED
    from mapweave.perception.point_segmenter import shipped_models

    paths = {f"image:{n}": _image_path(n) for n in SHIPPED}
    paths |= {f"point:{n}": p for n, p in shipped_models().items()}
    if names is not None:
        want = {f"image:{names.get('image')}", f"point:{names.get('lidar')}"}
        paths = {k: v for k, v in paths.items() if k in want}
    out = {}
    for key, path in paths.items():
        try:
            meta = json.loads(Path(path).with_suffix(".json").read_text())
        except (OSError, ValueError):
            continue
        if isinstance(meta.get("calibration"), dict):
            out[key] = meta["calibration"]
    return out


def _image_path(name: str) -> Path:
    from importlib import resources

    from mapweave.perception.image_segmenter import SHIPPED

    return Path(str(resources.files("mapweave") / "models" / SHIPPED[name]))


def reliability_figure(calibrations: dict[str, dict]) -> bytes:
    """One reliability diagram per model (accuracy against confidence per bin, before and
    after temperature scaling, the diagonal = perfect calibration) as PNG bytes."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = max(len(calibrations), 1)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig = Figure(figsize=(3.2 * cols, 3.2 * rows), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    for i, (name, cal) in enumerate(calibrations.items()):
        ax = fig.add_subplot(rows, cols, i + 1)
        ax.plot([0, 1], [0, 1], "--", color="0.6", lw=1)
        for key, colour, what in (
            ("reliability_before", "tab:red", "T = 1"),
            ("reliability_after", "tab:blue", f"T = {cal['temperature']:.2f}"),
        ):
            r = cal.get(key)
            if not r:
                continue
            conf = np.array([np.nan if v is None else v for v in r["confidence"]], float)
            acc = np.array([np.nan if v is None else v for v in r["accuracy"]], float)
            label = f"{what}, ECE {r['ece']:.3f}"
            ax.plot(conf, acc, "o-", color=colour, ms=3, lw=1.2, label=label)
        ax.set_title(name, fontsize=9)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_xlabel("confidence", fontsize=8)
        ax.set_ylabel("accuracy", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7, loc="upper left")
        ax.grid(True, alpha=0.3)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def calibration_section(semantics: dict | None = None) -> str:
    """The section's HTML ("" when no model used has a calibration)."""
    if not isinstance(semantics, dict):
        return ""
    cals = shipped_calibrations(semantics)
    if not cals:
        return ""
    e = html.escape
    head = "".join(
        f"<th>{e(c)}</th>"
        for c in ("model", "T", "ECE before", "ECE after", "NLL before", "NLL after", "samples",
                  "world seeds", "data", "measurement model")
    )  # fmt: skip
    body = "".join(
        "<tr>"
        + "".join(
            f"<td>{e(str(v))}</td>"
            for v in (
                name,
                f"{c['temperature']:.3f}",
                f"{c['ece_before']:.4f}",
                f"{c['ece_after']:.4f}",
                f"{c.get('nll_before', float('nan')):.4f}",
                f"{c.get('nll_after', float('nan')):.4f}",
                c.get("samples", "-"),
                ", ".join(str(s) for s in c.get("world_seeds", [])),
                f"{c.get('scenario', '-')} {c.get('data', '')}",
                "-" if "confusion" not in c else ("kept" if c["confusion"] else "none"),
            )
        )
        + "</tr>"
        for name, c in cals.items()
    )
    png = base64.b64encode(reliability_figure(cals)).decode("ascii")
    return (
        '<h2 id="calibration">Segmenter calibration</h2>'
        "<p>Temperature scaling fitted on held-out simulator worlds (scripts/"
        "calibrate_segmenters.py); expected calibration error over 15 confidence bins, before "
        "(T = 1) and after (the temperature applied at inference); a LiDAR model's measurement "
        "model (its held-out confusion matrix) is applied where kept (docs/learning.md).</p>"
        f"<table><tr>{head}</tr>{body}</table>"
        f'<figure><img alt="reliability diagrams" src="data:image/png;base64,{png}"></figure>'
    )
