"""Cases of ``serve`` and ``agent`` (issue 18, docs/live.md): bad options and inputs are refused
before any zenoh session opens; the live faults themselves (lost, duplicated, reordered,
corrupt chunks, an agent dropping out, the server killed) are tests/test_live.py's."""

from __future__ import annotations

from bench.faults.case import Case
from bench.faults.kit import SESS, C, common_path_cases
from bench.faults.steps import mkdir, text


def live_cases() -> list[Case]:
    cases = common_path_cases("agent")
    cases += [
        C("agent-not-a-session", "agent {ws}/plain", mkdir("plain"), expect="plain"),
        C("agent-bad-budget", "agent {ws}/sess --budget fast", SESS, expect="--budget"),
        C("agent-zero-budget", "agent {ws}/sess --budget 0kB/s", SESS, expect="--budget"),
        C("agent-bad-endpoint", "agent {ws}/sess --connect localhost", SESS, expect="--connect"),
        C("agent-bad-inject", "agent {ws}/sess --inject lose=2", SESS, expect="--inject"),
        C("agent-bad-name", "agent {ws}/sess --agent ../up", SESS, expect="--agent"),
        C(
            "agent-other-agent",
            "agent {ws}/sess --agent someone",
            SESS,
            expect=("someone", "sess"),
            note="--agent must name the session's agent (the server keys its inbox by it)",
        ),
        C("serve-bad-endpoint", "serve --out {ws}/r --listen 7447", expect="--listen"),
        C(
            "serve-out-not-mapweave",
            "serve --out {ws}/mine",
            mkdir("mine"),
            text("mine/notes.txt", "keep"),
            expect="mine",
        ),
        C("serve-out-a-file", "serve --out {ws}/afile", text("afile", "x"), expect="afile"),
    ]
    return cases
