"""A lost link to the ground controller, in-process: kite-actuator-bridge in the loop
(simulation.fallback, simulation.link_outage) with its fail-safe or a fallback controller on
the kite's computer (kite_sim.runner; the bridge's rules are tests/test_actuator.py's).

Calm air, the figure eight of the defaults, the link lost from 40 s to 70 s: the sets released
then (10 Hz, 40.0 … 69.9 s) are exactly 300, the ground controller's last command before it
came at 39.9 s, so the bridge's 1-s timeout runs out after 40.9 s and the fallback takes over
at the 41.0-s instant, until the ground's commands, back from 70.0 s, have come for the
bridge's 2-s handback_delay: 72.0 s."""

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
    assert s["bridge_state_s"]["fallback"] == pytest.approx(31.0, abs=1e-9)  # 41.0 s to 72.0 s
    assert s["bridge_counters"]["fallback_takeovers"] == 1 and s["bridge_counters"]["timeouts"] == 0
    assert [state for _, state in loop.bridge_states] == ["forwarding", "fallback", "resuming", "forwarding"]
    assert s["min_elevation_after_outage_deg"] > 20.0
    # on the figure eight throughout: the calm law's own cross-track J is ~0.002
    assert s["mean_cross_track_error_outage"] < 0.005 and s["mean_cross_track_error_after_outage"] < 0.005
    # the ground controller answered every set it got, the 701 outside the outage, and none of
    # its watchdog's commands got through: with a fallback on board they stop 0.5 s after its
    # timeout (FALLBACK_STALE_COMMAND_LIMIT), by 40.9 s, inside the outage
    assert s["measurements"] == 1001 - 300 and s["bridge_counters"]["received"] == 1001 - 300
    # (at the instants, the samples every 0.1 s, 40.5 … 40.9 s)
    assert loop.controller.config.stale_command_limit == 0.5 and s["stale_commands"] == 5
    # of them the 20 from 70.0 s to 71.9 s taken while the fallback flew on, not forwarded
    assert s["bridge_counters"]["forwarded"] == 1001 - 300 - 20
    assert s["bridge_counters"]["fallback_received"] == 1001


def test_a_link_lost_one_way_only_the_kites_data_is_flown_by_the_fallback_once_the_ground_falls_silent():
    """simulation.link_lost data: the kite's sets do not reach the ground controller but its
    commands still reach the kite. Its watchdog holds the last command for 0.5 s past its
    0.5-s timeout (the run's stale_command_limit with a fallback on board), at the instants
    40.5 … 40.9 s, then sends nothing; the bridge times out 1 s after that last one and flies
    the fallback from 42.0 s until the ground's commands, back with the data at 70.0 s, have
    come for 2 s: 72.0 s."""
    loop, s = _fly(link_outage=OUTAGE, fallback="adaptive", link_lost="data")
    assert s["status"] == "completed" and s["link_lost_sets"] == 300 and s["link_lost_commands"] == 0
    assert s["stale_commands"] == 5
    assert [state for _, state in loop.bridge_states] == ["forwarding", "fallback", "resuming", "forwarding"]
    assert loop.bridge_states[1][0] == 42_000_000_000
    assert s["bridge_state_s"]["fallback"] == pytest.approx(30.0, abs=1e-9)
    assert s["bridge_counters"]["fallback_takeovers"] == 1 and s["bridge_counters"]["timeouts"] == 0
    assert s["min_elevation_after_outage_deg"] > 20.0 and s["mean_cross_track_error_outage"] < 0.01


def test_a_ground_controller_that_holds_without_limit_keeps_the_fallback_from_the_kite():
    """The same with controller.stale_command_limit 0 (the library's default: hold for as long
    as the data stay away): the bridge hears kite/steering all along, so it never flies the
    fallback, and the kite flies the held command as a driver without the bridge would (calm
    air: down to ~5°; 5 of 11 such runs crash, docs/results.md)."""
    cfg = SimulationConfig.from_dict({"simulation": {"duration": 100.0, "link_outage": OUTAGE, "fallback": "adaptive",
                                                     "link_lost": "data"},
                                      "controller": {"stale_command_limit": 0.0}})
    loop = ClosedLoop(cfg).run()
    s = loop.summary()
    assert s["link_lost_sets"] == 300 and s["link_lost_commands"] == 0
    assert [state for _, state in loop.bridge_states] == ["forwarding"]
    assert s["bridge_counters"]["fallback_takeovers"] == 0 and s["bridge_counters"]["fallback_forwarded"] == 0
    assert s["stale_commands"] > 250  # the watchdog's, every one of them flown
    assert s["min_elevation_after_outage_deg"] < 10.0  # (completed here; 5 of 11 runs crash: results.md)


