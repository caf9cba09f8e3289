"""Rebuild a run's :class:`~kite_sim.runner.RunRecord` and figures from its bag alone.

A bag written by ``kite-fly`` (either transport), by ``kite-record`` on hardware or by a
replay holds everything the figures need: the measurement sets (``kite/position`` by
stamp), the controller's answers (``kite/controller/reference`` stamped with the set's
stamp), the commands (``kite/steering``, unstamped: paired with the references logged at
the same time, in order, or in a bag logged on the wall clock with the nearest one logged
within :data:`PAIRING_WINDOW_NS`), the telemetry (``kite/controller/tracking`` by stamp, for s_c)
and the plant truth (``sim/truth``). ``kite-fly --transport ros`` builds its
``summary.json`` and plots from here; a later ``kite-analyze`` can do the same for any bag.

Usage::

    from kite_sim.bagrun import summary_from_bag
    summary, record = summary_from_bag("runs/latest/bag", config)   # config: SimulationConfig or None
"""

from __future__ import annotations

import bisect
import collections
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from kite_msgs_py import cdr, topics
from kite_msgs_py.bag import is_complete, read_messages, ros2_type_name
from kite_msgs_py.measurement import ns_from_seconds
from kite_sim.plant import control_error
from kite_sim.runner import RunRecord, reeling_summary
from kite_sim.turbulence import reported_intensity

__all__ = ["BagContents", "read_bag", "record_from_bag", "summary_from_bag", "config_summary", "diagnostics_from_bag",
           "bridge_from_bag", "flight_data_from_bag", "status_key", "FALLBACK_STATUS"]


class BagContents:
    """The decoded contract topics of one bag (namespace-relative names)."""

    def __init__(self) -> None:
        self.positions: dict[int, tuple[int, np.ndarray]] = {}  # stamp -> (log time, r)
        self.references: list[tuple[int, int, np.ndarray]] = []  # (log time, stamp, γ_t), bag order
        #: (log time, stamp, (n, 3) points) of the last kite/controller/reference_path: the curve
        #: flown at the end, as sent (a moving curve is re-sent every second: only the last is kept)
        self.last_reference_path: tuple[int, int, np.ndarray] | None = None
        self.steering: list[tuple[int, float]] = []  # (log time, u), bag order
        self.tracking: dict[int, dict[str, float]] = {}
        self.weights: dict[int, np.ndarray] = {}
        self.truth: list[tuple[int, dict[str, float]]] = []
        #: (log time, the statuses of one DiagnosticArray as diagnostics.status_to_dict renders them)
        self.diagnostics: list[tuple[int, list[dict[str, Any]]]] = []
        self.counts: collections.Counter = collections.Counter()
        #: (bag topic, why) -> messages skipped as undecodable: another type than the contract's
        #: on the topic ("geometry_msgs/msg/PoseStamped"), or "cut short"
        self.undecodable: collections.Counter = collections.Counter()
        self.complete = True


