"""``kite-operator``: the ground station's command line for a running kite-controller.

The value conversion is tested without ROS; the rest against a ``kite-controller`` process
started without ``autostart`` (the hardware setting) in a ROS domain and namespace of its own,
each ``kite-operator`` call a process of its own, as a ground station's would be.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ros_domains import next_domain

from kite_msgs_py import topics
from kite_sim.cli.operator import coerce, main, preflight, steering_refusal
from process_group import stop_group

BIN = Path(sys.executable).parent
_COUNTER = itertools.count()


# ----------------------------------------------------------------------------- without ROS
def test_a_value_is_converted_to_the_declared_type_or_refused_by_name():
    from rcl_interfaces.msg import ParameterType as T

    assert coerce("kite_mass", "20", T.PARAMETER_DOUBLE) == 20.0
    assert isinstance(coerce("kite_mass", "20", T.PARAMETER_DOUBLE), float)
    assert coerce("stamp_check", "false", T.PARAMETER_BOOL) is False
    assert coerce("seed", "7", T.PARAMETER_INTEGER) == 7
    assert coerce("on_stale", "neutral", T.PARAMETER_STRING) == "neutral"
    assert coerce("label", "010", T.PARAMETER_STRING) == "010"  # a string stays as typed
    assert coerce("weights", "[1, 2.5]", T.PARAMETER_DOUBLE_ARRAY) == [1.0, 2.5]
    # YAML 1.1 (PyYAML) reads these as strings; as numbers they are what everybody means
    assert coerce("dead_time", "1e-3", T.PARAMETER_DOUBLE) == 0.001
    assert coerce("dead_time", "-.5", T.PARAMETER_DOUBLE) == -0.5
    assert coerce("seed", "010", T.PARAMETER_INTEGER) == 10
    assert coerce("seed", "0x10", T.PARAMETER_INTEGER) == 16
    assert coerce("weights", "[1e-3, 2]", T.PARAMETER_DOUBLE_ARRAY) == [0.001, 2.0]
    # list items as a value of their own type would be (a review: YAML made them 'False', '8', 90.0)
    assert coerce("labels", "[a, off, yes, 010, null, 1.0]", T.PARAMETER_STRING_ARRAY) == \
        ["a", "off", "yes", "010", "null", "1.0"]
    assert coerce("weights", "[010, -.5]", T.PARAMETER_DOUBLE_ARRAY) == [10.0, -0.5]
    assert coerce("flags", "[true, off]", T.PARAMETER_BOOL_ARRAY) == [True, False]
    assert coerce("labels", "['q', ' pad', \"a #b\"]", T.PARAMETER_STRING_ARRAY) == ["q", " pad", "a #b"]
    assert coerce("seeds", "[]", T.PARAMETER_INTEGER_ARRAY) == []
    for name, text, code, message in (
            ("kite_mass", "heavy", T.PARAMETER_DOUBLE, "kite_mass = heavy has the wrong type: expected a number"),
            ("kite_mass", "true", T.PARAMETER_DOUBLE, "kite_mass = true has the wrong type: expected a number"),
            ("seed", "1.5", T.PARAMETER_INTEGER, "seed = 1.5 has the wrong type: expected an integer"),
            ("stamp_check", "1", T.PARAMETER_BOOL, "stamp_check = 1 has the wrong type: expected true or false"),
            ("weights", "2.0", T.PARAMETER_DOUBLE_ARRAY,
             "weights = 2.0 has the wrong type: expected a list like [1.0, 2.0]"),
            ("dead_time", "1:30", T.PARAMETER_DOUBLE, "dead_time = 1:30 has the wrong type: expected a number"),
            ("weights", "[1, 1:30]", T.PARAMETER_DOUBLE_ARRAY, "weights = 1:30 has the wrong type: expected a number"),
            ("seed", "99999999999999999999", T.PARAMETER_INTEGER,
             "seed = 99999999999999999999 is out of range: must be a 64-bit integer")):
        with pytest.raises(ValueError) as info:
            coerce(name, text, code)
        assert str(info.value) == message


@pytest.mark.parametrize("argv, message", [
    (["set"], "kite-operator: error: set needs NAME=VALUE ..."),
    (["get"], "kite-operator: error: get needs NAME ..."),
    (["fly", "now"], "kite-operator: error: fly takes no arguments (got now)"),
    (["state", "--watch"], "kite-operator: error: --watch and --values go with status"),
    (["status", "--gather", "5"], "kite-operator: error: --gather goes with check"),
    (["deactivate", "--force"], "kite-operator: error: --force goes with fly"),
    (["check", "--gather", "1"], "kite-operator: error: --gather 1 is out of range: must be >= 1.5 and <= 600 [s]"),
    (["--timeout", "0", "state"], "kite-operator: error: --timeout 0 is out of range: must be > 0 and <= 3600 [s]"),
    (["--timeout", "inf", "state"], "kite-operator: error: --timeout inf is out of range: must be > 0 and <= 3600 [s]"),
    (["get", "rate", "rate"], "kite-operator: error: rate given more than once"),
    (["set", "rate=5", "on_stale=hold", "rate=6"], "kite-operator: error: rate given more than once"),
    (["--namespace", "/kite-1", "state"], "kite-operator: error: --namespace '/kite-1' is not a ROS name: namespace "
                                          "must not contain characters other than alphanumerics, '_', or '/'"),
    (["--node", "foo-bar", "state"], "kite-operator: error: --node 'foo-bar' is not a ROS name: node name must not "
                                     "contain characters other than alphanumerics or '_'"),
])
def test_usage_errors_are_one_line_and_exit_2_before_ros_starts(argv, message, capsys):
    assert main(argv) == 2
    assert capsys.readouterr().err.strip().splitlines() == [message]


def _status(level: str, message: str, **values) -> dict:
    return {"level": level, "name": "kitetrack/controller", "message": message,
            "values": {k: str(v) for k, v in values.items()}}


def test_the_pre_flight_verdicts_by_hand():
    """preflight() without ROS: a ready kite passes (a recorder WARN aside); each way of not
    being ready is a FAIL naming what is missing, and the rate is judged against the
    controller's own (20 sets in 2 s at 10 Hz pass; 14 warn; 0 fail with the controller's
    reason)."""
    all_five = dict.fromkeys(topics.MEASUREMENT_TOPICS, 1)
    statuses = [(10.0, _status("OK", "unconfigured: not commanding", sets_completed=40, parts_rejected_stamp=0,
                               sets_rejected=0)),
                (12.0, _status("OK", "unconfigured: not commanding", sets_completed=60, parts_rejected_stamp=0))]
    ready = preflight("/kite1", "unconfigured", all_five, ["pod_driver", "kite_recorder"], statuses, 10.0,
                      {"kitetrack/nav_adapter": {"level": "OK", "message": "publishing"}})
    assert ready == [
        ("PASS", "controller", "unconfigured: not commanding; `kite-operator fly` hands it the kite"),
        ("PASS", "measurements", "a publisher on each of the five measurement topics"),
        ("PASS", "sets", "10.0 sets/s complete, the controller's rate 10 Hz"),
        ("PASS", "actuator", "pod_driver subscribes /kite1/kite/steering"),
        ("PASS", "nav_adapter", "OK: publishing")]
    slow = [statuses[0], (12.0, _status("OK", "", sets_completed=54, parts_rejected_stamp=3, sets_rejected=2))]
    missing = dict(all_five, **{"kite/attitude": 0})
    bad = preflight("", "active", missing, ["kite_recorder", "kite_viz"], slow, 10.0,
                    {"kitetrack/nav_adapter": {"level": "ERROR", "message": "no measurement set for 3.0 s"}})
    assert bad == [
        ("WARN", "controller", "active: it commands the kite already"),
        ("FAIL", "measurements", "no publisher on /kite/attitude"),
        ("WARN", "sets", "7.0 sets/s complete, the controller's rate 10 Hz"),
        ("FAIL", "stamps", "3 parts dropped for their stamps in 2.0 s (stamp_check: are the drivers on the "
                           "controller's clock?)"),
        ("WARN", "sets", "2 of 14 sets rejected (not finite, not a unit quaternion, or undecodable: the controller's "
                         "sets_rejected_*); flying, it holds its command for each"),
        ("FAIL", "actuator", "nothing but the recorder subscribes /kite/steering: is the pod's driver running?"),
        ("FAIL", "nav_adapter", "ERROR: no measurement set for 3.0 s")]
    # an INS publishing NaN before its alignment: every set rejected (the controller validates them
    # while inactive; a review: it passed, and once flown every set was held)
    nan = [statuses[0], (12.0, _status("OK", "", sets_completed=60, parts_rejected_stamp=0, sets_rejected=20))]
    assert preflight("/k", "inactive", all_five, ["x"], nan, 10.0, {})[2:4] == [
        ("PASS", "sets", "10.0 sets/s complete, the controller's rate 10 Hz"),
        ("FAIL", "sets", "20 of 20 sets rejected (not finite, not a unit quaternion, or undecodable: the controller's "
                         "sets_rejected_*); flying, it holds its command for each")]
    silent = [statuses[0], (12.0, _status("ERROR", "no measurement set received yet", sets_completed=40))]
    assert preflight("/k", "finalized", {}, [], silent, None, {})[:3] == [
        ("FAIL", "controller", "finalized: it cannot fly the kite"),
        ("FAIL", "measurements", "no publisher on /k/kite/position, /k/kite/velocity, /k/kite/acceleration, "
                                 "/k/kite/apparent_wind, /k/kite/attitude"),
        ("FAIL", "sets", "none completed in the 2.0 s between the controller's first and last report: no "
                         "measurement set received yet")]
    assert preflight("/k", "inactive", all_five, ["x"], statuses[:1], 10.0, {})[2][0] == "WARN"
    # the kite the adaptive law is told of: the library's defaults (the thesis' kite) warn
    mine = preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},
                     {"controller": "adaptive", "kite_mass": 35.0, "kite_area": 25.0, "rate": 10.0})
    assert mine[1] == ("PASS", "kite", "kite_mass 35 kg, kite_area 25 m²")
    identified = preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},
                           {"controller": "adaptive", "kite_mass": 35.0, "kite_area": 25.0, "initial_cy": 8.12})
    assert identified[1] == ("PASS", "kite", "kite_mass 35 kg, kite_area 25 m², initial_cy 8.12 /rad")
    # a C_y left at the thesis' kite's lift slope (6.30 /rad) warns, with the tool that fits one
    slope = preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},
                      {"controller": "adaptive", "kite_mass": 35.0, "kite_area": 25.0, "initial_cy": 6.302535746439056})
    assert slope[1] == ("WARN", "kite", "kite_mass 35 kg, kite_area 25 m², initial_cy 6.303 /rad: initial_cy is the "
                                        "library's default, the thesis' kite's (is it yours? the parameters file; "
                                        "kite-identify fits initial_cy from a flight)")
    typed = preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},
                      {"controller": "adaptive", "kite_mass": 35.0, "kite_area": 25.0, "initial_cy": 6.3})
    assert typed[1][0] == "WARN" and "initial_cy is the library's default" in typed[1][2]  # (6.3 by hand: the same)
    wrong = preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},
                      {"controller": "adaptive", "kite_mass": 35.0, "kite_area": 25.0, "initial_cy": -8.1})
    assert wrong[1] == ("WARN", "kite", "kite_mass 35 kg, kite_area 25 m², initial_cy -8.1 /rad: a C_y that is not "
                                        "positive steers against the contract's sign (positive u turns the kite "
                                        "counter-clockwise; kite-identify checks it)")
    both = preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},
                     {"controller": "adaptive", "kite_mass": 20.0, "kite_area": 25.0, "initial_cy": -6.3})
    assert both[1][2] == ("kite_mass 20 kg, kite_area 25 m², initial_cy -6.3 /rad: kite_mass is the library's default, "
                          "the thesis' kite's (is it yours? the parameters file); a C_y that is not positive steers "
                          "against the contract's sign (positive u turns the kite counter-clockwise; kite-identify "
                          "checks it)")
    fitted = preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},  # the simulated kite's own, identified
                       {"controller": "adaptive", "kite_mass": 13.0, "kite_area": 25.0, "initial_cy": 6.268})
    assert fitted[1] == ("PASS", "kite", "kite_mass 13 kg, kite_area 25 m², initial_cy 6.268 /rad")
    every = preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},
                      {"controller": "adaptive", "kite_mass": 20.0, "kite_area": 11.0, "initial_cy": 6.302535746439056})
    assert every[1][1:] == ("kite", "kite_mass 20 kg, kite_area 11 m², initial_cy 6.303 /rad: kite_mass, kite_area and "
                                    "initial_cy are the library's defaults, the thesis' kite's (is it yours? the "
                                    "parameters file; kite-identify fits initial_cy from a flight)")
    thesis = preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},
                       {"controller": "adaptive", "kite_mass": 20.0, "kite_area": 11.0})
    assert thesis[1] == ("WARN", "kite", "kite_mass 20 kg, kite_area 11 m²: kite_mass and kite_area are the library's "
                                         "defaults, the thesis' kite's (is it yours? the parameters file)")
    half = preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},
                     {"controller": "adaptive", "kite_mass": 20, "kite_area": 25.0})
    assert half[1] == ("WARN", "kite", "kite_mass 20 kg, kite_area 25 m²: kite_mass is the library's default, the "
                                       "thesis' kite's (is it yours? the parameters file)")
    unanswered = preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},
                           {"controller": "adaptive", "kite_mass": None})
    assert unanswered[1] == ("WARN", "kite", "kite_mass and kite_area not answered")
    # a clock that stood still between the reports (a waiting sim graph): no rate, no verdict of one
    still = [statuses[0], (10.0, _status("OK", "", sets_completed=40, parts_rejected_stamp=0, sets_rejected=0))]
    assert preflight("/k", "inactive", all_five, ["x"], still, 10.0, {})[2] == (
        "FAIL", "sets", "the controller's clock stood still over its reports; 0 sets completed")
    assert all(v[1] != "kite" for v in preflight("/k", "inactive", all_five, ["x"], statuses, 10.0, {},
                                                  {"controller": "pi"}))
    restarted = [statuses[1], (13.0, _status("OK", "", sets_completed=5, parts_rejected_stamp=0, sets_rejected=0))]
    assert preflight("/k", "inactive", all_five, ["x"], restarted, 10.0, {})[2] == (
        "WARN", "sets", "the controller's counters or clock went back during the check (a restart?): check again")
    # a fallback controller (--role fallback) is judged by the readers of kite/steering_fallback:
    # the bridge on the kite's computer, its only driver
    fallback = preflight("/kite1", "inactive", all_five, ["kite_actuator_bridge"], statuses, 10.0, {},
                         steering_topic=topics.STEERING_FALLBACK)
    assert fallback[3] == ("PASS", "actuator", "kite_actuator_bridge subscribes /kite1/kite/steering_fallback")
    assert steering_refusal(["kite_recorder"], None, topics.STEERING_FALLBACK) == (
        "nothing but a recorder or a tool subscribes kite/steering_fallback (is kite-actuator-bridge running?)")
    # tools and hidden nodes are no pod driver; ros2 bag records as kite-record does
    tools = ["_ros2cli_12345", "foxglove_bridge", "rqt_gui_py_node_1", "kite_viz", "rosbag2_recorder"]
    verdicts = preflight("/k", "inactive", all_five, tools, statuses, 10.0, {})
    assert verdicts[-1] == ("FAIL", "actuator", "nothing but the recorder subscribes /k/kite/steering: is the pod's "
                                                "driver running?")
    assert preflight("/k", "inactive", all_five, ["x"], [], 10.0, {})[-1] == (
        "WARN", "recorder", "nothing records this flight (kite-record)")
    # a driver whose QoS the controller's publisher cannot match receives nothing (it had passed)
    deaf = {"pod_driver": "Volatile publisher and transient local subscription"}
    assert preflight("/k", "inactive", all_five, ["pod_driver", "kite_recorder"], [], 10.0, {},
                     incompatible=deaf)[-1] == (
        "FAIL", "actuator", "pod_driver subscribes /k/kite/steering with a QoS the controller's publisher cannot "
                            "match, so it receives nothing: Volatile publisher and transient local subscription")
    both = preflight("/k", "inactive", all_five, ["pod_driver", "spare_pod"], [], 10.0, {}, incompatible=deaf)
    assert [v[0] for v in both if v[1] == "actuator"] == ["FAIL", "PASS"]


def test_the_actuator_s_qos_is_judged_as_the_middleware_would():
    from types import SimpleNamespace

    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from kite_msgs_py import qos
    from kite_sim.cli.operator import _incompatible_readers

    infos = [SimpleNamespace(node_name="latched", qos_profile=QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)),
             SimpleNamespace(node_name="plain", qos_profile=QoSProfile(depth=1)),
             SimpleNamespace(node_name="lossy", qos_profile=QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))]
    assert _incompatible_readers(infos, qos.qos_profile(topics.STEERING)) == {
        "latched": "Volatile publisher and transient local subscription"}


# ----------------------------------------------------------------------------- against a controller
class Controller:
    """kite-controller without autostart in a domain and namespace of its own."""

    def __init__(self, tmp_path: Path) -> None:
        n = next(_COUNTER)
        self.domain = next_domain()
        self.ns = f"/op{os.getpid()}_{n}"
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        self.err = open(tmp_path / f"controller{n}.err", "w+")
        self.proc = subprocess.Popen([shutil.which("kite-controller", path=str(BIN)), "--ros-args", "-r",
                                      f"__ns:={self.ns}", "-p", "autostart:=false", "--log-level", "warn"],
                                     env=self.env, stdout=subprocess.DEVNULL, stderr=self.err,
                                     start_new_session=True)

    def operator(self, *args: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess:
        return subprocess.run([shutil.which("kite-operator", path=str(BIN)), "--namespace", self.ns, *args],
                              env=self.env, capture_output=True, text=True, timeout=60 + timeout_s)

    def close(self) -> None:
        if self.proc.poll() is None:
            stop_group(self.proc)
        self.err.close()


@pytest.fixture
def controller(tmp_path):
    pytest.importorskip("rclpy")
    c = Controller(tmp_path)
    try:
        yield c
    finally:
        c.close()


def _ok(proc: subprocess.CompletedProcess) -> list[str]:
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip().splitlines()


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_the_operator_hands_the_kite_to_the_controller_and_takes_it_back(controller):
    """unconfigured → fly (configure + activate) → active; fly again changes nothing;
    deactivate → inactive; fly → active; a refused transition says so (exit 1). No data flow
    here: fly refuses (exit 1, the state unchanged: activated, the controller would take the
    kite the moment data appear; a walkthrough), fly --force activates."""
    assert _ok(controller.operator("state")) == ["unconfigured"]
    status = _ok(controller.operator("status"))
    assert len(status) == 1 and status[0].startswith(f"OK    kitetrack/controller ({controller.ns}/kite_controller): ")
    assert "not commanding" in status[0]
    refused = controller.operator("fly")
    assert refused.returncode == 1 and refused.stderr.strip().splitlines() == [
        f"kite-operator: not flying {controller.ns}/kite_controller: it completes no usable measurement set (0 "
        f"completed, 0 of them rejected, over its last {refused.stderr.split('over its last ')[1].split(' ')[0]} "
        "reports); activated, it would take the kite the moment data appear (kite-operator check says what is "
        "missing; fly --force activates it all the same)"]
    assert _ok(controller.operator("state")) == ["unconfigured"]
    assert _ok(controller.operator("fly", "--force")) == ["active"]
    assert _ok(controller.operator("fly")) == ["active"]  # (active already: nothing to judge)
    assert _ok(controller.operator("deactivate")) == ["inactive"]
    refused = controller.operator("deactivate")  # not a transition from inactive
    assert refused.returncode == 1
    assert refused.stderr.strip().splitlines() == [
        f"kite-operator: {controller.ns}/kite_controller refused deactivate (see its log) (it was inactive, it is "
        "inactive; from there: activate, cleanup, shutdown)"]
    assert _ok(controller.operator("fly", "--force")) == ["active"]
    assert _ok(controller.operator("shutdown")) == ["finalized"]
    again = controller.operator("fly")
    assert again.returncode == 1 and "is finalized: fly works from unconfigured, inactive or active (a finalized " \
                                     "node flies again only after a restart)" in again.stderr
    assert controller.proc.poll() is None


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_the_operator_reads_and_changes_parameters_as_the_node_validates_them(controller):
    assert _ok(controller.operator("set", "reference_azimuth=0", "reference_elevation=0.45")) == [
        "reference_azimuth = 0.0", "reference_elevation = 0.45"]
    assert _ok(controller.operator("get", "reference_azimuth", "on_stale")) == [
        "reference_azimuth = 0.0", "on_stale = 'hold'"]
    degrees = controller.operator("set", "reference_elevation=28.5")  # radians, as every parameter of the node
    assert degrees.returncode == 1 and "reference_elevation = 28.5 is out of range" in degrees.stderr
    # all or nothing: with a bad second value the azimuth was moved and the command exited 1 (a review)
    half = controller.operator("set", "reference_azimuth=0.1", "reference_elevation=9")
    assert half.returncode == 1 and half.stderr.startswith(
        "kite-operator: reference_azimuth = 0.1, reference_elevation = 9.0 refused (none of them set): ")
    assert _ok(controller.operator("get", "reference_azimuth", "reference_elevation")) == [
        "reference_azimuth = 0.0", "reference_elevation = 0.45"]
    out_of_range = controller.operator("set", "steering_limit=-1")
    assert out_of_range.returncode == 1
    assert out_of_range.stderr.startswith("kite-operator: steering_limit = -1.0 refused: ")
    assert "steering_limit" in out_of_range.stderr and "out of range" in out_of_range.stderr
    wrong_type = controller.operator("set", "steering_limit=wide")
    assert wrong_type.returncode == 1 and wrong_type.stderr.strip() == (
        "kite-operator: steering_limit = wide has the wrong type: expected a number")
    unknown = controller.operator("get", "steering_limit", "gain")  # the known one is still read
    assert unknown.returncode == 1 and unknown.stderr.strip() == (
        f"kite-operator: {controller.ns}/kite_controller has no parameter gain")
    assert unknown.stdout.strip() == "steering_limit = 0.015"
    assert _ok(controller.operator("get", "steering_limit")) == ["steering_limit = 0.015"]


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_a_controller_that_is_not_there_is_exit_3_in_one_line(controller):
    """One line, exit 3; and the controllers the graph holds under other namespaces named, once
    discovered (a walkthrough: a wrong --namespace had said nothing of the one that was there)."""
    assert _ok(controller.operator("state")) == ["unconfigured"]  # it is up
    start = time.monotonic()
    missing = subprocess.run([shutil.which("kite-operator", path=str(BIN)), "--namespace", "/nobody", "--timeout",
                              "2", "state"], env=controller.env, capture_output=True, text=True, timeout=60)
    assert missing.returncode == 3
    base = ("kite-operator: /nobody/kite_controller did not answer on ~/get_state within 2 s (not running, not a "
            "managed node, another ROS_DOMAIN_ID or namespace?)")
    # (named once this operator has discovered it, within its 2 s: as a rule, not by contract)
    assert missing.stderr.strip().splitlines() in (
        [base], [f"{base}; the graph has {controller.ns}/kite_controller (--namespace {controller.ns}?)"])
    assert time.monotonic() - start < 30


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_check_fails_a_controller_with_no_data_and_no_actuator(controller):
    """The bare controller (no drivers): its state passes, the missing topics, sets and
    actuator fail by name, and the exit status is 1."""
    proc = controller.operator("check", "--gather", "2")
    assert proc.returncode == 1, proc.stderr
    lines = proc.stdout.strip().splitlines()
    ns = controller.ns
    assert lines[0] == "PASS controller   unconfigured: not commanding; `kite-operator fly` hands it the kite"
    assert lines[1] == ("WARN kite         kite_mass 20 kg, kite_area 11 m², initial_cy 6.303 /rad: kite_mass, kite_area and "
                        "initial_cy are the library's defaults, the thesis' kite's (is it yours? the parameters file; "
                        "kite-identify fits initial_cy from a flight)")
    lines = lines[1:]
    assert lines[1] == (f"FAIL measurements no publisher on {ns}/kite/position, {ns}/kite/velocity, "
                        f"{ns}/kite/acceleration, {ns}/kite/apparent_wind, {ns}/kite/attitude")
    assert lines[2].startswith("FAIL sets         none completed in the ")
    assert lines[3:] == [f"FAIL actuator     nothing subscribes {ns}/kite/steering: is the pod's driver running?",
                         "WARN recorder     nothing records this flight (kite-record)"]


@contextlib.contextmanager
def _pod_driver(controller):
    """The test as the kite's drivers in the controller's namespace and domain: a node
    publishing the five measurement topics and subscribed to kite/steering (a pod driver).
    Yields (the node, ``send(m)``): set ``m``'s five messages published, the node spun once and
    the loop paced to 10 Hz of ``m``'s wall-clock stamp."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64

    from kite_msgs_py import conversions, qos
    from kite_sim.nodes import _import_type

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=controller.domain)
    try:
        node = rclpy.create_node("pod_driver", namespace=controller.ns, context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        pubs = {t: node.create_publisher(_import_type(topics.message_type(t)), t, qos.qos_profile(t))
                for t in topics.MEASUREMENT_TOPICS}
        node.create_subscription(Float64, topics.STEERING, lambda m: None, qos.qos_profile(topics.STEERING))

        def send(m) -> None:
            for topic, msg in conversions.measurement_to_msgs(m).items():
                pubs[topic].publish(msg)
            executor.spin_once(timeout_sec=0.0)
            time.sleep(max(0.0, 0.1 - (time.time_ns() - m.stamp_ns) * 1e-9))

        yield node, send
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_check_passes_a_kite_whose_drivers_publish_and_listen(controller):
    """The test as the kite's drivers: the five measurement topics at 10 Hz on the wall clock
    and a pod driver on kite/steering. The check passes (the recorder's WARN aside) with the
    sets counted at about the controller's 10 Hz, and changes nothing: the controller stays
    unconfigured. (A WARN on the rate is no FAIL: the exit status stays 0.) The driver's own
    status, diagnostic_updater's way ("<node>: <task>", its device as hardware_id), is judged
    too (it had been left out; a review)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    from kite_msgs_py import diagnostics, qos
    from scripted_kite import circle_set

    proc = flown = None
    with _pod_driver(controller) as (node, send):
        try:
            diag = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.qos_profile(topics.DIAGNOSTICS))
            status = DiagnosticStatus(level=DiagnosticStatus.WARN, name="pod_driver: servo",
                                      message="servo warm (61 C)", hardware_id="/dev/ttyACM0")
            k, deadline = 0, time.monotonic() + 90.0  # then `fly` with the data flowing: no --force needed
            while (flown is None or flown.poll() is None) and time.monotonic() < deadline:
                if proc is None and k == 10:  # after a second of data: the controller has matched the drivers
                    proc = subprocess.Popen([shutil.which("kite-operator", path=str(BIN)), "--namespace", controller.ns,
                                             "check", "--gather", "3"], env=controller.env, stdout=subprocess.PIPE,
                                            stderr=subprocess.PIPE, text=True)
                if proc is not None and flown is None and proc.poll() is not None:
                    out, err = proc.communicate(timeout=10)
                    assert _ok(controller.operator("state")) == ["unconfigured"]  # the check changed nothing
                    flown = subprocess.Popen([shutil.which("kite-operator", path=str(BIN)), "--namespace",
                                              controller.ns, "fly"], env=controller.env, stdout=subprocess.PIPE,
                                             stderr=subprocess.PIPE, text=True)
                m = circle_set(k, stamp=time.time_ns())
                diag.publish(diagnostics.array(m.stamp_ns, [status]))
                send(m)
                k += 1
            fly_out, fly_err = flown.communicate(timeout=10)
        finally:
            for p in (proc, flown):
                if p is not None and p.poll() is None:
                    p.kill()
                    p.wait()
    assert flown.returncode == 0 and fly_out.strip() == "active", fly_err
    assert proc.returncode == 0, out
    lines = out.strip().splitlines()
    assert lines[0] == "PASS controller   unconfigured: not commanding; `kite-operator fly` hands it the kite"
    assert lines[1] == ("WARN kite         kite_mass 20 kg, kite_area 11 m², initial_cy 6.303 /rad: kite_mass, kite_area and "
                        "initial_cy are the library's defaults, the thesis' kite's (is it yours? the parameters file; "
                        "kite-identify fits initial_cy from a flight)")  # (the WARN is no FAIL)
    lines = lines[1:]
    assert lines[1] == "PASS measurements a publisher on each of the five measurement topics"
    # the rate is measured between two of the controller's reports by their stamps: a loaded
    # machine that delays this loop's messages moves it; the verdict must follow the 80 % rule
    level, item, rate = lines[2].split()[:3]
    assert item == "sets" and 6.0 <= float(rate) <= 13.0, lines[2]
    if abs(float(rate) - 8.0) > 0.05:  # (printed to 0.1: 7.96 reads 8.0 and warns)
        assert level == ("PASS" if float(rate) > 8.0 else "WARN"), lines[2]
    assert lines[2].endswith("sets/s complete, the controller's rate 10 Hz")
    assert lines[3:] == [f"PASS actuator     pod_driver subscribes {controller.ns}/kite/steering",
                         "WARN recorder     nothing records this flight (kite-record)",
                         "WARN pod_driver: servo WARN: servo warm (61 C)"]
    assert k > 20


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_check_fails_a_pod_driver_whose_qos_the_controller_cannot_match(controller):
    """A pod driver subscribing kite/steering transient_local gets nothing from the controller's
    volatile publisher; check had passed it as the actuator (a review)."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=controller.domain)
    try:
        node = rclpy.create_node("pod_driver", namespace=controller.ns, context=context)
        node.create_subscription(Float64, topics.STEERING, lambda m: None, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        proc = controller.operator("check", "--gather", "1.5")
    finally:
        rclpy.try_shutdown(context=context)
    assert proc.returncode == 1
    assert f"FAIL actuator     pod_driver subscribes {controller.ns}/kite/steering with a QoS the controller's " \
           "publisher cannot match, so it receives nothing: Volatile publisher and transient local subscription" \
           in proc.stdout.splitlines(), proc.stdout


def test_the_pre_flight_check_judges_the_actuator_bridge_and_the_sets_age():
    """A hardware walkthrough: the bridge's example scale and offset (1, 0) passed unnoticed,
    as did a bridge limit under the controller's, a command_timeout the controller's own
    watchdog cannot beat, and drivers 0.4 s off the controller's clock (taken by the law for
    dead time). Each is a WARN naming it; a bridge set up for its actuator passes."""
    from kite_sim.cli.operator import preflight

    all_five = dict.fromkeys(topics.MEASUREMENT_TOPICS, 1)
    statuses = [(10.0, _status("OK", "unconfigured", sets_completed=40, parts_rejected_stamp=0, sets_rejected=0,
                               set_age_ms_median=12.5)),
                (12.0, _status("OK", "unconfigured", sets_completed=60, parts_rejected_stamp=0, sets_rejected=0,
                               set_age_ms_median=403.2))]
    params = {"controller": "pi", "rate": 10.0, "steering_limit": 0.015, "measurement_timeout": 0.5}

    def bridge(**values):
        settings = {"scale": 120.0, "offset": 2.5, "steering_limit": 0.015, "command_timeout": 1.0, **values}
        return {"kitetrack/actuator_bridge": {"level": "OK", "name": "kitetrack/actuator_bridge", "message": "waiting",
                                              "values": {k: str(v) for k, v in settings.items()}}}

    def item(verdicts, name):
        return [v for v in verdicts if v[1] == name]

    out = preflight("/k", "inactive", all_five, ["kite_actuator_bridge", "kite_recorder"], statuses, 10.0, bridge(),
                    params)
    assert item(out, "stamps") == [("WARN", "stamps", "the sets reach the controller 403 ms after their stamps "
                                    "(median): latency, or the drivers' clock off the controller's? With "
                                    "dead_time_source measured the law compensates it as dead time")]
    assert item(out, "bridge") == [("PASS", "bridge", "scale 120, offset 2.5, steering_limit 0.015 rad, "
                                    "command_timeout 1 s")]
    out = preflight("/k", "inactive", all_five, ["kite_actuator_bridge"], statuses[:1] + statuses[:1], 10.0,
                    bridge(scale=1.0, offset=0.0, steering_limit=0.01, command_timeout=0.5), params)
    assert not item(out, "stamps")  # 12.5 ms: no word
    assert item(out, "bridge") == [("WARN", "bridge", "scale 1, offset 0, steering_limit 0.01 rad, command_timeout "
                                    "0.5 s; scale 1 and offset 0 are the example's: are they your actuator's?; its "
                                    "steering_limit 0.01 rad is below the controller's 0.015: it clips the "
                                    "controller's commands; its command_timeout 0.5 s is not above the controller's "
                                    "measurement_timeout plus its watchdog's period (0.55 s): a gap in the data trips "
                                    "its fail-safe first")]
    # a fallback controller is judged against the bridge's fallback_timeout (a review: its
    # command_timeout had been), and a missing bridge named as what should read it
    fallback = preflight("/k", "inactive", all_five, ["kite_actuator_bridge"], statuses, 10.0,
                         bridge(fallback_timeout=0.5), params, steering_topic=topics.STEERING_FALLBACK)
    assert item(fallback, "bridge") == [("WARN", "bridge", "scale 120, offset 2.5, steering_limit 0.015 rad, "
                                         "fallback_timeout 0.5 s; its fallback_timeout 0.5 s is not above the "
                                         "controller's measurement_timeout plus its watchdog's period (0.55 s): a gap "
                                         "in the data trips it past the fallback first")]
    slow = preflight("/k", "inactive", all_five, ["kite_actuator_bridge"], statuses, 10.0,
                     bridge(handback_max_gap=0.3, command_timeout=3.0), {**params, "rate": 2.0})
    assert item(slow, "bridge")[0][2].endswith("its handback_max_gap 0.3 s is not above the controller's command "
                                               "period 0.5 s: a fallback that took over would never hand the kite "
                                               "back")
    # a fallback standing by (its commands reach the bridge) behind a ground controller that
    # holds through any gap: through a link lost one way, the kite's data only, it never flies
    standby = bridge(fallback_received=40)
    holding = preflight("/k", "inactive", all_five, ["kite_actuator_bridge"], statuses, 10.0, standby,
                        {**params, "stale_command_limit": 0.0})
    assert item(holding, "bridge") == [("WARN", "bridge", "scale 120, offset 2.5, steering_limit 0.015 rad, "
                                        "command_timeout 1 s; a fallback controller stands by (its commands reach "
                                        "the bridge) but the controller's stale_command_limit is 0: through a link "
                                        "that loses the kite's data only, its held commands keep the bridge "
                                        "forwarding and the fallback never flies (set it > 0, e.g. 0.5 s; "
                                        "docs/hardware.md, section 3)")]
    # an older kite-controller (the parameter not there, its others answered) holds without limit
    older = preflight("/k", "inactive", all_five, ["kite_actuator_bridge"], statuses, 10.0, standby, params)
    assert item(older, "bridge")[0][2].endswith("but the controller has no stale_command_limit (an older "
                                                "kite-controller: it holds without limit): through a link that "
                                                "loses the kite's data only, its held commands keep the bridge "
                                                "forwarding and the fallback never flies (set it > 0, e.g. 0.5 s; "
                                                "docs/hardware.md, section 3)")
    for fine in ({**params, "stale_command_limit": 0.5}, {}):  # bounded, or no parameters answered at all
        assert item(preflight("/k", "inactive", all_five, ["kite_actuator_bridge"], statuses, 10.0, standby, fine),
                    "bridge")[0][0] == "PASS"
    assert item(preflight("/k", "inactive", all_five, ["kite_actuator_bridge"], statuses, 10.0, bridge(),
                          {**params, "stale_command_limit": 0.0}), "bridge")[0][0] == "PASS"  # no fallback
    # the fallback itself with a limit: silent through a gap in the kite's own data, it leaves the kite to neutral
    silent = preflight("/k", "inactive", all_five, ["kite_actuator_bridge"], statuses, 10.0, bridge(fallback_timeout=2.0),
                       {**params, "stale_command_limit": 0.5}, steering_topic=topics.STEERING_FALLBACK)
    assert item(silent, "bridge")[0][2].endswith("its stale_command_limit is 0.5 s: through a gap in the kite's "
                                                 "own data the fallback falls silent and the bridge's fail-safe "
                                                 "takes over (neutral, which does not save a kite in crosswind "
                                                 "flight); the kite's last controller should hold (0)")
    deaf = preflight("/k", "inactive", all_five, ["kite_recorder"], statuses, 10.0, {}, params,
                     steering_topic=topics.STEERING_FALLBACK)
    assert item(deaf, "actuator") == [("FAIL", "actuator", "nothing but the recorder subscribes "
                                       "/k/kite/steering_fallback: is kite-actuator-bridge running?")]


def test_fly_refuses_a_kite_whose_commands_reach_no_actuator():
    """A walkthrough: fly activated a controller whose commands nothing but the recorder read,
    or whose bridge had no actuator behind it. steering_refusal (fly's rule, beside usable
    sets) says why; a driver, or a bridge that is heard, lets it fly."""
    from kite_sim.cli.operator import steering_refusal

    assert steering_refusal([], None) == ("nothing but a recorder or a tool subscribes kite/steering (is the pod's "
                                          "driver running?)")
    assert steering_refusal(["kite_recorder", "kite_viz", "_ros2cli_123"], None).startswith("nothing but a recorder")
    assert steering_refusal(["pod_driver", "kite_recorder"], None) == ""
    deaf = {"level": "ERROR", "message": "nothing subscribes /kite1/steering_controller/commands: is the actuator's "
                                         "driver running, and the topic remapped onto its?; no kite/steering for 6 s"}
    assert steering_refusal(["kite_actuator_bridge"], deaf) == (
        "kite-actuator-bridge says nothing subscribes /kite1/steering_controller/commands: is the actuator's driver "
        "running, and the topic remapped onto its?")
    assert steering_refusal(["kite_actuator_bridge"], {"level": "OK", "message": "forwarding"}) == ""


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_fly_refuses_while_every_set_is_rejected(controller):
    """A review: fly's data gate had counted sets completed, and an INS publishing NaN (every
    set rejected) passed it; the controller then took the kite at the first good set. The test
    plays that INS (and a pod driver on kite/steering): fly refuses, naming the rejected sets,
    and the controller stays unconfigured."""
    import math

    from kite_msgs_py.measurement import MeasurementSet
    from scripted_kite import circle_set

    flown = None
    with _pod_driver(controller) as (_, send):
        try:
            k, deadline = 0, time.monotonic() + 90.0
            while (flown is None or flown.poll() is None) and time.monotonic() < deadline:
                if flown is None and k == 10:
                    flown = subprocess.Popen([shutil.which("kite-operator", path=str(BIN)), "--namespace",
                                              controller.ns, "fly"], env=controller.env, stdout=subprocess.PIPE,
                                             stderr=subprocess.PIPE, text=True)
                good = circle_set(k, stamp=time.time_ns())
                send(MeasurementSet(good.stamp_ns, good.position * math.nan, good.velocity, good.acceleration,
                                    good.apparent_wind, good.attitude))
                k += 1
            out, err = flown.communicate(timeout=10)
        finally:
            if flown is not None and flown.poll() is None:
                flown.kill()
                flown.wait()
    assert flown.returncode == 1, (out, err)
    line, = err.strip().splitlines()
    assert line.startswith(f"kite-operator: not flying {controller.ns}/kite_controller: it completes no usable "
                           "measurement set (")
    completed, rejected = (int(x) for x in (line.split("(")[1].split(" completed, ")[0],
                                            line.split(" completed, ")[1].split(" of them")[0]))
    assert completed == rejected > 0
    assert _ok(controller.operator("state")) == ["unconfigured"]
