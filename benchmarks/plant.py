"""Plant benchmark (issue 2): realtime factor and accuracy of the 25-element chain.

Thesis defaults, 6 m/s wind, zero steering. A warm-up (JIT compilation and the first
10 s of flight) is excluded; then 120 s are simulated in 0.1 s control intervals, as the
closed loop does. The accuracy figure compares the kite position at the end with a run
at rtol = atol = 1e-10, divided by the tether length.

Run:  .venv/bin/python benchmarks/plant.py [--repeats N]
The last line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from kite_sim.config import IntegratorConfig, PlantConfig  # noqa: E402
from kite_sim.plant import KitePlant  # noqa: E402

WARMUP_S = 10.0
SIMULATED_S = 120.0
CONTROL_PERIOD_S = 0.1


def run(config: PlantConfig) -> tuple[KitePlant, float]:
    plant = KitePlant(config)
    steps = int(round(WARMUP_S / CONTROL_PERIOD_S))
    for _ in range(steps):
        plant.step(CONTROL_PERIOD_S)
    start = time.perf_counter()
    for _ in range(int(round(SIMULATED_S / CONTROL_PERIOD_S))):
        plant.step(CONTROL_PERIOD_S)
    wall = time.perf_counter() - start
    if plant.status != "running":
        raise SystemExit(f"benchmark run ended early: {plant.status} at {plant.status_time} s")
    return plant, wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions (best is reported)")
    args = parser.parse_args()
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    except (AttributeError, OSError):
        pass
    config = PlantConfig()
    walls = []
    for _ in range(args.repeats):
        plant, wall = run(config)
        walls.append(wall)
    tight = config.replace(integrator=IntegratorConfig(rtol=1e-10, atol_position=1e-10, atol_velocity=1e-10))
    reference, ref_wall = run(tight)
    error = float(np.linalg.norm(plant.sample().position - reference.sample().position))
    result = {
        "benchmark": "plant",
        "simulated_s": SIMULATED_S,
        "wall_s_best": min(walls),
        "wall_s_median": float(np.median(walls)),
        "realtime_factor": SIMULATED_S / min(walls),
        "realtime_factor_median": SIMULATED_S / float(np.median(walls)),
        "position_error_m": error,
        "position_error_rel": error / config.tether.length,
        "steps": plant.stats.steps,
        "rejected_steps": plant.stats.rejected_steps,
        "force_evaluations": plant.stats.force_evaluations,
        "reference_steps": reference.stats.steps,
        "reference_wall_s": ref_wall,
        "elements": config.tether.elements,
        "machine": f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, Python {platform.python_version()}".strip(),
    }
    print(f"realtime factor {result['realtime_factor']:.0f} (target >= 250), "
          f"position error {result['position_error_rel']:.2e} of the tether length (target < 1e-3)")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
