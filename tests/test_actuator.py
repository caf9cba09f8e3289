"""The steering actuator's bridge without ROS: the map of kite/steering to the actuator's
command, its clipping and refusals, and the fail-safe when the commands stop
(kite_msgs_py.actuator)."""

from __future__ import annotations

import math

import pytest

from kite_msgs_py.actuator import ActuatorBridgeConfig, SteeringBridge
from kite_msgs_py.config import ConfigError

MS = 1_000_000


def test_commands_are_mapped_clipped_and_refused_exactly():
    # (neutral_rate 0: no ramp from neutral at the start, the map alone)
    b = SteeringBridge(ActuatorBridgeConfig(scale=-2.0, offset=0.25, steering_limit=0.015, neutral_rate=0.0))
    assert b.state == "waiting" and b.tick(10_000 * MS) is None  # nothing before the first command
    assert b.command(0, 0.01) == 0.25 - 2.0 * 0.01
    assert b.command(100 * MS, 0.02) == 0.25 - 2.0 * 0.015  # clipped to the limit
    assert b.command(200 * MS, -1.0) == 0.25 + 2.0 * 0.015
    assert b.command(300 * MS, math.nan) is None and b.command(310 * MS, math.inf) is None
    assert b.state == "forwarding" and b.last_steering == -0.015 and b.last_ns == 200 * MS
    assert b.counters == {"received": 5, "forwarded": 3, "clipped": 2, "refused_nonfinite": 2, "timeouts": 0,
                          "failsafe_commands": 0, "fallback_received": 0, "fallback_forwarded": 0,
                          "fallback_takeovers": 0}


def test_the_fail_safe_ramps_to_neutral_at_its_rate_from_the_timeout_whenever_the_ticks_come():
    """No command for command_timeout: the steering ramps from the last command to 0 at
    neutral_rate, timed from the instant the timeout ran out (not from the first tick), one
    command per output period at most; a refused (NaN) command does not restart the wait; a new
    command ends it, and the next gap is a second timeout."""
    cfg = ActuatorBridgeConfig(scale=2.0, offset=0.1, command_timeout=0.5, neutral_rate=0.05, output_rate=10.0)
    b = SteeringBridge(cfg)
    # from neutral at the start, taken to be there one output period (0.1 s): 0.005 now, on it 0.14 s later
    b.command(760 * MS, 0.012)
    assert b.state == "resuming" and b.sent_steering == pytest.approx(0.005, abs=1e-15)
    assert b.command(1000 * MS, 0.012) == pytest.approx(0.1 + 2.0 * 0.012, abs=1e-15) and b.state == "forwarding"
    b.command(1200 * MS, math.nan)  # refused: the wait goes on from 1.0 s
    assert b.tick(1500 * MS) is None and b.state == "forwarding"  # exactly the timeout: not yet
    # first tick 0.13 s after the timeout ran out (at 1.5 s): the ramp has run 0.13 s already
    assert b.tick(1630 * MS) == pytest.approx(0.1 + 2.0 * (0.012 - 0.05 * 0.13), abs=1e-15)
    assert b.state == "timed_out" and b.counters["timeouts"] == 1
    assert b.tick(1680 * MS) is None  # within the output period
    assert b.tick(1730 * MS) == pytest.approx(0.1 + 2.0 * (0.012 - 0.05 * 0.23), abs=1e-15)
    assert b.tick(1830 * MS) == 0.1  # 0.012 / 0.05 = 0.24 s after 1.5 s: neutral, exactly the offset
    assert b.tick(5000 * MS) == 0.1 and b.counters["failsafe_commands"] == 4 and b.settled(5000 * MS)
    # commands again: back to them at neutral_rate from where the fail-safe left the actuator
    assert b.command(5050 * MS, -0.004) == pytest.approx(0.1 + 2.0 * -0.0025, abs=1e-15)
    assert b.state == "resuming" and b.sent_steering == pytest.approx(-0.0025, abs=1e-15)
    assert b.command(5150 * MS, -0.004) == 0.1 - 0.008 and b.state == "forwarding"
    assert b.tick(5650 * MS) is None
    # the next gap ramps from the steering sent last
    assert b.tick(5700 * MS) == pytest.approx(0.1 + 2.0 * (-0.004 + 0.05 * 0.05), abs=1e-15)
    assert b.counters["timeouts"] == 2 and not b.settled(5700 * MS)


