"""Sweep scaling (issue 6): throughput of kite-sweep with 1 and with 2 Dask workers.

The same plan (σ = 1.2 m/s, δ = 1 1/s, adaptive law, N seeds, one figure eight after
settling each) is run twice into fresh directories, once on a LocalCluster with one worker
process and once with two; wall time includes the cluster's start-up. Rows must be identical
(apart from wall_s).

Run:  .venv/bin/python benchmarks/sweep_scaling.py [--runs N]
The last line of output is one JSON object (target: speedup ≥ 1.7 on this 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from kite_sim import sweep


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=200)
    args = p.parse_args()
    plan = sweep.plan([1.2], [1.0], args.runs, ["adaptive"])
    walls = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            out = Path(tmp) / f"w{workers}"
            t0 = time.perf_counter()
            sweep.run_sweep(plan, out, workers=workers, progress=False)
            walls[workers] = time.perf_counter() - t0
            print(f"{workers} worker(s): {args.runs} runs in {walls[workers]:.1f} s "
                  f"({args.runs / walls[workers]:.2f} runs/s)", flush=True)
        tables = [sweep.read_table(Path(tmp) / f"w{w}", timing=False) for w in (1, 2)]
        identical = tables[0] == tables[1]
        # every run must have flown (a run lost, e.g. to a code change between the two sweeps, had
        # given a speedup of 8.3; a review)
        completed = all(r["status"] in sweep.FLOWN for t in tables for r in t)
    result = {
        "benchmark": "sweep_scaling",
        "runs": args.runs,
        "wall_s_1_worker": walls[1],
        "wall_s_2_workers": walls[2],
        "throughput_1": args.runs / walls[1],
        "throughput_2": args.runs / walls[2],
        "speedup": walls[1] / walls[2],
        "identical_rows": identical,
        "all_runs_flown": completed,
        "machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
    }
    print(json.dumps(result))
    return 0 if identical and completed else 1


if __name__ == "__main__":
    raise SystemExit(main())
