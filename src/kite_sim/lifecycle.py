"""A client of a managed node's lifecycle services (``~/change_state``, ``~/get_state``),
for whoever hands a kite to the controller: ``kite-fly``'s operator on the wall clock and the
ground station's ``kite-operator``.

There is no ``ros2 lifecycle`` command in this environment, and rclpy offers no client of its
own; this is the few lines of it kitetrack needs. It spins the node's executor itself while it
waits, so it is for a node that does nothing else meanwhile (one SingleThreadedExecutor).
"""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["TRANSITIONS", "GOALS", "SOURCES", "LifecycleClient"]

#: the transitions an operator sends, by label; "shutdown" is sent as the one of the node's
#: current state (``lifecycle_msgs/Transition`` has one per primary state)
TRANSITIONS = ("configure", "activate", "deactivate", "cleanup", "shutdown")
#: the primary state each transition ends in
GOALS = {"configure": "inactive", "activate": "active", "deactivate": "inactive", "cleanup": "unconfigured",
         "shutdown": "finalized"}
#: after a fresh client first sees its service, let discovery settle this long [s]: the service
#: answers only once it has matched the client's response reader, and waits 100 ms for that
#: (rmw_fastrtps #390, #467; "client will not receive response", which nav2 meets at start-up too)
SETTLE_S = 0.2
#: a get_state request unanswered this long [s] is sent again (it changes nothing); a
#: transition unanswered this long is looked for in the node's state
RESEND_S = 1.0
#: the primary states each transition is valid from (lifecycle_msgs' state machine)
SOURCES = {"configure": ("unconfigured",), "activate": ("inactive",), "deactivate": ("active",),
           "cleanup": ("inactive",), "shutdown": ("unconfigured", "inactive", "active")}


def _give_up(future) -> None:
    """A request left unanswered: cancel its future. rclpy keeps a client's pending requests
    for the client's lifetime; cancelling runs the done callback ``call_async`` added, which
    drops it (the futures are not bound to an executor, so at once; checked against rclpy
    7.1.6: one pending request before, none after)."""
    if not future.done():
        future.cancel()


