"""The recorder's sim-time log times survive a malformed /clock (pure: no ROS graph)."""

from __future__ import annotations

import array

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
    rec._clock_src, rec._clock_sim, rec._clock_trimmed = array.array("q"), array.array("q"), False  # as Recorder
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


def test_the_clock_history_is_trimmed_by_half_and_later_log_times_stay_exact(monkeypatch):
    """Past _CLOCK_HISTORY entries the oldest half goes (the histories are int64 arrays, so
    bounded in memory); a message published before the oldest kept /clock takes the oldest kept."""
    from kite_sim.nodes import recorder

    monkeypatch.setattr(recorder, "_CLOCK_HISTORY", 10)
    rec = bare_recorder()
    for k in range(1, 12):
        rec._add_clock((cv.cdr_clock(k * 1_000_000_000), {"source_timestamp": 100 * k}))
    assert list(rec._clock_src) == [100 * k for k in range(6, 12)] and rec._clock_trimmed
    assert rec._log_time({"source_timestamp": 750}) == 7_000_000_000
    assert rec._log_time({"source_timestamp": 150}) == 6_000_000_000  # before the oldest kept
    rec._add_clock((cv.cdr_clock(12_000_000_000), {"source_timestamp": 2**63}))  # beyond int64: refused, counted
    assert (rec.errors, rec.bad_clocks) == (1, 1) and len(rec._clock_src) == len(rec._clock_sim) == 6
