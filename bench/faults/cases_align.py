"""Cases of ``register`` and ``localize`` (clouds and sessions aligned)."""

from __future__ import annotations

import os

from bench.faults.case import Case
from bench.faults.kit import SEQ, SESS, C, W, common_path_cases, nan_pcd
from bench.faults.steps import append, data, delete, edit_npz, mkdir, text, truncate, use


# -- register -------------------------------------------------------------------------------------
def register_cases() -> list[Case]:
    s0, s1 = use("scan0.bin"), use("scan1.bin")
    cases = common_path_cases("register", f"{W}/scan1.bin", what=".ply")
    cases = [
        Case(c.name, c.argv, (s1, *c.make), expect=c.expect) for c in cases
    ]  # the target exists: the bad source is what must be named
    cases += [
        C(
            "register-kitti-bins",
            "register {ws}/scan0.bin {ws}/scan1.bin",
            s0,
            s1,
            exit=0,
            defect=7,
        ),
        C(
            "register-kitti-bins-json",
            "register {ws}/scan0.bin {ws}/scan1.bin --json",
            s0,
            s1,
            exit=0,
            defect=7,
        ),
        C(
            "register-bin-not-multiple-of-16",
            "register {ws}/scan0.bin {ws}/scan1.bin",
            s0,
            s1,
            append("scan0.bin", b"\0\0\0"),
            expect="scan0.bin",
        ),
        C(
            "register-empty-bin",
            "register {ws}/scan0.bin {ws}/scan1.bin",
            text("scan0.bin", ""),
            s1,
            expect="scan0.bin",
        ),
        C(
            "register-missing-target",
            "register {ws}/scan0.bin {ws}/nope.bin",
            s0,
            expect="nope.bin",
        ),
        C("register-folder", "register {ws}/d {ws}/scan1.bin", mkdir("d"), s1, expect="{ws}/d"),
        C(
            "register-unknown-suffix",
            "register {ws}/scan0.bin {ws}/scan.xyz",
            s0,
            text("scan.xyz", "1 2 3\n"),
            expect="scan.xyz",
        ),
        C(
            "register-bad-method",
            "register {ws}/scan0.bin {ws}/scan1.bin --method nope",
            s0,
            s1,
            expect="--method",
        ),
        C(
            "register-semantic-without-landmarks",
            "register {ws}/scan0.bin {ws}/scan1.bin --method semantic",
            s0,
            s1,
            expect="--method",
        ),
        C(
            "register-session-keyframe-text",
            "register {ws}/sess:x {ws}/sess:0",
            SESS,
            expect="keyframe",
        ),
        C(
            "register-session-keyframe-range",
            "register {ws}/sess:7 {ws}/sess:0",
            SESS,
            expect="keyframe",
        ),
        C(
            "register-session-keyframe-negative",
            "register {ws}/sess:-1 {ws}/sess:0",
            SESS,
            expect="keyframe",
        ),
        C(
            "register-session-truncated-keyframe",
            "register {ws}/sess:0 {ws}/scan1.bin",
            SESS,
            s1,
            truncate("sess/keyframes/000000.npz"),
            expect="000000.npz",
            defect=4,
        ),
        C(
            "register-truncated-npz",
            "register {ws}/cloud.npz {ws}/scan1.bin",
            use("cloud.npz"),
            s1,
            truncate("cloud.npz"),
            expect="cloud.npz",
            defect=4,
        ),
        C(
            "register-truncated-ply",
            "register {ws}/cloud.ply {ws}/scan1.bin",
            use("cloud.ply"),
            s1,
            truncate("cloud.ply"),
            expect="cloud.ply",
        ),
        C(
            "register-truncated-pcd",
            "register {ws}/cloud.pcd {ws}/scan1.bin",
            use("cloud.pcd"),
            s1,
            truncate("cloud.pcd"),
            expect="cloud.pcd",
        ),
        C(
            "register-nan-points",
            "register {ws}/c.npz {ws}/scan1.bin",
            use("cloud.npz", "c.npz"),
            s1,
            edit_npz("c.npz", lambda a: {"points": a["points"] * float("nan")}),
            expect="c.npz",
        ),
        C(
            "register-three-points",
            "register {ws}/c.npz {ws}/scan1.bin",
            use("cloud.npz", "c.npz"),
            s1,
            edit_npz("c.npz", lambda a: {"points": a["points"][:3]}),
            exit=(0, 2),
            note="too few points to register: refused naming the file, or REJECTED (exit 0)",
        ),
    ]
    return cases


