"""``kite-identify RUN_OR_BAG``: the side-force control derivative C_y and the actuation delay
of a kite, from a bag of its flight (thesis §5.4; :mod:`kite_controller.identification`).

The adaptive law starts from estimates of the kite's control derivatives (``initial_cy``, for
the ``kite_mass``, ``kite_area`` and ``air_density`` it is told of). On hardware nobody knows
them: fly the kite under a pilot (or the PI law) with ``kite-record`` on, then

    kite-identify flights/kite1-20270101-1200 --kite-mass 35 --kite-area 25
    kite-identify flights/kite1-20270101-1200 --kite-mass 35 --kite-area 25 --params-out kite1_cy.yaml

prints C_y with its standard error, the side-force coefficient at zero steering (the trim), the
interval of actuation delays that explain the side force best (the commands' log times to their
effect: the actuator's latency and lag, with any offset between the recorder's and the sensor's
clocks) and the fit's quality, and writes the parameters for ``kite-controller --params-file``.
The bag needs the five measurement topics and ``kite/steering``, and steering that varied.

A kite-fly run directory is read with its own configuration: the mass, area and density of the
law it flew (for a PI run, the mass the simulated side force moves), steering beyond the plant's
limit left out as the plant refused it. ``--steering-topic`` fits against another record of the
steering (std_msgs/Float64, rad, the contract's sign: a pod driver's of what it applied under a
pilot, whose commands do not pass through kite/steering). ``--start`` / ``--end`` (seconds after
the first set's stamp) cut the flight, ``--delay S`` fixes the delay instead of scanning
``--min-delay`` … ``--max-delay`` (−0.5 … 1 s, reaching lower by itself when the sets were
logged later after their stamps), ``--max-command-age`` (0.5 s) is how long a command stays in
effect (a steering topic published only on change needs more), ``--node`` names the controller
in the parameter file. Exit status 0 after a fit; 1 when the fit must not fly the law
(:meth:`kite_controller.identification.SideForceFit.problem`: steering in too few stretches,
no clear side force from it, delays at the scan's end or spread wide, a negative C_y: an
actuator that steers the wrong way round), said in one line and no ``--params-out`` written;
2 (one line) when the input or a value is refused or the data cannot fix C_y.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import sys
from pathlib import Path
from typing import Any


__all__ = ["identify", "main"]


def _run_defaults(config) -> dict[str, float]:
    """The law's kite_mass / kite_area / air_density of a run's SimulationConfig (None: none)."""
    if config is None:
        return {}
    law = config.law_config()
    out = {"kite_mass": config.side_force_mass()}
    for name in ("kite_mass", "kite_area", "air_density"):
        if law is not None and hasattr(law, name):
            out[name] = getattr(law, name)
    return out


def identify(path: str | Path, namespace: str | None = None, overrides: dict[str, Any] | None = None,
             delay: float | None = None, start: float | None = None, end: float | None = None,
             use_config: bool = True, steering_topic: str | None = None) -> dict[str, Any]:
    """The fit's figures for a run or bag, as ``--json`` prints them."""
    from kite_controller.identification import IdentificationConfig, identify_side_force
    from kite_msgs_py import topics
    from kite_sim import bagrun
    from kite_sim.cli.analyze import open_bag

    if start is not None and end is not None and end < start:
        raise ValueError(f"--end {end:g} is out of range: must be >= --start {start:g} [s]")
    bag, cfg_path, names, namespace, run = open_bag(path, namespace, None if use_config else False)
    simulated = run is not None
    config = IdentificationConfig.from_dict({**_run_defaults(run), **(overrides or {})})
    steering_topic = topics.STEERING if steering_topic is None else steering_topic
    if not steering_topic.strip("/"):
        raise ValueError(f"--steering-topic {steering_topic!r} is not allowed: must be a topic name")
    steering = topics.absolute(steering_topic, namespace)
    if steering in {topics.absolute(t, namespace) for t in topics.MEASUREMENT_TOPICS}:
        raise ValueError(f"--steering-topic {steering_topic} is a measurement topic, not the steering")
    if steering not in names:
        raise ValueError(f"{bag} has no {steering} (the steering to fit the side force against; the bag has "
                         f"{', '.join(sorted(names)) or 'no topic'})")
    data, counts = bagrun.flight_data_from_bag(bag, namespace, simulated=simulated, steering_topic=steering_topic)
    if not counts["sets"]:
        raise ValueError(f"{bag} holds no complete measurement set under {namespace or '/'} (the five topics "
                         "kite/position, kite/velocity, kite/acceleration, kite/apparent_wind, kite/attitude of one stamp)")
    if not counts["commands"]:
        why = counts.get("steering_types")
        raise ValueError(f"{bag} holds no steering on {steering} that was flown"
                         + (f" (its messages are {why}, not std_msgs/msg/Float64)" if why else "")
                         + ": nothing to fit the side force against")
    windowed = data.window(start, end)
    if (start is not None or end is not None) and not len(windowed.stamp_ns):
        span = (data.stamp_ns[-1] - data.stamp_ns[0]) * 1e-9
        raise ValueError(f"no measurement set is stamped within --start {start if start is not None else 0:g} / --end "
                         f"{end if end is not None else span:g} s of the first (the sets span {span:g} s)")
    lags = windowed.release_lags_s()
    if lags is not None and "min_delay" not in (overrides or {}) and delay is None:
        # a command acts at the earliest when the set it answers is complete: the log times run
        # ahead of the stamps by at most the smallest lag, so the scan reaches down to its negative
        low, median, high = lags
        said = (f"the measurement sets' log times lie {low:.6g} to {high:.6g} s (median {median:.6g} s) after their "
                "stamps")
        if low > 1000.0 or high < -1000.0:
            raise ValueError(f"{said}: the bag's log times and the sensor's stamps are on two different clocks (a bag "
                             "of sim time against a sensor's wall clock?), which no delay scan can bridge")
        if -low - 0.1 < -10.0:
            raise ValueError(f"{said}: the recorder's clock runs so far ahead of the sensor's that the delay scan would "
                             "have to start below -10 s; synchronise the clocks (chrony, PTP)")
        if -low - 0.1 < config.min_delay:
            config = dataclasses.replace(config, min_delay=round(-low - 0.1, 3))
    fit = identify_side_force(windowed, config, delay=delay)
    return {"bag": str(bag), "namespace": namespace, "config": str(cfg_path) if cfg_path else None,
            "steering_topic": steering, **fit.as_dict(), "message_counts": dict(counts),
            "parameters": fit.parameters(), "problem": fit.problem(), "notes": fit.notes()}


