#!/usr/bin/env python
"""How wide should kite-nav-adapter's ``angular_acceleration_window`` be?

An INS mounted ``sensor_offset`` away from the kite's point sees the point accelerate by
R(ω × (ω × o) + ω̇ × o) relative to itself. No IMU measures ω̇; the adapter fits it as the
slope of the body rates within the window (docs/controller_node.md, "Flying on an INS").
A wide window averages the gyro's noise away but waits half its width for the rates after
each stamp and smooths a fast-changing turn; a narrow one differentiates the noise. This
script measures the trade on the adapter itself (its public API, no ROS):

* the sensor turns about its z axis at ω_z(t) = 0.8 sin(2πt/5 s) rad/s (up to 1.0 rad/s²,
  a kite's turn entry), with the kite's point 4 m along its x axis;
* the IMU reports at 200 Hz with white noise of σ rad/s per sample on each axis;
* one set per 0.1 s over 28 s; the error is the set's acceleration against the kite point's
  true one, R(ω × (ω × o) + ω̇ × o) with the noise-free ω and ω̇.

Window 0 is the adapter's default (the ω̇ term left out). Each σ row uses the same noise draw
(seed 1) for every window.

    .venv/bin/python scripts/lever_arm_window.py       # writes docs/results/lever_arm_window.json
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from kite_msgs_py.navigation import ImuSample, NavAdapterConfig, NavigationAdapter, Odometry

RES = Path(__file__).resolve().parent.parent / "docs" / "results"

PERIOD = 5.0  # [s] of the turn rate's sine
AMPLITUDE = 0.8  # [rad/s]
LEVER = np.array([4.0, 0.0, 0.0])  # [m], sensor body frame
IMU_RATE = 200.0  # [Hz]
DURATION = 30.0  # [s]
T0_NS = 1_000_000_000_000
WINDOWS = (0.0, 0.02, 0.05, 0.1, 0.2, 0.4)  # [s]
NOISES = (0.002, 0.01, 0.05)  # [rad/s] per sample: a MEMS gyro, a worse one, a vibrating pod


def omega(t: float) -> np.ndarray:
    return np.array([0.0, 0.0, AMPLITUDE * math.sin(2.0 * math.pi * t / PERIOD)])


def omega_dot(t: float) -> np.ndarray:
    return np.array([0.0, 0.0, AMPLITUDE * 2.0 * math.pi / PERIOD * math.cos(2.0 * math.pi * t / PERIOD)])


def errors(window: float, noise: float, seed: int = 1) -> np.ndarray:
    """|set acceleration − true kite-point acceleration| [m/s²] of every set made."""
    cfg = NavAdapterConfig(angular_acceleration_window=window, sensor_offset=tuple(LEVER),
                           wind_source="parameter", wind_speed=6.0)
    adapter = NavigationAdapter(cfg)
    rng = np.random.default_rng(seed)
    level, at_rest = (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0)
    gravity_only = (0.0, 0.0, cfg.gravity)  # the sensor itself does not accelerate
    n = int(DURATION * IMU_RATE)
    truth, sets = {}, []
    for k in range(n):
        t = k / IMU_RATE
        stamp = T0_NS + round(t * 1e9)
        sets += adapter.add_imu(ImuSample(stamp, omega(t) + rng.normal(0.0, noise, 3), gravity_only))
        if k % 20 == 0 and 1.0 <= t <= DURATION - 1.0:  # a 10-Hz solution, its IMU sample just in
            w = omega(t)
            truth[stamp] = np.cross(w, np.cross(w, LEVER)) + np.cross(omega_dot(t), LEVER)
            sets += adapter.add_odometry(Odometry(stamp, "map", (100.0, 0.0, 100.0), level, at_rest))
    assert adapter.counters["no_imu"] == 0 and len(sets) == len(truth), adapter.counters
    return np.array([np.linalg.norm(m.acceleration - truth[m.stamp_ns]) for m in sets])


def main() -> int:
    rows = []
    for noise in NOISES:
        for window in WINDOWS:
            e = errors(window, noise)
            rows.append({"gyro_noise_rad_s": noise, "window_s": window, "delay_s": window / 2,
                         "rms_m_s2": float(np.sqrt(np.mean(e * e))), "max_m_s2": float(e.max()), "sets": int(e.size)})
            print(f"σ {noise:5.3f} rad/s  window {window:4.2f} s (delay {window / 2:4.2f} s): "
                  f"rms {rows[-1]['rms_m_s2']:6.3f}  max {rows[-1]['max_m_s2']:6.3f} m/s²")
    RES.mkdir(parents=True, exist_ok=True)
    (RES / "lever_arm_window.json").write_text(json.dumps(
        {"turn": f"omega_z = {AMPLITUDE} sin(2 pi t / {PERIOD} s) rad/s", "lever_m": LEVER.tolist(),
         "imu_rate_hz": IMU_RATE, "rows": rows}, indent=1) + "\n")
    print(json.dumps({"rows": len(rows)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
