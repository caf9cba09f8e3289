"""kite_sim.lifecycle.LifecycleClient against fake services (no ROS): a fresh client waits
for discovery to settle once; a get_state whose answer was lost is sent again, and the first
answer to any of its requests counts; a transition whose answer was lost is judged by the
node's state before and after it (made, or refused because it was not valid from there);
every call keeps to its timeout.

rmw_fastrtps answers a request only once the service has matched the client's response
reader, and waits 100 ms for that (ros2/rmw_fastrtps #390, #467): on a loaded machine the
first answer to a fresh client can be lost.
"""

from __future__ import annotations

import types

import pytest

import kite_sim.lifecycle as lifecycle

#: lifecycle_msgs' transition ids: (the state it is valid from, the goal)
_MACHINE = {1: ("unconfigured", "inactive"), 2: ("inactive", "unconfigured"), 3: ("inactive", "active"),
            4: ("active", "inactive"), 5: ("unconfigured", "finalized"), 6: ("inactive", "finalized"),
            7: ("active", "finalized")}


class _Clock:
    """lifecycle's ``time``: advanced by the fake executor's spins."""

    def __init__(self) -> None:
        self.now = 0.0

    def monotonic(self) -> float:
        return self.now


class _Future:
    """As rclpy's: cancelling it runs ``on_cancel``, as the done callback ``call_async``
    adds drops the client's pending request; a cancelled future is not done."""

    def __init__(self, clock: _Clock, result, delay_s: float | None, on_cancel=lambda f: None) -> None:
        self._clock, self._result, self._on_cancel = clock, result, on_cancel
        self._ready_at = None if delay_s is None else clock.now + delay_s  # None: the answer is lost
        self.cancelled = False

    def done(self) -> bool:
        return not self.cancelled and self._ready_at is not None and self._clock.now >= self._ready_at

    def result(self):
        return None if self.cancelled else self._result

    def cancel(self) -> None:
        if not self.done() and not self.cancelled:
            self.cancelled = True
            self._on_cancel(self)


class _Node:
    """A managed node's two services. ``answers[service]``: per request, how long its answer
    takes [s], None when it is lost (the last entry repeats). ``hung``: transitions are
    neither made nor answered."""

    def __init__(self, clock: _Clock, state: str, answers: dict[str, list], hung: bool = False) -> None:
        self.clock, self.state, self.answers, self.hung = clock, state, answers, hung
        self.requests: list[str] = []
        self.pending: list[_Future] = []

    def _delay(self, service: str):
        queue = self.answers[service]
        return queue.pop(0) if len(queue) > 1 else queue[0]

    def create_client(self, srv_type, name: str):
        service = name.rsplit("/", 1)[-1]
        node = self

        class _Client:
            def wait_for_service(self, timeout_sec=None) -> bool:
                return True

            def service_is_ready(self) -> bool:
                return True

            def call_async(self, request):
                node.requests.append(service)
                if service == "get_state":
                    result = types.SimpleNamespace(current_state=types.SimpleNamespace(label=node.state))
                    delay = node._delay(service)
                else:
                    source, goal = _MACHINE[request.transition.id]
                    ok = node.state == source and not node.hung
                    if ok:
                        node.state = goal
                    result = types.SimpleNamespace(success=ok)
                    delay = None if node.hung else node._delay(service)
                f = _Future(node.clock, result, delay, on_cancel=node.pending.remove)
                node.pending.append(f)
                return f

        return _Client()

    def destroy_client(self, client) -> None:
        pass


@pytest.fixture
def clock(monkeypatch):
    c = _Clock()
    monkeypatch.setattr(lifecycle, "time", c)
    return c


def _client(node: _Node, clock: _Clock) -> lifecycle.LifecycleClient:
    def spin_once(timeout_sec: float) -> None:
        clock.now += max(timeout_sec, 0.001)

    return lifecycle.LifecycleClient(node, types.SimpleNamespace(spin_once=spin_once))


def _left_pending(node: _Node) -> list:
    return [f for f in node.pending if not f.done()]


def test_a_lost_answer_to_get_state_is_asked_again(clock):
    node = _Node(clock, "inactive", {"get_state": [None, 0.0]})
    assert _client(node, clock).state("/kite_controller", timeout_s=5.0) == "inactive"
    assert node.requests == ["get_state", "get_state"]
    assert 1.0 <= clock.now < 1.2  # the second request after RESEND_S
    assert _left_pending(node) == []  # the lost one is not kept for the client's lifetime


def test_a_slow_answer_to_get_state_still_counts(clock):
    """Answers that take 1.2 s each: the first request's answer ends the wait, although a
    second request went out at 1 s (each resend had waited for its own request only)."""
    node = _Node(clock, "active", {"get_state": [1.2]})
    assert _client(node, clock).state("/kite_controller", timeout_s=10.0) == "active"
    assert node.requests == ["get_state", "get_state"] and 1.2 <= clock.now < 1.3


