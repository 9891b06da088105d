"""zenoh sessions on explicit endpoints, and the test bench's faulty link.

:func:`open_session` opens a zenoh peer that listens on or connects to one endpoint
(``tcp/127.0.0.1:7447``), with multicast scouting off: nothing is discovered or reached but
the endpoint named. :func:`check_endpoint` accepts ``tcp/HOST:PORT`` (and ``udp``, ``quic``,
``tls``), and tells whether it is loopback.

:class:`FaultyLink` sits between the agent's encoder and the link (``mapweave agent
--inject``): it loses, duplicates, holds back (reorders) or corrupts (flips one byte of)
chunks with the given probabilities, seeded. It is a test bench: the server must fuse exactly
what an unfaulty link would have delivered.
"""

from __future__ import annotations

import ipaddress
import json
import re
from dataclasses import dataclass, field

import numpy as np

from mapweave.errors import InputError

_ENDPOINT = re.compile(r"(tcp|udp|quic|tls)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):(\d{1,5})")


def check_endpoint(text: str, option: str) -> bool:
    """True when ``text`` is a loopback endpoint; InputError naming ``option`` when it is not
    ``PROTO/HOST:PORT``."""
    m = _ENDPOINT.fullmatch(str(text))
    if m is None or not 0 < int(m.group(3)) < 65536:
        raise InputError(
            f"expected an endpoint such as tcp/127.0.0.1:7447, got {text!r}", field=option
        )
    host = m.group(2).strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def open_session(zenoh, *, listen: str | None = None, connect: str | None = None):
    """A zenoh peer session listening on / connecting to the given endpoint only."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("peer"))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    cfg.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    if connect:  # keep trying while the server is down (restart); never give up
        cfg.insert_json5("connect/timeout_ms", "-1")
        cfg.insert_json5("connect/exit_on_failure", "false")
    return zenoh.open(cfg)


_FAULTS = ("lose", "duplicate", "reorder", "corrupt")


@dataclass
class FaultyLink:
    lose: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    seed: int = 0
    counts: dict = field(default_factory=lambda: dict.fromkeys(_FAULTS, 0))
    _held: list = field(default_factory=list)

    @classmethod
    def parse(cls, text: str | None) -> FaultyLink | None:
        """``lose=0.1,duplicate=0.1,reorder=0.1,corrupt=0.1,seed=0`` (any subset), or None."""
        if not text:
            return None
        kw = {}
        for item in text.split(","):
            name, _, value = item.partition("=")
            name = name.strip()
            try:
                kw[name] = int(value) if name == "seed" else float(value)
            except ValueError:
                kw[name] = None
            if name not in (*_FAULTS, "seed") or kw[name] is None:
                raise InputError(
                    f"expected NAME=VALUE with NAME one of {', '.join(_FAULTS)}, seed; got "
                    f"{item!r}",
                    field="--inject",
                )
            if name != "seed" and not 0 <= kw[name] < 1:
                raise InputError(f"{name} must be a probability in [0, 1)", field="--inject")
        link = cls(**kw)
        link._rng = np.random.default_rng(link.seed)
        return link

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def apply(self, data: bytes) -> list[bytes]:
        """What goes on the wire for one chunk ``data``: nothing, it, it twice, a corrupt copy,
        or an earlier held-back chunk before it."""
        r = self._rng.random(4)
        if r[0] < self.lose:
            self.counts["lose"] += 1
            return []
        out = [data]
        if r[3] < self.corrupt:
            self.counts["corrupt"] += 1
            b = bytearray(data)
            b[int(self._rng.integers(len(b)))] ^= 0xFF
            out = [bytes(b)]
        if r[1] < self.duplicate:
            self.counts["duplicate"] += 1
            out = out + out
        if r[2] < self.reorder:
            self.counts["reorder"] += 1
            self._held.append(out)  # goes out after the next chunk
            return []
        held, self._held = [x for h in self._held for x in h], []
        return out + held
