"""Cases of ``config``, ``simulate``, ``demo`` and of the command line itself."""

from __future__ import annotations

from bench.faults.case import Case
from bench.faults.kit import RUN, C, W, folder_complete
from bench.faults.steps import killed, mkdir, text


# -- config ---------------------------------------------------------------------------------------
def config_cases() -> list[Case]:
    yaml_cases = [
        ("invalid-yaml", "mapping: [unclosed\n", "c.yaml"),
        ("a-list", "- 1\n- 2\n", "c.yaml"),
        ("unknown-section", "nosuch:\n  x: 1\n", "nosuch"),
        ("unknown-field", "mapping:\n  nosuch: 1\n", "nosuch"),
        ("negative-voxel", "mapping:\n  voxel_size: -1\n", "voxel_size"),
        ("huge-voxel", "mapping:\n  voxel_size: 1.0e+308\n", "voxel_size"),
        ("text-for-number", "odometry:\n  max_range: far\n", "max_range"),
        ("nan-number", "odometry:\n  max_range: .nan\n", "max_range"),
    ]
    cases = [C("config-dump-good", "config dump", exit=0, expect="mapping")]
    for n, body, frag in yaml_cases:
        defect = 15 if "voxel" in n or "nan" in n else None
        line = f"--config {W}/c.yaml config dump"
        cases.append(C(f"config-file-{n}", line, text("c.yaml", body), expect=frag, defect=defect))
    cases += [
        C(
            "config-file-endless-device",
            "--config /dev/zero config dump",
            expect="/dev/zero",
            memory_gb=1.5,
            timeout=30,
            note="a device that never ends (or a 10 GB file) as --config: refused by size or "
            "kind, not read into memory until it fails (capped at 1.5 GB here)",
        ),
        C("config-file-missing", "--config {ws}/nope.yaml config dump", expect="nope.yaml"),
        C("config-file-folder", "--config {ws}/cd config dump", mkdir("cd"), expect="{ws}/cd"),
        C(
            "config-file-empty",
            "--config {ws}/c.yaml config dump",
            text("c.yaml", ""),
            exit=(0, 2),
            note="an empty YAML file is an empty configuration (defaults) or refused",
        ),
    ]
    env_cases = [
        ("voxel-huge", "MAPWEAVE__MAPPING__VOXEL_SIZE", "1e308", "voxel_size"),
        ("voxel-text", "MAPWEAVE__MAPPING__VOXEL_SIZE", "big", "voxel_size"),
        ("unknown-section", "MAPWEAVE__NOSUCH__X", "1", "nosuch"),
        ("unknown-field", "MAPWEAVE__MAPPING__NOSUCH", "1", "nosuch"),
        ("gravity-negative", "MAPWEAVE__ODOMETRY__GRAVITY", "-9.81", "gravity"),
        ("gravity-huge", "MAPWEAVE__ODOMETRY__GRAVITY", "1e300", "gravity"),
        ("em-sigma-inf", "MAPWEAVE__FUSION__EM_SIGMA_M", "inf", "em_sigma_m"),
        (
            "keyframe-distance-huge",
            "MAPWEAVE__SYNC__KEYFRAME_DISTANCE",
            "1e308",
            "keyframe_distance",
        ),
        ("section-not-a-mapping", "MAPWEAVE__MAPPING", "3", "mapping"),
        ("yaml-garbage", "MAPWEAVE__MAPPING__VOXEL_SIZE", "[1, 2", "voxel_size"),
    ]
    cases += [
        C(f"config-env-{n}", "config dump", env={k: v}, expect=frag, defect=15)
        for n, k, v, frag in env_cases
    ]
    return cases


