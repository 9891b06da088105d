"""Fit the temperature of every shipped segmenter on held-out simulator worlds (issue 16).

    python scripts/calibrate_segmenters.py [NAME ...] [--seed 13 --seed 14] [--dry-run]
        [--figure docs/calibration.png]

NAME: ``image:urban``, ``point:urban_mid360``, ... (default: every shipped image and LiDAR
model). For each model :mod:`mapweave.learning.seg_calibration` renders the world seeds given
(default 13 and 14: no shipped model trained or validated on them, and neither the demo's 0,
the benchmarks' 11 nor the tests' 23), runs the model at temperature 1, fits the temperature
by the negative log-likelihood and writes ``calibration: {temperature, ece_before, ece_after,
world_seeds, ...}`` into the model's JSON (atomic), which the segmenters apply at inference.
A seed the model's metadata says it trained on is refused. ``--figure``: the reliability
diagrams of all models, before and after, as one PNG. ``--dry-run``: print, write nothing.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path


def _models() -> list[tuple[str, str]]:
    from mapweave.perception.image_segmenter import SHIPPED
    from mapweave.perception.point_segmenter import shipped_models

    return [("image", n) for n in SHIPPED] + [("point", n) for n in shipped_models()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="*", help="kind:name (default: every shipped model)")
    ap.add_argument("--seed", type=int, action="append", help="held-out world seed (repeat)")
    ap.add_argument("--dry-run", action="store_true", help="fit and print, write nothing")
    ap.add_argument("--figure", type=Path, help="write the reliability diagrams here (PNG)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from mapweave.learning.seg_calibration import DEFAULT_SEEDS, calibrate, write_calibration

    todo = [tuple(m.split(":", 1)) for m in args.models] or _models()
    seeds = tuple(args.seed or DEFAULT_SEEDS)
    done = {}
    for kind, name in todo:
        cal = calibrate(kind, name, seeds)
        done[f"{kind}:{name}"] = cal
        brief = {k: cal[k] for k in ("temperature", "ece_before", "ece_after", "accuracy")}
        print(f"{kind}:{name}", json.dumps(brief), flush=True)
        if not args.dry_run:
            print("  wrote", write_calibration(kind, name, cal), flush=True)
    if args.figure:
        from mapweave.report.calibration_section import reliability_figure

        args.figure.write_bytes(reliability_figure(done))
        print("figure:", args.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
