#!/usr/bin/env python
"""Cost of a reference move in flight (thesis §6.2; ``TrackingController.move_reference``).

    .venv/bin/python benchmarks/reference_move.py

While a move carries the figure eight, every tracked sample rebuilds the curve's tables at its
new start (``FigureEight.moved``: a Gauss–Legendre quadrature of v(s), no ODE solve). This times
that rebuild against a fresh ``FigureEight(azimuth, elevation)``, and the adaptive law's step
on the in-process closed loop (thesis defaults, calm) without a move and while an azimuth or an
elevation move is under way.
Last line: one JSON object.
"""

from __future__ import annotations

import json
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402


def _median_us(fn, repeats: int) -> float:
    times = []
    for k in range(repeats):
        t0 = time.perf_counter()
        fn(k)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6


def _step_us(move: dict | None) -> tuple[float, float]:
    """Median and p99 wall time of the law's update over 20 s of flight from t = 60 s, with or
    without a move (``move``: move_reference's arguments) under way the whole time."""
    from kite_sim.runner import ClosedLoop, SimulationConfig

    cl = ClosedLoop(SimulationConfig.from_dict({"simulation": {"duration": 80.0}}))
    cl.advance_to(60_000_000_000)
    if move:
        cl.controller.move_reference(**move)
    n0 = len(cl.controller_wall_s)
    cl.run()
    assert not move or cl.controller.reference_moving
    times = sorted(cl.controller_wall_s[n0:])
    return statistics.median(times) * 1e6, times[int(0.99 * (len(times) - 1))] * 1e6


def main() -> int:
    from kite_controller.reference import FigureEight

    ref = FigureEight()
    moved_us = _median_us(lambda k: ref.moved(0.001 * k, math.radians(30.0) - 0.001 * k), 200)
    built_us = _median_us(lambda k: FigureEight(0.001 * k, math.radians(30.0) - 0.001 * (k + 1)), 5)
    azimuth_us = _median_us(lambda k: ref.moved(0.001 * k, ref.elevation), 200)
    still, still_p99 = _step_us(None)
    # at the default 0.01 rad/s: 0.3 rad of azimuth (0.26 on the sphere) and 0.25 rad of elevation outlast 20 s
    moving, moving_p99 = _step_us({"azimuth": 0.3})
    rising, rising_p99 = _step_us({"elevation": math.radians(30.0) + 0.25})
    result = {"benchmark": "reference_move", "moved_us": moved_us, "moved_azimuth_only_us": azimuth_us,
              "constructor_us": built_us, "controller_step_us": still, "controller_step_us_p99": still_p99,
              "controller_step_moving_us": moving, "controller_step_moving_us_p99": moving_p99,
              "controller_step_moving_elevation_us": rising, "controller_step_moving_elevation_us_p99": rising_p99,
              **machine()}
    print(f"FigureEight.moved {moved_us:.0f} µs ({azimuth_us:.0f} µs azimuth only; constructor {built_us / 1e3:.0f} ms); "
          f"law step {still:.0f} µs, {moving:.0f} µs while the azimuth moves, {rising:.0f} µs while the elevation does")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
