"""Soak of the ROS 2 stack: does any node's memory grow with the length of a flight?

Flies ``kite-fly --duration 10800`` (three hours of simulated flight, 108 000 measurement sets,
sim-time lockstep, σ = 1.2 m/s) in its own ROS domain, samples every node process' resident
set (``VmRSS`` of ``/proc/PID/status``, Linux) every ``--interval`` seconds of wall time, and
reports for each node its resident set after the warm-up and at the flight's end, and its
growth per hour of flight: the slope of a least-squares line through the samples after the
first fifth of the run (the first allocations of the bag's buffers, the first lap's caches:
warm-up, not growth), wall time converted to flight time with the run's own real-time factor.
A hardware flight at 10 Hz takes the same sets in real time, so for a node whose memory
follows its messages the growth per hour is what an hour on a kite adds. Not for what follows
wall time: the recorder closes a bag chunk every 0.25 s of wall time (half its 0.5-s flush
interval, ``recorder_chunks_per_hour`` as counted in a bag written for 3 s) and the MCAP
writer keeps each chunk's index until the bag is closed (it is the bag's summary), far fewer
chunks here, where an hour of flight takes about a minute. ``bag_index_bytes_per_chunk``
measures that (``tracemalloc`` over 2000 chunks of a 10-Hz recording) and
``recorder_wall_clock_growth_mb_per_hour`` is what it makes at the counted rate
(docs/performance.md, "Soak").

``controller_rss_growth_mb_per_hour`` is the figure for the node that flies hardware; target
<= 1 MB per hour (a controller whose state grew with every set would run out of memory or slow
down over a long flight). The other nodes (plant, sensors, recorder) are reported beside it.

The last line printed is one JSON object.

    .venv/bin/python benchmarks/soak.py [--duration 10800] [--interval 2] [--turbulence 1.2]

About 3.5 min on the 2-vCPU VM at the default duration.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from _machine import machine  # noqa: E402  (benchmarks/_machine.py)
from kite_msgs_py.bag import DEFAULT_FLUSH_INTERVAL_S  # noqa: E402
from ros_stack import _env, _stop  # noqa: E402  (benchmarks/ros_stack.py)

TARGET_CONTROLLER_GROWTH_MB_PER_HOUR = 1.0
#: the node processes kite-fly starts (``python -m MODULE``), by the name reported
NODES = {"kite_controller.node": "controller", "kite_sim.nodes.plant_node": "plant",
         "kite_sim.nodes.sensors_node": "sensors", "kite_sim.nodes.recorder": "recorder"}
WARM_UP_SHARE = 0.2
#: fewer samples in the fit give no growth figure (a run too short for the interval)
MIN_FIT_SAMPLES = 10


def _descendants(root: int) -> list[int]:
    """Every process below ``root`` (from /proc's parent links)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        parent = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(parent, []).append(int(entry))
    found, todo = [], [root]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def _node_rss_kb(root: int) -> dict[str, int]:
    """The resident set [kB] of each kitetrack node process below ``root``, by node."""
    out = {}
    for pid in _descendants(root):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            status = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            continue
        module = argv[argv.index(b"-m") + 1].decode() if b"-m" in argv[:-1] else ""
        if module in NODES:
            rss = next((int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS:")), None)
            if rss is not None:
                out[NODES[module]] = rss
    return out


def growth(samples: list[tuple[float, int]], wall_s: float, duration_s: float) -> dict:
    """A node's resident set after the warm-up and at the end [MB] and its growth per hour
    of flight [MB/h]: the least-squares slope through the samples of the run's last
    ``1 − WARM_UP_SHARE`` (the run of ``duration_s`` of flight took ``wall_s`` of wall time and
    ends about at the node's last sample; start-up before it is no part of the fit). Growth
    None with fewer than ``MIN_FIT_SAMPLES`` samples in the fit."""
    t = np.array([s[0] for s in samples])
    rss_mb = np.array([s[1] for s in samples]) / 1024.0
    late = t >= t[-1] - (1.0 - WARM_UP_SHARE) * wall_s
    out = {"rss_end_mb": round(float(rss_mb[-1]), 2), "rss_max_mb": round(float(rss_mb.max()), 2),
           "samples": int(len(t)), "fit_samples": int(late.sum()), "rss_after_warm_up_mb": None,
           "growth_mb_per_hour": None}
    if late.sum() >= MIN_FIT_SAMPLES:
        slope_mb_per_wall_s = float(np.polyfit(t[late], rss_mb[late], 1)[0])
        out["rss_after_warm_up_mb"] = round(float(rss_mb[late][0]), 2)
        out["growth_mb_per_hour"] = round(slope_mb_per_wall_s * wall_s / (duration_s / 3600.0), 3)
    return out


def chunks_per_second(seconds: float = 3.0, rate_hz: float = 100.0) -> float:
    """Chunks a BagWriter with the recorder's flush thread (``DEFAULT_FLUSH_INTERVAL_S``) closes
    per second of wall time while messages keep coming, counted in the bag it wrote. Its flush
    thread wakes every half interval and flushes whatever waited that long (so that nothing is
    older than the interval on disk): about 1 / (interval / 2), 4 a second, not 2 (a review)."""
    from mcap.reader import make_reader

    from kite_msgs_py.bag import BagWriter, mcap_files

    with tempfile.TemporaryDirectory(prefix="kite-soak-chunks-") as tmp:
        writer = BagWriter(Path(tmp) / "bag", flush_interval_s=DEFAULT_FLUSH_INTERVAL_S)
        start = time.monotonic()
        k = 0
        while time.monotonic() - start < seconds:
            k += 1
            writer.write("kite/steering", bytes(12), k * 10_000_000, msgtype="std_msgs/msg/Float64")
            time.sleep(1.0 / rate_hz)
        elapsed = time.monotonic() - start
        writer.close()
        with open(mcap_files(Path(tmp) / "bag")[0], "rb") as fh:
            chunks = len(make_reader(fh).get_summary().chunk_indexes)
    return max(chunks - 1, 0) / elapsed  # (the last is closed by close())


def bag_index_bytes_per_chunk(chunks: int = 2000) -> float:
    """Memory a BagWriter keeps per closed chunk until the bag is closed [bytes] (the MCAP
    writer's chunk index), by ``tracemalloc`` over ``chunks`` chunks of 0.5 s of a 10-Hz
    recording of every topic of ``kite-record --topics all`` (what the launch file records)
    in every set: an upper bound, since on hardware sim/truth, the winch's topics and the
    reference path are not in every chunk (the index holds an offset per channel present)."""
    import gc
    import tracemalloc

    from kite_msgs_py import topics
    from kite_msgs_py.bag import BagWriter

    names = list(topics.RECORDED_TOPICS)
    payload = bytes(64)
    with tempfile.TemporaryDirectory(prefix="kite-soak-bag-") as tmp:
        writer = BagWriter(Path(tmp) / "bag", flush_interval_s=None)
        t = 0

        def write(n: int) -> None:
            nonlocal t
            for _ in range(n):
                for _ in range(5):
                    t += 100_000_000
                    for name in names:
                        writer.write(name, payload, t, msgtype="std_msgs/msg/Float64")
                writer.flush()

        write(200)  # the writer's first allocations
        gc.collect()
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        write(chunks)
        gc.collect()
        kept = tracemalloc.get_traced_memory()[0] - before
        tracemalloc.stop()
        writer.close()
    return kept / chunks


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=10800.0, help="simulated flight [s] (default 10800: 3 h)")
    p.add_argument("--interval", type=float, default=2.0, help="wall time between samples [s] (default 2)")
    p.add_argument("--turbulence", type=float, default=1.2, help="turbulence intensity [m/s] (default 1.2)")
    args = p.parse_args(argv)
    if args.duration < 3600:  # shorter runs at ~70x real time leave too few samples after the warm-up
        p.error(f"--duration = {args.duration:g} is out of range: must be >= 3600 (s of flight)")
    if not 0.1 <= args.interval <= 60:
        p.error(f"--interval = {args.interval:g} is out of range: must be >= 0.1 and <= 60 (s)")
    domain = 1 + (os.getpid() * 11) % 101
    samples: dict[str, list[tuple[float, int]]] = {name: [] for name in NODES.values()}
    with tempfile.TemporaryDirectory(prefix="kite-soak-") as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "kite_sim.cli.fly", "--duration", str(args.duration), "--out", str(out),
               "--no-plots", "--json", "--turbulence", str(args.turbulence), "--seed", "1"]
        with open(Path(tmp) / "kite-fly.log", "wb") as log:
            proc = subprocess.Popen(cmd, env=_env(domain), stdout=log, stderr=subprocess.STDOUT,
                                    start_new_session=True)
            done = threading.Event()

            def sample() -> None:
                while not done.wait(args.interval):
                    now = time.monotonic()
                    for name, kb in _node_rss_kb(proc.pid).items():
                        samples[name].append((now, kb))

            sampler = threading.Thread(target=sample, daemon=True)
            started = time.monotonic()
            sampler.start()
            try:
                proc.wait(timeout=120.0 + 2.0 * args.duration)
            finally:
                done.set()
                sampler.join()
                _stop(proc)
        total_wall_s = time.monotonic() - started
        path = out / "summary.json"
        summary = json.loads(path.read_text()) if path.is_file() else {
            "status": f"no summary (kite-fly exited {proc.returncode})", "duration_s": 0.0}
    rtf = summary.get("realtime_factor")
    wall_s = summary["duration_s"] / rtf if rtf else None  # the run phase: start-up excluded
    nodes = {name: growth(s, wall_s, summary["duration_s"]) for name, s in samples.items()
             if s and wall_s is not None}
    result = {
        "status": summary["status"], "duration_s": summary["duration_s"],
        "realtime_factor": rtf, "mean_tracking_error": summary.get("mean_tracking_error"),
        "run_wall_s": round(wall_s, 1) if wall_s else None, "total_wall_s": round(total_wall_s, 1),
        "nodes": nodes,
        "controller_rss_growth_mb_per_hour": nodes.get("controller", {}).get("growth_mb_per_hour"),
        "target_controller_growth_mb_per_hour": TARGET_CONTROLLER_GROWTH_MB_PER_HOUR,
        **machine(),
    }
    per_chunk = bag_index_bytes_per_chunk()
    chunks_per_hour = 3600.0 * chunks_per_second()
    result["bag_index_bytes_per_chunk"] = round(per_chunk, 1)
    result["recorder_chunks_per_hour"] = round(chunks_per_hour)
    result["recorder_wall_clock_growth_mb_per_hour"] = round(per_chunk * chunks_per_hour / 1e6, 2)
    for name, g in nodes.items():
        print(f"{name:10s} {g}")
    print(json.dumps(result, sort_keys=True))
    ok = (result["status"] == "completed" and result["controller_rss_growth_mb_per_hour"] is not None
          and result["controller_rss_growth_mb_per_hour"] <= TARGET_CONTROLLER_GROWTH_MB_PER_HOUR)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
