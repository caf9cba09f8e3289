"""kite-nav-adapter's cost per measurement set, ROS-free (kite_msgs_py.navigation).

A hardware INS may report its IMU at 200 Hz to 5 kHz. This feeds the adapter 4 s of a
200-Hz odometry stream (every solution a set, ``rate`` 0) and an IMU at each of the rates
below, with and without the lever arm's ω̇ window (0.1 s), and reports the wall time per set
made. Every input call is included (the IMU samples are most of them at high rates).

Run:  .venv/bin/python benchmarks/nav_adapter.py
The last line of output is one JSON object: ``ms_per_set`` by IMU rate and window.
"""

from __future__ import annotations

import json
import time

from _machine import machine

from kite_msgs_py.navigation import ImuSample, NavAdapterConfig, NavigationAdapter, Odometry

T0_NS = 10**12
SECONDS = 4
ODOMETRY_PERIOD_MS = 5
IMU_RATES_HZ = (200, 1000, 5000)
WINDOWS_S = (0.0, 0.1)


def per_set_ms(imu_hz: int, window: float) -> tuple[float, int]:
    cfg = NavAdapterConfig(angular_acceleration_window=window, rate=0.0, wind_source="parameter", wind_speed=6.0)
    adapter = NavigationAdapter(cfg)
    level, speed = (0.0, 0.0, 0.0, 1.0), (0.0, 20.0, 0.0)
    sets, odometry_ms = 0, 0
    start = time.perf_counter()
    for k in range(SECONDS * imu_hz):
        stamp = T0_NS + k * 1_000_000_000 // imu_hz
        sets += len(adapter.add_imu(ImuSample(stamp, (0.0, 0.0, 0.3), (0.0, 0.0, 9.81))))
        while T0_NS + odometry_ms * 1_000_000 <= stamp and odometry_ms < SECONDS * 1000:
            sets += len(adapter.add_odometry(Odometry(T0_NS + odometry_ms * 1_000_000, "map", (100.0, 0.0, 100.0),
                                                      level, speed)))
            odometry_ms += ODOMETRY_PERIOD_MS
    return (time.perf_counter() - start) / max(sets, 1) * 1e3, sets


def main() -> int:
    out: dict[str, dict[str, float]] = {}
    for imu_hz in IMU_RATES_HZ:
        for window in WINDOWS_S:
            ms, sets = per_set_ms(imu_hz, window)
            out.setdefault(f"imu_{imu_hz}_hz", {})[f"window_{window:g}_s"] = round(ms, 4)
            print(f"IMU {imu_hz:5d} Hz, window {window:g} s: {sets} sets, {ms:.3f} ms per set")
    print(json.dumps({"ms_per_set": out, "odometry_hz": 1000 // ODOMETRY_PERIOD_MS, "machine": machine()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
