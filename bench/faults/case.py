"""A fault case and its result: what runs, what must come out (the runner checks it)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from bench.faults.runner import Workspace


#: A step builds part of a case's inputs in its workspace.
Step = Callable[["Workspace"], None]


@dataclass(frozen=True)
class Case:
    """One bad input or fault. ``argv`` items may hold ``{ws}`` (the workspace folder).

    ``exit``: the exit code (or the codes) that are right. ``expect``: fragments the output
    must hold (compared without case and whitespace); ``forbid``: fragments it must not hold.
    ``may_change``: workspace globs of files that may change or appear (also after a failure).
    ``{ws}`` in ``expect``/``forbid`` is the workspace too.
    ``interrupt``: send SIGINT (``stop_signal``) this many seconds after start, or as soon as
    the output holds ``interrupt_on`` or a path matches ``interrupt_on_file`` (the first).
    ``check(ws, output)``: further reasons.
    ``note``: why the expectation is what it is, where that is a choice.
    """

    name: str
    argv: tuple[str, ...]
    make: tuple[Step, ...] = ()
    exit: int | tuple[int, ...] = 2
    expect: tuple[str, ...] = ()
    forbid: tuple[str, ...] = ()
    defect: int | None = None
    env: dict[str, str] = field(default_factory=dict)
    cwd: str | None = None
    may_change: tuple[str, ...] = ()
    interrupt: float | None = None
    interrupt_on: str | None = None
    interrupt_on_file: str | None = None  # ... or once this workspace glob matches a path
    timeout: float = 90.0
    subprocess: bool = False
    check: Callable[[Workspace, str], list[str]] | None = None
    note: str = ""
    slow: bool = False  # over ~10 s (pytest -m "not slow" leaves it out)
    stop_signal: str = "SIGINT"  # what the interrupt sends (SIGTERM: exit 143, "terminated")
    memory_gb: float | None = None  # address-space cap of the subprocess (RLIMIT_AS)
    plain_folders: tuple[str, ...] = ()  # new folders that are only parents (no marker)

    @property
    def command(self) -> str:
        """The mapweave command (``eval`` for its subcommands), past the global options."""
        words = [a for a in self.argv if not a.startswith("-") and "{ws}" not in a]
        return words[0] if words else ""

    @property
    def exits(self) -> tuple[int, ...]:
        return self.exit if isinstance(self.exit, tuple) else (self.exit,)

    @property
    def needs_subprocess(self) -> bool:
        return bool(self.subprocess or self.stops or self.cwd or self.memory_gb)

    @property
    def stops(self) -> bool:
        """The runner sends a signal (an interrupt, a kill)."""
        return bool(self.interrupt or self.interrupt_on or self.interrupt_on_file)


@dataclass
class Result:
    """What one case did and why it is not clean (``reasons`` empty = clean)."""

    name: str
    code: int | None
    seconds: float
    output: str
    reasons: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)

    @property
    def clean(self) -> bool:
        return not self.reasons

    def describe(self) -> str:
        tail = "\n".join(line.rstrip() for line in self.output.strip().splitlines()[-12:])
        return f"{self.name}: " + "; ".join(self.reasons) + f"\n--- output (tail) ---\n{tail}"
