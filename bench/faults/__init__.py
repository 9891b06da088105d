"""The bad-input and fault sweep (issue 15): a catalogue of cases and the runner that checks them.

One case = a command line, the steps that build its inputs in a fresh workspace (from small
fixtures built once, :func:`build_fixtures`), the exit code it must end with (2 for bad input,
130 for Ctrl-C, 143 for SIGTERM, 0 for a good input that must keep working) and the fragments
its output must hold (the file or field it names). :func:`run_case` runs it and checks, beyond
the exit code and the message:

* no ``Traceback`` and no numpy repr (``np.float64(...)``) in the output;
* every file that was in the workspace before is still there, byte for byte (unless the case
  says which may change);
* after a failure nothing new is left (no half-written output); after a success every new
  folder carries mapweave's marker (it is complete); never a hidden temp folder
  (``.NAME.*.tmp`` / ``.NAME.old-*``) left behind.

Commands run in-process through :func:`mapweave.cli.main` (output captured; an alarm bounds a
hang) where that is equivalent: most cases, at about 0.1 s each against 2-3 s for a new
interpreter. Signals (Ctrl-C, SIGTERM, kill -9), the served browser app, a working directory, a
memory cap and work an alarm cannot stop run in a subprocess (``python -m mapweave``, or the
console script's entry ``mapweave.cli:main`` through ``-c`` while the package has no
``__main__``).

Layout: :mod:`.case` (the Case and Result types), :mod:`.fixtures`, :mod:`.steps` (what builds
a case's inputs), :mod:`.runner`, :mod:`.kit` (what the cases are written with), the cases by
command in ``cases_*.py`` and :mod:`.catalogue` (all of them, in one order).

Used by ``tests/faults/`` (one test a case) and ``python -m bench faults`` (counts, a row in
bench/results.json). ``Case.defect`` names the issue-15 defect a case reproduces; ``Case.note``
says why an expectation is what it is where that was a choice.
"""

from bench.faults.case import Case, Result, Step
from bench.faults.catalogue import CASES, catalogue
from bench.faults.fixtures import Fixtures, build_fixtures, write_sequence
from bench.faults.runner import (
    COLUMNS,
    FORBIDDEN,
    MARKER,
    Workspace,
    check_files,
    check_output,
    entry_command,
    run_all,
    run_case,
)

__all__ = [
    "CASES",
    "COLUMNS",
    "FORBIDDEN",
    "MARKER",
    "Case",
    "Fixtures",
    "Result",
    "Step",
    "Workspace",
    "build_fixtures",
    "catalogue",
    "check_files",
    "check_output",
    "entry_command",
    "run_all",
    "run_case",
    "write_sequence",
]
