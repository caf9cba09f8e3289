#!/usr/bin/env python
"""Exploratory: can a winch that follows the tether tension reel out at a third of the wind speed?

Fig 5.3 of the thesis shows tracking while the tether reels out at v_w/3 = 2 m/s; on this
plant a constant 2 m/s loses the figure eight (docs/results.md, reel-out). The thesis' own
open problem (§6.2) is a winch controller "targeting an appropriate line force". This probe
flies the in-process loop (calm air, adaptive law, defaults) for 150 s with the winch taking
over at t = 30 s (after the first figure eight) and compares:

* ``constant V``: reel speed V from t = 30 s;
* ``tension T_LO T_HI V_MAX``: reel speed V_MAX · clip((T − T_LO)/(T_HI − T_LO), 0, 1) from
  the ground force T [N] at each 10 Hz sample — it pays out line when the kite pulls hard
  and stops when it slows (the lobe tops, where constant reel-out stalls it). This is the
  runner's ``simulation.winch: tension`` (``kite_sim.runner.Winch``; ``--winch tension``),
  flown with reel_speed = V_MAX from reel_start = 30 s;
* ``phase V A B``: reel speed V except while the lap phase (s_c/L mod 1, the controller's
  corrected path length of the last answered sample) is in [A, B) or [A + ½, B + ½), where
  it stops — the winch pauses through the turns where the steering saturates (s/L ≈
  0.27–0.4 and 0.77–0.9 in calm air), so the kite turns at full speed, and reels faster
  elsewhere.

All winches accelerate at most 2 m/s² (0.2 m/s per sample). The constant and phase winches
are not features of the runner: the probe sets the plant's reel speed after each sample
instant of ``ClosedLoop``.

    .venv/bin/python scripts/reel_winch_probe.py          # writes docs/results/reel_winch_probe.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from acceptance import RES, _config  # noqa: E402

from kite_sim.analysis import tracking_errors  # noqa: E402
from kite_sim.pool import process_pool  # noqa: E402

START_S = 30.0
DURATION_S = 150.0
ACCEL_STEP = 0.2  # m/s per 0.1-s sample: 2 m/s²
CASES = [
    ("constant", 0.6), ("constant", 0.9), ("constant", 1.0), ("constant", 2.0),
    ("tension", 2000.0, 3000.0, 3.0), ("tension", 1500.0, 3500.0, 4.0), ("tension", 1000.0, 3000.0, 4.0),
    ("phase", 1.5, 0.25, 0.5), ("phase", 2.7, 0.2, 0.42), ("phase", 2.0, 0.2, 0.42),
]
LAP = 4.0 / 3.0  # L of (5.1)


def fly(case: tuple) -> dict:
    from kite_sim.runner import ClosedLoop, SimulationConfig

    config = _config(duration=DURATION_S)
    if case[0] == "tension":  # the runner's own tension winch (simulation.winch), as a user would fly it
        lo, hi, vmax = case[1:]
        config["simulation"].update(reel_speed=vmax, reel_start=START_S, winch="tension", winch_force_low=lo,
                                    winch_force_high=hi, winch_max_acceleration=ACCEL_STEP * 10.0)
    cl = ClosedLoop(SimulationConfig.from_dict(config))
    handle = cl._handle_instant
    state = {"v": 0.0}
    log = []

    def instant() -> None:
        handle()
        t = cl.now_ns * 1e-9
        if t < START_S - 1e-9 or cl.now_ns % 100_000_000:
            return
        s = cl.plant.sample()
        tension = float(np.linalg.norm(s.ground_force))
        if case[0] == "tension":  # flown by the runner; only logged here
            log.append((t, tension, float(np.linalg.norm(s.apparent_wind)), cl.plant.reel_speed))
            return
        if case[0] == "constant":
            want = case[1]
        elif case[0] == "phase":
            v_high, a, b = case[1:]
            s_c = next((x["corrected_path_length"] for x in reversed(cl.record.tracking)
                        if np.isfinite(x.get("corrected_path_length", np.nan))), 0.0)
            phase = (s_c / LAP) % 1.0
            want = 0.0 if any(lo <= phase < hi for lo, hi in ((a, b), (a + 0.5, b + 0.5))) else v_high
        v = state["v"] + max(-ACCEL_STEP, min(ACCEL_STEP, want - state["v"]))
        state["v"] = v
        # the runner holds its own reel speed (0 here) at each instant; this overrides it for the step
        cl.plant.set_controls(reel_speed=v)
        log.append((t, tension, float(np.linalg.norm(s.apparent_wind)), v))

    cl._handle_instant = instant
    cl.run()
    summary = cl.summary()
    rec = cl.record
    t = np.array(rec.stamp_ns) * 1e-9
    err = tracking_errors(rec.gamma, rec.reference)
    win = t >= START_S
    a = np.array(log) if log else np.zeros((1, 4))
    return {"case": list(case), "status": summary["status"], "end_s": round(summary["duration_s"], 1),
            "J_reeling": float(err[win].mean()), "max_error_reeling": float(err[win].max()),
            "mean_reel_speed": float(a[:, 3].mean()), "tether_end_m": float(rec.tether_length[-1]),
            "tension_min_N": float(a[:, 1].min()), "airspeed_min": float(a[:, 2].min())}


def main() -> int:
    with process_pool(2, maxtasksperchild=1) as pool:
        rows = pool.map(fly, CASES)
    for r in rows:
        print(json.dumps(r))
    RES.mkdir(parents=True, exist_ok=True)
    (RES / "reel_winch_probe.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
