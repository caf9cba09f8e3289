"""A lean wait loop for the nodes of one process: what the kitetrack nodes spin on.

rclpy's ``SingleThreadedExecutor.spin_once`` costs 0.2 – 0.4 ms of CPU per callback on the
2-vCPU VM this was measured on: it rebuilds a wait set (and a timeout timer) from every
entity of the node, the parameter services included, wraps each callback in a ``Task``,
and triggers its own guard condition twice per callback, so the wait after a callback
returns at once with nothing to do. In the lockstep graph every instant is a chain of such
wake-ups (plant → sensors → controller → plant), so that overhead was most of an instant.

:class:`WaitLoop` keeps one rcl wait set (rebuilt only when the node's entities change),
waits on every subscription, timer, service and client of the executor's nodes, and then

* takes every message waiting on each ready subscription (in the node's subscription
  order, as the executor would) and calls the subscription's callback directly;
* then calls each ready timer's callback (sim-time timers included: rcl adds their time-jump
  guard conditions to the wait set, as for the executor): after the messages, so that a
  watchdog timer sees the data that had arrived when it fired;
* hands ready services and clients, and — at least every ``fallback_period_s`` — the
  entities it does not wait on (guard conditions, QoS event waitables), to the
  executor's own ``spin_once(timeout_sec=0)``.

Callbacks are plain functions (no coroutines) and callback groups are not consulted: one
thread runs everything, as with the single-threaded executor. The executor stays the
node's executor — it is still what serves parameter requests.

Fewer wake-ups: ``wake`` (optional) returns, before each wait, the subscriptions that are
worth waking up for — e.g. a node that needs five parts of a measurement set waits only
for the part that completes it. The others are not in the wait set but are still taken,
every wake-up, whatever woke the loop (a take on an empty subscription costs ~2 µs; a
wake-up of the process costs 50 – 100 µs of CPU here, more with the other core busy).
``None`` means all of them. Timers that became ready during the callbacks (a sim-time
timer whose ``/clock`` was just taken) run in the same wake-up.

``first`` (optional): subscriptions drained to their last message before any other is
taken, at every wake-up, before each round of takes and after each message taken from
another subscription, e.g. a node's own ``/clock`` reader, so that the messages taken after
it see the newest time: in kite-plant's lockstep a set's parts are published only once the
reader has acknowledged their instant's ``/clock``, so the part after the first one taken
already sees it, however long this process was preempted within a round.
"""

from __future__ import annotations

import time

__all__ = ["WaitLoop"]

#: most rounds of takes per wake-up (one message from each subscription per round)
_MAX_TAKES = 256


