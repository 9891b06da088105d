"""The agent's byte budget: a token bucket, and the log of what was sent when.

:class:`TokenBucket` refills at ``rate`` bytes per second up to ``burst_s`` seconds' worth;
a send of n bytes waits until n tokens are there. Over any window of W seconds it lets through
at most ``rate * (W + burst_s)`` bytes: with the default ``burst_s`` 0.5 that is 10.5 / 10 of
the budget over 10 s, inside the 10 % the budget allows, with half a second to spare for the
jitter between sending and arrival (measured on the server's arrival log: under a load of 15
on 2 cores, arrivals bunch up by a few hundred milliseconds). Every byte put on the link counts:
retransmissions and (injected) duplicates too; zenoh's own framing (a few dozen bytes per
message) does not.

:class:`ByteLog` keeps (time, bytes) of every send: bytes per interval (logged by the agent,
summed in its summary) and the most bytes over any window (:func:`max_window`).
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field

import numpy as np

from mapweave.errors import InputError

_UNITS = {"": 1, "b": 1, "kb": 1000, "kib": 1024, "mb": 1000**2, "mib": 1024**2}


def parse_budget(text: str) -> float:
    """Bytes per second of ``20kB/s``, ``1.5MB/s``, ``500B/s``, ``64KiB/s`` (``/s`` optional);
    InputError naming the option otherwise."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([kKmM]i?[bB]|[bB])?\s*(/s)?\s*", str(text))
    if m is None or float(m.group(1)) <= 0:
        raise InputError(
            f"expected a byte rate such as 20kB/s, 1MB/s or 500B/s, got {text!r}", field="--budget"
        )
    return float(m.group(1)) * _UNITS[(m.group(2) or "").lower()]


class TokenBucket:
    def __init__(self, rate: float, burst_s: float = 0.5, clock=time.monotonic) -> None:
        self.rate = float(rate)
        self.capacity = self.rate * float(burst_s)
        self.clock = clock
        self.tokens = self.capacity
        self.t = clock()

    def delay(self, n: int) -> float:
        """Seconds until ``n`` bytes may go (0 when now)."""
        self._refill()
        return max(0.0, (min(n, self.capacity) - self.tokens) / self.rate)

    def take(self, n: int) -> None:
        self._refill()
        self.tokens -= n

    def _refill(self) -> None:
        now = self.clock()
        self.tokens = min(self.capacity, self.tokens + (now - self.t) * self.rate)
        self.t = now


@dataclass
class ByteLog:
    t0: float = field(default_factory=time.monotonic)
    times: list[float] = field(default_factory=list)
    sizes: list[int] = field(default_factory=list)

    def add(self, n: int, t: float | None = None) -> None:
        self.times.append((time.monotonic() if t is None else t) - self.t0)
        self.sizes.append(int(n))

    @property
    def total(self) -> int:
        return int(sum(self.sizes))

    def per_interval(self, interval: float = 1.0) -> list[int]:
        """Bytes sent in each ``interval`` seconds since the start."""
        if not self.times:
            return []
        idx = (np.asarray(self.times) // interval).astype(int)
        return np.bincount(idx, weights=self.sizes).astype(int).tolist()

    def max_window(self, window: float = 10.0) -> int:
        return max_window(self.times, self.sizes, window)


def max_window(times, sizes, window: float = 10.0) -> int:
    """The most bytes sent within any ``window`` seconds (sends at ``times``, of ``sizes``)."""
    t = np.asarray(times, float)
    if not len(t):
        return 0
    order = np.argsort(t, kind="stable")
    t, s = t[order], np.concatenate([[0], np.cumsum(np.asarray(sizes, float)[order])])
    end = np.searchsorted(t, t + window, side="left")  # sends in [t_i, t_i + window)
    return int(np.max(s[end] - s[np.arange(len(t))]))
