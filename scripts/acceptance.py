#!/usr/bin/env python
"""Acceptance experiments of issue 4 (thesis §5.3, §5.5, §5.6), in-process closed loop.

    .venv/bin/python scripts/acceptance.py all            # everything (~1 min on 2 cores)
    .venv/bin/python scripts/acceptance.py calm           # Fig 5.2, 5.4: no turbulence
    .venv/bin/python scripts/acceptance.py turbulence     # σ = 1.2, δ = 1.0, 10 seeds; adaptive, thesis-as-printed, PI
    .venv/bin/python scripts/acceptance.py turbulence_holdout  # the same for the defaults on seeds 11-50
    .venv/bin/python scripts/acceptance.py reel           # Fig 5.3: reel-out at 2 m/s
    .venv/bin/python scripts/acceptance.py pi             # Fig 5.12: PI law steering (calm)
    .venv/bin/python scripts/acceptance.py adaptivity     # Fig 5.9-5.11: C_S = 2πu, remedies, 0.5x / 2x estimates
    .venv/bin/python scripts/acceptance.py reference_design  # flown the other way round, from 20°-35° (~4 min)
    .venv/bin/python scripts/acceptance.py reference_move    # §6.2: the figure eight moved in flight (~8 min; not in all)
    .venv/bin/python scripts/acceptance.py supervised     # σ = 1.2 with the model-predictive supervisor (~12 min; not in all)
    .venv/bin/python scripts/acceptance.py supervised_timing  # its supervisor_delay and latency (~15 min; not in all)
    .venv/bin/python scripts/acceptance.py supervised_noise   # with noisy, lossy sensors (~4 min; not in all)
    .venv/bin/python scripts/acceptance.py supervised_mean_wind  # its mean wind measured from the sets (~3 min; not in all)
    .venv/bin/python scripts/acceptance.py convergence_search # Fig 5.11 over Γ, D, threshold (~1 min; not in all)
    .venv/bin/python scripts/acceptance.py tether_drag    # J against the cable drag's reading (~5 min; not in all)
    .venv/bin/python scripts/acceptance.py identification # kite-identify on PI flights, the law flown with its C_y (~20 s)
    .venv/bin/python scripts/acceptance.py outage         # the link to the ground controller lost 30 s: neutral, hold, a fallback (~10 s)
    .venv/bin/python scripts/acceptance.py outage_ros     # the same on the ROS graph, the nodes themselves (~17 min, wall clock; not in all)

Figures go to docs/figures/, numbers to docs/results/<experiment>.json (docs/results.md
quotes them). Every run is deterministic (seeded); ``--jobs`` sets the worker processes.
J is the mean linear tracking error (5.2) over [settle, end], settle = first full figure
eight (``kite_sim.analysis.tracking_summary``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from kite_sim.analysis import cross_track_errors, tracking_errors
from kite_sim.pool import process_pool

ROOT = Path(__file__).resolve().parents[1]
FIG = ROOT / "docs" / "figures"
RES = ROOT / "docs" / "results"

TURBULENCE = {"model": "simplified_dryden", "sigma_longitudinal": 1.2, "sigma_lateral": 1.2,
              "sigma_vertical": 1.2, "correlation_rate": 1.0}
SEEDS = list(range(1, 11))
DURATION = 120.0


def _config(duration=None, controller="adaptive", ctrl=None, seed=0, turbulence=False, reel=0.0, plant=None,
            reel_start=0.0, reel_ramp=0.0, sensors=None, cycles=None):
    duration = DURATION if duration is None else duration
    d = {"simulation": {"duration": duration, "controller": controller, "seed": seed, "reel_speed": reel,
                        "reel_start": reel_start, "reel_ramp": reel_ramp},
         "controller": dict(ctrl or {})}
    if turbulence:
        d["turbulence"] = dict(TURBULENCE)
    if plant:
        d["plant"] = plant
    if sensors:
        d["sensors"] = sensors
    if cycles is not None:
        d["simulation"]["cycles"] = cycles
    return d


def fly(d: dict) -> dict:
    """One run; returns the summary plus the series the figures need."""
    from kite_sim.runner import ClosedLoop, SimulationConfig

    cl = ClosedLoop(SimulationConfig.from_dict(d))
    cl.run()
    s = cl.summary()
    rec = cl.record
    lim = cl.controller.config.steering_limit
    u = np.array(rec.steering)
    t = np.array(rec.stamp_ns) * 1e-9
    settle = s.get("settle_s")
    win = t >= settle if settle is not None else np.zeros_like(t, dtype=bool)
    s["steering_at_limit_fraction"] = float(np.mean(np.abs(u[win]) >= lim - 1e-12)) if win.any() else None
    s["steering_limit"] = lim
    series = {"t": t, "gamma": np.array(rec.gamma), "reference": np.array(rec.reference), "u": u,
              "tether": np.array(rec.tether_length), "truth_t": np.array(rec.truth_time),
              "truth_position": np.array(rec.truth_position)}
    if rec.weights:
        series["wy10"] = np.array(rec.weights)[:, 1, 9]  # 10th Y-axis B-spline weight (Fig 5.9, 5.11)
    keep = ("status", "duration_s", "settle_s", "mean_tracking_error", "max_tracking_error", "mean_cross_track_error",
            "max_cross_track_error", "cycles",
            "steering_max_abs", "steering_rate_max_abs", "steering_rms", "steering_at_limit_fraction",
            "steering_limit", "held_commands", "seed", "controller", "tether_length_start_m", "tether_length_end_m",
            "supervisor_plans", "supervisor_biased_plans", "supervisor_failed_plans")
    return {"summary": {k: s.get(k) for k in keep}, "series": series, "config": d}


def fly_summary(d: dict) -> dict:
    return fly(d)["summary"]


def _azel(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.degrees(np.arctan2(g[:, 1], g[:, 0])), np.degrees(np.arcsin(np.clip(g[:, 2], -1, 1)))


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure(path: Path, xlabel: str, ylabel: str, title: str, draw, size=(7, 3.2), legend=8) -> None:
    """One figure: ``draw(ax)`` plots, this labels and writes it."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=size)
    draw(ax)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=legend)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _reference_curve(config: dict) -> np.ndarray:
    """γ_t over one lap of the reference a run's config flies (800 points)."""
    from kite_sim.runner import SimulationConfig

    return SimulationConfig.from_dict(config).make_controller().reference.sample(800)


def _plot_trajectory(run: dict, path: Path, title: str) -> None:
    plt = _plt()
    ser, settle = run["series"], run["summary"]["settle_s"] or 0.0
    fig, ax = plt.subplots(figsize=(7, 4))
    rv, rw = _azel(_reference_curve(run["config"]))
    ax.plot(rv, rw, "k--", lw=1, label="reference γ_t (5.1)")
    m = ser["t"] >= settle
    v, w = _azel(ser["gamma"][m])
    ax.plot(v, w, lw=0.8, label=f"kite, t ≥ {settle:.0f} s")
    ax.set_xlabel("azimuth [deg]")
    ax.set_ylabel("elevation [deg]")
    ax.set_title(title)
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_steering(runs: list[tuple[str, dict]], path: Path, title: str) -> None:
    lim = runs[0][1]["summary"]["steering_limit"]

    def draw(ax):
        for label, run in runs:
            ax.plot(run["series"]["t"], run["series"]["u"], lw=0.8, label=label)
        for y in (-lim, lim):
            ax.axhline(y, color="r", lw=0.6, ls=":")

    _figure(path, "t [s]", "u [rad]", title, draw, size=(8, 3.2))


def _save(name: str, data: dict) -> None:
    RES.mkdir(parents=True, exist_ok=True)
    data = {"command": f".venv/bin/python scripts/acceptance.py {name}", **data}
    (RES / f"{name}.json").write_text(json.dumps(data, indent=2, default=float) + "\n")


