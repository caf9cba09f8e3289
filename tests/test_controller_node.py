"""The ``kite-controller`` node against a scripted publisher (issue 5, "Interface contract").

Each test starts the console script ``kite-controller`` as a separate process in its own
ROS domain (``ROS_DOMAIN_ID`` from the pid and a per-test counter, localhost discovery)
and under its own namespace (``-r __ns:=/t<pid>_<n>``, which also checks that every topic
is relative), and talks to it from a test-side node on its own rclpy context with one
SingleThreadedExecutor. The scripted publisher sends hand-built measurement sets of a kite
flying along a circle of latitude (300 m radius, 20 m/s, 30° elevation, 10 m/s wind), with
consistent r, ṙ, r̈, apparent wind and attitude, one set at a time (lockstep: the next set
goes out when the previous one is answered, as in the sim). The expected commands come from
the ROS-free controller fed the same sets in this process, so the node's answers are
compared exactly.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ros_domains import next_domain

rclpy = pytest.importorskip("rclpy")

from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from kite_controller import AdaptiveControllerConfig, PIControllerConfig, make_controller  # noqa: E402
from kite_controller.node import FALLBACK_NODE_NAME, NODE_NAME, _node_refuses  # noqa: E402
from kite_msgs_py import conversions, diagnostics, qos, topics  # noqa: E402
from kite_msgs_py.config import ConfigError  # noqa: E402
from kite_msgs_py.measurement import MeasurementSet  # noqa: E402
from process_group import stop_group  # noqa: E402
from scripted_kite import T0_NS, circle_set  # noqa: E402,F401

#: the in-process nodes of these tests fly at once, as kite-fly's sim-time graph starts them
#: (the node's default is to come up unconfigured)
AUTOSTART = Parameter("autostart", Parameter.Type.BOOL, True)

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

EXE = shutil.which("kite-controller", path=str(Path(sys.executable).parent)) or "kite-controller"
DISCOVERY_S = 30.0  # bound on waiting for the graph (generous: the CI box may be loaded)
ANSWER_S = 10.0  # bound on waiting for one answer
_COUNTER = itertools.count()
_MSG_TYPES = {topics.POSITION: PointStamped, topics.VELOCITY: Vector3Stamped, topics.ACCELERATION: Vector3Stamped,
              topics.APPARENT_WIND: Vector3Stamped, topics.ATTITUDE: QuaternionStamped}


# ----------------------------------------------------------------------------- scripted kite
def with_nan(m: MeasurementSet) -> MeasurementSet:
    pos = m.position.copy()
    pos[0] = math.nan
    return MeasurementSet(m.stamp_ns, pos, m.velocity, m.acceleration, m.apparent_wind, m.attitude)


def with_long_quaternion(m: MeasurementSet) -> MeasurementSet:
    return MeasurementSet(m.stamp_ns, m.position, m.velocity, m.acceleration, m.apparent_wind, 1.01 * m.attitude)


def model_outputs(law: str, params: dict, sets) -> list:
    """What the ROS-free controller answers to ``sets`` (the node must match it exactly)."""
    ctrl = make_controller(law, params)
    return [ctrl.update(m) for m in sets]


def config_error(cls, **changes) -> str:
    with pytest.raises(ConfigError) as info:
        cls().replace(**changes)
    return str(info.value)


# ----------------------------------------------------------------------------- harness
class Harness:
    """The node process plus the test-side node (publisher of the sets, recorder of the answers)."""

    def __init__(self, tmp_path: Path, params: dict | None = None, extra: list[str] | None = None,
                 wait: bool = True, pub_qos=None, role: str = "primary"):
        n = next(_COUNTER)
        self.domain = next_domain()
        self.ns = f"/t{os.getpid()}_{n}"
        # --role fallback: its own name, its outputs on the fallback's topics (read here there)
        self.fqn = f"{self.ns}/{NODE_NAME if role == 'primary' else FALLBACK_NODE_NAME}"
        self.outputs = {} if role == "primary" else dict(topics.FALLBACK_REMAPS)
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        cmd = [EXE, *(["--role", role] if role != "primary" else []), "--ros-args", "-r", f"__ns:={self.ns}",
               "--log-level", "warn"]
        if callable(params):  # parameters that name the node's namespace (QoS overrides)
            params = params(self.ns)
        # the scripted sets are stamped from T0 = 1000 s and sent faster than real time: on the
        # wall clock the node's stamp check would drop them all (its own tests switch it on)
        for k, v in {"stamp_check": "false", "autostart": "true", **(params or {})}.items():
            if v is not None:  # None: the node's default
                cmd += ["-p", f"{k}:={v}"]
        cmd += extra or []
        self.log_out = open(tmp_path / f"node{n}.out", "w+")
        self.log_err = open(tmp_path / f"node{n}.err", "w+")
        self.proc = subprocess.Popen(cmd, env=env, stdout=self.log_out, stderr=self.log_err, start_new_session=True)
        self.context = None
        self.steering: list[tuple[float, float]] = []  # (receive time [s, perf_counter], u)
        self.references: list[tuple[float, int, np.ndarray]] = []
        self.tracking: list[tuple[int, dict]] = []
        self.weights: list[int] = []
        self.diags: list[tuple[float, int, dict]] = []  # (receive time, stamp ns, status dict)
        self.sent_at: list[float] = []  # time the completing (last) part of each set was published
        self.pub_qos = pub_qos  # the measurement publishers' QoS (None: the contract's)
        if wait:
            self._start_ros()

    def _start_ros(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.node = rclpy.create_node("scripted_kite", namespace=self.ns, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        node = self.node
        self.pubs = {t: node.create_publisher(_MSG_TYPES[t], t, self.pub_qos or qos.qos_profile(t))
                     for t in topics.MEASUREMENT_TOPICS}
        self.clock_pub = node.create_publisher(Clock, topics.CLOCK, qos.qos_profile(topics.CLOCK))
        out = lambda t: self.outputs.get(t, t)  # noqa: E731 - the node's name for its output t
        self.subs = [
            node.create_subscription(Float64, out(topics.STEERING), self._on_steering,
                                     qos.qos_profile(topics.STEERING)),
            node.create_subscription(PointStamped, out(topics.REFERENCE), self._on_reference,
                                     qos.qos_profile(topics.REFERENCE)),
            node.create_subscription(JointState, out(topics.TRACKING), self._on_tracking,
                                     qos.qos_profile(topics.TRACKING)),
            node.create_subscription(JointState, out(topics.WEIGHTS),
                                     lambda m: self.weights.append(conversions.stamp_ns(m)),
                                     qos.qos_profile(topics.WEIGHTS)),
            node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag,
                                     qos.qos_profile(topics.DIAGNOSTICS)),
        ]
        self.params = AsyncParameterClient(node, self.fqn)

    # -- callbacks
    def _on_steering(self, msg) -> None:
        self.steering.append((time.perf_counter(), msg.data))

    def _on_reference(self, msg) -> None:
        stamp, gamma = conversions.reference_from_msg(msg)
        self.references.append((time.perf_counter(), stamp, gamma))

    def _on_tracking(self, msg) -> None:
        self.tracking.append(conversions.scalars_from_msg(msg))

    def _on_diag(self, msg) -> None:
        for s in msg.status:
            if s.hardware_id == self.fqn:
                self.diags.append((time.perf_counter(), diagnostics.array_stamp_ns(msg), diagnostics.status_to_dict(s)))

    # -- driving
    def spin_until(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}; node stderr:\n{self.stderr()}")
            if self.proc.poll() is not None:
                raise AssertionError(f"node exited with {self.proc.returncode} while waiting for {what}:\n"
                                     f"{self.stderr()}")
            self.executor.spin_once(timeout_sec=0.005)

    def wait_for_graph(self, with_clock: bool = False) -> None:
        def ready():
            return (all(p.get_subscription_count() >= 1 for p in self.pubs.values())
                    and all(s.get_publisher_count() >= 1 for s in self.subs)
                    # a sim-time node reads /clock twice: rclpy's TimeSource and its watchdog
                    and (not with_clock or self.clock_pub.get_subscription_count() >= 2))
        self.spin_until(ready, DISCOVERY_S, "discovery")
        assert self.params.wait_for_services(timeout_sec=DISCOVERY_S)

    def _parameters_answered(self) -> None:
        """Before a test's first parameter request: the services are found once their request
        topics match, but the node's answers travel on response topics that a loaded machine
        may match later (Fast DDS then drops the answer: "failed to send response (timeout)"),
        so one harmless request is repeated until answered, every 0.5 s: a test that has
        answered sets already must not reach the node's 2-s wall watchdog while it waits (a
        stale command would join the steering it compares). Only tests that use parameters
        wait for it (the others start their sets at once, inside measurement_timeout)."""
        if getattr(self, "_answered", False):
            return
        futures = []  # any answer counts, a late one to an earlier request too
        deadline = time.monotonic() + DISCOVERY_S
        while not any(f.done() for f in futures):
            if time.monotonic() > deadline:
                raise AssertionError(f"the node's parameter services never answered; node stderr:\n{self.stderr()}")
            futures.append(self.params.get_parameters(["use_sim_time"]))
            resend = time.monotonic() + 0.5
            while not any(f.done() for f in futures) and time.monotonic() < resend:
                if self.proc.poll() is not None:
                    raise AssertionError(f"node exited with {self.proc.returncode} while waiting for a first "
                                         f"parameter answer:\n{self.stderr()}")
                self.executor.spin_once(timeout_sec=0.005)
        self._answered = True

    def publish(self, m: MeasurementSet, order=None) -> None:
        msgs = conversions.measurement_to_msgs(m)
        for t in order or topics.MEASUREMENT_TOPICS:
            self.pubs[t].publish(msgs[t])
        self.sent_at.append(time.perf_counter())

    def send_and_answer(self, m: MeasurementSet, order=None) -> None:
        """Publish one set and wait for its steering and its reference (lockstep): the
        reference carries the set's stamp, so an answer still in flight to an earlier set (one
        of several sent until the node was up) is not taken for this one's."""
        n_s, n_r = len(self.steering), len(self.references)
        self.publish(m, order)
        self.spin_until(lambda: any(r[1] == m.stamp_ns for r in self.references[n_r:]) and len(self.steering) > n_s
                        and len(self.steering) >= len(self.references) and len(self.tracking) >= len(self.references),
                        ANSWER_S, f"the answer to set {m.stamp_ns}")

    def last_diag_values(self) -> dict:
        return self.diags[-1][2]["values"] if self.diags else {}

    def wait_diag(self, predicate, timeout: float, what: str, start: int | None = None) -> dict:
        """The first diagnostics (after index ``start``, default: from now) that satisfy ``predicate``."""
        start = len(self.diags) if start is None else start
        self.spin_until(lambda: any(predicate(d[2]) for d in self.diags[start:]), timeout, what)
        return next(d for d in self.diags[start:] if predicate(d[2]))

    def set_parameters(self, params: list[Parameter]):
        self._parameters_answered()
        future = self.params.set_parameters(params)
        self.spin_until(future.done, ANSWER_S, "set_parameters")
        return future.result().results

    def get_parameters(self, names: list[str]):
        self._parameters_answered()
        future = self.params.get_parameters(names)
        self.spin_until(future.done, ANSWER_S, "get_parameters")
        return future.result().values

    def stderr(self) -> str:
        self.log_err.flush()
        self.log_err.seek(0)
        return self.log_err.read()

    def close(self) -> int | None:
        """Stop both ends: SIGTERM to the node's process group (SIGKILL after 10 s)."""
        try:
            if self.context is not None:
                self.node.destroy_node()
                self.executor.shutdown(timeout_sec=1.0)
                rclpy.try_shutdown(context=self.context)
        finally:
            if self.proc.poll() is None:
                stop_group(self.proc)
            self.log_out.close()
            self.log_err.close()
        return self.proc.returncode