def test_only_the_ground_controller_of_a_kite_with_a_fallback_falls_silent():
    """FALLBACK_STALE_COMMAND_LIMIT is the run's default for the ground controller with a
    fallback on board only; a controller section's own value wins; the fallback itself, the
    kite's last controller, holds without limit."""
    from kite_sim.runner import FALLBACK_STALE_COMMAND_LIMIT

    assert SimulationConfig().law_config().stale_command_limit == 0.0
    assert SimulationConfig.from_dict({"simulation": {"link_outage": OUTAGE}}).law_config().stale_command_limit == 0.0
    for law in ("adaptive", "pi"):
        cfg = SimulationConfig.from_dict({"simulation": {"fallback": law}})
        assert cfg.law_config().stale_command_limit == FALLBACK_STALE_COMMAND_LIMIT == 0.5
        assert cfg.make_fallback().config.stale_command_limit == 0.0
        assert SimulationConfig.from_dict(cfg.to_dict()).law_config().stale_command_limit == 0.5  # config.yaml
    own = SimulationConfig.from_dict({"simulation": {"fallback": "pi"}, "controller": {"stale_command_limit": 2.5}})
    assert own.law_config().stale_command_limit == 2.5 and own.make_fallback().config.stale_command_limit == 0.0
    # a law slower than 2 Hz: one sample interval, the shortest limit it takes (it had refused the run)
    slow = SimulationConfig.from_dict({"simulation": {"fallback": "pi", "controller": "pi"},
                                       "controller": {"rate": 1.5, "measurement_timeout": 1.0},
                                       "bridge": {"handback_max_gap": 0.9, "command_timeout": 2.0,
                                                  "fallback_timeout": 2.0}})
    assert slow.law_config().stale_command_limit == 1.0 / 1.5


def test_a_link_lost_one_way_only_the_commands_is_flown_by_the_fallback_as_both_ways():
    """simulation.link_lost commands: the ground controller gets every set and answers it, but
    nothing of it reaches the kite: the bridge flies the fallback as for a link lost both ways,
    from 41.0 s to 72.0 s."""
    loop, s = _fly(link_outage=OUTAGE, fallback="adaptive", link_lost="commands")
    assert s["link_lost_sets"] == 0 and s["link_lost_commands"] == 300 and s["measurements"] == 1001
    assert s["bridge_state_s"]["fallback"] == pytest.approx(31.0, abs=1e-9)
    assert s["status"] == "completed" and s["mean_cross_track_error_outage"] < 0.005


@pytest.mark.parametrize("latency", [0.0, 0.1])
def test_a_fallback_in_standby_never_flies_while_the_ground_controller_answers(latency):
    """No outage: every set's command reaches the kite through the bridge, none of the
    fallback's, also before the ground's first command arrives (0.1 s of actuation latency: a
    review found the fallback flown from t = 0 then); the run is the one without the bridge,
    bit for bit (its first command, within the law's rate limit of neutral, passes as it is)."""
    _, with_bridge = _fly(duration=60.0, fallback="pi", actuation_latency=latency)
    _, alone = _fly(duration=60.0, actuation_latency=latency)
    c = with_bridge["bridge_counters"]
    assert c["fallback_takeovers"] == 0 and c["fallback_forwarded"] == 0 and c["fallback_received"] == 601
    assert c["forwarded"] == 601 - round(latency * 10) and with_bridge["bridge_state_s"].get("fallback") is None
    assert with_bridge["mean_tracking_error"] == alone["mean_tracking_error"]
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