# ----------------------------------------------------------------------------- experiments
def exp_calm(pool) -> dict:
    from kite_controller.adaptive import PRINTED_LAW_VALUES, THESIS_VALUES

    runs = pool.map(fly, [_config(), _config(ctrl=THESIS_VALUES), _config(ctrl=PRINTED_LAW_VALUES)])
    _plot_trajectory(runs[0], FIG / "fig5_2_trajectory.png", "No turbulence, adaptive law (defaults), 120 s")
    _plot_steering([("adaptive (defaults)", runs[0]), ("thesis' values", runs[1])], FIG / "fig5_4_steering.png",
                   "Steering, no turbulence")
    out = {"adaptive": runs[0]["summary"], "adaptive_thesis_values": runs[1]["summary"],
           "adaptive_printed_law": runs[2]["summary"], "thesis_values": THESIS_VALUES,
           "printed_law_values": PRINTED_LAW_VALUES}
    _save("calm", out)
    return out


def exp_turbulence(pool) -> dict:
    from kite_controller.adaptive import PRINTED_LAW_VALUES, THESIS_VALUES

    variants = {"adaptive": dict(), "adaptive_thesis_values": dict(ctrl=THESIS_VALUES),
                "adaptive_printed_law": dict(ctrl=PRINTED_LAW_VALUES), "pi": dict(controller="pi")}
    out: dict = {"sigma": 1.2, "correlation_rate": 1.0, "duration_s": DURATION, "seeds": SEEDS}
    for name, kw in variants.items():
        res = pool.map(fly_summary, [_config(seed=s, turbulence=True, **kw) for s in SEEDS])
        J = [r["mean_tracking_error"] if r["status"] == "completed" else None for r in res]
        ok = [j for j in J if j is not None]
        xt = [r["mean_cross_track_error"] for r in res if r["status"] == "completed"]
        out[name] = {"J": J, "J_mean": float(np.mean(ok)) if ok else None, "J_max": max(ok) if ok else None,
                     "cross_track_J_mean": float(np.mean(xt)) if xt else None,
                     "completed": sum(r["status"] == "completed" for r in res),
                     "max_tracking_error": max(r["max_tracking_error"] or 0.0 for r in res),
                     "steering_at_limit_fraction_mean": float(np.mean([r["steering_at_limit_fraction"] or 0.0 for r in res]))}
    # authority check: the same law with a larger magnitude limit (not a target setting)
    res = pool.map(fly_summary, [_config(seed=s, turbulence=True, ctrl={"steering_limit": 0.02}) for s in SEEDS])
    J = [r["mean_tracking_error"] for r in res]
    out["adaptive_limit_0.02"] = {"J": J, "J_mean": float(np.mean(J)), "note": "diagnostic only: steering_limit 0.02"}
    def draw(ax):
        for name in ("adaptive", "adaptive_thesis_values", "adaptive_printed_law", "pi"):
            ax.semilogy(SEEDS, [j if j is not None else np.nan for j in out[name]["J"]], "o-",
                        label=f"{name} (mean {out[name]['J_mean']:.4f})")
        ax.axhline(0.005, color="r", ls=":", label="thesis bound 0.005")

    _figure(FIG / "fig5_13_turbulence_J.png", "seed", "J (5.2)", "σ = 1.2 m/s, δ = 1.0, 120 s per seed", draw, legend=7)
    _save("turbulence", out)
    return out


HOLDOUT_SEEDS = list(range(11, 51))


def _j_stats(res: list[dict]) -> dict:
    """J of (5.2) per run (None unless completed), and its mean, median, count and how many
    meet the thesis' 0.005."""
    J = [r["mean_tracking_error"] if r["status"] == "completed" else None for r in res]
    ok = [j for j in J if j is not None]
    return {"J": J, "J_mean": float(np.mean(ok)) if ok else None, "J_median": float(np.median(ok)) if ok else None,
            "completed": len(ok), "below_0.005": sum(j <= 0.005 for j in ok)}


def exp_turbulence_holdout(pool) -> dict:
    """The σ = 1.2 experiment of the defaults on 40 seeds never used for tuning (11–50): how
    representative the 10 acceptance seeds are."""
    res = pool.map(fly_summary, [_config(seed=s, turbulence=True) for s in HOLDOUT_SEEDS])
    out = {"sigma": 1.2, "correlation_rate": 1.0, "duration_s": DURATION, "seeds": HOLDOUT_SEEDS, **_j_stats(res)}
    _save("turbulence_holdout", out)
    return out


SUPERVISED = {"supervisor": "model_predictive"}


def _supervised_stats(res: list[dict]) -> dict:
    plans = [(r.get("supervisor_biased_plans"), r.get("supervisor_plans")) for r in res]
    return {**_j_stats(res),
            "biased_plan_fraction": [b / n if n else None for b, n in plans] if plans[0][1] is not None else None,
            "steering_at_limit_fraction_mean": float(np.mean([r["steering_at_limit_fraction"] or 0.0 for r in res]))}


def exp_supervised(pool) -> dict:
    """The adaptive law under the model-predictive supervisor (docs/controller.md, deviation
    17), beside the law alone: σ = 1.2, δ = 1 on the acceptance seeds and on the hold-out
    seeds, and calm air. Not in ``all``: ~12 min on 2 idle cores (the supervisor flies 9 rollouts of
    4 s every 0.5 s)."""
    out: dict = {"sigma": 1.2, "correlation_rate": 1.0, "duration_s": DURATION, "seeds": SEEDS,
                 "holdout_seeds": HOLDOUT_SEEDS, "supervisor": SUPERVISED}
    t0 = time.perf_counter()
    for name, seeds in (("seeds", SEEDS), ("holdout", HOLDOUT_SEEDS)):
        for label, ctrl in (("adaptive", {}), ("supervised", SUPERVISED)):
            res = pool.map(fly_summary, [_config(seed=s, turbulence=True, ctrl=ctrl) for s in seeds])
            out[f"{label}_{name}"] = _supervised_stats(res)
    calm = pool.map(fly_summary, [_config(), _config(ctrl=SUPERVISED)])
    out["calm"] = {"adaptive": calm[0], "supervised": calm[1]}
    out["wall_s"] = time.perf_counter() - t0
    _save("supervised", out)
    return out


REVERSED = {"reference_direction": "reversed"}
#: the reversed direction with the μ term bounded (mu_saturation): a bounded approach angle
#: of (I/P)·m = 1 rad, which keeps a kite thrown off the curve from circling
REVERSED_BOUNDED = {**REVERSED, "mu_saturation": 0.05}
#: reference designs: name -> (controller settings, start elevation of the reference and the kite [deg])
DESIGNS = {"thesis": ({}, 30.0), "reversed": (REVERSED, 30.0), "reversed_bounded": (REVERSED_BOUNDED, 30.0),
           "thesis_20deg": ({}, 20.0), "thesis_22.5deg": ({}, 22.5), "thesis_25deg": ({}, 25.0),
           "thesis_27.5deg": ({}, 27.5), "thesis_35deg": ({}, 35.0), "reversed_bounded_25deg": (REVERSED_BOUNDED, 25.0)}
LOST = 0.15  # a paired error above this after settling (45 m at 300 m) counts as the figure eight lost
ONE_CYCLE_SEEDS = 100  # runs per design of the Fig-5.5 statistic (one figure eight after settling)


def _design_config(design: str, **kw) -> dict:
    """The run config of a design (the runner starts the kite at the reference's start point)."""
    ctrl, elevation = DESIGNS[design]
    return _config(ctrl={**ctrl, "reference_elevation": math.radians(elevation)}, **kw)


def _plot_elevation(out: dict, path: Path) -> None:
    """J of the thesis direction against the start elevation of the reference."""
    names = sorted((n for n, (c, _) in DESIGNS.items() if not c), key=lambda n: DESIGNS[n][1])
    el = [DESIGNS[n][1] for n in names]

    def draw(ax):
        for key, label, style in (("seeds_1_10", "seeds 1–10", "o-"), ("holdout", "seeds 11–50", "s-")):
            ax.plot(el, [out[f"turbulence_{n}"][key]["J_mean"] for n in names], style, label=f"mean J, {label}")
        ax.plot(el, [out[f"turbulence_{n}"]["J_median"] for n in names], "^:", label="median J, seeds 1–50")
        ax.axhline(0.005, color="r", ls=":", label="thesis bound 0.005")
        ax.axvline(30.0, color="k", lw=0.6, ls="--", label="the issue's 30°")

    _figure(path, "start elevation of the reference [deg]", "J (5.2)",
            "σ = 1.2 m/s, δ = 1.0, 120 s per seed, adaptive law, thesis direction", draw, legend=7)


