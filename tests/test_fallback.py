"""A lost link to the ground controller, in-process: kite-actuator-bridge in the loop
(simulation.fallback, simulation.link_outage) with its fail-safe or a fallback controller on
the kite's computer (kite_sim.runner; the bridge's rules are tests/test_actuator.py's).

Calm air, the figure eight of the defaults, the link lost from 40 s to 70 s: the sets released
then (10 Hz, 40.0 … 69.9 s) are exactly 300, the ground controller's last command before it
came at 39.9 s, so the bridge's 1-s timeout runs out after 40.9 s and the fallback takes over
at the 41.0-s instant, until the ground's first command after it, at 70.0 s."""

from __future__ import annotations

import pytest

from kite_msgs_py.config import ConfigError
from kite_sim.runner import ClosedLoop, SimulationConfig

OUTAGE = "40:70"


def _fly(duration: float = 100.0, **simulation) -> tuple[ClosedLoop, dict]:
    loop = ClosedLoop(SimulationConfig.from_dict({"simulation": {"duration": duration, **simulation}})).run()
    return loop, loop.summary()


def test_neutral_does_not_save_a_kite_that_loses_its_controller_in_crosswind_flight():
    """The bridge's default fail-safe, no fallback: the kite flies straight on, down into the
    ground within seconds (it had been at the thesis' 30° figure eight)."""
    _, s = _fly(link_outage=OUTAGE)
    assert s["status"] == "crashed" and 41.0 < s["duration_s"] < 55.0
    assert s["bridge_counters"]["timeouts"] == 1 and s["bridge_counters"]["fallback_takeovers"] == 0
    assert s["min_elevation_after_outage_deg"] < 1.0 and s["mean_cross_track_error_after_outage"] is None


def test_a_fallback_controller_flies_the_kite_through_the_outage_and_hands_it_back():
    loop, s = _fly(link_outage=OUTAGE, fallback="adaptive")
    assert s["status"] == "completed" and s["link_lost_sets"] == 300
    assert s["bridge_state_s"]["fallback"] == pytest.approx(29.0, abs=1e-9)  # 41.0 s to 70.0 s
    assert s["bridge_counters"]["fallback_takeovers"] == 1 and s["bridge_counters"]["timeouts"] == 0
    assert [state for _, state in loop.bridge_states] == ["resuming", "forwarding", "fallback", "resuming",
                                                          "forwarding"]
    assert s["min_elevation_after_outage_deg"] > 20.0
    # on the figure eight throughout: the calm law's own cross-track J is ~0.002
    assert s["mean_cross_track_error_outage"] < 0.005 and s["mean_cross_track_error_after_outage"] < 0.005
    # the ground controller answered every set it got, the 701 outside the outage; one of its
    # watchdog's commands got through too, at 70.0 s (the watchdog acts before that instant's set)
    assert s["measurements"] == 1001 - 300 and s["bridge_counters"]["received"] == 1001 - 300 + 1
    assert s["bridge_counters"]["fallback_received"] == 1001


def test_a_fallback_in_standby_never_flies_while_the_ground_controller_answers():
    """No outage: every set's command reaches the kite through the bridge, none of the
    fallback's; the ground controller flies the figure eight as it does without the bridge
    (the bridge only ramps its very first command from neutral)."""
    _, with_bridge = _fly(duration=60.0, fallback="pi")
    _, alone = _fly(duration=60.0)
    c = with_bridge["bridge_counters"]
    assert c["fallback_takeovers"] == 0 and c["fallback_forwarded"] == 0 and c["fallback_received"] == 601
    assert c["forwarded"] == 601 and with_bridge["bridge_state_s"].get("fallback") is None
    assert with_bridge["mean_tracking_error"] == pytest.approx(alone["mean_tracking_error"], rel=0.05)
    assert "bridge_counters" not in alone


def test_the_fallback_flies_the_ground_controllers_figure_eight():
    """A PI fallback under an adaptive ground controller moved 5° lower: the curve and limits
    are the ground controller's, the rest the PI law's run defaults."""
    cfg = SimulationConfig.from_dict({"simulation": {"fallback": "pi"},
                                      "controller": {"reference_elevation": 0.436, "steering_limit": 0.012}})
    fallback = cfg.make_fallback()
    assert type(fallback).__name__ == "PIController"
    assert (fallback.config.reference_elevation, fallback.config.steering_limit) == (0.436, 0.012)
    same = SimulationConfig.from_dict({"simulation": {"fallback": "adaptive"}, "controller": {"supervisor": "model_predictive"}})
    assert same.make_fallback().config.supervisor == "none"  # a plain law on the kite's computer
    assert "bridge" in cfg.to_dict() and "bridge" not in SimulationConfig().to_dict()
    assert SimulationConfig.from_dict(cfg.to_dict()).bridge_in_loop


@pytest.mark.parametrize("simulation, message", [
    ({"link_outage": "40"}, "simulation.link_outage = '40' is not allowed: must be 'START:END' in s of sim time"),
    ({"link_outage": "70:40"}, "simulation.link_outage = '70:40' is out of range: must be 0 <= START < END <= 1e6 [s]"),
    ({"link_outage": "-1:5"}, "simulation.link_outage = '-1:5' is out of range"),
    ({"fallback": "pi", "controller": "none"}, "simulation.fallback = 'pi' needs a controller: simulation.controller "
                                               "is 'none' (open loop)"),
    ({"fallback": "lqr"}, "simulation.fallback = 'lqr' is not allowed: must be one of 'none', 'adaptive', 'pi'"),
])
def test_bad_fallback_settings_are_refused_in_one_line(simulation, message):
    with pytest.raises(ConfigError) as info:
        SimulationConfig.from_dict({"simulation": simulation})
    assert str(info.value).splitlines()[0].startswith(message)


def test_kite_fly_refuses_a_fallback_on_the_ros_transport(capsys):
    from kite_sim.cli.fly import main

    assert main(["--fallback", "pi", "--duration", "1"]) == 2
    assert capsys.readouterr().err.strip().startswith(
        "kite-fly: --fallback and --link-outage (simulation.fallback, link_outage) need --transport inprocess")
