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

Neutral does not save a kite flying crosswind figure eights in light wind: it flies straight on
along its path, down into the ground when the commands stopped on a downstroke (in the
simulation, 6 m/s wind, 20 kg: it crashed 6–15 s after every loss measured; holding the last
command crashed it too, later; ``scripts/acceptance.py outage``). A kite that must survive a
lost ground station needs a controller on the kite's computer: a second ``kite-controller``
there, in hot standby on the kite's own sensor data (``kite-controller --role fallback``), whose
commands on ``kite/steering_fallback`` the bridge flies whenever ``kite/steering`` has been
silent for ``command_timeout`` (the ``fallback`` state), ramped from where the actuator was at
``neutral_rate``, and back to ``kite/steering`` the same way once it has come again for
``handback_delay``. The fail-safe acts only when both are silent (the fallback's commands older
than ``fallback_timeout``).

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
from .measurement import ns_from_seconds

__all__ = ["ActuatorBridgeConfig", "SteeringBridge", "BRIDGE_STATES", "BRIDGE_COUNTERS"]

#: what :attr:`SteeringBridge.state` can be: no command yet (nothing sent: the actuator's own
#: default applies, as before the controller's first answer); forwarding; kite/steering silent
#: and the fallback controller's commands flown instead; both silent longer than their timeouts
#: (the fail-safe acts); kite/steering again, the actuator ramped back to it
BRIDGE_STATES = ("waiting", "forwarding", "fallback", "timed_out", "resuming")
#: what :attr:`SteeringBridge.counters` counts (its status values carry each)
BRIDGE_COUNTERS = ("received", "forwarded", "clipped", "refused_nonfinite", "timeouts", "failsafe_commands",
                   "fallback_received", "fallback_forwarded", "fallback_takeovers")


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
                                   doc="no kite/steering for this long and the fallback controller's commands are "
                                       "flown, with none the fail-safe acts; longer than the controller's "
                                       "measurement_timeout plus its watchdog's period (0.5 + 0.05 s by default), so "
                                       "that a gap in the data, which the controller's own watchdog answers, does "
                                       "not trip it")
    fallback_timeout: float = param(1.0, ge=0.2, le=60.0, unit="s",
                                    doc="the fallback controller's commands (kite/steering_fallback) are flown while "
                                        "kite/steering is silent and they are no older than this; with neither, the "
                                        "fail-safe acts")
    handback_delay: float = param(2.0, ge=0.0, le=60.0, unit="s",
                                  doc="kite/steering back while the fallback flies: handed back to it once it has "
                                      "come this long with no gap over handback_max_gap (a link that comes and goes "
                                      "keeps the fallback flying; a silent fallback hands it back at once); 0: at its "
                                      "first command")
    handback_max_gap: float = param(0.3, gt=0.0, le=60.0, unit="s",
                                    doc="the longest gap between kite/steering's commands that still counts as its "
                                        "return going on; above the controller's command period (1/rate), at most "
                                        "command_timeout")
    command_period: float = param(0.1, gt=0.0, le=10.0, unit="s",
                                  doc="the controllers' command period: at a change of who steers (the start, a "
                                      "takeover, a hand-back, commands after the fail-safe) the actuator moves at "
                                      "most neutral_rate × this at once, then at neutral_rate")
    fallback_at_start: bool = param(False, doc="fly the fallback's commands before kite/steering's first (a bridge "
                                               "restarted in flight with the link down); false: a fallback activated "
                                               "before the flight does not take the kite from the pilot")
    on_timeout: str = param("neutral", choices=("neutral", "hold"),
                            doc="the fail-safe: neutral ramps the steering to 0 (the command to offset) at "
                                "neutral_rate; hold keeps the last command")
    neutral_rate: float = param(0.05, ge=0.0, le=100.0, unit="rad/s",
                                doc="the ramps of the fail-safe, to neutral, and from one controller's commands to "
                                    "the other's (to the fallback's, back to kite/steering's; the thesis' steering "
                                    "rate limit); 0: at once")
    output_rate: float = param(10.0, gt=0.0, le=1000.0, unit="Hz",
                               doc="while the fail-safe acts, its command is sent this often")
    message: str = param("multi_array", choices=("multi_array", "float64"),
                         doc="the command's message: std_msgs/Float64MultiArray of one value (the input of "
                             "ros2_control's forward_command_controller) or std_msgs/Float64")

    def check(self) -> None:
        if self.scale == 0.0:
            raise ConfigError("bridge.scale = 0.0 is out of range: must not be 0 (every command would be the "
                              "offset) [actuator unit/rad]")
        if self.handback_max_gap > self.command_timeout:
            raise ConfigError(f"bridge.handback_max_gap = {self.handback_max_gap!r} is out of range: must be <= "
                              f"command_timeout = {self.command_timeout!r} (a longer gap is kite/steering lost) [s]")

    @property
    def timeout_ns(self) -> int:
        return ns_from_seconds(self.command_timeout)

    @property
    def fallback_timeout_ns(self) -> int:
        return ns_from_seconds(self.fallback_timeout)

    @property
    def handback_delay_ns(self) -> int:
        return ns_from_seconds(self.handback_delay)

    @property
    def handback_max_gap_ns(self) -> int:
        return ns_from_seconds(self.handback_max_gap)

    @property
    def command_period_ns(self) -> int:
        return ns_from_seconds(self.command_period)

    @property
    def output_period_ns(self) -> int:
        return max(1, round(1e9 / self.output_rate))


