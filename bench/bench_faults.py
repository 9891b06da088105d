"""The bad-input and fault sweep of issue 15 (bench/faults/): how many cases are clean.

Builds the small fixtures in a temp folder, runs every case of the catalogue one after another
(``--quick``: every third case, the browser app and interrupts included), prints the cases that
are not clean with their reasons, and returns two rows:

* ``faults: cases clean`` -- clean cases (value) of the cases tried (reference value); target
  all of them;
* ``faults: files lost`` -- user files a case deleted or changed (target 0).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from bench import faults as fc
from bench.common import result


def _print_unclean(results: list[fc.Result]) -> None:
    bad = [r for r in results if not r.clean]
    print(f"faults: {len(results) - len(bad)} of {len(results)} cases clean", file=sys.stderr)
    for r in bad:
        print(f"  NOT CLEAN {r.name}: {'; '.join(r.reasons)}", file=sys.stderr)


def run(quick: bool = False) -> list[dict]:
    cases = fc.CASES[::3] if quick else fc.CASES
    with tempfile.TemporaryDirectory(prefix="mapweave-faults-") as tmp:
        t0 = time.perf_counter()
        fx = fc.build_fixtures(Path(tmp) / "fixtures")
        t_fx = time.perf_counter() - t0
        results = fc.run_all(cases, fx, Path(tmp) / "cases")
        wall = time.perf_counter() - t0
    _print_unclean(results)
    clean = sum(r.clean for r in results)
    lost = sum(len(r.lost) for r in results)
    extra = {
        "wall_s": wall,
        "fixtures_s": t_fx,
        "unclean": [r.name for r in results if not r.clean],
    }
    return [
        result("faults: cases clean", clean, "cases", "cases tried", len(results), **extra),
        result("faults: files lost", lost, "files", "target", 0, ratio=float(lost)),
    ]
