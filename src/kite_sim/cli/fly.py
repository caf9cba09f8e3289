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
from pathlib import Path

from kite_msgs_py.config import ConfigError

__all__ = ["main", "build_config", "make_parser"]


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kite-fly", description="Fly the kite along the figure eight and record the run.")
    p.add_argument("--transport", choices=("ros", "inprocess"), default="ros",
                   help="ros: three ROS 2 node processes in sim-time lockstep; inprocess: same objects, no ROS")
    p.add_argument("--config", type=Path, help="YAML run configuration (sections simulation, plant, wind, "
                   "turbulence, sensors, controller); options below override it")
    p.add_argument("--duration", type=float, help="simulated time [s] (default 60)")
    p.add_argument("--controller", choices=("adaptive", "pi", "none"), help="steering law (default adaptive)")
    p.add_argument("--turbulence", type=float, metavar="SIGMA",
                   help="turbulence intensity on all three axes [m/s] (simplified Dryden unless --config chose a "
                        "model; default 0)")
    p.add_argument("--correlation-rate", type=float, metavar="DELTA", help="turbulence correlation rate δ [1/s] (default 1.0)")
    p.add_argument("--latency", type=float, metavar="S", help="measurement latency [s] (default 0)")
    p.add_argument("--latency-jitter", type=float, metavar="S",
                   help="each measurement set waits a further uniform random [0, S] on top of --latency, in "
                        "order (sensors.latency_jitter; default 0)")
    p.add_argument("--actuation-latency", type=float, metavar="S", help="command latency [s] (default 0)")
    p.add_argument("--dropout", type=float, metavar="P",
                   help="probability that a measurement sample is lost (sensors.dropout_probability, 0 <= P < 1; "
                        "default 0); a gap longer than controller.measurement_timeout makes the controller's "
                        "watchdog act (on_stale), at the same instants on both transports")
    p.add_argument("--compensate-latency", nargs="?", const="known", choices=("known", "measured"),
                   help="adaptive law: compensate the loop's dead time (thesis §6.2's short-horizon prediction). "
                        "known (the default): controller.dead_time = measurement (nominal: --latency, no "
                        "jitter) + actuation latency; measured: "
                        "the controller measures the sets' age itself (dead_time_source = measured) and is told "
                        "only the actuation latency")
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
                   help="elevation of the figure eight's start point [deg]; the curve spans ±5.3° around it and the "
                        "kite starts there (controller.reference_elevation, in rad; default 30)")
    p.add_argument("--move-reference", action="append", metavar="T:AZ:EL",
                   help="move the figure eight's start to azimuth AZ, elevation EL [deg] T s after the first set "
                        "answered, at controller.reference_slew_rate (default 0.01 rad/s), the law kept; repeat for a "
                        "plan (controller.reference_moves; kite-controller applies it as a change of its "
                        "reference_azimuth/_elevation)")
    p.add_argument("--reel-speed", type=float, metavar="M_S", help="reel speed, reel-out positive [m/s] (default 0)")
    p.add_argument("--reel-start", type=float, metavar="S",
                   help="the winch starts reeling at this sim time [s] (default 0; Fig 5.3 runs: 30, after settling)")
    p.add_argument("--winch", choices=("speed", "tension", "pumping"),
                   help="speed: reel at --reel-speed; tension: pay out up to --reel-speed as the ground tether force "
                        "rises through simulation.winch_force_low..high (default 2000..3000 N), at most 2 m/s²; "
                        "pumping: pumping cycles from --reel-start, reel-out as tension up to the longer of "
                        "--pumping-lengths, then depowered (--power-in) and reel-in at --reel-in-speed down to the "
                        "shorter (default speed)")
    p.add_argument("--pumping-lengths", metavar="LOW:HIGH",
                   help="pumping winch: tether lengths at which reel-in ends and reel-out ends [m] "
                        "(simulation.pumping_length_low/_high; default 300:400)")
    p.add_argument("--reel-in-speed", type=float, metavar="M_S",
                   help="pumping winch: reel-in speed [m/s] (simulation.pumping_reel_in_speed; default 2)")
    p.add_argument("--power-in", type=float, metavar="RAD",
                   help="pumping winch: power setting while reeling in [rad] (simulation.pumping_power_in; "
                        "default -0.2)")
    p.add_argument("--reel-ramp", type=float, metavar="S",
                   help="the winch reaches --reel-speed this long after --reel-start, in equal steps at the samples "
                        "[s] (default 0: a step)")
    p.add_argument("--tether", choices=("chain", "spring_damper", "constraint"), help="tether model (default chain)")
    p.add_argument("--seed", type=int, help="seed of turbulence and sensor noise (default 0)")
    p.add_argument("--cycles", type=float, help="stop after this many figure eights past settling")
    p.add_argument("--out", type=Path, help="run directory (default runs/<timestamp>)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--realtime", action="store_true", help="ros transport: run against the wall clock at 10 Hz (HIL rehearsal)")
    p.add_argument("--viz", action="store_true",
                   help="also record the view of kite-viz (viz/* topics for RViz 2 or Foxglove, frame 'ground') and "
                        "the tether's shape (sim/tether) in the bag; on the ros transport kite-viz runs in the graph")
    p.add_argument("--json", action="store_true", help="print the summary as JSON only")
    return p