def read_bag(path: str | os.PathLike, namespace: str = "", simulated: bool = False) -> BagContents:
    """Decode the topics a run summary needs (and /diagnostics) from a bag directory or file.

    ``kite/steering`` that was never flown is left out and counted (``steering_refused``):
    a non-finite value always, and with ``simulated`` (a kite-fly run's bag) also one beyond
    the simulated plant's limit, which it refuses (a hardware kite may take more)."""
    name = {topics.absolute(t, namespace): t for t in (*topics.RECORDED_TOPICS,)}
    out = BagContents()
    out.complete = is_complete(path)
    damaged: list[str] = []
    messages = sorted(read_messages(path, list(name), damaged=damaged), key=lambda m: m.log_time_ns) \
        if not out.complete else read_messages(path, list(name))
    for m in messages:
        topic = name.get(m.topic)
        if topic is None:
            continue
        out.counts[topic] += 1
        decode = _DECODERS.get(topic)
        if _contract_type(m) != _TYPES[topic]:  # a foreign type on the topic: skipped, not fatal
            out.counts["undecodable"] += 1
            out.undecodable[(m.topic, f"of type {m.msgtype}, the contract's is {_TYPES[topic]}")] += 1
            continue
        try:  # kitetrack's own CDR decoders: no ROS 2 needed to read a bag
            value = decode(m.data) if decode is not None else None
        except ValueError:  # a damaged message: skipped, not fatal
            out.counts["undecodable"] += 1
            out.undecodable[(m.topic, "cut short or damaged")] += 1
            continue
        t = m.log_time_ns
        if topic == topics.POSITION:
            stamp, r = value
            if not np.all(np.isfinite(r)):  # no kite was there (a foreign NaN): not a place to measure J at
                out.counts["positions_nonfinite"] += 1
                continue
            length = np.linalg.norm(r)  # as γ = r/|r| is computed from it (record_from_bag)
            if length == 0.0:  # the ground station (or 1e-200 m from it): no direction, no point on the sphere
                out.counts["positions_at_origin"] += 1
                continue
            if not math.isfinite(length):  # finite components whose length overflows (1e200 m)
                out.counts["positions_nonfinite"] += 1
                continue
            first = out.positions.setdefault(stamp, (t, r))
            if first[0] != t and not np.array_equal(first[1], r):
                # another set under a stamp seen before: a sensor clock stepped back. Every
                # answer with that stamp is paired with the first (said, not silently wrong; a review)
                out.counts["positions_repeated_stamp"] += 1
        elif topic == topics.REFERENCE:
            s, g = value
            if not np.all(np.isfinite(g)):
                # a foreign controller's NaN (kite-controller never publishes one): still an
                # answer (its command pairs with it, it is no stale command), but no γ_t to
                # measure J against (record_from_bag leaves it out; it had made J NaN; a review)
                out.counts["references_nonfinite"] += 1
            out.references.append((t, s, g))
        elif topic == topics.REFERENCE_PATH:
            s, points = value
            out.last_reference_path = (t, s, points)
        elif topic == topics.STEERING:
            if not _flown(value, simulated):
                # not flown (the plant refuses it: a foreign publisher's NaN, inf or 1e308), so
                # neither an answer nor a statistic of the steering
                out.counts["steering_refused"] += 1
                continue
            out.steering.append((t, value))
        elif topic == topics.TRACKING:
            s, values = value
            out.tracking.setdefault(s, values)
        elif topic == topics.WEIGHTS:
            s, cx, cy, cz = value
            out.weights.setdefault(s, np.array([cx, cy, cz]))
        elif topic == topics.SIM_TRUTH:
            out.truth.append(value)
        elif topic == topics.DIAGNOSTICS:
            # /diagnostics is absolute: a recorder under /kite1 hears every kite's nodes. A
            # kitetrack status (its nodes give their fully qualified name as hardware_id) from a
            # node outside the namespace is another kite's; any other status is kept (a
            # driver's hardware_id may be a device path, /dev/ttyACM0)
            statuses = [d for d in value[1]
                        if not d["name"].startswith("kitetrack/") or _in_namespace(d["hardware_id"], namespace)]
            if statuses:
                out.diagnostics.append((t, statuses))
    if damaged:  # chunks a scan of the unclosed bag skipped (their CRC): what they held is missing
        out.counts["damaged_chunks"] = len(damaged)
    return out


def _flown(steering: float, simulated: bool) -> bool:
    """Whether a recorded kite/steering value was flown: not a non-finite one (a foreign
    publisher's NaN or inf) ever, nor in a simulated run's bag one beyond the plant's limit,
    which it refuses (a hardware kite may take more)."""
    return math.isfinite(steering) and not (simulated and control_error("steering", steering) is not None)


