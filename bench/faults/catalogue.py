"""The full catalogue: every command's cases in one stable order (names are unique)."""

from __future__ import annotations

from bench.faults.case import Case
from bench.faults.cases_align import localize_cases, register_cases
from bench.faults.cases_cli import cli_cases, config_cases, demo_cases, simulate_cases
from bench.faults.cases_eval import markers_cases, trajectory_cases
from bench.faults.cases_eval_maps import map_quality_cases, miou_cases, report_cases
from bench.faults.cases_fuse import fuse_cases, landmarks_cases
from bench.faults.cases_info import bag_cases, info_cases, pcd_folder_cases
from bench.faults.cases_live import live_cases
from bench.faults.cases_mapping import map_cases, odometry_cases
from bench.faults.cases_perception import (
    calibrate_cases,
    perceive_cases,
    segment_cases,
    train_cases,
)
from bench.faults.cases_ui import ui_cases


def catalogue() -> list[Case]:
    """Every case, in command order (names are unique)."""
    cases = [
        *info_cases(),
        *odometry_cases(),
        *map_cases(),
        *landmarks_cases(),
        *fuse_cases(),
        *live_cases(),
        *register_cases(),
        *localize_cases(),
        *ui_cases(),
        *train_cases(),
        *trajectory_cases(),
        *markers_cases(),
        *map_quality_cases(),
        *miou_cases(),
        *report_cases(),
        *perceive_cases(),
        *segment_cases(),
        *calibrate_cases(),
        *config_cases(),
        *simulate_cases(),
        *demo_cases(),
        *cli_cases(),
        *bag_cases(),
        *pcd_folder_cases(),
    ]
    names = [c.name for c in cases]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"duplicate case names: {sorted(dup)}")
    return cases


CASES: list[Case] = catalogue()
