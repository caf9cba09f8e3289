#!/usr/bin/env python3
"""How well could a better-informed steering within the thesis' limits track? A planner on copies of the plant.

The adaptive law misses J ≤ 0.005 at σ = 1.2 m/s, δ = 1 (docs/results.md). This script asks
whether that is the law or the plant: it flies the same plant, wind and seed with a
*clairvoyant* model-predictive controller that knows everything the law does not — the exact
plant (it plans on copies of the simulated plant itself) and the future gusts (the copies
carry the wind model's random state, so they see the same gusts the real run will meet). It
keeps the law's limits (|u| ≤ 0.015 rad, |u̇| ≤ 0.05 rad/s, a new command every 0.1 s).

Planner: the command over the next ``horizon`` seconds is a sequence of target levels, one
per ``segment`` seconds, that u approaches at the rate limit. Every segment three plans are
flown on copies: the previous plan shifted by a segment, **the adaptive law itself flying
on** (a copy of the controller fed the copy's samples), and the law's commands as levels.
The better level plan is improved by one pass of coordinate search (each level tried at
−lim, −lim/2, 0, lim/2, lim and ±lim/4 around its current value). The cost is
Σ ‖γ − γ_t‖ over the horizon, the **cross-track** distance of each 0.1 s sample to the
reference curve (nearest point within a progress window, so a plan can neither switch lobes
at the crossing nor fly one backwards); a crash costs more than any distance for every
sample it leaves unflown. For the next segment the planner flies the law when the law's
rollout is no worse than the best plan, else the plan. Because the law is always a
candidate, the planner only departs from it where a copy shows it doing better.

What the figures mean: the planner is not globally optimal, so its J is an *achievable* value
(the best J of any steering within the limits, given the same knowledge, is at most that), not
a lower bound. For a like-for-like comparison the adaptive law's run of the same seed is scored
the same way (cross-track J) next to its official J of (5.2), over the same window
[settle_s of the adaptive run, end].

``--forecast mean`` / ``expected`` make the planner causal: its copies fly in the mean wind,
or in the conditional mean of the gust given its value now. ``--experiment reel`` asks the
same of the reel-out target: calm air, the winch at 2 m/s from t = 30 s, J over [30 s, 90 s]
(no gusts, so the planner knows everything).

    .venv/bin/python scripts/oracle_bound.py                      # clairvoyant, seeds 1-10 (~20 min, 2 cores)
    .venv/bin/python scripts/oracle_bound.py --forecast mean      # causal planner, same seeds
    .venv/bin/python scripts/oracle_bound.py --experiment reel    # reel-out at 2 m/s (~4 min)

Writes ``docs/results/oracle_bound_<forecast>.json`` (``oracle_bound_reel.json``); the last
line of stdout is one JSON object.
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np

from kite_msgs_py.measurement import ns_from_seconds
from kite_sim.analysis import tracking_errors
from kite_sim.pool import process_pool
from kite_sim.wind import DecayingGust

sys.path.insert(0, str(Path(__file__).resolve().parent))
from acceptance import REEL_START, RES, _config  # noqa: E402  (the acceptance experiments' exact configs)

DT = 0.1  # command and sample interval [s], the controller's 10 Hz
STEP_NS = 100_000_000  # the same, in ns (the sample stamps)
# progress window on the 4096-point reference table (one 0.1-s sample moves ~25 points): a
# few points back for noise, never enough to fly a lobe backwards
BACK, AHEAD = 8, 200
FORECASTS = ("exact", "mean", "expected")


class CrossTrack:
    """Cross-track distance ‖γ − γ_t(s*)‖ to the reference curve, s* the nearest table point
    within a window ahead of the last one (so the projection follows the lobe being flown);
    :meth:`FigureEight.cross_track`, which the supervisor scores with too."""

    def __init__(self, reference) -> None:
        self.reference = reference

    def start(self, gamma: np.ndarray) -> int:
        return self.reference.table_index(gamma)

    def step(self, index: int, gamma: np.ndarray) -> tuple[int, float]:
        return self.reference.cross_track(index, gamma, BACK, AHEAD)


def _unit(r: np.ndarray) -> np.ndarray:
    return r / np.linalg.norm(r)


def _controls(u0: float, levels: np.ndarray, per_segment: int, lim: float, du: float) -> np.ndarray:
    """The 0.1-s commands that approach each level at the rate limit, within ±lim."""
    out = np.empty(len(levels) * per_segment)
    u = u0
    k = 0
    for level in levels:
        for _ in range(per_segment):
            u = min(lim, max(-lim, u + min(du, max(-du, level - u))))
            out[k] = u
            k += 1
    return out


def experiment_config(experiment: str, seed: int, duration: float, steering_limit: float | None = None) -> dict:
    """The acceptance experiment's run: σ = 1.2, δ = 1 turbulence, or calm reel-out at 2 m/s
    from t = REEL_START (``acceptance.py reel``); ``steering_limit`` replaces the thesis'
    0.015 rad (a diagnostic: how much authority would be enough?)."""
    ctrl = {} if steering_limit is None else {"steering_limit": steering_limit}
    if experiment == "reel":
        return _config(duration=duration, seed=seed, reel=2.0, reel_start=REEL_START, ctrl=ctrl)
    return _config(duration=duration, seed=seed, turbulence=True, ctrl=ctrl)


CRASH_COST = 10.0  # per 0.1-s sample not flown: above any distance on the unit sphere (≤ 2)


class LawCopy:
    """The adaptive law as it would fly on: a controller and an ideal sensor suite that are
    fed the plant's samples at the 0.1-s instants (stamps k·100 ms), as ClosedLoop does."""

    def __init__(self, controller, sensors) -> None:
        self.controller, self.sensors = controller, sensors

    def command(self, plant, k: int) -> float:
        """The law's steering [rad] for [k·0.1 s, (k + 1)·0.1 s], from the sample at k·0.1 s."""
        stamp = k * STEP_NS
        self.sensors.take(plant.sample(), stamp_ns=stamp)
        u = self.controller.steering
        for m in self.sensors.release(stamp):
            u = self.controller.update(m).steering
        return u

    def follow(self, u_flown: float) -> None:
        """The command actually flown was ``u_flown``: the law's next increment and rate limit
        count from it (the estimator keeps what it was given)."""
        self.controller._u = float(u_flown)