def flight_data_from_bag(path: str | os.PathLike, namespace: str = "", simulated: bool = False,
                         steering_topic: str = topics.STEERING):
    """(:class:`~kite_controller.identification.FlightData`, counts) of a bag: every complete
    measurement set (the five measurement topics of one stamp) by its stamp, and every steering
    command with its log time, the time it was sent [ns]. ``steering_topic``: where the steering
    is (std_msgs/Float64, rad, the contract's sign; relative to ``namespace`` unless absolute),
    ``kite/steering`` (the controller's commands) by default, or e.g. a pod driver's record of
    the steering it applied under a pilot. Counted and left out: sets missing a part
    (``incomplete_sets``), a stamp seen twice (``repeated_stamps``: a sensor clock stepped back,
    its sets ambiguous), damaged messages or another type on a topic (``undecodable``), commands
    that were never flown (``steering_refused``: as :func:`read_bag` leaves them out, and with
    ``simulated`` likewise beyond the plant's limit); ``steering_types`` names the other types
    found on the steering topic."""
    from kite_controller.identification import FlightData

    steering = topics.absolute(steering_topic, namespace)
    name = {topics.absolute(t, namespace): t for t in topics.MEASUREMENT_TOPICS}
    name[steering] = topics.STEERING
    counts: collections.Counter = collections.Counter()
    parts: dict[int, dict[str, bytes]] = collections.defaultdict(dict)
    released: dict[int, int] = {}  # stamp -> the log time of its last part
    foreign: set[str] = set()  # the types of the steering topic's messages that are not Float64
    repeated: set[int] = set()
    commands: list[tuple[int, float]] = []
    damaged: list[str] = []
    for m in read_messages(path, list(name), damaged=damaged):
        topic = name.get(m.topic)
        if topic is None:
            continue
        if _contract_type(m) != _TYPES[topic]:
            counts["undecodable"] += 1
            if topic == topics.STEERING:  # said by the caller: a pod's own type on the steering topic
                foreign.add(_contract_type(m))
            continue
        try:
            if topic == topics.STEERING:
                u = cdr.float64_from_cdr(m.data)
            else:
                stamp = cdr.stamp_from_cdr(m.data)
        except ValueError:
            counts["undecodable"] += 1
            continue
        if topic == topics.STEERING:
            if not _flown(u, simulated):
                counts["steering_refused"] += 1
            else:
                commands.append((m.log_time_ns, u))
            continue
        if topic in parts[stamp] and bytes(parts[stamp][topic]) != bytes(m.data):
            repeated.add(stamp)  # (a byte-identical copy, a part recorded twice, is the same part)
        parts[stamp][topic] = m.data
        released[stamp] = max(released.get(stamp, m.log_time_ns), m.log_time_ns)
    sets, release = [], []
    for stamp, p in parts.items():
        if stamp in repeated:
            counts["repeated_stamps"] += 1
        elif len(p) < len(topics.MEASUREMENT_TOPICS):
            counts["incomplete_sets"] += 1
        else:
            try:
                sets.append(cdr.measurement_from_cdr(p))
            except ValueError:
                counts["undecodable"] += 1
                continue
            release.append(released[stamp])
    if damaged:
        counts["damaged_chunks"] = len(damaged)
    counts["sets"] = len(sets)
    counts["commands"] = len(commands)
    if foreign:
        counts["steering_types"] = ", ".join(sorted(foreign))
    return FlightData.from_sets(sets, commands, release), counts


def _in_namespace(hardware_id: str, namespace: str) -> bool:
    """Whether a status with this ``hardware_id`` belongs to the kite in ``namespace``: a ROS
    node name (``/kite1/kite_controller``) in it or below it (``/kite1/hil/...``), or any
    other identifier (a driver's own: kept)."""
    ns = namespace.strip("/")
    return not ns or not hardware_id.startswith("/") or hardware_id.startswith(f"/{ns}/")


def _contract_type(m) -> str:
    """The message's type as the contract spells it: ``pkg/msg/Type``, also for CDR written
    under a schema named ``pkg/Type`` (as some tools name ROS 2 types); a type of another
    encoding (a ROS 1 bag's) is left as it is, so it never matches."""
    return ros2_type_name(m.msgtype) if m.encoding == "cdr" else m.msgtype


#: the recorded topics' contract types, and their decoders (the topics read_bag keeps nothing
#: of are decoded only to count a damaged message)
_TYPES = {**topics.TYPES, **topics.SIM_TYPES}
_DECODERS = {
    topics.POSITION: cdr.vector_from_cdr,
    topics.VELOCITY: cdr.vector_from_cdr,
    topics.ACCELERATION: cdr.vector_from_cdr,
    topics.APPARENT_WIND: cdr.vector_from_cdr,
    topics.ATTITUDE: cdr.quaternion_from_cdr,
    topics.WIND: cdr.vector_from_cdr,
    topics.POWER_SETTING: cdr.float64_from_cdr,
    topics.REEL_SPEED: cdr.float64_from_cdr,
    topics.REFERENCE: cdr.vector_from_cdr,
    topics.STEERING: cdr.float64_from_cdr,
    topics.TRACKING: cdr.scalars_from_cdr,
    topics.WEIGHTS: cdr.weights_from_cdr,
    topics.SIM_TRUTH: cdr.scalars_from_cdr,
    topics.DIAGNOSTICS: cdr.diagnostics_from_cdr,
    topics.REFERENCE_PATH: cdr.path_points_from_cdr,
}


