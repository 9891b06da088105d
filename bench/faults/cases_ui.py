"""Cases of ``ui`` (a subprocess: it serves until Ctrl-C)."""

from __future__ import annotations

from bench.faults.case import Case
from bench.faults.kit import SEQ, SESS, C, manifest_edit, set_keyframe, token_url
from bench.faults.steps import bound_port, data, text, truncate


# -- ui (a subprocess: it serves until Ctrl-C) ----------------------------------------------------
def ui_cases() -> list[Case]:
    # served: Ctrl-C (sent once the URL is printed) stops the app, exit 130 like any command
    opened = dict(interrupt_on="http://", exit=130, timeout=60, subprocess=True)
    sp = dict(timeout=20)  # in-process: checked before the server starts (else: the alarm)
    return [
        C(
            "ui-opens-on-one-keyframe-session",
            "ui {ws}/sess --port 18741",
            SESS,
            expect=("http://", "interrupted"),
            forbid=("cannot align", "--align"),
            defect=6,
            **opened,
            note="fewer than 3 keyframes with ground truth: the app opens (ATE n/a)",
        ),
        C(
            "ui-opens-on-sequence",
            "ui {ws}/seq --port 18742",
            SEQ,
            may_change=("seq.mapweave-edits",),
            expect=("http://", "interrupted"),
            **opened,
        ),
        C(
            "ui-unroutable-host",
            "ui {ws}/sess --port 18743 --host 999.1.1.1",
            SESS,
            expect="999.1.1.1",
            defect=3,
            **sp,
        ),
        C(
            "ui-unknown-host",
            "ui {ws}/sess --port 18744 --host no-such-host.invalid",
            SESS,
            expect="no-such-host.invalid",
            defect=3,
            **sp,
        ),
        C(
            "ui-foreign-address",
            "ui {ws}/sess --port 18745 --host 192.0.2.1",
            SESS,
            expect="192.0.2.1",
            defect=3,
            **sp,
        ),
        C("ui-port-too-big", "ui {ws}/sess --port 70000", SESS, expect="port", **sp),
        C("ui-port-negative", "ui {ws}/sess --port -1", SESS, expect="port", **sp),
        C(
            "ui-port-in-use",
            "ui {ws}/sess --port 18746",
            SESS,
            bound_port(18746),
            expect="18746",
            defect=3,
            **sp,
        ),
        C(
            "ui-any-host-needs-token",
            "ui {ws}/sess --port 18747 --host 0.0.0.0",
            SESS,
            expect=("token", "interrupted"),
            check=token_url,
            defect=12,
            **opened,
            note="a non-loopback host: a warning, and the printed URL carries a random token",
        ),
        C(
            "ui-truncated-keyframe",
            "ui {ws}/sess --port 18748",
            SESS,
            truncate("sess/keyframes/000000.npz"),
            expect="000000.npz",
            defect=4,
            **sp,
        ),
        C("ui-missing-session", "ui {ws}/nope --port 18752", **sp, expect="nope"),
        C(
            "ui-missing-poses",
            "ui {ws}/seq --port 18753 --poses {ws}/nope.tum",
            SEQ,
            expect="nope.tum",
            **sp,
        ),
        C(
            "ui-unknown-labelset",
            "ui {ws}/sess --port 18749 --labelset klingon",
            SESS,
            expect="klingon",
            **sp,
        ),
        C("ui-every-0", "ui {ws}/seq --port 18754 --every 0", SEQ, expect="every", **sp),
        C(
            "ui-edits-under-a-file",
            "ui {ws}/sess --port 18750 --edits {ws}/afile/e",
            SESS,
            text("afile", "x"),
            expect="afile",
            **sp,
        ),
        C(
            "ui-saved-edits-corrupt",
            "ui {ws}/sess --port 18755",
            SESS,
            text("sess/ui_edits.json", "{"),
            expect="ui_edits.json",
            **sp,
            note="earlier edits that cannot be read: refused, never opened empty (a save "
            "would then overwrite them)",
        ),
        C(
            "ui-saved-edits-future-version",
            "ui {ws}/sess --port 18756",
            SESS,
            text("sess/ui_edits.json", '{"format": "mapweave.ui_edits", "format_version": 99}'),
            expect=("ui_edits.json", "99"),
            defect=18,
            **sp,
        ),
        C(
            "ui-saved-labels-truncated",
            "ui {ws}/sess --port 18757",
            SESS,
            data("sess/ui_labels.npz", b"PK\x03\x04" + bytes(40)),
            expect="ui_labels.npz",
            defect=4,
            **sp,
        ),
        C(
            "ui-manifest-path-escapes",
            "ui {ws}/sess --port 18751",
            SESS,
            manifest_edit(lambda d: set_keyframe(d, "cloud", "../../../../etc/passwd")),
            expect="etc/passwd",
            defect=16,
            **sp,
        ),
    ]
