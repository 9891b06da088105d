"""Cases of ``odometry`` and ``map`` (a sequence in, a trajectory or a session out)."""

from __future__ import annotations

import os

from bench.faults.case import Case
from bench.faults.kit import SEQ, SESS, C, W, common_path_cases, folder_complete
from bench.faults.steps import append, data, edit_text, mkdir, stale, symlink, text, truncate, use


def stopped(command: str, line: str) -> list[Case]:
    """``COMMAND-interrupt`` (Ctrl-C: exit 130, defect 2) and ``COMMAND-sigterm`` (a scheduler,
    docker stop: 143) once the first scan of the long sequence is in: the command unwinds, no
    partial output is left."""
    common = dict(interrupt_on="LiDAR-only", interrupt=20.0, timeout=120)
    return [
        C(f"{command}-interrupt", line, use("longseq", "seq"), exit=130, expect="interrupted",
          defect=2, **common),
        C(f"{command}-sigterm", line, use("longseq", "seq"), exit=143, expect="terminated",
          stop_signal="SIGTERM", **common),
    ]  # fmt: skip


# -- odometry -------------------------------------------------------------------------------------
def odometry_cases() -> list[Case]:
    cases = common_path_cases("odometry", f"--out {W}/t.tum")
    cases += [
        C(
            "odometry-good",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            exit=0,
            may_change=("t.tum",),
        ),
        C(
            "odometry-out-parents-made",
            "odometry {ws}/seq --out {ws}/a/b/t.tum --format kitti",
            SEQ,
            exit=0,
            may_change=("a",),
            plain_folders=("a",),
            check=lambda ws, out: [] if ws.path("a/b/t.tum").is_file() else ["no a/b/t.tum"],
        ),
        C(
            "odometry-out-existing-dir",
            "odometry {ws}/seq --out {ws}/outdir",
            SEQ,
            mkdir("outdir", ["keep.txt"]),
            expect="outdir",
            defect=5,
        ),
        C(
            "odometry-out-under-a-file",
            "odometry {ws}/seq --out {ws}/afile/t.tum",
            SEQ,
            text("afile", "x"),
            expect="afile",
            defect=5,
        ),
        C(
            "odometry-out-in-proc",
            "odometry {ws}/seq --out /proc/mapweave-t.tum",
            SEQ,
            expect="/proc",
            defect=5,
        ),
        C(
            "odometry-out-is-a-scan",
            "odometry {ws}/seq --out {ws}/seq/velodyne/000000.bin",
            SEQ,
            expect="000000.bin",
            defect=1,
        ),
        C(
            "odometry-out-is-poses",
            "odometry {ws}/seq --out {ws}/seq/poses.txt",
            SEQ,
            expect="poses.txt",
            defect=1,
        ),
        C(
            "odometry-bad-format",
            "odometry {ws}/seq --out {ws}/t.tum --format xyz",
            SEQ,
            expect="--format",
        ),
        C(
            "odometry-max-frames-0",
            "odometry {ws}/seq --out {ws}/t.tum --max-frames 0",
            SEQ,
            expect="--max-frames",
        ),
        C(
            "odometry-max-frames-text",
            "odometry {ws}/seq --out {ws}/t.tum --max-frames x",
            SEQ,
            expect="--max-frames",
        ),
        C(
            "odometry-truncated-scan",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            append("seq/velodyne/000003.bin", b"\0\0\0"),
            expect="000003.bin",
        ),
        C(
            "odometry-label-size-mismatch",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            truncate("seq/labels/000002.label", 400),
            expect="000002.label",
        ),
        C(
            "odometry-times-decreasing",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            text("seq/times.txt", "0.5\n0.4\n0.3\n0.2\n0.1\n0.0\n"),
            expect="times.txt",
        ),
        C(
            "odometry-times-nan",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            text("seq/times.txt", "0\n0.1\nnan\n0.3\n0.4\n0.5\n"),
            expect="times.txt",
        ),
        C(
            "odometry-short-poses",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            edit_text("seq/poses.txt", lambda s: s.splitlines()[0] + "\n"),
            exit=0,
            may_change=("t.tum",),
            expect="poses.txt",
            forbid=(": :",),
            defect=17,
            note="a warning naming poses.txt (1 pose for 6 scans); no stray ': :'",
        ),
        C(
            "odometry-garbage-poses",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            text("seq/poses.txt", "1 2 3\n"),
            exit=(0, 2),
            may_change=("t.tum",),
            expect="poses.txt",
            note="poses.txt only serves the evaluation: a warning (exit 0) or a refusal (exit 2)",
        ),
        C(
            "odometry-env-bad-value",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            env={"MAPWEAVE__ODOMETRY__MAX_RANGE": "far"},
            expect="max_range",
        ),
        C(
            "odometry-env-unknown-field",
            "odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            env={"MAPWEAVE__ODOMETRY__NO_SUCH_FIELD": "1"},
            expect="no_such_field",
        ),
        *stopped("odometry", "odometry {ws}/seq --out {ws}/t.tum"),
        C(
            "odometry-verbose-flag",
            "-vv odometry {ws}/seq --out {ws}/t.tum",
            SEQ,
            exit=0,
            may_change=("t.tum",),
            defect=20,
        ),
    ]
    return cases