def exp_reference_design(pool) -> dict:
    """Thesis §6.2's "design of suitable target trajectories": the figure eight of (5.1) flown
    the other way round (``reference_direction`` = reversed, θ0 + π) and started lower or
    higher, 20°–35° (``reference_elevation``, the kite's initial elevation with it). Calm air, σ = 1.2 on
    seeds 1–50 with J of (5.2) and cross-track J, reel-out. Not one of the issue's acceptance
    items: those use (5.1) as printed, from 30°."""
    seeds = SEEDS + HOLDOUT_SEEDS
    out: dict = {"sigma": 1.2, "correlation_rate": 1.0, "duration_s": DURATION, "seeds": seeds,
                 "designs": {k: {"controller": c, "elevation_deg": e} for k, (c, e) in DESIGNS.items()},
                 "lost_threshold": LOST}
    calm = pool.map(fly, [_design_config(k) for k in DESIGNS])
    out["calm"] = {}
    for k, r in zip(DESIGNS, calm):
        t, speed = _tangential_speed(r)
        after = speed[t >= r["summary"]["settle_s"]]
        out["calm"][k] = {**r["summary"], "crosswind_speed_mean": float(after.mean()),
                          "crosswind_speed_min": float(after.min()), "crosswind_speed_max": float(after.max())}
    _plot_trajectory(calm[1], FIG / "direction_reversed_calm.png",
                     "No turbulence, reversed flight direction (θ0 + π), 120 s")
    _plot_steering([("thesis direction", calm[0]), ("reversed", calm[1])], FIG / "direction_steering.png",
                   "Steering, no turbulence, both flight directions")
    for name in DESIGNS:
        # the summary's cross-track J: the distance to the curve over J's window, which no
        # re-indexing of s_c can lower (kite_sim.analysis.cross_track_errors)
        res = pool.map(fly_summary, [_design_config(name, seed=s, turbulence=True) for s in seeds])
        xt = [r["mean_cross_track_error"] for r in res]
        stats = {}
        for label, pick in (("seeds_1_10", lambda s: s in SEEDS), ("holdout", lambda s: s not in SEEDS)):
            sub = [r for s, r in zip(seeds, res) if pick(s)]
            sx = [r["mean_cross_track_error"] for r in sub if r["mean_cross_track_error"] is not None]
            stats[label] = {**_j_stats(sub), "cross_track_J_mean": float(np.mean(sx)) if sx else None}
        out[f"turbulence_{name}"] = {
            **_j_stats(res), **stats, "cross_track_J": xt,
            "cross_track_J_mean": float(np.mean([x for x in xt if x is not None])),
            "settled": sum(r["settle_s"] is not None for r in res),
            "lost": [s for s, r in zip(seeds, res)
                     if r["settle_s"] is None or (r["max_tracking_error"] or 0.0) > LOST],
            "steering_at_limit_fraction_mean": float(np.mean([r["steering_at_limit_fraction"] or 0.0 for r in res]))}
    _plot_elevation(out, FIG / "reference_elevation_J.png")
    # the statistic of the thesis' Fig 5.5: one figure eight after settling, 100 seeds
    one = {}
    for name in ("thesis_20deg", "thesis_25deg", "thesis"):
        res = pool.map(fly_summary, [_design_config(name, seed=s, turbulence=True, cycles=1.0)
                                     for s in range(1, ONE_CYCLE_SEEDS + 1)])
        one[name] = _j_stats(res)
    out["one_cycle"] = {"seeds": ONE_CYCLE_SEEDS, **one}
    cases = [(n, v) for n in DESIGNS if n != "thesis" for v in (1.0, 2.0)]
    reel = pool.map(fly, [_design_config(n, duration=REEL_START + 60.0, reel=v, reel_start=REEL_START)
                          for n, v in cases])
    out["reel"] = {f"{n}_{v:g}mps": _reel_window(r) for (n, v), r in zip(cases, reel)}
    _save("reference_design", out)
    return out


#: readings of the thesis' "cable element surface area A" in the cable drag ½ρ‖v_a,⊥‖² A C_D^t
#: (§3.2.3), as factors on this plant's A = 2r·l (the element's projected area, r = 2 mm):
#: none, r·l (the 2 mm read as the diameter), 0.75 (between), 2r·l (ours), 2πr·l (its lateral
#: surface)
TETHER_DRAG_SCALES = {"none": 0.0, "r_l": 0.5, "0.75": 0.75, "2r_l_printed": 1.0, "2pi_r_l": math.pi}


def _plot_tether_drag(out: dict, path: Path) -> None:
    """Mean J of the tether-drag study against the drag's scale (log axis: the 2πr·l reading is
    ten times worse)."""
    scales = list(TETHER_DRAG_SCALES.values())

    def draw(ax):
        for key, label, style in (("seeds_1_10", "seeds 1–10", "o-"), ("holdout", "seeds 11–50", "s-"),
                                  ("one_cycle", f"one cycle, {ONE_CYCLE_SEEDS} seeds (Fig 5.5)", "^:"),
                                  ("thesis_values_seeds_1_10", "the thesis' values, seeds 1–10", "d--")):
            ax.semilogy(scales, [out[f"drag_{k}"][key]["J_mean"] for k in TETHER_DRAG_SCALES], style, label=label)
        ax.axhline(0.005, color="r", ls=":", label="thesis bound 0.005")
        ax.axvline(1.0, color="k", lw=0.6, ls="--", label="this plant (2r·l)")

    _figure(path, "cable drag area / this plant's (2r·l, r = 2 mm)", "mean J (5.2)",
            "σ = 1.2 m/s, δ = 1.0, adaptive law: J against the tether's drag", draw, legend=7)


def exp_tether_drag(pool) -> dict:
    """Which plant reading accounts for the gap to the thesis' J ≤ 0.005?  The cable drag of
    §3.2.3 scaled by TETHER_DRAG_SCALES (through ``plant.tether.drag_coefficient``; the line's
    mass and stiffness unchanged), and a line of radius 1 mm (drag halved, mass quartered).
    Calm air (J, time at the limit, crosswind speed), σ = 1.2 on seeds 1–10 and 11–50 with the
    defaults and on 1–10 with the thesis' values, Fig 5.5's one-cycle statistic over 100 seeds,
    reel-out at 2 m/s. Not an acceptance figure: the acceptance items fly the printed plant.
    Not in ``all`` (~5 min on 2 cores)."""
    from kite_controller.adaptive import THESIS_VALUES
    from kite_sim.config import TetherConfig

    cdt = TetherConfig().drag_coefficient
    plants = {f"drag_{k}": {"tether": {"drag_coefficient": cdt * f}} for k, f in TETHER_DRAG_SCALES.items()}
    plants["radius_1mm"] = {"tether": {"radius": 0.001}}
    out: dict = {"sigma": 1.2, "correlation_rate": 1.0, "duration_s": DURATION, "seeds": SEEDS,
                 "holdout_seeds": HOLDOUT_SEEDS, "one_cycle_seeds": ONE_CYCLE_SEEDS,
                 "printed_drag_coefficient": cdt, "scales": TETHER_DRAG_SCALES, "plants": plants}
    for name, plant in plants.items():
        calm = fly(_config(plant=plant))
        t, speed = _tangential_speed(calm)
        after = speed[t >= calm["summary"]["settle_s"]] if calm["summary"]["settle_s"] is not None else speed
        row = {"calm": {**calm["summary"], "crosswind_speed_mean": float(after.mean()),
                        "crosswind_speed_min": float(after.min())}}
        row["seeds_1_10"] = _j_stats(pool.map(fly_summary, [_config(seed=s, turbulence=True, plant=plant)
                                                          for s in SEEDS]))
        row["holdout"] = _j_stats(pool.map(fly_summary, [_config(seed=s, turbulence=True, plant=plant)
                                                       for s in HOLDOUT_SEEDS]))
        row["thesis_values_seeds_1_10"] = _j_stats(pool.map(fly_summary, [
            _config(seed=s, turbulence=True, plant=plant, ctrl=THESIS_VALUES) for s in SEEDS]))
        row["one_cycle"] = _j_stats(pool.map(fly_summary, [_config(seed=s, turbulence=True, plant=plant, cycles=1.0)
                                                         for s in range(1, ONE_CYCLE_SEEDS + 1)]))
        row["reel_2mps"] = _reel_window(fly(_config(duration=REEL_START + 60.0, reel=2.0, reel_start=REEL_START,
                                                    plant=plant)))
        out[name] = row
        print(f"  {name}: calm J {row['calm']['mean_tracking_error']}, seeds 1-10 J {row['seeds_1_10']['J_mean']}, "
              f"11-50 J {row['holdout']['J_mean']}", flush=True)
    _plot_tether_drag(out, FIG / "tether_drag_J.png")
    _save("tether_drag", out)
    return out