class WaitLoop:
    """Spin the nodes of ``executor`` with one reused wait set (see the module docstring)."""

    def __init__(self, executor, fallback_period_s: float = 0.1, wake=None, first=()) -> None:
        from rclpy.executors import ExternalShutdownException
        from rclpy.exceptions import InvalidHandle
        from rclpy.impl.implementation_singleton import rclpy_implementation
        from rclpy.subscription import Subscription

        self.executor = executor
        self.context = executor.context
        self.wake = wake
        self.first = tuple(first)
        self._rclpy = rclpy_implementation
        self._with_info = Subscription.CallbackType.WithMessageInfo
        self._shutdown_exc = ExternalShutdownException
        self._invalid = InvalidHandle
        self._fallback_ns = int(fallback_period_s * 1e9)
        self._last_fallback = time.monotonic_ns()
        #: callbacks that raised (caught and logged: a bad message must not end the node)
        self.callback_errors = 0
        self._key: tuple | None = None
        self._ws = None
        self._subs: list = []
        self._timers: list = []
        self._services: list = []
        self._clients: list = []

    def _entities(self) -> None:
        subs, timers, services, clients = [], [], [], []
        for node in self.executor.get_nodes():
            subs.extend(node.subscriptions)
            timers.extend(node.timers)
            services.extend(node.services)
            clients.extend(node.clients)
        key = (tuple(map(id, subs)), tuple(map(id, timers)), tuple(map(id, services)), tuple(map(id, clients)))
        if key != self._key:
            self._ws = self._rclpy.WaitSet(len(subs), 0, len(timers), len(clients), len(services), 0,
                                           self.context.handle)
            self._key = key
            self._subs, self._timers, self._services, self._clients = subs, timers, services, clients

    def spin_once(self, timeout_sec: float) -> int:
        """Wait up to ``timeout_sec`` for work, do all of it; returns the number of callbacks run.

        Raises ``ExternalShutdownException`` when the context has been shut down.
        """
        if not self.context.ok():
            raise self._shutdown_exc()
        self._entities()
        ws = self._ws
        selected = self.wake() if self.wake is not None else None
        waited = self._subs if selected is None else [s for s in self._subs if s in selected]
        entered = []
        try:
            ws.clear_entities()
            for entities, add in ((waited, ws.add_subscription), (self._timers, ws.add_timer),
                                  (self._clients, ws.add_client), (self._services, ws.add_service)):
                for entity in entities:
                    h = entity.handle
                    h.__enter__()  # keep each entity alive while rcl waits on it
                    entered.append(h)
                    add(h)
            self.context.handle.__enter__()
            entered.append(self.context.handle)
            try:
                ws.wait(max(0, int(timeout_sec * 1e9)))
            except Exception:  # noqa: BLE001 - the context went away during the wait
                if not self.context.ok():
                    raise self._shutdown_exc() from None
                raise
            ready_subs = ws.get_ready_entities("subscription")
            ready_timers = ws.get_ready_entities("timer") if self._timers else ()
            others = (len(ws.get_ready_entities("service")) + len(ws.get_ready_entities("client"))
                      if self._services or self._clients else 0)
        finally:
            for h in reversed(entered):
                h.__exit__(None, None, None)
        if not self.context.ok():
            raise self._shutdown_exc()
        done = 0
        if ready_subs or selected is not None:
            polled = selected is not None
            try:
                active = [sub for sub in self._subs if polled or sub.handle.pointer in ready_subs]
            except self._invalid:
                active = list(self._subs)
            # Round robin, one message from each subscription per round: after a stall the
            # backlog of a multi-topic set arrives interleaved (all parts of the oldest set
            # first), as a synchroniser with a horizon needs, instead of 256 of one topic.
            for _ in range(_MAX_TAKES):
                # ``first`` at the start of every round: what came meanwhile (a newer /clock,
                # published before the messages that follow it) is handled before them
                for sub in self.first:
                    done += self._drain(sub)
                if not active:
                    break
                still = []
                for sub in active:
                    if self._take(sub):
                        done += 1
                        still.append(sub)
                        if self.first and sub not in self.first:
                            # and after every message: a /clock that came while it was handled
                            # (or while this process was preempted) goes before the next part
                            for f in self.first:
                                done += self._drain(f)
                active = still
        # the timers after the messages waiting: after a stall of the process, a watchdog timer
        # run first had declared the data stale while fresh sets were still queued, and sent a
        # stale command before answering them (a review)
        if ready_timers:
            done += self._run_timers(ready_timers)
        if done and self._timers:  # e.g. a sim-time timer made ready by the /clock just taken
            done += self._run_timers(None)
        now = time.monotonic_ns()
        if others or now - self._last_fallback >= self._fallback_ns:
            self._last_fallback = now
            for _ in range(max(1, others)):
                self.executor.spin_once(timeout_sec=0)
        return done

    def _take(self, sub) -> bool:
        """Take one message waiting on ``sub`` and call its callback; False when there was
        none (or ``sub`` was destroyed by an earlier callback of this wake-up)."""
        try:
            with sub.handle:
                item = sub.handle.take_message(sub.msg_type, sub.raw)
        except self._invalid:
            return False
        if item is None:
            return False
        try:
            if sub._callback_type is self._with_info:  # noqa: SLF001
                sub.callback(item[0], item[1])
            else:
                sub.callback(item[0])
        except Exception as exc:  # noqa: BLE001 - never die on a bad message (rclpy's own time source
            self._callback_failed(sub, exc)  # raised on a /clock with negative seconds)
        return True

    def _callback_failed(self, entity, exc: Exception) -> None:
        """A callback raised: counted (``callback_errors``) and logged, throttled; the loop goes on."""
        self.callback_errors += 1
        import rclpy.logging

        name = getattr(entity, "topic_name", None) or type(entity).__name__
        rclpy.logging.get_logger("kitetrack.waitloop").error(
            f"callback on {name} raised {exc!r}; ignored ({self.callback_errors} so far)", throttle_duration_sec=1.0)

    def _drain(self, sub) -> int:
        """Take and handle every message waiting on ``sub``."""
        done = 0
        while done < _MAX_TAKES and self._take(sub):
            done += 1
        return done

    def _run_timers(self, ready) -> int:
        """Call the ready timers (``ready``: pointers from the wait set; None: check each)."""
        done = 0
        for tmr in self._timers:
            try:
                if ready is not None and tmr.handle.pointer not in ready:
                    continue
                with tmr.handle:
                    if not tmr.handle.is_timer_ready():
                        continue
                    tmr.handle.call_timer()
            except self._invalid:  # destroyed by an earlier callback of this wake-up
                continue
            try:
                tmr.callback()
            except Exception as exc:  # noqa: BLE001 - as for messages
                self._callback_failed(tmr, exc)
            done += 1
        return done

