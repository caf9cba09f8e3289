"""``kite-actuator-bridge`` as a process: kite/steering in, the actuator's command out, and the
fail-safe when the commands stop, on the wall clock as on a kite's computer.

The test's node plays the controller (publishing kite/steering) and the actuator's driver
(reading actuator/command and /diagnostics), in a ROS domain and namespace of its own.
"""

from __future__ import annotations

import itertools
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ros_domains import next_domain

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_msgs.msg import Float64, Float64MultiArray  # noqa: E402

from kite_msgs_py import diagnostics, qos, topics  # noqa: E402
from kite_msgs_py.actuator import ActuatorBridgeConfig, SteeringBridge  # noqa: E402
from process_group import stop_group  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

EXE = shutil.which("kite-actuator-bridge", path=str(Path(sys.executable).parent))
_COUNTER = itertools.count()
PARAMS = {"scale": 2.0, "offset": 0.1, "command_timeout": 0.3, "neutral_rate": 0.05, "output_rate": 20.0}


class Bridge:
    def __init__(self, tmp_path: Path, params: dict, message: str = "multi_array", listen: bool = True) -> None:
        self.domain = next_domain()
        self.ns = f"/act{os.getpid()}_{next(_COUNTER)}"
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        args = [arg for k, v in {**params, "message": message}.items() for arg in ("-p", f"bridge.{k}:={v}")]
        self.log = open(tmp_path / f"bridge{self.domain}.err", "w+")
        self.proc = subprocess.Popen([EXE, "--ros-args", "-r", f"__ns:={self.ns}", *args, "--log-level", "warn"],
                                     env=env, stdout=subprocess.DEVNULL, stderr=self.log, start_new_session=True)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain)
        self.node = rclpy.create_node("controller_and_driver", namespace=self.ns, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.steering = self.node.create_publisher(Float64, topics.STEERING, qos.qos_profile(topics.STEERING))
        self.commands: list[tuple[int, float]] = []
        kind = Float64MultiArray if message == "multi_array" else Float64
        if listen:  # (False: no actuator's driver)
            self.node.create_subscription(kind, topics.ACTUATOR_COMMAND, self._on_command,
                                          qos.qos_profile(topics.ACTUATOR_COMMAND))
        self.status: list[dict] = []
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag,
                                      qos.qos_profile(topics.DIAGNOSTICS))

    def _on_command(self, msg) -> None:
        data = list(msg.data) if isinstance(msg, Float64MultiArray) else [msg.data]
        assert len(data) == 1
        self.commands.append((time.monotonic_ns(), data[0]))

    def _on_diag(self, msg) -> None:
        self.status += [diagnostics.status_to_dict(s) for s in msg.status
                        if s.hardware_id == f"{self.ns}/kite_actuator_bridge"]

    def spin_until(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if self.proc.poll() is not None:
                self.log.seek(0)
                raise AssertionError(f"the bridge exited with {self.proc.returncode}: {self.log.read()[-2000:]}")
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.executor.spin_once(timeout_sec=0.005)

    def send(self, u: float) -> None:
        self.steering.publish(Float64(data=u))

    def close(self) -> None:
        stop_group(self.proc)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.log.close()


def _first_command(b: Bridge) -> None:
    """Neutral commands until one comes through (discovery done both ways: a reliable message
    sent before the reader has matched the writer is not delivered), then none kept."""
    deadline = time.monotonic() + 30.0
    while not b.commands:
        assert time.monotonic() < deadline, "no command came through"
        b.send(0.0)
        end = time.monotonic() + 0.2
        while not b.commands and time.monotonic() < end:
            b.executor.spin_once(timeout_sec=0.005)
    end = time.monotonic() + 0.1  # the neutral commands still on their way
    while time.monotonic() < end:
        b.executor.spin_once(timeout_sec=0.005)
    b.commands.clear()


@pytest.fixture
def bridge(tmp_path):
    made = []

    def start(params=PARAMS, message="multi_array", listen=True):
        made.append(Bridge(tmp_path, params, message, listen))
        return made[-1]

    yield start
    for b in made:
        b.close()


def test_each_command_is_mapped_and_when_they_stop_the_bridge_takes_the_actuator_to_neutral(bridge):
    """20 commands (three beyond the limit, one NaN) give exactly 19 actuator commands, each
    offset + scale·u of the clipped u, as the ROS-free bridge makes them; then with no command
    for 0.3 s the bridge ramps the actuator to the offset at 0.05 rad/s (0.015 rad: 0.3 s),
    never away from it, and says so on /diagnostics (ERROR); a new command is forwarded at
    once and the status is OK again; SIGTERM ends it with status 0."""
    b = bridge()
    _first_command(b)
    model = SteeringBridge(ActuatorBridgeConfig(**PARAMS))
    model.command(0, 0.0)  # as _first_command's: the bridge forwarding from neutral
    sent = [0.001 * k for k in range(18)] + [0.02, math.nan]  # 0.016, 0.017, 0.02: clipped to 0.015
    expected = [v for v in (model.command(0, u) for u in sent) if v is not None]
    for u in sent:  # (spinning meanwhile: the reader keeps the last 10, as the QoS offers)
        b.send(u)
        end = time.monotonic() + 0.01
        while time.monotonic() < end:
            b.executor.spin_once(timeout_sec=0.002)
    b.spin_until(lambda: len(b.commands) >= 19 and b.commands[-1][1] == expected[-1], 10.0, "19 commands")
    stopped = time.monotonic_ns()
    # (a loaded machine may have let the warm-up's fail-safe send one neutral command before them)
    stray = len(b.commands) - 19
    assert stray in (0, 1) and all(v == 0.1 for _, v in b.commands[:stray])
    assert [v for _, v in b.commands[stray:]] == expected and expected[-1] == 0.1 + 2.0 * 0.015
    # the fail-safe: from 0.3 s after the last command, down to the offset within 0.3 s more
    b.spin_until(lambda: b.commands[-1][1] == 0.1 and len(b.commands) > stray + 21, 10.0, "the ramp to neutral")
    failsafe = b.commands[stray + 19:]
    # (stopped: when this reader had the last command, up to a loaded machine's delay after the bridge sent it)
    assert all(t - stopped >= 0.3e9 - 0.15e9 for t, _ in failsafe)
    values = [v for _, v in failsafe]
    assert all(a >= c for a, c in zip(values, values[1:])) and all(0.1 <= v < 0.13 for v in values)
    assert (failsafe[-1][0] - stopped) * 1e-9 < 0.3 + 0.3 + 0.5  # ramp done, with a loaded machine's margin
    b.spin_until(lambda: any(s["level"] == "ERROR" for s in b.status), 5.0, "the ERROR status")
    error = next(s for s in b.status if s["level"] == "ERROR")
    assert error["message"].startswith("no kite/steering for ") and "ramping to neutral" in error["message"]
    assert error["values"]["state"] == "timed_out" and error["values"]["timeouts"] == "1"
    # at neutral: a WARN (a deactivated controller leaves the same silence: no failed pre-flight check)
    b.spin_until(lambda: "at neutral" in b.status[-1]["message"], 5.0, "the WARN at neutral")
    assert b.status[-1]["level"] == "WARN" and b.status[-1]["message"].endswith(": at neutral (sent 0.1)")
    # SIGHUP (the SSH session closed): logged, the bridge runs on
    b.proc.send_signal(signal.SIGHUP)
    # commands again: the actuator goes back to them at 0.05 rad/s, not in one step
    n = len(b.commands)
    while not (len(b.commands) > n and b.commands[-1][1] == 0.1 - 0.01):
        b.send(-0.005)
        end = time.monotonic() + 0.02
        while time.monotonic() < end:
            b.executor.spin_once(timeout_sec=0.002)
        assert time.monotonic_ns() - stopped < 30e9, "never back on the command"
    back = [v for _, v in b.commands[n:]]
    assert all(a >= c for a, c in zip(back, back[1:])) and back[0] > 0.1 - 0.01  # ramped down to it
    b.spin_until(lambda: b.status[-1]["level"] == "OK", 5.0, "OK again")
    assert (b.status[-1]["values"]["refused_nonfinite"], b.status[-1]["values"]["clipped"]) == ("1", "3")
    assert (model.counters["refused_nonfinite"], model.counters["clipped"]) == (1, 3)
    assert b.proc.poll() is None  # the SIGHUP did not stop it
    n = len(b.commands)
    b.proc.send_signal(signal.SIGTERM)
    b.spin_until(lambda: len(b.commands) > n and b.commands[-1][1] == 0.1, 10.0, "neutral on the way out")
    assert b.proc.wait(30) == 0


def _send_for(b: Bridge, seconds: float, primary: float | None, fallback: float | None) -> None:
    """kite/steering and kite/steering_fallback (None: not sent) every 20 ms for ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if primary is not None:
            b.send(primary)
        if fallback is not None:
            b.fallback.publish(Float64(data=fallback))
        stop = time.monotonic() + 0.02
        while time.monotonic() < stop:
            b.executor.spin_once(timeout_sec=0.002)


def test_the_fallback_controller_stands_by_then_flies_when_kite_steering_stops(bridge):
    """kite/steering_fallback while kite/steering comes: not one of its commands reaches the
    actuator (OK, "standing by"); kite/steering silent for command_timeout (0.3 s): the
    fallback's commands, ramped to at 0.05 rad/s from the one held (one command_period's step
    at once), then exactly (ERROR,
    state fallback); the fallback silent too: the fail-safe takes the actuator to neutral."""
    b = bridge({**PARAMS, "fallback_timeout": 0.3, "handback_delay": 0.0})
    b.fallback = b.node.create_publisher(Float64, topics.STEERING_FALLBACK, qos.qos_profile(topics.STEERING_FALLBACK))
    _first_command(b)
    b.spin_until(lambda: b.fallback.get_subscription_count(), 30.0, "the bridge's fallback subscription")
    _send_for(b, 1.0, 0.01, -0.01)
    b.spin_until(lambda: b.commands and b.commands[-1][1] == 0.1 + 2.0 * 0.01, 10.0, "the primary's command")
    standby = [v for _, v in b.commands]
    assert all(v == 0.1 + 2.0 * 0.01 or 0.1 <= v < 0.12 for v in standby)  # (the ramp from neutral first)
    assert 0.1 + 2.0 * -0.01 not in standby
    b.spin_until(lambda: "standing by" in b.status[-1]["message"], 5.0, "the status with the fallback")
    assert b.status[-1]["level"] == "OK" and b.status[-1]["message"] == "forwarding; the fallback controller standing by"
    n = len(b.commands)
    stopped = time.monotonic_ns()
    _send_for(b, 1.5, None, -0.01)  # kite/steering gone: 0.3 s, then 0.02 rad at 0.05 rad/s = 0.4 s
    flown = b.commands[n:]
    values = [v for _, v in flown]
    assert values and values[-1] == pytest.approx(0.1 + 2.0 * -0.01, abs=1e-12)
    assert all(a >= c for a, c in zip(values, values[1:])), "the takeover ramps down, never back"
    assert all(t - stopped >= 0.3e9 - 0.15e9 for t, _ in flown)  # not before the timeout (a loaded machine's margin)
    # the takeover's ramp begins there: one command_period's step (0.1 s at 0.05 rad/s: 0.01 actuator
    # units) at once, the other 0.03 units at 0.1 /s, 0.3 s, in many steps (the fallback's
    # commands every 20 ms), none a jump to the fallback's command
    assert 0.1 + 2.0 * 0.01 - 0.01 - 1e-12 <= values[0] < 0.1 + 2.0 * 0.01
    ramp = [(t, v) for t, v in flown if v > values[-1] + 1e-12]
    on = next(t for t, v in flown if v <= values[-1] + 1e-12)
    assert len(ramp) >= 5 and 0.3 - 0.1 <= (on - flown[0][0]) * 1e-9 < 0.3 + 0.3  # (a loaded machine's margins)
    b.spin_until(lambda: b.status[-1]["values"]["state"] == "fallback", 5.0, "the fallback's status")
    st = b.status[-1]
    assert st["level"] == "ERROR" and "flying the fallback controller's commands" in st["message"]
    assert st["values"]["fallback_takeovers"] == "1" and st["values"]["timeouts"] == "0"
    n = len(b.commands)
    b.spin_until(lambda: b.commands[-1][1] == 0.1 and len(b.commands) > n, 10.0, "the fail-safe at neutral")
    assert all(a <= c for a, c in zip([v for _, v in b.commands[n:]], [v for _, v in b.commands[n + 1:]]))
    b.spin_until(lambda: "at neutral" in b.status[-1]["message"], 5.0, "the WARN at neutral")
    assert "nor kite/steering_fallback for " in b.status[-1]["message"]


CONTROLLER = shutil.which("kite-controller", path=str(Path(sys.executable).parent))


def test_a_fallback_kite_controller_steers_through_the_bridge_once_kite_steering_stops(bridge, tmp_path):
    """The fallback path with the real nodes: `kite-controller --role fallback` (wall clock, its
    sets from this test at 10 Hz) answers on kite/steering_fallback, which the bridge's
    best-effort reader takes from the controller's reliable writer; while this test sends
    kite/steering none of it reaches the actuator; with kite/steering stopped the bridge takes
    over (ERROR, state fallback) and, after its ramp, each actuator command is offset + scale·u
    of one of the fallback's commands."""
    from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped

    from kite_msgs_py import conversions
    from scripted_kite import circle_set

    b = bridge({**PARAMS, "fallback_timeout": 0.5, "handback_delay": 0.0})
    env = dict(os.environ, ROS_DOMAIN_ID=str(b.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    log = open(tmp_path / "fallback.err", "w+")
    ctrl = subprocess.Popen([CONTROLLER, "--role", "fallback", "--ros-args", "-r", f"__ns:={b.ns}", "-p",
                             "autostart:=true", "-p", "stamp_check:=false", "--log-level", "warn"],
                            env=env, stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
    try:
        kinds = {topics.POSITION: PointStamped, topics.VELOCITY: Vector3Stamped, topics.ACCELERATION: Vector3Stamped,
                 topics.APPARENT_WIND: Vector3Stamped, topics.ATTITUDE: QuaternionStamped}
        pubs = {t: b.node.create_publisher(kinds[t], t, qos.qos_profile(t)) for t in topics.MEASUREMENT_TOPICS}
        fallback: list[float] = []
        b.node.create_subscription(Float64, topics.STEERING_FALLBACK, lambda m: fallback.append(m.data),
                                   qos.qos_profile(topics.STEERING_FALLBACK))
        _first_command(b)  # kite/steering heard: the bridge forwards it
        k = 0

        def feed(seconds: float, primary: float | None) -> None:
            nonlocal k
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                assert ctrl.poll() is None, f"kite-controller exited: {log.seek(0) or log.read()[-2000:]}"
                for t, msg in conversions.measurement_to_msgs(circle_set(k)).items():
                    pubs[t].publish(msg)
                k += 1
                if primary is not None:
                    b.send(primary)
                stop = time.monotonic() + 0.1
                while time.monotonic() < stop:
                    b.executor.spin_once(timeout_sec=0.005)

        deadline = time.monotonic() + 60.0
        while len(fallback) < 10:  # discovery, then the fallback's answers (the standby)
            assert time.monotonic() < deadline, "no answers on kite/steering_fallback"
            feed(0.5, 0.0)
        feed(0.5, 0.0)
        assert fallback and all(v == 0.1 for _, v in b.commands)  # none of the fallback's reached the actuator
        n, m = len(b.commands), len(fallback)
        feed(2.5, None)  # kite/steering gone: after 0.3 s the fallback's commands, ramped to, then exactly
        flown = [v for _, v in b.commands[n:]]
        expected = {0.1 + 2.0 * u for u in fallback[m:]}
        assert flown and flown[-1] in expected
        assert sum(v in expected for v in flown) >= 5, (flown, sorted(expected))
        b.spin_until(lambda: b.status[-1]["values"]["state"] == "fallback", 5.0, "the fallback's status")
        assert b.status[-1]["level"] == "ERROR" and b.status[-1]["values"]["fallback_takeovers"] == "1"
    finally:
        stop_group(ctrl)
        log.close()


def test_a_float64_actuator_and_no_listener_said(bridge):
    """bridge.message float64: the command as std_msgs/Float64. Waiting for the first command
    is OK (a controller not yet active); an output nobody subscribes is an ERROR naming it."""
    b = bridge(message="float64")
    b.spin_until(lambda: any(s["values"]["subscribers"] == "1" for s in b.status), 30.0, "a status with the reader")
    waiting = next(s for s in b.status if s["values"]["subscribers"] == "1")
    assert (waiting["level"], waiting["message"], waiting["values"]["state"]) == (
        "OK", "waiting for the first kite/steering command (nothing sent yet)", "waiting")
    _first_command(b)
    b.send(0.01)
    b.spin_until(lambda: b.commands and b.commands[-1][1] != 0.1, 10.0, "the command")
    assert b.commands[-1][1] == 0.1 + 2.0 * 0.01 and len(b.commands) <= 2


def test_an_actuator_command_nobody_subscribes_is_an_error(bridge):
    """No actuator's driver on actuator/command: the kite could not be steered, so the status
    is an ERROR naming the topic (kite-operator check fails on it), before a flight too."""
    b = bridge(listen=False)
    b.spin_until(lambda: len(b.status) >= 2, 30.0, "two statuses")
    deaf = (f"nothing subscribes {b.ns}/actuator/command: is the actuator's driver running, and the topic remapped "
            "onto its?")
    assert all((s["level"], s["message"], s["values"]["subscribers"]) == ("ERROR", deaf, "0") for s in b.status)
    # and after commands stopped, at neutral (a WARN alone: a hand-back), still an ERROR (a walkthrough:
    # a check after a hand-back had passed with no actuator listening)
    b.spin_until(lambda: b.steering.get_subscription_count(), 30.0, "the bridge's subscription")
    deadline = time.monotonic() + 30.0
    while not any(s["values"]["forwarded"] != "0" for s in b.status):
        assert time.monotonic() < deadline, "no command reached the bridge"
        b.send(0.0)
        end = time.monotonic() + 0.05
        while time.monotonic() < end:
            b.executor.spin_once(timeout_sec=0.005)
    b.spin_until(lambda: "at neutral" in b.status[-1]["message"], 10.0, "at neutral")
    assert b.status[-1]["level"] == "ERROR" and b.status[-1]["message"].startswith(deaf + "; no kite/steering for ")
    assert b.status[-1]["values"]["scale"] == "2.0" and b.status[-1]["values"]["offset"] == "0.1"


def test_a_bad_setting_ends_the_bridge_with_one_line():
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    done = subprocess.run([EXE, "--ros-args", "-p", "bridge.scale:=0.0"], env=env, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "kite-actuator-bridge: error: bridge.scale = 0.0 is out of range: must not be 0 (every command would be the "
        "offset) [actuator unit/rad]"]


def test_a_parameters_file_for_another_node_name_ends_the_bridge(tmp_path):
    """A walkthrough: the example file with its node key mistyped (kite_actuator_brigde) was
    ignored whole, silently, and the bridge ran on the defaults (scale 1, offset 0)."""
    example = (Path(__file__).resolve().parents[1] / "ros" / "kitetrack" / "config" / "actuator_bridge.yaml").read_text()
    typo = tmp_path / "typo.yaml"
    typo.write_text(example.replace("/**/kite_actuator_bridge:", "/**/kite_actuator_brigde:"))
    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    done = subprocess.run([EXE, "--ros-args", "-r", "__ns:=/kite1", "--params-file", str(typo)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1] == (
        f"kite-actuator-bridge: error: --params-file {typo} has no entry for this node (/kite1/kite_actuator_bridge): "
        "its entries are for '/**/kite_actuator_brigde', so none of it would be read (a typo in the node's name? "
        "/**/kite_actuator_bridge matches it in any namespace)")
