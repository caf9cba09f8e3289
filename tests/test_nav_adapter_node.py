"""``kite-nav-adapter`` in front of ``kite-controller``: a kite flown on an INS's messages.

Two processes in a ROS domain of their own (localhost discovery), under one namespace: the
adapter and the controller on the wall clock with its stamp check on, as on hardware. The
test's node plays the INS driver and the ground station: for each set of the scripted kite
(stamped with this machine's clock) it publishes what an INS in the pod would report —
``nav_msgs/Odometry`` in an ENU frame with the velocity in its body frame, ``sensor_msgs/Imu``
samples 7 ms before and 3 ms after, a second odometry 40 ms later (decimated) — and the wind
in ENU. The controller's answers must be the ROS-free controller's answers to the very sets
``kite_msgs_py.navigation`` makes of those messages, and those sets the scripted kite's.
"""

from __future__ import annotations

import itertools
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ros_domains import next_domain

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PointStamped, Vector3Stamped  # noqa: E402
from nav_msgs.msg import Odometry as OdometryMsg  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from kite_controller import make_controller  # noqa: E402
from kite_msgs_py import conversions, diagnostics, qos, topics  # noqa: E402
from kite_msgs_py.navigation import (ImuSample, NavAdapterConfig, measurement_from_navigation,  # noqa: E402
                                     navigation_from_measurement)
from process_group import stop_group  # noqa: E402
from scripted_kite import circle_set  # noqa: E402
from test_navigation import _rot, assert_same_set  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

BIN = Path(sys.executable).parent
DISCOVERY_S = 30.0
ANSWER_S = 10.0
_COUNTER = itertools.count()
#: the adapter's settings in the test: a south-westerly, the station off the ENU origin, the
#: INS in the pod 3 m under the kite's reference point, mounted turned 30° about its vertical
CFG = NavAdapterConfig(wind_from=225.0, station_position=(10.0, -5.0, 2.0), sensor_offset=(0.0, 0.0, 3.0),
                       pod_axis=(0.0, 0.0, -1.0))
MOUNTING = _rot((0.0, 0.0, 1.0), math.radians(30.0))
#: the controller's parameters in the test (its model here gets the same: with the default
#: 0.5 s, a first set answered late made the model, not the node, take the gap for stale)
CONTROLLER_PARAMS = {"measurement_timeout": 2.0}


def _params(cfg: NavAdapterConfig) -> list[str]:
    out = []
    for key in ("wind_from", "station_position", "sensor_offset", "pod_axis"):
        value = getattr(cfg, key)
        text = "[" + ",".join(repr(float(v)) for v in value) + "]" if isinstance(value, tuple) else repr(value)
        out += ["-p", f"adapter.{key}:={text}"]
    return out