#: how far from its reference an answer's command may be logged in a bag whose log times are
#: the messages' arrival times (kite-record on the wall clock: a hardware flight) [ns]: half a
#: period of the thesis' 10 Hz, and never more than half the median interval of the references
PAIRING_WINDOW_NS = 50_000_000


def _pair_steering(contents: BagContents) -> dict[int, float]:
    """Steering of each answered stamp.

    In a sim-time bag (kite-fly, ``kite-record --sim-time``) a set's command and its reference
    are logged at the same time, and those are paired in bag order (the controller publishes
    one of each per set). A watchdog command logged at the same time goes out before that
    instant's answers (kite_msgs_py.watchdog), so the last commands of each time are the
    answers'.

    A reference with no command at its log time is from a bag logged on the wall clock, where
    each message is logged when it arrives: the command a few µs to ms before its reference
    (the controller publishes it first), or after it when the two writers' samples arrive the
    other way round. It takes the nearest command logged within :data:`PAIRING_WINDOW_NS` (or
    half the references' median interval, if less) that is at no reference's log time and not
    taken yet, the references in log order; a reference with none (a lost command) has no
    steering."""
    steering: dict[int, list[float]] = collections.defaultdict(list)
    for t, u in contents.steering:
        steering[t].append(u)
    answered: dict[int, list[int]] = collections.defaultdict(list)
    for t, s, _ in contents.references:
        answered[t].append(s)
    out = {}
    alone = []  # references logged with no command at their time
    for t, stamps in answered.items():
        commands = steering.get(t)
        if not commands:
            alone += [(t, s) for s in stamps]
            continue
        # without a command for every reference (a lost message), pair from the front as before
        first = len(commands) - len(stamps) if len(commands) >= len(stamps) else 0
        for s, u in zip(stamps, commands[first:]):
            out[s] = u
    if alone:
        free = sorted((t, i, u) for i, (t, u) in enumerate(contents.steering) if t not in answered)
        times = [t for t, _, _ in free]
        taken = [False] * len(free)
        # never as wide as half the sets' period: above 20 Hz a lost command would take the
        # next set's, and every later reference the one after its own
        logged = sorted(answered)
        gaps = np.diff(logged)
        window = min(PAIRING_WINDOW_NS, int(np.median(gaps)) // 2) if len(gaps) else PAIRING_WINDOW_NS
        for t, s in sorted(alone):
            lo = bisect.bisect_left(times, t - window)
            hi = bisect.bisect_right(times, t + window)
            best = min((k for k in range(lo, hi) if not taken[k]), key=lambda k: abs(times[k] - t), default=None)
            if best is not None:
                taken[best] = True
                out[s] = free[best][2]
    return out


def _whole_log_times(contents: BagContents) -> tuple[list[int], list[int]]:
    """The log times of a bag's commands and of its answers (references) that are whole: all
    of a closed bag's; of an unclosed one (its writer killed) those before the last log time of
    either, whose instant the cut may have split between an answer's command and its reference
    (that command had been counted as the watchdog's, a stale command and event that never
    were; a review)."""
    commands = [t for t, _ in contents.steering]
    answers = [t for t, _, _ in contents.references]
    if not contents.complete and (commands or answers):
        cut = max([*commands, *answers])
        commands, answers = [t for t in commands if t < cut], [t for t in answers if t < cut]
    return commands, answers


def _stale_commands(contents: BagContents) -> int:
    """The watchdog's commands of a kite-fly run's bag: the commands that answer no set
    (:func:`_whole_log_times`)."""
    commands, answers = _whole_log_times(contents)
    return max(0, len(commands) - len(answers))


def _stale_events(contents: BagContents, timeout_ns: int, end_ns: int | None) -> int:
    """Transitions into stale of a kite-fly run (the runner's and kite-controller's
    ``stale_events``), from its bag: the watchdog's first command after each answer (the
    commands beyond the answers at a log time; they go out before that time's answers, so an
    answer at the same time ends the gap after them), plus one for a first set released more
    than ``timeout_ns`` after t = 0 (or none by ``end_ns``), which has no command to show it:
    there was nothing to hold yet. Of the :func:`_whole_log_times` only."""
    commands, answers = (collections.Counter(times) for times in _whole_log_times(contents))
    first = min((log for log, _ in contents.positions.values()), default=None)
    events = int(first > timeout_ns if first is not None else end_ns is not None and end_ns > timeout_ns)
    stale = False
    for t in sorted(commands.keys() | answers.keys()):
        if commands[t] > answers[t] and not stale:
            events += 1
            stale = True
        if answers[t]:
            stale = False
    return events


def corrected_path_lengths(record: RunRecord) -> np.ndarray:
    """s_c of each answer of ``record``: the controller's telemetry's, or, when the bag holds
    none (kite/controller/tracking not recorded, or another controller's bag), the arc length
    of the answers' own γ_t on the unit sphere from the first, which advances as s_c does (a
    reference move made at once aside)."""
    s_c = np.array([t.get("corrected_path_length", np.nan) for t in record.tracking], dtype=float)
    if record.reference and not np.isfinite(s_c).any():
        ref = np.array(record.reference)
        s_c = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(ref, axis=0), axis=1))))
    return s_c


