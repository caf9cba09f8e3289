"""``kite-fly``: fly the kite and write a run directory (summary, bag, plots).

Examples::

    kite-fly --duration 60                       # ROS stack (default transport)
    kite-fly --transport inprocess --turbulence 1.2 --seed 3 --out runs/gusty
    kite-fly --transport inprocess --controller pi --latency 0.1
    kite-fly --config my_run.yaml --out runs/custom

Exit status 0 only when the run completed (not crashed or diverged); 2 for bad options.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import traceback
from pathlib import Path

from kite_msgs_py import entry, topics
from kite_msgs_py.config import ConfigError
from kite_sim import stopsignals
from kite_sim.config import LINK_LOST

__all__ = ["main", "build_config", "make_parser", "option_warnings", "result_notes"]


def make_parser() -> argparse.ArgumentParser:
    from kite_msgs_py.config import range_text
    from kite_sim.runner import RunSettings
    from kite_sim.sensors import SensorConfig
    from kite_sim.turbulence import TurbulenceConfig

    def run(name: str) -> str:  # the range the validation allows, as its refusal says it
        return range_text(RunSettings, name)

    p = argparse.ArgumentParser(prog="kite-fly", description="Fly the kite along the figure eight and record the run.")
    p.add_argument("--transport", choices=("ros", "inprocess"), default="ros",
                   help="ros: the ROS 2 graph (plant, sensors, controller, recorder node processes; more with "
                        "--viz, --ins, --wall-clock) in sim-time lockstep; inprocess: same objects, no ROS (default ros)")
    p.add_argument("--config", type=Path, help="YAML run configuration (sections simulation, plant, wind, "
                   "turbulence, sensors, controller, bridge); options below override it")
    p.add_argument("--duration", type=float, metavar="S", help=f"simulated time, {run('duration')} (default 60)")
    p.add_argument("--controller", choices=("adaptive", "pi", "none"),
                   help="steering law (default adaptive; none: open loop, the steering held at 0)")
    p.add_argument("--turbulence", type=float, metavar="SIGMA",
                   help="turbulence intensity on all three axes, "
                        f"{range_text(TurbulenceConfig, 'sigma_longitudinal')} (simplified Dryden unless --config "
                        "chose a model; default 0)")
    p.add_argument("--correlation-rate", type=float, metavar="DELTA",
                   help=f"turbulence correlation rate δ, {range_text(TurbulenceConfig, 'correlation_rate')} and, "
                        "with turbulence, <= 0.1/turbulence.grid_step (10 1/s at the default grid) (default 1.0)")
    p.add_argument("--latency", type=float, metavar="S",
                   help=f"measurement latency, {range_text(SensorConfig, 'latency')} (default 0)")
    p.add_argument("--latency-jitter", type=float, metavar="S",
                   help="each measurement set waits a further uniform random [0, S] on top of --latency, in "
                        f"order, {range_text(SensorConfig, 'latency_jitter')} (sensors.latency_jitter; default 0)")
    p.add_argument("--actuation-latency", type=float, metavar="S",
                   help=f"delay from command to actuator, {run('actuation_latency')} (default 0)")
    p.add_argument("--dropout", type=float, metavar="P",
                   help="probability that a measurement sample is lost (sensors.dropout_probability, "
                        f"{range_text(SensorConfig, 'dropout_probability')}; default 0); a gap longer than "
                        "controller.measurement_timeout makes the controller's watchdog act (on_stale), at the "
                        "same instants on both transports")
    p.add_argument("--compensate-latency", nargs="?", const="known", choices=("known", "measured"),
                   help="adaptive law: compensate the loop's dead time (thesis §6.2's short-horizon prediction). "
                        "known (the default): controller.dead_time = measurement (nominal: --latency, no "
                        "jitter) + actuation latency; measured: "
                        "the controller measures the sets' age itself (dead_time_source = measured) and is told "
                        "only the actuation latency")
    p.add_argument("--law-values", choices=tuple(LAW_VALUES),
                   help="adaptive law: whose values it flies under the run's controller section. tuned "
                        "(the default): kitetrack's tuned profile (I 2.0, estimator error at the interval's end, "
                        "2-s preview, kite_mass of the plant); thesis: the thesis' §5.3 values (THESIS_VALUES: "
                        "I 0.1, kite_mass 20 kg, interpolated estimator error, no preview, no sign projection); "
                        "printed: the law as printed (PRINTED_LAW_VALUES: the thesis' values and also s_c of "
                        "Definition 4.2.1 exactly, no reference lead, sin w of (4.4)); docs/controller.md")
    p.add_argument("--supervise", action="store_true",
                   help="adaptive law: the model-predictive supervisor re-chooses a bias of the law's error every "
                        "0.5 s from 4-s rollouts of the law on a model of the kite (controller.supervisor = "
                        "model_predictive; the run's plant is the model; each choice acts supervisor_delay = 0.4 s "
                        "after the sample it starts from, so kite-controller computes it beside the loop; with "
                        "--compensate-latency the model flies the dead time too; ~2.5-6x real time in-process)")
    p.add_argument("--reference-direction", choices=("thesis", "reversed"),
                   help="thesis: the figure eight of (5.1), climbing through the crossing; reversed: the same curve "
                        "flown the other way, diving through the crossing (controller.reference_direction; "
                        "default thesis)")
    p.add_argument("--reference-elevation", type=float, metavar="DEG",
                   help=f"elevation of the figure eight's start point, {_elevation_range_deg()}; the "
                        "curve spans ±5.3° around it and the kite starts there (controller.reference_elevation, in "
                        "rad; default 30)")
    p.add_argument("--move-reference", action="append", metavar="T:AZ:EL",
                   help="move the figure eight's start to azimuth AZ (-180..180 deg), elevation EL (as "
                        "--reference-elevation) T s after the first set answered, at controller.reference_slew_rate "
                        "(default 0.01 rad/s), the law kept; repeat for a plan (controller.reference_moves; "
                        "kite-controller applies it as a change of its reference_azimuth/_elevation)")
    p.add_argument("--reel-speed", type=float, metavar="M_S",
                   help=f"reel speed, reel-out positive, {run('reel_speed')} (default 0): the speed winch's speed; "
                        "the tension and pumping winches' largest reel-out speed (pumping needs it > 0)")
    p.add_argument("--reel-start", type=float, metavar="S",
                   help=f"the winch starts reeling at this sim time, {run('reel_start')} (default 0; Fig 5.3 runs: "
                        "30, after settling)")
    p.add_argument("--winch", choices=("speed", "tension", "pumping"),
                   help="speed: reel at --reel-speed; tension: pay out up to --reel-speed as the ground tether force "
                        "rises through simulation.winch_force_low..high (default 2000..3000 N), at most 2 m/s²; "
                        "pumping: pumping cycles from --reel-start, reel-out as tension up to the longer of "
                        "--pumping-lengths, then depowered (--power-in) and reel-in at --reel-in-speed down to the "
                        "shorter (default speed)")
    p.add_argument("--pumping-lengths", metavar="LOW:HIGH",
                   help="pumping winch: tether lengths at which reel-in ends and reel-out ends, each "
                        f"{run('pumping_length_low')}, LOW < HIGH (simulation.pumping_length_low/_high; default "
                        "300:400; the tether starts at plant.tether.length, 300 m)")
    p.add_argument("--reel-in-speed", type=float, metavar="M_S",
                   help=f"pumping winch: reel-in speed, {run('pumping_reel_in_speed')} "
                        "(simulation.pumping_reel_in_speed; default 2)")
    p.add_argument("--power-in", type=float, metavar="RAD",
                   help=f"pumping winch: power setting while reeling in, {run('pumping_power_in')}, below the "
                        "reel-out one (plant.kite.power_setting, 0.01: lower is depowered; "
                        "simulation.pumping_power_in; default -0.2)")
    p.add_argument("--reel-in-min-airspeed", type=float, metavar="M_S",
                   help=f"pumping winch: while reeling in, power the kite up again (reeling in on) once its "
                        f"airspeed is below this, {run('pumping_min_airspeed')}, until it is "
                        "simulation.pumping_airspeed_margin (2 m/s) above (simulation.pumping_min_airspeed; "
                        "default 0: never)")
    p.add_argument("--reel-ramp", type=float, metavar="S",
                   help="speed winch: it reaches --reel-speed in equal steps at the samples over this long, the "
                        "first at --reel-start (full speed one sample before its end), "
                        f"{run('reel_ramp')} (default 0: a step)")
    p.add_argument("--fallback", choices=("none", "adaptive", "pi"),
                   help="a fallback controller on the kite's computer (kite-controller --role fallback), "
                        "in hot standby on every set; kite-actuator-bridge (in the loop then, section bridge) flies "
                        "its commands while the ground controller's are silent (simulation.fallback; default none; "
                        "ros: with --realtime, the nodes themselves)")
    p.add_argument("--link-outage", metavar="START:END",
                   help="the link between the ground controller and the kite is lost from START to END "
                        "[s of sim time] (its sets and commands lost then); kite-actuator-bridge in the loop flies "
                        "the fallback's commands, or its fail-safe (simulation.link_outage; default none; ros: with "
                        "--realtime --wall-clock, kite-clock-bridge is the link)")
    p.add_argument("--link-lost", choices=LINK_LOST,
                   help="what --link-outage loses: both ways (default); data, the kite's sets to the ground "
                        "controller only (its commands, its watchdog's held ones among them, still reach the kite); "
                        "commands, its commands to the kite only (simulation.link_lost)")
    p.add_argument("--tether", choices=("chain", "spring_damper", "constraint"), help="tether model (default chain)")
    p.add_argument("--seed", type=int, help=f"seed of turbulence and sensor noise, {run('seed')} (default 0)")
    p.add_argument("--cycles", type=float,
                   help=f"stop after this many figure eights past settling, {run('cycles')} (default: none, "
                        "fly --duration); --duration still ends the run")
    p.add_argument("--out", type=Path, help="run directory (default runs/<timestamp>); runs/latest points at the "
                   "newest run directory in runs/")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--realtime", action="store_true", help="ros transport: pace the sim to the wall clock, the sensors' rate in real time (HIL rehearsal)")
    p.add_argument("--wall-clock", action="store_true",
                   help="with --realtime: fly kite-controller on the wall clock as on hardware (use_sim_time false, "
                        "its stamp check on), behind kite-clock-bridge, which maps the graph's sim-time stamps to the "
                        "wall clock and back")
    p.add_argument("--ins", action="store_true",
                   help="ros transport: kite-sensors reports as an INS in the kite would (nav_msgs/Odometry, "
                        "sensor_msgs/Imu, a wind estimate) and kite-nav-adapter makes the measurement sets of it, as "
                        "on hardware")
    p.add_argument("--viz", action="store_true",
                   help="also record the view of kite-viz (viz/* topics for RViz 2 or Foxglove, frame 'ground') and "
                        "the tether's shape (sim/tether) in the bag; on the ros transport kite-viz runs in the graph")
    p.add_argument("--json", action="store_true", help="print the summary as JSON only")
    return p


def _law_values() -> dict[str, dict]:
    """``--law-values``: the adaptive law's value sets (the runner fills in the tuned one)."""
    from kite_controller.adaptive import PRINTED_LAW_VALUES, THESIS_VALUES

    return {"tuned": {}, "thesis": THESIS_VALUES, "printed": PRINTED_LAW_VALUES}


