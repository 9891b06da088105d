"""Cases of ``eval ate`` / ``eval rpe`` (trajectories) and ``eval markers``."""

from __future__ import annotations

from bench.faults.case import Case
from bench.faults.kit import NAN_ROW, C, W, nan_intensity_pcd
from bench.faults.steps import edit_json, edit_text, mkdir, text, truncate, use


# -- eval ate / rpe -------------------------------------------------------------------------------
def trajectory_cases() -> list[Case]:
    ref, est = use("ref.tum"), use("est.tum")
    cases = []
    for sub in ("ate", "rpe"):
        x = f"eval {sub} {W}/ref.tum {W}/est.tum"
        n = f"eval-{sub}"
        cases += [
            C(f"{n}-good", x, ref, est, exit=0),
            C(f"{n}-good-json", f"{x} --json", ref, est, exit=0),
            C(f"{n}-missing-ref", f"eval {sub} {W}/nope.tum {W}/est.tum", est, expect="nope.tum"),
            C(f"{n}-empty-est", x, ref, text("est.tum", ""), expect="est.tum"),
            C(f"{n}-garbage-est", x, ref, text("est.tum", "hello world\n"), expect="est.tum"),
            C(f"{n}-nan-est", x, ref, text("est.tum", NAN_ROW * 3), expect="est.tum"),
            C(f"{n}-folder-est", x, ref, mkdir("est.tum"), expect="est.tum"),
            C(f"{n}-bad-format", f"{x} --format xyz", ref, est, expect="format"),
            C(f"{n}-max-diff-negative", f"{x} --max-diff -1", ref, est, expect=("max", "diff")),
            C(f"{n}-max-diff-nan", f"{x} --max-diff nan", ref, est, expect=("max", "diff")),
            C(f"{n}-offset-nan", f"{x} --offset nan", ref, est, expect="offset"),
            C(
                f"{n}-no-common-stamps",
                f"{x} --offset 1000",
                ref,
                est,
                expect="estimate",
                note="nothing associates: the message says so, naming the estimate",
            ),
        ]
    cases += [
        C(
            "eval-ate-endless-device",
            "eval ate /dev/zero {ws}/est.tum",
            est,
            expect="/dev/zero",
            memory_gb=1.5,
            timeout=30,
            note="a trajectory that never ends is refused, not read into memory until it fails",
        ),
        C(
            "eval-ate-one-pose-est",
            "eval ate {ws}/ref.tum {ws}/est.tum",
            ref,
            est,
            edit_text("est.tum", lambda s: s.splitlines()[0] + "\n"),
            expect="est.tum",
            forbid=(": :",),
            defect=17,
        ),
        C(
            "eval-ate-bad-align",
            "eval ate {ws}/ref.tum {ws}/est.tum --align magic",
            ref,
            est,
            expect="--align",
        ),
        C(
            "eval-ate-kitti-11-numbers",
            "eval ate {ws}/ref.kitti {ws}/est.kitti",
            use("ref.kitti"),
            text("est.kitti", "1 0 0 0 0 1 0 0 0 0 1\n"),
            expect="est.kitti",
        ),
        C(
            "eval-ate-sim3-good",
            "eval ate {ws}/ref.tum {ws}/est.tum --align sim3",
            ref,
            est,
            exit=0,
        ),
        C(
            "eval-ate-unsorted-stamps",
            "eval ate {ws}/ref.tum {ws}/est.tum",
            ref,
            est,
            edit_text("est.tum", lambda s: "\n".join(reversed(s.splitlines())) + "\n"),
            exit=(0, 2),
            note="unsorted stamps: sorted with a note or refused",
        ),
        C(
            "eval-rpe-delta-0",
            "eval rpe {ws}/ref.tum {ws}/est.tum --delta 0",
            ref,
            est,
            expect="delta",
        ),
        C(
            "eval-rpe-delta-negative",
            "eval rpe {ws}/ref.tum {ws}/est.tum --delta -2",
            ref,
            est,
            expect="delta",
        ),
        C(
            "eval-rpe-delta-nan",
            "eval rpe {ws}/ref.tum {ws}/est.tum --delta nan",
            ref,
            est,
            expect="delta",
        ),
        C(
            "eval-rpe-delta-too-big",
            "eval rpe {ws}/ref.tum {ws}/est.tum --delta 1000",
            ref,
            est,
            expect="delta",
        ),
        C(
            "eval-rpe-unit-unknown",
            "eval rpe {ws}/ref.tum {ws}/est.tum --unit parsec",
            ref,
            est,
            expect="unit",
        ),
    ]
    return cases