def record_from_bag(path_or_contents, namespace: str = "") -> RunRecord:
    """The :class:`RunRecord` of the answered measurement sets in a bag, in stamp order: each
    reference with the recorded set of its stamp, and its command (NaN when none was recorded:
    J of (5.2) needs γ and γ_t only; a bag without kite/steering had had no figure at all, a
    review)."""
    c = path_or_contents if isinstance(path_or_contents, BagContents) else read_bag(path_or_contents, namespace)
    steering = _pair_steering(c)
    rec = RunRecord()
    for _, s, ref in sorted(c.references, key=lambda x: x[1]):
        if s not in c.positions or not np.all(np.isfinite(ref)):  # (no γ_t: read_bag counts it)
            continue
        log, r = c.positions[s]
        rec.stamp_ns.append(s)
        rec.release_ns.append(log)
        rec.gamma.append(r / np.linalg.norm(r))
        rec.reference.append(ref)
        rec.steering.append(steering.get(s, math.nan))
        rec.status.append("")
        rec.tracking.append(c.tracking.get(s, {}))
        if s in c.weights:
            rec.weights.append(c.weights[s])
    for s, values in c.truth:
        rec.add_truth(s * 1e-9, values)
    return rec


#: the nodes of this stack whose STALE before their first other report is their start-up
START_UP_STALE = frozenset(f"kitetrack/{n}" for n in ("plant", "sensors", "recorder", "viz", "controller",
                                                       "controller_fallback", "clock_bridge", "nav_adapter"))


#: the counts of kite-nav-adapter's last status a summary reports (``nav_adapter``)
NAV_ADAPTER_COUNTS = ("sets", "published", "odometry", "decimated", "no_imu", "no_wind", "invalid", "out_of_order",
                      "glitch", "overflow", "restarted", "restarts", "not_finite", "bad_messages", "imu_out_of_order", "imu_glitches",
                      "wind_invalid",
                      "wind_upwind")

#: the measured wind's direction in that status [deg]: where the figure eight flew in the wind
NAV_ADAPTER_DIRECTIONS = ("wind_from_measured_deg", "wind_azimuth_deg")


#: counters of kite-controller's /diagnostics that only grow within one process
COUNTERS = frozenset({"sets_completed", "sets_used", "sets_held", "sets_rejected", "stale_events", "stale_commands",
                      "stale_commands_stopped", "activations", "callback_errors"})


#: the key a fallback controller's reports (kite-controller --role fallback, also named
#: kitetrack/controller) are kept under, apart from the ground controller's
FALLBACK_STATUS = "kitetrack/controller_fallback"


def status_key(d: dict[str, Any]) -> str:
    """A status's name, or :data:`FALLBACK_STATUS` for a controller whose commands go to
    kite/steering_fallback (its ``steering_topic``): two controllers' reports under one name had
    been taken for one controller restarted at every report, their counts summed."""
    if d["name"] == "kitetrack/controller" and str(d["values"].get("steering_topic", "")).endswith(
            "/" + topics.STEERING_FALLBACK):
        return FALLBACK_STATUS
    return d["name"]