LAW_VALUES = ("tuned", "thesis", "printed")


def build_config(args: argparse.Namespace):
    """The run configuration from ``--config`` and the command-line overrides."""
    from kite_sim.runner import SimulationConfig, load_simulation_config

    cfg = load_simulation_config(args.config) if args.config else SimulationConfig()
    if args.law_values is not None and (args.controller or cfg.settings.controller) != "adaptive":
        raise ConfigError(f"--law-values needs the adaptive law, not simulation.controller = "
                          f"{args.controller or cfg.settings.controller!r}")
    settings = {}
    for opt, field in (("duration", "duration"), ("controller", "controller"), ("actuation_latency", "actuation_latency"),
                       ("reel_speed", "reel_speed"), ("reel_start", "reel_start"), ("reel_ramp", "reel_ramp"),
                       ("winch", "winch"), ("reel_in_speed", "pumping_reel_in_speed"),
                       ("power_in", "pumping_power_in"), ("reel_in_min_airspeed", "pumping_min_airspeed"),
                       ("seed", "seed"), ("cycles", "cycles"), ("fallback", "fallback"),
                       ("link_outage", "link_outage"), ("link_lost", "link_lost")):
        value = getattr(args, opt)
        if value is not None:
            settings[field] = value
    if args.pumping_lengths is not None:
        settings["pumping_length_low"], settings["pumping_length_high"] = _pair(
            "--pumping-lengths", args.pumping_lengths, "LOW:HIGH in metres, e.g. 300:400")
    if settings:
        cfg = cfg.replace(settings=cfg.settings.replace(**settings))
    if args.law_values is not None:
        # after --controller (each replace is validated: the profile's keys are the adaptive
        # law's), under the file's controller section: what a run file sets explicitly still holds
        cfg = cfg.replace(controller={**_law_values()[args.law_values], **dict(cfg.controller)})
    turb = {}
    if args.turbulence is not None:
        turb.update(sigma_longitudinal=args.turbulence, sigma_lateral=args.turbulence, sigma_vertical=args.turbulence)
        # σ on all three axes; a --config that chose a turbulence model (e.g. full Dryden) keeps it
        if args.turbulence > 0 and cfg.turbulence.model == "none":
            turb["model"] = "simplified_dryden"
    if args.correlation_rate is not None:
        turb["correlation_rate"] = args.correlation_rate
    if turb:
        try:
            cfg = cfg.replace(turbulence=cfg.turbulence.replace(**turb))
        except ConfigError as exc:  # (it named the three fields --turbulence sets, not the option)
            given = [o for o, v in (("--turbulence", args.turbulence), ("--correlation-rate", args.correlation_rate))
                     if v is not None]
            raise ConfigError(f"{exc} (from {' and '.join(given)})") from None
    if args.latency is not None:
        cfg = cfg.replace(sensors=cfg.sensors.replace(latency=args.latency))
    if args.latency_jitter is not None:
        cfg = cfg.replace(sensors=cfg.sensors.replace(latency_jitter=args.latency_jitter))
    if args.dropout is not None:
        cfg = cfg.replace(sensors=cfg.sensors.replace(dropout_probability=args.dropout))
    if args.tether is not None:
        cfg = cfg.replace(plant=cfg.plant.replace(tether=cfg.plant.tether.replace(model=args.tether)))
    if args.compensate_latency:
        if cfg.settings.controller != "adaptive":
            raise ConfigError(f"--compensate-latency needs the adaptive law, not simulation.controller = "
                              f"{cfg.settings.controller!r}")
        if args.compensate_latency == "measured":
            extra = {"dead_time": cfg.settings.actuation_latency, "dead_time_source": "measured"}
            source = "--actuation-latency"
        else:
            extra = {"dead_time": cfg.sensors.latency + cfg.settings.actuation_latency, "dead_time_source": "fixed"}
            source = "--latency + --actuation-latency"
        try:
            cfg = _with_controller(cfg, **extra)
        except ConfigError as exc:  # named as the user gave it: they set neither dead_time nor its value
            raise ConfigError(f"{exc} (with --compensate-latency {args.compensate_latency}: {source})") from None
    if args.reference_elevation is not None:
        lo, hi = _elevation_bounds()
        # compared in the config's radians, said in the option's degrees (nan fails too)
        if not lo <= math.radians(args.reference_elevation) < hi:
            raise ConfigError(f"--reference-elevation = {args.reference_elevation!r} is out of range: must be "
                              f"{_elevation_range_deg()}")
        cfg = _with_controller(cfg, reference_elevation=math.radians(args.reference_elevation))
    if args.reference_direction is not None:
        cfg = _with_controller(cfg, reference_direction=args.reference_direction)
    if args.move_reference:
        if cfg.settings.controller == "none":
            raise ConfigError("--move-reference needs a controller, not simulation.controller = 'none' (open loop)")
        cfg = _with_controller(cfg, reference_moves=",".join(args.move_reference))
    if args.supervise:
        if cfg.settings.controller != "adaptive":
            raise ConfigError(f"--supervise needs the adaptive law, not simulation.controller = {cfg.settings.controller!r}")
        cfg = _with_controller(cfg, supervisor="model_predictive")
    # each replace above validated the combination as it flies (SimulationConfig.check): a
    # controller section the chosen law refuses (--controller pi over a file's adaptive
    # settings), a dead time out of range, a supervised run that reels is one line here
    return cfg


