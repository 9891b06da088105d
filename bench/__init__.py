"""Benchmarks: ``python -m bench [NAME ...] [--quick]`` (``make bench``).

Each ``bench/bench_<name>.py`` exposes ``run(quick: bool) -> list[dict]``; every dict is one
measurement ``{name, value, unit, reference, reference_value, ratio, machine}`` taken side by side
with its reference system in the same run. :mod:`bench.__main__` discovers the modules, prints a
table of ratios and writes ``bench/results.json``.
"""
