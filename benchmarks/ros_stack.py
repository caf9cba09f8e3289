"""Benchmark of the ROS 2 stack: ``kite-fly`` on the ROS transport, 120 s simulated.

Runs ``kite-fly --duration 120`` (three node processes plus the recorder, sim-time
lockstep) in its own ROS domain and reports, from the run's summary and the plant's
statistics:

* ``realtime_factor`` — simulated time / wall time of the run itself (from the first
  instant to the last; start-up of the five processes excluded), target >= 50;
* ``realtime_factor_total`` — the same including start-up, discovery and shutdown;
* ``command_latency_p99_ms`` (and p50, max) — wall time from ``kite-sensors`` publishing
  a measurement set to ``kite-plant`` receiving its answer (the reference, which the
  controller publishes right after the steering), target <= 5 ms;
* ``wall_s_by_phase`` — where the plant's wall time went (waiting for the sensors' ack,
  waiting for the controller's answers, publishing, integrating).

``machine_busy_pct``, ``other_processes_cpu_pct`` (processes not part of the run), ``steal_pct``
and ``loadavg_1min`` say how idle the machine was (a figure taken while something else runs
says little). A second measurement isolates the controller node: a driver process publishes the bag's
measurement sets one at a time and times the node's answer (``controller_answer_*_ms``).

The last line printed is one JSON object.

    .venv/bin/python benchmarks/ros_stack.py [--duration 120] [--turbulence 1.2] [--repeats 3] [--no-controller-probe]

``--repeats N`` (default 3) flies the same run N times: ``realtime_factor`` is the best of them
(as ``closed_loop.py``; the VM's speed drifts by up to 2x between runs and other load only
slows a run down) and the other figures are that run's; ``realtime_factor_median``/``_min``/
``_runs`` and ``command_latency_p99_ms_runs``/``_worst`` give the spread over the repeats. ``same_result_every_run`` checks that the
repeats agree bit for bit (they fly one seed in lockstep).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET_RTF = 50.0
TARGET_P99_MS = 5.0


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def _stop(proc: subprocess.Popen) -> None:
    for sig, wait in ((signal.SIGINT, 15.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            proc.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            continue


def _cpu_ticks() -> dict[str, int]:
    """Machine-wide CPU ticks (/proc/stat: busy, idle, steal) and per-process busy ticks."""
    out = {"busy": 0, "idle": 0, "steal": 0}
    try:
        f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        out.update(busy=f[0] + f[1] + f[2] + f[5] + f[6], idle=f[3] + f[4], steal=f[7] if len(f) > 7 else 0)
    except (OSError, ValueError, IndexError):
        pass
    return out


def _process_ticks() -> dict[int, tuple[str, int]]:
    procs = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            f = stat.rsplit(")", 1)[1].split()
            procs[int(d.name)] = (cmd, int(f[11]) + int(f[12]))
    return procs


def machine_state(before: dict, after: dict, procs0: dict, procs1: dict, marker: str) -> dict:
    """How busy the machine was during the run apart from it: the CPU share of processes that
    are not part of this run (by command line), steal time, load average at the end."""
    total = sum(after[k] - before[k] for k in ("busy", "idle", "steal")) or 1
    others = sum(t - procs0.get(pid, ("", t))[1] for pid, (cmd, t) in procs1.items()
                 if marker not in cmd and "ros_stack.py" not in cmd)
    try:
        load = float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError):
        load = None
    return {"machine_busy_pct": 100.0 * (after["busy"] - before["busy"]) / total,
            "other_processes_cpu_pct": 100.0 * others / total,
            "steal_pct": 100.0 * (after["steal"] - before["steal"]) / total, "loadavg_1min": load}


def run_fly(out: Path, duration: float, turbulence: float, domain: int,
            extra: tuple[str, ...] = ()) -> tuple[dict, dict]:
    """``kite-fly`` on the ROS transport (seed 1, ``extra`` options appended): its summary and
    the plant's statistics."""
    cmd = [sys.executable, "-m", "kite_sim.cli.fly", "--duration", str(duration), "--out", str(out), "--no-plots",
           "--json", "--turbulence", str(turbulence), "--seed", "1", *extra]
    with open(out.parent / "kite-fly.log", "wb") as log:
        proc = subprocess.Popen(cmd, env=_env(domain), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            proc.wait(timeout=60.0 + 10.0 * duration)
        finally:
            _stop(proc)
    summary = json.loads((out / "summary.json").read_text())
    stats = json.loads((out / "ros" / "plant_stats.json").read_text())
    return summary, stats


def probe_controller(run: Path, domain: int, sets: int = 300) -> dict:
    """Answer latency of the controller node alone, driven set by set from the run's bag."""
    import collections

    import rclpy
    from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    from kite_msgs_py import conversions as cv
    from kite_msgs_py import qos, topics
    from kite_msgs_py.bag import read_messages
    from kite_msgs_py.cdr import stamp_from_cdr

    by_stamp: dict[int, dict[str, bytes]] = collections.defaultdict(dict)
    for m in read_messages(run / "bag", [topics.absolute(t) for t in topics.MEASUREMENT_TOPICS]):
        by_stamp[stamp_from_cdr(m.data)][topics.relative(m.topic)] = m.data
    stamps = sorted(by_stamp)[:sets]
    with open(run.parent / "controller-probe.log", "wb") as log:
        ctrl = subprocess.Popen([sys.executable, "-m", "kite_controller.node", "--ros-args", "--params-file",
                                 str(run / "ros" / "params.yaml")], env=_env(domain), stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("controller_probe", context=ctx)
    try:
        types = {topics.POSITION: PointStamped, topics.VELOCITY: Vector3Stamped, topics.ACCELERATION: Vector3Stamped,
                 topics.APPARENT_WIND: Vector3Stamped, topics.ATTITUDE: QuaternionStamped}
        pubs = {t: node.create_publisher(types[t], t, qos.qos_profile(t)) for t in topics.MEASUREMENT_TOPICS}
        clock = node.create_publisher(Clock, topics.CLOCK, qos.qos_profile(topics.CLOCK))
        got = {"ref": None}
        node.create_subscription(PointStamped, topics.REFERENCE, lambda d: got.__setitem__("ref", stamp_from_cdr(d)),
                                 qos.qos_profile(topics.REFERENCE), raw=True)
        node.create_subscription(Float64, topics.STEERING, lambda d: None, qos.qos_profile(topics.STEERING), raw=True)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        deadline = time.monotonic() + 60.0
        while any(p.get_subscription_count() < 1 for p in pubs.values()) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        time.sleep(0.5)
        lat = []
        for s in stamps:
            clock.publish(cv.cdr_clock(s))
            t0 = time.perf_counter()
            for t in topics.MEASUREMENT_TOPICS:
                pubs[t].publish(by_stamp[s][t])
            while got["ref"] != s and time.perf_counter() - t0 < 2.0:
                ex.spin_once(timeout_sec=0.1)
            lat.append(time.perf_counter() - t0)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        _stop(ctrl)
    a = np.array(lat) * 1e3
    return {"controller_answer_p50_ms": float(np.median(a)), "controller_answer_p99_ms": float(np.percentile(a, 99)),
            "controller_answer_sets": len(a)}


def one_run(out: Path, duration: float, turbulence: float, domain: int) -> dict:
    """One ``kite-fly`` run and how idle the machine was meanwhile."""
    ticks0, procs0 = _cpu_ticks(), _process_ticks()
    summary, stats = run_fly(out, duration, turbulence, domain)
    machine = machine_state(ticks0, _cpu_ticks(), procs0, _process_ticks(), str(out))
    return {
        "status": summary.get("status"),
        "duration_s": summary.get("duration_s"),
        "realtime_factor": summary.get("realtime_factor"),
        "realtime_factor_total": summary.get("realtime_factor_total"),
        "run_wall_s": stats.get("run_wall_s"),
        "startup_wall_s": stats.get("startup_wall_s"),
        "command_latency_p50_ms": stats.get("command_latency_ms_median"),
        "command_latency_p99_ms": stats.get("command_latency_ms_p99"),
        "command_latency_max_ms": stats.get("command_latency_ms_max"),
        "answer_timeouts": stats.get("answer_timeouts"),
        "sets": stats.get("sets_released"),
        "wall_s_by_phase": stats.get("wall_s_by_phase"),
        "mean_tracking_error": summary.get("mean_tracking_error"),
        **machine,
    }


def combine(runs: list[dict]) -> dict:
    """The repeats as one result: the fastest run's figures (as ``closed_loop.py`` and
    ``timeit``: other load only ever slows a run down, so the run with the least
    interference says most about the code), and the spread over every repeat — the median
    and slowest realtime factor, every run's p99 command latency and the worst of them."""
    done = [r for r in runs if r["status"] == "completed" and r["realtime_factor"] is not None]
    best = max(done, key=lambda r: r["realtime_factor"]) if done else runs[-1]
    result = dict(best)
    rtf = [r["realtime_factor"] for r in done]
    p99 = [r["command_latency_p99_ms"] for r in done if r["command_latency_p99_ms"] is not None]
    result.update({
        "status": "completed" if len(done) == len(runs) else next(r["status"] for r in runs if r not in done),
        "repeats": len(runs),
        "realtime_factor_runs": [round(x, 2) for x in rtf],
        "realtime_factor_median": float(np.median(rtf)) if rtf else None,
        "realtime_factor_min": min(rtf) if rtf else None,
        "command_latency_p99_ms_worst": max(p99) if p99 else None,
        "command_latency_p99_ms_runs": [round(x, 3) for x in p99],
        # every repeat flies the same seed in lockstep, so they must agree to the last bit
        "same_result_every_run": len({r["mean_tracking_error"] for r in runs}) == 1,
        "other_processes_cpu_pct": max(r["other_processes_cpu_pct"] for r in runs),
        "steal_pct": max(r["steal_pct"] for r in runs),
    })
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=120.0, help="simulated time [s] (default 120)")
    p.add_argument("--turbulence", type=float, default=1.2, help="turbulence intensity [m/s] (default 1.2)")
    p.add_argument("--repeats", type=int, default=3, help="runs of kite-fly (default 3; the best is reported)")
    p.add_argument("--no-controller-probe", action="store_true", help="skip the controller-only measurement")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats = {args.repeats} is out of range: must be >= 1")
    domain = 1 + (os.getpid() * 7) % 101
    with tempfile.TemporaryDirectory(prefix="kite-ros-bench-") as tmp:
        runs = []
        for k in range(args.repeats):
            out = Path(tmp) / f"run{k}"
            runs.append(one_run(out, args.duration, args.turbulence, 1 + (domain + 13 * k) % 101))
            print(f"run {k + 1}/{args.repeats}: realtime_factor {runs[-1]['realtime_factor']}, "
                  f"command_latency_p99_ms {runs[-1]['command_latency_p99_ms']}", flush=True)
        result = combine(runs)
        result["cpus"] = os.cpu_count()
        if not args.no_controller_probe:
            result.update(probe_controller(out, 1 + (domain + 50) % 101))
    result["target_realtime_factor"] = TARGET_RTF
    result["target_command_latency_p99_ms"] = TARGET_P99_MS
    for k, v in result.items():
        if k != "wall_s_by_phase":
            print(f"{k:32s} {v}")
    print(json.dumps(result, sort_keys=True))
    return 0 if result["status"] == "completed" and result["same_result_every_run"] else 1


if __name__ == "__main__":
    sys.exit(main())