def test_a_bridge_started_in_flight_ramps_to_the_commands_from_neutral():
    """A walkthrough: a bridge restarted mid-flight jumped to the controller's command at once
    (up to the whole travel). It takes the actuator to be at neutral (where the bridge before
    it left it), there for one output period (0.1 s), and ramps to the commands at
    neutral_rate: a flight's first command, within the controller's own rate limit of
    neutral, passes as it is."""
    b = SteeringBridge(ActuatorBridgeConfig(scale=1.0, offset=0.0, neutral_rate=0.05))
    assert b.command(0, -0.015) == pytest.approx(-0.005, abs=1e-15) and b.state == "resuming"
    assert b.command(100 * MS, -0.015) == pytest.approx(-0.010, abs=1e-15)
    assert b.command(200 * MS, -0.015) == pytest.approx(-0.015, abs=1e-15) and b.state == "forwarding"
    start = SteeringBridge(ActuatorBridgeConfig(neutral_rate=0.05))
    assert start.command(0, 0.005) == 0.005 and start.state == "forwarding"
    assert b.neutral(400 * MS) == 0.0 and b.sent_steering == 0.0 and b.last_output == 0.0


def test_a_gap_while_resuming_ramps_from_what_was_sent_not_from_the_command():
    """Commands resume after a fail-safe, then stop again before the actuator is back on
    them: the fail-safe ramps from the steering sent, not from the last command."""
    b = SteeringBridge(ActuatorBridgeConfig(command_timeout=0.5, neutral_rate=0.05))
    b.command(0, 0.0)
    assert b.tick(600 * MS) == 0.0 and b.settled(600 * MS)
    assert b.command(700 * MS, 0.015) == pytest.approx(0.05 * 0.1, abs=1e-15)  # 0.1 s since the last sent
    assert b.state == "resuming"
    assert b.tick(1201 * MS) == pytest.approx(0.005 - 0.05 * 0.001, abs=1e-15)  # from 0.005, not 0.015


def test_no_change_of_source_steps_the_actuator_more_than_a_command_periods_ramp():
    """A review: a hand-back long after the fallback's last command, a return after the
    fail-safe at a 1-Hz output rate and a start at 1 Hz had each allowed a step of up to twice
    the travel (the ramp counted from the last send). Each change of who steers allows
    neutral_rate × command_period (0.005 rad) at once."""
    b = SteeringBridge(ActuatorBridgeConfig(command_timeout=0.5, fallback_timeout=5.0, handback_delay=0.0))
    b.command(-1000 * MS, 0.0)
    b.command(0, 0.0)
    b.fallback_command(500 * MS, -0.015)
    b.tick(600 * MS)
    for t in range(700, 4100, 100):
        b.fallback_command(t * MS, -0.015)
    assert b.sent_steering == -0.015  # silent from 4.0 s, still live at 8.0 s
    assert b.command(8000 * MS, 0.015) == pytest.approx(-0.010, abs=1e-15) and b.resumed_from == "fallback"
    slow = SteeringBridge(ActuatorBridgeConfig(command_timeout=0.5, on_timeout="hold", output_rate=1.0))
    slow.command(-1000 * MS, -0.005)
    slow.command(0, -0.005)
    assert slow.tick(600 * MS) == -0.005 and slow.tick(1000 * MS) is None  # held, once a second
    assert slow.command(1550 * MS, 0.015) == pytest.approx(0.0, abs=1e-15)  # 0.95 s after the send: one step
    assert SteeringBridge(ActuatorBridgeConfig(output_rate=1.0)).command(5000 * MS, 0.015) == pytest.approx(0.005)


