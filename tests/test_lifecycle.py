"""kite_sim.lifecycle.LifecycleClient against fake services (no ROS): a fresh client waits
for discovery to settle once, a get_state whose answer was lost is sent again, and a
transition whose answer was lost but which the node made counts as done.

rmw_fastrtps answers a request only once the service has matched the client's response
reader, and waits 100 ms for that (ros2/rmw_fastrtps #390, #467): on a loaded machine the
first answer to a fresh client can be lost.
"""

from __future__ import annotations

import types

import pytest

import kite_sim.lifecycle as lifecycle


class _Clock:
    """lifecycle's ``time``: advanced by the fake executor's spins."""

    def __init__(self) -> None:
        self.now = 0.0

    def monotonic(self) -> float:
        return self.now


class _Future:
    def __init__(self, result=None) -> None:
        self._result = result

    def done(self) -> bool:
        return self._result is not None

    def result(self):
        return self._result


class _Node:
    """A managed node's two services: ``answers[service]`` lists, per request, whether its
    answer arrives; ``state`` is the node's primary state, changed by a transition."""

    def __init__(self, state: str, answers: dict[str, list[bool]], refuse: bool = False) -> None:
        self.state = state
        self.answers = answers
        self.refuse = refuse
        self.requests: list[str] = []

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
                if service == "change_state" and not node.refuse:
                    goal = {1: "inactive", 3: "active", 4: "inactive", 2: "unconfigured"}.get(request.transition.id)
                    node.state = goal or "finalized"
                if not node.answers[service].pop(0):
                    return _Future()  # lost
                if service == "get_state":
                    return _Future(types.SimpleNamespace(current_state=types.SimpleNamespace(label=node.state)))
                return _Future(types.SimpleNamespace(success=not node.refuse))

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
        clock.now += timeout_sec

    return lifecycle.LifecycleClient(node, types.SimpleNamespace(spin_once=spin_once))


def test_a_lost_answer_to_get_state_is_asked_again(clock):
    node = _Node("inactive", {"get_state": [False, True]})
    assert _client(node, clock).state("/kite_controller", timeout_s=5.0) == "inactive"
    assert node.requests == ["get_state", "get_state"]
    assert 1.0 <= clock.now < 1.2  # the second request after RESEND_S


def test_get_state_gives_up_at_its_timeout(clock):
    node = _Node("inactive", {"get_state": [False] * 10})
    assert _client(node, clock).state("/kite_controller", timeout_s=2.5) is None
    assert node.requests == ["get_state"] * 3 and clock.now == pytest.approx(2.5, abs=0.06)


def test_a_transition_made_whose_answer_was_lost_is_done(clock):
    node = _Node("inactive", {"change_state": [False], "get_state": [True]})
    assert _client(node, clock).change_state("/kite_controller", ("activate",), timeout_s=2.0) == ""
    assert node.state == "active" and node.requests == ["change_state", "get_state"]


def test_a_transition_neither_answered_nor_made_is_said(clock):
    node = _Node("inactive", {"change_state": [False], "get_state": [True]}, refuse=True)
    why = _client(node, clock).change_state("/kite_controller", ("activate",), timeout_s=2.0)
    assert why == "/kite_controller: no answer to activate within 2 s"


def test_a_fresh_client_lets_discovery_settle_once(clock):
    node = _Node("unconfigured", {"get_state": [True, True]})
    c = _client(node, clock)
    assert c.state("/kite_controller", timeout_s=1.0, wait_for_service=True) == "unconfigured"
    assert clock.now == pytest.approx(lifecycle.SETTLE_S, abs=0.06)
    settled = clock.now
    assert c.state("/kite_controller", timeout_s=1.0, wait_for_service=True) == "unconfigured"
    assert clock.now == settled  # the same client: no second wait
