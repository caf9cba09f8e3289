"""``kite-sweep``: Monte Carlo sweeps of the closed loop on Dask.

Examples::

    kite-sweep --dry-run                                   # the full chapter-5 grid, planned only
    kite-sweep --sigma 0 1.2 --delta 1 --runs 10 --out runs/sweep-small
    kite-sweep --controller adaptive pi --workers 2 --out runs/sweep-full
    kite-sweep --scheduler tcp://10.0.0.5:8786 --out /shared/sweep   # an existing cluster

Started again with the same options and ``--out``, a sweep runs only the missing rows.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

FULL_SIGMA = (0.0, 0.3, 0.6, 0.9, 1.2, 1.5, 1.8)
FULL_DELTA = (0.25, 0.5, 1.0, 2.0)


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kite-sweep", description="Sweep turbulence × correlation rate × seeds × controller.")
    p.add_argument("--sigma", type=float, nargs="+", default=list(FULL_SIGMA), help="turbulence intensities σ [m/s] (default 0 0.3 ... 1.8, Fig. 5.5's 7)")
    p.add_argument("--delta", type=float, nargs="+", default=list(FULL_DELTA), help="correlation rates δ [1/s] (default 0.25 0.5 1 2, Fig. 5.5's 4)")
    p.add_argument("--runs", type=int, default=100, help="seeds per grid point (default 100, as Fig. 5.5)")
    p.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--controller", nargs="+", default=["adaptive", "pi"], help="adaptive, pi and/or adaptive_compensated (the adaptive law with controller.dead_time = the latency; default adaptive pi)")
    p.add_argument("--latency", type=float, nargs="+", default=[0.0], help="measurement latencies [s] (default 0)")
    p.add_argument("--cycles", type=float, default=1.0, help="figure eights flown after settling (default 1; "
                   "0: every run flies --max-duration)")
    p.add_argument("--max-duration", type=float, default=150.0, help="cap on simulated time per run [s] (default 150)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep"), help="output directory, resumable (default runs/sweep)")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: the cores of this machine)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler (instead of a LocalCluster)")
    p.add_argument("--dry-run", action="store_true", help="print the plan and exit")
    p.add_argument("--no-plots", action="store_true", help="skip the figures (Fig 5.5, 5.13)")
    return p


def _superseded_line(count: int, out) -> str:
    from kite_sim import sweep

    return (f"{count} run(s) of the plan have rows in {out / sweep.RESULTS} of other code (kite_sim, kite_controller, "
            f"kite_msgs_py or the lift data) or another --max-duration/--cycles, not reused (code_version "
            f"{sweep.code_version()}; they stay in the file)")


def main(argv: list[str] | None = None) -> int:
    from kite_sim import stopsignals

    # SIGTERM and SIGHUP stop a sweep as Ctrl-C does (the rows so far kept, the workers
    # stopped); one while it plans, before a row ran: nothing to keep, one line
    return stopsignals.stop_on_signals(_main, argv, "kite-sweep: interrupted before the sweep started")


def _main(argv: list[str] | None) -> int:
    args = make_parser().parse_args(argv)
    from kite_sim import stopsignals, sweep

    try:
        plan = sweep.plan(args.sigma, args.delta, args.runs, args.controller, args.latency, args.first_seed,
                          args.max_duration, args.cycles)
    except ValueError as exc:
        print(f"kite-sweep: {exc}", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"kite-sweep: --workers = {args.workers} is out of range: must be >= 1", file=sys.stderr)
        return 2
    rows = plan.rows()
    try:
        done = sweep.load_rows(args.out / sweep.RESULTS)
        missing = len(sweep.rows_to_run(rows, done))
    except ValueError as exc:  # a results file of another version
        print(f"kite-sweep: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"kite-sweep: cannot read {args.out / sweep.RESULTS}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if args.dry_run:
        print(f"sweep plan: {len(plan.controllers)} controller(s) {list(plan.controllers)} × "
              f"{len(plan.latencies)} latency × {len(plan.sigmas)} σ {list(plan.sigmas)} × "
              f"{len(plan.deltas)} δ {list(plan.deltas)} × {plan.runs} seeds = {len(rows)} runs")
        print(f"already in {args.out}: {len(rows) - missing}; to run: {missing}")
        if passed_over := sweep.superseded(rows, done):
            print(_superseded_line(passed_over, args.out))
        print(f"workers: {args.scheduler or (args.workers or sweep.default_workers())}")
        print(json.dumps({"runs": len(rows), "to_run": missing}))
        return 0
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file in the way, no permission, ...
        print(f"kite-sweep: cannot use {str(args.out)!r} as the output directory: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    try:
        result = sweep.run_sweep(plan, args.out, workers=args.workers, scheduler=args.scheduler)
    except KeyboardInterrupt as exc:
        with stopsignals.ignored():  # a second signal must not cut the count short
            kept = len(rows) - len(sweep.rows_to_run(rows, sweep.load_rows(args.out / sweep.RESULTS)))
            print(f"\nkite-sweep: interrupted; {args.out / sweep.RESULTS} keeps {kept} of {len(rows)} rows (the "
                  "same command runs only the missing ones)", file=sys.stderr)
        return stopsignals.exit_status(exc)
    except OSError as exc:  # the scheduler cannot be reached, the disk is full, ...
        print(f"kite-sweep: error: {exc}", file=sys.stderr)
        return 1
    table = result.pop("rows")
    try:
        if not args.no_plots:
            result["plots"] = sweep.write_plots(table, args.out)
        counts: dict[str, int] = {}
        for r in table:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        result["status_counts"] = counts
        print(f"kite-sweep: {result['runs']} rows in {result['table']} ({result['ran']} run now, "
              f"{result['reused']} reused) in {result['wall_s']:.1f} s; statuses {counts}")
        if result["superseded"]:
            print(f"kite-sweep: {_superseded_line(result['superseded'], args.out)}")
        print(json.dumps(result))
        failed = sweep.failed_runs(table)
        if failed:  # (it had exited 0, the plots drawn from the rest; a review)
            print(f"kite-sweep: error: {failed}; the plots and figures leave them out; the same command runs them "
                  "again", file=sys.stderr)
            return 3
    except KeyboardInterrupt as exc:  # after the runs (the plots, the report): the table is complete
        print(f"\nkite-sweep: interrupted; {result['table']} holds all {len(table)} rows", file=sys.stderr)
        return stopsignals.exit_status(exc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