@pytest.mark.parametrize("sections, message", [
    ({"simulation": {"fallback": "pi"}, "controller": {"steering_limit": 0.03}},
     "bridge.steering_limit = 0.015 is out of range for controller steering_limit = 0.03: must be >= it (the bridge "
     "would clip its commands; the run file's bridge section sets it) [rad]"),
    ({"simulation": {"fallback": "pi"}, "controller": {"rate": 2.0, "measurement_timeout": 1.0},
      "sensors": {"rate": 2.0}, "bridge": {"command_timeout": 2.0, "fallback_timeout": 2.0, "handback_max_gap": 0.5}},
     "bridge.handback_max_gap = 0.5 is out of range for controller rate = 2.0: must be > its command period 0.5 s"),
    ({"simulation": {"link_outage": "10:20"}, "bridge": {"command_timeout": 0.5}},
     "bridge.command_timeout = 0.5 is out of range for controller measurement_timeout = 0.5: must be > it plus its "
     "watchdog's period (0.55 s; a gap in the data, its watchdog's to answer, would trip the bridge) [s]"),
    ({"simulation": {"fallback": "pi", "controller": "adaptive"}, "controller": {"measurement_timeout": 2.0},
      "bridge": {"command_timeout": 3.0}},
     "bridge.fallback_timeout = 1.0 is out of range for the fallback's (pi) measurement_timeout = 2.0: must be > it"),
])
def test_a_bridge_that_would_clip_or_trip_on_a_data_gap_is_refused(sections, message):
    """A review: a bridge in the loop that clips the law's commands, or whose timeout a
    controller's watchdog cannot beat, had flown silently (kite-operator check's rules on
    hardware)."""
    with pytest.raises(ConfigError) as info:
        SimulationConfig.from_dict(sections)
    assert str(info.value).splitlines()[0].startswith(message)
    without = {k: v for k, v in sections.items() if k != "bridge"}
    without["simulation"] = {k: v for k, v in without["simulation"].items() if k not in ("fallback", "link_outage")}
    SimulationConfig.from_dict(without)  # (without the bridge in the loop: flown as before)