def _elevation_bounds() -> tuple[float, float]:
    """``controller.reference_elevation``'s bounds [rad]: >= the first, < the second."""
    from kite_controller.controller import TrackingConfig

    meta = {f.name: f.metadata for f in dataclasses.fields(TrackingConfig)}["reference_elevation"]
    return meta["ge"], meta["lt"]


def _elevation_range_deg() -> str:
    """``controller.reference_elevation``'s range in degrees, with its exact bounds in rad."""
    lo, hi = _elevation_bounds()
    return f">= {math.degrees(lo):.6g} and < {math.degrees(hi):.6g} [deg] ({lo:g} to {hi:g} rad)"


def _pair(option: str, text: str, form: str) -> tuple[float, float]:
    """Two numbers of an ``A:B`` option; ConfigError, one line, naming the option and its form."""
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise ConfigError(f"{option} = {text!r} is not valid: must be {form}") from None


def _with_controller(cfg, **fields):
    """``cfg`` with these fields set in its controller section (the others kept)."""
    return cfg.replace(controller={**dict(cfg.controller), **fields})


def _print_summary(summary: dict, out: Path | None, cfg, law_values: str | None = None) -> None:
    keys = ("status",)
    if summary.get("status") != "completed":
        keys += ("status_reason",)
    keys += ("controller", "duration_s", "settle_s", "mean_tracking_error", "max_tracking_error",
             "mean_cross_track_error", "cycles",
             "turbulence", "correlation_rate", "latency", "latency_jitter")
    if summary.get("actuation_latency"):
        keys += ("actuation_latency",)
    keys += ("steering_max_abs", "stale_commands", "realtime_factor")
    if "pumping_cycles" in summary:  # a run that reeled
        keys += ("tether_length_end_m", "winch_energy_out_J", "winch_energy_in_J")
        if cfg.settings.winch == "pumping":
            keys += ("pumping_cycles", "pumping_mean_power_W")
            if cfg.settings.pumping_min_airspeed > 0.0:
                keys += ("pumping_reel_in_recoveries",)
    shown = {k: summary.get(k) for k in keys}
    # settings that change the run but have no figure of their own above
    law = dict(cfg.controller)
    if law_values not in (None, "tuned"):
        shown["law_values"] = law_values
    if law.get("supervisor", "none") != "none":
        shown["supervisor"] = law["supervisor"]
    if law.get("dead_time"):
        shown["dead_time"] = law["dead_time"]
    if law.get("dead_time_source", "fixed") != "fixed":
        shown["dead_time_source"] = law["dead_time_source"]
    if cfg.sensors.dropout_probability:
        shown["dropout_probability"] = cfg.sensors.dropout_probability
    if cfg.settings.winch != "speed":
        shown["winch"] = cfg.settings.winch
    if cfg.bridge_in_loop:  # who steered, and what became of the kite after the link was lost
        shown["fallback"] = cfg.settings.fallback
        for key in ("link_outage", "min_elevation_after_outage_deg", "mean_cross_track_error_outage",
                    "mean_cross_track_error_after_outage"):
            if summary.get(key) not in (None, ""):
                shown[key] = summary[key]
        for state, seconds in summary.get("bridge_state_s", {}).items():
            if state in ("fallback", "timed_out"):
                shown[f"bridge_{state}_s"] = seconds
    print("kite-fly summary")
    for k, v in shown.items():
        if isinstance(v, float):
            v = f"{v:.6g}"
        print(f"  {k:22s} {v}")
    if out is not None:
        print(f"  {'run directory':22s} {out}")
        if summary.get("bag"):  # (an error run that flew nothing has none)
            print(f"  {'bag':22s} {out / summary['bag']}")
        for name in summary.get("plots", []):
            print(f"  {'plot':22s} {out / name}")


