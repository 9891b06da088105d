"""`mapweave demo` figures and time (quick and default) against the issue-6 targets.

Every row compares a measured figure with its reference in the same run: demo wall time vs the
time budget (60 s quick, 300 s default, 2 cores), fused global-frame ATE vs 1.5x the agent's
own odometry ATE (measured here too), relative agent transform errors vs 0.2 m / 1 degree,
bytes exchanged vs 2 % of raw sensor bytes, fused voxel label accuracy on the overlap (and on
the co-labelled overlap) vs the local map's, the marker pair mean relative error vs half of
paper 000's Table 1 mean; with ground truth also the global ATE the pose graph reaches with
ground-truth inter-agent edges (what the agents' odometry alone leaves) and the edge errors.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from bench.common import machine

TABLE1_MEAN_REL_PCT = 44.77 / 12  # paper 000 Table 1: mean of the 12 relative errors (3.73 %)


def _row(name, value, unit, reference, ref_value):
    ratio = value / ref_value if ref_value else None
    return {
        "name": name,
        "value": value,
        "unit": unit,
        "reference": reference,
        "reference_value": ref_value,
        "ratio": ratio,
        "machine": machine(),
    }


def _demo(quick: bool, out: Path) -> tuple[dict, float]:
    from mapweave.cli import main

    t0 = time.perf_counter()
    rc = main(["demo", "--out", str(out)] + (["--quick"] if quick else []))
    wall = time.perf_counter() - t0
    if rc != 0:
        raise RuntimeError(f"mapweave demo exited with {rc}")
    return json.loads((out / "summary.json").read_text())["metrics"]["fusion"], wall


def rows_of(m: dict, wall: float, tag: str, budget: float) -> list[dict]:
    rows = [_row(f"demo {tag} wall time", wall, "s", f"issue 6 budget ({budget:.0f} s)", budget)]
    for a in m.get("agents", []):
        rows.append(
            _row(
                f"demo {tag} {a['agent']} global ATE",
                a["global_ate_m"],
                "m",
                "1.5 x its odometry ATE",
                1.5 * a["odometry_ate_m"],
            )
        )
        if a.get("global_ate_true_edges_m") is not None:
            rows.append(
                _row(
                    f"demo {tag} {a['agent']} global ATE with true edges",
                    a["global_ate_true_edges_m"],
                    "m",
                    "1.5 x its odometry ATE (the odometry-limited bound)",
                    1.5 * a["odometry_ate_m"],
                )
            )
        if a["relative_t_err_m"] > 0 or a["relative_r_err_deg"] > 0:
            rows.append(
                _row(
                    f"demo {tag} {a['agent']} relative t error",
                    a["relative_t_err_m"],
                    "m",
                    "issue 6 target",
                    0.2,
                )
            )
            rows.append(
                _row(
                    f"demo {tag} {a['agent']} relative r error",
                    a["relative_r_err_deg"],
                    "deg",
                    "issue 6 target",
                    1.0,
                )
            )
            if a.get("relative_t_err_at_meeting_m") is not None:
                rows.append(
                    _row(
                        f"demo {tag} {a['agent']} relative t error at the meeting keyframes",
                        a["relative_t_err_at_meeting_m"],
                        "m",
                        "issue 6 target (same transform, no take-off lever arm)",
                        0.2,
                    )
                )
    for agent, r in m["exchange"].get("per_agent_ratio", {}).items():
        rows.append(_row(f"demo {tag} {agent} bytes / raw", 100 * r, "%", "issue 6 target", 2.0))
    for key, what in (("per_agent", "overlap"), ("per_agent_co_labelled", "co-labelled")):
        for r in m.get("labels", {}).get(key, []):
            rows.append(
                _row(
                    f"demo {tag} {r['agent']} {what} label accuracy fused",
                    r["accuracy_after"],
                    "",
                    f"local map's accuracy ({r['voxels']} voxels, {r['corrected']} corrected, "
                    f"{r['broken']} broken, {r['strengthened']} strengthened)",
                    r["accuracy_before"],
                )
            )
    ed = m.get("edges", {})
    if "true_t_err_median_m" in ed:
        rows.append(
            _row(
                f"demo {tag} inter-agent edge error (median of {ed['accepted'] - ed['false']})",
                ed["true_t_err_median_m"],
                "m",
                "issue 6 relative-transform target",
                0.2,
            )
        )
    mk = m.get("markers", {}).get("summary")
    if mk and mk.get("pairs"):
        rows.append(
            _row(
                f"demo {tag} marker mean relative error",
                mk["mean_rel_pct"],
                "%",
                "half paper 000 Table 1 mean",
                TABLE1_MEAN_REL_PCT / 2,
            )
        )
    for mt in m.get("matching", []):
        rows.append(
            _row(
                f"demo {tag} {mt['a']}-{mt['b']} registrations",
                mt["candidates"],
                "pairs",
                "exhaustive matching",
                mt["exhaustive"],
            )
        )
    return rows


def run(quick: bool) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        m, wall = _demo(True, Path(tmp) / "quick")
        rows += rows_of(m, wall, "quick", 60.0)
        if not quick:
            m, wall = _demo(False, Path(tmp) / "default")
            rows += rows_of(m, wall, "default", 300.0)
    return rows