def test_get_state_gives_up_at_its_timeout(clock):
    node = _Node(clock, "inactive", {"get_state": [None]})
    assert _client(node, clock).state("/kite_controller", timeout_s=2.5) is None
    assert node.requests == ["get_state"] * 3 and clock.now == pytest.approx(2.5, abs=0.06)


def test_a_transition_made_whose_answer_was_lost_is_done(clock):
    node = _Node(clock, "inactive", {"change_state": [None], "get_state": [0.0]})
    assert _client(node, clock).change_state("/kite_controller", ("activate",), timeout_s=5.0) == ""
    assert node.state == "active" and node.requests == ["get_state", "change_state", "get_state"]
    assert clock.now < 1.5  # seen after RESEND_S, not at the timeout


def test_fly_from_unconfigured_goes_through_both_transitions(clock):
    node = _Node(clock, "unconfigured", {"change_state": [0.01], "get_state": [0.0]})
    assert _client(node, clock).change_state("/kite_controller", ("configure", "activate"), timeout_s=5.0) == ""
    assert node.state == "active"


@pytest.mark.parametrize("start, label", [("inactive", "deactivate"), ("inactive", "configure"),
                                          ("active", "activate"), ("unconfigured", "cleanup")])
def test_a_refused_transition_whose_answer_was_lost_is_refused_not_done(clock, start, label):
    """The node was in the transition's goal state already (or elsewhere it is not valid
    from): it refuses, and a lost answer must not make that look done."""
    node = _Node(clock, start, {"change_state": [None], "get_state": [0.0]})
    why = _client(node, clock).change_state("/kite_controller", (label,), timeout_s=5.0)
    assert why == f"/kite_controller refused {label} (see its log)" and node.state == start
    assert clock.now < 1.5


def test_a_refusal_answered_is_refused(clock):
    node = _Node(clock, "active", {"change_state": [0.01], "get_state": [0.0]})
    why = _client(node, clock).change_state("/kite_controller", ("configure",), timeout_s=5.0)
    assert why == "/kite_controller refused configure (see its log)"


def test_a_hung_node_is_no_answer_within_the_timeout(clock):
    node = _Node(clock, "inactive", {"change_state": [None], "get_state": [0.0]}, hung=True)
    why = _client(node, clock).change_state("/kite_controller", ("activate",), timeout_s=3.0)
    assert why == "/kite_controller: no answer to activate within 3 s"
    assert 3.0 <= clock.now <= 3.3  # the whole call within its timeout (and the first settle)
    assert _left_pending(node) == []


def test_shutdown_is_sent_as_the_current_state_s_transition(clock):
    node = _Node(clock, "active", {"change_state": [0.01], "get_state": [0.0]})
    assert _client(node, clock).change_state("/kite_controller", ("shutdown",), timeout_s=5.0) == ""
    assert node.state == "finalized"


def test_a_fresh_client_lets_discovery_settle_once(clock):
    node = _Node(clock, "unconfigured", {"get_state": [0.0]})
    c = _client(node, clock)
    assert c.state("/kite_controller", timeout_s=1.0, wait_for_service=True) == "unconfigured"
    assert clock.now == pytest.approx(lifecycle.SETTLE_S, abs=0.06)
    settled = clock.now
    assert c.state("/kite_controller", timeout_s=1.0, wait_for_service=True) == "unconfigured"
    assert clock.now == pytest.approx(settled, abs=0.002)  # the same client: no second wait


def test_shutdown_without_a_state_is_no_answer_not_a_refusal(clock):
    """Without a get_state answer the shutdown transition to send is unknown: "no answer"
    (kite-operator: exit 3, unreachable), not "cannot shut down" (exit 1)."""
    node = _Node(clock, "active", {"change_state": [0.01], "get_state": [None]})
    why = _client(node, clock).change_state("/kite_controller", ("shutdown",), timeout_s=2.0)
    assert why == "/kite_controller: no answer to get_state within 2 s" and node.state == "active"


def test_a_transition_sent_late_in_the_timeout_still_gets_its_wait(clock):
    """The state before took nearly the whole timeout (its first answers lost): the
    transition that is then sent still gets RESEND_S and a look at the node's state, and its
    lost answer is judged (made) instead of "no answer" with no wait at all."""
    node = _Node(clock, "inactive", {"change_state": [None], "get_state": [None, None, 0.0]})
    assert _client(node, clock).change_state("/kite_controller", ("activate",), timeout_s=2.5) == ""
    assert node.state == "active" and clock.now <= 2.5 + 1.5


def test_ask_resends_until_an_answer_and_cancels_the_requests_left(clock):
    sent = []

    def send():
        f = _Future(clock, "answer", None if len(sent) < 2 else 0.3)
        sent.append(f)
        return f

    c = _client(_Node(clock, "inactive", {}), clock)
    assert c.ask(send, 5.0) == "answer"
    assert [f.cancelled for f in sent] == [True, True, False] and 2.3 <= clock.now < 2.4
