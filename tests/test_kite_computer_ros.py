"""The kite's computer in the ROS graph (kite-fly --transport ros --realtime [--wall-clock]
--fallback ... --link-outage ...): kite-plant flies kite-actuator-bridge's output, and
``kite-controller --role fallback`` stands by beside it, the nodes ``onboard.launch.py``
starts on a kite; kite-clock-bridge, between the graph and the ground controller on the wall
clock, is the link an outage cuts. The in-process loop (tests/test_fallback.py) is the
reference: the same figures to within what the wall clock moves (the bridge's takeover comes
on its steady clock, to within its 50-ms poll, not at a sim-time instant).

Calm air, the link lost from 12 s to 22 s of sim time: the sets released then (10 Hz) are
exactly 100; the bridge takes over ~1 s after the ground's last command and hands the kite
back 2 s after the ground's commands are back; with no fallback the fail-safe's neutral
crashes the kite at 23.2 s, in-process and on ROS."""

from __future__ import annotations

import collections
import json

import numpy as np
import pytest

from kite_msgs_py import topics
from kite_msgs_py.bag import read_messages
from kite_msgs_py.cdr import float64_from_cdr

from test_ros_stack import assert_same_values, decoded, inprocess, run_kite_fly

pytestmark = pytest.mark.ros

OUTAGE = ("--link-outage", "12:22")


def _messages(bag, topic: str):
    return list(read_messages(bag, [topics.absolute(topic)]))


def _realtime(out, *opts: str) -> dict:
    """A --realtime flight, flown again (at most twice) when the machine did not keep the wall
    clock (an instant begun late: the other test worker's numpy, CI), as the wall-clock test
    of tests/test_ros_stack.py does; a graph that is slow every time still fails."""
    import shutil

    for attempt in range(3):
        if attempt:
            shutil.rmtree(out)
        ros = run_kite_fly(out, *opts, "--realtime")
        if not (ros.get("realtime_late_instants") or ros.get("answer_timeouts") or ros.get("late_answers")):
            break
    return ros


def _by_log_time(bag, topic: str) -> dict[int, float]:
    """{log time [ns]: value} of a topic of one double (Float64, or Float64MultiArray of one)."""
    return {m.log_time_ns: float(np.frombuffer(m.data[-8:], "<f8")[0]) for m in _messages(bag, topic)}


