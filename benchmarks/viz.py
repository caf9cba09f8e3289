"""The view's cost (ninth session, no target): what kite-viz and ``--viz`` spend per set.

A recorded in-process flight (thesis defaults, σ = 1.2 m/s, seed 1, reel-out at 1 m/s so the
reference path is re-sent as |r| grows; 60 s, 601 sets) is turned into its view with the same
:class:`~kite_sim.nodes.viz_node.FlightView` and ``ViewEncoder`` the node and the runner use
(:func:`~kite_sim.nodes.viz_node.view_bag`, which also decodes the parts and writes the bag),
and the encoders are timed alone:

* ``view_bag_us_per_set`` = wall time of ``view_bag`` / sets viewed [µs] (best of repeats);
* ``encode_us_per_set`` = ``FlightView.add_part`` + ``ViewEncoder.state`` per set, on the
  decoded parts, no bag [µs] (best of repeats);
* ``path_300_us`` = one ``conversions.cdr_path`` of 300 poses [µs] (best of 5 × 200);
* ``markers_us`` = one ``Markers.cdr`` [µs] (best of 5 × 2000).

The node's own figure on a live graph (rclpy's takes and publishes included) is in its log
line when it stops ("ms of CPU per set"); docs/performance.md has both.

Run:  .venv/bin/python benchmarks/viz.py [--repeats N]
The last line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
import timeit
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from _machine import machine  # noqa: E402  (benchmarks/_machine.py)
from kite_msgs_py import conversions as cv  # noqa: E402
from kite_msgs_py import topics  # noqa: E402
from kite_msgs_py.bag import read_messages  # noqa: E402
from kite_sim.nodes.viz_node import FlightView, Markers, VizConfig, ViewEncoder, view_bag  # noqa: E402
from kite_sim.rundir import run_to_directory  # noqa: E402
from kite_sim.runner import SimulationConfig  # noqa: E402

SIMULATED_S = 60.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed repetitions (best is reported)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        cfg = SimulationConfig.from_dict({
            "simulation": {"duration": SIMULATED_S, "seed": 1, "reel_speed": 1.0},
            "turbulence": {"model": "simplified_dryden", "sigma_longitudinal": 1.2, "sigma_lateral": 1.2,
                           "sigma_vertical": 1.2}})
        summary = run_to_directory(cfg, run, plots=False)
        if summary["status"] != "completed":
            raise SystemExit(f"benchmark run ended early: {summary['status']} at {summary['duration_s']} s")
        parts = [(topics.relative(m.topic), m.data) for m in read_messages(run / "bag")
                 if topics.relative(m.topic) in (topics.POSITION, topics.ATTITUDE)]
        decoded = [(t, *(cv.vector_from_cdr(d) if t == topics.POSITION else cv.quaternion_from_cdr(d)))
                   for t, d in parts]
        bag_walls, encode_walls, counts = [], [], {}
        for k in range(max(1, args.repeats)):
            t0 = time.perf_counter()
            counts, _ = view_bag(run / "bag", Path(tmp) / f"view{k}")
            bag_walls.append(time.perf_counter() - t0)
            view = FlightView()
            encoder = ViewEncoder(view)
            t0 = time.perf_counter()
            sets = 0
            for topic, stamp, value in decoded:
                for state in view.add_part(topic, stamp, value):
                    encoder.state(state)
                    sets += 1
            encode_walls.append(time.perf_counter() - t0)
        shown = counts[topics.VIZ_KITE_POSE]
        pts = np.random.default_rng(0).normal(size=(300, 3))
        path_us = min(timeit.repeat(lambda: cv.cdr_path(1, pts), number=200, repeat=5)) / 200 * 1e6
        markers = Markers(VizConfig())
        markers_us = min(timeit.repeat(lambda: markers.cdr(1, (300.0, 10.0, 150.0)), number=2000, repeat=5)) / 2000 * 1e6
    print(json.dumps({
        "benchmark": "viz", "simulated_s": SIMULATED_S, "sets": shown, "view_messages": counts,
        "view_bag_us_per_set": min(bag_walls) / shown * 1e6, "encode_us_per_set": min(encode_walls) / sets * 1e6,
        "path_300_us": path_us, "markers_us": markers_us, "mean_tracking_error": summary.get("mean_tracking_error"),
        **machine()}))


if __name__ == "__main__":
    main()
