"""Cases of ``eval map-quality``, ``eval miou`` and ``report``."""

from __future__ import annotations

import io
import os

from bench.faults.case import Case, Step
from bench.faults.kit import NAN_ROW, RUN, SESS, C, common_path_cases, nan_pcd
from bench.faults.runner import Workspace
from bench.faults.steps import (
    append,
    data,
    delete,
    edit_json,
    edit_npz,
    mkdir,
    replace_file,
    text,
    truncate,
    use,
)


# -- eval map-quality -----------------------------------------------------------------------------
def map_quality_cases() -> list[Case]:
    cases = common_path_cases("eval map-quality", what=".ply")
    cases += [
        C(
            "eval-map-quality-good",
            "eval map-quality {ws}/cloud.ply --voxels 0.4",
            use("cloud.ply"),
            exit=0,
        ),
        C(
            "eval-map-quality-good-npz",
            "eval map-quality {ws}/cloud.npz --voxels 0.4",
            use("cloud.npz"),
            exit=0,
        ),
        C(
            "eval-map-quality-nan-cloud",
            "eval map-quality {ws}/n.pcd",
            nan_pcd("n.pcd"),
            expect="n.pcd",
            forbid=("9223372036854775",),
            defect=11,
        ),
        C(
            "eval-map-quality-truncated-npz",
            "eval map-quality {ws}/cloud.npz",
            use("cloud.npz"),
            truncate("cloud.npz"),
            expect="cloud.npz",
            defect=4,
        ),
        C(
            "eval-map-quality-npz-no-points",
            "eval map-quality {ws}/c.npz",
            use("cloud.npz", "c.npz"),
            edit_npz("c.npz", lambda a: {"xyz": a["points"]}),
            expect="c.npz",
        ),
        C(
            "eval-map-quality-truncated-ply",
            "eval map-quality {ws}/cloud.ply",
            use("cloud.ply"),
            truncate("cloud.ply"),
            expect="cloud.ply",
        ),
        C(
            "eval-map-quality-truncated-pcd",
            "eval map-quality {ws}/cloud.pcd",
            use("cloud.pcd"),
            truncate("cloud.pcd"),
            expect="cloud.pcd",
        ),
        C(
            "eval-map-quality-voxels-text",
            "eval map-quality {ws}/cloud.ply --voxels big",
            use("cloud.ply"),
            expect="voxels",
        ),
        C(
            "eval-map-quality-voxels-0",
            "eval map-quality {ws}/cloud.ply --voxels 0",
            use("cloud.ply"),
            expect="voxels",
        ),
        C(
            "eval-map-quality-voxels-negative",
            "eval map-quality {ws}/cloud.ply --voxels -0.2",
            use("cloud.ply"),
            expect="voxels",
        ),
        C(
            "eval-map-quality-voxels-nan",
            "eval map-quality {ws}/cloud.ply --voxels nan",
            use("cloud.ply"),
            expect="voxels",
        ),
        C(
            "eval-map-quality-radius-0",
            "eval map-quality {ws}/cloud.ply --radius 0",
            use("cloud.ply"),
            expect="radius",
        ),
        C(
            "eval-map-quality-solitary-unknown",
            "eval map-quality {ws}/cloud.ply --solitary x",
            use("cloud.ply"),
            expect="solitary",
        ),
        C(
            "eval-map-quality-huge-coordinates",
            "eval map-quality {ws}/c.npz",
            use("cloud.npz", "c.npz"),
            edit_npz("c.npz", lambda a: {"points": a["points"] * 1e30}),
            expect="c.npz",
        ),
        C(
            "eval-map-quality-empty-cloud",
            "eval map-quality {ws}/c.npz",
            use("cloud.npz", "c.npz"),
            edit_npz("c.npz", lambda a: {"points": a["points"][:0]}),
            expect="c.npz",
        ),
        C(
            "eval-map-quality-unknown-suffix",
            "eval map-quality {ws}/c.xyz",
            text("c.xyz", "1 2 3\n"),
            expect="c.xyz",
        ),
    ]
    return cases