def test_a_fallback_in_standby_on_the_ros_graph_flies_the_inprocess_numbers(tmp_path):
    """--realtime --fallback pi, no outage: the ground controller flies, every command passes
    kite-actuator-bridge (here std_msgs/Float64 at 0.1 − 2u, which the plant inverts) and the
    fallback's are taken, not sent; the run is the in-process one in value, its actuator
    commands the map of its commands, exactly."""
    run_file = tmp_path / "run.yaml"
    run_file.write_text("bridge: {message: float64, scale: -2.0, offset: 0.1}\n")
    opts = ("--duration", "4", "--fallback", "pi", "--config", str(run_file))
    ref = inprocess(tmp_path / "inprocess", *opts)
    ros = _realtime(tmp_path / "ros", *opts)
    assert ros["status"] == "completed", ros.get("status_reason")
    assert ros["answer_timeouts"] == 0 and ros["unsolicited_commands"] == 0
    # (the plant's (0.1 − 2u − 0.1)/−2 is u to within an ulp, ~1e-18 rad, which 4 s of flight
    # grow to ~1e-9 relative: equal to 1e-7, not bit for bit; the identity map flies bit for bit)
    assert_same_values(decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag"), rtol=1e-7)
    counters = ros["bridge_counters"]
    # a set at each 0.1 s from 0 to 4 s inclusive
    assert counters["forwarded"] == counters["received"] == ref["bridge_counters"]["forwarded"] == 41
    assert counters["fallback_received"] == 41 and counters["fallback_forwarded"] == counters["timeouts"] == 0
    bag = tmp_path / "ros" / "bag"
    steering = [float64_from_cdr(m.data) for m in _messages(bag, topics.STEERING)]
    actuator = [float64_from_cdr(m.data) for m in _messages(bag, topics.ACTUATOR_COMMAND)]
    # each command mapped, exactly; then, as the graph stops, the bridge's one neutral command
    assert len(actuator) == len(steering) + 1 == 42 and actuator[-1] == 0.1
    assert np.array_equal(actuator[:-1], [0.1 + -2.0 * u for u in steering])
    assert len(_messages(bag, topics.STEERING_FALLBACK)) == 41
    # the two controllers' reports apart: no restart taken from their interleaving
    assert "controller_restarts" not in ros and ros["diagnostics"]["kitetrack/controller_fallback"]["level"] == "OK"


def test_on_the_ros_graph_a_lost_link_crashes_the_kite_at_neutral_and_the_fallback_flies_it_through(tmp_path):
    """--realtime --wall-clock --link-outage 12:22: kite-clock-bridge loses the sets and the
    answers in it; without a fallback the bridge's fail-safe takes the actuator to neutral and
    the kite crashes when the in-process loop's does; with the adaptive fallback it flies the
    figure eight through, and the ground controller is handed the kite back."""
    base = ("--duration", "30", *OUTAGE)
    from kite_sim.cli.fly import main

    ref = {}
    # the fallback's run with a sensor latency too: a set's stamp is then no release instant,
    # and the link must be cut by the release (as the plant and the in-process loop count them)
    fallback_opts = ("--fallback", "adaptive", "--latency", "0.1")
    for name, extra, code in (("neutral", (), 1), ("fallback", fallback_opts, 0)):  # (1: crashed)
        out = tmp_path / f"inprocess_{name}"
        assert main(["--transport", "inprocess", "--out", str(out), "--no-plots", *base, *extra]) == code
        ref[name] = json.loads((out / "summary.json").read_text())
    neutral = _realtime(tmp_path / "neutral", *base, "--wall-clock")
    assert ref["neutral"]["status"] == neutral["status"] == "crashed", neutral.get("status_reason")
    assert abs(neutral["duration_s"] - ref["neutral"]["duration_s"]) <= 0.5, (neutral["duration_s"],
                                                                               ref["neutral"]["duration_s"])
    assert neutral["bridge_counters"]["timeouts"] == 1 and neutral["bridge_counters"]["failsafe_commands"] > 10
    assert neutral["link_lost_sets"] == ref["neutral"]["link_lost_sets"] == 100

    ros = _realtime(tmp_path / "fallback", *base, "--wall-clock", *fallback_opts)
    assert ros["status"] == "completed", ros.get("status_reason")
    assert ros["answer_timeouts"] == 0 and ros["late_answers"] == 0
    assert ros["link_lost_sets"] == ref["fallback"]["link_lost_sets"] == 100
    assert ros["link_lost_commands"] > 0  # the ground's watchdog commands, lost at the clock bridge
    counters = ros["bridge_counters"]
    assert counters["fallback_takeovers"] == 1 and counters["timeouts"] == counters["failsafe_commands"] == 0
    # the fallback flies from ~1 s into the outage until 2 s after it (in-process: 11.0 s)
    assert abs(ros["bridge_state_s"]["fallback"] - ref["fallback"]["bridge_state_s"]["fallback"]) <= 0.6
    assert ros["min_elevation_after_outage_deg"] > 20.0
    # on the figure eight throughout (in-process 0.0018 during the outage, 0.0020 after)
    assert ros["mean_cross_track_error_outage"] < 0.005 and ros["mean_cross_track_error_after_outage"] < 0.005
    stats = json.loads((tmp_path / "fallback" / "ros" / "plant_stats.json").read_text())
    # each set of the outage answered by the kite's computer at its instant, but those before
    # the takeover (about a second's)
    assert stats["link_outage_commands"] + stats["link_outage_silent"] == 100 and stats["link_outage_silent"] <= 15
    # what reached the actuator at each instant is that instant's command: the fallback's while it
    # flew (bar the ramp to them), the ground's once handed back (2 s after the link returned),
    # each at the instant of its set, none an instant late (as a leftover second output at the
    # hand-back had made every later one: a review)
    bag = tmp_path / "fallback" / "bag"
    sent = _by_log_time(bag, topics.ACTUATOR_COMMAND)
    sent.pop(max(sent))  # (the bridge's neutral command as the graph stops)
    fallback, ground = _by_log_time(bag, topics.STEERING_FALLBACK), _by_log_time(bag, topics.STEERING)
    during = collections.Counter(sent[t] == fallback.get(t) for t in sent if 14e9 <= t < 22e9)
    assert during[True] >= 75 and during[False] <= 5, during
    # (handed back ~24 s, 2 s after the link returned, by the bridge's steady clock; its ramp to
    # the ground's command at 0.05 rad/s takes up to 0.6 s for the ±0.015 travel)
    after = [(t, sent[t], ground.get(t)) for t in sent if t >= 25e9]
    assert len(after) >= 45 and all(x == u for _, x, u in after), [a for a in after if a[1] != a[2]][:3]


def test_on_the_ros_graph_a_link_that_loses_only_the_kites_data_hands_the_kite_to_the_fallback(tmp_path):
    """--link-lost data: kite-clock-bridge loses the sets of 12–22 s but passes the ground's
    commands. The ground controller, on the wall clock, holds its command for its
    stale_command_limit (0.5 s, the run's with a fallback on board) past its 0.5-s timeout,
    then sends nothing; the bridge's 1-s timeout hands the kite to the fallback ~2 s after the
    data stopped (in-process: at 14.0 s, until 24.0 s), which flies it through. Before the
    limit the held commands had kept the fallback from ever flying (docs/results.md)."""
    from kite_sim.cli.fly import main

    opts = ("--duration", "30", *OUTAGE, "--link-lost", "data", "--fallback", "adaptive")
    out = tmp_path / "inprocess"
    assert main(["--transport", "inprocess", "--out", str(out), "--no-plots", *opts]) == 0
    ref = json.loads((out / "summary.json").read_text())
    assert ref["bridge_state_s"]["fallback"] == pytest.approx(10.0, abs=1e-9) and ref["stale_commands"] == 5
    ros = _realtime(tmp_path / "ros", *opts, "--wall-clock")
    assert ros["status"] == "completed", ros.get("status_reason")
    assert ros["link_lost_sets"] == 100 and ros["link_lost_commands"] == 0  # (commands pass: nothing to lose)
    counters = ros["bridge_counters"]
    assert counters["fallback_takeovers"] == 1 and counters["timeouts"] == counters["failsafe_commands"] == 0
    # the hold ends by the ground's steady clock and the takeover by the bridge's, each to within
    # a watchdog tick or a 50-ms poll
    assert abs(ros["bridge_state_s"]["fallback"] - ref["bridge_state_s"]["fallback"]) <= 0.6
    ground = ros["diagnostics"]["kitetrack/controller"]
    assert ground["error_reports"] > 0  # stale through the outage, and it said so
    # its watchdog's commands: within 0.5 s past the timeout at its 20-Hz period, then none
    assert 5 <= ros["stale_commands"] <= 12, ros["stale_commands"]
    assert ros["min_elevation_after_outage_deg"] > 20.0
    assert ros["mean_cross_track_error_outage"] < 0.01 and ros["mean_cross_track_error_after_outage"] < 0.005
