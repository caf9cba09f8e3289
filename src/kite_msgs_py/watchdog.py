"""When the controller's watchdog acts in sim time: one rule for kite-controller, kite-plant
and the in-process runner, so that a run through a gap in the data is reproducible and the
same on both transports.

On a wall clock ``kite-controller``'s watchdog is a timer: every :func:`watchdog_period_s`,
with no usable measurement set for ``measurement_timeout``, it publishes
``controller.stale(...)``'s steering (``on_stale``: hold, or ramp to neutral). In sim time a
timer fires whenever the process gets round to the ``/clock`` that made it due, and a plant
stepping in lockstep goes on without waiting for a command it does not know is coming: the
command lands on whatever instant the plant has reached by then. So in sim time the rule is
instead, in all three places:

    At every instant t of the sim clock, **before** the sets released at t are answered, the
    watchdog sends a stale command iff a set has been answered since the controller started,
    t − (the instant that set was answered at) > ``measurement_timeout``, no stale command
    went out in the last :func:`watchdog_period_s` (t ≥ last one + period), and, with a
    ``stale_command_limit`` > 0, t − (that instant) ≤ ``measurement_timeout`` +
    ``stale_command_limit``.

``kite-controller`` evaluates it at each ``/clock`` it takes, ``kite-plant`` at each instant
to know that it must wait for that command (``ros.watchdog_timeout``, ``ros.watchdog_period``;
``kite-fly`` sets them from the controller's config), and ``kite_sim.runner.ClosedLoop`` at
each instant. Instants are the same in both transports (samples, releases, commands, winch
events), so the commands are too.

``stale_command_limit`` bounds the stale commands: past it the controller sends nothing until
a set comes again (:func:`stale_commands_over`, the same test for the wall-clock timer). A
ground controller that held its command for as long as the kite's data stayed away kept
kite-actuator-bridge's input live through a link lost one way (the data lost, the commands
still arriving), and the bridge never handed the kite to its fallback controller: 5 of 11
such outages crashed (docs/results.md, "A lost link"). Silent, the bridge's
``command_timeout`` hands the kite over.

Plain Python, no rclpy.
"""

from __future__ import annotations

from .measurement import ns_from_seconds

__all__ = ["LockstepWatchdog", "stale_commands_over", "watchdog_period_s", "watchdog_reach_s"]


def watchdog_period_s(rate: float, measurement_timeout: float) -> float:
    """The watchdog's period [s]: half the controller's sample interval, and at most a quarter
    of its timeout (so that a gap is noticed within 25 % of the timeout).

    ``rate`` [Hz] and ``measurement_timeout`` [s] are the controller config's fields.
    """
    return min(0.5 / rate, measurement_timeout / 4.0)


def watchdog_reach_s(rate: float, measurement_timeout: float) -> float:
    """How long a controller whose data stopped can leave its commands silent [s]: its
    ``measurement_timeout`` plus the watchdog's period, by when its first stale command is due.
    A steering actuator's timeout at or below it trips on a gap the watchdog answers."""
    return measurement_timeout + watchdog_period_s(rate, measurement_timeout)


def stale_commands_over(waited_ns: int, timeout_ns: int, limit_ns: int) -> bool:
    """Whether a controller that has waited ``waited_ns`` for a usable set is past its stale
    commands: ``limit_ns`` (its ``stale_command_limit``, 0 for none) > 0 and the wait longer
    than ``timeout_ns`` (its ``measurement_timeout``) plus the limit. All in ns."""
    return limit_ns > 0 and waited_ns > timeout_ns + limit_ns


class LockstepWatchdog:
    """The sim-time watchdog rule of this module (times in integer nanoseconds of sim time).

    Call :meth:`due` once at each instant, before that instant's sets, and :meth:`used` for
    each set answered at it; :meth:`restart` when the controller starts afresh (nothing
    answered yet). ``limit_ns``: the controller's ``stale_command_limit`` (0: no limit).
    """

    __slots__ = ("timeout_ns", "period_ns", "limit_ns", "last_used_ns", "next_ns")

    def __init__(self, timeout_ns: int, period_ns: int, limit_ns: int = 0) -> None:
        if timeout_ns <= 0 or period_ns <= 0:
            raise ValueError(f"watchdog timeout_ns = {timeout_ns} and period_ns = {period_ns} must both be > 0")
        if limit_ns < 0:
            raise ValueError(f"watchdog limit_ns = {limit_ns} must be >= 0 (0: no limit)")
        self.timeout_ns = int(timeout_ns)
        self.period_ns = int(period_ns)
        self.limit_ns = int(limit_ns)
        self.last_used_ns: int | None = None  # instant of the last set answered
        self.next_ns: int | None = None  # no stale command before this instant

    @classmethod
    def for_controller(cls, config) -> "LockstepWatchdog":
        """The watchdog of a controller whose config (a ``TrackingConfig``) has ``rate`` [Hz],
        ``measurement_timeout`` and ``stale_command_limit`` [s]."""
        return cls(ns_from_seconds(config.measurement_timeout),
                   ns_from_seconds(watchdog_period_s(config.rate, config.measurement_timeout)),
                   ns_from_seconds(config.stale_command_limit))

    def stamp_at(self, clock_ns: int, last_stamp_ns: int) -> int:
        """The controller's stamp time at instant ``clock_ns``, for its stale command: the last
        set's stamp plus the time since it was answered."""
        return last_stamp_ns + (clock_ns - self.last_used_ns)

    def restart(self) -> None:
        """A fresh controller: nothing answered, no command sent."""
        self.last_used_ns = None
        self.next_ns = None

    def rewind(self, clock_ns: int) -> None:
        """The clock jumped back to ``clock_ns`` (a sim restarted): the wait for data restarts
        there, as if the last set had been answered then."""
        if self.last_used_ns is not None:
            self.last_used_ns = int(clock_ns)
        self.next_ns = None

    def used(self, clock_ns: int) -> None:
        """A set was answered at instant ``clock_ns``."""
        self.last_used_ns = int(clock_ns)

    def stale(self, clock_ns: int) -> bool:
        """No set answered for longer than the timeout at ``clock_ns`` (False before the first)."""
        return self.last_used_ns is not None and clock_ns - self.last_used_ns > self.timeout_ns

    def over(self, clock_ns: int) -> bool:
        """Stale for longer than the timeout plus the limit at ``clock_ns``: no stale command
        any more (False without a limit, and before the first set)."""
        return self.last_used_ns is not None and stale_commands_over(clock_ns - self.last_used_ns, self.timeout_ns,
                                                                    self.limit_ns)

    def due(self, clock_ns: int) -> bool:
        """Whether a stale command goes out at instant ``clock_ns`` (then it counts as sent)."""
        if not self.stale(clock_ns) or self.over(clock_ns) or (self.next_ns is not None and clock_ns < self.next_ns):
            return False
        self.next_ns = int(clock_ns) + self.period_ns
        return True