class Pair:
    """kite-nav-adapter and kite-controller, and the test's INS / recorder node."""

    def __init__(self, tmp_path: Path) -> None:
        n = next(_COUNTER)
        self.domain = next_domain()
        self.ns = f"/nav{os.getpid()}_{n}"
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        common = ["--ros-args", "-r", f"__ns:={self.ns}", "--log-level", "warn"]
        self.logs = []
        self.procs = []
        for exe, extra in ((shutil.which("kite-nav-adapter", path=str(BIN)), _params(CFG)),
                           # the wall clock, stamp check on: as on hardware; no watchdog command meanwhile
                           (shutil.which("kite-controller", path=str(BIN)),
                            ["-p", f"measurement_timeout:={CONTROLLER_PARAMS['measurement_timeout']}",
                             "-p", "autostart:=true"])):
            err = open(tmp_path / f"{Path(exe).name}{n}.err", "w+")
            self.logs.append(err)
            self.procs.append(subprocess.Popen([exe, *common, *extra], env=env, stdout=subprocess.DEVNULL,
                                               stderr=err, start_new_session=True))
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.node = rclpy.create_node("ins_driver", namespace=self.ns, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        node = self.node
        self.odometry = node.create_publisher(OdometryMsg, topics.NAV_ODOMETRY, qos.qos_profile(topics.NAV_ODOMETRY))
        self.imu = node.create_publisher(Imu, topics.NAV_IMU, qos.qos_profile(topics.NAV_IMU))
        self.wind = node.create_publisher(Vector3Stamped, topics.NAV_WIND, qos.qos_profile(topics.NAV_WIND))
        self.references: list[int] = []
        self.steering: list[float] = []
        self.tracking: dict[int, dict] = {}
        self.positions: list[int] = []
        self.adapter_status: list[dict] = []
        self.controller_status: list[dict] = []
        node.create_subscription(PointStamped, topics.REFERENCE, lambda m: self.references.append(
            conversions.stamp_ns(m)), qos.qos_profile(topics.REFERENCE))
        node.create_subscription(Float64, topics.STEERING, lambda m: self.steering.append(m.data),
                                 qos.qos_profile(topics.STEERING))
        node.create_subscription(JointState, topics.TRACKING, self._on_tracking, qos.qos_profile(topics.TRACKING))
        node.create_subscription(PointStamped, topics.POSITION, lambda m: self.positions.append(
            conversions.stamp_ns(m)), qos.qos_profile(topics.POSITION))
        node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag,
                                 qos.qos_profile(topics.DIAGNOSTICS))

    def _on_tracking(self, msg) -> None:
        stamp, values = conversions.scalars_from_msg(msg)
        self.tracking[stamp] = values

    def _on_diag(self, msg) -> None:
        for s in msg.status:
            if s.hardware_id == f"{self.ns}/kite_nav_adapter":
                self.adapter_status.append(diagnostics.status_to_dict(s))
            if s.hardware_id == f"{self.ns}/kite_controller":
                self.controller_status.append(diagnostics.status_to_dict(s))

    def spin_until(self, predicate, timeout: float, what: str) -> bool:
        deadline = time.monotonic() + timeout
        while not predicate():
            for p, log in zip(self.procs, self.logs):
                if p.poll() is not None:
                    log.seek(0)
                    raise AssertionError(f"{p.args[0]} exited with {p.returncode}: {log.read()[-2000:]}")
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.005)
        return True

    def wait_for_graph(self) -> None:
        n = self.node
        ready = self.spin_until(lambda: (
            all(p.get_subscription_count() >= 1 for p in (self.odometry, self.imu, self.wind))
            # the controller's five subscriptions and the test's one on kite/position
            and n.count_subscribers(f"{self.ns}/{topics.POSITION}") >= 2
            and n.count_publishers(f"{self.ns}/{topics.STEERING}") >= 1), DISCOVERY_S, "discovery")
        assert ready, "the adapter and the controller did not come up"

    def send(self, k: int, odometry, imu_before: ImuSample, imu_after: ImuSample, wind_enu) -> None:
        self.wind.publish(conversions.vector3_stamped(odometry.stamp_ns, wind_enu, odometry.frame_id))
        self.imu.publish(conversions.imu_to_msg(imu_before))
        self.odometry.publish(conversions.odometry_to_msg(odometry))
        self.imu.publish(conversions.imu_to_msg(imu_after))

    def close(self) -> None:
        self.node.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=self.context)
        for p in self.procs:
            if p.poll() is None:
                stop_group(p)
        for log in self.logs:
            log.close()