SUPERVISOR_DELAYS = (0.0, 0.1, 0.3, 0.4)
LATENCY = 0.15  # s: measurement latency of the latency case, and the law's dead_time


def exp_supervised_timing(pool) -> dict:
    """When the supervisor's choices act, and latency in its model (docs/controller.md,
    deviation 17, "Timing"): σ = 1.2 on the acceptance seeds with ``supervisor_delay`` 0, 0.1,
    0.3, 0.4 s; and with 0.15 s measurement latency, the law with its dead-time compensation
    (``dead_time`` 0.15 s) alone and under the supervisor, whose model flies the commands D
    late. Not in ``all``: ~15 min on 2 idle cores."""
    out: dict = {"sigma": 1.2, "correlation_rate": 1.0, "duration_s": DURATION, "seeds": SEEDS, "latency_s": LATENCY}
    t0 = time.perf_counter()
    for delay in SUPERVISOR_DELAYS:
        res = pool.map(fly_summary, [_config(seed=s, turbulence=True, ctrl={**SUPERVISED, "supervisor_delay": delay})
                                     for s in SEEDS])
        out[f"supervised_delay_{delay:g}s"] = _supervised_stats(res)
    for label, ctrl in (("adaptive", {}), ("supervised", SUPERVISED)):
        configs = [_config(seed=s, turbulence=True, ctrl={**ctrl, "dead_time": LATENCY}, sensors={"latency": LATENCY})
                   for s in SEEDS]
        out[f"{label}_latency"] = _supervised_stats(pool.map(fly_summary, configs))
    out["wall_s"] = time.perf_counter() - t0
    _save("supervised_timing", out)
    return out


#: sensor errors of the noise case: roughly an RTK-GNSS/IMU kite pod, and 2 % of the sets lost
NOISY_SENSORS = {"noise_position": 0.05, "noise_velocity": 0.05, "noise_acceleration": 0.5,
                 "noise_apparent_wind": 0.3, "noise_attitude": 0.01, "dropout_probability": 0.02}


def _supervised_row(pool, ctrl: dict, sensors: dict | None = None) -> dict:
    """σ = 1.2 on the acceptance seeds with the controller section ``ctrl`` (and ``sensors``,
    their noise seeded per seed): :func:`_supervised_stats` and the failed choices per run."""
    res = pool.map(fly_summary, [_config(seed=s, turbulence=True, ctrl=ctrl,
                                         sensors={**sensors, "seed": s} if sensors else None) for s in SEEDS])
    return {**_supervised_stats(res), "failed_plans": [r.get("supervisor_failed_plans") for r in res]}


def exp_supervised_noise(pool) -> dict:
    """The supervisor with noisy, lossy sensors (NOISY_SENSORS, the noise seeded per seed):
    its model starts from the raw measurement set, unfiltered. σ = 1.2 on the acceptance
    seeds, the law alone and supervised. Not in ``all``: ~3-5 min on 2 cores."""
    out: dict = {"sigma": 1.2, "correlation_rate": 1.0, "duration_s": DURATION, "seeds": SEEDS,
                 "sensors": NOISY_SENSORS}
    t0 = time.perf_counter()
    for label, ctrl in (("adaptive", {}), ("supervised", SUPERVISED)):
        out[label] = _supervised_row(pool, ctrl, NOISY_SENSORS)
    out["wall_s"] = time.perf_counter() - t0
    _save("supervised_noise", out)
    return out


def exp_supervised_mean_wind(pool) -> dict:
    """The supervisor with ``supervisor_mean_wind: measured`` (the model's mean wind from the
    sets' average over 60 s) beside the default (the model file's, here the true 6 m/s), σ = 1.2
    on the acceptance seeds. Not in ``all``: ~3 min on 2 idle cores."""
    out: dict = {"sigma": 1.2, "correlation_rate": 1.0, "duration_s": DURATION, "seeds": SEEDS}
    t0 = time.perf_counter()
    for label, ctrl in (("supervised", SUPERVISED), ("supervised_measured_mean_wind",
                                                      {**SUPERVISED, "supervisor_mean_wind": "measured"})):
        out[label] = _supervised_row(pool, ctrl)
    out["wall_s"] = time.perf_counter() - t0
    _save("supervised_mean_wind", out)
    return out


REEL_START = 30.0  # s: after the first full figure eight, as in the thesis' "part of a trajectory"
REEL_SPEEDS = (0.5, 1.0, 2.0)


def _reel_window(run: dict) -> dict:
    """A reel run's summary plus its paired error over the reeling window [REEL_START, end]."""
    ser = run["series"]
    err = tracking_errors(ser["gamma"], ser["reference"])[ser["t"] >= REEL_START]
    summary = dict(run["summary"])
    summary["reel_window_mean_tracking_error"] = float(err.mean()) if err.size else None
    summary["reel_window_max_tracking_error"] = float(err.max()) if err.size else None
    return summary


def exp_reel(pool) -> dict:
    """Reel-out started after settling; J over the reeling window [REEL_START, end]."""
    runs = pool.map(fly, [_config(duration=REEL_START + 60.0, reel=v, reel_start=REEL_START) for v in REEL_SPEEDS])
    out = {f"adaptive_reel_{v:g}mps": _reel_window(run) for v, run in zip(REEL_SPEEDS, runs)}
    out["winch_ramp_and_authority_at_2mps"] = _reel_feasibility(pool)
    out["tether_models"] = _reel_tether_models(pool)
    _plot_trajectory(runs[0], FIG / "fig5_3_reel_out.png",
                     f"Reel-out at {REEL_SPEEDS[0]:g} m/s from t = {REEL_START:g} s, adaptive law")
    _plot_trajectory(runs[-1], FIG / "fig5_3_reel_out_2mps.png",
                     f"Reel-out at {REEL_SPEEDS[-1]:g} m/s from t = {REEL_START:g} s, adaptive law")
    _save("reel", out)
    return out


def _reel_tether_models(pool) -> dict:
    """Is the sagging chain tether why 2 m/s is lost? The same runs (calm, reel from
    REEL_START for 60 s, and the same window without reeling) with the thesis' two simpler
    tethers (§3.2): the constraint and the spring-damper (the pod on the kite)."""
    cases = [(model, v) for model in ("chain", "spring_damper", "constraint") for v in (0.0, 2.0)]
    runs = pool.map(fly, [_config(duration=REEL_START + 60.0, reel=v, reel_start=REEL_START,
                                  plant={"tether": {"model": model}}) for model, v in cases])
    out = {}
    for (model, v), run in zip(cases, runs):
        w = _reel_window(run)
        out[f"{model}_{v:g}mps"] = {k: w[k] for k in ("status", "duration_s", "reel_window_mean_tracking_error",
                                                      "reel_window_max_tracking_error")}
    return out


def _tangential_speed(run: dict) -> tuple[np.ndarray, np.ndarray]:
    """Kite speed across the tether direction [m/s] at the sample times, by central differences."""
    t, x = run["series"]["truth_t"], run["series"]["truth_position"]
    v = np.gradient(x, t, axis=0)
    rh = x / np.linalg.norm(x, axis=1)[:, None]
    return t, np.linalg.norm(v - np.sum(v * rh, axis=1)[:, None] * rh, axis=1)