def params_yaml(parameters: dict[str, float], node: str = "kite_controller") -> str:
    """The kite-controller parameter file (rcl's format) of ``parameters``, for the node named
    ``node`` in any namespace."""
    lines = [f"/**/{node}:", "  ros__parameters:"]
    lines += [f"    {name}: {float(value)!r}" for name, value in parameters.items()]
    return "\n".join(lines) + "\n"


def _table(s: dict[str, Any]) -> str:
    lo, hi = s["delay_range_s"]
    c_lo, c_hi = s["delay_consistent_s"]
    left = ", ".join(f"{n} {why.replace('_', ' ')}" for why, n in s["left_out"].items() if n)
    error = s["cy_standard_error"]
    rows = [
        ("samples", f"{s['samples']}" + (f" (left out: {left})" if left else "")),
        ("actuation delay", f"{lo:.3f} s (given)" if hi <= lo else
         f"{lo:.3f} to {hi:.3f} s after the command's log time (no other delay fits as well)" if (c_lo, c_hi) == (lo, hi)
         else f"{lo:.3f} to {hi:.3f} s after the command's log time fit best; {c_lo:.3f} to {c_hi:.3f} s fit as well "
              "within the noise"),
        ("C_y", f"{s['cy']:.4g} 1/rad ± {error:.2g} (for kite_mass {s['kite_mass']:g} kg, "
                f"kite_area {s['kite_area']:g} m², air_density {s['air_density']:g} kg/m³)"
         if math.isfinite(error) else f"{s['cy']:.4g} 1/rad, error unknown (for kite_mass {s['kite_mass']:g} kg)"),
        ("C_y0", f"{s['cy0']:.3g} (side force at zero steering; trim steering {s['trim_steering'] * 1e3:.3g} mrad)"),
        ("fit", f"R² {s['r_squared']:.4f}, residual {s['residual_rms_n']:.3g} N rms, steering std "
                f"{s['steering_std']:.3g} rad, {s['batches_used']} of {s['segments']} stretches steered"),
    ]
    if s["config"]:
        rows.insert(0, ("configuration", f"{s['config']} (the law's kite_mass, kite_area, air_density)"))
    if s["steering_topic"] != "/kite/steering":
        rows.insert(0, ("steering", s["steering_topic"]))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k.ljust(width)}  {v}" for k, v in rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="kite-identify", description="Identify the side-force control derivative C_y "
                                "(initial_cy) and the actuation delay from a flight's bag (thesis §5.4). Exit status "
                                "0 after a fit; 1 when it must not fly the law (steering in too few stretches of the "
                                "flight; no clear side force from the steering; delays at the scan's end or spread "
                                "wide; a negative C_y: the actuator steers the wrong way round), no parameter file "
                                "written; 2 when the input or a value is refused.")
    p.add_argument("path", type=Path, help="run directory, bag directory or .mcap file")
    p.add_argument("--namespace", metavar="NS", help="the kite, when the bag holds several (e.g. /kite1)")
    p.add_argument("--kite-mass", type=float, metavar="KG", help="m the law is told of (its kite_mass; default: a "
                   "run's own, else 20)")
    p.add_argument("--kite-area", type=float, metavar="M2", help="S (kite_area; default: a run's own, else 11)")
    p.add_argument("--air-density", type=float, metavar="RHO", help="ρ (air_density; default: a run's own, else 1.225)")
    p.add_argument("--min-airspeed", type=float, metavar="M_S", help="leave out slower samples (default 5)")
    p.add_argument("--steering-topic", metavar="TOPIC", help="the steering (std_msgs/Float64, rad) to fit against "
                   "(default kite/steering, the controller's commands; e.g. a pod driver's record of a pilot's steering)")
    p.add_argument("--max-command-age", type=float, metavar="S", help="a command older than this at a sample is no "
                   "longer in effect (default 0.5; a steering topic published only on change needs more)")
    p.add_argument("--delay", type=float, metavar="S", help="the actuation delay, fixed (default: scanned)")
    p.add_argument("--min-delay", type=float, metavar="S", help="the scan's shortest delay (default -0.5)")
    p.add_argument("--max-delay", type=float, metavar="S", help="the scan's longest delay (default 1.0)")
    p.add_argument("--start", type=float, metavar="S", help="fit the samples from S seconds after the first set")
    p.add_argument("--end", type=float, metavar="S", help="fit the samples up to S seconds after the first set")
    p.add_argument("--no-config", action="store_true", help="ignore a run directory's config.yaml, as for a "
                   "hardware bag")
    p.add_argument("--params-out", type=Path, metavar="FILE", help="also write the kite-controller parameters to FILE")
    p.add_argument("--node", default="kite_controller", metavar="NAME", help="the controller's node name in FILE "
                   "(default kite_controller)")
    p.add_argument("--json", action="store_true", help="one JSON object for machines")
    args = p.parse_args(argv)
    if args.delay is not None and (args.min_delay is not None or args.max_delay is not None):
        print("kite-identify: --delay fixes the delay: it cannot be given with --min-delay / --max-delay",
              file=sys.stderr)
        return 2
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", args.node):
        print(f"kite-identify: --node {args.node!r} is not allowed: must be a ROS node name (letters, digits and "
              "underscores, not starting with a digit), without a namespace", file=sys.stderr)
        return 2
    overrides = {k: v for k, v in (("kite_mass", args.kite_mass), ("kite_area", args.kite_area),
                                   ("air_density", args.air_density), ("min_airspeed", args.min_airspeed),
                                   ("min_delay", args.min_delay), ("max_delay", args.max_delay),
                                   ("max_command_age", args.max_command_age)) if v is not None}
    try:
        summary = identify(args.path, args.namespace, overrides, args.delay, args.start, args.end,
                           use_config=not args.no_config, steering_topic=args.steering_topic)
    except (FileNotFoundError, ValueError) as exc:
        print(f"kite-identify: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    text = params_yaml(summary["parameters"], args.node)
    problem = summary["problem"]
    if args.params_out is not None and problem is None:
        try:
            args.params_out.write_text(text)
        except OSError as exc:
            print(f"kite-identify: --params-out {args.params_out}: cannot write ({exc.strerror or exc})",
                  file=sys.stderr)
            return 2
    try:
        if args.json:
            from kite_sim.rundir import summary_json

            print(summary_json(summary))
        else:
            print(f"kite-identify {summary['bag']}")
            print(_table(summary))
            if problem is None:
                print("kite-controller parameters" + (f" (written to {args.params_out}):" if args.params_out else ":"))
                print(text, end="")
        sys.stdout.flush()
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    for note in summary["notes"]:
        print(f"kite-identify: note: {note}", file=sys.stderr)
    if problem is not None:
        kept = " (a file already there is left as it was)" if args.params_out is not None and args.params_out.exists() \
            else ""
        print(f"kite-identify: {problem}" + (f"; {args.params_out} not written{kept}" if args.params_out else ""),
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