class LifecycleClient:
    """``change_state`` / ``state`` of managed nodes, from ``node`` spun by ``executor``.

    ``stopping()``: checked while waiting; true stops the wait (the caller is shutting down).
    """

    def __init__(self, node, executor, stopping: Callable[[], bool] = lambda: False) -> None:
        self.node = node
        self.executor = executor
        self.stopping = stopping
        self._state_clients: dict[str, object] = {}
        self._settled: set[int] = set()  # ids of the clients that have waited SETTLE_S

    def answer(self, future, timeout_s: float):
        """A service call's response, spinning until it comes, ``timeout_s`` passes or
        ``stopping()``; None without one."""
        return self._first((future,), time.monotonic() + timeout_s)

    def ask(self, send: Callable[[], object], timeout_s: float):
        """An idempotent request's response (get_state, get_parameters, ...): ``send()`` makes
        and sends it (a future of any rclpy client), again every :data:`RESEND_S` without an
        answer (see :data:`SETTLE_S`), and the first answer to any of them counts; None
        without one within ``timeout_s`` (at least 0.1 s) or once ``stopping()``. Requests
        left unanswered are cancelled (see :func:`_give_up`)."""
        deadline = time.monotonic() + max(timeout_s, 0.1)
        futures = []
        try:
            while True:
                futures.append(send())
                answer = self._first(futures, min(deadline, time.monotonic() + RESEND_S))
                if answer is not None or self.stopping() or time.monotonic() >= deadline:
                    return answer
        finally:
            for f in futures:
                _give_up(f)

    def _first(self, futures, until: float):
        """The response of whichever of ``futures`` is done first, spinning until one is,
        the monotonic time ``until`` or ``stopping()``; None without one."""
        while True:
            for f in futures:
                if f.done():
                    return f.result()
            if time.monotonic() >= until or self.stopping():
                return None
            self.executor.spin_once(timeout_sec=max(0.0, min(0.05, until - time.monotonic())))

    def _wait_for(self, client, service: str, timeout_s: float) -> str:
        """Wait for ``client``'s service, then :data:`SETTLE_S` for the service to match the
        client too; "" when it is there (or stopped), else why not."""
        deadline = time.monotonic() + timeout_s
        while not client.wait_for_service(timeout_sec=0.1):
            if self.stopping():
                return ""
            if time.monotonic() >= deadline:
                return f"{service} was not offered within {timeout_s:g} s"
        if id(client) not in self._settled:  # once per client
            self._settled.add(id(client))
            self.settle()
        return ""

    def settle(self) -> None:
        """Spin :data:`SETTLE_S`: for services a client of this node has just found (its own
        clients do it once each; kite-operator's parameter client too)."""
        until = time.monotonic() + SETTLE_S
        while time.monotonic() < until and not self.stopping():
            self.executor.spin_once(timeout_sec=0.05)

    def change_state(self, target: str, transitions: tuple[str, ...], timeout_s: float = 5.0) -> str:
        """The lifecycle ``transitions`` (labels of :data:`TRANSITIONS`) of the managed node
        ``target`` (fully qualified), one after the other, all within ``timeout_s``; "" when
        done (or stopped), else why not, in one line ("... refused ...", "... no answer ...",
        "... not offered ...").

        A transition's answer can be lost (see :data:`SETTLE_S`) although the node made it:
        one unanswered for :data:`RESEND_S` is looked for in the node's state, and counts as
        done when the node went from a state the transition is valid from
        (:data:`SOURCES`, asked before it was sent) to its goal (:data:`GOALS`). A node
        that was not in such a state refuses it, answer or not."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        ids = {"configure": Transition.TRANSITION_CONFIGURE, "activate": Transition.TRANSITION_ACTIVATE,
               "deactivate": Transition.TRANSITION_DEACTIVATE, "cleanup": Transition.TRANSITION_CLEANUP}
        shutdown = {"unconfigured": Transition.TRANSITION_UNCONFIGURED_SHUTDOWN,
                    "inactive": Transition.TRANSITION_INACTIVE_SHUTDOWN,
                    "active": Transition.TRANSITION_ACTIVE_SHUTDOWN}
        unknown = [t for t in transitions if t not in TRANSITIONS]
        if unknown:
            raise ValueError(f"transition {unknown[0]!r} is not one of {', '.join(TRANSITIONS)}")
        deadline = time.monotonic() + timeout_s

        def left() -> float:
            return max(0.0, deadline - time.monotonic())

        client = self.node.create_client(ChangeState, f"{target}/change_state")
        try:
            why = self._wait_for(client, f"{target}/change_state", timeout_s)
            if why or self.stopping():
                return why
            for label in transitions:
                before = self.state(target, max(left(), 0.1), wait_for_service=True)
                if self.stopping():
                    return ""
                if label == "shutdown":
                    if before is None:
                        return f"{target}: no answer to get_state within {timeout_s:g} s"
                    if before not in shutdown:
                        return f"{target} cannot shut down from {before}"
                    tid = shutdown[before]
                else:
                    tid = ids[label]
                future = client.call_async(ChangeState.Request(transition=Transition(id=tid)))
                # a transition sent gets RESEND_S at least, and a look at the node's state
                until = max(deadline, time.monotonic() + RESEND_S)
                valid = before in SOURCES[label]
                outcome = None  # "done" / "refused" once known
                try:
                    while outcome is None and not self.stopping():
                        answer = self._first((future,), min(until, time.monotonic() + RESEND_S))
                        if answer is None and not self.stopping():
                            # its answer may be lost: the node's state says what became of it
                            # (one operator at a time: another's transitions meanwhile could
                            # make this guess wrong; an answer that came meanwhile wins)
                            now = self.state(target, max(0.1, min(until - time.monotonic(), RESEND_S)))
                            answer = future.result() if future.done() else None
                            if answer is None and valid and now == GOALS[label]:
                                outcome = "done"
                            elif answer is None and not valid and now is not None and now == before:
                                outcome = "refused"  # not valid from there: the node refuses it
                        if answer is not None:
                            outcome = "done" if answer.success else "refused"
                        if time.monotonic() >= until:
                            break
                finally:
                    _give_up(future)
                if self.stopping():
                    return ""
                if outcome == "refused":
                    return f"{target} refused {label} (see its log)"
                if outcome is None:
                    return f"{target}: no answer to {label} within {timeout_s:g} s"
            return ""
        finally:
            self._settled.discard(id(client))
            self.node.destroy_client(client)

    def state(self, target: str, timeout_s: float = 0.5, wait_for_service: bool = False) -> str | None:
        """The lifecycle state label ("unconfigured", "inactive", "active", "finalized", ...)
        that ``target`` reports on its ``~/get_state`` (a request, so no report can be missed);
        None without an answer within ``timeout_s``. A request unanswered for
        :data:`RESEND_S` is sent again, and the first answer to any of them counts.
        ``wait_for_service``: wait up to ``timeout_s`` for the service to appear (else ask
        only if it is there now)."""
        from lifecycle_msgs.srv import GetState

        client = self._state_clients.get(target)
        if client is None:
            client = self._state_clients[target] = self.node.create_client(GetState, f"{target}/get_state")
        started = time.monotonic()
        if wait_for_service and self._wait_for(client, f"{target}/get_state", timeout_s):
            return None
        if not client.service_is_ready():
            return None
        answer = self.ask(lambda: client.call_async(GetState.Request()), timeout_s - (time.monotonic() - started))
        return answer.current_state.label if answer is not None else None