def _reel_feasibility(pool) -> dict:
    """Is 2 m/s out of reach because of the step start or the steering limit?  The winch
    ramped to 2 m/s over 10 s and 40 s (simulation.reel_ramp), at the thesis' ±0.015 rad and,
    as a diagnostic only, at ±0.05 rad; J, time at the limit and the kite's crosswind speed
    over the last 40 s at full reel speed, beside the same window without reeling."""
    full = 40.0
    cases = [("no reel (reference)", 0.0, 10.0, 0.015), ("ramp 10 s", 2.0, 10.0, 0.015),
             ("ramp 40 s", 2.0, 40.0, 0.015), ("ramp 10 s, limit 0.05 (diagnostic)", 2.0, 10.0, 0.05),
             ("ramp 40 s, limit 0.05 (diagnostic)", 2.0, 40.0, 0.05)]
    runs = pool.map(fly, [_config(duration=REEL_START + ramp + full, reel=v, reel_start=REEL_START,
                                  reel_ramp=ramp, ctrl={"steering_limit": lim}) for _, v, ramp, lim in cases])
    out = {}
    for (name, v, ramp, lim), run in zip(cases, runs):
        ser = run["series"]
        t0 = REEL_START + ramp
        win = ser["t"] >= t0
        errors = tracking_errors(ser["gamma"], ser["reference"])
        err, ramp_err = errors[win], errors[(ser["t"] >= REEL_START) & ~win]
        tt, vt = _tangential_speed(run)
        sw = tt >= t0
        out[name] = {"reel_speed": v, "reel_ramp_s": ramp, "steering_limit": lim,
                     "ramp_mean_tracking_error": float(ramp_err.mean()) if ramp_err.size else None,
                     "status": run["summary"]["status"], "duration_s": run["summary"]["duration_s"],
                     "window_s": [t0, t0 + full],
                     "window_mean_tracking_error": float(err.mean()) if err.size else None,
                     "window_max_tracking_error": float(err.max()) if err.size else None,
                     "window_at_limit_fraction": float(np.mean(np.abs(ser["u"][win]) >= lim - 1e-12)) if err.size else None,
                     "window_crosswind_speed_mean": float(vt[sw].mean()) if sw.any() else None,
                     "window_crosswind_speed_min": float(vt[sw].min()) if sw.any() else None}
    return out


def exp_convergence_search(pool) -> dict:
    """Fig 5.11 searched further: does any adaptation gain Γ, dead-zone width D or rate
    threshold bring the 10th Y weight, started at π, closer to its true 2π (C_S = 2πu)?
    The modified dead zone over a D × threshold grid at Γ = 1e5 and 1e6 (300 s), each remedy
    at Γ = 1e5, 1e6, 1e7 (600 s), and no remedy for 2400 s at Γ = 1e5 and 1e6."""
    thin = {"kite": {"steering_curve": "thin_airfoil"}}
    two_pi = 2.0 * math.pi

    def case(duration, **ctrl):
        return _config(duration=duration, plant=thin,
                       ctrl={"initial_cy": two_pi, "initial_weight_scale": 0.5, **ctrl})

    cases: dict[str, tuple[float, dict]] = {}
    for gamma in (1e5, 1e6):
        for width in (3e-4, 1e-3, 3e-3):
            for threshold in (0.005, 0.01, 0.02):
                cases[f"modified_dead_zone Γ={gamma:g} D={width:g} threshold={threshold:g}"] = (300.0, dict(
                    remedy="modified_dead_zone", Gamma=gamma, dead_zone_width=width, dead_zone_rate_threshold=threshold))
    for gamma in (1e5, 1e6, 1e7):
        for remedy in ("none", "modified_dead_zone"):
            cases[f"{remedy} Γ={gamma:g} 600 s"] = (600.0, dict(remedy=remedy, Gamma=gamma))
    for gamma in (1e5, 1e6):
        cases[f"none Γ={gamma:g} 2400 s"] = (2400.0, dict(remedy="none", Gamma=gamma))
    names = list(cases)
    runs = dict(zip(names, pool.map(fly, [case(d, **c) for d, c in (cases[n] for n in names)])))
    out: dict = {"true_weight": two_pi, "initial_weight": math.pi, "cases": {}}
    for n, r in runs.items():
        duration, ctrl = cases[n]
        t, w = r["series"]["t"], r["series"]["wy10"]
        marks = [x for x in (20, 60, 120, 300, 600, 1200, 2400) if x <= duration]
        out["cases"][n] = {"controller": ctrl, "duration_s": duration, "status": r["summary"]["status"],
                           "mean_tracking_error": r["summary"]["mean_tracking_error"],
                           "mean_abs_steering_step": float(np.mean(np.abs(np.diff(r["series"]["u"])))),
                           "wy10_at": {f"{x:g}s": float(w[np.searchsorted(t, x) - 1]) for x in marks},
                           "wy10_min": float(w.min()), "wy10_max": float(w.max())}

    def draw(ax):
        for gamma, ls in ((1e5, "-"), (1e6, "--"), (1e7, ":")):
            for remedy, color in (("none", "C0"), ("modified_dead_zone", "C1")):
                r = runs[f"{remedy} Γ={gamma:g} 600 s"]
                ax.plot(r["series"]["t"], r["series"]["wy10"], ls, color=color, label=f"{remedy}, Γ = {gamma:g}")
        ax.axhline(two_pi, color="k", lw=0.6, label="true 2π")

    _figure(FIG / "fig5_11_convergence_search.png", "t [s]", "10th Y weight",
            "C_S = 2πu, weights started at π: Γ and remedy, 600 s", draw, legend=6)
    _save("convergence_search", out)
    return out


def exp_pi(pool) -> dict:
    runs = pool.map(fly, [_config(controller="pi"), _config()])
    _plot_steering([("PI law (5.3)", runs[0]), ("adaptive", runs[1])], FIG / "fig5_12_pi_steering.png",
                   "Steering, PI law vs adaptive, no turbulence")
    out = {"pi": runs[0]["summary"], "adaptive": runs[1]["summary"]}
    _save("pi", out)
    return out


def exp_adaptivity(pool) -> dict:
    thin = {"kite": {"steering_curve": "thin_airfoil"}}
    two_pi = 2.0 * math.pi
    cases = {
        "drift_none_from_2pi": dict(ctrl={"initial_cy": two_pi, "remedy": "none"}, plant=thin),
        "dead_zone_from_2pi": dict(ctrl={"initial_cy": two_pi, "remedy": "dead_zone"}, plant=thin),
        "modified_dead_zone_from_2pi": dict(ctrl={"initial_cy": two_pi, "remedy": "modified_dead_zone"}, plant=thin),
        "none_from_pi": dict(ctrl={"initial_cy": two_pi, "initial_weight_scale": 0.5, "remedy": "none"}, plant=thin),
        "dead_zone_from_pi": dict(ctrl={"initial_cy": two_pi, "initial_weight_scale": 0.5, "remedy": "dead_zone"}, plant=thin),
        "modified_dead_zone_from_pi": dict(ctrl={"initial_cy": two_pi, "initial_weight_scale": 0.5,
                                                 "remedy": "modified_dead_zone"}, plant=thin),
        "interpolated_none_from_pi": dict(ctrl={"initial_cy": two_pi, "initial_weight_scale": 0.5, "remedy": "none",
                                                "estimator_error": "interpolated"}, plant=thin),
        "lift_estimates_0.5x_frozen": dict(ctrl={"initial_weight_scale": 0.5, "Gamma": 0.0}),
        "lift_estimates_2x_frozen": dict(ctrl={"initial_weight_scale": 2.0, "Gamma": 0.0}),
        "lift_exact_frozen": dict(ctrl={"Gamma": 0.0}),
        "lift_y_weights_pi": dict(ctrl={"initial_cy": math.pi}),
    }
    names = list(cases)
    runs = dict(zip(names, pool.map(fly, [_config(**cases[n]) for n in names])))
    out: dict = {"duration_s": DURATION, "true_weight": two_pi, "cases": {}}
    for n, r in runs.items():
        w = r["series"].get("wy10")
        t = r["series"]["t"]
        entry = dict(r["summary"])
        entry["mean_abs_steering_step"] = float(np.mean(np.abs(np.diff(r["series"]["u"]))))
        if w is not None:
            entry["wy10_at"] = {f"{x:g}s": float(w[np.searchsorted(t, x) - 1]) for x in (10, 20, 30, 60, 90, DURATION)}
        out["cases"][n] = entry
    def weights(names, true_line):
        def draw(ax):
            for n, ls in names:
                ax.plot(runs[n]["series"]["t"], runs[n]["series"]["wy10"], ls, label=n)
            if true_line:
                ax.axhline(two_pi, color="k", lw=0.6, label="true 2π")
        return draw

    _figure(FIG / "fig5_9_drift.png", "t [s]", "10th Y weight", "C_S = 2πu, weights started at 2π (true value)",
            weights((("drift_none_from_2pi", "-"), ("dead_zone_from_2pi", "--")), False))
    _figure(FIG / "fig5_11_convergence.png", "t [s]", "10th Y weight", "C_S = 2πu, weights started at π, Γ = 1e5",
            weights((("none_from_pi", "-"), ("dead_zone_from_pi", "--"), ("modified_dead_zone_from_pi", ":"),
                     ("interpolated_none_from_pi", "-.")), True), legend=7)
    _plot_steering([("estimates 0.5x", runs["lift_estimates_0.5x_frozen"]), ("estimates 2x", runs["lift_estimates_2x_frozen"]),
                    ("exact", runs["lift_exact_frozen"])], FIG / "fig5_10_wrong_estimates.png",
                   "Steering with frozen estimates (Γ = 0), no turbulence")
    _save("adaptivity", out)
    return out