# -- eval markers ---------------------------------------------------------------------------------
def markers_cases() -> list[Case]:
    cl, mk = use("icloud.ply"), use("markers.json")

    def marker_edit(fn):
        return edit_json("markers.json", fn)

    return [
        C(
            "eval-markers-good",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            exit=0,
        ),
        C(
            "eval-markers-good-distances",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json "
            "--distances {ws}/distances.csv",
            cl,
            mk,
            use("distances.csv"),
            exit=0,
        ),
        C(
            "eval-markers-nan-position",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d["markers"][0].update(position=[float("nan"), 1, 0])),
            expect="markers.json",
            defect=11,
        ),
        C(
            "eval-markers-nan-cloud",
            "eval markers {ws}/n.pcd --markers {ws}/markers.json",
            mk,
            nan_intensity_pcd("n.pcd"),
            expect="n.pcd",
            defect=11,
        ),
        C(
            "eval-markers-future-version",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d.update(format_version=99)),
            expect=("markers.json", "99"),
            defect=18,
        ),
        C(
            "eval-markers-version-text",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d.update(format_version="one")),
            expect="markers.json",
            defect=18,
        ),
        C(
            "eval-markers-not-json",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            text("markers.json", "{"),
            expect="markers.json",
        ),
        C(
            "eval-markers-no-list",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            text("markers.json", '{"format_version": 1}'),
            expect=("markers.json", "markers"),
        ),
        C(
            "eval-markers-duplicate-name",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d["markers"][1].update(name="M1")),
            expect=("markers.json", "M1"),
        ),
        C(
            "eval-markers-position-2d",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d["markers"][0].update(position=[1, 2])),
            expect="markers.json",
        ),
        C(
            "eval-markers-pair-unknown",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            marker_edit(lambda d: d.update(pairs=[["M1", "M9"]])),
            expect="M9",
        ),
        C("eval-markers-option-missing", "eval markers {ws}/icloud.ply", cl, expect="markers"),
        C(
            "eval-markers-missing-file",
            "eval markers {ws}/icloud.ply --markers {ws}/nope.json",
            cl,
            expect="nope.json",
        ),
        C(
            "eval-markers-cloud-without-intensity",
            "eval markers {ws}/cloud.pcd --markers {ws}/markers.json",
            use("cloud.pcd"),
            mk,
            expect=("cloud.pcd", "intensity"),
        ),
        C(
            "eval-markers-distances-bad",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --distances {ws}/d.csv",
            cl,
            mk,
            text("d.csv", "a,b\n1\n"),
            expect="d.csv",
        ),
        C(
            "eval-markers-distances-nan",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --distances {ws}/d.csv",
            cl,
            mk,
            text("d.csv", "name_a,name_b,distance_m\nM1,M2,nan\n"),
            expect="d.csv",
        ),
        C(
            "eval-markers-distances-negative",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --distances {ws}/d.csv",
            cl,
            mk,
            text("d.csv", "name_a,name_b,distance_m\nM1,M2,-3\n"),
            expect="d.csv",
        ),
        C(
            "eval-markers-threshold-nan",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --threshold nan",
            cl,
            mk,
            expect="threshold",
        ),
        C(
            "eval-markers-radius-0",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --cluster-radius 0",
            cl,
            mk,
            expect=("cluster", "radius"),
        ),
        C(
            "eval-markers-min-points-0",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --min-points 0",
            cl,
            mk,
            expect=("min", "points"),
        ),
        C(
            "eval-markers-max-distance-negative",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json --max-distance -1",
            cl,
            mk,
            expect=("max", "distance"),
        ),
        C(
            "eval-markers-truncated-cloud",
            "eval markers {ws}/icloud.ply --markers {ws}/markers.json",
            cl,
            mk,
            truncate("icloud.ply"),
            expect="icloud.ply",
        ),
    ]