# -- map ------------------------------------------------------------------------------------------
def map_cases() -> list[Case]:
    m = f"map {W}/seq --no-perception --out"
    cases = common_path_cases("map", f"--out {W}/s")
    cases += [
        C(
            "map-good",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            exit=0,
            may_change=("s",),
            check=folder_complete("s", "manifest.json"),
        ),
        C(
            "map-out-parent-of-input-overwrite",
            "map {ws}/n/seq --no-perception --out {ws}/n --overwrite",
            use("agent/seq", "n/seq"),
            mkdir("n", ["keep.txt"]),
            expect="{ws}/n",
            defect=1,
        ),
        C(
            "map-out-is-input-overwrite",
            "map {ws}/seq --no-perception --out {ws}/seq --overwrite",
            SEQ,
            expect="seq",
            defect=1,
        ),
        C(
            "map-out-inside-input",
            "map {ws}/seq --no-perception --out {ws}/seq/s",
            SEQ,
            expect="seq",
            defect=1,
        ),
        C(
            "map-out-inside-input-overwrite",
            "map {ws}/seq --no-perception --out {ws}/seq/velodyne --overwrite",
            SEQ,
            expect="velodyne",
            defect=1,
        ),
        C(
            "map-out-foreign-folder-overwrite",
            "map {ws}/seq --no-perception --out {ws}/photos --overwrite",
            SEQ,
            mkdir("photos", ["a.jpg", "b.jpg"]),
            expect="photos",
            defect=1,
        ),
        C(
            "map-out-existing-session",
            "map {ws}/seq --no-perception --out {ws}/sess",
            SEQ,
            SESS,
            expect=("sess", "--overwrite"),
        ),
        C(
            "map-out-existing-session-overwrite",
            "map {ws}/seq --no-perception --out {ws}/sess --overwrite",
            SEQ,
            SESS,
            exit=0,
            may_change=("sess",),
            check=folder_complete("sess", "manifest.json"),
        ),
        C(
            "map-out-existing-file",
            "map {ws}/seq --no-perception --out {ws}/afile --overwrite",
            SEQ,
            text("afile", "precious\n"),
            expect="afile",
            defect=1,
        ),
        C(
            "map-out-under-a-file",
            "map {ws}/seq --no-perception --out {ws}/afile/s",
            SEQ,
            text("afile", "x"),
            expect="afile",
            defect=5,
        ),
        C(
            "map-out-in-proc",
            "map {ws}/seq --no-perception --out /proc/mapweave-s",
            SEQ,
            expect="/proc",
            defect=5,
        ),
        C(
            "map-label-every-negative",
            "map {ws}/seq --no-perception --out {ws}/s --label-every -1",
            SEQ,
            expect="--label-every",
        ),
        C(
            "map-point-seg-unknown",
            "map {ws}/seq --no-perception --out {ws}/s --point-seg magic",
            SEQ,
            expect="--point-seg",
        ),
        C(
            "map-segmenter-with-labels",
            "map {ws}/seq --no-perception --out {ws}/s --point-seg labels --segmenter garage",
            SEQ,
            expect="--point-seg",
        ),
        C(
            "map-segmenter-missing-file",
            "map {ws}/seq --no-perception --out {ws}/s --segmenter {ws}/nope.onnx",
            SEQ,
            expect="nope.onnx",
        ),
        C(
            "map-segmenter-garbage-onnx",
            "map {ws}/seq --no-perception --out {ws}/s --segmenter {ws}/junk.onnx",
            SEQ,
            data("junk.onnx", os.urandom(2000)),
            expect="junk.",
        ),
        C(
            "map-image-seg-missing-model",
            "map {ws}/seq --no-perception --out {ws}/s --image-seg {ws}/nope.onnx",
            SEQ,
            expect="nope.onnx",
        ),
        C(
            "map-image-label-map-alone",
            "map {ws}/seq --no-perception --out {ws}/s --image-label-map {ws}/labels.txt",
            SEQ,
            text("labels.txt", "road\n"),
            expect="--image-seg",
        ),
        C(
            "map-max-frames-0",
            "map {ws}/seq --no-perception --out {ws}/s --max-frames 0",
            SEQ,
            expect="--max-frames",
        ),
        C(
            "map-truncated-scan",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            append("seq/velodyne/000003.bin", b"\0\0\0"),
            expect="000003.bin",
        ),
        C(
            "map-empty-scan-file",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            text("seq/velodyne/000002.bin", ""),
            exit=(0, 2),
            may_change=("s",),
            expect="000002.bin",
            note="an empty scan may be skipped with a warning naming it, or refused",
        ),
        C(
            "map-label-size-mismatch",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            truncate("seq/labels/000001.label", 400),
            expect="000001.label",
        ),
        C(
            "map-label-not-multiple-of-4",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            append("seq/labels/000001.label", b"\0"),
            expect="000001.label",
        ),
        C(
            "map-short-times",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            text("seq/times.txt", "0\n0.1\n"),
            expect="times.txt",
        ),
        C(
            "map-point-seg-labels-semantickitti",
            "map {ws}/seq --no-perception --out {ws}/s --point-seg labels",
            SEQ,
            exit=0,
            may_change=("s",),
            forbid=("occupancy only",),
            check=lambda ws, out: (
                []
                if "semantickitti" in ws.path("s/manifest.json").read_text()
                else ["the session's label set is not semantickitti"]
            ),
            defect=10,
        ),
        C(
            "map-stale-temp-cleaned",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            stale(".s.4999999.k9x2a1.tmp"),
            exit=0,
            may_change=("s",),
            expect=".s.4999999.k9x2a1.tmp",
            check=folder_complete("s", "manifest.json"),
            defect=13,
            note="a temp folder of a dead process (PID 4999999) beside the same output is "
            "removed and named in the output",
        ),
        C(
            "map-stale-old-cleaned",
            "map {ws}/seq --no-perception --out {ws}/sess --overwrite",
            SEQ,
            SESS,
            stale(".sess.old-4999999"),
            exit=0,
            may_change=("sess",),
            expect=".sess.old-4999999",
            check=folder_complete("sess", "manifest.json"),
            defect=13,
        ),
        C(
            "map-stale-legacy-temp-reported",
            "map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            stale(".s.k9x2a1.tmp"),
            exit=0,
            may_change=("s", ".s.k9x2a1.tmp"),
            expect=".s.k9x2a1.tmp",
            check=folder_complete("s", "manifest.json"),
            defect=13,
            note="a temp without a PID (older mapweave) cannot be known dead: reported, kept",
        ),
        *stopped("map", "map {ws}/seq --no-perception --out {ws}/s"),
        C(
            "map-out-symlink-to-input-overwrite",
            "map {ws}/seq --no-perception --out {ws}/link --overwrite",
            SEQ,
            symlink("link", "{ws}/seq"),
            expect="{ws}/link",
            defect=1,
            note="an output that is a symbolic link to the input is the input",
        ),
        C(
            "map-out-symlink-to-foreign-overwrite",
            "map {ws}/seq --no-perception --out {ws}/link --overwrite",
            SEQ,
            mkdir("photos", ["a.jpg"]),
            symlink("link", "{ws}/photos"),
            expect="{ws}/link",
            defect=1,
        ),
        C(
            "map-out-dot-overwrite",
            "map {ws}/seq --no-perception --out . --overwrite",
            SEQ,
            mkdir("notes", ["todo.txt"]),
            cwd="{ws}",
            expect="{ws}",
            defect=1,
            note="'--out .' from the folder that holds the input (and your notes) is refused",
        ),
        C(
            "map-out-parents-made",
            "map {ws}/seq --no-perception --out {ws}/x/y/s",
            SEQ,
            exit=0,
            may_change=("x",),
            plain_folders=("x",),
            check=folder_complete("x/y/s", "manifest.json"),
        ),
        C(
            "map-out-with-spaces-and-unicode",
            "map {ws}/seq --no-perception --out '{ws}/my map ü'",
            SEQ,
            exit=0,
            may_change=("my map ü",),
            check=folder_complete("my map ü", "manifest.json"),
        ),
        C(
            "map-agent-name-escapes",
            "map {ws}/seq --no-perception --out {ws}/s --agent ../../evil",
            SEQ,
            expect="agent",
            note="the agent name becomes a folder name (agents/<agent>/): '../../evil' wrote "
            "evil/trajectory.tum beside the session; a name must be one plain path component",
        ),
        C(
            "map-agent-name-with-slash",
            "map {ws}/seq --no-perception --out {ws}/s --agent a/b",
            SEQ,
            expect="agent",
        ),
        C(
            "map-agent-name-empty",
            "map {ws}/seq --no-perception --out {ws}/s --agent ''",
            SEQ,
            expect="agent",
        ),
        C(
            "map-config-missing",
            "--config {ws}/nope.yaml map {ws}/seq --no-perception --out {ws}/s",
            SEQ,
            expect="nope.yaml",
        ),
    ]
    for value, why in (
        ("1e308", "huge"),
        ("0", "zero"),
        ("-0.2", "negative"),
        ("nan", "nan"),
        ("inf", "inf"),
        ("abc", "text"),
        ("1e-9", "tiny"),
    ):
        env = {"MAPWEAVE__MAPPING__VOXEL_SIZE": value}
        cases.append(
            C(
                f"map-env-voxel-size-{why}",
                f"{m} {W}/s",
                SEQ,
                env=env,
                expect="voxel_size",
                defect=15,
            )
        )
    for key, value in (
        ("MAPPING__MAX_RANGE", "1e308"),
        ("ODOMETRY__MAX_RANGE", "-5"),
        ("SYNC__KEYFRAME_INTERVAL", "-1"),
    ):
        name, field_ = key.lower().replace("__", "-"), key.split("__")[1].lower()
        env = {f"MAPWEAVE__{key}": value}
        cases.append(C(f"map-env-{name}", f"{m} {W}/s", SEQ, env=env, expect=field_, defect=15))
    return cases
