"""The controller watchdog's sim-time rule (kite_msgs_py.watchdog), and the in-process runner
flying it: commands at the instants the rule fixes, counted by hand from the release times."""

from __future__ import annotations

import numpy as np
import pytest

from kite_msgs_py.bag import read_messages
from kite_msgs_py.cdr import float64_from_cdr
from kite_msgs_py.watchdog import LockstepWatchdog, stale_commands_over, watchdog_period_s
from kite_sim.cli.analyze import analyze
from kite_sim.rundir import run_to_directory
from kite_sim.runner import ClosedLoop, RunSettings, SimulationConfig
from kite_sim.sensors import SensorConfig

MS = 1_000_000


def test_period_is_half_a_sample_interval_and_at_most_a_quarter_of_the_timeout():
    assert watchdog_period_s(10.0, 0.5) == 0.05
    assert watchdog_period_s(10.0, 0.12) == 0.03
    assert watchdog_period_s(2.0, 10.0) == 0.25


def test_rule_before_a_set_past_the_timeout_and_at_most_once_per_period():
    wd = LockstepWatchdog(300 * MS, 50 * MS)
    assert not wd.due(10_000 * MS)  # nothing answered yet: nothing to hold
    wd.used(1_000 * MS)
    # (instant [ms], due): the timeout itself is not past it; then one per 50 ms at most
    for t, due in ((1_100, False), (1_300, False), (1_301, True), (1_340, False), (1_351, True), (1_351, False),
                   (1_500, True), (1_540, False)):
        assert wd.due(t * MS) is due, t
    wd.used(1_540 * MS)  # a set: no command until the next gap
    assert not wd.due(1_800 * MS) and not wd.stale(1_840 * MS)
    assert wd.due(1_841 * MS)
    wd.restart()
    assert not wd.stale(10_000 * MS) and not wd.due(10_000 * MS)
    with pytest.raises(ValueError, match="period_ns = 0"):
        LockstepWatchdog(300 * MS, 0)


def test_a_limit_ends_the_stale_commands_until_a_set_comes():
    """stale_command_limit: a command at most while the wait is within the timeout plus the
    limit (300 + 200 ms here); past it none, however long the gap, until a set is answered."""
    wd = LockstepWatchdog(300 * MS, 50 * MS, 200 * MS)
    wd.used(1_000 * MS)
    # (instant [ms], due): 1500 is within the limit but inside the period; 1501 is past it
    for t, due in ((1_301, True), (1_351, True), (1_401, True), (1_451, True), (1_500, False), (1_501, False),
                   (1_560, False), (9_000, False)):
        assert wd.due(t * MS) is due, t
    assert wd.stale(1_501 * MS) and not wd.over(1_500 * MS) and wd.over(1_501 * MS)
    wd.used(9_000 * MS)  # the data are back: the next gap is held again
    assert not wd.over(9_000 * MS) and wd.due(9_301 * MS)
    unlimited = LockstepWatchdog(300 * MS, 50 * MS)
    unlimited.used(0)
    assert unlimited.due(3_600_000 * MS) and not unlimited.over(3_600_000 * MS)
    assert not stale_commands_over(10**15, 300 * MS, 0) and stale_commands_over(501 * MS, 300 * MS, 200 * MS)
    with pytest.raises(ValueError, match="limit_ns = -1 must be >= 0"):
        LockstepWatchdog(300 * MS, 50 * MS, -1)


@pytest.mark.parametrize("latency, limit", [(0.0, 0.0), (0.05, 0.0), (0.0, 0.3)])
def test_inprocess_watchdog_commands_fall_where_the_rule_puts_them(tmp_path, latency, limit):
    """70 % of the samples lost: each gap longer than measurement_timeout (0.5 s) gives one
    command at every instant more than 0.5 s after the last release, at most one per 50 ms,
    before that instant's set, and with a stale_command_limit none more than 0.5 s + the limit
    after it; each logged on /kite/steering at its instant. The instants are the samples
    (every 0.1 s) and, with latency, the releases (0.05 s after the samples kept)."""
    cfg = SimulationConfig(settings=RunSettings(duration=12.0, seed=2),
                           controller={"on_stale": "neutral", "stale_command_limit": limit}).replace(
        sensors=SensorConfig(dropout_probability=0.7, latency=latency, seed=2))
    summary = run_to_directory(cfg, tmp_path / "run", plots=False)
    loop: ClosedLoop = summary.pop("_loop")
    releases = [int(r) for r in loop.record.release_ns]
    released = set(releases)
    instants = sorted({*range(0, 12_000 * MS + 1, 100 * MS), *released})  # samples, releases
    expected = []
    last, sent = None, None
    for t in instants:
        within = limit == 0.0 or t - last <= (500 + round(limit * 1e3)) * MS if last is not None else False
        if last is not None and t - last > 500 * MS and within and (sent is None or t >= sent + 50 * MS):
            expected.append(t)
            sent = t
        if t in released:
            last = t
    assert len(expected) >= 10
    assert summary["stale_commands"] == len(expected)
    if limit:  # (the gaps past the limit are there, and kept their commands short)
        assert any(b - a > 800 * MS for a, b in zip(releases, releases[1:]))
    gaps = sum(1 for a, b in zip(releases, releases[1:] + [12_000 * MS]) if b - a > 500 * MS
               and any(a < t <= b for t in expected))
    assert summary["stale_events"] == gaps
    # the bag alone gives both counts (a kite-fly run: its config beside the bag)
    again = analyze(tmp_path / "run")
    assert (again["stale_events"], again["stale_commands"]) == (gaps, len(expected))
    steering = [(m.log_time_ns, float64_from_cdr(m.data)) for m in read_messages(tmp_path / "run" / "bag",
                                                                                   ["/kite/steering"])]
    watchdog = sorted(set(t for t, _ in steering) - released)
    # every answer is logged at its release; the watchdog's commands at the rule's instants
    # (those at a release instant go out before that answer, so they are counted by position)
    assert len(steering) == len(releases) + len(expected)
    assert set(watchdog) <= set(expected)
    logged = [t for t, _ in steering]
    for t in expected:
        assert t in logged, t
        if t in released:  # the command before the answer at the same instant
            assert logged.count(t) == 2
    # on_stale = neutral: within a gap the commands move to 0, never past it
    values = dict(steering)
    for a, b in zip(expected, expected[1:]):
        if b - a <= 100 * MS and a not in released and b not in released:
            assert abs(values[b]) <= abs(values[a]) and np.sign(values[b]) in (0.0, np.sign(values[a]))