@pytest.fixture
def harness(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # the test-side context too
    made = []

    def start(params=None, extra=None, wait=True, with_clock=False, pub_qos=None, role="primary"):
        h = Harness(tmp_path, params, extra, wait, pub_qos, role)
        made.append(h)
        if wait:
            h.wait_for_graph(with_clock)
        return h

    yield start
    for h in made:
        h.close()


@pytest.fixture
def node_context(monkeypatch):
    """An rclpy context of its own (a domain from this process' range, localhost only) for a
    ControllerNode built in the test's process; shut down afterwards."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=next_domain())
    yield context
    rclpy.try_shutdown(context=context)


def _wall_set(k: int, offset_s: float = 0.0) -> MeasurementSet:
    """Set k of the scripted kite stamped with this machine's clock now (plus ``offset_s``)."""
    return circle_set(k, stamp=time.time_ns() + round(offset_s * 1e9))


def _first_wall_answer(h) -> list[MeasurementSet]:
    """Send wall-stamped sets every 0.1 s until the node answers one (the first parts after
    discovery can reach it later than measurement_timeout, and are then rightly dropped)."""
    sent = []
    deadline = time.monotonic() + DISCOVERY_S
    while not h.references:
        assert time.monotonic() < deadline, f"no wall-stamped set answered; node stderr:\n{h.stderr()[-1500:]}"
        sent.append(_wall_set(len(sent)))
        h.publish(sent[-1])
        end = time.monotonic() + 0.1
        while time.monotonic() < end and not h.references:
            h.executor.spin_once(timeout_sec=0.01)
    return sent


def test_on_a_wall_clock_parts_stamped_far_from_the_node_s_clock_are_dropped(harness):
    """stamp_check (hardware): a set stamped 0, an hour back, a year or 3 s ahead is dropped
    part by part before the synchroniser. None of them is answered, none restarts the stream
    or resets the law, and the true sets on either side are answered as if they were not
    there (the same commands as the library given only the true sets)."""
    params = {"measurement_timeout": 2.0}  # no watchdog command while the counts are read
    h = harness({**params, "stamp_check": "true"})
    sent = _first_wall_answer(h)
    for _ in range(2):
        sent.append(_wall_set(len(sent)))
        h.send_and_answer(sent[-1])
    start = len(h.diags)
    before = int(h.last_diag_values().get("parts_rejected_stamp", "0"))  # early parts may have come late
    for bad in (0, time.time_ns() - 3600 * 10**9, time.time_ns() + 365 * 86400 * 10**9, time.time_ns() + 3 * 10**9):
        h.publish(circle_set(10, stamp=bad))
    # (>=: parts of the first sets, which discovery delayed, may be counted after ``before`` was read)
    h.wait_diag(lambda s: int(s["values"]["parts_rejected_stamp"]) >= before + 20, ANSWER_S, "20 parts dropped",
                start=start)
    warn = h.wait_diag(lambda s: s["level"] == "WARN" and "dropped for their stamps" in s["message"], ANSWER_S,
                       "the WARN", start=start)
    assert "from this node's clock" in warn[2]["message"]
    for _ in range(3):
        sent.append(_wall_set(len(sent)))
        h.send_and_answer(sent[-1])
    answered = set(_reference_stamps(h))
    good = [m for m in sent if m.stamp_ns in answered]  # the first sent may have come too late
    assert good[-6:] == sent[-6:] and len(answered) == len(good)
    values = h.wait_diag(lambda s: s["values"]["sets_used"] == str(len(good)), 5.0, "every good set used",
                         start=0)[2]["values"]
    assert values["stream_restarts"] == "0" and values["sets_completed"] == str(len(good))
    assert values["sets_rejected"] == "0"
    # the stamps' spacing is the wall clock's, so the library is given the same stamps
    assert [u for _, u in h.steering] == [o.steering for o in model_outputs("adaptive", params, good)]


def test_a_driver_clock_5_s_ahead_makes_the_node_stale_and_says_why(harness):
    """Every part 5 s ahead of the node's clock (an unsynchronised driver): nothing is
    flown, and the ERROR names the offset and the rule instead of 'nothing received'."""
    h = harness({"measurement_timeout": 0.5, "stamp_check": "true"})
    start = len(h.diags)
    deadline = time.monotonic() + 10.0  # ends at the ERROR; long for a loaded box
    k = 0
    while time.monotonic() < deadline and not any(d[2]["level"] == "ERROR" and "dropped for their stamps" in
                                                  d[2]["message"] for d in h.diags[start:]):
        h.publish(_wall_set(k, offset_s=5.0))
        k += 1
        end = time.monotonic() + 0.1
        while time.monotonic() < end:
            h.executor.spin_once(timeout_sec=0.01)
    err = h.wait_diag(lambda s: s["level"] == "ERROR" and "dropped for their stamps" in s["message"], 1.0,
                      "the ERROR naming the stamps", start=start)[2]
    offset = re.search(r"parts dropped for their stamps \(kite/\w+ \+(\d+\.\d+) s from this node's clock", err["message"])
    assert offset and 4.0 < float(offset.group(1)) <= 5.0, err["message"]  # less the transport's delay
    assert not h.steering and not h.references


def test_a_best_effort_driver_is_named_and_flies_with_a_qos_override(harness):
    """A driver publishing best effort (sensor-data QoS) cannot match the reliable
    subscriptions: the node counts it and names the override on /diagnostics. With
    qos_overrides.<topic>.subscription.reliability: best_effort (rclpy's convention) it flies."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    h = harness({"measurement_timeout": 0.5}, wait=False, pub_qos=best_effort)
    h._start_ros()
    h.spin_until(lambda: any(d[2]["values"].get("qos_incompatible", "0") == "5" for d in h.diags), DISCOVERY_S,
                 "the five mismatches counted")
    # the mismatches are found one topic after another: the ERROR that names all five
    named = f"publishers on {', '.join(topics.MEASUREMENT_TOPICS)} offer a QoS this node cannot match (RELIABILITY; "
    err = h.wait_diag(lambda s: s["level"] == "ERROR" and named in s["message"], DISCOVERY_S,
                      "the stale ERROR naming QoS on the five topics", start=0)[2]
    assert named + "the subscriptions are reliable: set qos_overrides.<topic>.subscription.reliability: best_effort" \
        in err["message"], err["message"]
    assert h.last_diag_values()["qos_incompatible"] == "5"
    # the node's own log says it too (rclpy logs a mismatch only when no callback is given)
    h.spin_until(lambda: h.stderr().count("offers a QoS this subscription cannot match (RELIABILITY)") == 5, 2.0,
                 "one warning per topic in the node's log")

    g = harness(lambda ns: {"measurement_timeout": 2.0, **{f"qos_overrides.{ns}/{t}.subscription.reliability":
                                                            "best_effort" for t in topics.MEASUREMENT_TOPICS}},
                pub_qos=best_effort)
    k = 0
    deadline = time.monotonic() + DISCOVERY_S
    while not g.references:  # best effort: what is sent before both ends have matched is lost
        assert time.monotonic() < deadline, f"no best-effort set answered; node stderr:\n{g.stderr()[-1500:]}"
        g.publish(circle_set(k))
        k += 1
        end = time.monotonic() + 0.1
        while time.monotonic() < end and not g.references:
            g.executor.spin_once(timeout_sec=0.01)
    more = [circle_set(j) for j in range(k, k + 3)]
    for m in more:
        g.publish(m)
    g.spin_until(lambda: more[-1].stamp_ns in _reference_stamps(g), ANSWER_S, "the answers to three more")
    answered = _reference_stamps(g)
    assert answered == sorted(answered) and answered[-3:] == [m.stamp_ns for m in more]
    assert "QoS overrides ignored" not in g.stderr() and "not used by" not in g.stderr()
    assert g.last_diag_values().get("qos_incompatible", "0") == "0"


@pytest.mark.parametrize("override, reason", [
    ("reliability:=bogus", "reliability = 'bogus' is not allowed: must be one of 'reliable', 'best_effort'"),
    ("depth:=-3", "depth = -3 is out of range: must be an integer >= 1 and <= 1000000"),
    ("reliabilty:=best_effort", "reliabilty is not allowed: kite-controller takes QoS overrides of reliability, "
                                "history, depth for its measurement subscriptions"),
    ("durability:=transient_local", "durability is not allowed: kite-controller takes QoS overrides of reliability, "
                                    "history, depth for its measurement subscriptions")])
def test_a_qos_override_rclpy_would_fail_on_or_not_apply_is_one_line(harness, override, reason):
    """A bad value once ended in a 33-line traceback (status 1); a policy the subscriptions
    take no override for, or a typo, was silently not applied. Both: one line, status 2."""
    h = harness(lambda ns: {f"qos_overrides.{ns}/kite/position.subscription.{override.split(':=')[0]}":
                            override.split(":=")[1]}, wait=False)
    rc = h.proc.wait(30)
    lines = h.stderr().strip().splitlines()
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0] == f"kite-controller: error: parameter qos_overrides.{h.ns}/kite/position.subscription.{reason}"


def test_a_stamp_more_than_a_period_ahead_is_dropped_and_silence_is_named(harness):
    """stamp_check: ahead of the node's clock only one period is allowed (a synchronised
    stamp is never ahead): a set 0.3 s ahead, inside measurement_timeout, is dropped, so it
    neither steps the steering by its gap nor makes the true sets after it late. Once the
    driver falls silent, the stale ERROR says so rather than repeating an old reason.
    (1.0 s ahead inside a 2.0-s timeout, not 0.3 s inside 0.5 s: the node sees the stamp
    ahead by 1.0 s less however long it took to take the part, and a loaded CI box may
    take more than the 0.2 s the smaller figures left before the set would count as fresh.)"""
    params = {"measurement_timeout": 2.0}
    h = harness({**params, "stamp_check": "true"})
    sent = _first_wall_answer(h)
    before = int(h.last_diag_values().get("parts_rejected_stamp", "0"))
    h.publish(_wall_set(len(sent), offset_s=1.0))
    for _ in range(3):
        sent.append(_wall_set(len(sent) + 1))
        h.send_and_answer(sent[-1])
    ahead = re.compile(r"\(kite/\w+ \+(\d+\.\d{3}) s from this node's clock\)")
    warn = h.wait_diag(lambda s: ahead.search(s["message"]), 4.0, "the WARN for the set 1.0 s ahead", start=0)[2]
    assert 0.1 < float(ahead.search(warn["message"]).group(1)) <= 1.0  # more than one period ahead, as sent
    values = h.wait_diag(lambda s: int(s["values"]["parts_rejected_stamp"]) >= before + 5, 2.0,
                         "the 5 parts dropped", start=0)[2]["values"]
    assert values["sync_late"] == "0" and values["stream_restarts"] == "0"
    assert _reference_stamps(h)[-3:] == [m.stamp_ns for m in sent[-3:]]
    start = len(h.diags)
    err = h.wait_diag(lambda s: s["level"] == "ERROR", 5.0, "the stale ERROR", start=start)[2]
    deadline = time.monotonic() + 8.0  # ends at the report; long for a loaded box
    while "no measurement part for" not in err["message"] and time.monotonic() < deadline:
        err = h.wait_diag(lambda s: s["level"] == "ERROR", 3.0, "a later stale report")[2]
    assert re.search(r"; no measurement part for \d+\.\d\d s \(wall time\)$", err["message"]), err["message"]


def test_parts_that_never_complete_a_set_are_explained(harness):
    """Parts flow but no set completes: the ERROR says which topic sends nothing, or that
    the five topics' stamps never match (a driver stamping each sensor separately), and
    a frame other than 'ground' is reported."""
    def flow(h, parts, what):
        """Publish parts every 0.1 s until an ERROR names ``what`` (the reason while they flow)."""
        start, k = len(h.diags), 0
        deadline = time.monotonic() + 10.0  # ends at the ERROR; long for a loaded box
        while not any(d[2]["level"] == "ERROR" and what in d[2]["message"] for d in h.diags[start:]):
            assert time.monotonic() < deadline, [d[2]["message"] for d in h.diags[start:]]
            for t, msg in parts(k):
                h.pubs[t].publish(msg)
            k += 1
            end = time.monotonic() + 0.1
            while time.monotonic() < end:
                h.executor.spin_once(timeout_sec=0.01)
        return next(d[2] for d in h.diags[start:] if d[2]["level"] == "ERROR" and what in d[2]["message"])

    def without_attitude(k):
        msgs = conversions.measurement_to_msgs(circle_set(k))
        msgs[topics.POSITION].header.frame_id = "map"
        return [(t, msgs[t]) for t in topics.MEASUREMENT_TOPICS[:-1]]

    h = harness({"measurement_timeout": 0.5})
    err = flow(h, without_attitude, f"none on {topics.MEASUREMENT_TOPICS[-1]}")
    assert "kite/position:map" in err["values"]["frames"] and "kite/velocity:ground" in err["values"]["frames"]
    assert "'map', not 'ground'" in h.stderr()

    def stamped_apart(k):
        m = circle_set(k)
        msgs = conversions.measurement_to_msgs(m)
        for i, t in enumerate(topics.MEASUREMENT_TOPICS):  # each sensor 1 ms apart
            msgs[t].header.stamp = conversions.time_from_ns(m.stamp_ns + i * 1_000_000)
        return [(t, msgs[t]) for t in topics.MEASUREMENT_TOPICS]

    g = harness({"measurement_timeout": 0.5})
    err = flow(g, stamped_apart, "no five share a stamp")
    assert "the newest stamps lie 4.000 ms apart" in err["message"], err["message"]


def _reference_stamps(h):
    return [stamp for _, stamp, _ in h.references]


# ----------------------------------------------------------------------------- 1. one command per set
def test_one_command_and_one_reference_per_set(harness):
    params = {"measurement_timeout": 2.0}  # a loaded CI box must not trip the watchdog here
    h = harness(params)
    rng = random.Random(5)
    sets = [circle_set(k) for k in range(30)]
    for k, m in enumerate(sets):
        order = list(topics.MEASUREMENT_TOPICS)
        if k % 3 == 1:
            rng.shuffle(order)  # parts in shuffled order: still one set
        h.send_and_answer(m, order)
    expected = model_outputs("adaptive", params, sets)
    # let anything extra arrive, then count exactly: one steering, one reference per set
    final = h.wait_diag(lambda s: s["values"]["sets_used"] == "30", 5.0, "diagnostics with 30 sets used", start=0)
    assert len(h.steering) == 30
    assert len(h.references) == 30
    assert _reference_stamps(h) == [m.stamp_ns for m in sets]
    assert [stamp for stamp, _ in h.tracking] == [m.stamp_ns for m in sets]
    assert h.weights == [m.stamp_ns for m in sets]
    # the same law as in-process, bit for bit
    assert [u for _, u in h.steering] == [o.steering for o in expected]
    for (_, _, gamma), o in zip(h.references, expected):
        assert gamma.tolist() == o.reference.tolist()
    assert set(h.tracking[0][1]) >= set(topics.TRACKING_NAMES)
    values = final[2]["values"]
    assert values["sets_completed"] == "30" and values["sets_rejected"] == "0"
    assert values["sync_dropped_sets"] == "0" and values["controller"] == "adaptive"
    assert final[2]["name"] == diagnostics.status_name("controller")
    # latency: completing part published -> its steering received (wall, both processes)
    lat = np.array([t_u - t_s for (t_u, _), t_s in zip(h.steering, h.sent_at)]) * 1e3
    first, lat = lat[0], lat[1:]  # the first set may wait for the node's side of discovery
    print(f"\nset->steering latency: first set {first:.1f} ms; over the next {lat.size} sets median "
          f"{np.median(lat):.2f} ms, "
          f"p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms; node-side command_us_max "
          f"{values['command_us_max']}")
    assert h.close() == 0  # SIGTERM: clean exit


def test_a_hang_up_does_not_stop_the_controller(harness):
    """The terminal the node was started from closes (SIGHUP): the node says so and goes on
    answering, so the kite keeps its controller (SIGHUP had killed it); SIGTERM still stops
    it cleanly."""
    params = {"measurement_timeout": 2.0}
    h = harness(params)
    sets = [circle_set(k) for k in range(6)]
    for m in sets[:3]:
        h.send_and_answer(m)
    os.kill(h.proc.pid, signal.SIGHUP)
    deadline = time.monotonic() + 10.0
    while "SIGHUP (the terminal closed): flying on" not in h.stderr() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert "SIGHUP (the terminal closed): flying on" in h.stderr()
    for m in sets[3:]:
        h.send_and_answer(m)
    assert [u for _, u in h.steering] == [o.steering for o in model_outputs("adaptive", params, sets)]
    assert h.close() == 0  # SIGTERM: clean exit


def test_sim_time_driven_by_the_data(harness):
    """With use_sim_time the node answers on /clock time: diagnostics carry the sim stamps.
    stamp_check, asked for, does nothing here: the stamps (1000 s on) are the sim's, far from
    the wall clock, and not one part is dropped."""
    params = {"measurement_timeout": 2.0}
    h = harness({"use_sim_time": "true", "stamp_check": "true", **params}, with_clock=True)
    sets = [circle_set(k) for k in range(15)]
    clocks = [T0_NS - 500_000_000]
    _take_clock(h, clocks[0])  # until the node's clock runs on /clock
    for m in sets:
        h.clock_pub.publish(conversions.clock_msg(m.stamp_ns))
        clocks.append(m.stamp_ns)
        h.send_and_answer(m)
    # diagnostics are periodic in sim time: advance the clock by 1.1 s (< measurement_timeout)
    clocks.append(sets[-1].stamp_ns + 1_100_000_000)
    h.clock_pub.publish(conversions.clock_msg(clocks[-1]))
    h.wait_diag(lambda s: s["values"]["sets_used"] == "15", 5.0, "diagnostics with 15 sets used", start=0)
    assert len(h.steering) == 15 and _reference_stamps(h) == clocks[1:-1]
    assert [u for _, u in h.steering] == [o.steering for o in model_outputs("adaptive", params, sets)]
    assert "ERROR" not in [s["level"] for _, _, s in h.diags]
    sim_diags = [stamp for _, stamp, s in h.diags if s["values"]["sets_used"] != "0"]
    assert sim_diags and all(stamp in clocks for stamp in sim_diags)  # node clock = /clock
    assert h.last_diag_values()["stamp_check"] == "false" and h.last_diag_values()["parts_rejected_stamp"] == "0"


def test_reliable_clock_reads_clock_reliably_and_the_default_best_effort(harness):
    """kite-plant waits, before it releases an instant's sets, until every reliable reader of
    /clock has acknowledged that instant's /clock (docs/ros.md, "An answer on an older
    clock"); the controller's reader is among them only when reliable. reliable_clock makes
    it so (kite-fly sets it); by default it reads best effort, which matches every clock
    source, a bag player's best-effort one too. Read from the graph: the QoS of the node's two
    /clock readers (rclpy's time source, best effort either way, and its own)."""
    from rclpy.qos import ReliabilityPolicy

    for reliable in (True, False):
        h = harness({"use_sim_time": "true", "reliable_clock": str(reliable).lower()}, with_clock=True)
        # the domain's only /clock readers (the harness publishes it; node names may not be
        # known yet when the endpoints are)
        kinds = sorted(i.qos_profile.reliability for i in h.node.get_subscriptions_info_by_topic(topics.CLOCK))
        assert kinds == sorted([ReliabilityPolicy.BEST_EFFORT,
                                ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT]), kinds
        h.close()


def _take_clock(h, clock_ns: int) -> None:
    """Publish /clock until the node runs on it: its diagnostics carry the stamp. The node
    reports at once only on its first /clock, a jump back or a period later, and that first
    report can go out before its writer has matched this reader (lost; one loaded run waited
    30 s for the next), so each message is 1 µs before the last — a jump back, reported —
    from ``clock_ns`` + 1 s down; the last one sets the node's clock to ``clock_ns``."""
    deadline = time.monotonic() + DISCOVERY_S
    top = 1_000_000  # µs above clock_ns: more steps than the deadline allows
    k = 0
    while not any(clock_ns < stamp <= clock_ns + 1000 * top for _, stamp, _ in h.diags):
        assert time.monotonic() < deadline and k < top, (
            f"the node never took /clock: {len(h.diags)} diagnostics, stamps "
            f"{sorted({st for _, st, _ in h.diags})[:5]}, levels {[d['level'] for _, _, d in h.diags][:5]}; "
            f"node stderr:\n{h.stderr()[-1500:]}")
        h.clock_pub.publish(conversions.clock_msg(clock_ns + 1000 * (top - k)))
        k += 1
        for _ in range(20):
            h.executor.spin_once(timeout_sec=0.005)
    h.clock_pub.publish(conversions.clock_msg(clock_ns))


def test_a_negative_clock_is_ignored_and_the_node_flies_on(harness):
    """A /clock of −5 s (a foreign publisher) once killed the node: rclpy's own time source
    raises on it, out of the spin loop. The loop now catches that (logged), the node's own
    reader ignores it, and the next sets are answered as if it had not come."""
    from rosgraph_msgs.msg import Clock

    params = {"measurement_timeout": 2.0}
    h = harness({"use_sim_time": "true", **params}, with_clock=True)
    _take_clock(h, T0_NS - 500_000_000)
    bad = Clock()
    bad.clock.sec = -5
    deadline = time.monotonic() + 10.0
    while "negative" not in h.stderr():  # /clock keeps 1: sent again until it is taken, not overwritten
        assert time.monotonic() < deadline and h.proc.poll() is None, h.stderr()[-1500:]
        h.clock_pub.publish(bad)
        for _ in range(20):
            h.executor.spin_once(timeout_sec=0.005)
    sets = [circle_set(k) for k in range(3)]
    for m in sets:
        h.clock_pub.publish(conversions.clock_msg(m.stamp_ns))
        h.send_and_answer(m)
    assert h.proc.poll() is None
    assert [u for _, u in h.steering] == [o.steering for o in model_outputs("adaptive", params, sets)]


@pytest.mark.parametrize("reliability", ["reliable", "best_effort"])
def test_sim_time_watchdog_acts_at_each_clock_by_the_lockstep_rule(harness, reliability):
    """In sim time the watchdog runs at each /clock the node takes, not on a wall timer
    (kite_msgs_py.watchdog): no command while sim time stands still, however long the wall
    pause; then one command at each /clock more than measurement_timeout after the last set's
    instant, at most one per watchdog period (min(0.5/rate, timeout/4) = 50 ms here), each
    the library's controller.stale() at the last stamp plus the clock's age, and the ERROR on
    /diagnostics at the first. With kite-plant's reliable /clock and with the best-effort one
    of rclcpp tools (a bag player). A /clock that jumps back restarts the wait from there."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    params = {"measurement_timeout": TIMEOUT, "on_stale": "neutral", "steering_rate_limit": 0.01}
    h = harness({"use_sim_time": "true", **params}, with_clock=True)
    if reliability == "best_effort":
        h.clock_pub = h.node.create_publisher(Clock, topics.CLOCK,
                                              QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        h.spin_until(lambda: h.clock_pub.get_subscription_count() >= 2, DISCOVERY_S, "both /clock readers")
    _take_clock(h, T0_NS - 500_000_000)
    sets = [circle_set(k) for k in range(10)]
    for m in sets:
        h.clock_pub.publish(conversions.clock_msg(m.stamp_ns))  # the lockstep: /clock, then its sets
        for _ in range(4):
            h.executor.spin_once(timeout_sec=0.005)
        h.send_and_answer(m)
    model = make_controller("adaptive", params)
    assert [u for _, u in h.steering] == [model.update(m).steering for m in sets]
    n = len(h.steering)
    t_end = time.monotonic() + 1.0  # three timeouts of wall time, no /clock: no command
    while time.monotonic() < t_end:
        h.executor.spin_once(timeout_sec=0.01)
    assert len(h.steering) == n
    last = sets[-1].stamp_ns
    ms = 1_000_000

    def clocks(start, steps):
        nonlocal n
        for offset, due in steps:
            n_diag = len(h.diags)
            h.clock_pub.publish(conversions.clock_msg(start + offset * ms))
            if due:
                h.spin_until(lambda: len(h.steering) > n, ANSWER_S, f"the watchdog's command at +{offset} ms")
                # the node's stamp time: the last stamp plus the time since the wait started
                assert h.steering[-1][1] == model.stale(last + offset * ms).steering, offset
                n += 1
            else:
                t_end = time.monotonic() + 0.3
                while time.monotonic() < t_end:
                    h.executor.spin_once(timeout_sec=0.01)
            assert len(h.steering) == n, offset
            if due and n == len(sets) + 1:  # the first stale command: the ERROR at the same clock
                h.wait_diag(lambda d: d["level"] == "ERROR", ANSWER_S, "the ERROR", start=n_diag)
                assert any(st == start + offset * ms for _, st, d in h.diags[n_diag:] if d["level"] == "ERROR")

    # (clock after the last set [ms], a command due): 300 is the timeout itself (not yet past);
    # 330 is 20 ms after the command at 310; 360 is 50 ms after it; 500 again
    clocks(last, ((100, False), (200, False), (300, False), (310, True), (330, False), (360, True), (500, True),
                  (500, False)))
    assert abs(h.steering[-1][1]) < abs(h.steering[-4][1])  # ramping to neutral
    # the clock jumps back 10 s (a sim restarted): the wait starts afresh from there
    back = last - 10_000_000_000
    clocks(back, ((0, False), (300, False), (301, True)))


def test_diagnostics_report_how_old_the_sets_are_when_answered(harness):
    """set_age_ms_median / _max: node clock at the answer minus the set's stamp, the part of the
    loop's dead time the stamps show (what dead_time needs). With /clock 150 ms ahead of
    every set, as a sensor latency of 150 ms makes it in the lockstep sim."""
    h = harness({"use_sim_time": "true", "measurement_timeout": 2.0}, with_clock=True)
    latency = 150_000_000
    sets = [circle_set(k) for k in range(15)]
    _take_clock(h, T0_NS - 500_000_000)
    for m in sets:
        h.clock_pub.publish(conversions.clock_msg(m.stamp_ns + latency))
        for _ in range(4):  # the clock is another topic: let it land before the set
            h.executor.spin_once(timeout_sec=0.005)
        h.send_and_answer(m)
    # diagnostics are periodic in sim time (1 s): the last may have gone out at the last set's
    # clock (its stamp + 150 ms), so 1.2 s past its stamp is a period past any of them (1.1 s
    # is not: one fresh-clone run timed out here) and still short of measurement_timeout
    h.clock_pub.publish(conversions.clock_msg(sets[-1].stamp_ns + 1_200_000_000))
    diag = h.wait_diag(lambda s: s["values"]["sets_used"] == "15", 5.0, "diagnostics with 15 sets used", start=0)[2]
    # the median is robust to a clock message that lands after its set (age 50 ms then)
    assert float(diag["values"]["set_age_ms_median"]) == 150.0
    assert float(diag["values"]["set_age_ms_max"]) == 150.0
    assert float(diag["values"]["dead_time_ms"]) == 0.0  # the law's D: no compensation here


# ----------------------------------------------------------------------------- 2. rejected sets
def test_nonfinite_and_nonunit_sets_are_rejected_and_counted(harness):
    params = {"measurement_timeout": 2.0}
    h = harness(params)
    sets = [circle_set(k) for k in range(9)]
    bad = {3: with_nan(sets[3]), 5: with_long_quaternion(sets[5])}
    rejected = 0
    for k, m in enumerate(sets):
        if k in bad:
            rejected += 1
            h.publish(bad[k])
            h.wait_diag(lambda s, n=rejected: s["values"]["sets_rejected"] == str(n), ANSWER_S,
                        f"rejection {rejected} reported")
        else:
            h.send_and_answer(m)
    good = [m for k, m in enumerate(sets) if k not in bad]
    values = h.wait_diag(lambda s: s["values"]["sets_used"] == "7", 5.0, "diagnostics with 7 sets used",
                         start=0)[2]["values"]
    assert values["sets_completed"] == "9"
    assert values["sets_used"] == "7"
    assert values["sets_rejected"] == "2"
    assert values["sets_rejected_nonfinite"] == "1"
    assert values["sets_rejected_quaternion"] == "1"
    assert len(h.steering) == 7 and _reference_stamps(h) == [m.stamp_ns for m in good]
    # never used: the node's commands are those of a controller that never saw the bad sets
    assert [u for _, u in h.steering] == [o.steering for o in model_outputs("adaptive", params, good)]
    assert all(math.isfinite(u) for _, u in h.steering)
    # from the first answer on (a loaded machine's discovery can outlast measurement_timeout
    # before the first set, and the start-up ERROR then is true, not what this test is about)
    levels = [s["level"] for _, _, s in h.diags if s["values"]["sets_used"] != "0"]
    assert "WARN" in levels and "ERROR" not in levels


def test_truncated_part_is_rejected_and_a_restarted_stream_is_followed(harness):
    """A part cut short after its stamp is a rejected set (not a lost one); stamps that jump
    back by more than measurement_timeout (a bag replayed in a loop) restart the controller,
    which then answers exactly as a fresh one."""
    from rclpy.serialization import serialize_message

    params = {"measurement_timeout": 2.0}
    h = harness(params)
    first = [circle_set(k) for k in range(30, 34)]
    for m in first:
        h.send_and_answer(m)
    cut = circle_set(34)
    msgs = conversions.measurement_to_msgs(cut)
    for t in topics.MEASUREMENT_TOPICS:
        data = serialize_message(msgs[t])
        h.pubs[t].publish(data[:20] if t == topics.ACCELERATION else data)
    h.wait_diag(lambda s: s["values"]["sets_rejected_undecodable"] == "1", ANSWER_S, "the truncated set rejected")
    h.send_and_answer(circle_set(35))
    replay = [circle_set(k) for k in range(4)]  # 3.5 s back
    for m in replay:
        h.send_and_answer(m)
    values = h.wait_diag(lambda s: s["values"]["sets_used"] == "9", 5.0, "9 sets used", start=0)[2]["values"]
    assert values["stream_restarts"] == "1" and values["sets_rejected"] == "1"
    assert values["sets_completed"] == "10" and values["callback_errors"] == "0"
    assert _reference_stamps(h) == [m.stamp_ns for m in first + [circle_set(35)] + replay]
    assert [u for _, u in h.steering[-4:]] == [o.steering for o in model_outputs("adaptive", params, replay)]
    assert (values["sync_pending"], values["sync_restart_candidates"]) == ("0", "0")
    # one part 3 s behind the last set: held as a restart candidate, and the diagnostics say so
    h.pubs[topics.POSITION].publish(serialize_message(
        conversions.measurement_to_msgs(circle_set(0, stamp=replay[-1].stamp_ns - 3 * 10**9))[topics.POSITION]))
    h.wait_diag(lambda s: s["values"]["sync_restart_candidates"] == "1", 5.0, "the restart candidate")


def test_backlog_longer_than_the_timeout_is_answered_set_by_set(harness):
    """The node stalls (SIGSTOP) while 3 s of sets queue up, six times measurement_timeout;
    on resuming it takes the backlog round robin, so every queued set completes and is
    answered in order (taking 256 parts of one topic first lost all but ~6)."""
    h = harness({"measurement_timeout": 0.5})
    sets = [circle_set(k) for k in range(33)]
    for m in sets[:3]:
        h.send_and_answer(m)
    os.kill(h.proc.pid, signal.SIGSTOP)
    try:
        for m in sets[3:]:
            h.publish(m)
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            h.executor.spin_once(timeout_sec=0.01)
    finally:
        os.kill(h.proc.pid, signal.SIGCONT)
    h.spin_until(lambda: len(h.references) >= len(sets), ANSWER_S, "answers to the whole backlog")
    assert _reference_stamps(h) == [m.stamp_ns for m in sets]
    values = h.wait_diag(lambda s: s["values"]["sets_used"] == str(len(sets)), 5.0, "all sets used",
                         start=0)[2]["values"]
    assert values["sync_dropped_sets"] == "0" and values["sets_rejected"] == "0"


# ----------------------------------------------------------------------------- 3. stale input
TIMEOUT = 0.3  # measurement_timeout of the stale tests [s]
MARGIN = 0.5  # detection allowance: watchdog period (≤ 0.05 s) plus scheduling on a loaded box [s]


def _go_stale(h, params):
    sets = [circle_set(k) for k in range(10)]
    for m in sets:
        h.send_and_answer(m)
    u0 = h.steering[-1][1]
    assert u0 == model_outputs("adaptive", params, sets)[-1].steering and u0 != 0.0
    n_before = len(h.steering)
    t_last = h.sent_at[-1]
    # The test's executor runs the diagnostics callback (created last) only when no answer is
    # waiting, so a start-up ERROR ("no measurement set received yet") may be taken only now:
    # wait for the ERROR of *this* gap, named by its message.
    err = h.wait_diag(lambda s: s["level"] == "ERROR" and "no usable measurement set" in s["message"],
                      TIMEOUT + MARGIN + 2.0, "the ERROR diagnostic")
    # when the node saw the gap, by its own clock (its report), and end to end by this
    # process's, which a loaded box may schedule late: only a loose bound there
    age = float(err[2]["values"]["time_since_last_set_s"])
    assert TIMEOUT < age <= TIMEOUT + MARGIN, age
    delay = err[0] - t_last
    assert TIMEOUT <= delay <= TIMEOUT + MARGIN + 2.0, delay
    # this gap is one stale event; a start-up wait for the first set may have counted one before
    events = int(err[2]["values"]["stale_events"])
    startup = [int(d[2]["values"]["stale_events"]) for d in h.diags if "received yet" in d[2]["message"]]
    assert events == 1 + (max(startup) if startup else 0) or (not startup and events == 2), events
    h.stale_events = events
    return sets, u0, n_before, t_last


def _resume(h, sets):
    n_ref, n_diag = len(h.references), len(h.diags)
    more = [circle_set(k) for k in range(len(sets) + 5, len(sets) + 8)]  # a gap: re-acquisition
    for m in more:
        h.send_and_answer(m)
    ok = h.wait_diag(lambda s: s["level"] == "OK", 5.0, "OK again after data return", start=n_diag)
    assert ok[2]["values"]["stale_events"] == str(h.stale_events)  # no new stale event
    assert ok[2]["values"]["status"] == "ok"
    assert _reference_stamps(h)[n_ref:] == [m.stamp_ns for m in more]


def test_stale_input_hold(harness):
    params = {"measurement_timeout": TIMEOUT, "on_stale": "hold", "steering_rate_limit": 0.01}
    h = harness(params)
    sets, u0, n_before, t_last = _go_stale(h, params)
    h.spin_until(lambda: len(h.steering) >= n_before + 3, 5.0, "three stale commands")
    assert [u for _, u in h.steering[n_before:]] == [u0] * (len(h.steering) - n_before)  # hold: unchanged
    assert all(t > t_last + TIMEOUT for t, _ in h.steering[n_before:])
    # a parameter change during the stale spell: the rebuilt law holds the same command, and
    # the watchdog goes on commanding with it
    (result,) = h.set_parameters([Parameter("P", Parameter.Type.DOUBLE, 0.2)])
    assert result.successful, result.reason
    n_changed = len(h.steering)
    h.spin_until(lambda: len(h.steering) >= n_changed + 3, 5.0, "three stale commands after the change")
    assert [u for _, u in h.steering[n_changed:]] == [u0] * (len(h.steering) - n_changed)
    _resume(h, sets)


def test_stale_commands_stop_at_the_limit_and_come_again_with_the_next_gap(harness):
    """stale_command_limit 0.4 s on the wall clock: the watchdog holds the command from the
    0.3-s timeout on and stops 0.4 s later, says so (ERROR, stale_commands_stopped), and sends
    nothing more however long the gap lasts; the data back, it tracks again, and its next gap
    is held again (so that a kite's actuator bridge hands the kite to its fallback only
    through a long one)."""
    limit = 0.4
    params = {"measurement_timeout": TIMEOUT, "on_stale": "hold", "steering_rate_limit": 0.01,
              "stale_command_limit": limit}
    h = harness(params)
    sets, u0, n_before, t_last = _go_stale(h, params)
    stopped = h.wait_diag(lambda s: s["values"]["stale_commands_stopped"] == "1", TIMEOUT + limit + MARGIN + 2.0,
                          "the stale commands stopped")
    assert f"on_stale=hold, stale_command_limit={limit:g} s ran out: commanding nothing" in stopped[2]["message"]
    h.spin_until(lambda: time.perf_counter() >= stopped[0] + 1.0, 5.0, "a second more of the gap")
    held = h.steering[n_before:]
    # the node's own clock decides; this process's receive times carry its scheduling (MARGIN)
    assert len(held) >= 2 and [u for _, u in held] == [u0] * len(held)
    assert all(t_last + TIMEOUT < t <= t_last + TIMEOUT + limit + MARGIN for t, _ in held), [t - t_last for t, _ in held]
    assert not [t for t, _ in held if t > stopped[0] + MARGIN]  # none after the stop, in a gap of 1.7 s and more
    values = stopped[2]["values"]
    assert int(values["stale_commands"]) <= round(limit / 0.05) + 1 and values["stale_events"] == str(h.stale_events)
    _resume(h, sets)
    n_again = len(h.steering)
    t_again = h.sent_at[-1]
    h.spin_until(lambda: len(h.steering) > n_again, TIMEOUT + MARGIN + 2.0, "a stale command in the next gap")
    assert h.steering[n_again][0] > t_again + TIMEOUT


def test_stale_input_neutral_ramps_at_the_rate_limit(harness):
    rate = 0.01
    params = {"measurement_timeout": TIMEOUT, "on_stale": "neutral", "steering_rate_limit": rate}
    h = harness(params)
    sets, u0, n_before, t_last = _go_stale(h, params)
    h.spin_until(lambda: any(u == 0.0 for _, u in h.steering[n_before:]), abs(u0) / rate + 5.0, "steering at 0")
    ramp = [(t, u) for t, u in h.steering[n_before:]]
    us = [u for _, u in ramp]
    first_zero = next(t for t, u in ramp if u == 0.0)
    assert all(abs(b) <= abs(a) for a, b in zip([u0] + us, us))  # monotonic towards 0
    assert all(u == 0.0 or math.copysign(1.0, u) == math.copysign(1.0, u0) for u in us)  # never overshoots
    # at the rate limit: not faster than |u0|/rate after the last command, not much slower
    ramp_time = first_zero - t_last
    assert abs(u0) / rate - 0.02 <= ramp_time <= max(abs(u0) / rate, TIMEOUT) + MARGIN, (u0, ramp_time)
    assert len(set(us)) > 3  # a ramp, not a jump
    _resume(h, sets)


# ----------------------------------------------------------------------------- 4. parameters
def test_out_of_range_parameters_are_refused_at_runtime(harness):
    params = {"measurement_timeout": 2.0}
    h = harness(params)
    D = ParameterType
    cases = [
        (Parameter("steering_limit", Parameter.Type.DOUBLE, -1.0),
         config_error(AdaptiveControllerConfig, steering_limit=-1.0)),
        (Parameter("kite_mass", Parameter.Type.DOUBLE, 0.0), config_error(AdaptiveControllerConfig, kite_mass=0.0)),
        (Parameter("kite_mass", Parameter.Type.INTEGER, 0), config_error(AdaptiveControllerConfig, kite_mass=0.0)),
        (Parameter("reference_elevation", Parameter.Type.DOUBLE, 1.3),
         config_error(AdaptiveControllerConfig, reference_elevation=1.3)),
        (Parameter("measurement_timeout", Parameter.Type.DOUBLE, 0.05),
         config_error(AdaptiveControllerConfig, measurement_timeout=0.05)),
        (Parameter("measurement_timeout", Parameter.Type.DOUBLE, 1e300),  # once overflowed ns and killed the node
         config_error(AdaptiveControllerConfig, measurement_timeout=1e300)),
        (Parameter("on_stale", Parameter.Type.STRING, "drift"), config_error(AdaptiveControllerConfig, on_stale="drift")),
        (Parameter("remedy", Parameter.Type.STRING, "magic"), config_error(AdaptiveControllerConfig, remedy="magic")),
        # a valid config this node cannot fly: the supervisor needs its model file
        (Parameter("supervisor", Parameter.Type.STRING, "model_predictive"),
         _node_refuses(AdaptiveControllerConfig(supervisor="model_predictive"))),
        # a double for an integer parameter: the config machinery's line naming it, not rclpy's
        (Parameter("spline_knots", Parameter.Type.DOUBLE, 2.5), config_error(AdaptiveControllerConfig, spline_knots=2.5)),
    ]
    for p, reason in cases:
        (result,) = h.set_parameters([p])
        assert not result.successful and result.reason == reason, (p.name, result.reason)
    (result,) = h.set_parameters([Parameter("controller", Parameter.Type.STRING, "pi")])
    assert not result.successful and "read-only" in result.reason
    (v,) = h.get_parameters(["steering_limit"])
    assert v.type == D.PARAMETER_DOUBLE and v.double_value == 0.015  # unchanged by the refusals
    (result,) = h.set_parameters([Parameter("spline_knots", Parameter.Type.DOUBLE, 21.0)])  # integral: taken as 21
    assert result.successful, result.reason
    (v,) = h.get_parameters(["spline_knots"])
    assert v.type == D.PARAMETER_INTEGER and v.integer_value == 21
    # descriptors generated from the config metadata
    future = h.params.describe_parameters(["kite_mass", "spline_knots", "controller", "on_stale"])
    h.spin_until(future.done, ANSWER_S, "describe_parameters")
    mass, knots, law, on_stale = future.result().descriptors
    assert mass.floating_point_range[0].from_value == 0.01 and mass.floating_point_range[0].to_value == 1e4
    assert mass.additional_constraints == ">= 0.01 and <= 10000.0 [kg]" and "kg" in mass.description
    assert (knots.integer_range[0].from_value, knots.integer_range[0].to_value) == (2, 1001)
    assert law.read_only and on_stale.additional_constraints == "one of hold, neutral"
    # a valid change is applied: the controller is rebuilt (state reset) with the new limit
    (result,) = h.set_parameters([Parameter("steering_limit", Parameter.Type.DOUBLE, 0.005)])
    assert result.successful, result.reason
    sets = [circle_set(k) for k in range(6)]
    for m in sets:
        h.send_and_answer(m)
    expected = model_outputs("adaptive", {**params, "steering_limit": 0.005}, sets)
    assert [u for _, u in h.steering] == [o.steering for o in expected]
    assert max(abs(u) for _, u in h.steering) == 0.005
    # the next diagnostics (at least once a second) count the change; the test executor may
    # not have taken any diagnostics yet, so wait for them rather than read the last one
    h.wait_diag(lambda s: s["values"].get("parameter_changes") == "1", 5.0, "the parameter change counted",
                start=0)


@pytest.mark.parametrize("dead_time", [0.0, 0.3])
def test_a_parameter_change_in_flight_moves_on_from_the_last_command(harness, dead_time):
    """The rebuilt law takes the last published command as the one in effect, so the steering
    moves on from it within the rate limit instead of stepping to neutral. Under a dead time
    (0.3 s: none of the four commands has acted at the last stamp) it also takes over the
    old law's commands in flight and predicts from them, which changes its commands."""
    # limits wide enough that the law does not sit at them: what it predicts shows in its commands
    params = {"measurement_timeout": 2.0, "dead_time": dead_time, "steering_limit": 0.1, "steering_rate_limit": 1.0}
    h = harness(params)
    before, after = [circle_set(k) for k in range(4)], [circle_set(k) for k in range(4, 12)]
    for m in before:
        h.send_and_answer(m)
    last = h.steering[-1][1]
    assert abs(last) > 0.003  # the circle needs steering: a step to 0 would show
    (result,) = h.set_parameters([Parameter("P", Parameter.Type.DOUBLE, 0.2)])
    assert result.successful, result.reason
    for m in after:
        h.send_and_answer(m)
    fresh = make_controller("adaptive", {**params, "P": 0.2})
    fresh.continue_from(last)
    blind = make_controller("adaptive", {**params, "P": 0.2})
    blind.continue_from(last)
    old = make_controller("adaptive", params)
    assert [old.update(m).steering for m in before] == [u for _, u in h.steering[:len(before)]]
    # the old law acquired its curve by moving it through the kite: the new ones carry it on
    assert old.acquisition_moves == 1
    fresh.continue_reference(old.reference)
    blind.continue_reference(old.reference)
    effective, in_flight = old.commands_in_flight(before[-1].stamp_ns)
    # D = 0.3 s: all four commands act at or after the last stamp (one acting at it is not in it)
    assert len(in_flight) == (4 if dead_time else 0)
    fresh.continue_flight(effective, in_flight)
    assert fresh.commands_in_flight(before[-1].stamp_ns) == (effective, in_flight)
    got = [u for _, u in h.steering[len(before):]]
    assert got == [fresh.update(m).steering for m in after]
    assert (got != [blind.update(m).steering for m in after]) == bool(dead_time)
    assert abs(got[0] - last) <= params["steering_rate_limit"] * 0.1 * (1 + 1e-12)  # one 10-Hz step within the rate limit


def test_the_reference_path_is_latched_and_sent_again_only_when_the_curve_moves(harness):
    """kite/controller/reference_path (transient local): a subscriber that joins after the
    node started still gets the curve, FigureEight's 400 points bit for bit; a gain change
    sends nothing, a reference_elevation change sends the moved curve, once."""
    from nav_msgs.msg import Path as PathMsg

    from kite_controller.reference import FigureEight

    h = harness()
    paths = []
    h.node.create_subscription(PathMsg, topics.REFERENCE_PATH, paths.append, qos.qos_profile(topics.REFERENCE_PATH))
    h.spin_until(lambda: len(paths) == 1, DISCOVERY_S, "the latched reference path")
    np.testing.assert_array_equal(conversions.path_from_msg(paths[0])[1], FigureEight().sample(400))
    assert paths[0].header.frame_id == topics.FRAME_GROUND
    (result,) = h.set_parameters([Parameter("K", Parameter.Type.DOUBLE, 2.5)])
    assert result.successful, result.reason
    (result,) = h.set_parameters([Parameter("reference_elevation", Parameter.Type.DOUBLE, 0.45)])
    assert result.successful, result.reason
    h.spin_until(lambda: len(paths) == 2, ANSWER_S, "the moved reference path")
    # no set flown yet: the curve moves at once (FigureEight.moved, ~1e-12 from a fresh build)
    moved = conversions.path_from_msg(paths[1])[1]
    np.testing.assert_array_equal(moved, FigureEight().moved(0.0, 0.45).sample(400))
    np.testing.assert_allclose(moved, FigureEight(elevation=0.45).sample(400), rtol=0, atol=1e-11)
    # the scripted kite flies 4.6° above the moved curve: the law acquires it by moving it through
    # the kite (acquire_move_distance), and the node sends the curve it now tracks, with the set's stamp
    law = make_controller("adaptive", {})
    law.move_reference(elevation=0.45)  # as the node did: before any set, at once
    law.update(circle_set(0))
    h.send_and_answer(circle_set(0))
    h.spin_until(lambda: len(paths) == 3, ANSWER_S, "the curve moved through the kite")
    assert law.reference_moving and conversions.path_from_msg(paths[2])[0] == circle_set(0).stamp_ns
    np.testing.assert_array_equal(conversions.path_from_msg(paths[2])[1], law.reference.sample(400))
    h.send_and_answer(circle_set(1))  # 0.1 s later, moving on: not sent again within a second of stamps
    for _ in range(50):
        h.executor.spin_once(timeout_sec=0.01)
    assert len(paths) == 3


def test_a_reference_move_in_flight_keeps_the_law_and_sends_the_moving_curve(harness):
    """A change of reference_elevation alone, in flight, moves the curve (move_reference at
    reference_slew_rate) instead of rebuilding the law: the commands are a library law's that
    was moved at the same set, and the path is re-sent as the curve goes, at most once per
    second of stamps and when it arrives."""
    from nav_msgs.msg import Path as PathMsg

    # acquired where it is (the scripted circle passes 0.02 rad from the curve): only this move
    params = {"measurement_timeout": 2.0, "acquire_move_distance": 10.0, "reference_slew_rate": 0.005}
    h = harness(params)
    paths = []
    h.node.create_subscription(PathMsg, topics.REFERENCE_PATH, paths.append, qos.qos_profile(topics.REFERENCE_PATH))
    h.spin_until(lambda: len(paths) == 1, DISCOVERY_S, "the latched reference path")
    before, after = [circle_set(k) for k in range(5)], [circle_set(k) for k in range(5, 25)]
    for m in before:
        h.send_and_answer(m)
    # 0.5° at 0.005 rad/s: 17 tracked steps of 0.0005 rad and a last one of 0.000227 rad
    target = math.radians(30.0 - 0.5)
    (result,) = h.set_parameters([Parameter("reference_elevation", Parameter.Type.DOUBLE, target)])
    assert result.successful, result.reason
    for m in after:
        h.send_and_answer(m)
    law = make_controller("adaptive", params)
    expected = [law.update(m) for m in before]
    law.move_reference(elevation=target)
    expected += [law.update(m) for m in after]
    assert [u for _, u in h.steering] == [o.steering for o in expected]
    assert _reference_stamps(h) == [m.stamp_ns for m in before + after]
    # the path: at start-up, after the first moving set (set 5), a second of stamps later (set 15)
    # and when the move ended (set 22)
    h.spin_until(lambda: len(paths) == 4, ANSWER_S, "the moving reference path")
    assert [conversions.path_from_msg(p)[0] for p in paths[1:]] == [after[k].stamp_ns for k in (0, 10, 17)]
    np.testing.assert_array_equal(conversions.path_from_msg(paths[3])[1], law.reference.sample(400))
    assert law.reference.elevation == target and not law.reference_moving
    diag = h.wait_diag(lambda s: s["values"].get("reference_moves") == "1" and s["values"]["reference_moving"] == "false",
                       5.0, "the move counted and ended", start=0)[2]
    assert diag["values"]["parameter_changes"] == "1"
    assert len(paths) == 4


def test_during_a_move_a_new_slew_rate_is_taken_in_flight_and_a_rebuild_carries_the_curve_on(harness):
    """Mid-move, reference_slew_rate alone is handed to the flying law (retarget), and a
    steering_limit change rebuilds the law on the curve where it is, which then moves on: the
    node's commands are those of library laws doing the same, and the curve never jumps."""
    params = {"measurement_timeout": 2.0, "acquire_move_distance": 10.0, "reference_slew_rate": 0.005}
    h = harness(params)
    sets = [circle_set(k) for k in range(20)]
    target = math.radians(29.0)
    law = make_controller("adaptive", params)
    expected, starts = [], []
    for k, m in enumerate(sets):
        if k == 4:
            (result,) = h.set_parameters([Parameter("reference_elevation", Parameter.Type.DOUBLE, target)])
            assert result.successful, result.reason
            law.move_reference(elevation=target)
        elif k == 8:
            (result,) = h.set_parameters([Parameter("reference_slew_rate", Parameter.Type.DOUBLE, 0.01)])
            assert result.successful, result.reason
            law.retarget(law.config.replace(reference_slew_rate=0.01))
        elif k == 12:
            (result,) = h.set_parameters([Parameter("steering_limit", Parameter.Type.DOUBLE, 0.012)])
            assert result.successful, result.reason
            fresh = make_controller("adaptive", law.config.replace(steering_limit=0.012))
            fresh.continue_from(expected[-1].steering)
            fresh.continue_reference(law.reference)
            law = fresh
        h.send_and_answer(m)
        expected.append(law.update(m))
        starts.append(law.reference.elevation)
        if k == 14:
            assert law.reference_moving  # 4 steps of 0.0005 and 6 of 0.001 (one an acquisition): still going
    assert [u for _, u in h.steering] == [o.steering for o in expected]
    # the curve's start moves by at most one slew step a sample, the rebuild included
    assert np.max(np.abs(np.diff([math.radians(30.0), *starts]))) <= 0.001 + 1e-12
    diag = h.wait_diag(lambda s: s["values"].get("parameter_changes") == "3", 5.0, "three changes", start=0)[2]
    assert diag["values"]["reference_moves"] == "1"


def test_reference_moves_count_from_the_first_set_answered_and_set_the_node_s_own_parameters(harness):
    """A rejected first set does not start the plan's clock: 0.5 s after the first set answered
    the node sets its own reference_elevation (the parameter shows it) and its commands are a
    library law's moved at that set."""
    params = {"measurement_timeout": 2.0, "acquire_move_distance": 10.0, "reference_moves": "0.5:0:29.5"}
    h = harness(params)
    h.publish(with_nan(circle_set(0)))
    h.wait_diag(lambda s: s["values"]["sets_rejected"] == "1", ANSWER_S, "the rejection reported")
    sets = [circle_set(k) for k in range(1, 12)]
    for m in sets:
        h.send_and_answer(m)
    law = make_controller("adaptive", params)
    expected = []
    for k, m in enumerate(sets):
        if k == 5:  # stamped 0.5 s after sets[0], the first set answered
            law.retarget(law.config.replace(reference_elevation=math.radians(29.5)))
        expected.append(law.update(m).steering)
    assert [u for _, u in h.steering] == expected
    (value,) = h.get_parameters(["reference_elevation"])
    assert value.double_value == math.radians(29.5)
    diag = h.wait_diag(lambda s: s["values"].get("reference_moves") == "1", 5.0, "the move counted", start=0)[2]
    assert diag["values"]["parameter_changes"] == "1"


def test_the_supervisor_model_is_read_once_and_flies_the_law_until_the_first_choice(harness, tmp_path):
    model = tmp_path / "model.yaml"
    model.write_text("plant: {kite: {mass: 13.0}}\nwind: {speed: 6.0}\n")
    params = {"measurement_timeout": 2.0}
    h = harness({**params, "supervisor": "model_predictive", "supervisor_model": str(model)})
    model.unlink()  # read at start-up: a rebuild must not need the file again
    (result,) = h.set_parameters([Parameter("P", Parameter.Type.DOUBLE, 0.2)])
    assert result.successful, result.reason
    sets = [circle_set(k) for k in range(6)]
    for m in sets:
        h.send_and_answer(m)
    # no choice before supervisor_start (12 s): the supervised node answers as the law does
    expected = model_outputs("adaptive", {**params, "P": 0.2}, sets)
    assert [u for _, u in h.steering] == [o.steering for o in expected]
    # its counters are on /diagnostics (no choice made yet, none waited for)
    diag = h.wait_diag(lambda s: s["values"].get("supervisor_plans") == "0", 5.0, "the supervisor's counters",
                       start=0)[2]
    assert diag["values"]["supervisor_failed_plans"] == "0" and diag["values"]["supervisor_plan_ms_last"] == ""
    assert diag["values"]["supervisor_dropped_plans"] == "0"
    assert float(diag["values"]["supervisor_wait_ms_max"]) == 0.0
    # a path that was never read is read when set, and refused if it is not there
    (result,) = h.set_parameters([Parameter("supervisor_model", Parameter.Type.STRING, str(tmp_path / "gone.yaml"))])
    assert not result.successful and "does not exist" in result.reason


def test_setting_the_supervisor_model_while_the_supervisor_is_off_keeps_the_law_flying(harness, tmp_path):
    """The documented in-flight recipe sets supervisor_model first: with the supervisor off the
    law does not read it, so the law flies on as if nothing had changed (it was rebuilt, its
    learnt weights lost, a QA pass); a file that is not there is refused at once."""
    model = tmp_path / "model.yaml"
    model.write_text("plant: {kite: {mass: 13.0}}\nwind: {speed: 6.0}\n")
    params = {"measurement_timeout": 2.0}
    h = harness(params)
    sets = [circle_set(k) for k in range(8)]
    for m in sets[:4]:
        h.send_and_answer(m)
    (result,) = h.set_parameters([Parameter("supervisor_model", Parameter.Type.STRING, str(tmp_path / "gone.yaml"))])
    assert not result.successful and result.reason.startswith("supervisor_model: config file") and \
        "does not exist" in result.reason
    (result,) = h.set_parameters([Parameter("supervisor_model", Parameter.Type.STRING, str(model))])
    assert result.successful, result.reason
    for m in sets[4:6]:
        h.send_and_answer(m)
    assert [u for _, u in h.steering] == [o.steering for o in model_outputs("adaptive", params, sets[:6])]
    # and the law flies on through a move of the reference after it (the review: the node died,
    # the flying law's config still naming the old model refused the move)
    (result,) = h.set_parameters([Parameter("reference_elevation", Parameter.Type.DOUBLE, 0.45)])
    assert result.successful, result.reason
    for m in sets[6:]:
        h.send_and_answer(m)
    assert h.proc.poll() is None and len(h.steering) == len(sets)


@pytest.mark.parametrize("how, name", [("-p", "kite_mass"), ("-p-double", "kite_mass"), ("-p-int-below", "K"),
                                       ("file", "steering_limit"), ("-p-supervisor", "supervisor"),
                                       ("-p-bad-model", "plant.kite"), ("-p-typo", "steering_limt"),
                                       ("-p-yaml-word", "on_stale"), ("-p-timeout", "measurement_timeout"),
                                       ("-p-sim-time", "use_sim_time")])
def test_invalid_startup_parameter_exits_nonzero_with_one_line(harness, tmp_path, how, name):
    # an integer for a float parameter outside the descriptor's range (kite_mass:=0, K:=-1)
    # once escaped as a traceback with status 1
    if how == "-p":
        extra = ["-p", "kite_mass:=0"]
        reason = config_error(AdaptiveControllerConfig, kite_mass=0.0)
    elif how == "-p-double":
        extra = ["-p", "kite_mass:=1e-300"]
        reason = config_error(AdaptiveControllerConfig, kite_mass=1e-300)
    elif how == "-p-bad-model":  # a section that is not a mapping once escaped as a traceback, status 1
        bad = tmp_path / "model.yaml"
        bad.write_text("plant: {kite: 5}\nwind: {}\n")
        extra = ["-p", "supervisor:=model_predictive", "-p", f"supervisor_model:={bad}"]
        reason = f"supervisor_model {str(bad)!r}: plant.kite = 5 is not allowed: must be a mapping of kite settings"
    elif how == "-p-supervisor":
        extra = ["-p", "supervisor:=model_predictive"]
        reason = _node_refuses(AdaptiveControllerConfig(supervisor="model_predictive"))
    elif how == "-p-typo":  # a name no law has: refused (another law's parameter is only ignored, with a warning)
        extra = ["-p", "steering_limt:=0.01"]
        reason = ("unknown parameter steering_limt: no law (adaptive, pi) has it (kite-controller's parameters: "
                  "docs/controller_node.md)")
    elif how == "-p-yaml-word":  # YAML reads off as false: the line says so, and what is allowed
        extra = ["-p", "on_stale:=off"]
        reason = ("parameter on_stale = False has the wrong type: expected a string (one of 'hold', 'neutral'; a YAML "
                  "word such as off or on is read as true or false unless quoted)")
    elif how == "-p-timeout":  # refused by the rule with path_length_gain: the line names both
        extra = ["-p", "measurement_timeout:=3.0"]
        reason = config_error(AdaptiveControllerConfig, measurement_timeout=3.0)
    elif how == "-p-sim-time":  # rclpy's own parameter, of the wrong type: was a 28-line traceback, status 1
        extra = ["-p", "use_sim_time:=maybe"]
        reason = ("Trying to set parameter 'use_sim_time' to 'maybe' of type 'STRING', expecting type 'BOOL': "
                  "use_sim_time")
    elif how == "-p-int-below":
        extra = ["-p", "K:=-1"]
        reason = config_error(AdaptiveControllerConfig, K=-1.0)
    else:
        f = tmp_path / "bad.yaml"
        f.write_text("/**:\n  ros__parameters:\n    steering_limit: -1.0\n")
        extra = ["--params-file", str(f)]
        reason = config_error(AdaptiveControllerConfig, steering_limit=-1.0)
    h = harness(extra=extra, wait=False)
    rc = h.proc.wait(30)
    lines = h.stderr().strip().splitlines()
    assert rc == 2
    assert lines == [f"kite-controller: error: {reason}"]
    assert name in lines[0]


def test_help_prints_the_usage_and_a_stray_argument_is_refused_before_any_node_starts():
    """`kite-controller --help` on a hardware machine had started the node, which activated
    itself and took the kite; now it prints the usage, and a word before --ros-args is refused
    in one line (exit 2). Neither initialises ROS."""
    from kite_controller import node

    helped = subprocess.run([sys.executable, "-m", "kite_controller.node", "--help"], capture_output=True, text=True,
                            timeout=60)
    assert helped.returncode == 0 and helped.stdout.strip() == node.USAGE.strip() and helped.stderr == ""
    stray = subprocess.run([sys.executable, "-m", "kite_controller.node", "bogus", "--ros-args", "-p", "K:=2.0"],
                           capture_output=True, text=True, timeout=60)
    assert stray.returncode == 2 and stray.stdout == ""
    assert stray.stderr.strip() == ("kite-controller: error: unrecognized arguments: bogus (ROS arguments follow "
                                    "--ros-args; --help for the usage)")


def test_the_fallback_role_answers_on_the_fallbacks_topics_only(harness):
    """`kite-controller --role fallback` (the kite's own controller, docs/hardware.md, section
    3): named kite_controller_fallback, it answers every set exactly as the ROS-free law does,
    on kite/steering_fallback and under kite/controller_fallback/, and sends nothing on
    kite/steering, where the primary's commands go."""
    h = harness(role="fallback")
    primary = []
    h.node.create_subscription(Float64, topics.STEERING, lambda m: primary.append(m.data),
                               qos.qos_profile(topics.STEERING))
    sets = [circle_set(k) for k in range(6)]
    for m in sets:
        h.send_and_answer(m)
    assert [u for _, u in h.steering] == [o.steering for o in model_outputs("adaptive", {}, sets)]
    h.spin_until(lambda: len(h.weights) == len(sets), ANSWER_S, "the weights of every set")
    assert len(h.tracking) == len(sets)
    names = dict(h.node.get_publisher_names_and_types_by_node(FALLBACK_NODE_NAME, h.ns))
    assert f"{h.ns}/kite/steering_fallback" in names and f"{h.ns}/kite/steering" not in names
    assert {f"{h.ns}/{t}" for t in topics.FALLBACK_TOPICS} <= set(names)
    assert primary == []


def test_an_unknown_role_is_refused_in_one_line():
    done = subprocess.run([sys.executable, "-m", "kite_controller.node", "--role", "pilot"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2 and done.stderr.strip() == (
        "kite-controller: error: argument --role: invalid choice: 'pilot' (choose from primary, fallback)")


# ----------------------------------------------------------------------------- 5. the PI law
def test_controller_pi_switches_the_law(harness):
    params = {"measurement_timeout": 2.0, "steering_limit": 0.3, "steering_rate_limit": 1.0}
    h = harness({"controller": "pi", **params})
    sets = [circle_set(k) for k in range(8)]
    for m in sets:
        h.send_and_answer(m)
    pi = model_outputs("pi", params, sets)
    adaptive = model_outputs("adaptive", params, sets)
    got = [u for _, u in h.steering]
    assert got == [o.steering for o in pi]
    assert got != [o.steering for o in adaptive]  # the data tell the laws apart
    assert h.weights == []  # the PI law has no estimator weights
    p, i = h.get_parameters(["P", "I"])
    assert (p.double_value, i.double_value) == (PIControllerConfig().P, PIControllerConfig().I)
    h.wait_diag(lambda s: s["values"]["controller"] == "pi", 5.0, "diagnostics of the pi node", start=0)


# ----------------------------------------------------------------------------- lifecycle
def _lifecycle_client(h, srv_type, service: str):
    """One client per service for the harness's node, made once: it waits for the service
    and then lets discovery settle (kite_sim.lifecycle.SETTLE_S), as the service answers
    only once it has matched the client's response reader and waits 100 ms for that. Fresh
    clients per call lost an answer now and then on a loaded box."""
    from kite_sim.lifecycle import SETTLE_S

    clients = h.__dict__.setdefault("_lifecycle_clients", {})
    if service not in clients:
        client = h.node.create_client(srv_type, f"{h.fqn}/{service}")
        assert client.wait_for_service(timeout_sec=DISCOVERY_S)
        _spin_for(h, SETTLE_S)
        clients[service] = client
    return clients[service]


def _spin_for(h, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        h.executor.spin_once(timeout_sec=0.05)


def _change_state(h, transition_id: int) -> bool:
    from lifecycle_msgs.srv import ChangeState

    request = ChangeState.Request()
    request.transition.id = transition_id
    future = _lifecycle_client(h, ChangeState, "change_state").call_async(request)
    h.spin_until(future.done, ANSWER_S, f"change_state {transition_id}")
    return future.result().success


def _lifecycle_state(h) -> str:
    from lifecycle_msgs.srv import GetState

    future = _lifecycle_client(h, GetState, "get_state").call_async(GetState.Request())
    h.spin_until(future.done, ANSWER_S, "get_state")
    return future.result().current_state.label


def test_a_node_started_without_autostart_answers_only_while_active(harness):
    """On its default autostart (false, as ROS 2 lifecycle nodes come up; it had been true, so
    a node started on its defaults, or by a launch file whose parameters file was missing,
    steered at once; a review): unconfigured, every set received and counted, none answered;
    after configure + activate the answers are a fresh controller's, exactly; deactivate
    stops them at once (lifecycle_msgs/srv/ChangeState, the ROS 2 managed-node contract)."""
    from lifecycle_msgs.msg import Transition

    h = harness({"measurement_timeout": 2.0, "autostart": None})
    assert _lifecycle_state(h) == "unconfigured"
    for k in range(3):
        h.publish(circle_set(k))
    d = h.wait_diag(lambda s: s["values"].get("sets_ignored_inactive") == "3", 5.0, "3 sets ignored", start=0)[2]
    assert d["level"] == "OK" and d["values"]["lifecycle_state"] == "unconfigured"
    assert d["values"]["sets_used"] == "0" and "not commanding" in d["message"]
    # their age on arrival all the same, for kite-operator check's clock-offset WARN (a review: "" before a flight)
    assert float(d["values"]["set_age_ms_median"]) > 0.0
    # validated while not flying, for kite-operator check, and a WARN (a review: a NaN INS passed the check)
    h.publish(with_nan(circle_set(3)))
    d = h.wait_diag(lambda s: s["values"].get("sets_rejected_nonfinite") == "1", 5.0, "the NaN set rejected")[2]
    assert d["level"] == "WARN" and d["values"]["sets_ignored_inactive"] == "4" and d["message"] == (
        "unconfigured: not commanding (lifecycle; configure and activate to fly); 1 measurement set(s) rejected "
        "since the last report")
    assert h.steering == [] and h.references == []
    # a transition that is not valid from the state is refused, and the node lives on (rclpy
    # 7.1 raised out of the service and ended the process: ros2/rclpy#1209)
    assert not _change_state(h, Transition.TRANSITION_ACTIVATE) and _lifecycle_state(h) == "unconfigured"
    assert _change_state(h, Transition.TRANSITION_CONFIGURE) and _lifecycle_state(h) == "inactive"
    mark = len(h.diags)
    assert _change_state(h, Transition.TRANSITION_ACTIVATE) and _lifecycle_state(h) == "active"
    assert not _change_state(h, Transition.TRANSITION_CONFIGURE) and h.proc.poll() is None
    # the report sent by the transition names the state it enters, not "activating"
    d = h.wait_diag(lambda s: s["values"].get("activations") == "1", 5.0, "the activation report", start=mark)[2]
    assert d["values"]["lifecycle_state"] == "active" and d["message"] == "waiting for the first measurement set"
    sets = [circle_set(k) for k in range(10, 30)]
    for m in sets:
        h.send_and_answer(m)
    assert [u for _, u in h.steering] == [o.steering for o in model_outputs("adaptive", {"measurement_timeout": 2.0},
                                                                            sets)]
    assert _change_state(h, Transition.TRANSITION_DEACTIVATE) and _lifecycle_state(h) == "inactive"
    answered = len(h.steering)
    for k in range(30, 33):
        h.publish(circle_set(k))
    d = h.wait_diag(lambda s: s["values"].get("sets_ignored_inactive") == "7", 5.0, "3 more sets ignored")[2]
    assert d["values"]["lifecycle_state"] == "inactive" and d["values"]["activations"] == "1"
    assert len(h.steering) == answered == 20 and d["values"]["sets_used"] == "20"


# ----------------------------------------------------------------------------- docs
def test_docs_list_every_declared_parameter():
    from kite_controller.node import parameter_descriptors

    text = (Path(__file__).resolve().parents[1] / "docs" / "controller_node.md").read_text()
    from kite_controller.node import parameters_markdown

    for cls in (AdaptiveControllerConfig, PIControllerConfig):
        for name, *_ in parameter_descriptors(cls):
            assert f"| `{name}` |" in text, f"docs/controller_node.md lacks {name}; regenerate with parameters_markdown()"
        # the whole table, ranges and defaults included, as generated from the config
        assert parameters_markdown(cls) in text, f"docs/controller_node.md's {cls.__name__} table is stale"


def test_a_rebuilt_node_keeps_the_measured_dead_time_and_a_new_stream_measures_afresh(node_context):
    """In-process: with dead_time_source = measured, a parameter change rebuilds the law with
    the ages the node has seen (D their median), an activation starts from none (D = dead_time)."""
    from kite_controller.node import ControllerNode

    node = ControllerNode(context=node_context, parameter_overrides=[
        AUTOSTART,
        Parameter("dead_time", Parameter.Type.DOUBLE, 0.05),
        Parameter("dead_time_source", Parameter.Type.STRING, "measured")])
    assert node.controller.dead_time_ns == 50_000_000
    for age_ms in (130, 130, 140):  # as _on_set records them, and hands each to the law
        node._set_ages.append(age_ms * 1_000_000)
        node.controller.observe_set_age(age_ms * 1_000_000)
    assert node.controller.dead_time_ns == 180_000_000
    old = node.controller
    (result,) = node.set_parameters([Parameter("P", Parameter.Type.DOUBLE, 0.2)])
    assert result.successful, result.reason
    assert node.controller is not old and node.controller.dead_time_ns == 180_000_000
    node._fresh_start()  # what an activation does: the kite may be anywhere, the latency too
    assert node.controller.dead_time_ns == 50_000_000 and not node._set_ages
    node.destroy_node()


def test_the_supervisor_worker_lives_with_the_node_and_the_switch_interval_is_restored(tmp_path, node_context):
    """In-process: a supervised node with supervisor_delay > 0 makes its worker thread when it
    builds the controller, shortens the interpreter's switch interval meanwhile, never waits
    for a late choice off sim time (and does on it), keeps the one
    worker over a rebuild, and on destroy shuts it
    down and restores the interval; with the delay at 0 it makes none."""
    from kite_controller.node import PLANNER_SWITCH_INTERVAL_S, SIM_TIME_PLAN_WAIT_S, ControllerNode

    model = tmp_path / "model.yaml"
    model.write_text("plant: {kite: {mass: 13.0}}\nwind: {speed: 6.0}\n")
    before = sys.getswitchinterval()
    overrides = [Parameter("supervisor", Parameter.Type.STRING, "model_predictive"),
                 Parameter("supervisor_model", Parameter.Type.STRING, str(model))]
    node = ControllerNode(context=node_context, parameter_overrides=[AUTOSTART, *overrides])
    worker = node._planner
    assert worker is not None and node.controller.executor is worker
    assert sys.getswitchinterval() == PLANNER_SWITCH_INTERVAL_S
    assert node.controller.wait_limit_s == 0.0  # wall clock: a late choice is dropped, never waited for
    old = node.controller
    (result,) = node.set_parameters([Parameter("P", Parameter.Type.DOUBLE, 0.2)])
    assert result.successful, result.reason
    assert node.controller is not old and node.controller.executor is worker
    node.destroy_node()
    assert node._planner is None and worker._shutdown
    assert sys.getswitchinterval() == before
    inline = ControllerNode(context=node_context, parameter_overrides=[
        AUTOSTART,
        *overrides, Parameter("supervisor_delay", Parameter.Type.DOUBLE, 0.0),
        Parameter("use_sim_time", Parameter.Type.BOOL, True)])
    assert inline._planner is None and inline.controller.executor is None
    # sim time: waits (lockstep bags stay deterministic), with a backstop against a hung worker
    assert inline.controller.wait_limit_s == SIM_TIME_PLAN_WAIT_S == 30.0
    assert sys.getswitchinterval() == before
    # the watchdog's clock is chosen at start-up: switching it in flight is refused in one line
    (result,) = inline.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, False)])
    assert not result.successful and result.reason.startswith("use_sim_time is fixed at start-up")
    assert inline.get_parameter("use_sim_time").value is True
    inline.destroy_node()


def test_on_stale_changes_in_flight_without_a_rebuild(node_context):
    """In-process: on_stale is the watchdog's policy, read only when a command is due
    without data, so a change of it is handed to the flying law (retarget): the estimates
    and the rest of the law's state are kept; anything else with it still rebuilds."""
    from kite_controller.node import ControllerNode

    node = ControllerNode(context=node_context, parameter_overrides=[AUTOSTART])
    law = node.controller
    (result,) = node.set_parameters([Parameter("on_stale", Parameter.Type.STRING, "neutral")])
    assert result.successful, result.reason
    assert node.controller is law and law.config.on_stale == "neutral" and node.counters["parameter_changes"] == 1
    assert node.counters["reference_moves"] == 0
    result = node.set_parameters_atomically([Parameter("on_stale", Parameter.Type.STRING, "hold"),
                                             Parameter("P", Parameter.Type.DOUBLE, 0.2)])
    assert result.successful and node.controller is not law and node.controller.config.on_stale == "hold"
    node.destroy_node()


def test_a_parameter_the_node_has_not_is_refused_with_its_name(node_context):
    """In-process (the parameter service takes the same path): rclpy's reason for an
    undeclared name names nothing, so the node says which, and whether another law has it."""
    from kite_controller.node import ControllerNode

    node = ControllerNode(context=node_context, parameter_overrides=[AUTOSTART])
    (result,) = node.set_parameters([Parameter("bogus", Parameter.Type.DOUBLE, 1.0)])
    assert not result.successful
    assert result.reason == "undeclared parameter bogus (kite-controller's parameters: docs/controller_node.md)"
    node.destroy_node()
    pi = ControllerNode(context=node_context,
                        parameter_overrides=[AUTOSTART, Parameter("controller", Parameter.Type.STRING, "pi")])
    (result,) = pi.set_parameters([Parameter("Gamma", Parameter.Type.DOUBLE, 1e4)])
    assert not result.successful
    assert result.reason == "Gamma: not a parameter of the pi law (the law is chosen at start-up: controller)"
    pi.destroy_node()


def test_a_supervisor_model_set_ahead_is_read_beside_the_loop_and_switching_on_reads_it_no_more(
        tmp_path, node_context, monkeypatch):
    """In-process: setting supervisor_model while the supervisor is off reads and builds the
    model on a thread of its own (the model library takes ~1.5 s to load on first use, which
    stopped the loop in flight); switching the supervisor on then waits for that thread and
    reads nothing again. A file that is no model is refused when switched on, with its
    reason, although it was read ahead."""
    import kite_controller.node as node_module
    from kite_controller.node import ControllerNode

    model = tmp_path / "model.yaml"
    model.write_text("plant: {kite: {mass: 13.0}}\nwind: {speed: 6.0}\n")
    node = ControllerNode(context=node_context, parameter_overrides=[AUTOSTART])
    reads = []
    real = node_module._model

    def counted(path, models):
        if path not in (models or {}):
            reads.append((path, threading.current_thread().name))
        return real(path, models)

    monkeypatch.setattr(node_module, "_model", counted)
    (result,) = node.set_parameters([Parameter("supervisor_model", Parameter.Type.STRING, str(model))])
    assert result.successful, result.reason
    assert str(model) in node._model_readers  # reading, beside the loop
    (result,) = node.set_parameters([Parameter("supervisor", Parameter.Type.STRING, "model_predictive")])
    assert result.successful, result.reason
    assert reads == [(str(model), "supervisor-model")] and str(model) in node._models
    assert node.controller.executor is node._planner is not None  # supervised
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant: {kite: 5}\nwind: {}\n")  # not a model: refused when the supervisor is switched on
    (result,) = node.set_parameters([Parameter("supervisor", Parameter.Type.STRING, "none")])
    (result,) = node.set_parameters([Parameter("supervisor_model", Parameter.Type.STRING, str(bad))])
    assert result.successful, result.reason
    reader = node._model_readers.get(str(bad))
    if reader is not None:
        reader.join()
    assert str(bad) not in node._model_readers  # a failed read ahead is forgotten: a fixed file is read ahead again
    (result,) = node.set_parameters([Parameter("supervisor", Parameter.Type.STRING, "model_predictive")])
    node.destroy_node()
    assert not result.successful and result.reason == (f"supervisor_model {str(bad)!r}: plant.kite = 5 is not allowed: "
                                                       "must be a mapping of kite settings")


def test_an_answer_whose_controller_raised_is_held_and_its_telemetry_says_so(monkeypatch, node_context):
    """In-process: controller.update raises on the third set. The node still answers it, with
    the last command (no NaN out), counts it held and a callback error, and publishes its
    telemetry with command_held = 1 and every other value undefined but set_age (the node's
    clock minus the stamp, known whatever the law did), so a bag counts it as the node does
    (and a --cycles plant waiting for the telemetry goes on)."""
    from rclpy.serialization import deserialize_message

    from kite_controller.node import ControllerNode

    node = ControllerNode(context=node_context, parameter_overrides=[AUTOSTART])
    steering, tracking = [], []
    monkeypatch.setattr(node._pub_steering, "publish", lambda data: steering.append(data))
    monkeypatch.setattr(node._pub_tracking, "publish", lambda data: tracking.append(data))
    sets = [circle_set(k) for k in range(4)]
    real_update = node.controller.update

    def update(m):
        if m.stamp_ns == sets[2].stamp_ns:
            raise RuntimeError("scripted failure")
        return real_update(m)

    monkeypatch.setattr(node.controller, "update", update)
    for m in sets:
        monkeypatch.setattr(node, "_decode", lambda parts, m=m: m)
        node._on_set(m.stamp_ns, {}, time.perf_counter_ns())
    assert len(steering) == len(tracking) == 4
    u = [conversions.float64_from_cdr(d) for d in steering]
    assert all(math.isfinite(x) for x in u) and u[2] == u[1]  # held, finite
    values = [conversions.scalars_from_msg(deserialize_message(d, JointState))[1] for d in tracking]
    assert [v["command_held"] for v in values] == [0.0, 0.0, 1.0, 0.0]
    assert all(math.isnan(v) for k, v in values[2].items() if k not in ("command_held", "set_age"))
    ages = [v["set_age"] for v in values]  # the wall clock (no sim time) minus stamps from 1000 s on
    assert all(math.isfinite(a) and a > 0 for a in ages) and ages == sorted(ages, key=lambda a: -a)
    assert node.counters["sets_held"] == 1 and node.counters["callback_errors"] == 1
    assert node.counters["output_guard"] == 0  # no bad output: counted once, as the error it is (was 2)
    node.destroy_node()


def test_the_held_command_of_a_raising_controller_keeps_a_steering_limit_lowered_since(monkeypatch, node_context):
    """In-process: the last command was 0.01, then steering_limit is lowered to 0.004 and the
    next set's controller raises. The held command went out as 0.01, beyond the new limit,
    until the law answered again (a review); it is the last command within the limit now."""
    from rclpy.parameter import Parameter

    from kite_controller.node import ControllerNode

    node = ControllerNode(context=node_context, parameter_overrides=[AUTOSTART])
    steering = []
    monkeypatch.setattr(node._pub_steering, "publish", lambda data: steering.append(data))
    k = 0
    while abs(node._last_command) < 0.01:  # the law ramps at 0.005 rad a set towards the limit
        m = circle_set(k)
        monkeypatch.setattr(node, "_decode", lambda parts, m=m: m)
        node._on_set(m.stamp_ns, {}, time.perf_counter_ns())
        k += 1
        assert k < 100
    last = node._last_command
    assert node.set_parameters([Parameter("steering_limit", Parameter.Type.DOUBLE, 0.004)])[0].successful

    def update(m):
        raise RuntimeError("scripted failure")

    monkeypatch.setattr(node.controller, "update", update)
    m = circle_set(k)
    monkeypatch.setattr(node, "_decode", lambda parts, m=m: m)
    node._on_set(m.stamp_ns, {}, time.perf_counter_ns())
    held = conversions.float64_from_cdr(steering[-1])
    assert held == math.copysign(0.004, last) and node.counters["output_guard"] == 0
    node.destroy_node()


def test_a_part_lagging_almost_the_timeout_at_200_hz_still_completes_every_set(node_context):
    """In-process: the node's synchroniser held 64 partial sets whatever the rate, 0.32 s at
    200 Hz, so an attitude 0.33 s behind the other parts (within measurement_timeout, 0.5 s)
    dropped every set (a review: 64 of 1000 completed). It now holds the horizon's worth."""
    from rclpy.parameter import Parameter

    from kite_controller.node import ControllerNode

    node = ControllerNode(context=node_context,
                          parameter_overrides=[AUTOSTART, Parameter("rate", Parameter.Type.DOUBLE, 200.0)])
    period, lag = 5_000_000, 450_000_000
    arrivals = []
    for k in range(1000):
        arrivals += [(k * period, t, k * period) for t in topics.MEASUREMENT_TOPICS if t != topics.ATTITUDE]
        arrivals.append((k * period + lag, topics.ATTITUDE, k * period))
    done = [node._sync.add(t, stamp, b"") for _, t, stamp in sorted(arrivals, key=lambda a: a[0])]
    assert sum(d is not None for d in done) == 1000 and node._sync.counters.dropped_sets == 0
    node.destroy_node()


def test_the_wall_clock_watchdog_keeps_ticking_through_a_step_of_the_system_clock(node_context):
    """In-process, on a wall clock: the watchdog's timer was on the node's clock, the system
    time, and an NTP step back of X s stopped it for X s: no stale command, no ERROR, no
    diagnostics (a review). It runs on the steady clock, which no step moves; its ticks still
    read the node's clock, so a step back restarts the wait (docs/controller_node.md)."""
    from rclpy.clock import ClockType

    from kite_controller.node import ControllerNode

    node = ControllerNode(context=node_context, parameter_overrides=[AUTOSTART])
    assert node._timer.clock.clock_type == ClockType.STEADY_TIME
    assert node.get_clock().clock_type == ClockType.ROS_TIME
    deadline = time.monotonic() + 5.0
    while node._timer.time_until_next_call() > 0:  # it comes due on the steady clock
        assert time.monotonic() < deadline
        time.sleep(0.01)
    node.destroy_node()


@pytest.mark.parametrize("step_s", [-10.0, 10.0])
def test_a_step_of_the_system_clock_neither_restarts_the_wait_nor_looks_like_a_gap(node_context, step_s):
    """On a wall clock the watchdog measured the wait on the node's clock, the system time: a
    step back while stale restarted it (the ERROR said "for 0.00 s" and the stale commands
    paused for measurement_timeout), a step forward looked like a gap (a review). It waits on
    the steady clock: the ticks here read a node clock stepped by ``step_s``, the wait goes on."""
    from rclpy.parameter import Parameter

    from kite_controller.node import ControllerNode

    timeout = 0.2
    node = ControllerNode(context=node_context, parameter_overrides=[
        AUTOSTART,
        Parameter("measurement_timeout", Parameter.Type.DOUBLE, timeout)])
    t0 = node.get_clock().now().nanoseconds
    node._tick(t0)  # the wait for the first set begins
    if step_s > 0:
        node._tick(t0 + int(step_s * 1e9))  # 10 s later by the system clock, at once by the steady one
        assert not node._stale and node.counters["stale_events"] == 0
    time.sleep(timeout + 0.05)
    node._tick(t0 + int(0.25e9))
    assert node._stale and node.counters["stale_events"] == 1
    node._tick(t0 + int(0.25e9) + int(step_s * 1e9))  # the clock stepped while stale
    level, message = node._level_and_message(t0 + int(0.25e9) + int(step_s * 1e9))
    waited = float(message.split(" for ", 1)[1].split(" s ", 1)[0])
    assert node._stale and level == diagnostics.ERROR and timeout < waited < timeout + 5.0, message
    assert node.counters["stale_events"] == 1
    node.destroy_node()


def test_the_clock_bridge_follows_a_sim_clock_that_starts_over(node_context):
    """kite-clock-bridge fixed its origin at the first /clock: after the sim restarted, every
    forwarded set was stamped in the past by the time flown (the controller's stamp_check
    dropped them all) while its status said OK (a review). A /clock more than 1 s back moves
    the origin; an origin taken from a set before any /clock gives way to the first /clock's."""
    from rclpy.node import Node

    from kite_msgs_py import cdr
    from kite_sim.nodes.clock_bridge import ClockBridgeNode

    node = Node("kite_clock_bridge", context=node_context)
    bridge = ClockBridgeNode(lambda: False, node=node)
    try:
        s = 1_000_000_000
        bridge._forwarder(topics.POSITION)(cdr.cdr_point_stamped(0, np.array([1.0, 0.0, 0.0])))
        assert bridge._origin_from_set
        bridge._on_clock(cdr.cdr_clock(0), {"source_timestamp": 1_000 * s})
        assert bridge.origin_ns == 1_000 * s and not bridge._origin_from_set
        bridge._on_clock(cdr.cdr_clock(300 * s), {"source_timestamp": 1_300 * s})
        assert bridge.origin_ns == 1_000 * s and bridge.sim_now_ns == 300 * s
        bridge._on_clock(cdr.cdr_clock(int(299.5 * s)), {"source_timestamp": 1_300 * s})  # out of order, not back
        assert bridge.origin_ns == 1_000 * s and bridge.counters["clock_restarts"] == 0
        # another /clock source in the domain, far behind, between the plant's: no restart
        for k in range(3):
            bridge._on_clock(cdr.cdr_clock(10 * s), {"source_timestamp": (1_300 + k) * s})
            bridge._on_clock(cdr.cdr_clock((301 + k) * s), {"source_timestamp": (1_301 + k) * s})
        assert bridge.origin_ns == 1_000 * s and bridge.counters["clock_restarts"] == 0
        bridge._on_clock(cdr.cdr_clock(0), {"source_timestamp": 1_400 * s})  # a new run: two /clocks of it
        assert bridge.origin_ns == 1_000 * s
        bridge._on_clock(cdr.cdr_clock(s // 10), {"source_timestamp": 1_400 * s + s // 10})
        assert bridge.origin_ns == 1_400 * s and bridge.sim_now_ns == s // 10 and bridge.counters["clock_restarts"] == 1
        out = cdr.restamped(cdr.cdr_point_stamped(2 * s, np.array([1.0, 0.0, 0.0])), bridge.origin_ns)
        assert cdr.stamp_from_cdr(out) == 1_402 * s  # a set 2 s into the new run: fresh, not 300 s old
    finally:
        node.destroy_node()


def test_kite_sensors_publishes_no_set_that_is_not_finite(node_context):
    """A plant state gone NaN went out on the measurement topics as it was (a review: the
    plant ends such a run, but nothing non-finite may be published). The set is counted, not
    published, not announced to the plant as released, and the instant is acknowledged."""
    from rclpy.node import Node

    from kite_sim.nodes import cdr_joint_state
    from kite_sim.nodes.sensors_node import SensorsNode

    node = Node("kite_sensors", context=node_context)
    sensors = SensorsNode(lambda: False, node=node)
    sent, acks = [], []
    for topic, pub in sensors._pubs.items():
        pub.publish = lambda data, t=topic: sent.append(t)
    sensors._pub_wind.publish = lambda data: sent.append("wind")
    sensors._pub_ack.publish = acks.append
    try:
        names = topics.SIM_STATE_NAMES
        values = dict.fromkeys(names, 0.0)
        values.update(sampled=1.0, position_x=math.nan, position_z=100.0, attitude_w=1.0, tether_length=300.0,
                      node_count=25.0)
        sensors._handle_state(cdr_joint_state(0, names, [values[n] for n in names]))
        assert sensors.counters["not_finite"] == 1 and sensors.counters["callback_errors"] == 0
        assert sent == ["wind"] and len(acks) == 1  # the wind at the kite is finite; the instant is acknowledged
        values.update(position_x=250.0)
        sensors._handle_state(cdr_joint_state(100_000_000, names, [values[n] for n in names]))
        assert sorted(sent[1:]) == sorted([*topics.MEASUREMENT_TOPICS, "wind"]) and len(acks) == 2
    finally:
        node.destroy_node()


def test_the_reports_read_the_watchdog_s_wait_without_moving_it(node_context):
    """In sim time the diagnostics read rclpy's clock, which can stand an instant behind the
    node's own /clock: their look at the wait had restarted it there, moving the watchdog's
    reference back (a review). Only the watchdog's own look starts the wait."""
    from rclpy.parameter import Parameter

    from kite_controller.node import ControllerNode

    node = ControllerNode(context=node_context,
                          parameter_overrides=[AUTOSTART, Parameter("use_sim_time", Parameter.Type.BOOL, True)])
    try:
        node._last_used_clock = 5_000_000_000
        assert node._waited_ns(4_900_000_000, begin=False) == 0 and node._last_used_clock == 5_000_000_000
        assert node._waited_ns(5_300_000_000, begin=False) == 300_000_000
        assert node._waited_ns(4_900_000_000) == 0 and node._last_used_clock == 4_900_000_000  # the watchdog's: a step back
    finally:
        node.destroy_node()


def test_a_supervisor_whose_choices_fail_warns_and_one_it_cannot_fly_is_refused(harness, tmp_path):
    """A review: the supervisor's failed and late choices were counted on /diagnostics, the level
    OK, while the law flew without them; a steering_limit beyond the model's made every choice fail."""
    model = tmp_path / "model.yaml"
    # a model of a 200-m line, the kite 300 m out: every start refused (more than 3 % apart)
    model.write_text("plant: {tether: {length: 200.0}}\nwind: {speed: 6.0}\n")
    h = harness({"measurement_timeout": 2.0, "supervisor": "model_predictive", "supervisor_model": str(model),
                 "supervisor_start": 0.0, "supervisor_delay": 0.0})
    for k in range(8):
        h.send_and_answer(circle_set(k))
    d = h.wait_diag(lambda s: s["values"].get("supervisor_failed_plans") not in (None, "0"), 5.0,
                    "a failed choice counted", start=0)[2]
    assert d["level"] == "WARN" and "the supervisor missed" in d["message"] and "failed: the prediction model" in d["message"]
    (result,) = h.set_parameters([Parameter("steering_limit", Parameter.Type.DOUBLE, 0.6)])
    assert not result.successful
    assert "steering_limit = 0.6 is out of range for the supervisor: must be <= 0.5 [rad]" in result.reason


def test_on_a_wall_clock_stamps_stepped_back_with_the_clock_keep_the_command_in_effect(node_context):
    """Parts that pass stamp_check are stamped near this node's clock, so stamps more than
    measurement_timeout back are that clock stepped back (chrony, PTP), not a new flight: the
    law is rebuilt on the new stamps and continues from the command in effect (a review: a full
    reset stepped it to neutral at once). Without stamp_check (a bag replayed in a loop) it is
    a full reset, as before."""
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from kite_controller.node import ControllerNode

    def parts(m):
        msgs = conversions.measurement_to_msgs(m)
        return {t: serialize_message(msgs[t]) for t in topics.MEASUREMENT_TOPICS}

    params = {"measurement_timeout": 2.0}
    sets = [circle_set(k) for k in range(30, 60)]
    ours = model_outputs("adaptive", params, sets)
    assert abs(ours[-1].steering) > 0.005  # a command far from neutral to keep
    for stamp_check in (True, False):
        node = ControllerNode(context=node_context, parameter_overrides=[
            AUTOSTART,
            Parameter("measurement_timeout", Parameter.Type.DOUBLE, 2.0),
            Parameter("stamp_check", Parameter.Type.BOOL, stamp_check)])
        try:
            for m in sets:
                node._on_set(m.stamp_ns, parts(m), time.perf_counter_ns())
            assert node._last_command == ours[-1].steering
            back = [circle_set(k, stamp=sets[-1].stamp_ns - 5 * 10**9 + k * 100_000_000) for k in range(60, 63)]
            node._on_set(back[0].stamp_ns, parts(back[0]), time.perf_counter_ns(), restart=True)
            assert node.counters["stream_restarts"] == 1
            if stamp_check:  # within the rate limit of the command in effect, not a step to neutral
                assert abs(node._last_command - ours[-1].steering) <= 0.05 * 0.1 + 1e-12
                fresh = make_controller("adaptive", params)
                fresh.continue_from(ours[-1].steering)
                assert node._last_command == fresh.update(back[0]).steering
            else:  # a fresh law from neutral
                assert node._last_command == model_outputs("adaptive", params, back[:1])[0].steering
        finally:
            node.destroy_node()


def test_a_stream_of_rejected_sets_is_reported_once_a_period_not_at_every_set(harness):
    """A review: /diagnostics went out at every rejected set, so an INS publishing NaN while it
    aligns, at 200 Hz, flooded it at 200 Hz. The first rejection of a reporting period is
    reported at once, the rest with the periodic report."""
    h = harness({"measurement_timeout": 2.0})
    h.send_and_answer(circle_set(0))
    start = len(h.diags)
    for k in range(1, 21):
        h.publish(with_nan(circle_set(k)))
    h.wait_diag(lambda s: s["values"]["sets_rejected"] != "0", ANSWER_S, "the first rejection reported", start=start)
    h.wait_diag(lambda s: s["values"]["sets_rejected"] == "20", 5.0, "all 20 counted", start=start)
    # one at the first rejection, then the periodic reports (at most ~1 a second, plus a level change)
    assert len(h.diags) - start <= 5


def test_the_wait_loop_takes_the_messages_waiting_before_it_runs_a_ready_timer(node_context):
    """A review: the loop ran ready timers before taking the messages waiting, so after a stall
    of the process the watchdog declared the data stale (and sent a stale command) while fresh
    sets were still queued. Messages first, then the timers."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import Float64 as F64

    from kite_msgs_py.waitloop import WaitLoop

    node = Node("order", context=node_context)
    executor = SingleThreadedExecutor(context=node_context)
    executor.add_node(node)
    order = []
    node.create_subscription(F64, "order_topic", lambda m: order.append(("msg", m.data)), 10)
    pub = node.create_publisher(F64, "order_topic", 10)
    loop = WaitLoop(executor)
    try:
        deadline = time.monotonic() + 5.0
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            loop.spin_once(0.01)
        node.create_timer(0.05, lambda: order.append(("tick", None)))
        time.sleep(0.1)  # the process "stalls": the timer is due, and then the messages come
        for k in range(3):
            pub.publish(F64(data=float(k)))
        time.sleep(0.05)
        while len(order) < 4 and time.monotonic() < deadline:
            loop.spin_once(0.1)
        assert order[:4] == [("msg", 0.0), ("msg", 1.0), ("msg", 2.0), ("tick", None)]
    finally:
        executor.shutdown()
        node.destroy_node()


def test_a_driver_restarted_in_another_frame_is_seen(node_context):
    """A review: the frame id was checked at the first part of each topic per process, so a
    driver restarted publishing in map/ENU was flown silently as the ground frame and the
    diagnostics kept the first frame. Each part's frame id bytes are compared with the last."""
    from rclpy.parameter import Parameter

    from kite_controller.node import ControllerNode
    from kite_msgs_py import cdr

    node = ControllerNode(context=node_context, parameter_overrides=[
        AUTOSTART,
        Parameter("measurement_timeout", Parameter.Type.DOUBLE, 2.0)])
    try:
        for k, frame in enumerate(["ground", "ground", "map", "map", "ground"]):
            node._on_part(topics.POSITION, cdr.cdr_point_stamped(10**9 + k * 10**8, (300.0, 0.0, 100.0), frame))
            assert node._frames[topics.POSITION] == frame
    finally:
        node.destroy_node()


def test_the_stale_reason_names_parts_that_repeat_a_stamp_with_other_bytes(node_context):
    """A review: two publishers on the measurement topics (or a driver stamping several samples
    alike) complete no set, and the stale reason said the newest stamps lay "0.000 ms apart"."""
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from kite_controller.node import ControllerNode

    def parts(m):
        msgs = conversions.measurement_to_msgs(m)
        return {t: serialize_message(msgs[t]) for t in topics.MEASUREMENT_TOPICS}

    node = ControllerNode(context=node_context, parameter_overrides=[
        AUTOSTART,
        Parameter("measurement_timeout", Parameter.Type.DOUBLE, 2.0),
        Parameter("stamp_check", Parameter.Type.BOOL, False)])  # (the scripted stamps are not the wall clock's)
    try:
        for k in range(3):
            stamp = circle_set(k).stamp_ns
            a, b = parts(circle_set(k)), parts(circle_set(k + 40, stamp=stamp))  # two kites, one stamp
            for t in topics.MEASUREMENT_TOPICS:
                node._on_part(t, a[t])
                node._on_part(t, b[t])
        assert node.counters["sets_completed"] == 0
        kind, text = node._why_no_set()
        assert kind == "conflicts" and "repeated a stamp with other bytes (two publishers on one topic" in text
    finally:
        node.destroy_node()
