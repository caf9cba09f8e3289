"""Closed-loop benchmark (issue 4): thesis plant defaults, adaptive law, 120 s simulated, in-process.

Plant (25-element chain) with the thesis' defaults, 6 m/s wind, ideal 10 Hz sensors and the
adaptive controller as the runner flies it by default (kitetrack's tuned profile,
docs/controller.md), stepped by ``kite_sim.runner.ClosedLoop`` (no recorder, no plots). A short
warm-up run compiles the JIT code and builds the cached reference table first; then one
120 s run is timed per repeat (the best is reported), and as many with the controller at the
thesis' values (``THESIS_VALUES``: no preview, interpolated estimator error).

* ``realtime_factor`` = simulated seconds / wall seconds of the whole loop (target ≥ 200 on
  one core); ``thesis_values_realtime_factor`` the same at the thesis' values;
* ``controller_step_us`` = median wall time of one ``controller.update()`` [µs] over all
  repeats (target ≤ 500 µs); ``controller_step_us_p99`` its 99th percentile;
  ``thesis_values_controller_step_us`` the median at the thesis' values;
* ``reference_lookup_us`` = one ``FigureEight.evaluate`` [µs], best of 5 × 2000 calls (the
  controller makes ~10 per update; it was a timed unit test before, target ≤ 20 µs);
* ``estimator_integrate_us`` = one ``WeightEstimator.integrate`` over a 0.1-s sample interval
  (the implicit integration of (4.16) with Γ = 1e5) [µs], best of 5 × 200 calls (a timed
  unit test before the twenty-second session, target ≤ 200 µs; timing targets live here).

Run:  .venv/bin/python benchmarks/closed_loop.py [--repeats N]
The last line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import timeit

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from _machine import machine  # noqa: E402  (benchmarks/_machine.py)
from kite_controller.adaptive import THESIS_VALUES  # noqa: E402
from kite_sim.runner import ClosedLoop, SimulationConfig  # noqa: E402

SIMULATED_S = 120.0


def run(duration: float, controller: dict | None = None) -> tuple[ClosedLoop, float]:
    cfg = SimulationConfig.from_dict({"simulation": {"duration": duration, "controller": "adaptive"},
                                      "controller": dict(controller or {})})
    start = time.perf_counter()
    loop = ClosedLoop(cfg)
    loop.run()
    wall = time.perf_counter() - start
    return loop, wall


def estimator_step():
    """One call of the estimator's update between two measurements (the arguments of the
    former unit test: weights at the point-mass values, one active spline block)."""
    from kite_controller.adaptive import WeightEstimator
    from kite_controller.bspline import UniformBSpline

    spline = UniformBSpline(-0.015, 0.015)
    est = WeightEstimator(spline, (0.0, 6.3, 0.0), Gamma=1e5, P=0.1, K=3.0)
    j, c = spline.active(0.001)
    return lambda: est.integrate(0.1, 0.01, 0.012, (0.0, 10.0, 0.0), (0.0, 10.5, 0.0), 0.001, 0.0012, j, c)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed repetitions (best is reported)")
    args = parser.parse_args()
    run(5.0)  # warm-up: JIT compilation, reference table cache
    walls, steps = [], []
    summary = None
    for _ in range(max(1, args.repeats)):
        loop, wall = run(SIMULATED_S)
        summary = loop.summary()
        if summary["status"] != "completed":
            raise SystemExit(f"benchmark run ended early: {summary['status']} at {summary['duration_s']} s")
        walls.append(wall)
        steps.extend(loop.controller_wall_s)
        print(f"run: {wall:.3f} s wall for {SIMULATED_S:g} s simulated, J = {summary['mean_tracking_error']:.5f}",
              flush=True)
    best = min(walls)
    ref = loop.controller.reference
    thesis_walls, thesis_steps = [], []
    for _ in range(max(1, args.repeats)):
        thesis_loop, wall = run(SIMULATED_S, THESIS_VALUES)
        thesis_walls.append(wall)
        thesis_steps.extend(thesis_loop.controller_wall_s)
    lookup = min(timeit.repeat(lambda: ref.evaluate(0.77), number=2000, repeat=5)) / 2000
    integrate = min(timeit.repeat(estimator_step(), number=200, repeat=5)) / 200
    result = {
        "benchmark": "closed_loop",
        "simulated_s": SIMULATED_S,
        "wall_s": best,
        "realtime_factor": SIMULATED_S / best,
        "controller_step_us": float(np.median(steps) * 1e6),
        "controller_step_us_p99": float(np.percentile(steps, 99) * 1e6),
        "reference_lookup_us": lookup * 1e6,
        "estimator_integrate_us": integrate * 1e6,
        "thesis_values_realtime_factor": SIMULATED_S / min(thesis_walls),
        "thesis_values_controller_step_us": float(np.median(thesis_steps) * 1e6),
        "thesis_values_mean_tracking_error": thesis_loop.summary()["mean_tracking_error"],
        "controller_updates": len(steps) // max(1, args.repeats),
        "plant_steps": summary["plant_steps"],
        "mean_tracking_error": summary["mean_tracking_error"],
        **machine(),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
