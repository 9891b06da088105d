"""``mapweave demo --live``: the demo's mission with every agent a separate process.

:func:`run_live_demo` reads as its steps:

1. simulate the demo's mission (:func:`mapweave.sim.routes.simulate_demo`) in the work folder
   beside OUT, and write the effective configuration there (every process reads it),
2. start ``mapweave serve`` on a free loopback port, writing OUT, and one ``mapweave agent
   BAG --work ...`` process per agent: each maps its bag into a session, then streams it in
   recorded time order within ``budget``,
3. print every agent's progress (parts acknowledged, bytes sent) until the server has fused
   every agent's complete session,
4. fuse the same sessions offline in the server's arrival order (the first agent is the global
   frame, eq. 10 fuses in that order) and compare the two global maps cell by cell
   (:func:`mapweave.live.compare.compare_global_maps`); written to OUT/live/compare.json.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from mapweave.errors import ProcessingError
from mapweave.io.atomic import atomic_write_text


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def run_live_demo(
    out: Path,
    cfg,
    *,
    quick: bool,
    seed: int,
    agents: int,
    duration: float,
    budget: str = "20kB/s",
    echo: Callable[[str], None] = print,
    timeout: float = 3600.0,
) -> dict:
    """Steps 1-4 of the module doc; the comparison (and the agents' summaries)."""
    from mapweave.config import dump_config
    from mapweave.live.compare import compare_global_maps
    from mapweave.pipeline.mission import MissionPipeline
    from mapweave.report.run_folder import fresh_work_folder
    from mapweave.sim.routes import simulate_demo

    work = fresh_work_folder(out)  # step 1
    simulate_demo(work / "mission", quick=quick, seed=seed, agents=agents, duration=duration)
    conf = work / "config.yaml"
    atomic_write_text(conf, dump_config(cfg))
    base = [sys.executable, "-m", "mapweave", "--config", str(conf)]
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # step 2
    server = subprocess.Popen(
        base + ["serve", "--listen", endpoint, "--out", str(out), "--expect", str(agents)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    bags = sorted((work / "mission").glob("*/bag"))
    procs, status = {}, {}
    for bag in bags:
        name = bag.parent.name
        cmd = ["agent", str(bag), "--connect", endpoint, "--agent", name, "--budget", budget]
        cmd += ["--work", str(work / "sessions")]
        procs[name] = subprocess.Popen(
            base + cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        status[name] = "mapping"
        threading.Thread(target=_follow, args=(procs[name], name, status), daemon=True).start()
    t0, last = time.monotonic(), ""
    while server.poll() is None:  # step 3
        line = " | ".join(f"{a}: {s}" for a, s in status.items())
        if line != last:
            echo(line)
            last = line
        if time.monotonic() - t0 > timeout:
            server.kill()
            raise ProcessingError(f"live demo: not fused within {timeout:.0f} s")
        time.sleep(1.0)
    summaries = {a: _summary(p.stdout.read()) for a, p in procs.items()}
    for p in procs.values():
        p.wait()
    if server.returncode != 0 or any(p.returncode for p in procs.values()):
        codes = {a: p.returncode for a, p in procs.items()}
        raise ProcessingError(f"live demo: server exit {server.returncode}, agents {codes}")
    state = json.loads((out / "live" / "state.json").read_text())
    sessions = [work / "sessions" / a for a in state["order"]]  # step 4
    offline = work / "offline"
    res = MissionPipeline(cfg).run_mission(sessions)
    res.global_map.save(offline)
    cmp = compare_global_maps(out, offline, float(res.global_map.fusion.voxel))
    doc = {"compare": cmp, "order": state["order"], "agents": summaries}
    doc["latency_s"] = state.get("latency_summary")
    atomic_write_text(out / "live" / "compare.json", json.dumps(doc, indent=1))
    return doc


def _summary(text: str) -> dict:
    """The JSON summary an agent printed last (log lines may come before it on stdout)."""
    at = text.rfind("\n{\n")
    try:
        return json.loads(text[at + 1 :] if at >= 0 else text)
    except json.JSONDecodeError:
        return {}


def _follow(proc, name: str, status: dict) -> None:
    """Keep ``status[name]`` at the agent's last progress line."""
    for line in proc.stderr:
        if line.startswith(f"{name}:"):
            status[name] = line.split(":", 1)[1].strip()


def print_live(doc: dict, echo: Callable[[str], None] = print) -> None:
    """The live demo's outcome: per agent bytes and budget, latency, the comparison."""
    for a, s in doc["agents"].items():
        echo(
            f"{a}: {s.get('bytes_sent', 0)} B sent in {s.get('stream_s', 0):.1f} s, most in 10 s "
            f"{s.get('max_10s_bytes', 0)} B (allowed {s.get('max_10s_allowed', 0):.0f}), "
            f"{s.get('chunks_resent', 0)} chunks resent; mapping real-time factor "
            f"{s.get('mapping_realtime_factor', float('nan')):.2f}"
        )
    lat = doc.get("latency_s") or {}
    if lat:
        echo(
            f"latency arrival -> fused version: median {lat['median']:.2f} s, "
            f"max {lat['max']:.2f} s"
        )
    c = doc["compare"]
    echo(
        f"live vs offline fuse ({' '.join(doc['order'])}): {100 * c['common_share']:.2f} % "
        f"common voxels, labels agree on {100 * c['label_agreement']:.2f} %, probabilities "
        f"within {c['max_prob_diff']:.4f}"
    )