# -- simulate -------------------------------------------------------------------------------------
def simulate_cases() -> list[Case]:
    sp = dict(timeout=30)  # in-process: refused before any simulation (else: the alarm)
    cases = [
        C(
            f"simulate-{n}",
            f"simulate --quick --out {W}/m {opt}",
            expect=frag,
            # 100000 agents missed would queue work the alarm cannot stop: a subprocess
            subprocess=n == "agents-huge",
            **sp,
        )
        for n, opt, frag in (
            ("agents-0", "--agents 0", "agents"),
            ("agents-negative", "--agents -2", "agents"),
            ("agents-huge", "--agents 100000", "agents"),
            ("duration-negative", "--duration -1", "duration"),
            ("duration-nan", "--duration nan", "duration"),
            ("duration-inf", "--duration inf", "duration"),
            ("scenario-unknown", "--scenario moon", "moon"),
            ("lidar-unknown", "--lidar hdl9000", "hdl9000"),
            ("workers-0", "--workers 0", "workers"),
            ("seed-text", "--seed abc", "seed"),
            ("seed-negative", "--seed -1", "seed"),
        )
    ]
    cases += [
        C(
            "simulate-out-existing",
            "simulate --quick --out {ws}/m",
            mkdir("m", ["x"]),
            expect="{ws}/m",
            **sp,
        ),
        C(
            "simulate-out-foreign-overwrite",
            "simulate --quick --out {ws}/m --overwrite",
            mkdir("m", ["notes.txt"]),
            expect="{ws}/m",
            defect=1,
            **sp,
        ),
        C(
            "simulate-out-under-a-file",
            "simulate --quick --out {ws}/afile/m",
            text("afile", "x"),
            expect="afile",
            defect=5,
            **sp,
        ),
        C(
            "simulate-out-in-proc",
            "simulate --quick --out /proc/mapweave-m",
            expect="/proc",
            defect=5,
            **sp,
        ),
        C(
            "simulate-out-is-a-file",
            "simulate --quick --out {ws}/afile --overwrite",
            text("afile", "x"),
            expect="afile",
            defect=1,
            **sp,
        ),
        C(
            "simulate-interrupt",
            "simulate --agents 1 --duration 60 --out {ws}/m",
            exit=130,
            expect="interrupted",
            interrupt=7.0,
            timeout=120,
            defect=2,
        ),
        C(
            "simulate-kill-9",
            "simulate --agents 1 --duration 60 --out {ws}/m",
            exit=-9,
            interrupt_on_file=".m.*.tmp",  # the mission folder is being built
            interrupt=20.0,
            timeout=120,
            stop_signal="SIGKILL",
            may_change=(".m.*",),
            defect=13,
            note="kill -9 while the mission is written: its hidden .m.PID.*.tmp stays (nothing "
            "can run; the next run removes it, see map-stale-temp-cleaned), but no m appears",
        ),
        C(
            "simulate-after-kill-9",
            "simulate --quick --agents 1 --out {ws}/m",
            killed("simulate --agents 1 --duration 60 --out {ws}/m", ".m.*.tmp"),
            exit=0,
            may_change=("m",),
            expect=("removed", ".m."),
            check=folder_complete("m", "mission.json"),
            defect=13,
            note="the run after a kill -9 of the same output removes the dead run's temp folder "
            "and names it",
        ),
        C(
            "simulate-env-bad",
            "simulate --quick --out {ws}/m",
            env={"MAPWEAVE__SIM__NOSUCH": "1"},
            expect="nosuch",
            **sp,
        ),
    ]
    return cases


# -- demo -----------------------------------------------------------------------------------------
def demo_cases() -> list[Case]:
    sp = dict(timeout=30)  # in-process: refused before any simulation (else: the alarm)
    return [
        C(
            "demo-out-existing",
            "demo --quick --out {ws}/d",
            mkdir("d", ["mine.txt"]),
            expect="{ws}/d",
            defect=1,
            **sp,
        ),
        C(
            "demo-out-existing-empty",
            "demo --quick --out {ws}/d",
            mkdir("d"),
            expect=("{ws}/d", "--overwrite"),
            defect=1,
            **sp,
            note="any existing --out needs --overwrite",
        ),
        C(
            "demo-out-foreign-overwrite",
            "demo --quick --out {ws}/d --overwrite",
            mkdir("d", ["mine.txt"]),
            expect="{ws}/d",
            defect=1,
            **sp,
        ),
        C(
            "demo-out-existing-run",
            "demo --quick --out {ws}/run",
            RUN,
            expect=("{ws}/run", "--overwrite"),
            defect=1,
            **sp,
        ),
        C(
            "demo-out-under-a-file",
            "demo --quick --out {ws}/afile/d",
            text("afile", "x"),
            expect="afile",
            defect=5,
            **sp,
        ),
        C(
            "demo-out-is-a-file",
            "demo --quick --out {ws}/afile",
            text("afile", "x"),
            expect="afile",
            defect=1,
            **sp,
        ),
        C("demo-agents-0", "demo --quick --out {ws}/d --agents 0", expect="agents", **sp),
        C(
            "demo-duration-negative",
            "demo --quick --out {ws}/d --duration -5",
            expect="duration",
            **sp,
        ),
        C("demo-duration-nan", "demo --quick --out {ws}/d --duration nan", expect="duration", **sp),
        C("demo-seed-negative", "demo --quick --out {ws}/d --seed -1", expect="seed", **sp),
        C(
            "demo-interrupt",
            "demo --quick --out {ws}/d",
            exit=130,
            expect="interrupted",
            interrupt=10.0,
            timeout=150,
            may_change=(".d.work",),
            defect=2,
            slow=True,
            note="no run folder and no partial data left; the demo's own work folder .RUN.work "
            "(kept by design for fuse --update, docs/run_folder.md) may stay",
        ),
    ]


# -- the command line itself ----------------------------------------------------------------------
def cli_cases() -> list[Case]:
    return [
        C("cli-unknown-command", "mapz", expect="mapz"),
        C("cli-unknown-option", "info --nope", expect="--nope"),
        C("cli-verbose-count", "-v config dump", exit=0, defect=20),
        C("cli-verbose-twice", "-vv config dump", exit=0, defect=20),
        C("cli-version", "--version", exit=0, expect="mapweave"),
        C("cli-help", "--help", exit=0, expect="Usage"),
        C("cli-eval-no-subcommand", "eval nope", expect="nope"),
    ]