def _config_sections(path) -> dict | None:
    """The mapping a --config file holds ({} when it sets nothing; None unreadable, which
    build_config refused in one line before this is asked)."""
    from kite_msgs_py.config import ConfigError, load_yaml

    try:
        data = load_yaml(path)
    except ConfigError:
        return None
    return {k: (v if isinstance(v, dict) else {}) for k, v in data.items()}


def option_warnings(args: argparse.Namespace, cfg) -> list[str]:
    """One line for each option given that will do nothing in this run (it is flown anyway)."""
    st = cfg.settings
    out = []
    if args.compensate_latency == "known" and cfg.sensors.latency + st.actuation_latency == 0.0:
        from kite_sim.runner import load_simulation_config

        given = dict(load_simulation_config(args.config).controller).get("dead_time", 0.0) if args.config else 0.0
        if cfg.sensors.latency_jitter > 0.0:
            out.append("--compensate-latency known compensates the nominal latency only, 0 here: the jitter is not "
                       "compensated (--compensate-latency measured measures it)")
        elif given:
            out.append(f"--compensate-latency sets controller.dead_time to 0 (--latency and --actuation-latency "
                       f"are 0), replacing --config's {given:g} s")
        else:
            out.append("--compensate-latency: the loop has no dead time (--latency and --actuation-latency are 0), "
                       "so it changes nothing")
    if getattr(args, "ins", False) and (cfg.sensors.noise_attitude > 0.0 or cfg.sensors.noise_apparent_wind > 0.0):
        out.append("--ins with attitude or apparent-wind noise: kite-nav-adapter builds the attitude from the "
                   "measured airflow and the pod axis, not from the noisy attitude, so the run is not the one "
                   "flown on the contract's topics")
    if st.winch == "speed" and st.reel_ramp > 0.0 and st.reel_speed == 0.0:
        out.append("--reel-ramp: the reel speed is 0, so the winch stands still")
    if args.reel_start is not None and st.winch == "speed" and st.reel_speed == 0.0:
        out.append("--reel-start: the reel speed is 0, so the winch stands still (--reel-speed)")
    given = _config_sections(args.config) if args.config else None
    if st.controller == "none" and given and given.get("controller"):  # (a typo in it had flown without a word; a review)
        out.append(f"--config's controller section ({', '.join(sorted(given['controller']))}) is not flown with no "
                   "controller (simulation.controller: none), nor checked")
    if given is not None and not given:
        out.append(f"--config {args.config}: the file sets nothing (empty, or comments only): the defaults fly")
    if args.correlation_rate is not None and cfg.turbulence.model == "none":
        out.append("--correlation-rate: no turbulence in this run (--turbulence SIGMA, or a turbulence model "
                   "in --config)")
    pumping_options = [name for name, value in (("--pumping-lengths", args.pumping_lengths),
                                                ("--reel-in-speed", args.reel_in_speed),
                                                ("--power-in", args.power_in),
                                                ("--reel-in-min-airspeed", args.reel_in_min_airspeed))
                       if value is not None]
    if pumping_options and st.winch != "pumping":
        out.append(f"{', '.join(pumping_options)}: only the pumping winch uses "
                   f"{'it' if len(pumping_options) == 1 else 'them'} (--winch pumping; this run: {st.winch})")
    if given and given.get("bridge") and not cfg.bridge_in_loop:  # (a review: it had gone into config.yaml, unflown)
        out.append(f"--config's bridge section ({', '.join(sorted(given['bridge']))}) is not flown: no bridge is in "
                   "the loop without a fallback or a link outage (--fallback, --link-outage)")
    outage = st.link_outage_ns if cfg.bridge_in_loop else None
    if outage is not None and outage[0] >= round(st.duration * 1e9):
        out.append(f"--link-outage {st.link_outage}: it would begin after the run ends (--duration {st.duration:g}); "
                   "the bridge is in the loop all the same")
    if st.link_lost != "both" and not st.link_outage.strip():
        out.append(f"--link-lost {st.link_lost} without --link-outage: nothing is lost (it says which way an outage "
                   "loses the link)")
    if st.winch == "tension" and st.reel_speed == 0.0:
        out.append("--winch tension with --reel-speed 0 never reels: --reel-speed is its largest reel-out speed")
    if st.winch != "speed" or st.reel_speed != 0.0:
        if st.reel_start >= st.duration:
            out.append(f"--reel-start {st.reel_start:g}: the winch would start after the run ends "
                       f"(--duration {st.duration:g})")
    if st.winch == "pumping":
        # the drum turns round at the band's ends at winch_max_acceleration: beyond them by its
        # braking distance, reeling in powered up meanwhile (at 0.2 m/s² and 3 m/s a 30-m band was
        # overshot by 22 m and the cycle lost energy; a review)
        speed = max(st.reel_speed, st.pumping_reel_in_speed)
        braking = speed * speed / (2.0 * st.winch_max_acceleration)
        band = st.pumping_length_high - st.pumping_length_low
        if braking > 0.1 * band:
            out.append(f"the winch's braking distance v²/(2a) = {braking:.3g} m at {speed:g} m/s and "
                       f"{st.winch_max_acceleration:g} m/s² is more than a tenth of the pumping band ({band:g} m): "
                       "the tether overshoots the band's ends by about that, and the cycle power suffers")
        if cfg.plant.tether.length < st.pumping_length_low:
            out.append(f"the tether's start length {cfg.plant.tether.length:g} m lies below the pumping band "
                       f"{st.pumping_length_low:g}:{st.pumping_length_high:g} m: the first stroke, from below the "
                       "band, is no pumping cycle (it is not counted as one)")
        if st.cycles:
            out.append(f"--cycles {st.cycles:g} counts figure eights past settling, not pumping cycles: the run "
                       "may end before a pumping cycle completes")
    if st.winch == "pumping" and st.pumping_length_high <= cfg.plant.tether.length:
        out.append(f"the pumping band {st.pumping_length_low:g}:{st.pumping_length_high:g} m lies below the tether's "
                   f"start length {cfg.plant.tether.length:g} m: the first stroke reels in to "
                   f"{st.pumping_length_low:g} m")
    plan = dict(cfg.controller).get("reference_moves", "") if st.controller != "none" else ""
    if plan:  # from --move-reference or the --config file
        from kite_controller.controller import parse_reference_moves

        # T counts from the first set's stamp (0); the last set released within the run is
        # stamped duration − latency
        last = st.duration - cfg.sensors.latency
        late = [entry for entry, (t, _, _) in zip(plan.replace(",", " ").split(), parse_reference_moves(plan))
                if t > last]
        if late:
            out.append(f"reference move {' '.join(late)}: due after the last set the run answers "
                       f"(t = {last:g} s: --duration {st.duration:g} − latency {cfg.sensors.latency:g}), not flown")
    if st.cycles and st.controller == "none":
        out.append("--cycles needs a controller (it counts the controller's figure eights): open loop, the run "
                   "lasts --duration")
    if st.controller == "none":
        unused = [name for name, given in (("--reference-elevation", args.reference_elevation),
                                           ("--reference-direction", args.reference_direction)) if given]
        if unused:
            out.append(f"{', '.join(unused)}: open loop (--controller none) flies no reference")
    else:
        from kite_sim.config import InitialStateConfig

        # only a run file sets it (a run's own config.yaml holds the defaults: no reason to warn)
        if cfg.plant.initial != InitialStateConfig():
            out.append("plant.initial of --config is not flown: with a controller the kite starts on the reference "
                       "at simulation.initial_speed (--controller none starts it at plant.initial)")
    return out