@pytest.mark.parametrize("on_timeout, rate, expected", [("hold", 0.05, 0.1 + 2.0 * 0.012), ("neutral", 0.0, 0.1)])
def test_the_fail_safe_holds_or_goes_to_neutral_at_once(on_timeout, rate, expected):
    b = SteeringBridge(ActuatorBridgeConfig(scale=2.0, offset=0.1, on_timeout=on_timeout, neutral_rate=rate))
    b.command(-1000 * MS, 0.012)
    b.command(0, 0.012)  # (on it: 0.012 / 0.05 s after the first)
    assert b.tick(1000 * MS) is None  # the default command_timeout, 1 s: not yet
    assert b.tick(1001 * MS) == expected and b.tick(10_000 * MS) == expected


def test_the_fallback_stands_by_takes_over_after_the_timeout_and_hands_back_each_ramped():
    """kite/steering_fallback while kite/steering is live: taken, not sent. kite/steering silent
    for command_timeout: the fallback takes over at the first tick after, its ramp beginning
    there from the command held (one command_period's step, 0.005, at once), by neutral_rate
    until it is on the fallback's commands, then exactly; kite/steering again: back to it at the
    same rate, the fallback in standby again."""
    b = SteeringBridge(ActuatorBridgeConfig(command_timeout=0.5, neutral_rate=0.05, handback_delay=0.0))
    b.command(-1000 * MS, 0.01)
    assert b.command(0, 0.01) == 0.01 and b.state == "forwarding"
    assert b.fallback_command(100 * MS, -0.01) is None  # standby: kite/steering is live
    assert b.tick(500 * MS) is None and b.fallback_command(500 * MS, -0.01) is None  # exactly the timeout
    assert b.tick(600 * MS) == pytest.approx(0.005, abs=1e-15)  # the takeover: the ramp begins now
    assert b.state == "fallback" and b.counters["fallback_takeovers"] == 1 and b.counters["timeouts"] == 0
    assert b.fallback_command(700 * MS, -0.01) == pytest.approx(0.0, abs=1e-15)
    assert b.fallback_command(800 * MS, -0.01) == pytest.approx(-0.005, abs=1e-15)
    assert b.fallback_command(900 * MS, -0.01) == -0.01  # on it
    assert b.fallback_command(1000 * MS, -0.01) == -0.01
    assert b.fallback_command(1100 * MS, 0.0) == 0.0  # then exactly (its own rate limit is the controller's)
    assert b.tick(1150 * MS) is None and b.state == "fallback"
    # kite/steering again: ramped back to it from the fallback's last, the fallback in standby
    assert b.command(1200 * MS, -0.01) == pytest.approx(-0.005, abs=1e-15) and b.state == "resuming"
    assert b.resumed_from == "fallback" and b.fallback_command(1250 * MS, 0.01) is None
    assert b.command(1300 * MS, -0.01) == -0.01 and b.state == "forwarding"
    assert (b.counters["fallback_received"], b.counters["fallback_forwarded"], b.counters["forwarded"]) == (8, 5, 4)


def test_with_both_silent_the_fail_safe_ramps_from_the_later_timeout():
    """The fallback stops too: the fail-safe begins when its fallback_timeout runs out (the
    later of the two), and ramps from what the fallback had the actuator at; the fallback back:
    it takes over again from there."""
    b = SteeringBridge(ActuatorBridgeConfig(command_timeout=0.5, fallback_timeout=0.3, neutral_rate=0.05))
    b.command(-1000 * MS, 0.0)
    b.command(0, 0.0)
    b.fallback_command(400 * MS, 0.0)
    assert b.tick(600 * MS) == 0.0 and b.state == "fallback"  # the takeover at 0.6 s
    assert b.fallback_command(700 * MS, 0.005) == pytest.approx(0.005, abs=1e-15)
    assert b.fallback_command(800 * MS, 0.01) == 0.01
    assert b.tick(1100 * MS) is None and b.state == "fallback"  # 0.3 s after its last: still live
    # first tick 0.04 s after 1.1 s, where the fallback's timeout ran out
    assert b.tick(1140 * MS) == pytest.approx(0.01 - 0.05 * 0.04, abs=1e-15)
    assert b.state == "timed_out" and b.counters["timeouts"] == 1
    assert b.tick(1340 * MS) == 0.0 and b.settled(1340 * MS)  # 0.01 / 0.05 = 0.2 s after 1.1 s
    # the fallback again: from neutral, sent last at 1.34 s (0.06 s of ramp, less than a command_period)
    assert b.fallback_command(1400 * MS, -0.01) == pytest.approx(-0.003, abs=1e-15)
    assert b.state == "fallback" and b.counters["fallback_takeovers"] == 2
    assert b.fallback_command(1500 * MS, -0.01) == pytest.approx(-0.008, abs=1e-15)


