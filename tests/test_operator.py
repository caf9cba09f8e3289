"""``kite-operator``: the ground station's command line for a running kite-controller.

The value conversion is tested without ROS; the rest against a ``kite-controller`` process
started without ``autostart`` (the hardware setting) in a ROS domain and namespace of its own,
each ``kite-operator`` call a process of its own, as a ground station's would be.
"""

from __future__ import annotations

import itertools
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ros_domains import next_domain

from kite_sim.cli.operator import coerce, main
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
    for name, text, code, message in (
            ("kite_mass", "heavy", T.PARAMETER_DOUBLE, "kite_mass = heavy has the wrong type: expected a number"),
            ("kite_mass", "true", T.PARAMETER_DOUBLE, "kite_mass = true has the wrong type: expected a number"),
            ("seed", "1.5", T.PARAMETER_INTEGER, "seed = 1.5 has the wrong type: expected an integer"),
            ("stamp_check", "1", T.PARAMETER_BOOL, "stamp_check = 1 has the wrong type: expected true or false"),
            ("weights", "2.0", T.PARAMETER_DOUBLE_ARRAY,
             "weights = 2.0 has the wrong type: expected a list like [1.0, 2.0]")):
        with pytest.raises(ValueError) as info:
            coerce(name, text, code)
        assert str(info.value) == message


@pytest.mark.parametrize("argv, message", [
    (["set"], "kite-operator: error: set needs NAME=VALUE ..."),
    (["get"], "kite-operator: error: get needs NAME ..."),
    (["fly", "now"], "kite-operator: error: fly takes no arguments (got now)"),
    (["state", "--watch"], "kite-operator: error: --watch and --values go with status"),
    (["--timeout", "0", "state"], "kite-operator: error: --timeout 0 is out of range: must be > 0 [s]"),
    (["--namespace", "/kite-1", "state"], "kite-operator: error: --namespace '/kite-1' is not a ROS name: namespace "
                                          "must not contain characters other than alphanumerics, '_', or '/'"),
    (["--node", "foo-bar", "state"], "kite-operator: error: --node 'foo-bar' is not a ROS name: node name must not "
                                     "contain characters other than alphanumerics or '_'"),
])
def test_usage_errors_are_one_line_and_exit_2_before_ros_starts(argv, message, capsys):
    assert main(argv) == 2
    assert capsys.readouterr().err.strip().splitlines() == [message]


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
    deactivate → inactive; fly → active; a refused transition says so (exit 1)."""
    assert _ok(controller.operator("state")) == ["unconfigured"]
    status = _ok(controller.operator("status"))
    assert len(status) == 1 and status[0].startswith(f"OK    kitetrack/controller ({controller.ns}/kite_controller): ")
    assert "not commanding" in status[0]
    assert _ok(controller.operator("fly")) == ["active"]
    assert _ok(controller.operator("fly")) == ["active"]
    assert _ok(controller.operator("deactivate")) == ["inactive"]
    refused = controller.operator("deactivate")  # not a transition from inactive
    assert refused.returncode == 1
    assert refused.stderr.strip().splitlines() == [
        f"kite-operator: {controller.ns}/kite_controller refused deactivate (see its log) (it was inactive, it is "
        "inactive; from there: activate, cleanup, shutdown)"]
    assert _ok(controller.operator("fly")) == ["active"]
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
    start = time.monotonic()
    missing = subprocess.run([shutil.which("kite-operator", path=str(BIN)), "--namespace", "/nobody", "--timeout",
                              "2", "state"], env=controller.env, capture_output=True, text=True, timeout=60)
    assert missing.returncode == 3
    assert missing.stderr.strip().splitlines() == [
        "kite-operator: /nobody/kite_controller did not answer on ~/get_state within 2 s (not running, not a "
        "managed node, another ROS_DOMAIN_ID or namespace?)"]
    assert time.monotonic() - start < 30