def _rollout(plant, index: int, controls, track: CrossTrack, forecast=None, reel=None, law=None,
             k0: int = 0) -> tuple[float, list[float]]:
    """Fly a copy of ``plant`` for len(controls) samples of 0.1 s and return (Σ cross-track
    distance, the commands flown). With ``law`` (a :class:`LawCopy`, copied here) the commands
    are the law's own, ``controls`` only sets the length; a crash costs CRASH_COST per sample
    left, so a later crash is always the better plan."""
    p = copy.deepcopy(plant)
    if forecast is not None:
        p.wind = forecast
    law = copy.deepcopy(law) if law is not None else None
    cost, flown = 0.0, []
    n = len(controls)
    for i in range(n):
        u = law.command(p, k0 + i) if law is not None else float(controls[i])
        flown.append(u)
        p.set_controls(steering=u, reel_speed=None if reel is None else reel(p.time))
        if p.step(DT) != "running":
            return cost + CRASH_COST * (n - i), flown
        index, d = track.step(index, _unit(p.sample().position))
        cost += d
    return cost, flown


def fly_oracle(seed: int, duration: float, horizon: float, segment: float, forecast: str = "exact",
               experiment: str = "turbulence", steering_limit: float | None = None) -> dict:
    """Fly one run with the planner; ``horizon`` and ``segment`` in s, ``forecast`` one of
    exact | mean | expected. Returns the 0.1-s series of cross-track distance and steering."""
    from kite_sim.runner import ClosedLoop, SimulationConfig
    from kite_sim.wind import MeanWind

    if forecast not in FORECASTS:
        raise ValueError(f"forecast = {forecast!r} is not one of {', '.join(FORECASTS)}")
    cl = ClosedLoop(SimulationConfig.from_dict(experiment_config(experiment, seed, duration, steering_limit)))
    # the run's own winch schedule, at the copies' 0.1-s instants
    reel = ((lambda t: cl.winch.speed(ns_from_seconds(t), cl.config.settings.reel_speed))
            if cl.config.settings.reel_speed != 0.0 else None)
    if cl.config.settings.reel_ramp > 0.0:
        raise ValueError(f"simulation.reel_ramp = {cl.config.settings.reel_ramp} is not supported by the planner (0 only)")
    mean_wind = MeanWind(cl.wind.config)
    rate = cl.config.turbulence.correlation_rate  # [1/s]
    plant, ref = cl.plant, cl.controller.reference
    law = LawCopy(cl.controller, cl.sensors)
    lim, du = cl.controller.config.steering_limit, cl.controller.config.steering_rate_limit * DT
    track = CrossTrack(ref)
    per = max(1, round(segment / DT))
    n_seg = max(1, round(horizon / segment))
    n_steps = per * n_seg
    levels = np.zeros(n_seg)
    u = 0.0
    index = track.start(_unit(plant.sample().position))
    t_s, err, steer = [0.0], [track.step(index, _unit(plant.sample().position))[1]], [0.0]
    rollouts, law_segments, segments = 0, 0, 0
    t0 = time.perf_counter()
    steps = round(duration / DT)
    k = 0
    while k < steps and plant.status == "running":
        fc = None
        if forecast != "exact":
            sample = plant.sample()
            g0 = sample.wind - mean_wind.segment(plant.time, plant.time + DT).at(sample.position, plant.time)
            fc = DecayingGust(cl.wind.config, g0 if forecast == "expected" else np.zeros(3), plant.time, rate)
        # the law flying on is one candidate; its commands, as levels, seed the search too
        law_cost, law_u = _rollout(plant, index, np.empty(n_steps), track, fc, reel, law, k)
        best, _ = _rollout(plant, index, _controls(u, levels, per, lim, du), track, fc, reel)
        seeded = np.array([np.mean(law_u[j * per:(j + 1) * per]) for j in range(n_seg)])
        seeded_cost, _ = _rollout(plant, index, _controls(u, seeded, per, lim, du), track, fc, reel)
        rollouts += 3
        if seeded_cost < best:
            best, levels = seeded_cost, seeded
        for j in range(n_seg):
            options = {-lim, -0.5 * lim, 0.0, 0.5 * lim, lim,
                       min(lim, levels[j] + 0.25 * lim), max(-lim, levels[j] - 0.25 * lim)}
            options.discard(levels[j])
            for value in sorted(options):
                trial = levels.copy()
                trial[j] = value
                c, _ = _rollout(plant, index, _controls(u, trial, per, lim, du), track, fc, reel)
                rollouts += 1
                if c < best:
                    best, levels = c, trial
        use_law = law_cost <= best
        segments += 1
        law_segments += use_law
        planned = _controls(u, levels, per, lim, du)
        for i in range(per):
            if k >= steps or plant.status != "running":
                break
            u_law = law.command(plant, k)  # every sample, so the law's tracker stays current
            uk = u_law if use_law else float(planned[i])
            law.follow(uk)
            plant.set_controls(steering=uk, reel_speed=None if reel is None else reel(plant.time))
            plant.step(DT)
            u = uk
            k += 1
            index, d = track.step(index, _unit(plant.sample().position))
            t_s.append(k * DT)
            err.append(d)
            steer.append(u)
        levels = np.append(levels[1:], levels[-1])
    return {"seed": seed, "status": plant.status, "status_time": plant.status_time,
            "tether_length_end_m": plant.sample().tether_length, "t": np.array(t_s), "cross_track": np.array(err),
            "u": np.array(steer), "rollouts": rollouts, "law_segment_fraction": law_segments / max(segments, 1),
            "wall_s": time.perf_counter() - t0, "limit": lim}


