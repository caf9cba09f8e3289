#!/usr/bin/env python
"""Pumping cycles under the trajectory controller (thesis §6.2, the third open problem).

"Missing is a controller to automate the reeling in and out of the tether. The winch might
perhaps be controlled together with the power setting of the kite, in order to target an
appropriate line force." The runner's pumping winch (``simulation.winch: pumping``,
``kite-fly --winch pumping``, both transports; ``kite_sim.runner.Winch``) does that: from
``reel_start`` it reels out as the tension winch (pays out at reel_speed × clip((F −
F_lo)/(F_hi − F_lo), 0, 1) of the ground force F) up to ``pumping_length_high``, then depowers
the kite to ``pumping_power_in`` at ``pumping_power_rate`` and reels in at
``pumping_reel_in_speed`` (scaled by the share of the depowering done) down to
``pumping_length_low``, and again. The adaptive law flies its figure eight throughout and is
not told the phase.

This script flies, in-process, 300 ↔ 400 m from t = 30 s for 750 s (three cycles or more):

* calm air, a grid of the reel-out force band, the reel-in power setting and the reel-in
  speed: complete cycles, the mean power of the complete cycles (net winch work over their
  duration), J of (5.2) on the reel-out and on the reel-in samples, the largest error, the
  largest ground force;
* σ = 1.2 m/s, δ = 1, seeds 1-10, the defaults: the same figures per seed, and for the best
  calm alternative (reel-in at -0.25 rad and 3 m/s);
* a constant reel-out instead of the tension law (a 0-1 N band: the ceiling whenever the line
  pulls): calm at 0.5 / 0.7 / 0.85 m/s from 30° and 20°, and σ = 1.2 seeds 1-5 at 0.7 m/s;
* where the figure eight lies (``controller.reference_elevation``; the acceptance figures
  keep the issue's 30°): calm at 20° and 25° with two reel-out bands, and σ = 1.2 seeds 1-10
  at 20°;
* the figure eight moved up the wind window for reel-in (the thesis' "higher-level control
  system" coordinating winch and trajectory, tried here as this script's outer loop, not a
  runner feature): at each start of a reel-in ``move_reference`` carries the start point up
  to 40-50° and, at a distance |r| (the plant's) or at reel-out, back to 30°; calm, and σ = 1.2
  seeds 1-10 for four of the settings;
* the reel-in powering the kite up again while its airspeed is below 10 m/s
  (``simulation.pumping_min_airspeed``), with the figure eight at 30° and moved up to 40° (also
  brought back when a recovery starts, and in two more settings after 1.5 or 3 s at the
  steering limit; and with a 5-m/s margin, alone and with the 3-s rule): calm, σ = 1.2 seeds
  1-30, and seeds 11-30 without it.

    .venv/bin/python scripts/pumping_cycle.py   # 15-21 min on 2 cores
    # writes docs/results/pumping_cycle.json and docs/figures/pumping_cycle.png
    .venv/bin/python scripts/pumping_cycle.py --reduced --figures-dir /tmp/f --results-dir /tmp/r
    # 300 <-> 310 m for 150 s, a few runs of each kind (the tests)
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from acceptance import FIG, RES, ROOT, TURBULENCE, _plt  # noqa: E402

from kite_sim.analysis import pumping_cycle_starts  # noqa: E402
from kite_sim.pool import process_pool  # noqa: E402

START_S = 30.0
DURATION_S = 780.0
DEFAULTS = {"winch": "pumping", "reel_start": START_S, "reel_speed": 3.0, "winch_force_low": 2000.0,
            "winch_force_high": 3000.0, "pumping_length_low": 300.0, "pumping_length_high": 400.0}
GRID = [{"winch_force_low": lo, "winch_force_high": hi, "reel_speed": vmax, "pumping_power_in": p_in,
         "pumping_reel_in_speed": v_in}
        for lo, hi, vmax in ((2000.0, 3000.0, 3.0), (1500.0, 3500.0, 4.0))
        for p_in in (-0.15, -0.2, -0.25)
        for v_in in (2.0, 3.0)]
SEEDS = list(range(1, 11))


def fly(case: dict, seed: int = 0, turbulence: bool = False, series: bool = False, elevation_deg: float = 30.0,
        reel_in_elevation_deg: float | None = None, return_distance: float = 0.0, slew_rate: float = 0.01,
        limit_time: float | None = None) -> dict:
    """One run. With ``reel_in_elevation_deg``: this script's outer loop moves the figure eight
    up to that elevation when the winch begins a reel-in, and back to ``elevation_deg`` when the
    distance |r| to the kite (the plant's; the sensors here are ideal) falls to
    ``return_distance`` [m] or reel-out begins or the winch begins to power the kite up for its
    airspeed (``simulation.pumping_min_airspeed``) or, with ``limit_time`` [s], the steering has
    been at its limit for that long, whichever is first, at ``slew_rate`` [rad/s]
    (``move_reference``; not a runner feature)."""
    from kite_sim.runner import ClosedLoop, SimulationConfig

    d = {"simulation": {"duration": DURATION_S, "seed": seed, **DEFAULTS, **case},
         "controller": {"reference_elevation": math.radians(elevation_deg), "reference_slew_rate": slew_rate}}
    if turbulence:
        d["turbulence"] = dict(TURBULENCE)
    cl = ClosedLoop(SimulationConfig.from_dict(d))
    if reel_in_elevation_deg is None:
        cl.run()
    else:
        _fly_moving_up(cl, math.radians(reel_in_elevation_deg), math.radians(elevation_deg), return_distance,
                       limit_time)
    s = cl.summary()
    rec = cl.record
    t = np.array(rec.stamp_ns) * 1e-9
    err = np.linalg.norm(np.array(rec.gamma) - np.array(rec.reference), axis=1)
    truth_t = np.array(rec.truth_time)
    reel = np.array(rec.truth_reel_speed)
    # zero latency: each answered set's stamp is a truth sample's time
    phase = reel[np.clip(np.searchsorted(truth_t, t - 1e-9), 0, reel.size - 1)]
    settle = s.get("settle_s") or np.inf
    out_win, in_win = (t >= START_S) & (t >= settle) & (phase >= 0.0), (t >= settle) & (phase < 0.0)
    force = np.array(rec.truth_ground_force)
    result = {
        "case": case, "seed": seed, "turbulence": turbulence, "elevation_deg": elevation_deg, "status": s["status"],
        "status_time_s": s["duration_s"], "pumping_cycles": s.get("pumping_cycles"),
        "pumping_mean_power_W": s.get("pumping_mean_power_W"),
        "winch_energy_out_J": s.get("winch_energy_out_J"), "winch_energy_in_J": s.get("winch_energy_in_J"),
        "J": s.get("mean_tracking_error"), "J_cross_track": s.get("mean_cross_track_error"),
        "max_error": s.get("max_tracking_error"), "pumping_reel_in_recoveries": s.get("pumping_reel_in_recoveries"),
        "J_reel_out": float(err[out_win].mean()) if out_win.any() else None,
        "J_reel_in": float(err[in_win].mean()) if in_win.any() else None,
        # once pumping (at reel_start the kite is at the lap's peak force of constant-length
        # flight, 4.3 kN, before the winch yields), and once cycling, from the first reel-in
        "max_ground_force_N": float(force[truth_t > START_S].max()),
        "max_ground_force_cycling_N": float(force[np.argmax(reel < 0.0):].max()) if (reel < 0.0).any() else None,
        "mean_reel_out_speed": float(reel[reel > 0].mean()) if (reel > 0).any() else None,
        # over the reel-out phases, the winch's stops included
        "reel_out_phase_mean_speed": float(reel[(truth_t > START_S) & (reel >= 0.0)].mean()),
        "max_reel_speed": float(reel.max()),
        "cycle_durations_s": _cycle_durations(truth_t, reel, np.array(rec.tether_length)),
        "reel_in_time_fraction": float(np.mean(reel[truth_t >= START_S] < 0.0)),
    }
    if series:
        result["series"] = {"t": truth_t.tolist(), "tether": list(rec.tether_length), "reel": reel.tolist(),
                            "force": force.tolist(), "err_t": t.tolist(), "err": err.tolist()}
    return result


def _fly_moving_up(cl, up: float, home: float, return_distance: float, limit_time: float | None = None) -> None:
    """Fly ``cl`` to its end, moving its figure eight to elevation ``up`` [rad] at each start of
    a reel-in and back ``home`` at |r| <= ``return_distance`` [m], at reel-out, when the
    winch powers the kite up for its airspeed, or (``limit_time`` [s]) once the steering has
    been at its limit for that long, after the sample of each 0.1-s instant (the
    controller's next set flies the move)."""
    phase, raised, k, at_limit = None, False, 0, 0
    limit = cl.controller.config.steering_limit
    while cl.running:
        k += 1
        cl.advance_to(k * 100_000_000)
        steering = cl.record.steering[-1] if cl.record.steering else 0.0
        at_limit = at_limit + 1 if abs(steering) >= limit - 1e-12 else 0  # consecutive sets at the limit
        saturated = limit_time is not None and at_limit * 0.1 >= limit_time - 1e-9
        now = cl.winch.phase
        if now == "in" and phase != "in":
            cl.controller.move_reference(elevation=up)
            raised = True
        elif raised and (now != "in" or cl.winch.recovering or saturated
                         or float(np.linalg.norm(cl.record.truth_position[-1])) <= return_distance):
            cl.controller.move_reference(elevation=home)
            raised = False
        phase = now


def _cycle_durations(t: np.ndarray, reel: np.ndarray, length: np.ndarray) -> list[float]:
    """Durations [s] of the complete cycles, as the run summary counts them."""
    starts = t[pumping_cycle_starts(reel, length, DEFAULTS["pumping_length_low"])]
    return [float(b - a) for a, b in zip(starts, starts[1:])]


ALTERNATIVE = {"pumping_power_in": -0.25, "pumping_reel_in_speed": 3.0}
#: (reel speed [m/s], elevation [deg], seed; 0: calm) of the constant reel-out runs
CONSTANT = [(v, el, 0) for el in (30.0, 20.0) for v in (0.5, 0.7, 0.85)] + [(0.7, 30.0, s) for s in SEEDS[:5]]
BANDS = [{}, {"winch_force_low": 2500.0, "winch_force_high": 3500.0}]
#: (elevation [deg], reel-out band, seed; 0: calm) of the runs off the issue's 30°
LOW = [(el, band, 0) for el in (20.0, 25.0) for band in BANDS] + [(20.0, {}, seed) for seed in SEEDS]
#: (reel-in elevation [deg], return distance [m], slew rate [rad/s], reel-in power setting [rad])
#: of the figure eight moved up for reel-in; each flown calm, and the UP_GUSTY ones at σ = 1.2
#: over SEEDS
UP = [(40.0, 330.0, 0.02, -0.2), (45.0, 335.0, 0.02, -0.2), (45.0, 350.0, 0.02, -0.2), (45.0, 0.0, 0.01, -0.2),
      (45.0, 0.0, 0.02, -0.2), (50.0, 0.0, 0.01, -0.2), (45.0, 335.0, 0.02, -0.15)]
UP_GUSTY = [UP[0], UP[1], UP[3], UP[6]]
#: a reel-in powers the kite up again below this airspeed [m/s] (simulation.pumping_min_airspeed; chosen
#: on SEEDS from 8, 10 and 12 in a scratch grid of a first version that stopped the drum), and the seeds
#: never used for choosing it
RECOVER_AIRSPEED = 10.0
HOLDOUT = list(range(11, 31))
#: (label, reel-in elevation [deg] or None, return distance [m], minimum airspeed [m/s], its margin [m/s],
#: time at the steering limit that brings the figure eight back [s] or None, seeds; 0: calm)
RECOVER = [(label, up, 330.0, v, 2.0, None, seeds)
           for label, up in (("30 deg, not moved", None), ("40 deg, back at 330 m", 40.0))
           for v, seeds in ((RECOVER_AIRSPEED, [0, *SEEDS, *HOLDOUT]), (0.0, HOLDOUT))] + [
    (f"40 deg, back at 330 m or after {t:g} s at the steering limit", 40.0, 330.0, RECOVER_AIRSPEED, 2.0, t,
     [0, *SEEDS, *HOLDOUT]) for t in (1.5, 3.0)] + [
    (f"40 deg, back at 330 m{'' if t is None else f' or after {t:g} s at the steering limit'}, margin 5 m/s", 40.0,
     330.0, RECOVER_AIRSPEED, 5.0, t, [0, *SEEDS, *HOLDOUT]) for t in (None, 3.0)]


def _runs() -> dict[str, list[dict]]:
    """The runs of each group, as keyword arguments of :func:`fly` (from the module's lists,
    which ``--reduced`` shortens)."""
    constant = [{"case": {"winch_force_low": 0.0, "winch_force_high": 1.0, "reel_speed": v}, "seed": seed,
                 "turbulence": seed > 0, "elevation_deg": el} for v, el, seed in CONSTANT]
    return {
        "calm_grid": [{"case": case} for case in GRID],
        "sigma_1_2": [{"case": {}, "seed": seed, "turbulence": True} for seed in SEEDS],
        "sigma_1_2_alternative": [{"case": ALTERNATIVE, "seed": seed, "turbulence": True} for seed in SEEDS],
        "low": [{"case": band, "seed": seed, "turbulence": seed > 0, "elevation_deg": el} for el, band, seed in LOW],
        "constant_reel_out": constant,
        "reel_in_up": [{"case": {"pumping_power_in": power}, "seed": seed, "turbulence": seed > 0,
                        "reel_in_elevation_deg": el, "return_distance": back, "slew_rate": rate}
                       for seeds, ups in (([0], UP), (SEEDS, UP_GUSTY)) for el, back, rate, power in ups
                       for seed in seeds],
        "airspeed_recovery": [{"case": {"pumping_min_airspeed": v, "pumping_airspeed_margin": margin}, "seed": seed,
                               "turbulence": seed > 0, "reel_in_elevation_deg": up, "return_distance": back,
                               "slew_rate": 0.02, "limit_time": limit_time, "label": label}
                              for label, up, back, v, margin, limit_time, seeds in RECOVER for seed in seeds],
    }


def _fly(kwargs: dict) -> dict:
    kwargs = dict(kwargs)
    label = kwargs.pop("label", None)
    result = fly(**kwargs)
    if label is not None:
        result["label"] = label
    if kwargs.get("reel_in_elevation_deg") is not None:
        result.update({k: kwargs.get(k)
                       for k in ("reel_in_elevation_deg", "return_distance", "slew_rate", "limit_time")})
    return result


def _up_summary(up: list[dict]) -> list[dict]:
    """Per (reel-in elevation, return distance, slew rate, reel-in power setting, calm or σ = 1.2): runs, crashes,
    complete cycles, the mean cycle power [W] over the runs that completed (a crashed run's cycles before
    its crash are not averaged in), the mean reel-in J and the largest error."""
    def key(r: dict) -> tuple:
        return (r["reel_in_elevation_deg"], r["return_distance"], r["slew_rate"], r["case"]["pumping_power_in"],
                r["turbulence"])

    rows = []
    for el, back, rate, power, gusty in sorted({key(r) for r in up}):
        rs = [r for r in up if key(r) == (el, back, rate, power, gusty)]
        powers = [r["pumping_mean_power_W"] for r in rs
                  if r["status"] == "completed" and r["pumping_mean_power_W"] is not None]
        rows.append({"reel_in_elevation_deg": el, "return_distance": back, "slew_rate": rate,
                     "pumping_power_in": power, "turbulence": gusty,
                     "runs": len(rs), "crashed": sum(r["status"] != "completed" for r in rs),
                     "cycles": sum(r["pumping_cycles"] or 0 for r in rs),
                     "pumping_mean_power_W": float(np.mean(powers)) if powers else None,
                     "J_reel_in": float(np.mean([r["J_reel_in"] for r in rs if r["J_reel_in"] is not None])),
                     "max_error": max(r["max_error"] for r in rs)})
    return rows


def _recovery_summary(runs: list[dict]) -> list[dict]:
    """Per (label, minimum airspeed, seeds: calm, 1-10 or 11-30): runs, crashes, runs whose
    largest error went over 0.3 (the figure eight lost for a while), recoveries, the mean cycle
    power [W] and J over the runs that completed, the mean reel-in J, the largest error."""
    def group(r: dict) -> str:
        return "calm" if not r["turbulence"] else ("1-10" if r["seed"] in SEEDS else "11-30")

    rows = []
    for label, v, seeds in dict.fromkeys((r["label"], r["case"]["pumping_min_airspeed"], group(r)) for r in runs):
        rs = [r for r in runs if (r["label"], r["case"]["pumping_min_airspeed"], group(r)) == (label, v, seeds)]
        ok = [r for r in rs if r["status"] == "completed"]
        powers = [r["pumping_mean_power_W"] for r in ok if r["pumping_mean_power_W"] is not None]
        rows.append({"label": label, "pumping_min_airspeed": v,
                     "pumping_airspeed_margin": rs[0]["case"].get("pumping_airspeed_margin"), "seeds": seeds,
                     "runs": len(rs),
                     "crashed": len(rs) - len(ok), "over_0_3": sum(r["max_error"] > 0.3 for r in rs),
                     "recoveries": sum(r["pumping_reel_in_recoveries"] or 0 for r in rs),
                     "pumping_mean_power_W": float(np.mean(powers)) if powers else None,
                     "J": float(np.mean([r["J"] for r in ok])) if ok else None,
                     "J_reel_in": float(np.mean([r["J_reel_in"] for r in rs if r["J_reel_in"] is not None])),
                     "max_error": max(r["max_error"] for r in rs)})
    return rows


def _figure(run: dict) -> str:
    plt = _plt()
    s = run["series"]
    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    axes[0].plot(s["t"], s["tether"])
    axes[0].set_ylabel("tether [m]")
    axes[1].plot(s["t"], s["reel"])
    axes[1].set_ylabel("reel speed [m/s]")
    axes[2].plot(s["t"], np.array(s["force"]) / 1000.0)
    axes[2].set_ylabel("ground force [kN]")
    axes[3].plot(s["err_t"], s["err"])
    axes[3].set_ylabel("|γ − γ_t|")
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title("Pumping cycles 300 ↔ 400 m under the adaptive law, calm air (defaults)")
    fig.tight_layout()
    FIG.mkdir(parents=True, exist_ok=True)
    path = FIG / "pumping_cycle.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:  # a figures directory outside the repository
        return str(path)


def _reduce() -> None:
    """The reduced setting: a 10 m stroke for 150 s and a few runs of each kind. Module
    globals, set before the pool forks its workers, which read them."""
    global DURATION_S, GRID, SEEDS, LOW, CONSTANT, UP, UP_GUSTY, RECOVER
    DURATION_S = 150.0
    DEFAULTS["pumping_length_high"] = 310.0
    GRID, SEEDS = GRID[:2], SEEDS[:2]
    LOW, CONSTANT = LOW[:1] + LOW[4:5], CONSTANT[:1] + CONSTANT[6:7]
    UP, UP_GUSTY = [(40.0, 305.0, 0.02, -0.2)], []
    RECOVER = [("40 deg, back at 305 m", 40.0, 305.0, 20.0, 2.0, None, [0])]


def main(argv: list[str] | None = None) -> int:
    global FIG, RES
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reduced", action="store_true", help="300 <-> 310 m for 150 s, a few runs (the tests)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--figures-dir", type=Path, default=FIG)
    p.add_argument("--results-dir", type=Path, default=RES)
    args = p.parse_args(argv)
    FIG, RES = args.figures_dir, args.results_dir
    if args.reduced:
        _reduce()
    t0 = time.perf_counter()
    groups = _runs()
    with process_pool(args.jobs) as pool:  # one map: no group waits for the last run of the one before
        flown = iter(pool.map(_fly, [run for runs in groups.values() for run in runs]))
    calm, gusty, alternative, low, constant, up, recovery = ([next(flown) for _ in runs] for runs in groups.values())
    default = fly({}, series=True)
    out = {
        "command": "scripts/pumping_cycle.py" + (" --reduced" if args.reduced else ""), "duration_s": DURATION_S,
        "defaults": DEFAULTS,
        "calm_default": {k: v for k, v in default.items() if k != "series"},
        "calm_grid": calm,
        "sigma_1_2": gusty,
        "sigma_1_2_mean": {k: float(np.mean([r[k] for r in gusty if r[k] is not None]))
                           for k in ("pumping_mean_power_W", "J", "J_reel_out", "J_reel_in", "max_error")},
        "sigma_1_2_alternative": alternative,
        "sigma_1_2_alternative_mean": {k: float(np.mean([r[k] for r in alternative if r[k] is not None]))
                                       for k in ("pumping_mean_power_W", "J", "J_reel_out", "J_reel_in", "max_error")},
        "constant_reel_out": constant,
        "elevation_calm": [r for r in low if not r["turbulence"]],
        "elevation_20_sigma_1_2": [r for r in low if r["turbulence"]],
        "elevation_20_sigma_1_2_mean": {k: float(np.mean([r[k] for r in low if r["turbulence"] and r[k] is not None]))
                                        for k in ("pumping_mean_power_W", "J", "J_reel_out", "J_reel_in", "max_error")},
        "reel_in_up": up,
        "reel_in_up_summary": _up_summary(up),
        "airspeed_recovery": recovery,
        "airspeed_recovery_summary": _recovery_summary(recovery),
        "figure": _figure(default),
        "wall_s": time.perf_counter() - t0,
    }
    RES.mkdir(parents=True, exist_ok=True)
    (RES / "pumping_cycle.json").write_text(json.dumps(out, indent=1) + "\n")
    for r in [out["calm_default"], *calm]:
        print(json.dumps({k: r[k] for k in ("case", "status", "pumping_cycles", "pumping_mean_power_W", "J_reel_out",
                                            "J_reel_in", "max_error", "max_ground_force_N", "mean_reel_out_speed")}))
    for r in out["reel_in_up_summary"] + out["airspeed_recovery_summary"]:
        print(json.dumps(r))
    for r in [*gusty, *alternative, *low, *constant]:
        print(json.dumps({k: r[k] for k in ("elevation_deg", "case", "seed", "status", "pumping_cycles",
                                            "pumping_mean_power_W", "J_reel_out", "J_reel_in", "max_error")}))
    print(json.dumps({"sigma_1_2_mean": out["sigma_1_2_mean"],
                      "elevation_20_sigma_1_2_mean": out["elevation_20_sigma_1_2_mean"], "wall_s": out["wall_s"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
