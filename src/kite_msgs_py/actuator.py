"""The steering actuator's side of the contract: ``kite/steering`` [rad] → the actuator's
command, with a fail-safe of its own for when the commands stop.

``kite-controller`` sends one steering command per measurement set while it is active, and on
its watchdog while the data are stale, so the kite's commands stop only when the controller is
deactivated (the pilot's again), or when the controller, its machine or the link to the kite is
gone. A pod's driver that holds its last command then keeps the kite turning at that command
until it hits the ground. :class:`SteeringBridge`, run beside the driver on the kite's computer
(``kite-actuator-bridge``), maps each command to the actuator's units and, with no command for
``command_timeout``, ramps the actuator to neutral at ``neutral_rate`` (or holds, as configured)
on its own clock, whatever became of the ground station.

The map is affine, ``offset + scale·u`` (``scale``: the actuator's units per radian of
steering, negative for an actuator wound the other way round; ``offset``: its command at u = 0,
the kite's trim), after u is clipped to ±``steering_limit`` (the actuator's travel; a command
beyond it is counted). A non-finite command is refused and counted, never sent.

Plain Python; no rclpy. Times are integer nanoseconds of one monotonic clock.
"""

from __future__ import annotations

import dataclasses
import math
import typing

from .config import Config, ConfigError, param

__all__ = ["ActuatorBridgeConfig", "SteeringBridge", "BRIDGE_STATES"]

#: what :attr:`SteeringBridge.state` can be: no command yet (nothing sent: the actuator's own
#: default applies, as before the controller's first answer); forwarding; commands stopped
#: longer than command_timeout (the fail-safe acts); commands again, the actuator ramped back
#: to them
BRIDGE_STATES = ("waiting", "forwarding", "timed_out", "resuming")


@dataclasses.dataclass(frozen=True)
class ActuatorBridgeConfig(Config):
    """Settings of ``kite-actuator-bridge`` (ROS parameters ``bridge.<field>``)."""

    section: typing.ClassVar[str] = "bridge"

    scale: float = param(1.0, ge=-1e6, le=1e6, unit="actuator unit/rad",
                         doc="the actuator's command per radian of steering (its sign: which way the actuator "
                             "turns; the contract's positive u turns the kite counter-clockwise about r/|r|); not 0")
    offset: float = param(0.0, ge=-1e6, le=1e6, unit="actuator unit",
                          doc="the actuator's command at u = 0 (the kite's trim), where the fail-safe takes it")
    steering_limit: float = param(0.015, gt=0.0, le=1.0, unit="rad",
                                  doc="commands are clipped to ±this before the map (the actuator's travel); a "
                                      "clipped one is counted")
    command_timeout: float = param(1.0, ge=0.2, le=60.0, unit="s",
                                   doc="no kite/steering for this long and the fail-safe acts; longer than the "
                                       "controller's measurement_timeout plus its watchdog's period (0.5 + 0.05 s "
                                       "by default), so that a gap in the data, which the controller's own watchdog "
                                       "answers, does not trip it")
    on_timeout: str = param("neutral", choices=("neutral", "hold"),
                            doc="the fail-safe: neutral ramps the steering to 0 (the command to offset) at "
                                "neutral_rate; hold keeps the last command")
    neutral_rate: float = param(0.05, ge=0.0, le=100.0, unit="rad/s",
                                doc="the fail-safe's ramps, to neutral and, when commands come again, back to them "
                                    "(the thesis' steering rate limit); 0: at once")
    output_rate: float = param(10.0, gt=0.0, le=1000.0, unit="Hz",
                               doc="while the fail-safe acts, its command is sent this often")
    message: str = param("multi_array", choices=("multi_array", "float64"),
                         doc="the command's message: std_msgs/Float64MultiArray of one value (the input of "
                             "ros2_control's forward_command_controller) or std_msgs/Float64")

    def check(self) -> None:
        if self.scale == 0.0:
            raise ConfigError("bridge.scale = 0.0 is out of range: must not be 0 (every command would be the "
                              "offset) [actuator unit/rad]")

    @property
    def timeout_ns(self) -> int:
        return round(self.command_timeout * 1e9)

    @property
    def output_period_ns(self) -> int:
        return max(1, round(1e9 / self.output_rate))