def fly_adaptive(seed: int, duration: float, experiment: str = "turbulence",
                 steering_limit: float | None = None) -> dict:
    from kite_sim.runner import ClosedLoop, SimulationConfig

    cl = ClosedLoop(SimulationConfig.from_dict(experiment_config(experiment, seed, duration, steering_limit)))
    cl.run()
    s = cl.summary()
    track = CrossTrack(cl.controller.reference)
    gam = np.array([_unit(r) for r in cl.record.truth_position])
    index = track.start(gam[0])
    err = []
    for g in gam:
        index, d = track.step(index, g)
        err.append(d)
    stamps = np.array(cl.record.stamp_ns) * 1e-9
    paired = tracking_errors(np.array(cl.record.gamma), np.array(cl.record.reference))
    return {"seed": seed, "status": s["status"], "settle_s": s.get("settle_s"),
            "mean_tracking_error": s.get("mean_tracking_error"), "stamps": stamps, "paired": paired,
            "t": np.array(cl.record.truth_time), "cross_track": np.array(err)}


def _job(args):
    kind, seed, duration, horizon, segment, forecast, experiment, limit = args
    if kind == "oracle":
        return fly_oracle(seed, duration, horizon, segment, forecast, experiment, limit)
    return fly_adaptive(seed, duration, experiment, limit)


