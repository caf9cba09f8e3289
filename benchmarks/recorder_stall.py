"""A stopped recorder loses no sample (twenty-second session; no target, a measurement).

Runs ``kite-fly --duration 600`` (calm, the ROS transport) in its own ROS domain, stops the
recorder with SIGSTOP for ``--stop`` s (default 3) once the run has started, continues it,
and reports from the run's summary and the plant's statistics:

* ``samples`` (the plant's) and ``bag_samples`` (``sim/truth`` in the bag), ``bag_missing_samples``;
* ``same_j_as_inprocess``: the bag's J equals the in-process run's, bit for bit;
* ``truth_ack_ms_max``, ``truth_ack_timeouts``, ``clock_ack_timeouts``: how long the plant
  waited for the recorder, and whether it gave up (docs/ros.md, "Recording");
* ``realtime_factor``.

Before the plant waited for the recorder (until 33ca61b) a 2-s stop lost 418 of 6001
samples. This is not a test in ``make test``: once in about ten stops the resumed recorder
received nothing more (a Fast DDS shared-memory port marked dead while its process was
stopped, it seems), which would fail CI for the middleware; the plant's rules are tested
without ROS in ``tests/test_plant_watchdog.py``.

    .venv/bin/python benchmarks/recorder_stall.py [--stop 3] [--duration 600]

The last line printed is one JSON object.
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

from _machine import machine  # benchmarks/_machine.py
from ros_stack import _env, _stop  # benchmarks/ros_stack.py


def _recorder_pid(params: Path, timeout_s: float = 90.0) -> int:
    """The pid of the graph's recorder (its command line names the run's parameters file)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    cmd = (d / "cmdline").read_bytes()
                except OSError:
                    continue
                if b"kite_sim.nodes.recorder" in cmd and str(params).encode() in cmd:
                    return int(d.name)
        time.sleep(0.1)
    raise SystemExit("the recorder did not start")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=3.0, help="how long the recorder is stopped [s of wall time]")
    parser.add_argument("--duration", type=float, default=600.0, help="simulated seconds")
    args = parser.parse_args()
    from kite_sim.cli.fly import main as fly
    from kite_msgs_py import topics
    from kite_msgs_py.bag import read_messages

    with tempfile.TemporaryDirectory(prefix="kitetrack-recorder-stall-") as tmp:
        tmp = Path(tmp)
        assert fly(["--transport", "inprocess", "--out", str(tmp / "inprocess"), "--no-plots", "--json",
                    "--duration", f"{args.duration:g}"]) == 0
        reference = json.loads((tmp / "inprocess" / "summary.json").read_text())["mean_tracking_error"]
        out = tmp / "ros"
        domain = 1 + (os.getpid() * 13) % 101
        cmd = [sys.executable, "-m", "kite_sim.cli.fly", "--transport", "ros", "--duration", f"{args.duration:g}",
               "--out", str(out), "--no-plots", "--json"]
        with open(tmp / "kite-fly.log", "wb") as log:
            proc = subprocess.Popen(cmd, env=_env(domain), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
            try:
                plant_log = out / "ros" / "plant.log"
                deadline = time.monotonic() + 90.0
                while not (plant_log.exists() and "starting the run" in plant_log.read_text(errors="replace")):
                    if proc.poll() is not None or time.monotonic() > deadline:
                        raise SystemExit(f"the run did not start:\n{(tmp / 'kite-fly.log').read_text()[-2000:]}")
                    time.sleep(0.1)
                time.sleep(1.0)
                pid = _recorder_pid(out / "ros" / "params.yaml")
                os.kill(pid, signal.SIGSTOP)
                try:
                    time.sleep(args.stop)
                finally:
                    os.kill(pid, signal.SIGCONT)
                proc.wait(timeout=120.0 + args.duration)
            finally:
                _stop(proc)
        summary = json.loads((out / "summary.json").read_text())
        stats = json.loads((out / "ros" / "plant_stats.json").read_text())
        bag_samples = sum(1 for _ in read_messages(out / "bag", [topics.absolute(topics.SIM_TRUTH)]))
    result = {
        "benchmark": "recorder_stall",
        "stop_s": args.stop,
        "duration_s": args.duration,
        "status": summary["status"],
        "samples": stats.get("samples"),
        "bag_samples": bag_samples,
        "bag_missing_samples": summary.get("bag_missing_samples", 0),
        "mean_tracking_error": summary.get("mean_tracking_error"),
        "inprocess_mean_tracking_error": reference,
        "same_j_as_inprocess": summary.get("mean_tracking_error") == reference,
        "truth_ack_ms_max": stats.get("truth_ack_ms_max"),
        "truth_ack_timeouts": stats.get("truth_ack_timeouts"),
        "clock_ack_timeouts": stats.get("clock_ack_timeouts"),
        "realtime_factor": summary.get("realtime_factor"),
        **machine(),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
