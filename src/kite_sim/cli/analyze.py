"""``kite-analyze RUN_OR_BAG``: recompute a run's figures and plots from its bag alone.

A bag recorded on real hardware with the contract topics gets the same analysis as a
simulated one: J of (5.2) after the first full figure eight, cycles, steering statistics,
the delays seen in the log times (a measurement's release − its sample stamp, the answer's
publication − the stamp of the set it answers; in sim time, so the controller's own compute
time is 0 there, and an actuation latency, after the answer, is not seen), message counts and
the nodes' diagnostics. With the run's config, also the cross-track J (the distance to the
configured curve), as ``kite-fly`` reports it.

    kite-analyze runs/latest                 # a run directory (uses its config.yaml)
    kite-analyze flight_bag/ --json          # any bag directory or .mcap file
    kite-analyze flight_bag/ --plots out/    # also write the four plots

Without a config.yaml the reference length is the thesis' L = 4/3; when the bag has no
tracking telemetry, the settling point is found from the references' own arc length. A kite
recorded under a namespace (``/kite1/kite/position``, one namespace per kite) is analysed
under it: the only kite in the bag, or the one ``--namespace /kite1`` chooses.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["analyze", "open_bag", "main"]


#: a last reference path farther than this [unit sphere] from the configured curve is said
PATH_OFFSET_NOTE = 1e-3


def _path_offset(contents, config, record) -> float | None:
    """How far the last reference path the bag holds lies from the curve the config says was
    flown at its time (the largest distance of its points to that curve), or None."""
    if config is None or contents.last_reference_path is None:
        return None
    from kite_sim import bagrun

    curves = bagrun.reference_curve(config, points=4000, record=record)
    if curves is None:
        return None
    curve = curves[-1] if isinstance(curves, list) else curves
    points = contents.last_reference_path[2]
    if not len(points):
        return None
    return float(max(np.sqrt(np.einsum("ij,ij->i", curve - q, curve - q).min()) for q in points))


def _run_config(run: Path) -> Path | None:
    """``run``'s config.yaml if ``run`` is a kite-fly run directory (its bag in ``bag/``)."""
    cfg = run / "config.yaml"
    return cfg if cfg.is_file() and (run / "bag").exists() else None


def _locate(path: Path) -> tuple[Path, Path | None]:
    """(bag path, the run's config.yaml or None) for a run directory, bag directory or .mcap
    file: a run directory's config only (RUN, RUN/bag, RUN/bag/bag_0.mcap); a config.yaml
    that merely lies beside a bag (a hardware team's parameters file, another run's) is not
    taken for the bag's (it had been, and refused the bag or flew it as simulated; a review)."""
    if (path / "bag").exists():
        return path / "bag", _run_config(path)
    if path.exists():
        bag_dir = path.parent if path.is_file() else path
        if bag_dir.name == "bag":
            return path, _run_config(bag_dir.parent)
        return path, None
    raise FileNotFoundError(f"{path} is neither a run directory, a bag directory nor an .mcap file")


def _latencies(contents) -> dict[str, Any]:
    """Delays seen in the log times [ms], both against the sample stamp: the measurement's
    release (``measurement_latency_ms``) and the answer's publication (``command_latency_ms``;
    not kite-fly's ``command_latency_ms_median``, the wall-clock round trip from the sensor
    node's release of a set to the plant's receipt of its answer)."""
    out: dict[str, Any] = {}
    release = [(log - s) * 1e-6 for s, (log, _) in contents.positions.items()]
    command = [(log - s) * 1e-6 for log, s, _ in contents.references]
    for name, values in (("measurement_latency_ms", release), ("command_latency_ms", command)):
        if values:
            v = np.array(values)
            out[name] = {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)), "max": float(v.max())}
    return out


def open_bag(path: str | Path, namespace: str | None = None, config_path: str | Path | None | bool = None):
    """(bag path, config.yaml path or None, the bag's topics, the kite's namespace, the run's
    SimulationConfig or None) of a run directory, bag directory or .mcap file, each refusal one
    line: ``namespace`` as :func:`kite_msgs_py.topics.kite_namespace` takes it; ``config_path``
    the run configuration (None: a run directory's own; False: none). kite-analyze and
    kite-identify read their input with it."""
    from kite_msgs_py.bag import bag_topics, check_bag
    from kite_msgs_py.topics import kite_namespace
    from kite_sim.runner import load_simulation_config

    bag, cfg_path = _locate(Path(path))
    if config_path is False:
        cfg_path = None
    elif config_path is not None:
        cfg_path = Path(config_path)
        if not cfg_path.is_file():
            raise FileNotFoundError(f"--config {cfg_path}: no such file")
    check_bag(bag)  # one clear line for an empty directory or a file that is no MCAP
    names = bag_topics(bag)
    try:
        namespace = kite_namespace(names, namespace) or ""
    except ValueError as exc:
        raise ValueError(f"{bag}: {exc}") from None
    try:
        config = load_simulation_config(cfg_path) if cfg_path is not None else None
    except ValueError as exc:  # ConfigError too: say which file
        raise ValueError(f"{cfg_path}: {str(exc).splitlines()[0]}") from None
    return bag, cfg_path, names, namespace, config