MOVE_AT = 60.0  # s: when the reference is moved (two figure eights after the start)
MOVE_WINDOW = 30.0  # s: the transition window [MOVE_AT, MOVE_AT + MOVE_WINDOW)
#: (name, coordinate, new value [deg]) of the moves from the default start (0°, 30°)
MOVES = (("elevation 30° → 25°", "elevation", 25.0), ("elevation 30° → 35°", "elevation", 35.0),
         ("azimuth 0° → +10°", "azimuth", 10.0), ("azimuth 0° → −10°", "azimuth", -10.0))
#: how the move is made, and the controller settings of the run: the node's way before the tenth
#: session (a fresh law on the new curve, continued from the last command, acquiring the curve
#: where it is), the same rebuild acquiring it by a move through the kite (the tenth session's
#: default for a law that starts far from its curve), at once with the law kept (slew rate 0),
#: and slewed (move_reference)
MOVE_MODES = (("rebuild, acquired where it is", "rebuild", {"acquire_move_distance": 10.0}),
              ("rebuild, acquired by a move", "rebuild", {}),
              ("at once", "move", {"reference_slew_rate": 0.0}),
              ("slew 0.005 rad/s", "move", {"reference_slew_rate": 0.005}),
              ("slew 0.01 rad/s", "move", {"reference_slew_rate": 0.01}),
              ("slew 0.02 rad/s", "move", {"reference_slew_rate": 0.02}))


def fly_move(job: tuple[dict, str, float, str, dict]) -> dict:
    """One run with a reference move at MOVE_AT: J and the largest paired error over the
    transition window and over the rest of the run, after the move."""
    from kite_controller import make_controller
    from kite_sim.runner import ClosedLoop, SimulationConfig

    d, coordinate, degrees, how, settings = job
    cl = ClosedLoop(SimulationConfig.from_dict(d))
    cl.advance_to(int(MOVE_AT * 1e9))
    law = cl.controller
    value = math.radians(degrees)
    if how == "rebuild":  # a fresh law on the new curve, as a parameter change made it before
        fresh = make_controller(d["simulation"]["controller"],
                                law.config.replace(**{f"reference_{coordinate}": value, **settings}))
        fresh.continue_from(law.steering)
        cl.controller = fresh
    else:
        law.move_reference(**{coordinate: value})
    cl.run()
    rec = cl.record
    t = np.array(rec.stamp_ns) * 1e-9
    err = tracking_errors(np.array(rec.gamma), np.array(rec.reference))
    out = {"status": "completed" if cl.plant.status == "running" else cl.plant.status, "duration_s": cl.now_ns / 1e9}
    for name, lo, hi in (("before", MOVE_AT - 20.0, MOVE_AT), ("transition", MOVE_AT, MOVE_AT + MOVE_WINDOW),
                         ("after", MOVE_AT + MOVE_WINDOW, math.inf)):
        w = (t >= lo) & (t < hi)
        out[f"{name}_mean_tracking_error"] = float(err[w].mean()) if w.any() else None
        out[f"{name}_max_tracking_error"] = float(err[w].max()) if w.any() else None
    # against the same curve for every way of moving: the target, from the move on
    target = cl.controller.reference
    cfg = cl.controller.config
    if (target.azimuth, target.elevation) != (cfg.reference_azimuth, cfg.reference_elevation):
        target = target.moved(cfg.reference_azimuth, cfg.reference_elevation)
    after_move = t >= MOVE_AT
    to_target = cross_track_errors(np.array(rec.gamma)[after_move], target)
    out["transition_target_distance_mean"] = float(np.mean(to_target[t[after_move] < MOVE_AT + MOVE_WINDOW]))
    out["target_reached_s"] = _reached(t[after_move] - MOVE_AT, to_target)
    u = np.array(rec.steering)
    w = (t >= MOVE_AT) & (t < MOVE_AT + MOVE_WINDOW)
    out["transition_at_limit_fraction"] = float(np.mean(np.abs(u[w]) >= law.config.steering_limit - 1e-12)) if w.any() else None
    out["series"] = {"t": t, "gamma": np.array(rec.gamma), "reference": np.array(rec.reference)}
    return out


REACHED_DISTANCE = 0.02  # on the unit sphere (6 m at 300 m)
REACHED_HOLD = 10.0  # s


def _reached(t: np.ndarray, distance: np.ndarray) -> float | None:
    """First time [s after the move] from which the kite stays within REACHED_DISTANCE of the
    target curve for REACHED_HOLD seconds (None: not in the run)."""
    close = distance < REACHED_DISTANCE
    start = None
    for k in range(len(t)):
        if not close[k]:
            start = None
        elif start is None:
            start = k
        if start is not None and t[k] - t[start] >= REACHED_HOLD:
            return float(t[start])
    return None


def _move_stats(runs: list[dict]) -> dict:
    done = [r for r in runs if r["status"] == "completed"]
    stats = {"runs": len(runs), "completed": len(done)}
    for key in ("transition_mean_tracking_error", "transition_max_tracking_error", "after_mean_tracking_error",
                "transition_at_limit_fraction", "transition_target_distance_mean", "target_reached_s"):
        vals = [r[key] for r in done if r[key] is not None]
        stats[f"{key}_mean"] = float(np.mean(vals)) if vals else None
    stats["target_reached"] = sum(r["target_reached_s"] is not None for r in done)
    vals = [r["transition_max_tracking_error"] for r in done if r["transition_max_tracking_error"] is not None]
    stats["transition_max_tracking_error_worst"] = float(np.max(vals)) if vals else None
    return stats


def exp_reference_move(pool) -> dict:
    """Thesis §6.2, smooth transitions: the figure eight moved in flight at MOVE_AT, calm and
    at σ = 1.2 (SEEDS), made the old way (rebuild), at once and slewed (move_reference)."""
    duration = MOVE_AT + 2 * MOVE_WINDOW
    jobs, keys = [], []
    for move, coordinate, degrees in MOVES:
        for mode, how, settings in MOVE_MODES:
            ctrl = settings if how == "move" else {}
            for seed in [0, *SEEDS]:
                jobs.append((_config(duration=duration, seed=seed, turbulence=seed > 0, ctrl=ctrl), coordinate, degrees,
                             how, settings))
                keys.append((move, mode, seed))
    runs = pool.map(fly_move, jobs)
    out: dict = {"move_at_s": MOVE_AT, "transition_window_s": MOVE_WINDOW, "duration_s": duration,
                 "seeds": SEEDS, "turbulence": TURBULENCE}
    for move, _, _ in MOVES:
        out[move] = {}
        for mode, _, _ in MOVE_MODES:
            calm = next(r for (m, md, s), r in zip(keys, runs) if (m, md, s) == (move, mode, 0))
            gusty = [r for (m, md, s), r in zip(keys, runs) if m == move and md == mode and s > 0]
            out[move][mode] = {"calm": {k: v for k, v in calm.items() if k != "series"},
                               "turbulence": _move_stats(gusty)}
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (move, coordinate, degrees) in zip(axes, MOVES[:1] + MOVES[2:3]):
        for mode, style in (("rebuild, acquired where it is", "C3"), ("slew 0.01 rad/s", "C0")):
            run = next(r for (m, md, s), r in zip(keys, runs) if (m, md, s) == (move, mode, 0))
            ser = run["series"]
            w = (ser["t"] >= MOVE_AT - 10.0) & (ser["t"] < MOVE_AT + MOVE_WINDOW)
            v, el = _azel(ser["gamma"][w])
            ax.plot(v, el, color=style, lw=0.8, label=f"kite, {mode}")
        rv, rw = _azel(_reference_curve(_config()))
        ax.plot(rv, rw, "k:", lw=0.8, label="reference before")
        rv, rw = _azel(_reference_curve(_config(ctrl={f"reference_{coordinate}": math.radians(degrees)})))
        ax.plot(rv, rw, "k--", lw=0.8, label="reference after")
        ax.set_title(f"{move} at t = {MOVE_AT:g} s, calm ({MOVE_AT - 10:g}–{MOVE_AT + MOVE_WINDOW:g} s)", fontsize=9)
        ax.set_xlabel("azimuth [deg]")
        ax.set_ylabel("elevation [deg]")
        ax.set_aspect("equal")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(FIG / "reference_move.png", dpi=110)
    plt.close(fig)
    _save("reference_move", out)
    return out