# -- eval miou ------------------------------------------------------------------------------------
def miou_cases() -> list[Case]:
    g, p = use("gt.label"), use("pred.label")
    return [
        C("eval-miou-good", "eval miou {ws}/gt.label {ws}/pred.label", g, p, exit=0),
        C(
            "eval-miou-good-folders",
            "eval miou {ws}/gtl {ws}/predl",
            use("gtl"),
            use("predl"),
            exit=0,
        ),
        C(
            "eval-miou-label-not-multiple-of-4",
            "eval miou {ws}/gt.label {ws}/pred.label",
            g,
            p,
            append("pred.label", b"\0\0"),
            expect="pred.label",
            defect=14,
        ),
        C(
            "eval-miou-gt-not-multiple-of-4",
            "eval miou {ws}/gt.label {ws}/pred.label",
            g,
            p,
            append("gt.label", b"\0"),
            expect="gt.label",
            defect=14,
        ),
        C(
            "eval-miou-length-mismatch",
            "eval miou {ws}/gt.label {ws}/pred.label",
            g,
            p,
            truncate("pred.label", 4000),
            expect="pred.label",
            defect=14,
        ),
        C(
            "eval-miou-folder-length-mismatch",
            "eval miou {ws}/gtl {ws}/predl",
            use("gtl"),
            use("predl"),
            truncate("predl/000003.label", 800),
            expect="000003.label",
            defect=14,
        ),
        C(
            "eval-miou-folder-missing-prediction",
            "eval miou {ws}/gtl {ws}/predl",
            use("gtl"),
            use("predl"),
            delete("predl/000002.label"),
            expect="000002.label",
        ),
        C(
            "eval-miou-empty-folder",
            "eval miou {ws}/gtl {ws}/predl",
            mkdir("gtl"),
            mkdir("predl"),
            expect="gtl",
        ),
        C(
            "eval-miou-missing-gt",
            "eval miou {ws}/nope.label {ws}/pred.label",
            p,
            expect="nope.label",
        ),
        C(
            "eval-miou-unknown-labelset",
            "eval miou {ws}/gt.label {ws}/pred.label --labelset klingon",
            g,
            p,
            expect="klingon",
        ),
        C(
            "eval-miou-float-npy",
            "eval miou {ws}/g.npy {ws}/p.npy",
            _npy("g.npy", "f"),
            _npy("p.npy", "i"),
            expect="g.npy",
        ),
        C(
            "eval-miou-text-garbage",
            "eval miou {ws}/g.txt {ws}/p.txt",
            text("g.txt", "1\ntwo\n"),
            text("p.txt", "1\n2\n"),
            expect="g.txt",
        ),
        C(
            "eval-miou-empty-files",
            "eval miou {ws}/g.label {ws}/p.label",
            text("g.label", ""),
            text("p.label", ""),
            expect="g.label",
        ),
        C(
            "eval-miou-pred-is-folder",
            "eval miou {ws}/gt.label {ws}/d",
            g,
            mkdir("d"),
            expect="{ws}/d",
        ),
    ]


def _npy(rel: str, kind: str) -> Step:
    def step(ws: Workspace) -> None:
        import numpy as np

        buf = io.BytesIO()
        np.save(buf, np.arange(10, dtype="f8" if kind == "f" else "i8") % 3)
        replace_file(ws.path(rel), buf.getvalue())

    return step


# -- report ---------------------------------------------------------------------------------------
def report_cases() -> list[Case]:
    return [
        C("report-good", "report {ws}/run", RUN, exit=0, may_change=("run/report.html",)),
        C(
            "report-good-session",
            "report {ws}/sess",
            SESS,
            exit=0,
            may_change=("sess/report.html",),
        ),
        C(
            "report-good-out",
            "report {ws}/run --out {ws}/r.html",
            RUN,
            exit=0,
            may_change=("r.html",),
        ),
        C("report-missing-run", "report {ws}/nope", expect="nope"),
        C("report-not-a-run", "report {ws}/d", mkdir("d", ["x.txt"]), expect="{ws}/d"),
        C(
            "report-summary-not-json",
            "report {ws}/run",
            RUN,
            text("run/summary.json", "{"),
            expect="summary.json",
        ),
        C(
            "report-summary-future-version",
            "report {ws}/run",
            RUN,
            edit_json("run/summary.json", lambda d: d.update(format_version=99)),
            expect=("summary.json", "99"),
            defect=18,
        ),
        C(
            "report-summary-a-list",
            "report {ws}/run",
            RUN,
            text("run/summary.json", "[]"),
            expect="summary.json",
        ),
        C(
            "report-truncated-map-ply",
            "report {ws}/run",
            RUN,
            truncate("run/map.ply"),
            expect="map.ply",
        ),
        C(
            "report-session-truncated-map-npz",
            "report {ws}/sess",
            SESS,
            truncate("sess/map.npz"),
            expect="map.npz",
            defect=4,
        ),
        C(
            "report-session-garbage-map-npz",
            "report {ws}/sess",
            SESS,
            data("sess/map.npz", os.urandom(500)),
            expect="map.npz",
            defect=4,
        ),
        C(
            "report-trajectory-garbage",
            "report {ws}/run",
            RUN,
            text("run/agents/seq/trajectory.tum", "x y z\n"),
            expect="trajectory.tum",
        ),
        C(
            "report-trajectory-nan",
            "report {ws}/run",
            RUN,
            text("run/agents/seq/trajectory.tum", NAN_ROW * 3),
            expect="trajectory.tum",
        ),
        C(
            "report-out-under-a-file",
            "report {ws}/run --out {ws}/afile/r.html",
            RUN,
            text("afile", "x"),
            expect="afile",
            defect=5,
        ),
        C(
            "report-out-existing-dir",
            "report {ws}/run --out {ws}/od",
            RUN,
            mkdir("od", ["k"]),
            expect="{ws}/od",
            defect=5,
        ),
        C(
            "report-out-is-summary",
            "report {ws}/run --out {ws}/run/summary.json",
            RUN,
            expect="summary.json",
            defect=1,
        ),
        C(
            "report-map-quality-nan-map",
            "report {ws}/run --map-quality",
            RUN,
            _nan_ply("run/map.ply"),
            exit=(0, 2),
            may_change=("run/report.html",),
            expect="map.ply",
            defect=11,
            note="NaN points in the run's map: the report may leave map quality out with a "
            "note naming map.ply, or refuse",
        ),
    ]


def _nan_ply(rel: str) -> Step:
    def step(ws: Workspace) -> None:
        import numpy as np

        from mapweave.io.ply import read_ply, write_ply

        f = read_ply(ws.path(rel))
        f["x"] = np.asarray(f["x"]).copy()
        f["x"][::7] = np.nan
        ws.path(rel).unlink()
        write_ply(ws.path(rel), f)

    return step