def analyze(path: str | Path, plots_dir: str | Path | None = None, namespace: str | None = None,
            config_path: str | Path | None | bool = None) -> dict[str, Any]:
    """The summary of a run or bag (see the module docstring); ``namespace``: the kite's, when
    the bag holds several (None: the root's, or the only kite's); ``config_path``: the run
    configuration to analyse it with (None: a run directory's own; False: none)."""
    from kite_msgs_py.topics import REFERENCE as REFERENCE_TOPIC
    from kite_sim import bagrun
    from kite_sim.analysis import tracking_summary
    from kite_sim.runner import RunRecord

    bag, cfg_path, names, namespace, config = open_bag(path, namespace, config_path)
    contents = bagrun.read_bag(bag, namespace, simulated=config is not None)
    if not sum(contents.counts.values()):
        from kite_msgs_py.bag import is_complete

        if is_complete(bag):  # read to its end: it simply has no flight in it
            raise ValueError(f"{bag} holds no message on the topics a flight is analysed from (kite/position, "
                             f"kite/steering, ...): it has {', '.join(sorted(names)) or 'no topic'}")
        raise ValueError(f"{bag} holds no message that can be read (cut off before its first complete chunk?)")
    if contents.counts["undecodable"]:  # left out of every figure: say so, not only in the counts
        which = "; ".join(f"{n} on {topic} {why}" for (topic, why), n in contents.undecodable.most_common(3))
        print(f"kite-analyze: warning: {contents.counts['undecodable']} messages of {bag} could not be decoded and "
              f"are left out (message_counts.undecodable): {which}", file=sys.stderr)
    if contents.counts["references_nonfinite"]:
        print(f"kite-analyze: warning: {contents.counts['references_nonfinite']} references of {bag} are not finite "
              "(another controller's NaN?): their answers have no γ_t and are left out of J "
              "(message_counts.references_nonfinite)", file=sys.stderr)
    if contents.counts["positions_repeated_stamp"]:
        print(f"kite-analyze: warning: {contents.counts['positions_repeated_stamp']} positions of {bag} repeat the stamp "
              "of an earlier, different one (the sensors' clock stepped back?): each stamp is paired with its first "
              "set, so the figures after the step may be wrong (message_counts.positions_repeated_stamp)",
              file=sys.stderr)
    if not contents.complete:  # the figures are the readable part's (kite-replay says so too)
        print(f"kite-analyze: note: {bag} was not closed (its writer killed?): the figures cover its complete "
              "chunks only, perhaps not the whole flight (kite_msgs_py.bag.recover() makes it whole)", file=sys.stderr)
    if contents.counts["damaged_chunks"]:
        print(f"kite-analyze: warning: {contents.counts['damaged_chunks']} damaged chunks of {bag} (their CRC does not "
              "match) were skipped: what they held is missing (message_counts.damaged_chunks)", file=sys.stderr)
    summary, record = bagrun.summary_from_bag(bag, config, namespace, contents)
    offset = _path_offset(contents, config, record)
    if offset is not None and offset > PATH_OFFSET_NOTE:
        # the curve flown at the end is not the configured one (an operator's set in flight, or a
        # move still under way): the cross-track J measures against the configured curve (a review)
        summary["reference_path_offset"] = offset
        print(f"kite-analyze: note: the controller's last kite/controller/reference_path lies up to {offset:.3g} "
              "(unit sphere) off the configured curve: it was moved in flight (an operator's set?) or was still "
              "moving, and mean_cross_track_error measures against the configured curve", file=sys.stderr)
    if namespace:
        summary["namespace"] = namespace
    if config is None or config.settings.controller == "none":
        from kite_controller.reference import REFERENCE_LENGTH

        if record.stamp_ns:
            summary.update(tracking_summary(np.array(record.stamp_ns) * 1e-9, np.array(record.gamma),
                                            np.array(record.reference), bagrun.corrected_path_lengths(record),
                                            np.array(record.steering), REFERENCE_LENGTH))
    summary["bag"] = str(bag)
    summary["config"] = str(cfg_path) if cfg_path else None
    summary["message_counts"] = {k: int(v) for k, v in sorted(contents.counts.items())}
    summary.update(_latencies(contents))
    if record.truth_time:  # a simulated run: its sim time, as kite-fly reports it (ns / 1e9, not ns * 1e-9)
        summary["duration_s"] = max(stamp for stamp, _ in contents.truth) / 1e9
        summary["duration_source"] = "sim/truth"
    elif record.stamp_ns:
        t = np.array(record.stamp_ns) * 1e-9
        summary["duration_s"] = float(t[-1] - t[0])
        summary["duration_source"] = "sets answered"
    summary["measurement_sets_recorded"] = len(contents.positions)
    if summary.get("settle_s") is not None and record.stamp_ns:
        # a hardware bag's stamps are the wall clock's (1.7e9 s): the settling time that says
        # something is the one from the first answered set
        summary["settle_after_first_answer_s"] = summary["settle_s"] - record.stamp_ns[0] / 1e9
    if not record.stamp_ns and contents.positions:
        # a bag of measurements only (e.g. from hardware, before a controller flew): the path
        # is there, the tracking figures need the controller's answers
        why = (f"{len(contents.references)} references, none stamped as a recorded set" if contents.references
               else f"no {REFERENCE_TOPIC} under {namespace or '/'}")
        summary["note"] = (f"no controller answers ({why}): tracking figures not computed; trajectory only")
        stamps = sorted(contents.positions)
        if not record.truth_time:  # (a simulated run's sim time, from sim/truth, stays)
            t = np.array(stamps) * 1e-9
            summary["duration_s"] = float(t[-1] - t[0])
            summary["duration_source"] = "sets recorded"
        record = RunRecord()
        record.stamp_ns = stamps
        record.gamma = [contents.positions[s][1] / np.linalg.norm(contents.positions[s][1]) for s in stamps]
    if plots_dir is not None:
        from kite_sim.rundir import write_plots

        out = Path(plots_dir)
        out.mkdir(parents=True, exist_ok=True)
        # without the run's config the curve flown is not known: the answers' own γ_t are drawn
        # (the thesis' default curve had been, labelled as the reference, wherever the kite flew; a review)
        summary["plots"] = write_plots(record, bagrun.reference_curve(config, record=record) if config is not None
                                       else None, summary.get("settle_s"), out)
    return summary