def test_the_fallback_never_takes_the_kite_before_kite_steerings_first_command():
    """A fallback activated before the flight, while the pilot has the kite, sends commands the
    bridge takes and does not send (a review: it had flown them from neutral); after
    kite/steering's first command and its silence it takes over, clipped, NaN refused."""
    b = SteeringBridge(ActuatorBridgeConfig(scale=2.0, offset=0.1, neutral_rate=0.05))
    assert b.fallback_command(0, math.nan) is None and b.counters["refused_nonfinite"] == 1
    assert b.fallback_command(0, 0.02) is None and b.fallback_command(5000 * MS, 0.01) is None
    assert b.state == "waiting" and b.tick(5050 * MS) is None and b.sent_steering is None
    assert b.fallback_steering == 0.01 and b.counters["clipped"] == 1
    assert b.command(5100 * MS, 0.0) == 0.1 and b.state == "forwarding"  # from neutral: on it
    assert b.fallback_command(6100 * MS, 0.02) is None  # exactly the timeout: still kite/steering's
    assert b.fallback_command(6200 * MS, 0.02) == pytest.approx(0.1 + 2.0 * 0.005, abs=1e-15)  # one step
    assert b.state == "fallback" and b.fallback_steering == 0.015 and b.counters["clipped"] == 3
    assert b.fallback_command(6300 * MS, 0.02) == pytest.approx(0.1 + 2.0 * 0.01, abs=1e-15)
    assert b.fallback_command(6400 * MS, math.inf) is None and b.counters["refused_nonfinite"] == 2
    # fallback_at_start (a bridge restarted in flight with the link down): flown from neutral
    restarted = SteeringBridge(ActuatorBridgeConfig(neutral_rate=0.05, fallback_at_start=True))
    assert restarted.fallback_command(0, 0.01) == pytest.approx(0.005, abs=1e-15) and restarted.state == "fallback"


