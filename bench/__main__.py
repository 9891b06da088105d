"""``python -m bench [NAME ...] [--quick] [--out FILE]``: run the benchmarks, print, save.

Discovers ``bench/bench_*.py`` (NAME filters by module name without the ``bench_`` prefix, or
by a substring of it), calls each module's ``run(quick)`` and collects its rows. A module that
fails is reported (its error becomes a row with a NaN value) and the others still run. The rows
are written atomically to ``bench/results.json`` as a JSON list (rows of modules not run this
time are kept from the previous file).
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import math
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent


def discover(names: list[str]) -> list[str]:
    mods = sorted(p.stem for p in HERE.glob("bench_*.py"))
    if names:
        mods = [m for m in mods if any(n == m[len("bench_") :] or n in m for n in names)]
    return mods


def run_module(mod: str, quick: bool) -> list[dict]:
    from bench.common import result

    try:
        rows = importlib.import_module(f"bench.{mod}").run(quick)
    except Exception as e:  # noqa: BLE001 - one broken benchmark must not stop the others
        traceback.print_exc()
        return [result(f"{mod}: failed", math.nan, "", f"{type(e).__name__}: {e}", math.nan)]
    for r in rows:
        r.setdefault("module", mod)
    return rows


def _num(value, spec: str) -> str:
    """A number for the table; a missing value (None) prints as '-'."""
    return "-" if value is None else format(value, spec)


def print_table(rows: list[dict]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title="benchmarks (ratio = value / reference value)")
    for c in ("name", "value", "unit", "reference", "reference value", "ratio"):
        t.add_column(c, justify="left" if c in ("name", "reference") else "right")
    for r in rows:
        t.add_row(
            str(r["name"]),
            _num(r.get("value"), ".4g"),
            str(r.get("unit", "")),
            str(r.get("reference", "")),
            _num(r.get("reference_value"), ".4g"),
            _num(r.get("ratio"), ".3g"),
        )
    Console().print(t)


def _merge(path: Path, rows: list[dict], mods: list[str]) -> list[dict]:
    """Earlier rows of modules not run this time are kept, so a filtered run updates in place."""
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return rows
    if not isinstance(old, list):
        return rows
    return [r for r in old if isinstance(r, dict) and r.get("module") not in mods] + rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="benchmark modules to run (default: all)")
    ap.add_argument("--quick", action="store_true", help="smaller problem sizes")
    ap.add_argument("--out", type=Path, default=HERE / "results.json", help="results file")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    mods = discover(args.names)
    if not mods:
        print(f"no benchmark matches {args.names}", file=sys.stderr)
        return 2
    rows: list[dict] = []
    for mod in mods:
        t0 = time.perf_counter()
        print(f"running {mod} ...", file=sys.stderr, flush=True)
        rows += run_module(mod, args.quick)
        print(f"  {mod} took {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    print_table(rows)
    from mapweave.io.atomic import atomic_write_text

    atomic_write_text(
        args.out, json.dumps(_merge(args.out, rows, mods), indent=2, default=float) + "\n"
    )
    print(f"wrote {args.out}", file=sys.stderr)
    return 1 if any(math.isnan(r["value"]) for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