def diagnostics_from_bag(contents: BagContents) -> dict[str, dict[str, Any]]:
    """The last status of every node in the bag: {name: {level, message, values}}, plus
    ``worst`` per node (the worst level seen; for this stack's own nodes, :data:`START_UP_STALE`,
    once the node had started: their STALE reports before the first other one, e.g. a recorder
    or sensor node waiting for the plant, are their start-up, not a fault) and counts of
    WARN/ERROR reports."""
    out: dict[str, dict[str, Any]] = {}
    started: set[str] = set()  # names that have reported something other than STALE
    order = {"OK": 0, "WARN": 1, "STALE": 2, "ERROR": 3}
    # a node's whole-number values summed over its restarts: a counter that goes down is a new
    # process counting from 0 (the summary had kept the last process's counts only; a review)
    offsets: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    restarts: collections.Counter = collections.Counter()
    numbers: dict[str, dict[str, int]] = {}  # name -> the whole-number values of its last status
    for _, statuses in contents.diagnostics:
        for d in statuses:
            name, level = status_key(d), d["level"]
            prev = out.get(name)
            new = {k: int(v) for k, v in d["values"].items() if str(v).isdigit()}
            old = numbers.get(name)
            numbers[name] = new
            if old is not None:
                counters = COUNTERS & new.keys() & old.keys()
                if any(new[k] < old[k] for k in counters):
                    # the controller restarted: each of its counts goes to the totals (one that did not
                    # go down had counted again from 0 as well)
                    for k in counters:
                        offsets[name][k] += old[k]
                    restarts[name] += 1
                elif not counters:  # another node: a number that went down was counted from 0 again
                    went_down = [k for k in new.keys() & old.keys() if new[k] < old[k]]
                    for k in went_down:
                        offsets[name][k] += old[k]
                    restarts[name] += bool(went_down)
            # the worst so far, unless it is only this node's start-up STALE
            before = prev["worst"] if prev is not None and (name in started or name not in START_UP_STALE) else None
            worst = level if before is None or order.get(level, 0) > order.get(before, 0) else before
            warn = (prev["warn_reports"] if prev else 0) + (level == "WARN")
            err = (prev["error_reports"] if prev else 0) + (level == "ERROR")
            if level != "STALE":
                started.add(name)
            totals = {k: v + offsets[name][k] for k, v in new.items()}
            out[name] = {**d, "worst": worst, "warn_reports": warn, "error_reports": err, "totals": totals,
                         "restarts": restarts[name]}
    return out


#: kite-actuator-bridge's status name, and the counts of it a summary gives
BRIDGE_STATUS = "kitetrack/actuator_bridge"
BRIDGE_COUNTS = ("forwarded", "fallback_forwarded", "fallback_takeovers", "timeouts", "failsafe_commands", "clipped",
                 "refused_nonfinite")


def bridge_from_bag(contents: BagContents, diagnostics: dict[str, dict[str, Any]] | None = None) -> dict | None:
    """What kite-actuator-bridge did, from its /diagnostics in the bag (None without it): how
    long it was in each state (``state_s``: from each report to the next, by their log times;
    it reports at once on a change of state, so the spans are its own to within the report's
    delivery), and its counts over the bag (``diagnostics``: :func:`diagnostics_from_bag`'s,
    so a restarted bridge's counts add up)."""
    reports = [(t, d["values"].get("state", "")) for t, statuses in contents.diagnostics for d in statuses
               if d["name"] == BRIDGE_STATUS]
    if not reports:
        return None
    spans: dict[str, float] = collections.defaultdict(float)
    for (t, state), (later, _) in zip(reports, reports[1:]):
        spans[state or "?"] += (later - t) * 1e-9
    totals = (diagnostics if diagnostics is not None else diagnostics_from_bag(contents))[BRIDGE_STATUS]["totals"]
    return {"state_s": {k: round(v, 3) for k, v in spans.items()}, "last_state": reports[-1][1],
            **{k: totals[k] for k in BRIDGE_COUNTS if k in totals}}


