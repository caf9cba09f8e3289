"""Latency study (thesis §6.2): J against measurement latency 0–300 ms in 20 ms steps, adaptive,
PI and the adaptive law with its dead-time compensation set to the latency
(``adaptive_compensated``: ``controller.dead_time`` = latency, §6.2's "short-horizon
prediction"), at σ = 1.2 m/s, δ = 1 1/s, 10 seeds per point, in-process via Dask.

    .venv/bin/python scripts/latency_study.py             # 16 latencies × 3 laws × 10 seeds
    .venv/bin/python scripts/latency_study.py --reduced   # 3 latencies × 3 laws × 1 seed (tests)

Writes docs/figures/latency_study.png and docs/results/latency_study.json, including the
latency at which tracking degrades: the first latency whose mean J exceeds twice the
zero-latency J, and the first at which any run crashes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from kite_sim import sweep

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--sigma", type=float, default=1.2)
    p.add_argument("--delta", type=float, default=1.0)
    p.add_argument("--reduced", action="store_true")
    p.add_argument("--sweep-dir", type=Path)
    p.add_argument("--figures-dir", type=Path)
    p.add_argument("--results-dir", type=Path)
    p.add_argument("--workers", type=int)
    args = p.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        p.error(f"--workers {args.workers} is out of range: must be >= 1")
    scratch = ROOT / "runs" / "latency_study_reduced"  # --reduced: not over the documented figures
    args.sweep_dir = args.sweep_dir or (scratch / "sweep" if args.reduced else ROOT / "runs" / "sweep-latency")
    args.figures_dir = args.figures_dir or (scratch / "figures" if args.reduced else ROOT / "docs" / "figures")
    args.results_dir = args.results_dir or (scratch / "results" if args.reduced else ROOT / "docs" / "results")
    latencies = [0.0, 0.1, 0.2] if args.reduced else [round(0.02 * k, 2) for k in range(16)]
    runs = 1 if args.reduced else args.runs
    laws = ["adaptive", "pi", "adaptive_compensated"]
    plan = sweep.plan([args.sigma], [args.delta], runs, laws, latencies)
    result = sweep.run_sweep(plan, args.sweep_dir, workers=args.workers)
    failed = sweep.failed_runs(result["rows"])
    if failed:  # no figure from a grid with holes
        print(f"latency_study: {failed}; no figure written: the same command runs them again", file=sys.stderr)
        return 3
    agg = sweep.aggregate(result["rows"])
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    out: dict = {"sigma": args.sigma, "delta": args.delta, "seeds": runs, "laws": {}}
    for ctrl in laws:
        keys = sorted((k for k in agg if k[0] == ctrl), key=lambda k: k[1])
        lat = np.array([k[1] for k in keys])
        jm = np.array([agg[k]["J_mean"] for k in keys])
        ax.plot(lat * 1e3, jm, marker="o", label=ctrl)
        ax.fill_between(lat * 1e3, [agg[k]["J_q25"] for k in keys], [agg[k]["J_q75"] for k in keys], alpha=0.15)
        base = jm[0]
        degraded = [float(l) for l, j in zip(lat, jm) if not np.isfinite(j) or j > 2 * base]
        crashed = [float(k[1]) for k in keys if agg[k]["crashed"] > 0]
        out["laws"][ctrl] = {
            "latency_s": lat.tolist(), "J_mean": jm.tolist(),
            "completed": [agg[k]["completed"] for k in keys], "crashed": [agg[k]["crashed"] for k in keys],
            "degrades_at_s": degraded[0] if degraded else None, "first_crash_at_s": crashed[0] if crashed else None,
        }
    ax.axvline(100, color="k", ls=":", lw=1, label="100 ms (thesis §6.2)")
    ax.set_xlabel("measurement latency [ms]")
    ax.set_ylabel("mean tracking error J [-]")
    ax.set_title(f"Latency study, σ = {args.sigma:g} m/s, δ = {args.delta:g} 1/s, {runs} seeds")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    args.figures_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figures_dir / "latency_study.png", dpi=120)
    plt.close(fig)
    args.results_dir.mkdir(parents=True, exist_ok=True)
    (args.results_dir / "latency_study.json").write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({c: {k: v for k, v in d.items() if k in ("degrades_at_s", "first_crash_at_s")}
                      for c, d in out["laws"].items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