def test_kite_steering_back_is_handed_the_kite_only_after_handback_delay_without_gaps():
    """While the fallback flies, kite/steering that comes and goes (gaps over half
    command_timeout) never takes the kite back; once it has come for handback_delay without
    such a gap it does, ramped from the fallback's command. A fallback that falls silent
    meanwhile hands kite/steering the kite at once."""
    cfg = ActuatorBridgeConfig(command_timeout=0.5, neutral_rate=0.05, handback_delay=1.0)
    b = SteeringBridge(cfg)
    b.command(-1000 * MS, 0.0)
    b.command(0, 0.0)
    b.fallback_command(500 * MS, 0.01)
    assert b.tick(600 * MS) == pytest.approx(0.005, abs=1e-15) and b.state == "fallback"
    t = 600
    for _ in range(8):  # the link comes and goes: one command every 0.4 s (> handback_max_gap), each a new stretch
        t += 400
        assert b.command(t * MS, -0.01) is None and b.state == "fallback"
        assert b.fallback_command(t * MS, 0.01) is not None
    assert b.counters["forwarded"] == 2 and b.last_steering == -0.01  # taken, not sent
    for k in range(9):  # back at 10 Hz: its stretch from the last of those (3.8 s), handed back 1.0 s on
        t += 100
        assert b.command(t * MS, -0.01) is None
        assert b.fallback_command(t * MS, 0.01) == 0.01
    t += 100
    assert t == 4800 and b.command(t * MS, -0.01) == pytest.approx(0.01 - 0.05 * 0.1, abs=1e-15)  # ramped
    assert (b.state, b.resumed_from) == ("resuming", "fallback") and b.fallback_command(t * MS, 0.01) is None
    # the fallback silent while kite/steering has come back: kite/steering's at once, ramped
    b = SteeringBridge(cfg)
    b.command(-1000 * MS, 0.0)
    b.command(0, 0.0)
    b.fallback_command(500 * MS, 0.01)
    b.tick(600 * MS)
    assert b.fallback_command(700 * MS, 0.01) == pytest.approx(0.01, abs=1e-15)
    assert b.command(1000 * MS, -0.01) is None and b.command(1600 * MS, -0.01) is None  # stretches of it
    assert b.tick(1701 * MS) == pytest.approx(0.005, abs=1e-15)  # the fallback 1.001 s silent: one step back
    assert b.state == "resuming" and b.resumed_from == "fallback"
    assert b.command(1801 * MS, -0.01) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("field, value, message", [
    ("scale", 0.0, "bridge.scale = 0.0 is out of range: must not be 0"),
    ("steering_limit", 0.0, "bridge.steering_limit = 0.0 is out of range: must be > 0.0"),
    ("command_timeout", 0.1, "bridge.command_timeout = 0.1 is out of range: must be >= 0.2"),
    ("on_timeout", "drop", "bridge.on_timeout = 'drop' is not allowed: must be one of 'neutral', 'hold'"),
    ("message", "Float64", "bridge.message = 'Float64' is not allowed: must be one of 'multi_array', 'float64'"),
    ("handback_max_gap", 1.5, "bridge.handback_max_gap = 1.5 is out of range: must be <= command_timeout = 1.0"),
])
def test_bad_settings_are_refused_in_one_line_naming_the_field(field, value, message):
    with pytest.raises(ConfigError) as info:
        ActuatorBridgeConfig.from_dict({field: value})
    assert str(info.value).splitlines()[0].startswith(message)


def test_the_hardware_guide_gives_every_bridge_parameter_with_its_default_and_range():
    """docs/hardware.md, section 3, holds the bridge's parameter table as generated from its
    config, and the example parameters file holds every field."""
    from pathlib import Path

    import yaml

    from kite_msgs_py.config import parameters_markdown

    root = Path(__file__).resolve().parents[1]
    guide = (root / "docs" / "hardware.md").read_text()
    section = guide[guide.index("## 3. The steering actuator"):guide.index("## 4. Identify the kite")]
    assert parameters_markdown(ActuatorBridgeConfig, "bridge.") in section, "regenerate with parameters_markdown()"
    example = yaml.safe_load((root / "ros" / "kitetrack" / "config" / "actuator_bridge.yaml").read_text())
    assert example["/**/kite_actuator_bridge"]["ros__parameters"]["bridge"] == ActuatorBridgeConfig().to_dict()


def test_the_recorder_takes_what_the_bridge_sent_as_a_group_of_its_own():
    """A walkthrough: `--topics all` leaves the actuator's side out (the bag held what the
    controller asked for, not what reached the actuator); the group `actuator` records it."""
    from kite_msgs_py import topics
    from kite_sim.nodes.recorder import parse_topics

    assert topics.ACTUATOR_COMMAND not in parse_topics("all")
    assert parse_topics("all actuator") == (*topics.RECORDED_TOPICS, topics.ACTUATOR_COMMAND)
    assert topics.message_type("/actuator/command") == "std_msgs/msg/Float64MultiArray"
    # the fallback controller's outputs: a group of their own, each with its primary's type and QoS
    from kite_msgs_py import qos

    assert parse_topics("fallback") == topics.FALLBACK_TOPICS and topics.STEERING_FALLBACK in topics.FALLBACK_TOPICS
    for primary, fallback in topics.FALLBACK_REMAPS.items():
        assert topics.message_type(fallback) == topics.message_type(primary)
        assert qos.qos_spec(fallback) == qos.qos_spec(primary)
    # (a bag of a kite in a namespace: the longest contract name ends it, not kite/steering)
    assert topics.split_namespace("/kite1/kite/steering_fallback") == ("/kite1", "kite/steering_fallback")