def result_notes(summary: dict, cfg) -> list[str]:
    """One line for each thing a user would otherwise have to dig out of the summary."""
    notes = []
    if summary.get("realtime_late_instants"):
        notes.append(f"--realtime: {summary['realtime_late_instants']} instant(s) began more than 0.1 s behind the "
                     f"wall clock (at most {summary['realtime_lag_ms_max'] * 1e-3:.3f} s): the sim fell behind and "
                     "caught up in a burst (realtime_lag_ms_max)")
    completed = summary.get("status") == "completed"
    if completed and cfg.settings.controller != "none" and summary.get("mean_tracking_error") is None:
        notes.append("J is undefined: the run ended before the first full figure eight was completed (settling, "
                     "settle_s) or right at it, so J of (5.2) has no window; fly longer (--duration)")
    if summary.get("plots_error"):
        notes.append(f"the plots could not be drawn ({summary['plots_error']}); the flight is in the bag and "
                     "summary.json (kite-analyze RUN --plots DIR draws them from the bag)")
    if summary.get("bag_complete") is False:  # (the ROS recorder stopped before it closed it: killed, or a full disk)
        notes.append(f"the bag was not closed (its recorder: ros/recorder.log): it reads as a killed writer's, up to "
                     f"its last chunk; kite_msgs_py.bag.recover({summary.get('bag', 'bag')!r}) makes it whole")
    wanted = cfg.settings.cycles
    if completed and wanted and cfg.settings.controller != "none" and (summary.get("cycles") or 0.0) < wanted:
        notes.append(f"--cycles {wanted:g} not reached: --duration ended the run after "
                     f"{summary.get('cycles') or 0.0:.3g} figure eights past settling")
    return notes