def build_config(args: argparse.Namespace):
    """The run configuration from ``--config`` and the command-line overrides."""
    from kite_sim.runner import SimulationConfig, check_pumping_power, load_simulation_config

    cfg = load_simulation_config(args.config) if args.config else SimulationConfig()
    settings = {}
    for opt, field in (("duration", "duration"), ("controller", "controller"), ("actuation_latency", "actuation_latency"),
                       ("reel_speed", "reel_speed"), ("reel_start", "reel_start"), ("reel_ramp", "reel_ramp"),
                       ("winch", "winch"), ("reel_in_speed", "pumping_reel_in_speed"),
                       ("power_in", "pumping_power_in"),
                       ("seed", "seed"), ("cycles", "cycles")):
        value = getattr(args, opt)
        if value is not None:
            settings[field] = value
    if args.pumping_lengths is not None:
        settings["pumping_length_low"], settings["pumping_length_high"] = _pair(
            "--pumping-lengths", args.pumping_lengths, "LOW:HIGH in metres, e.g. 300:400")
    if settings:
        cfg = cfg.replace(settings=cfg.settings.replace(**settings))
    turb = {}
    if args.turbulence is not None:
        turb.update(sigma_longitudinal=args.turbulence, sigma_lateral=args.turbulence, sigma_vertical=args.turbulence)
        # σ on all three axes; a --config that chose a turbulence model (e.g. full Dryden) keeps it
        if args.turbulence > 0 and cfg.turbulence.model == "none":
            turb["model"] = "simplified_dryden"
    if args.correlation_rate is not None:
        turb["correlation_rate"] = args.correlation_rate
    if turb:
        cfg = cfg.replace(turbulence=cfg.turbulence.replace(**turb))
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
        else:
            extra = {"dead_time": cfg.sensors.latency + cfg.settings.actuation_latency, "dead_time_source": "fixed"}
        cfg = _with_controller(cfg, **extra)
    if args.reference_elevation is not None:
        from kite_controller.controller import TrackingConfig

        meta = {f.name: f.metadata for f in dataclasses.fields(TrackingConfig)}["reference_elevation"]
        lo, hi = math.degrees(meta["ge"]), math.degrees(meta["lt"])
        if not lo <= args.reference_elevation < hi:  # said in the option's degrees (nan fails too)
            raise ConfigError(f"--reference-elevation = {args.reference_elevation!r} is out of range: must be "
                              f">= {lo:.2f} and < {hi:.2f} [deg]")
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
    # validated now, as the combination flies: the options may have made a controller section
    # the chosen law refuses (--controller pi over a file's adaptive settings), a dead time out
    # of range, or a supervised run that reels: one line, not a traceback mid-run
    cfg.make_controller()
    check_pumping_power(cfg.settings, cfg.plant.kite.power_setting)
    return cfg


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


def _print_summary(summary: dict, out: Path | None) -> None:
    keys = ("status", "controller", "duration_s", "settle_s", "mean_tracking_error", "max_tracking_error",
            "mean_cross_track_error", "cycles",
            "turbulence", "correlation_rate", "latency", "latency_jitter", "steering_max_abs", "stale_commands",
            "realtime_factor")
    if "pumping_cycles" in summary:  # a run that reeled
        keys += ("tether_length_end_m", "winch_energy_out_J", "winch_energy_in_J", "pumping_cycles",
                 "pumping_mean_power_W")
    print("kite-fly summary")
    for k in keys:
        v = summary.get(k)
        if isinstance(v, float):
            v = f"{v:.6g}"
        print(f"  {k:22s} {v}")
    if out is not None:
        print(f"  {'run directory':22s} {out}")
        print(f"  {'bag':22s} {out / summary.get('bag', 'bag')}")
        for name in summary.get("plots", []):
            print(f"  {'plot':22s} {out / name}")


def _point_latest(out: Path) -> None:
    """Keep ``runs/latest`` pointing at the newest default run directory."""
    link = out.parent / "latest"
    try:
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(out.name)
    except OSError:
        pass


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:
        # Ctrl-C before a run installed its own handler (imports, config, graph start-up):
        # nothing was flown, so there is nothing to keep — one line, not a traceback
        print("kite-fly: interrupted before the run started", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    args = make_parser().parse_args(argv)
    if args.realtime and args.transport != "ros":  # the in-process loop has no wall clock to keep
        print(f"kite-fly: --realtime needs --transport ros (it is {args.transport})", file=sys.stderr)
        return 2
    try:
        cfg = build_config(args)
    except (ConfigError, ValueError) as exc:
        print(f"kite-fly: {exc}", file=sys.stderr)
        return 2
    out = args.out or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file in the way, no permission, ...
        print(f"kite-fly: cannot use {str(out)!r} as the run directory: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if (out / "bag").exists():
        print(f"kite-fly: run directory {out} already holds a bag; choose another --out", file=sys.stderr)
        return 2
    if args.transport == "ros":
        try:
            from kite_sim.ros_fly import run_ros  # the ROS stack (issue 5)
        except ImportError:
            print("kite-fly: the ROS transport is not available in this build; use --transport inprocess",
                  file=sys.stderr)
            return 2
        summary = run_ros(cfg, out, realtime=args.realtime, plots=not args.no_plots, viz=args.viz)
    else:
        from kite_sim.rundir import run_to_directory

        try:
            summary = run_to_directory(cfg, out, progress=True, plots=not args.no_plots, viz=args.viz)
        except KeyboardInterrupt:
            print(f"\nkite-fly: interrupted; {out} keeps what was flown (summary.json says status interrupted)",
                  file=sys.stderr)
            return 130
    summary.pop("_loop", None)
    if args.out is None:
        _point_latest(out)
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    else:
        _print_summary(summary, out)
    return 0 if summary.get("status") == "completed" else 1


if __name__ == "__main__":
    sys.exit(main())