class SteeringBridge:
    """The bridge's state and rules (the module docstring); :meth:`command` for each
    ``kite/steering`` message, :meth:`fallback_command` for each ``kite/steering_fallback``
    message, :meth:`tick` every output period. Each returns the actuator command to send, or
    None.

    States (:data:`BRIDGE_STATES`): ``waiting`` before the first command (nothing sent; the
    actuator taken to be at neutral, so the first commands are ramped to from there);
    ``forwarding`` kite/steering; ``fallback`` once kite/steering, heard before, has been
    silent for command_timeout while the fallback controller's commands are live, which are then
    sent (never before kite/steering's first command unless fallback_at_start: a fallback
    activated before the flight does not take the kite from the pilot); ``timed_out`` once
    neither is live (the fail-safe: the steering sent ramps from where it was to 0 at
    neutral_rate, or is held); ``resuming`` when kite/steering comes again after the
    fail-safe, or after the fallback once it has come for handback_delay with no gap over
    handback_max_gap (until then the fallback flies on; at once if the fallback is silent
    too), then forwarding. At every change of who steers (the start, a takeover, a hand-back,
    commands after the fail-safe) the steering sent moves to the new source's at neutral_rate,
    at most neutral_rate × command_period at once (the controller's own rate limit per
    command), so no change of source steps the actuator further. While kite/steering flies the
    fallback's commands are taken and not sent (its hot standby)."""

    def __init__(self, config: ActuatorBridgeConfig) -> None:
        self.config = config
        self.state = "waiting"
        self.last_steering: float | None = None  #: the last kite/steering command taken, clipped [rad]
        self.last_ns: int | None = None  #: when it came
        self.fallback_steering: float | None = None  #: the last kite/steering_fallback command taken, clipped [rad]
        self.fallback_ns: int | None = None  #: when it came
        self.sent_steering: float | None = None  #: the steering of the last actuator command sent [rad]
        self.sent_ns: int | None = None  #: when it was sent
        self._failsafe_from = 0.0  #: the steering sent when the fail-safe began [rad]
        self._failsafe_ns = 0  #: when it began: the later of the two timeouts' ends [ns]
        self._catching_up = False  #: the fallback's commands not reached yet since it took over
        self._back_since: int | None = None  #: kite/steering's stretch while the fallback flies began [ns]
        #: the state ``resuming`` was entered from (waiting, timed_out or fallback)
        self.resumed_from: str | None = None
        self._next_ns: int | None = None  #: no fail-safe command before this
        self.counters = dict.fromkeys(BRIDGE_COUNTERS, 0)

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

    def _taken(self, steering: float) -> float | None:
        """A command clipped to ±steering_limit (counted), or None when it is not finite."""
        if not math.isfinite(steering):
            self.counters["refused_nonfinite"] += 1
            return None
        limit = self.config.steering_limit
        if abs(steering) > limit:
            self.counters["clipped"] += 1
            steering = math.copysign(limit, steering)
        return steering

    def _toward(self, now_ns: int, steering: float) -> float:
        """From the steering sent towards ``steering`` by at most neutral_rate since it was sent
        (the controller's own rate limit, kite_controller.controller._apply_limits, is the same
        clamp); ``steering`` itself with neutral_rate 0."""
        if self.config.neutral_rate == 0.0:
            return steering
        step = self.config.neutral_rate * max(0, now_ns - self.sent_ns) * 1e-9
        return min(max(steering, self.sent_steering - step), self.sent_steering + step)

    def _change_of_source(self, now_ns: int) -> None:
        """Who steers changes at ``now_ns``: the ramp to the new source is timed from here, with
        one command_period's step at most at once (the actuator stood where it was sent; a
        send long ago allows no jump). Before anything was sent the actuator is taken to be at
        neutral: a bridge (re)started mid-flight does not know where it is, the one before left
        it there (its last command, on the way out), so it goes from there, not in one step
        to the controller's command (a walkthrough); a flight's first command, within the
        controller's rate limit of neutral, passes as it is."""
        if self.sent_steering is None:
            self.sent_steering, self.sent_ns = 0.0, now_ns - self.config.command_period_ns
        else:
            self.sent_ns = max(self.sent_ns, now_ns - self.config.command_period_ns)

    def primary_live(self, now_ns: int) -> bool:
        """Whether kite/steering's last command is no older than command_timeout."""
        return self.last_ns is not None and now_ns - self.last_ns <= self.config.timeout_ns

    def fallback_live(self, now_ns: int) -> bool:
        """Whether kite/steering_fallback's last command is no older than fallback_timeout."""
        return self.fallback_ns is not None and now_ns - self.fallback_ns <= self.config.fallback_timeout_ns

    def _resume(self, now_ns: int) -> None:
        self.resumed_from, self.state = self.state, "resuming"
        self._change_of_source(now_ns)

    def command(self, now_ns: int, steering: float) -> float | None:
        """A ``kite/steering`` value [rad] at ``now_ns``: the actuator command for it, or None
        when it is refused (not finite: the fail-safe's wait goes on from the last good one), or
        taken while the fallback flies until handback_delay is done."""
        self.counters["received"] += 1
        steering = self._taken(steering)
        if steering is None:
            return None
        if self.state == "fallback" and self.fallback_live(now_ns):
            gap = now_ns - self.last_ns
            if self._back_since is None or gap > self.config.handback_max_gap_ns:  # a new stretch of it
                self._back_since = now_ns
            self.last_steering, self.last_ns = steering, now_ns
            if now_ns - self._back_since < self.config.handback_delay_ns:
                return None
        self.last_steering, self.last_ns = steering, now_ns
        if self.state in ("waiting", "timed_out", "fallback"):
            self._resume(now_ns)
        self._next_ns = None
        self.counters["forwarded"] += 1
        if self.state == "resuming":
            ramped = self._toward(now_ns, steering)
            if ramped != steering:
                return self._send(now_ns, ramped)
        self.state = "forwarding"
        return self._send(now_ns, steering)

    def fallback_command(self, now_ns: int, steering: float) -> float | None:
        """A ``kite/steering_fallback`` value [rad] at ``now_ns``: the actuator command for it
        while the fallback flies, or takes over (kite/steering heard before, or
        fallback_at_start, and silent now); else None (taken, in standby; also when it is
        refused, not finite)."""
        self.counters["fallback_received"] += 1
        steering = self._taken(steering)
        if steering is None:
            return None
        self.fallback_steering, self.fallback_ns = steering, now_ns
        if self.state != "fallback" and not self._may_take_over(now_ns):
            return None
        self.counters["fallback_forwarded"] += 1
        return self._fly_fallback(now_ns, command=True)

    def _may_take_over(self, now_ns: int) -> bool:
        if self.last_ns is None:
            return self.config.fallback_at_start
        return not self.primary_live(now_ns)

    def _fly_fallback(self, now_ns: int, command: bool) -> float:
        """The steering towards the fallback's last command (``command``: at one of its
        commands, else at a tick), its ramp begun at the takeover."""
        if self.state != "fallback":
            self._change_of_source(now_ns)
            self.state, self._catching_up, self._back_since = "fallback", True, None
            self.counters["fallback_takeovers"] += 1
        self._next_ns = None
        target = self.fallback_steering
        if self._catching_up:
            target = self._toward(now_ns, target)
            # on the fallback's commands from here (their own rate limit): decided at one of
            # them, not at the takeover's tick, which may find the held command equal to the last
            self._catching_up = not command or target != self.fallback_steering
        return self._send(now_ns, target)

    def neutral(self, now_ns: int) -> float:
        """The actuator command for neutral (u = 0), taken as sent at ``now_ns``: the bridge's
        last, when it stops."""
        return self._send(now_ns, 0.0)

    def failsafe_steering(self, now_ns: int) -> float:
        """The fail-safe's steering at ``now_ns`` [rad]: held where it was sent, or ramped to
        0 at neutral_rate from the instant the timeouts ran out (so the ramp does not depend on
        when the ticks come; each command's step neutral_rate / output_rate)."""
        u = self._failsafe_from
        if self.config.on_timeout == "hold":
            return u
        if self.config.neutral_rate == 0.0:
            return 0.0
        since = max(0, now_ns - self._failsafe_ns) * 1e-9
        return math.copysign(max(0.0, abs(u) - self.config.neutral_rate * since), u)

    def settled(self, now_ns: int) -> bool:
        """Whether the fail-safe has done what it does: the actuator at neutral, or held (the
        node: an ERROR while it ramps and while it holds, a WARN at neutral, which a deactivated
        controller's silence also leads to)."""
        return self.state == "timed_out" and (self.config.on_timeout == "hold" or self.failsafe_steering(now_ns) == 0.0)

    def tick(self, now_ns: int) -> float | None:
        """At ``now_ns``: the fallback's takeover (kite/steering, heard before, silent for
        longer than command_timeout while the fallback's commands are live: its first ramp
        step); the first ramp step back to kite/steering when the fallback falls silent while
        kite/steering has come back; the fail-safe's actuator command when neither is live (at
        most one per output period); else None."""
        if self.state == "fallback":
            if self.fallback_live(now_ns):
                return None  # its own commands carry it on
            if self.primary_live(now_ns):  # the fallback gone, kite/steering back: to it, at once
                self._resume(now_ns)
                return self._send(now_ns, self._toward(now_ns, self.last_steering))
        elif self.primary_live(now_ns):
            return None
        elif self.fallback_live(now_ns) and self._may_take_over(now_ns):
            return self._fly_fallback(now_ns, command=False)  # kite/steering gone while the fallback stood by
        if self.sent_steering is None:
            return None  # nothing ever sent: the actuator's own default holds
        if self.state != "timed_out":
            self.state = "timed_out"
            self.counters["timeouts"] += 1
            self._failsafe_from = self.sent_steering
            ends = [t + timeout for t, timeout in ((self.last_ns, self.config.timeout_ns),
                                                   (self.fallback_ns, self.config.fallback_timeout_ns))
                    if t is not None]
            self._failsafe_ns = max(ends)
        elif self._next_ns is not None and now_ns < self._next_ns:
            return None
        self._next_ns = now_ns + self.config.output_period_ns
        self.counters["failsafe_commands"] += 1
        return self._send(now_ns, self.failsafe_steering(now_ns))

    def age_ns(self, now_ns: int) -> int | None:
        """How long ago the last kite/steering command came [ns] (None before the first)."""
        return None if self.last_ns is None else now_ns - self.last_ns

    def fallback_age_ns(self, now_ns: int) -> int | None:
        """How long ago the last kite/steering_fallback command came [ns] (None before the first)."""
        return None if self.fallback_ns is None else now_ns - self.fallback_ns