def _kite_computer_summary(c: BagContents, config, controller, diagnostics: dict[str, dict[str, Any]],
                           bridge: dict | None) -> dict[str, Any]:
    """A kite-fly ROS run with kite-actuator-bridge in the loop: what the in-process loop's
    summary says of it (``ClosedLoop``'s bridge figures), from the bag: the bridge's counters
    and seconds in each state (its reports), the ground controller's commands lost to the link
    (kite-clock-bridge's report), and with a link outage what became of the kite from then on
    (:func:`kite_sim.analysis.outage_figures` over the recorded measurement sets' positions: the
    truth at the samples with ideal sensors); ``controller`` the configured one
    (``config.make_controller()``, made once by the caller), for its curve."""
    from kite_msgs_py.actuator import BRIDGE_COUNTERS
    from kite_sim.analysis import outage_figures, scheduled_curves

    settings = config.settings
    out: dict[str, Any] = {"fallback": settings.fallback, "link_outage": settings.link_outage}
    if bridge is not None:
        totals = diagnostics[BRIDGE_STATUS]["totals"]
        out["bridge_counters"] = {k: totals[k] for k in BRIDGE_COUNTERS if k in totals}
        out["bridge_state_s"] = dict(bridge["state_s"])
    link = diagnostics.get("kitetrack/clock_bridge")
    if link is not None and "lost_commands" in link["totals"]:
        out["link_lost_commands"] = link["totals"]["lost_commands"]
    fallback = diagnostics.get(FALLBACK_STATUS)
    if fallback is not None and "stale_commands" in fallback["totals"]:  # its watchdog's, as in-process
        out["fallback_stale_commands"] = fallback["totals"]["stale_commands"]
    outage = settings.link_outage_ns
    if outage is not None and c.positions and controller is not None:
        stamps = sorted(c.positions)
        curve = scheduled_curves(controller.reference, controller.config.reference_moves,
                                 np.array(stamps, dtype=np.int64) * 1e-9)
        out.update(outage_figures(np.array(stamps, dtype=np.int64) * 1e-9,
                                  np.array([c.positions[s][1] for s in stamps]), curve, outage))
    return out


def config_summary(config) -> dict[str, Any]:
    """The configuration part of a run summary (as ``ClosedLoop.summary`` reports it)."""
    cfg = config
    turb = cfg.turbulence
    return {
        "controller": cfg.settings.controller,
        "seed": cfg.settings.seed,
        "turbulence": reported_intensity(turb),
        "turbulence_model": turb.model,
        "correlation_rate": turb.correlation_rate,
        "latency": cfg.sensors.latency,
        "latency_jitter": cfg.sensors.latency_jitter,
        "actuation_latency": cfg.settings.actuation_latency,
        "reel_speed": cfg.settings.reel_speed,
    }