def _settled(summary: dict[str, Any]):
    """The settling time as the table shows it: the stamp, and when the stamps are a wall
    clock's (a hardware bag) the stamp in full and the time after the first answered set."""
    settle, after = summary.get("settle_s"), summary.get("settle_after_first_answer_s")
    if settle is None or after is None or abs(settle - after) < 1e6:
        return settle
    return f"{settle:.3f} (stamp; {after:.6g} after the first set answered)"


def _table(summary: dict[str, Any]) -> str:
    rows = [("bag", summary.get("bag")), ("complete (indexed)", summary.get("bag_complete")),
            ("measurement sets recorded", summary.get("measurement_sets_recorded")),
            ("measurement sets answered", summary.get("measurements")),
            ({"sim/truth": "duration (sim time) [s]", "sets answered": "first to last set answered [s]",
              "sets recorded": "first to last set recorded [s]"}.get(summary.get("duration_source"), "duration [s]"),
             summary.get("duration_s")),
            ("settled at [s]", _settled(summary)), ("figure eights after settling", summary.get("cycles")),
            ("mean tracking error J", summary.get("mean_tracking_error")),
            ("max tracking error", summary.get("max_tracking_error"))]
    if "mean_cross_track_error" in summary:  # the configured curve is known (the run's config)
        rows += [("mean cross-track error", summary.get("mean_cross_track_error")),
                 ("max cross-track error", summary.get("max_cross_track_error"))]
    rows += [
            ("steering rms [rad]", summary.get("steering_rms")),
            ("steering max |u| [rad]", summary.get("steering_max_abs")),
            ("steering max |du/dt| [rad/s]", summary.get("steering_rate_max_abs"))]
    if "pumping_cycles" in summary:  # the bag's truth shows the winch reeling
        rows += [("winch energy out [J]", summary.get("winch_energy_out_J")),
                 ("winch energy in [J]", summary.get("winch_energy_in_J")),
                 ("pumping cycles", summary.get("pumping_cycles")),
                 ("mean cycle power [W]", summary.get("pumping_mean_power_W"))]
    if "pumping_reel_in_recoveries" in summary:  # sim/truth's winch_recovering (a pumping run)
        rows.append(("reel-in airspeed recoveries", summary["pumping_reel_in_recoveries"]))
    # the recorder's log time less the sample stamp: in sim time the release and the answer; on
    # hardware the arrival at the recorder, which also holds the offset of two clocks
    for key, label in (("measurement_latency_ms", "position logged after stamp [ms]"),
                       ("command_latency_ms", "reference logged after stamp [ms]")):
        if key in summary:
            d = summary[key]
            text = f"median {d['median']:.3f}, p99 {d['p99']:.3f}, max {d['max']:.3f}"
            if d["median"] < 0.0:  # logged before it was stamped: the stamps' clock runs ahead of the recorder's
                text += " (negative: the stamps' clock is ahead of the recorder's)"
            rows.append((label, text))
    adapter = summary.get("nav_adapter")
    if adapter:  # kite-nav-adapter made the sets (kite-fly --ins, or an INS on hardware)
        from kite_msgs_py.navigation import describe_drops

        dropped = describe_drops(adapter)
        text = f"{adapter.get('sets', '?')} sets of {adapter.get('odometry', '?')} odometry messages"
        text += f" ({adapter['decimated']} decimated)" if adapter.get("decimated") else ""
        text += f"; dropped: {dropped or 'none'}"
        if "wind_from_measured_deg" in adapter:
            text += (f"; mean wind from {adapter['wind_from_measured_deg']:g} deg "
                     f"(azimuth {adapter.get('wind_azimuth_deg', 0.0):+g} deg)")
        rows.append(("INS adapter (last status)", text))
    bridge = summary.get("actuator_bridge")
    if bridge:  # kite-actuator-bridge's reports: who steered, and its fail-safe
        spans = ", ".join(f"{state} {seconds:g} s" for state, seconds in bridge["state_s"].items()) or "one report"
        takeovers, timeouts = bridge.get("fallback_takeovers", 0), bridge.get("timeouts", 0)
        text = (f"{spans}; {bridge.get('forwarded', '?')} forwarded, {bridge.get('fallback_forwarded', 0)} of the "
                f"fallback's ({takeovers} takeover{'' if takeovers == 1 else 's'}), {timeouts} "
                f"timeout{'' if timeouts == 1 else 's'}")
        rows.append(("actuator bridge (its reports)", text))
    lines = []
    for k, v in rows:
        if isinstance(v, float):
            v = f"{v:.6g}"
        lines.append(f"  {k:32s} {v}")
    if summary.get("note"):
        lines.append(f"  {'note':32s} {summary['note']}")
    for name, d in (summary.get("diagnostics") or {}).items():
        lines.append(f"  {'diagnostics ' + name:32s} last {d['level']}, worst {d['worst']}: {d['message']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="kite-analyze", description="Analyze a kitetrack run or any contract bag.")
    p.add_argument("path", type=Path, help="run directory, bag directory or .mcap file")
    p.add_argument("--json", action="store_true", help="one JSON object for machines")
    p.add_argument("--plots", type=Path, metavar="DIR", help="also write the plots into DIR")
    p.add_argument("--namespace", metavar="NS", help="the kite to analyse when the bag holds several (e.g. /kite1; "
                                                     "default: the only one)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--config", type=Path, metavar="FILE", help="the run configuration (a kite-fly config.yaml) "
                       "to analyse the bag with (default: a run directory's own)")
    which.add_argument("--no-config", action="store_true", help="analyse without a configuration, as a hardware bag")
    args = p.parse_args(argv)
    made = [] if args.plots is None else [d for d in (args.plots, *args.plots.parents) if not d.exists()]
    if args.plots is not None:
        try:  # before the bag is read: a directory it cannot write to is the user's to fix first
            args.plots.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f"kite-analyze: --plots {args.plots}: cannot make the directory ({exc.strerror or exc})",
                  file=sys.stderr)
            return 2
    def unmake() -> None:
        for d in made:  # nothing was drawn: the directories made for the plots go again (deepest first)
            try:
                d.rmdir()
            except OSError:
                break

    try:
        summary = analyze(args.path, args.plots, args.namespace, False if args.no_config else args.config)
    except (FileNotFoundError, ValueError) as exc:
        unmake()
        print(f"kite-analyze: {exc}", file=sys.stderr)
        return 2
    if args.plots is not None and not summary.get("plots"):
        unmake()
        print(f"kite-analyze: note: no plots in {args.plots}: the bag holds no kite/position to draw",
              file=sys.stderr)
    try:
        if args.json:
            from kite_sim.rundir import summary_json

            print(summary_json(summary))
        else:
            print("kite-analyze")
            print(_table(summary))
        sys.stdout.flush()
    except BrokenPipeError:  # `kite-analyze RUN | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
    if summary.get("mean_tracking_error") is None and summary.get("measurement_sets_recorded"):
        print("kite-analyze: note: J is undefined: the bag ends before the first full figure eight was completed "
              "(settling, settle_s) or right at it, or holds no reference, so J of (5.2) has no window",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