@pytest.fixture
def pair(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    p = Pair(tmp_path)
    try:
        p.wait_for_graph()
        yield p
    finally:
        p.close()


def test_the_controller_flies_an_ins_through_the_adapter_as_it_flies_the_contract_sets(pair):
    """20 sets at 10 Hz of wall time, a NaN odometry between two of them. The controller answers
    every set the adapter made (one steering, one reference each), with the ROS-free
    controller's telemetry to the bit for the sets ``measurement_from_navigation`` makes of the
    same messages; those equal the scripted kite's sets to 1e-9; the NaN odometry makes no set,
    kills nothing, and the adapter's status names it."""
    omega = np.array([0.05, -0.02, 0.3])
    period = 100_000_000  # the adapter's 10 Hz: one set per 0.1 s interval of stamps
    sent: list = []  # (set made from the messages, the scripted set)
    for k in range(20):
        start = time.monotonic()
        # stamped with this machine's clock, at the start of its 0.1-s interval (the INS's own
        # 40-ms-later solution then falls in the same interval)
        truth = circle_set(k, stamp=time.time_ns() // period * period)
        odometry, imu, wind = navigation_from_measurement(truth, CFG, MOUNTING, omega)  # frames map, ins
        before = ImuSample(truth.stamp_ns - 7_000_000, omega, imu.specific_force + 0.5, imu.frame_id)
        after = ImuSample(truth.stamp_ns + 3_000_000, imu.angular_velocity, imu.specific_force, imu.frame_id)
        pair.send(k, odometry, before, after, wind)
        sent.append((measurement_from_navigation(odometry, after, wind, CFG), truth))
        late = navigation_from_measurement(circle_set(k, stamp=truth.stamp_ns + 40_000_000), CFG, MOUNTING, omega)[0]
        pair.odometry.publish(conversions.odometry_to_msg(late))  # decimated
        # the first set may meet a graph still matching: it must be the only one unanswered. Its
        # wait stays under the controller's measurement_timeout (2 s): a first set flown whose
        # answer this reader missed must not be followed by a stale gap (the controller would
        # re-acquire the reference, and the model below, fed the sets without one, would differ)
        answered = pair.spin_until(lambda: truth.stamp_ns in pair.references and truth.stamp_ns in pair.tracking,
                                   1.0 if k == 0 else ANSWER_S, f"the answer to set {k}")
        assert answered or k == 0, f"set {k} was not answered"
        if k == 9:  # a broken INS solution in the next interval, with its IMU sample; no set in it
            bad = conversions.odometry_to_msg(late)
            bad.header.stamp = conversions.time_from_ns(truth.stamp_ns + period)
            bad.pose.pose.position.x = math.nan
            pair.odometry.publish(bad)
            pair.imu.publish(conversions.imu_to_msg(ImuSample(truth.stamp_ns + period, omega, imu.specific_force, imu.frame_id)))
            start += 0.1
        pair.spin_until(lambda: False, max(0.0, 0.1 - (time.monotonic() - start)), "")
    answered = [(m, truth) for m, truth in sent if m.stamp_ns in pair.references]
    assert len(answered) >= 19 and pair.references == [m.stamp_ns for m, _ in answered]
    # one set out of the adapter per scripted set, in order, none of the decimated or the broken
    # solution. The test's reader may have matched the adapter's writer before the controller's
    # (an extra first set) or, on a loaded machine, after it (it missed one of the first sets)
    made = [m.stamp_ns for m, _ in sent]
    assert pair.positions == [s for s in made if s in set(pair.positions)], (pair.positions, made)
    assert set(pair.references) - set(pair.positions) <= set(pair.references[:2]), (pair.positions, pair.references)
    assert set(pair.positions) - set(pair.references) <= {made[0]}
    assert pair.spin_until(lambda: len(pair.steering) >= len(answered), ANSWER_S, "steering")
    # the controller's own count of the sets it flew: the first may have reached it while the
    # test's readers were still matching its answers (then the law started from it)
    assert pair.spin_until(lambda: any(int(c["values"].get("sets_used", "0")) >= len(answered)
                                       for c in pair.controller_status[-1:]), 5.0, "the controller's count")
    used = int(pair.controller_status[-1]["values"]["sets_used"])
    flown = answered if used == len(answered) else [sent[0], *answered]
    assert used == len(flown)
    model = make_controller("adaptive", CONTROLLER_PARAMS)  # as the node is configured
    for m, _ in flown[:len(flown) - len(answered)]:
        model.update(m)
    expected = []
    for m, truth in answered:
        assert_same_set(m, truth)
        out = model.update(m)
        expected.append(out.steering)
        got = pair.tracking[m.stamp_ns]
        for name in ("steering_unlimited", "tracking_error", "corrected_path_length"):
            assert np.array_equal(got[name], getattr(out, name), equal_nan=True), (
                f"{name} at set {sent.index((m, truth))}: the controller used {used} sets, "
                f"this reader saw {len(answered)} answers, from set {sent.index(answered[0])}")
    # (the steering of a first set flown unseen may have reached this reader all the same)
    assert pair.steering[-len(expected):] == expected and len(pair.steering) - len(expected) in (0, used - len(answered))
    assert pair.spin_until(lambda: any(s["values"].get("last_invalid") == "position is not finite"
                                       for s in pair.adapter_status), 5.0, "the adapter's status")
    # (the status that says it: an earlier one may name another drop, e.g. odometry before the
    # first wind on a loaded machine, counted under its own reason, with invalid still 0)
    status = next(s for s in pair.adapter_status if s["values"].get("last_invalid") == "position is not finite")
    assert status["values"]["invalid"] == "1"
    # the scripted wind blows along ground x: from where adapter.wind_from says, no warning
    assert (status["values"]["wind_from_measured_deg"], status["values"]["wind_azimuth_deg"]) == ("225.0", "0.0")
    assert "measured mean wind" not in status["message"]
    assert all(p.poll() is None for p in pair.procs)


def test_a_bad_setting_ends_the_adapter_with_one_line(tmp_path):
    exe = shutil.which("kite-nav-adapter", path=str(BIN))
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run([exe, "--ros-args", "-p", "adapter.pod_axis:=[0.0,0.0,0.5]"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "kite-nav-adapter: error: adapter.pod_axis = [0.0, 0.0, 0.5] is out of range: must be a unit vector "
        "(its length is 0.5)"]


def test_docs_give_every_adapter_parameter_with_its_default_and_range():
    """docs/controller_node.md holds the adapter's parameter tables as generated from its
    configs (a review found most defaults stated nowhere: wind_from 270°, wind_timeout 5 s, ...)."""
    from kite_msgs_py.config import parameters_markdown
    from kite_msgs_py.navigation import NavAdapterConfig
    from kite_sim.nodes.nav_adapter import NavAdapterNodeConfig

    text = (Path(__file__).resolve().parents[1] / "docs" / "controller_node.md").read_text()
    table = parameters_markdown(NavAdapterConfig, "adapter.")
    assert table in text, "docs/controller_node.md's adapter table is stale: regenerate with parameters_markdown()"
    assert parameters_markdown(NavAdapterNodeConfig, "ros.") in text
    # an array parameter is given as ROS gives it, its bounds per element
    assert ("| `adapter.station_position` | float[3] | `[0.0, 0.0, 0.0]` | >= -10000000.0 and <= 10000000.0 | m |"
            in table)
    assert "| `adapter.wind_from` | float | `270.0` | >= 0.0 and < 360.0 | deg |" in table
    assert "| `adapter.nav_frame` | str | `''` | a string |" in table