def summary_from_bag(path: str | os.PathLike, config=None, namespace: str = "",
                     contents: BagContents | None = None) -> tuple[dict[str, Any], RunRecord]:
    """Figures of a run from its bag: J of (5.2) after settling and companions
    (:func:`kite_sim.analysis.tracking_summary`), counts, and with ``config`` (a
    :class:`~kite_sim.runner.SimulationConfig`) its settings and the reference length."""
    from kite_sim.analysis import scheduled_curves, tracking_summary

    # ``contents``: the same bag already read (read_bag(path, namespace, simulated=config is not
    # None)), so a caller that needs it too does not decode it twice
    c = contents if contents is not None else read_bag(path, namespace, simulated=config is not None)
    rec = record_from_bag(c)
    out: dict[str, Any] = {
        "bag_complete": c.complete,
        "measurements": len(rec.stamp_ns),
        "sets_recorded": len(c.positions),
        "tether_length_start_m": rec.tether_length[0] if rec.tether_length else None,
    }
    if c.counts["steering_refused"]:  # left out of every figure: the plant would not fly them
        out["steering_refused_in_bag"] = c.counts["steering_refused"]
    controller = config.make_controller() if config is not None else None
    ctrl_diag = diagnostics_from_bag(c)
    ctrl = ctrl_diag.get("kitetrack/controller")
    if ctrl is not None:
        vals = ctrl["totals"]  # over every process the bag heard (a restarted controller counts from 0)
        for key, name in (("held_commands", "sets_held"), ("stale_events", "stale_events"),
                          ("stale_commands", "stale_commands"), ("sets_rejected", "sets_rejected")):
            if name in vals:
                out[key] = vals[name]
        if ctrl["restarts"]:
            out["controller_restarts"] = ctrl["restarts"]
    bridge = bridge_from_bag(c, ctrl_diag)
    if bridge is not None:  # a hardware bag: who steered (the fallback's spans, its takeovers)
        out["actuator_bridge"] = bridge
    adapter = ctrl_diag.get("kitetrack/nav_adapter")
    if adapter is not None:  # kite-fly --ins, or a hardware bag: what the INS's messages made
        out["nav_adapter"] = {k: int(adapter["values"][k]) for k in NAV_ADAPTER_COUNTS
                              if str(adapter["values"].get(k, "")).isdigit()}
        for k in NAV_ADAPTER_DIRECTIONS:  # empty before a measured wind, or in a calm
            try:
                out["nav_adapter"][k] = float(adapter["values"][k])
            except (KeyError, ValueError):
                pass
    if config is not None and config.bridge_in_loop:
        out.update(_kite_computer_summary(c, config, controller, ctrl_diag, bridge))
    if config is not None and c.references and c.steering:
        # a kite-fly run (its config given): kite-controller is the only source of kite/steering
        # and the recorder ran from before the first instant, so the commands that answer no set
        # are the watchdog's, counted exactly from the bag instead of from the controller's last
        # diagnostics (up to a second old). Not for other bags: a hand-over to a pilot, a
        # recording started in flight or a lost message would count too.
        out["stale_commands"] = _stale_commands(c)
        if c.tracking and all("command_held" in v for v in c.tracking.values()):
            # likewise the held answers, from the controller's telemetry of each answer
            # (kite-controller publishes it for an answer whose controller raised too)
            out["held_commands"] = sum(1 for v in c.tracking.values() if v["command_held"] == 1.0)
        if controller is not None:
            end = round(rec.truth_time[-1] * 1e9) if rec.truth_time else None
            out["stale_events"] = _stale_events(c, ns_from_seconds(controller.config.measurement_timeout), end)
    out.update(reeling_summary(rec, config.settings if config is not None else None))
    out["diagnostics"] = {name: {"level": d["level"], "worst": d["worst"], "message": d["message"],
                                 "warn_reports": d["warn_reports"], "error_reports": d["error_reports"]}
                          for name, d in ctrl_diag.items()}
    if config is not None:
        out.update(config_summary(config))
        if controller is not None:
            out.update(tracking_summary(
                np.array(rec.stamp_ns, dtype=np.int64) * 1e-9,
                np.array(rec.gamma).reshape(-1, 3),
                np.array(rec.reference).reshape(-1, 3),
                corrected_path_lengths(rec),  # (without the telemetry, from the γ_t: as without a config)
                np.array(rec.steering),
                controller.reference.length,
                curve=scheduled_curves(controller.reference, controller.config.reference_moves,
                                       np.array(rec.stamp_ns, dtype=np.int64) * 1e-9),
                gap_s=controller.config.measurement_timeout,
            ))
    return out, rec


def reference_curve(config, points: int = 1000, record=None):
    """(points, 3) samples of the configured controller's reference over one lap, or None;
    with a ``record`` (its answered stamps) and ``reference_moves`` in the config, a list of
    them: the configured start's curve, then each curve the plan moved it to
    (:func:`kite_sim.analysis.scheduled_curves`)."""
    from kite_sim.analysis import scheduled_curves

    controller = config.make_controller() if config is not None else None
    if controller is None:
        return None
    if record is None or not controller.config.reference_moves:
        return controller.reference.sample(points)
    curves = scheduled_curves(controller.reference, controller.config.reference_moves,
                              np.array(record.stamp_ns, dtype=np.int64) * 1e-9)
    return [c.sample(points) for _, c in curves]


def plots_from_bag(path: str | os.PathLike, config, out_dir: str | os.PathLike) -> list[str]:
    """Write the run plots (as ``--transport inprocess`` does) from a bag."""
    from kite_sim.rundir import write_plots

    summary, rec = summary_from_bag(path, config)
    return write_plots(rec, reference_curve(config, record=rec), summary.get("settle_s"), Path(out_dir))