@pytest.mark.parametrize("options, message", [
    (["--fallback", "pi"], "--fallback and --link-outage (simulation.fallback, link_outage) on --transport ros need "
                           "--realtime: kite-actuator-bridge keeps its timeouts on its steady clock"),
    (["--realtime", "--link-outage", "1:2"], "--link-outage on --transport ros needs --wall-clock: the link it cuts "
                                             "is kite-clock-bridge's"),
    (["--realtime", "--wall-clock", "--fallback", "pi", "--actuation-latency", "0.1"],
     "simulation.actuation_latency = 0.1 with kite-actuator-bridge in the ROS graph: the plant would delay"),
])
def test_kite_fly_refuses_a_kite_computer_the_ros_graph_cannot_fly_in_one_line(options, message, capsys, tmp_path):
    """The ROS graph flies the nodes themselves (tests/test_kite_computer_ros.py), with what they
    need: a sim paced to the bridge's steady clock, the clock bridge as the link, no delay on
    the fallback's commands. Refused before anything is made."""
    from kite_sim.cli.fly import main

    assert main([*options, "--duration", "5", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"kite-fly: {message}") and "\n" not in err
    assert not (tmp_path / "run").exists()


def test_the_ros_graphs_parameters_put_the_kites_computer_in_the_loop(tmp_path):
    """kite-fly --realtime --wall-clock --fallback --link-outage: the plant flies the bridge's
    output with its map; the bridge and the fallback get the run's sections; the recorder takes
    the actuator's type; the clock bridge, the link, the outage; /clock's readers counted with
    the fallback's two and the bridge's one."""
    import yaml

    from kite_sim.ros_fly import write_params

    cfg = SimulationConfig.from_dict({
        "simulation": {"duration": 30.0, "fallback": "pi", "link_outage": "10:20"},
        "bridge": {"message": "float64", "scale": -2.0, "offset": 0.1}})
    params = yaml.safe_load(write_params(tmp_path / "params.yaml", cfg, cfg.plant, tmp_path, realtime=True,
                                         wall_clock=True).read_text())
    plant = params["/**/kite_plant"]["ros__parameters"]
    assert plant["ros"]["actuator"] is True and plant["bridge"] == cfg.bridge.to_dict()
    # the recorder's, the clock bridge's, the fallback's two, the bridge's one
    assert plant["ros"]["clock_subscribers"] == 5
    bridge = params["/**/kite_actuator_bridge"]["ros__parameters"]
    assert bridge == {"use_sim_time": True, "bridge": cfg.bridge.to_dict()}
    fallback = params["/**/kite_controller_fallback"]["ros__parameters"]
    assert fallback["controller"] == "pi" and fallback["autostart"] is True and fallback["use_sim_time"] is True
    assert {k: fallback[k] for k in cfg.fallback_settings()} == cfg.fallback_settings()
    assert params["/**/kite_clock_bridge"]["ros__parameters"]["link"] == {"outage": "10:20", "lost": "both",
                                                                         "reliable_clock": True}
    recorder = params["/**/kite_recorder"]["ros__parameters"]["ros"]
    assert recorder["actuator_message"] == "float64"
    assert recorder["topics"].split()[-2:] == ["actuator/command", "kite/steering_fallback"]
    assert params["/**/kite_sensors"]["ros__parameters"]["ros"]["min_subscribers"] == 3
    # without the bridge in the loop none of it
    plain = yaml.safe_load(write_params(tmp_path / "plain.yaml", SimulationConfig(), cfg.plant, tmp_path,
                                        realtime=True, wall_clock=True).read_text())
    assert plain["/**/kite_plant"]["ros__parameters"]["ros"]["actuator"] is False
    assert not {"/**/kite_actuator_bridge", "/**/kite_controller_fallback"} & plain.keys()
    assert "link" not in plain["/**/kite_clock_bridge"]["ros__parameters"]


def test_kite_fly_warns_of_a_bridge_section_not_flown_and_an_outage_after_the_end(tmp_path):
    from kite_sim.cli.fly import build_config, make_parser, option_warnings

    run_file = tmp_path / "run.yaml"
    run_file.write_text("bridge: {on_timeout: hold}\n")
    args = make_parser().parse_args(["--transport", "inprocess", "--config", str(run_file)])
    cfg = build_config(args)
    assert not cfg.bridge_in_loop and "bridge" not in cfg.to_dict()
    assert ("--config's bridge section (on_timeout) is not flown: no bridge is in the loop without a fallback or a "
            "link outage (--fallback, --link-outage)") in option_warnings(args, cfg)
    args = make_parser().parse_args(["--transport", "inprocess", "--link-outage", "70:80", "--duration", "60"])
    assert ("--link-outage 70:80: it would begin after the run ends (--duration 60); the bridge is in the loop all "
            "the same") in option_warnings(args, build_config(args))
    args = make_parser().parse_args(["--transport", "inprocess", "--link-lost", "data", "--fallback", "pi"])
    assert ("--link-lost data without --link-outage: nothing is lost (it says which way an outage loses the link)"
            in option_warnings(args, build_config(args)))


def test_the_fallbacks_watchdog_keeps_it_flying_through_gaps_in_the_kites_data():
    """A review: the in-process fallback had no watchdog, so a gap in the data longer than the
    bridge's fallback_timeout dropped the kite to the fail-safe, where kite-controller's own
    watchdog keeps kite/steering_fallback coming (its stale commands from measurement_timeout
    on). 60 % of the samples lost, fallback_timeout 0.6 s: no timeout; without the watchdog's
    commands there is one."""
    sections = {"simulation": {"duration": 80.0, "fallback": "adaptive", "link_outage": OUTAGE},
                "sensors": {"dropout_probability": 0.6}, "bridge": {"fallback_timeout": 0.6}}
    loop = ClosedLoop(SimulationConfig.from_dict(sections)).run()
    s = loop.summary()
    assert s["status"] == "completed" and s["fallback_stale_commands"] > 0
    assert s["bridge_counters"]["timeouts"] == 0 and s["bridge_counters"]["fallback_takeovers"] >= 1
    deaf = ClosedLoop(SimulationConfig.from_dict(sections))

    class Silent:  # the fallback's watchdog, never due
        def __init__(self, wd):
            self.wd = wd

        def due(self, now):
            return False

        def __getattr__(self, name):
            return getattr(self.wd, name)

    deaf._fallback_watchdog = Silent(deaf._fallback_watchdog)
    assert deaf.run().summary()["bridge_counters"]["timeouts"] > 0


def test_an_inprocess_bag_holds_the_bridges_commands_in_the_type_it_sends(tmp_path):
    """bridge.message float64: the bag's actuator/command is std_msgs/Float64 (its commands had
    been written under the contract table's Float64MultiArray schema, which no reader could
    decode), each the map of the steering the bridge sent."""
    from rosbags.highlevel import AnyReader

    from kite_sim.rundir import run_to_directory

    cfg = SimulationConfig.from_dict({"simulation": {"duration": 2.0, "fallback": "pi"},
                                      "bridge": {"message": "float64", "scale": -2.0, "offset": 0.1}})
    run_to_directory(cfg, tmp_path / "run", plots=False)
    with AnyReader([tmp_path / "run" / "bag"]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types["/actuator/command"] == "std_msgs/msg/Float64"
        sent = [reader.deserialize(raw, c.msgtype).data
                for c, _, raw in reader.messages([c for c in reader.connections if c.topic == "/actuator/command"])]
        steering = [reader.deserialize(raw, c.msgtype).data
                    for c, _, raw in reader.messages([c for c in reader.connections if c.topic == "/kite/steering"])]
    # standby: every command forwarded, ramped from neutral at the start (the first ones)
    assert len(sent) == len(steering) == 21
    mapped = [x == 0.1 - 2.0 * u for x, u in zip(sent, steering)]
    assert sum(mapped) >= 15 and all(mapped[mapped.index(True):]), mapped