def identify_run(job: tuple[dict, tuple[float, ...]]) -> list[dict]:
    """One flight written to a scratch run directory, and kite-identify's fit of it
    (``kite_sim.cli.identify.identify``, as the command reads a run directory) for each
    ``kite_mass`` of job[1] (the run directory then deleted). A flight that did not complete is
    refused: its fit would say nothing of the kite."""
    import shutil
    import tempfile

    from kite_sim.cli.identify import identify
    from kite_sim.rundir import run_to_directory
    from kite_sim.runner import SimulationConfig

    d, masses = job
    tmp = Path(tempfile.mkdtemp(prefix="kitetrack-identify-"))
    try:
        summary = run_to_directory(SimulationConfig.from_dict(d), tmp / "run", plots=False)
        if summary["status"] != "completed":
            raise RuntimeError(f"identification flight {d['simulation']} ended {summary['status']}")
        fits = [identify(tmp / "run", overrides={"kite_mass": m}) for m in masses]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    keep = ("cy", "cy_standard_error", "cy0", "delay_range_s", "delay_consistent_s", "r_squared", "samples", "problem")
    return [{k: f[k] for k in keep} for f in fits]


def exp_identification(pool) -> dict:
    """The hardware bring-up rehearsed (docs/hardware.md, "Identify the kite"): flights under the
    PI law, which needs no model, with pod-grade noisy sensors at σ = 1.2, each fitted by
    kite-identify for the thesis' m = 20 kg a hardware user starts from (the library's default),
    and for the simulated kite node's own mass (against the plant's lift slope, the truth); then
    the adaptive law at σ = 1.2 on the acceptance seeds told of 20 kg with the model's C_y (what
    that user flies without identifying) and with the identified one, beside the runner's
    defaults (13 kg, the model's C_y)."""
    from kite_controller.adaptive import DEFAULT_CY
    from kite_sim.aero import lift_curve
    from kite_sim.plant import KitePlant
    from kite_sim.runner import SimulationConfig

    node_mass = float(KitePlant(SimulationConfig().plant).masses[-1])
    sensors = {**NOISY_SENSORS, "latency": 0.13}
    flights = [(_config(controller="pi", seed=s, turbulence=True, sensors={**sensors, "seed": s}), (20.0, node_mass))
               for s in SEEDS]
    hw, truth = zip(*pool.map(identify_run, flights))
    cy = float(np.mean([f["cy"] for f in hw]))
    slope = lift_curve().slope(0.0)
    out: dict = {"sigma": 1.2, "duration_s": DURATION, "seeds": SEEDS, "sensors": sensors,
                 "identification_flights": "PI law (5.3)", "lift_slope_per_rad": slope, "kite_node_mass_kg": node_mass,
                 "fit_for_20kg": {"cy": [f["cy"] for f in hw], "cy_mean": cy,
                                  "cy_standard_error": [f["cy_standard_error"] for f in hw],
                                  "delay_range_s": [f["delay_range_s"] for f in hw],
                                  "delay_consistent_s": [f["delay_consistent_s"] for f in hw],
                                  "problems": [f["problem"] for f in hw],
                                  "r_squared": [f["r_squared"] for f in hw]},
                 "fit_for_the_kite_node": {"cy": [f["cy"] for f in truth],
                                           "cy_over_lift_slope": [f["cy"] / slope for f in truth],
                                           "cy_standard_error": [f["cy_standard_error"] for f in truth]}}
    variants = {"runner_defaults": {}, "kite_mass_20_model_cy": {"kite_mass": 20.0, "initial_cy": DEFAULT_CY},
                "kite_mass_20_identified_cy": {"kite_mass": 20.0, "initial_cy": cy}}
    for name, ctrl in variants.items():
        res = pool.map(fly_summary, [_config(seed=s, turbulence=True, ctrl=ctrl) for s in SEEDS])
        out[name] = {"controller": ctrl, **_j_stats(res)}
    _save("identification", out)
    return out


#: the link outage of ``outage``: (start, end, run duration) [s]; --reduced: shorter
OUTAGE = (40.0, 70.0, 100.0)
#: what the kite's side does while the ground controller's commands are lost: (name, bridge
#: section, simulation.fallback, simulation.link_lost, controller section); the last three lose
#: the link one way only. With a fallback the ground controller's stale commands stop 0.5 s past
#: its timeout (the run's stale_command_limit, kite_sim.runner.FALLBACK_STALE_COMMAND_LIMIT); the
#: last row holds them for as long as the data stay away (0: the library's default), which kept
#: the bridge from ever flying the fallback through a link that lost the kite's data only
OUTAGE_CASES = (("neutral", {}, "none", "both", {}), ("hold", {"on_timeout": "hold"}, "none", "both", {}),
                ("fallback_pi", {}, "pi", "both", {}), ("fallback_adaptive", {}, "adaptive", "both", {}),
                ("fallback_adaptive_data_lost", {}, "adaptive", "data", {}),
                ("fallback_adaptive_commands_lost", {}, "adaptive", "commands", {}),
                ("fallback_adaptive_data_lost_unbounded_hold", {}, "adaptive", "data", {"stale_command_limit": 0.0}))


def exp_outage(pool) -> dict:
    """A lost link to the ground controller (docs/hardware.md, section 3): from OUTAGE's start
    to its end its sets and commands are lost, and kite-actuator-bridge, in the loop, either
    takes the actuator to neutral (its default fail-safe), holds the last command (a pod driver
    without the bridge), or flies a fallback controller's commands (PI law or adaptive law, in
    hot standby on the kite). Calm air and σ = 1.2 on the acceptance seeds; a crash is the
    plant's (the kite on the ground)."""
    start, end, duration = OUTAGE
    out: dict = {"outage_s": [start, end], "duration_s": duration, "seeds": SEEDS, "sigma": 1.2}
    seeds = [(0, False), *((s, True) for s in SEEDS)]
    for name, bridge, fallback, lost, ctrl in OUTAGE_CASES:
        res = pool.map(fly_outage, [_outage_config(seed, turbulence, fallback, lost, ctrl, bridge)
                                    for seed, turbulence in seeds])
        out[name] = {"runs": res, **_outage_row(res)}
    # the ground controller's stale_command_limit, through the link lost one way (the kite's
    # data only, a fallback on board): how long it may hold before the fallback's turn
    out["data_lost_by_stale_command_limit"] = {}
    for limit in OUTAGE_STALE_COMMAND_LIMITS:
        res = pool.map(fly_outage, [_outage_config(seed, turbulence, "adaptive", "data",
                                                   {"stale_command_limit": limit}) for seed, turbulence in seeds])
        row = _outage_row(res)
        del row["crashed_after_loss_s"]
        out["data_lost_by_stale_command_limit"][f"{limit:g}"] = {
            **row, "fallback_s_mean": float(np.mean([r["bridge_state_s"].get("fallback", 0.0) for r in res]))}
    _save("outage", out)
    return out


