"""The recorder's sim-time log times survive a malformed /clock (pure: no ROS graph)."""

from __future__ import annotations

import types

import pytest

pytest.importorskip("rclpy")

from kite_msgs_py import conversions as cv  # noqa: E402
from kite_sim.nodes.recorder import Recorder  # noqa: E402


class _Log:
    def error(self, *args, **kwargs):
        pass


def bare_recorder() -> Recorder:
    rec = Recorder.__new__(Recorder)  # only the clock bookkeeping, no node or bag
    rec.config = types.SimpleNamespace(sim_time=True)
    rec.node = types.SimpleNamespace(get_logger=lambda: _Log())
    rec._clock_src, rec._clock_sim, rec._clock_trimmed = [], [], False
    rec.errors = rec.bad_clocks = 0
    rec._drain_clock = lambda: None
    return rec


def test_malformed_clock_is_counted_and_later_log_times_stay_exact():
    rec = bare_recorder()
    rec._add_clock((cv.cdr_clock(1_000_000_000), {"source_timestamp": 100}))
    rec._add_clock((b"\x00\x01\x00\x00", {"source_timestamp": 200}))  # 4 bytes: no stamp in it
    rec._add_clock((cv.cdr_clock(3_000_000_000), {"source_timestamp": 300}))
    assert (rec.errors, rec.bad_clocks) == (1, 1)
    assert len(rec._clock_src) == len(rec._clock_sim) == 2
    # a message published after the first /clock and before the third is logged at the first
    assert rec._log_time({"source_timestamp": 250}) == 1_000_000_000
    assert rec._log_time({"source_timestamp": 350}) == 3_000_000_000