class SteeringBridge:
    """The bridge's state and rules (the module docstring); :meth:`command` for each
    ``kite/steering`` message, :meth:`tick` every output period. Both return the actuator
    command to send, or None.

    States (:data:`BRIDGE_STATES`): ``waiting`` before the first command (nothing sent; the
    actuator taken to be at neutral, so the first commands are ramped to from there);
    ``forwarding``; ``timed_out`` once no command came for command_timeout (the fail-safe: the
    steering sent ramps from where it was to 0 at neutral_rate, or is held); ``resuming`` when
    commands come again after it, the steering sent then moving to the commanded one at
    neutral_rate (no step of up to the whole travel: the controller's own rate limit counts
    from its last command, not from where the fail-safe took the actuator), then forwarding."""

    def __init__(self, config: ActuatorBridgeConfig) -> None:
        self.config = config
        self.state = "waiting"
        self.last_steering: float | None = None  #: the last command taken, clipped [rad]
        self.last_ns: int | None = None  #: when it came
        self.sent_steering: float | None = None  #: the steering of the last actuator command sent [rad]
        self.sent_ns: int | None = None  #: when it was sent
        self._failsafe_from = 0.0  #: the steering sent when the fail-safe began [rad]
        self._next_ns: int | None = None  #: no fail-safe command before this
        self.counters = {"received": 0, "forwarded": 0, "clipped": 0, "refused_nonfinite": 0, "timeouts": 0,
                         "failsafe_commands": 0}

    def actuator_command(self, steering: float) -> float:
        """``offset + scale·steering`` [actuator unit]."""
        return self.config.offset + self.config.scale * steering

    @property
    def last_output(self) -> float | None:
        """The last actuator command sent [actuator unit] (None before the first)."""
        return None if self.sent_steering is None else self.actuator_command(self.sent_steering)

    def _send(self, now_ns: int, steering: float) -> float:
        self.sent_steering, self.sent_ns = steering, now_ns
        return self.actuator_command(steering)

    def command(self, now_ns: int, steering: float) -> float | None:
        """A ``kite/steering`` value [rad] at ``now_ns``: the actuator command for it, or None
        when it is refused (not finite: the fail-safe's wait goes on from the last good one)."""
        self.counters["received"] += 1
        if not math.isfinite(steering):
            self.counters["refused_nonfinite"] += 1
            return None
        limit = self.config.steering_limit
        if abs(steering) > limit:
            self.counters["clipped"] += 1
            steering = math.copysign(limit, steering)
        if self.state == "waiting":
            # a bridge (re)started mid-flight does not know where the actuator is; the one before
            # it left it at neutral (its last command, on the way out), so it goes from there
            # at neutral_rate, not in one step to the controller's command (a walkthrough)
            self.state, self.sent_steering, self.sent_ns = "resuming", 0.0, now_ns
        elif self.state == "timed_out":
            self.state = "resuming"
        self.last_steering, self.last_ns = steering, now_ns
        self._next_ns = None
        self.counters["forwarded"] += 1
        if self.state == "resuming" and self.config.neutral_rate > 0.0:
            # towards the command by at most neutral_rate since the last sent (the controller's
            # own rate limit, kite_controller.controller._apply_limits, is the same clamp)
            step = self.config.neutral_rate * max(0, now_ns - self.sent_ns) * 1e-9
            ramped = min(max(steering, self.sent_steering - step), self.sent_steering + step)
            if ramped != steering:
                return self._send(now_ns, ramped)
        self.state = "forwarding"
        return self._send(now_ns, steering)

    def neutral(self, now_ns: int) -> float:
        """The actuator command for neutral (u = 0), taken as sent at ``now_ns``: the bridge's
        last, when it stops."""
        return self._send(now_ns, 0.0)

    def failsafe_steering(self, now_ns: int) -> float:
        """The fail-safe's steering at ``now_ns`` [rad]: held where it was sent, or ramped to
        0 at neutral_rate from the instant the timeout ran out (so the ramp does not depend on
        when the ticks come)."""
        u = self._failsafe_from
        if self.config.on_timeout == "hold":
            return u
        if self.config.neutral_rate == 0.0:
            return 0.0
        since = max(0, now_ns - (self.last_ns + self.config.timeout_ns)) * 1e-9
        return math.copysign(max(0.0, abs(u) - self.config.neutral_rate * since), u)

    def settled(self, now_ns: int) -> bool:
        """Whether the fail-safe has done what it does: the actuator at neutral, or held (the
        node: an ERROR while it ramps and while it holds, a WARN at neutral, which a deactivated
        controller's silence also leads to)."""
        return self.state == "timed_out" and (self.config.on_timeout == "hold" or self.failsafe_steering(now_ns) == 0.0)

    def tick(self, now_ns: int) -> float | None:
        """At ``now_ns``: the fail-safe's actuator command when the commands have stopped for
        longer than command_timeout (at most one per output period), else None."""
        if self.last_ns is None or now_ns - self.last_ns <= self.config.timeout_ns:
            return None
        if self.state != "timed_out":
            self.state = "timed_out"
            self.counters["timeouts"] += 1
            self._failsafe_from = self.sent_steering
        elif self._next_ns is not None and now_ns < self._next_ns:
            return None
        self._next_ns = now_ns + self.config.output_period_ns
        self.counters["failsafe_commands"] += 1
        return self._send(now_ns, self.failsafe_steering(now_ns))

    def age_ns(self, now_ns: int) -> int | None:
        """How long ago the last command came [ns] (None before the first)."""
        return None if self.last_ns is None else now_ns - self.last_ns
