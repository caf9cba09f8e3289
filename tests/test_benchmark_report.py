"""How benchmarks/ros_stack.py folds its repeats into one JSON result (pure, no ROS)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def run(rtf, p99, j=0.009, status="completed"):
    return {"status": status, "realtime_factor": rtf, "command_latency_p99_ms": p99, "mean_tracking_error": j,
            "other_processes_cpu_pct": 0.5, "steal_pct": 0.0, "run_wall_s": 120.0 / rtf if rtf else None}


def test_fastest_run_is_reported_with_the_spread():
    combine = load("ros_stack").combine
    out = combine([run(48.0, 4.1), run(66.0, 2.5), run(57.0, 3.0)])
    assert out["realtime_factor"] == 66.0
    assert out["run_wall_s"] == 120.0 / 66.0  # the fastest run's own figures
    assert out["command_latency_p99_ms"] == 2.5
    assert out["command_latency_p99_ms_worst"] == 4.1
    assert out["realtime_factor_median"] == 57.0 and out["realtime_factor_min"] == 48.0
    assert out["realtime_factor_runs"] == [48.0, 66.0, 57.0]
    assert out["repeats"] == 3 and out["status"] == "completed" and out["same_result_every_run"]


def test_a_failed_or_diverging_repeat_is_not_hidden():
    combine = load("ros_stack").combine
    out = combine([run(60.0, 2.0), run(None, None, j=None, status="error")])
    assert out["status"] == "error"
    assert out["realtime_factor_runs"] == [60.0]
    out = combine([run(60.0, 2.0, j=0.009), run(61.0, 2.0, j=0.0091)])
    assert not out["same_result_every_run"]


def test_the_soak_growth_is_the_slope_after_the_warm_up_per_hour_of_flight(monkeypatch):
    """benchmarks/soak.py: a node sampled from 10 s before a run of 100 s of wall time (which
    flew 3600 s) to its end, its resident set jumping during start-up and the run's first
    fifth, then growing 0.01 MB per second of wall time: 1 MB per hour of flight, the jump and
    the start-up left out of the fit; too few samples after the warm-up give no figure."""
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    growth = load("soak").growth
    samples = [(float(t), int(1024 * (50.0 if t < 20 else 80.0 + 0.01 * t))) for t in range(-10, 101, 2)]
    out = growth(samples, wall_s=100.0, duration_s=3600.0)
    assert abs(out["growth_mb_per_hour"] - 1.0) < 2e-3
    first_fitted = next(rss for t, rss in samples if t >= 20.0)
    assert out["rss_after_warm_up_mb"] == round(first_fitted / 1024, 2) and out["fit_samples"] == 41
    assert out["rss_end_mb"] == out["rss_max_mb"] == round(samples[-1][1] / 1024, 2) and out["samples"] == 56
    short = growth(samples[-9:], wall_s=100.0, duration_s=3600.0)
    assert short["growth_mb_per_hour"] is None and short["rss_after_warm_up_mb"] is None and short["fit_samples"] == 9