# -- localize -------------------------------------------------------------------------------------
def localize_cases() -> list[Case]:
    mp = use("lmap.ply", "map.ply")  # labels >= 0: the option checks are what is tested
    cases = [
        C(
            "localize-own-fused-map-range",
            "localize {ws}/map.ply {ws}/seq --mode range --particles 300",
            use("cloud.ply", "map.ply"),
            SEQ,
            exit=0,
            defect=8,
        ),
        C(
            "localize-labelled-map-semantic",
            "localize {ws}/map.ply {ws}/seq --particles 300 --segmenter labels",
            mp,
            SEQ,
            exit=0,
            note="the fixture's scans fit no shipped LiDAR model: their own labels (oracle)",
        ),
        C(
            "localize-labelled-map-no-model-fits",
            "localize {ws}/map.ply {ws}/seq --particles 300",
            mp,
            SEQ,
            expect="no shipped LiDAR segmentation model fits",
            note="semantic mode's learned default on a scanner no model fits: refused, named",
        ),
        C("localize-missing-map", "localize {ws}/nope.ply {ws}/seq", SEQ, expect="nope.ply"),
        C(
            "localize-garbage-map",
            "localize {ws}/junk.ply {ws}/seq",
            SEQ,
            data("junk.ply", os.urandom(900)),
            expect="junk.ply",
        ),
        C(
            "localize-truncated-map",
            "localize {ws}/map.ply {ws}/seq",
            mp,
            SEQ,
            truncate("map.ply"),
            expect="map.ply",
        ),
        C(
            "localize-map-without-labels",
            "localize {ws}/cloud.pcd {ws}/seq",
            use("cloud.pcd"),
            SEQ,
            expect=("cloud.pcd", "label"),
        ),
        C(
            "localize-nan-map",
            "localize {ws}/m.pcd {ws}/seq --mode range",
            SEQ,
            nan_pcd("m.pcd"),
            expect="m.pcd",
            defect=11,
        ),
        C("localize-missing-input", "localize {ws}/map.ply {ws}/nope", mp, expect="nope"),
        C(
            "localize-missing-odometry",
            "localize {ws}/map.ply {ws}/seq --odometry {ws}/nope.tum",
            mp,
            SEQ,
            expect="nope.tum",
        ),
        C(
            "localize-garbage-odometry",
            "localize {ws}/map.ply {ws}/seq --odometry {ws}/o.tum",
            mp,
            SEQ,
            text("o.tum", "a b c\n"),
            expect="o.tum",
        ),
        C(
            "localize-particles-0",
            "localize {ws}/map.ply {ws}/seq --particles 0",
            mp,
            SEQ,
            expect="particles",
        ),
        C(
            "localize-particles-negative",
            "localize {ws}/map.ply {ws}/seq --particles -5",
            mp,
            SEQ,
            expect="particles",
        ),
        C("localize-rows-0", "localize {ws}/map.ply {ws}/seq --rows 0", mp, SEQ, expect="rows"),
        C(
            "localize-cols-negative",
            "localize {ws}/map.ply {ws}/seq --cols -8",
            mp,
            SEQ,
            expect="cols",
        ),
        C(
            "localize-sensor-height-nan",
            "localize {ws}/map.ply {ws}/seq --sensor-height nan",
            mp,
            SEQ,
            expect="sensor_height",
        ),
        C(
            "localize-mode-unknown",
            "localize {ws}/map.ply {ws}/seq --mode telepathy",
            mp,
            SEQ,
            expect="--mode",
        ),
        C(
            "localize-max-scans-negative",
            "localize {ws}/map.ply {ws}/seq --max-scans -1",
            mp,
            SEQ,
            expect="max-scans",
        ),
        C(
            "localize-out-under-a-file",
            "localize {ws}/map.ply {ws}/seq --out {ws}/afile/t.tum",
            mp,
            SEQ,
            text("afile", "x"),
            expect="afile",
            defect=5,
        ),
        C(
            "localize-out-existing-dir",
            "localize {ws}/map.ply {ws}/seq --out {ws}/od",
            mp,
            SEQ,
            mkdir("od", ["k"]),
            expect="{ws}/od",
            defect=5,
        ),
        C(
            "localize-out-is-the-map",
            "localize {ws}/map.ply {ws}/seq --out {ws}/map.ply",
            mp,
            SEQ,
            expect="map.ply",
            defect=1,
        ),
        C(
            "localize-semantic-scans-without-labels",
            "localize {ws}/map.ply {ws}/seq",
            mp,
            SEQ,
            delete("seq/labels"),
            expect="labels",
        ),
    ]
    return cases
