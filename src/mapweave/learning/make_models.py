"""Rebuild the shipped segmentation models: ``python -m mapweave.learning.make_models``.

For each scenario (``garage``, ``urban``): simulate seeds 1-5 (3 agents each, 20 s, every 4th
sweep: 15 sequences x 50 VLP-16 scans) into ``WORK/<name>`` in the SemanticKITTI layout, then
run ``mapweave train-seg`` with seed 5's sequences (12, 13, 14) as validation, writing
``OUT/<name>_rangenet.onnx`` + ``.json``. Seed 11 (bench) and 23 (tests) are held out.
Needs torch (the ``learn`` extra). About 5-7 min of simulation and 9-10 min of training per
model on one shared core (the figures in docs/learning.md).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

SCENARIOS = {"garage": "garage", "urban": "urban-canyon"}
SEEDS = (1, 2, 3, 4, 5)
VAL = ("12", "13", "14")  # seed 5's three agents
EPOCHS = {"garage": 10, "urban": 12}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("segdata"), help="dataset folder")
    ap.add_argument("--out", type=Path, default=Path(__file__).parents[1] / "models")
    ap.add_argument("--only", choices=sorted(SCENARIOS), action="append")
    ap.add_argument("--epochs", type=int, help="default: 10 garage, 12 urban")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    from mapweave.cli import app
    from mapweave.learning.simdata import write_dataset

    for name in args.only or sorted(SCENARIOS):
        data = args.work / name
        if not (data / "mapweave_simdata.json").is_file():
            write_dataset(
                data, SCENARIOS[name], SEEDS, agents=3, duration=20.0, stride=4, overwrite=True
            )
        cmd = [
            "train-seg",
            str(data),
            "--out",
            str(args.out / f"{name}_rangenet.onnx"),
            "--epochs",
            str(args.epochs or EPOCHS[name]),
            *sum((["--val", v] for v in VAL), []),
        ]
        app(cmd, standalone_mode=False)


if __name__ == "__main__":
    main()