def test_a_first_set_later_than_the_timeout_is_one_stale_event_without_a_command(tmp_path):
    """As kite-controller reports it: waiting for the first set longer than the timeout (from
    t = 0) is a stale event, but there is nothing to hold yet, so no command goes out; the bag
    shows it by the first set's release, 0.7 s > 0.5 s."""
    cfg = SimulationConfig(settings=RunSettings(duration=3.0)).replace(sensors=SensorConfig(latency=0.7))
    summary = run_to_directory(cfg, tmp_path / "run", plots=False)
    summary.pop("_loop")
    assert (summary["stale_events"], summary["stale_commands"]) == (1, 0)
    again = analyze(tmp_path / "run")
    assert (again["stale_events"], again["stale_commands"]) == (1, 0)


def test_rewind_restarts_the_wait_from_the_new_time():
    wd = LockstepWatchdog(300 * MS, 50 * MS)
    wd.used(5_000 * MS)
    assert wd.due(5_400 * MS)
    wd.rewind(1_000 * MS)  # the clock jumped back 4.4 s
    assert not wd.due(1_300 * MS) and wd.due(1_301 * MS)
    fresh = LockstepWatchdog(300 * MS, 50 * MS)
    fresh.rewind(1_000 * MS)  # nothing answered: still nothing to hold
    assert not fresh.due(10_000 * MS)


def test_the_bag_pairs_each_answer_with_its_command_not_the_watchdog_s(tmp_path):
    """Through gaps, a record rebuilt from the bag (kite-analyze, the ROS summary) equals the
    run's own. At a gap's end the watchdog's command is logged at the same time as the answer,
    before it, and the bag pairs each set with the last commands of its time (the answer
    re-acquiring after the gap holds the same value, so this cannot tell the order apart; it
    asserts the round trip)."""
    from kite_sim.bagrun import record_from_bag

    cfg = SimulationConfig(settings=RunSettings(duration=12.0, seed=2), controller={"on_stale": "neutral"}).replace(
        sensors=SensorConfig(dropout_probability=0.7, seed=2))
    summary = run_to_directory(cfg, tmp_path / "run", plots=False)
    loop: ClosedLoop = summary.pop("_loop")
    rebuilt = record_from_bag(tmp_path / "run" / "bag")
    assert summary["stale_commands"] > 0
    assert rebuilt.stamp_ns == loop.record.stamp_ns
    assert rebuilt.steering == loop.record.steering


def test_a_kite_fly_bag_counts_the_watchdog_s_commands_exactly(tmp_path):
    """With the run's config (a kite-fly run: the controller is the only steering source), the
    bag's summary counts the commands that answer no set: the run's stale_commands. Without it
    (any bag, e.g. a hardware flight handed over to a pilot) it does not guess from the bag."""
    from kite_sim.bagrun import summary_from_bag

    cfg = SimulationConfig(settings=RunSettings(duration=12.0, seed=2)).replace(
        sensors=SensorConfig(dropout_probability=0.7, seed=2))
    summary = run_to_directory(cfg, tmp_path / "run", plots=False)
    summary.pop("_loop")
    with_config, _ = summary_from_bag(tmp_path / "run" / "bag", cfg)
    assert with_config["stale_commands"] == summary["stale_commands"] > 0
    bare, _ = summary_from_bag(tmp_path / "run" / "bag")
    assert "stale_commands" not in bare  # an in-process bag has no controller diagnostics either