def _window_mean(run: dict, settle: float) -> float | None:
    w = run["t"] >= settle - 1e-9
    return float(np.mean(run["cross_track"][w])) if w.any() else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--experiment", choices=("turbulence", "reel"), default="turbulence",
                    help="σ = 1.2, δ = 1 (window from the adaptive run's settle_s), or calm reel-out at 2 m/s "
                         "from t = 30 s (window from 30 s, as acceptance.py reel)")
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="default 1-10 (turbulence), 0 (reel)")
    ap.add_argument("--duration", type=float, default=None, help="default 120 s (turbulence), 90 s (reel)")
    ap.add_argument("--horizon", type=float, default=6.0, help="planning horizon [s]")
    ap.add_argument("--segment", type=float, default=0.5, help="length of one plan level, and re-planning period [s]")
    ap.add_argument("--forecast", choices=FORECASTS, default="exact",
                    help="the planner's gusts: the real future ones (clairvoyant), their conditional mean "
                         "g0·e^(−δτ) from the gust now (causal), or none")
    ap.add_argument("--steering-limit", type=float, default=None,
                    help="diagnostic: replace the thesis' 0.015 rad for both the planner and the adaptive law")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None,
                    help="default docs/results/oracle_bound_<forecast>.json, oracle_bound_reel.json")
    a = ap.parse_args(argv)
    reel = a.experiment == "reel"
    a.seeds = a.seeds or ([0] if reel else list(range(1, 11)))
    a.duration = a.duration or (REEL_START + 60.0 if reel else 120.0)
    name = "oracle_bound_reel" if reel else f"oracle_bound_{a.forecast}"
    if a.steering_limit is not None:
        name += f"_limit_{a.steering_limit:g}"
    a.out = a.out or RES / f"{name}.json"
    common = (a.duration, a.horizon, a.segment, a.forecast, a.experiment, a.steering_limit)
    jobs = [("oracle", s, *common) for s in a.seeds] + [("adaptive", s, *common) for s in a.seeds]
    t0 = time.perf_counter()
    with process_pool(a.workers) as pool:
        results = pool.map(_job, jobs, chunksize=1)
    oracle = {r["seed"]: r for r in results[: len(a.seeds)]}
    adaptive = {r["seed"]: r for r in results[len(a.seeds):]}
    rows = []
    for s in a.seeds:
        ad, orc = adaptive[s], oracle[s]
        start = REEL_START if reel else (ad["settle_s"] if ad["settle_s"] is not None else 30.0)
        end = float(orc["t"][-1])  # the planner's run may end early (crash)
        w = orc["t"] >= start - 1e-9
        aw = ad["stamps"] >= start - 1e-9
        same = (ad["t"] >= start - 1e-9) & (ad["t"] <= end + 1e-9)
        rows.append({
            "seed": s, "window_start_s": start, "window_from_settle": not reel and ad["settle_s"] is not None,
            "adaptive_status": ad["status"],
            # the law's J: (5.2) as the run summary gives it (σ = 1.2), or the plain mean of the
            # paired errors over the reeling window as acceptance.py reel reports it
            "adaptive_J": (float(np.mean(ad["paired"][aw])) if aw.any() else None) if reel
            else ad["mean_tracking_error"],
            "adaptive_cross_track_J": _window_mean(ad, start),
            "adaptive_cross_track_J_planner_window": float(np.mean(ad["cross_track"][same])) if same.any() else None,
            "planner_window_end_s": end,
            "oracle_status": "completed" if orc["status"] == "running" else orc["status"],
            "oracle_status_time": orc["status_time"], "oracle_tether_length_end_m": orc["tether_length_end_m"],
            "oracle_cross_track_J": _window_mean(orc, start),
            "oracle_max_cross_track": float(np.max(orc["cross_track"][w])) if w.any() else None,
            "oracle_at_limit_fraction": float(np.mean(np.abs(orc["u"][w]) >= orc["limit"] - 1e-12)) if w.any() else None,
            "oracle_law_segment_fraction": orc["law_segment_fraction"],
            "oracle_rollouts": orc["rollouts"], "oracle_wall_s": round(orc["wall_s"], 1),
        })
        print(json.dumps(rows[-1]), flush=True)

    def mean(key):
        vals = [r[key] for r in rows if r[key] is not None and np.isfinite(r[key])]
        return float(np.mean(vals)) if vals else None

    out = {"experiment": f"oracle_bound_{a.experiment}", "duration_s": a.duration, "seeds": a.seeds,
           "forecast": a.forecast, "horizon_s": a.horizon, "segment_s": a.segment,
           "steering_limit": a.steering_limit if a.steering_limit is not None else 0.015,
           "mean_adaptive_J": mean("adaptive_J"), "mean_adaptive_cross_track_J": mean("adaptive_cross_track_J"),
           "mean_oracle_cross_track_J": mean("oracle_cross_track_J"),
           "oracle_completed": sum(r["oracle_status"] == "completed" for r in rows),
           "wall_s": round(time.perf_counter() - t0, 1), "rows": rows}
    if not reel:
        out.update(sigma=1.2, correlation_rate=1.0)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: v for k, v in out.items() if k != "rows"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
