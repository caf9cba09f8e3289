"""Does the supervised controller answer on time against a wall clock? (docs/controller.md, deviation 17)

Runs ``kite-fly --transport ros --realtime --supervise`` (the plant paced to the wall clock
at 10 Hz, HIL rehearsal; it waits at most half a sample period, 50 ms, for each answer, then
flies on with the held command) at σ = 1.2 m/s, seed 1, supervision from 5 s, once for each
``supervisor_delay``:

* 0 — each choice (9 rollouts of 4 s) is computed inside the answer to the sample it is due
  at, so that answer is ~0.1-0.3 s late;
* the default — the node computes the choice in its worker thread and puts it into effect
  that many samples later; the answers should not wait;
* the default with ``--wall-clock`` (nineteenth session) — kite-controller on the wall clock,
  as on hardware, behind kite-clock-bridge: a sample never waits for a choice there, a late
  one is dropped (``supervisor_late_plans`` of ``supervisor_plans``, from its last
  diagnostics in the bag).

Per case, from the plant's statistics: ``command_latency_p50/p99/max_ms`` (from the sensors
publishing a set to the plant receiving its answer) and ``answer_timeouts`` (answers later
than 50 ms). The last line printed is one JSON object.

    .venv/bin/python benchmarks/supervisor_realtime.py [--duration 40]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from _machine import machine  # benchmarks/_machine.py
from ros_stack import _cpu_ticks, _process_ticks, machine_state, run_fly  # benchmarks/ros_stack.py

from kite_controller.adaptive import AdaptiveControllerConfig


def _supervisor_counts(bag: Path) -> dict:
    """The controller's last supervisor counters in the bag (its diagnostics' values)."""
    from kite_sim.bagrun import diagnostics_from_bag, read_bag

    values = diagnostics_from_bag(read_bag(bag)).get("kitetrack/controller", {}).get("values", {})
    return {k: int(values[k]) for k in ("supervisor_plans", "supervisor_late_plans") if k in values}


def one_run(out: Path, duration: float, delay: float, domain: int, wall_clock: bool = False) -> dict:
    out.mkdir(parents=True)
    config = out / "run.yaml"
    config.write_text(f"controller: {{supervisor_start: 5.0, supervisor_delay: {delay}}}\n")
    ticks0, procs0 = _cpu_ticks(), _process_ticks()
    options = ("--realtime", "--supervise", "--config", str(config), *(("--wall-clock",) if wall_clock else ()))
    summary, stats = run_fly(out / "run", duration, 1.2, domain, options)
    busy = machine_state(ticks0, _cpu_ticks(), procs0, _process_ticks(), str(out))
    bag = out / "run" / "bag"
    return {
        "supervisor_delay_s": delay,
        "wall_clock": wall_clock,
        **(_supervisor_counts(bag) if bag.exists() else {}),
        "status": summary.get("status"),
        "sets": stats.get("sets_released"),
        "command_latency_p50_ms": stats.get("command_latency_ms_median"),
        "command_latency_p99_ms": stats.get("command_latency_ms_p99"),
        "command_latency_max_ms": stats.get("command_latency_ms_max"),
        "answer_timeouts": stats.get("answer_timeouts"),
        "mean_tracking_error": summary.get("mean_tracking_error"),
        "other_processes_cpu_pct": busy["other_processes_cpu_pct"],
        "steal_pct": busy["steal_pct"],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=40.0, help="simulated = wall time per case [s] (default 40)")
    args = p.parse_args(argv)
    if not args.duration >= 10.0:
        p.error(f"--duration = {args.duration} is out of range: must be >= 10 (supervision starts at 5 s)")
    default_delay = AdaptiveControllerConfig().supervisor_delay
    delays = [0.0] + ([default_delay] if default_delay > 0 else [0.4])
    domain = 1 + (os.getpid() * 11) % 101
    cases = []
    with tempfile.TemporaryDirectory(prefix="kite-supervisor-rt-") as tmp:
        for k, (delay, wall_clock) in enumerate([(d, False) for d in delays] + [(delays[-1], True)]):
            cases.append(one_run(Path(tmp) / f"case{k}", args.duration, delay, 1 + (domain + 17 * k) % 101,
                                 wall_clock))
            print(f"supervisor_delay {delay} s{', wall clock' if wall_clock else ''}: {cases[-1]}", flush=True)
    result = {"benchmark": "supervisor_realtime", "duration_s": args.duration, "cases": cases, **machine()}
    print(json.dumps(result))
    return 0 if all(c["status"] == "completed" for c in cases) else 1


if __name__ == "__main__":
    sys.exit(main())
