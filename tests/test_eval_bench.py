"""The benchmark harness (bench/__main__.py): discovery, filtering and the results file."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import REPO


def _bench_main():
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    import bench.__main__ as bm

    return bm


def test_discover_and_filter():
    bm = _bench_main()
    mods = bm.discover([])
    assert "bench_eval" in mods and all(m.startswith("bench_") for m in mods)
    assert bm.discover(["eval"]) == ["bench_eval"]
    assert bm.discover(["no-such-benchmark"]) == []


def test_merge_keeps_rows_of_modules_not_run(tmp_path):
    bm = _bench_main()
    out = tmp_path / "results.json"
    out.write_text(
        json.dumps([{"name": "a", "module": "bench_x"}, {"name": "b", "module": "bench_eval"}])
    )
    merged = bm._merge(out, [{"name": "c", "module": "bench_eval"}], ["bench_eval"])
    assert [r["name"] for r in merged] == ["a", "c"]


def test_result_row_and_machine():
    _bench_main()
    from bench.common import result

    r = result("t", 2.0, "s", "ref", 4.0)
    assert r["ratio"] == 0.5
    assert set(r) >= {"name", "value", "unit", "reference", "reference_value", "ratio", "machine"}
    assert "Python" in r["machine"]


def test_unknown_name_exits_2():
    proc = subprocess.run(
        [sys.executable, "-m", "bench", "no-such-benchmark"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "no benchmark matches" in proc.stderr


def test_table_prints_rows_without_a_reference_value(capsys):
    from bench.__main__ import print_table

    print_table(
        [
            {
                "name": "n",
                "value": 2.0,
                "unit": "x",
                "reference": "target",
                "reference_value": None,
                "ratio": None,
            }
        ]
    )
    out = capsys.readouterr().out
    assert "n" in out and "-" in out
