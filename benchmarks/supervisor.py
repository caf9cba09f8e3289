"""Model-predictive supervisor benchmark (docs/controller.md, deviation 17): can it plan in real time?

σ = 1.2 m/s, δ = 1 turbulence, seed 1, the adaptive law under the supervisor
(``controller.supervisor = model_predictive``: 9 rollouts of 4 s every 0.5 s), 60 s simulated
in-process, after a warm-up run.

* ``realtime_factor`` = simulated seconds / wall seconds of the whole loop (the law alone
  runs at ~400×; no target: the supervisor is an in-process option);
* ``plan_ms`` = median wall time of one choice (9 rollouts) [ms], ``plan_ms_p99`` its 99th
  percentile, ``period_ms`` the time it would have on hardware (``supervisor_period``);
  ``plans_within_period`` the fraction of choices that took less than that on one core.

Run:  .venv/bin/python benchmarks/supervisor.py
The last line of output is one JSON object.
"""

from __future__ import annotations

import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from _machine import machine  # noqa: E402  (benchmarks/_machine.py)
from kite_sim.runner import ClosedLoop, SimulationConfig  # noqa: E402

SIMULATED_S = 60.0
TURBULENCE = {"model": "simplified_dryden", "sigma_longitudinal": 1.2, "sigma_lateral": 1.2,
              "sigma_vertical": 1.2, "correlation_rate": 1.0}


def run(duration: float) -> tuple[ClosedLoop, float]:
    cfg = SimulationConfig.from_dict({"simulation": {"duration": duration, "seed": 1}, "turbulence": TURBULENCE,
                                      "controller": {"supervisor": "model_predictive"}})
    start = time.perf_counter()
    loop = ClosedLoop(cfg)
    loop.run()
    return loop, time.perf_counter() - start


def main() -> None:
    run(13.0)  # warm-up: JIT compilation, reference table, one choice
    loop, wall = run(SIMULATED_S)
    summary = loop.summary()
    if summary["status"] != "completed":
        raise SystemExit(f"benchmark run ended early: {summary['status']} at {summary['duration_s']} s")
    sup = loop.controller
    plans = np.array(sup.plan_wall_s)
    period = sup.config.supervisor_period
    result = {
        "benchmark": "supervisor",
        "simulated_s": SIMULATED_S,
        "wall_s": wall,
        "realtime_factor": SIMULATED_S / wall,
        "plans": int(plans.size),
        "biased_plans": int(sup.biased_plans),
        "plan_ms": float(np.median(plans) * 1e3),
        "plan_ms_p99": float(np.percentile(plans, 99) * 1e3),
        "period_ms": period * 1e3,
        "plans_within_period": float(np.mean(plans < period)),
        "candidates": len(sup.candidates),
        "horizon_s": sup.config.supervisor_horizon,
        "mean_tracking_error": summary["mean_tracking_error"],
        **machine(),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
