"""Figures 5.5 and 5.13: mean tracking error J against turbulence intensity σ and correlation
rate δ, for the adaptive law (5.5) and the linear PI law (5.13), 100 seeded runs per point,
each one figure eight after settling, on the in-process transport via kite-sweep (Dask).

    .venv/bin/python scripts/fig_5_5_and_5_13.py                 # full grid, 5600 runs
    .venv/bin/python scripts/fig_5_5_and_5_13.py --reduced       # 2 σ × 1 δ × 2 seeds (tests; into runs/fig_5_5_reduced)

The sweep directory is resumable: interrupt and start again to finish the missing runs.
Writes docs/figures/fig_5_5.png, fig_5_13.png, adaptive_vs_pi.png, J_vs_sigma_latency0.png and
docs/results/fig_5_5_and_5_13.json; nothing when a run failed (status error: run it again).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from kite_sim import sweep
from kite_sim.cli.sweep import FULL_DELTA, FULL_SIGMA

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=100)
    p.add_argument("--reduced", action="store_true", help="tiny grid for the test suite (its outputs under "
                   "runs/fig_5_5_reduced unless the directories are given: not over the documented figures)")
    p.add_argument("--sweep-dir", type=Path)
    p.add_argument("--figures-dir", type=Path)
    p.add_argument("--results-dir", type=Path)
    p.add_argument("--workers", type=int)
    args = p.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        p.error(f"--workers {args.workers} is out of range: must be >= 1")
    if args.runs < 1:
        p.error(f"--runs {args.runs} is out of range: must be >= 1")
    scratch = ROOT / "runs" / "fig_5_5_reduced"  # (--reduced had overwritten docs/ with a 2-seed grid; a review)
    args.sweep_dir = args.sweep_dir or (scratch / "sweep" if args.reduced else ROOT / "runs" / "sweep-chapter5")
    args.figures_dir = args.figures_dir or (scratch / "figures" if args.reduced else ROOT / "docs" / "figures")
    args.results_dir = args.results_dir or (scratch / "results" if args.reduced else ROOT / "docs" / "results")
    sigmas, deltas, runs = (([0.0, 1.2], [1.0], 2) if args.reduced else (FULL_SIGMA, FULL_DELTA, args.runs))
    plan = sweep.plan(sigmas, deltas, runs, ["adaptive", "pi"])
    t0 = time.perf_counter()
    result = sweep.run_sweep(plan, args.sweep_dir, workers=args.workers)
    table = result.pop("rows")
    failed = sweep.failed_runs(table)
    if failed:  # no figure from a grid with holes (it had written them from the runs that completed; a review)
        print(f"fig_5_5_and_5_13: {failed}; no figure written: the same command runs them again", file=sys.stderr)
        return 3
    numbers = {
        "adaptive": sweep.grid_figure(table, "adaptive", args.figures_dir / "fig_5_5.png",
                                      "Fig. 5.5 — adaptive law (4.10), mean J per point"),
        "pi": sweep.grid_figure(table, "pi", args.figures_dir / "fig_5_13.png",
                                "Fig. 5.13 — linear PI law (5.3), mean J per point"),
    }
    sweep.write_plots(table, args.figures_dir)  # adaptive_vs_pi.png and the per-latency panel
    worse = [k for k in numbers["pi"] if k in numbers["adaptive"]
             and numbers["pi"][k]["J_mean"] > numbers["adaptive"][k]["J_mean"]]
    summary = {
        "runs": result["runs"], "ran_now": result["ran"], "wall_s_this_call": time.perf_counter() - t0,
        "grid": {"sigma": list(sigmas), "delta": list(deltas), "seeds": runs},
        "pi_worse_than_adaptive_points": len(worse), "points": len(numbers["pi"]),
        "J": numbers,
    }
    args.results_dir.mkdir(parents=True, exist_ok=True)
    (args.results_dir / "fig_5_5_and_5_13.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "J"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