def _exit_status(summary: dict) -> int:
    """128 + the signal an interrupted run names in its status reason (130 for SIGINT)."""
    reason = summary.get("status_reason", "")
    for sig in stopsignals.STOP_SIGNALS:
        if sig.name in reason:
            return 128 + sig
    return 130


def _bag_has_messages(bag: Path) -> bool:
    """Whether ``bag`` holds a message (True when it cannot be read: keep what is unclear)."""
    try:
        from kite_msgs_py.bag import read_messages

        return next(iter(read_messages(bag)), None) is not None
    except Exception:  # noqa: BLE001 - a damaged bag may still hold a flight
        return True


def _entries(out: Path) -> dict[str, int]:
    """The names in directory ``out`` and their modification times [ns] (empty if none)."""
    try:
        return {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    except OSError:
        return {}


def _discard_unflown(out: Path, created: bool, before: dict[str, int], top: Path | None = None) -> str:
    """A run interrupted before it flew leaves nothing: the directory kite-fly created goes, or
    in a directory the user gave, what this run added to it (``before``: its entries then).
    Anything flown (a summary this run wrote, a bag with a message) stays. Returns what to tell
    the user."""
    import shutil

    now = _entries(out)
    if "summary.json" in now and now["summary.json"] != before.get("summary.json"):
        return f"{out} keeps what was flown (summary.json)"
    if "bag" not in before and (out / "bag").exists() and _bag_has_messages(out / "bag"):
        return f"{out} keeps what was flown (bag/; no summary)"
    if created:
        shutil.rmtree(top or out, ignore_errors=True)
        return f"nothing was flown; {top or out} removed"
    for name in set(now) - set(before):
        path = out / name
        shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
    changed = sorted(n for n in set(now) & set(before) if now[n] != before[n])
    return (f"nothing was flown; {out} is as it was" if not changed else
            f"nothing was flown; what the run added to {out} removed ({', '.join(changed)} rewritten)")


def _new_run_directory(runs: Path) -> Path:
    """A run directory of its own under ``runs``, named by the time (``-2``, ``-3``... after a
    name taken: two kite-fly started in one second had shared one, the second's config written
    over the first's; a review). Made here, empty."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    runs.mkdir(parents=True, exist_ok=True)
    for k in range(1, 1000):
        out = runs / (stamp if k == 1 else f"{stamp}-{k}")
        try:
            out.mkdir()
            return out
        except FileExistsError:
            continue
    raise OSError(f"no free run directory name under {runs} for {stamp}")


def _point_latest(out: Path) -> None:
    """Keep ``runs/latest`` pointing at the newest run directory in ``runs/``."""
    link = out.parent / "latest"
    try:
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(out.name)
    except OSError:
        pass


def main(argv: list[str] | None = None) -> int:
    # SIGTERM and SIGHUP stop a run as Ctrl-C does (the bag closed, the summary written); one
    # before the run started (imports, config): nothing was flown, nothing to keep, one line
    return stopsignals.stop_on_signals(_main, argv, "kite-fly: interrupted before the run started")


#: kite-fly's options that choose how a run is flown, not what: not in config.yaml, so a run
#: file does not bring them back (provenance.json keeps them, and a --config from a run
#: directory flown with others than these says so)
FLOWN_WITH = ("transport", "realtime", "wall_clock", "ins", "viz")


def _flown_otherwise(args) -> str:
    """A note when ``--config`` is a run directory's config.yaml whose run was flown with other
    :data:`FLOWN_WITH` options than this one ("" if not, or unknown): re-flying a --realtime
    --wall-clock --ins run from its config.yaml alone flew an ordinary lockstep run, unsaid (a
    review)."""
    if args.config is None:
        return ""
    try:
        record = json.loads((Path(args.config).parent / "provenance.json").read_text())
        then = record["flown_with"]
        if not isinstance(then, dict):  # (a file edited by hand: no note rather than a traceback)
            return ""
    except (OSError, ValueError, KeyError, TypeError):
        return ""
    # (not the transport: both fly the same numbers)
    differ = [name for name in FLOWN_WITH[1:] if name in then and then[name] != getattr(args, name)]
    if not differ:
        return ""
    was = ", ".join(f"{name} {then[name]!r}" for name in differ)
    return (f"{args.config} is the config of a run flown with {was} (its provenance.json: {record.get('command')}); "
            f"this run is flown with {', '.join(f'{n} {getattr(args, n)!r}' for n in differ)}: a run file holds the "
            "configuration, not how it was flown")


#: --wall-clock: what a set's transport through kite-clock-bridge may add to its age [s]
WALL_CLOCK_TRANSPORT_MARGIN_S = 0.02


def _wall_clock_latency_error(cfg) -> str:
    """Why ``cfg`` cannot fly with the controller on the wall clock ("" if it can): its stamp
    check drops every part older than ``measurement_timeout``, so sets released that late after
    their stamp (latency plus jitter, plus the bridge's hops) would not be flown (a QA pass:
    356 parts dropped, 75 answer timeouts, and the run said completed)."""
    timeout = cfg.law_config().measurement_timeout
    age = cfg.sensors.latency + cfg.sensors.latency_jitter
    if age + WALL_CLOCK_TRANSPORT_MARGIN_S < timeout:
        return ""
    return (f"--wall-clock with a sensor latency of {age:g} s (latency + jitter): kite-controller's stamp check "
            f"drops parts older than its measurement_timeout ({timeout:g} s), and sets this late (with "
            f"{WALL_CLOCK_TRANSPORT_MARGIN_S * 1e3:g} ms for the bridge's hops) would be; give "
            "controller.measurement_timeout more than that, or fly without --wall-clock")


def _main(argv: list[str] | None) -> int:
    args = make_parser().parse_args(argv)
    if args.realtime and args.transport != "ros":  # the in-process loop has no wall clock to keep
        print(f"kite-fly: --realtime needs --transport ros (it is {args.transport})", file=sys.stderr)
        return 2
    if args.ins and args.transport != "ros":
        print(f"kite-fly: --ins needs --transport ros (it is {args.transport})", file=sys.stderr)
        return 2
    if args.wall_clock and not args.realtime:
        print("kite-fly: --wall-clock needs --realtime (a controller on the wall clock flies only a sim paced to it)",
              file=sys.stderr)
        return 2
    try:
        cfg = build_config(args)
    except (ConfigError, ValueError) as exc:
        print(f"kite-fly: {exc}", file=sys.stderr)
        return 2
    if args.transport == "ros":
        from kite_sim.ros_fly import kite_computer_error  # (no ROS imported)

        if why := kite_computer_error(cfg, args.realtime, args.wall_clock):
            print(f"kite-fly: {why}", file=sys.stderr)
            return 2
    if args.wall_clock and cfg.settings.controller == "none":
        print("kite-fly: --wall-clock needs a controller (it is none)", file=sys.stderr)
        return 2
    if args.wall_clock and (why := _wall_clock_latency_error(cfg)):
        print(f"kite-fly: {why}", file=sys.stderr)
        return 2
    for line in option_warnings(args, cfg):
        print(f"kite-fly: warning: {line}", file=sys.stderr)
    if note := _flown_otherwise(args):
        print(f"kite-fly: note: {note}", file=sys.stderr)
    out = args.out
    # (the parent resolved, not the name: runs/latest, a link, resolved to the run it points at,
    # and the guard below let a run overwrite it; a review)
    in_runs = out is None or out.parent.resolve() == Path("runs").resolve()  # runs/latest follows it
    if in_runs and out is not None and out.name == "latest":
        print("kite-fly: --out runs/latest is the link to the newest run; choose another --out", file=sys.stderr)
        return 2
    # ROS 2 asked for here, before the run directory: without it none is made
    if args.transport == "ros":
        why = entry.ros_unavailable("kite-fly", ("rclpy", *topics.message_modules(viz=args.viz)),
                                    "or fly --transport inprocess, which needs no ROS")
    elif args.viz:  # the view's messages are ROS's
        why = entry.ros_unavailable("kite-fly", ("rclpy", "visualization_msgs.msg"), "--viz needs ROS 2 (fly without it)")
    else:
        why = None
    if why is None and args.transport == "ros":
        from kite_sim.ros_fly import environment_error

        why = environment_error()
        why = None if why is None else f"kite-fly: {why}"
    if why is not None:
        print(why, file=sys.stderr)
        return 2
    if args.transport == "ros":
        from kite_sim.ros_fly import run_ros  # the ROS stack (issue 5)
    else:
        from kite_sim.rundir import run_to_directory
    if out is None:  # after the checks: a refused run makes no directory
        try:
            out = _new_run_directory(Path("runs"))
        except OSError as exc:
            print(f"kite-fly: cannot make a run directory in runs/: {exc.strerror or exc}", file=sys.stderr)
            return 2
        created = True  # (made already, empty)
    else:
        created = not out.exists()
    # the topmost directory this run makes (--out a/b/c with a missing: a): all of it goes
    # with a run that flew nothing (only c went; a review)
    top = out
    while created and not top.parent.exists() and top.parent != top:
        top = top.parent
    before = {} if created else _entries(out)
    try:  # from the directory on: an interrupt before anything is flown leaves it as it was
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # a file in the way, no permission, ...
            print(f"kite-fly: cannot use {str(out)!r} as the run directory: {exc.strerror or exc}", file=sys.stderr)
            return 2
        if (out / "bag").exists():
            print(f"kite-fly: run directory {out} already holds a bag; choose another --out", file=sys.stderr)
            return 2
        from kite_sim.rundir import provenance, write_provenance

        write_provenance(out, provenance(["kite-fly", *(sys.argv[1:] if argv is None else argv)],
                                         {name: getattr(args, name) for name in FLOWN_WITH}))
        if args.transport == "ros":  # it installs its own handlers while the graph runs
            summary = run_ros(cfg, out, realtime=args.realtime, plots=not args.no_plots, viz=args.viz,
                              wall_clock=args.wall_clock, ins=args.ins)
        else:
            summary = run_to_directory(cfg, out, progress=True, plots=not args.no_plots, viz=args.viz)
    except KeyboardInterrupt as exc:
        with stopsignals.ignored():  # a second Ctrl-C must not cut the clean-up short
            what = _discard_unflown(out, created, before, top)
            if args.json and what.endswith("(summary.json)"):  # what was flown, as a run that ended prints it
                try:
                    print((out / "summary.json").read_text().strip(), flush=True)
                except OSError:
                    pass
        print(f"\nkite-fly: interrupted; {what}", file=sys.stderr)
        return stopsignals.exit_status(exc)
    except OSError as exc:  # the run directory could not take the summary (a full disk, ...), or another file
        kept = _discard_unflown(out, created, before, top)
        inside = exc.filename is not None and Path(str(exc.filename)).resolve().is_relative_to(out.resolve())
        what = (f"cannot write the run directory {str(out)!r}" if exc.filename is None or inside
                else f"{exc.filename}")
        print(f"kite-fly: error: {what}: {exc.strerror or exc}; {kept}", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - in-process: a failure in the flight, one line (summary.json says it)
        where = traceback.extract_tb(exc.__traceback__)[-1]
        kept = _discard_unflown(out, created, before, top)
        print(f"kite-fly: error: the flight failed: {type(exc).__name__}: {exc} (at {Path(where.filename).name}:"
              f"{where.lineno}); {kept}", file=sys.stderr)
        return 1
    try:
        return _report(args, cfg, out, in_runs, summary)
    except KeyboardInterrupt as exc:  # while the summary is printed: the run is complete on disk
        print(f"\nkite-fly: interrupted; {out} holds the run", file=sys.stderr)
        return stopsignals.exit_status(exc)


def _report(args, cfg, out: Path, in_runs: bool, summary: dict) -> int:
    """Print what a run gave (its summary, notes); the exit status."""
    summary.pop("_loop", None)
    interrupted = summary.get("status") == "interrupted"
    if in_runs and not interrupted and (out / "bag").exists():  # (not to a run that flew nothing: a domain taken)
        _point_latest(out.resolve())
    if args.json:  # (also interrupted: a pipeline into jq had got nothing although summary.json holds the run)
        from kite_sim.rundir import summary_json

        print(summary_json(summary))
    if interrupted:  # as the in-process run: 128 + the signal
        return _exit_status(summary)
    if not args.json:
        _print_summary(summary, out, cfg, args.law_values)
    for line in result_notes(summary, cfg):
        print(f"kite-fly: note: {line}", file=sys.stderr)
    return 0 if summary.get("status") == "completed" else 1


if __name__ == "__main__":
    sys.exit(main())
