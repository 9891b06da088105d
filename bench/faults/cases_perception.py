"""Cases of ``train-seg``, ``train-seg-data``, ``train-imageseg``, ``train-detector``,
``perceive`` and ``segment``."""

from __future__ import annotations

import os

from bench.faults.case import Case
from bench.faults.kit import C, common_path_cases
from bench.faults.steps import data, mkdir, text, truncate, use

# -- train-seg ------------------------------------------------------------------------------------
# Its numeric options are checked before torch is needed (with or without the learn extra).


def train_cases() -> list[Case]:
    ds = (use("agent/seq", "ds/sequences/00"), use("agent/seq", "ds/sequences/01"))
    return [
        C("train-seg-missing-dataset", "train-seg {ws}/nope --out {ws}/m.onnx", expect="nope"),
        C(
            "train-seg-not-a-dataset",
            "train-seg {ws}/d --out {ws}/m.onnx",
            mkdir("d", ["x"]),
            expect="{ws}/d",
        ),
        C(
            "train-seg-cols-not-multiple-of-8",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --cols 1001",
            *ds,
            expect="cols",
        ),
        C(
            "train-seg-rows-odd",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --rows 15",
            *ds,
            expect="rows",
        ),
        C(
            "train-seg-epochs-0",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --epochs 0",
            *ds,
            expect="--epochs",  # checked before torch is needed
        ),
        C(
            "train-seg-batch-0",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --batch-size 0",
            *ds,
            expect="--batch-size",
        ),
        C(
            "train-seg-lr-negative",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --lr -1",
            *ds,
            expect="--lr",
        ),
        C(
            "train-seg-unknown-labelset",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset klingon",
            *ds,
            expect="klingon",
        ),
        C(
            "train-seg-unknown-val",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --val 99",
            *ds,
            expect="99",
        ),
        C(
            "train-seg-out-existing-dir",
            "train-seg {ws}/ds --out {ws}/od --labelset semantickitti",
            *ds,
            mkdir("od", ["k"]),
            expect="{ws}/od",
            defect=5,
        ),
        C(
            "train-seg-out-under-a-file",
            "train-seg {ws}/ds --out {ws}/afile/m.onnx --labelset semantickitti",
            *ds,
            text("afile", "x"),
            expect="afile",
            defect=5,
        ),
        C(
            "train-seg-without-torch-or-runs",
            "train-seg {ws}/ds --out {ws}/m.onnx --labelset semantickitti --epochs 1 --cols 64",
            *ds,
            exit=(0, 2),
            may_change=("m.onnx", "m.onnx.json"),
            timeout=120,
            note="without the learn extra: exit 2 naming torch; with it: a tiny model (exit 0)",
        ),
        # train-seg-data / train-imageseg / train-detector: refused before any work or torch
        C("train-seg-data-unknown-scenario", "train-seg-data klingon {ws}/sd", expect="klingon"),
        C(
            "train-seg-data-unknown-lidar",
            "train-seg-data garage {ws}/sd --lidar klingon",
            expect="klingon",
        ),
        C(
            "train-seg-data-out-is-a-file",
            "train-seg-data garage {ws}/afile",
            text("afile", "x"),
            expect="afile",
        ),
        C(
            "train-imageseg-unknown-model",
            "train-imageseg --work {ws}/w --out {ws}/m --only klingon",
            expect="klingon",
        ),
        C(
            "train-imageseg-epochs-0",
            "train-imageseg --work {ws}/w --out {ws}/m --epochs 0",
            expect="--epochs",
        ),
        C(
            "train-imageseg-work-is-a-file",
            "train-imageseg --work {ws}/afile --out {ws}/m --only garage",
            text("afile", "x"),
            expect="afile",
        ),
        C(
            "train-detector-epochs-0",
            "train-detector --work {ws}/w --out {ws}/d.onnx --epochs 0",
            expect="--epochs",
        ),
        C(
            "train-detector-lr-negative",
            "train-detector --work {ws}/w --out {ws}/d.onnx --lr -1",
            expect="--lr",
        ),
        C(
            "train-detector-out-existing-dir",
            "train-detector --work {ws}/w --out {ws}/od",
            mkdir("od", ["k"]),
            expect="{ws}/od",
            defect=5,
        ),
    ]