def _outage_config(seed: int, turbulence: bool, fallback: str, lost: str = "both", ctrl: dict | None = None,
                   bridge: dict | None = None) -> dict:
    """One run of OUTAGE's lost link: ``fallback`` on board, the link lost ``lost`` way(s), the
    run's controller section ``ctrl`` and bridge section ``bridge`` (None: none given)."""
    start, end, duration = OUTAGE
    d = _config(duration=duration, seed=seed, turbulence=turbulence, ctrl=ctrl)
    d["simulation"].update(fallback=fallback, link_outage=f"{start:g}:{end:g}")
    if lost != "both":  # (the both-ways cases' runs as they were)
        d["simulation"]["link_lost"] = lost
    if bridge is not None:
        d["bridge"] = dict(bridge)
    return d


def _outage_row(res: list[dict]) -> dict:
    """What OUTAGE's runs ``res`` (fly_outage's) came to: how many crashed and when after the
    loss, the lowest elevation, and the mean cross-track errors during and after the outage of
    those that completed."""
    crashed = [r for r in res if r["status"] == "crashed"]
    completed = [r for r in res if r["status"] == "completed"]
    return {"crashed": len(crashed),
            "crashed_after_loss_s": [round(r["duration_s"] - OUTAGE[0], 3) for r in crashed],
            "min_elevation_deg": min(r["min_elevation_after_outage_deg"] for r in res),
            "cross_track_outage_mean": _mean_of([r["mean_cross_track_error_outage"] for r in completed]),
            "cross_track_after_mean": _mean_of([r["mean_cross_track_error_after_outage"] for r in completed])}


#: the ground controller's stale_command_limit values flown through the link lost one way [s]
OUTAGE_STALE_COMMAND_LIMITS = (0.1, 0.5, 1.0, 2.0, 5.0, 10.0)


def _mean_of(values: list) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def fly_outage(d: dict) -> dict:
    """One outage run's figures (its summary's bridge and outage keys)."""
    from kite_sim.runner import ClosedLoop, SimulationConfig

    s = ClosedLoop(SimulationConfig.from_dict(d)).run().summary()
    keep = ("status", "duration_s", "seed", "turbulence", "fallback", "link_lost_sets", "link_lost_commands",
            "stale_commands", "bridge_state_s", "min_elevation_after_outage_deg", "mean_cross_track_error_outage",
            "mean_cross_track_error_after_outage", "mean_tracking_error", "mean_cross_track_error")
    return {k: s.get(k) for k in keep} | {"bridge_counters": s["bridge_counters"]}


#: outage_ros: the acceptance outage's cases flown on the ROS graph too, and on which seeds (the
#: calm run, seed 0, first); each run takes its duration in wall time
OUTAGE_ROS_CASES = ("neutral", "fallback_adaptive", "fallback_adaptive_data_lost")
OUTAGE_ROS_SEEDS = [1, 2, 3]


def exp_outage_ros(pool) -> dict:
    """The lost link of ``outage`` with the nodes themselves (docs/ros.md, "The kite's computer
    in the loop"): kite-fly --transport ros --realtime --wall-clock, kite-actuator-bridge and
    (with a fallback) kite-controller --role fallback as processes, the ground controller on
    the wall clock behind kite-clock-bridge, which loses the sets and answers of the outage;
    beside the in-process loop's figures for the same runs. One graph at a time (each flies
    its duration in wall time: ~2 min a run), in a ROS domain of its own."""
    import subprocess
    import tempfile

    import yaml

    start, end, duration = OUTAGE
    keep = ("status", "duration_s", "link_lost_sets", "link_lost_commands", "stale_commands", "bridge_state_s",
            "bridge_counters", "min_elevation_after_outage_deg", "mean_cross_track_error_outage", "mean_cross_track_error_after_outage",
            "mean_tracking_error", "realtime_late_instants", "answer_timeouts")
    out: dict = {"outage_s": [start, end], "duration_s": duration, "sigma": 1.2, "seeds": [0, *OUTAGE_ROS_SEEDS],
                 "command": "kite-fly --transport ros --realtime --wall-clock --config RUN.yaml"}
    # (no ROS_DOMAIN_ID: kite-fly picks one of 1..101 for its graph, whose ports are no ephemeral ones)
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"} | {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    with tempfile.TemporaryDirectory(prefix="outage_ros_") as tmp:
        for name in OUTAGE_ROS_CASES:
            _, bridge, fallback, lost, ctrl = next(c for c in OUTAGE_CASES if c[0] == name)
            # (kite-fly passes link_lost to the clock bridge's link.lost)
            configs = [_outage_config(seed, seed != 0, fallback, lost, ctrl, bridge) for seed in [0, *OUTAGE_ROS_SEEDS]]
            inprocess = pool.map(fly_outage, configs)
            ros = []
            for k, d in enumerate(configs):
                run_file, run_dir = Path(tmp) / f"{name}_{k}.yaml", Path(tmp) / f"{name}_{k}"
                run_file.write_text(yaml.safe_dump(d))
                log = RES / f"outage_ros_{name}_{k}.log"  # kite-fly's own words, kept when a run fails
                try:
                    with open(log, "wb") as fh:
                        subprocess.run([sys.executable, "-m", "kite_sim.cli.fly", "--transport", "ros", "--realtime",
                                        "--wall-clock", "--config", str(run_file), "--out", str(run_dir),
                                        "--no-plots", "--json"], env=env, stdout=subprocess.DEVNULL, stderr=fh,
                                       timeout=duration + 120.0)
                    summary = json.loads((run_dir / "summary.json").read_text())
                except (subprocess.TimeoutExpired, OSError, ValueError) as exc:  # one failed run, not the experiment
                    summary = {"status": "error", "status_reason": f"{type(exc).__name__}: {exc} (see {log.name})"}
                if summary.get("status") in ("completed", "crashed"):  # (flown: the log says nothing the summary does not)
                    log.unlink()
                ros.append({k2: summary.get(k2) for k2 in (*keep, "status_reason")} | {"seed": d["simulation"]["seed"]})
            out[name] = {"ros": ros, "inprocess": inprocess,
                         "crashed": {"ros": sum(r["status"] == "crashed" for r in ros),
                                     "inprocess": sum(r["status"] == "crashed" for r in inprocess)}}
    _save("outage_ros", out)
    return out


EXPERIMENTS = {"calm": exp_calm, "turbulence": exp_turbulence, "turbulence_holdout": exp_turbulence_holdout,
               "reel": exp_reel, "pi": exp_pi,
               "adaptivity": exp_adaptivity, "supervised": exp_supervised, "supervised_timing": exp_supervised_timing,
               "supervised_noise": exp_supervised_noise, "supervised_mean_wind": exp_supervised_mean_wind,
               "reference_design": exp_reference_design,
               "reference_move": exp_reference_move, "convergence_search": exp_convergence_search,
               "tether_drag": exp_tether_drag, "identification": exp_identification, "outage": exp_outage,
               "outage_ros": exp_outage_ros}
#: what ``all`` runs: everything but the slow supervised experiments, the reference moves, the
#: convergence search and the tether-drag study
ALL = [name for name in EXPERIMENTS if not name.startswith("supervised") and name not in ("reference_move",
                                                                                         "convergence_search",
                                                                                         "tether_drag", "outage_ros")]


def main(argv=None) -> int:
    global FIG, RES, DURATION, SEEDS, HOLDOUT_SEEDS, ONE_CYCLE_SEEDS, OUTAGE
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("experiment", choices=[*EXPERIMENTS, "all"])
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--reduced", action="store_true", help="40 s runs, 2 seeds (for the test suite)")
    ap.add_argument("--figures-dir", type=Path, default=ROOT / "docs" / "figures")
    ap.add_argument("--results-dir", type=Path, default=ROOT / "docs" / "results")
    args = ap.parse_args(argv)
    FIG, RES = args.figures_dir, args.results_dir
    if args.reduced:
        DURATION, SEEDS, HOLDOUT_SEEDS, ONE_CYCLE_SEEDS = 40.0, [1, 2], [11, 12], 2
        OUTAGE = (25.0, 35.0, 45.0)
        OUTAGE_ROS_SEEDS[:] = [1]
    FIG.mkdir(parents=True, exist_ok=True)
    names = ALL if args.experiment == "all" else [args.experiment]
    with process_pool(args.jobs) as pool:
        for n in names:
            t0 = time.perf_counter()
            out = EXPERIMENTS[n](pool)
            print(f"{n}: done in {time.perf_counter() - t0:.1f} s -> {RES / (n + '.json')}", flush=True)
            print(json.dumps(out, default=float)[:2000], flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