# -- perceive -------------------------------------------------------------------------------------
def perceive_cases() -> list[Case]:
    im = use("img.png")
    cases = common_path_cases("perceive", "--no-ocr", what=".png")
    cases += [
        C("perceive-good", "perceive {ws}/img.png --no-ocr", im, exit=0),
        C("perceive-good-json", "perceive {ws}/img.png --no-ocr --json", im, exit=0),
        C(
            "perceive-folder",
            "perceive {ws}/imgs --no-ocr",
            mkdir("imgs"),
            expect="imgs",
            forbid=("file not found",),
            defect=20,
        ),
        C(
            "perceive-huge-image",
            "perceive {ws}/huge.png --no-ocr",
            use("huge.png"),
            exit=(0, 2),
            expect=("huge.png", "megapixels"),
            defect=19,
            subprocess=True,
            timeout=60,
            note="20000x20000: refused above the documented pixel limit (exit 2) or downscaled "
            "with a note saying so (exit 0); either way the output names the file and the limit",
        ),
        C(
            "perceive-huge-header-truncated",
            "perceive {ws}/h.png --no-ocr",
            use("huge.png", "h.png"),
            truncate("h.png", 200),
            expect="h.png",
            defect=19,
            subprocess=True,
            timeout=60,
        ),
        C(
            "perceive-truncated-png",
            "perceive {ws}/t.png --no-ocr",
            use("img.png", "t.png"),
            truncate("t.png", 0.5),
            exit=(0, 2),
            expect="t.png",
            note="OpenCV may decode a cut PNG partly; a refusal or a warning must name it",
        ),
        C("perceive-engine-unknown", "perceive {ws}/img.png --engine magic", im, expect="engine"),
        C(
            "perceive-detector-missing",
            "perceive {ws}/img.png --no-ocr --detector {ws}/nope.onnx",
            im,
            expect="nope.onnx",
        ),
        C(
            "perceive-detector-garbage",
            "perceive {ws}/img.png --no-ocr --detector {ws}/junk.onnx",
            im,
            data("junk.onnx", os.urandom(1500)),
            expect="junk.onnx",
        ),
        C(
            "perceive-builtin-unknown",
            "perceive {ws}/img.png --no-ocr --detector builtin:nope",
            im,
            expect="nope",
        ),
        C(
            "perceive-classes-missing",
            "perceive {ws}/img.png --no-ocr --detector builtin:urban_detector "
            "--classes {ws}/nope.txt",
            im,
            expect="nope.txt",
        ),
        C(
            "perceive-fiducials-unknown",
            "perceive {ws}/img.png --no-ocr --fiducials DICT_NOPE",
            im,
            expect="DICT_NOPE",
        ),
        C(
            "perceive-min-confidence-2",
            "perceive {ws}/img.png --min-confidence 2",
            im,
            expect="min_confidence",
        ),
        C(
            "perceive-min-confidence-nan",
            "perceive {ws}/img.png --min-confidence nan",
            im,
            expect="min_confidence",
        ),
        C(
            "perceive-text-file-named-png",
            "perceive {ws}/a.png --no-ocr",
            text("a.png", "hello"),
            expect="a.png",
        ),
    ]
    return cases


# -- segment --------------------------------------------------------------------------------------
def segment_cases() -> list[Case]:
    """``segment INPUT --out DIR``: the input missing, empty, garbage or a folder of no frames;
    nothing may be left in ``--out``."""
    cases = common_path_cases("segment", "--out {ws}/seg", what=".bag")
    cases += [
        C(
            "segment-empty-folder",
            "segment {ws}/frames --out {ws}/seg",
            mkdir("frames"),
            expect="frames",
        ),
    ]
    return cases


# -- calibrate ------------------------------------------------------------------------------------
def calibrate_cases() -> list[Case]:
    """``calibrate INPUT --out calib.yaml``: the input missing, empty or garbage; an ``--init``
    file missing or malformed (named, with its field); nothing written."""
    line = "calibrate {ws}/nope.bag --init {ws}/%s --out {ws}/calib.yaml"
    cases = common_path_cases("calibrate", "--out {ws}/calib.yaml", what=".bag")
    cases += [
        C(
            "calibrate-init-not-4x4",
            line % "init.yaml",
            text("init.yaml", "T_cam_lidar: [[1, 0, 0], [0, 1, 0]]\n"),
            expect=("init.yaml", "T_cam_lidar"),
        ),
        C(
            "calibrate-init-not-rigid",
            line % "init.yaml",
            text("init.yaml", "T_cam_lidar: [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n"),
            expect=("init.yaml", "T_cam_lidar", "rotation"),
        ),
        C("calibrate-init-missing", line % "none.yaml", expect="none.yaml"),
    ]
    return cases
