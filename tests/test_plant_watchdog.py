"""kite-plant's side of the watchdog rule (kite_msgs_py.watchdog) when answers do not come:
it stops expecting the controller's watchdog commands only when one it predicted did not come
(pure: a bare PlantNode, no ROS graph)."""

from __future__ import annotations

import array

import collections
import types

import pytest

pytest.importorskip("rclpy")

from kite_msgs_py.watchdog import LockstepWatchdog  # noqa: E402
from kite_sim.nodes.plant_node import PlantNode  # noqa: E402

MS = 1_000_000


class _Log:
    def __init__(self) -> None:
        self.warnings: list[str] = []

    def warning(self, text, *args, **kwargs):
        self.warnings.append(text)


def bare_plant(now_ms: int, released: list[int], watchdog_slot: bool, fifo: list[float]) -> PlantNode:
    """The state _answer_timeout meets at instant ``now_ms``: the slots of the sets released
    now (and of a predicted watchdog command first), the commands that came."""
    p = PlantNode.__new__(PlantNode)  # only the answer bookkeeping: no node, plant or graph
    p.now_ns = now_ms * MS
    p.ros = types.SimpleNamespace(realtime=False, answer_timeout=2.0)
    log = _Log()
    p.node = types.SimpleNamespace(get_logger=lambda: log)
    p.stats = collections.defaultdict(int)
    p._cycles = 0
    p._released_now = [s * MS for s in released]
    p._awaiting = {s * MS: 0 for s in released}
    p._s_c, p._timed_out = {}, {}
    p._commands = collections.deque(([[p.now_ns, None]] if watchdog_slot else []) +
                                    [[p.now_ns, None] for _ in released])
    p._steering_fifo = collections.deque(fifo)
    p._watchdog = LockstepWatchdog(300 * MS, 50 * MS)
    p._watchdog.used(1_000 * MS)
    p._publish_diagnostics = p._finish_instant = lambda: None
    p._last_refusal = ""
    return p


@pytest.mark.parametrize("watchdog_slot, fifo, expect_more", [
    (False, [], True),  # a set not answered (rejected, or late): its watchdog goes on counting
    (True, [0.01], True),  # the predicted watchdog command came, the set's answer did not
    (True, [], False),  # neither came: the controller's watchdog is not running (inactive, gone)
])
def test_expectations_stop_only_when_a_predicted_watchdog_command_did_not_come(watchdog_slot, fifo, expect_more):
    p = bare_plant(1_400, [1_400], watchdog_slot, fifo)
    p._answer_timeout()
    assert p.stats["answer_timeouts"] == 1
    assert p._watchdog.stale(1_500 * MS) is expect_more  # still counting from the set at 1.0 s
    assert p._watchdog.due(1_500 * MS) is expect_more


def test_a_predicted_watchdog_command_that_did_not_come_is_no_unanswered_set():
    """Every set answered, the watchdog command predicted at the instant not sent: it had
    counted as an unanswered set and said "did not answer 1 set(s)" (a review)."""
    p = bare_plant(1_400, [], watchdog_slot=True, fifo=[])
    p._answer_timeout()
    assert p.stats["unanswered_sets"] == 0 and p.stats["missing_watchdog_commands"] == 1
    assert p._message.startswith("controller sent no watchdog command where one was due (1: its watchdog not "
                                 "running?) within 2 s")
    p = bare_plant(1_400, [1_400], watchdog_slot=True, fifo=[])  # neither the set's answer nor the watchdog's
    p._answer_timeout()
    assert p.stats["unanswered_sets"] == 1 and p.stats["missing_watchdog_commands"] == 1
    assert p._message.startswith("controller did not answer 1 set(s) and sent no watchdog command where one was due")


def test_a_refused_operator_command_is_said_while_the_start_waits_for_the_operator():
    """A refused reel speed left the start "waiting for the operator" until it timed out,
    naming nothing (a review): the waiting message says the last refusal."""
    from kite_msgs_py import diagnostics as dg
    from kite_sim.nodes import WAITING_FOR_OPERATOR

    p = bare_plant(0, [], watchdog_slot=False, fifo=[])
    p._level, p._finished = dg.STALE, False
    assert p._refused_while_waiting([WAITING_FOR_OPERATOR]) == ""
    p._reject("kite/reel_speed ignored: reel_speed = 25.0 is out of range")
    assert p._refused_while_waiting(["kite-sensors", WAITING_FOR_OPERATOR]) == (
        "; the last command refused: kite/reel_speed ignored: reel_speed = 25.0 is out of range")
    assert p._refused_while_waiting(["kite-sensors"]) == ""


def test_an_answer_timeout_drops_only_the_unfilled_slots_with_commands_in_flight():
    """With actuation latency the commands of earlier instants are still queued when an answer
    does not come: the missing one's slot is dropped, those in flight stay (this raised
    "deque mutated during iteration" before the eleventh session)."""
    p = bare_plant(1_400, [1_400], watchdog_slot=False, fifo=[])
    in_flight = [[1_350 * MS, 0.004], [1_380 * MS, 0.005]]
    p._commands.extendleft(reversed(in_flight))
    p._answer_timeout()
    assert list(p._commands) == in_flight
    assert p.stats["unanswered_sets"] == 1


def test_a_late_answer_counts_in_the_command_latency_once(monkeypatch):
    """--realtime: an answer that comes after the plant gave up on it is a late answer, and its
    latency counts in command_latency_ms_* (they were of the answers on time only, so a
    stalling controller's worst answers were left out of the maximum); a repeat of it is no
    second late answer (it had counted twice; a review) and adds no latency."""
    import kite_sim.nodes.plant_node as plant_node

    p = bare_plant(1_400, [1_400], watchdog_slot=False, fifo=[])
    p.command_latency_ns, p._early = array.array("q"), {}  # as PlantNode makes it
    p._answer_timeout()  # released at wall time 0 (bare_plant), given up on
    monkeypatch.setattr(plant_node, "stamp_from_cdr", lambda data: 1_400 * MS)
    monkeypatch.setattr(plant_node, "monotonic_ns", lambda: 2_500 * MS)
    p._on_reference(b"")
    p._on_reference(b"")
    assert p.stats["late_answers"] == 1 and list(p.command_latency_ns) == [2_500 * MS]
    assert p.stats["answers"] == 0 and not p._early


def test_a_realtime_instant_behind_the_wall_clock_is_counted_and_said():
    """--realtime: an instant that begins more than 0.1 s after its wall time (the plant
    stalled 1.4 s) is counted, its lag kept and a warning logged; the summary had said
    "completed", real-time factor 1.0, with no trace of the burst that caught up (a QA pass)."""
    p = bare_plant(6_500, [], watchdog_slot=False, fifo=[])
    p.stats.update(realtime_late_instants=0, realtime_lag_ms_max=0.0)
    p._note_realtime_lag(20 * MS)  # the poll's granularity: on time
    assert p.stats["realtime_late_instants"] == 0 and p.stats["realtime_lag_ms_max"] == 20.0
    assert p.node.get_logger().warnings == []
    p._note_realtime_lag(1_420 * MS)
    assert p.stats["realtime_late_instants"] == 1 and p.stats["realtime_lag_ms_max"] == 1420.0
    assert p.node.get_logger().warnings == ["--realtime: t = 6.500 s began 1.420 s behind the wall clock (the sim "
                                            "could not keep up; it catches up at once)"]


def _tracking_cdr(stamp_ns: int, set_age: float) -> bytes:
    from kite_msgs_py import conversions, topics

    return conversions.cdr_tracking(stamp_ns, {n: 0.0 for n in topics.TRACKING_NAMES} | {"set_age": set_age})


@pytest.mark.parametrize("realtime", [False, True])
def test_an_answer_on_an_older_clock_than_its_release_is_counted(realtime):
    """Sim-time lockstep: the telemetry's set_age must be the release instant minus the stamp
    (the controller takes each instant's /clock before the sets released at it). An age 10 ms
    short (an answer on the instant before's clock), and a NaN (no clock at all), count as
    stale-clock answers, with the larger lag kept and one warning; the exact age, a set this
    node did not release, a late answer (counted as late) and telemetry without set_age do
    not. With ros.realtime the controller may be on the wall clock (its ages are its own):
    nothing is checked."""
    p = bare_plant(2_135, [], watchdog_slot=False, fifo=[])
    p.ros.realtime = realtime
    p.stats = collections.defaultdict(float)
    p.stats["stale_clock_answers"] = 0
    p._release_ns = {2_000 * MS: 2_134_539_259, 2_100 * MS: 2_235_000_000, 2_200 * MS: 2_330_000_000}
    p._on_tracking(_tracking_cdr(2_000 * MS, 0.134539259))  # exact (float64 seconds of the ns)
    p._on_tracking(_tracking_cdr(2_100 * MS, 0.125))  # 10 ms short
    p._on_tracking(_tracking_cdr(2_200 * MS, float("nan")))
    p._on_tracking(_tracking_cdr(2_300 * MS, 0.5))  # never released here (a foreign answer)
    p._release_ns[2_400 * MS] = 2_430_000_000
    p._timed_out[2_400 * MS] = None
    p._on_tracking(_tracking_cdr(2_400 * MS, 0.9))  # answered after the plant gave up on it: a late answer
    from kite_msgs_py import conversions

    p._release_ns[2_500 * MS] = 2_530_000_000  # a controller that sends no set_age is not checked
    p._on_tracking(conversions.cdr_tracking(2_500 * MS, {"tracking_error": 0.0}))
    if realtime:
        assert p.stats["stale_clock_answers"] == 0
        return
    assert p.stats["stale_clock_answers"] == 2
    assert p.stats["stale_clock_ms_max"] == pytest.approx(10.0, abs=1e-9)
    (warning,) = p.node.get_logger().warnings
    assert "stamped 2100000000 ns, released at t = 2.235000 s" in warning and "10.000 ms behind" in warning


def test_a_clock_acknowledgement_that_does_not_come_pauses_the_waits(monkeypatch):
    """At a release instant the plant waits until the reliable /clock readers acknowledged
    it (docs/ros.md, "An answer on an older clock"). A wait that runs out (a reader killed
    or stalled) is counted and logged, and for the next 5 s of wall time the plant does not
    wait at all (else every release would cost the whole 1 s); then it waits again."""
    import kite_sim.nodes.plant_node as plant_node

    wall = [0]
    monkeypatch.setattr(plant_node, "monotonic_ns", lambda: wall[0])
    answers, asked = [True, False, True], []

    def wait_for_all_acked(timeout):
        asked.append(timeout.nanoseconds)
        wall[0] += 1_000_000  # each wait takes 1 ms here
        return answers.pop(0)

    p = bare_plant(1_000, [], watchdog_slot=False, fifo=[])
    p._pub_clock = types.SimpleNamespace(wait_for_all_acked=wait_for_all_acked)
    p.wall_ns = collections.defaultdict(int)
    p._clock_ack_pause_until_ns = 0
    p.stats = collections.defaultdict(float)
    p._clock_acknowledged(1_000 * MS)  # acknowledged
    p._clock_acknowledged(1_100 * MS)  # runs out
    wall[0] += 4_900_000_000
    p._clock_acknowledged(1_200 * MS)  # 4.9 s after the timeout: no wait
    wall[0] += 200_000_000
    p._clock_acknowledged(1_300 * MS)  # 5.1 s after: waits again
    assert asked == [1_000_000_000] * 3 and answers == []
    assert p.stats["clock_ack_waits"] == 3 and p.stats["clock_ack_timeouts"] == 1
    assert p.wall_ns["clock_ack"] == 3_000_000 and p.wall_ns["publish"] == -3_000_000  # (moved out of publish)
    (warning,) = p.node.get_logger().warnings
    assert "did not acknowledge t = 1.100 s within 1 s" in warning


@pytest.mark.parametrize("expect_answers, realtime, paused, samples, due", [
    (True, False, False, 250, False),  # /clock's readers acknowledge every release: no wait needed
    (True, False, True, 250, True),  # those waits paused (the recorder stopped): sim/truth's waits run
    (True, False, True, 251, False),  # only every 250 samples
    (True, False, True, 0, False),  # nothing published yet
    (False, False, False, 500, True),  # open loop: no /clock waits, sim/truth's run every 250
    (True, True, True, 250, False),  # against the wall clock the sim does not wait
])
def test_sim_truth_is_waited_for_every_250_samples_while_clock_waits_do_not_show_the_recorder(
        monkeypatch, expect_answers, realtime, paused, samples, due):
    import kite_sim.nodes.plant_node as plant_node

    monkeypatch.setattr(plant_node, "monotonic_ns", lambda: 10_000_000_000)
    p = bare_plant(1_000, [], watchdog_slot=False, fifo=[])
    p.ros = types.SimpleNamespace(realtime=realtime, expect_answers=expect_answers)
    p._clock_ack_pause_until_ns = 12_000_000_000 if paused else 0
    p.stats["samples"] = samples
    assert p._truth_wait_due() is due


def test_a_stopped_recorder_holds_the_sim_until_it_has_taken_sim_truth(monkeypatch):
    """The wait for sim/truth's readers goes on, in 1-s waits, until they acknowledge (a
    recorder stopped for 2.5 s here), so the bag loses nothing; one that never comes is
    given up after 10 s, counted and logged, and the run does not wait for it again."""
    import kite_sim.nodes.plant_node as plant_node

    wall = [0]
    monkeypatch.setattr(plant_node, "monotonic_ns", lambda: wall[0])
    answers = [False, False, True]

    def wait_for_all_acked(timeout):
        assert timeout.nanoseconds == 1_000_000_000
        if answers[0]:
            wall[0] += 500_000_000  # taken half-way through the third wait
        else:
            wall[0] += timeout.nanoseconds
        return answers.pop(0) if len(answers) > 1 else answers[0]

    p = bare_plant(1_000, [], watchdog_slot=False, fifo=[])
    p.stop = False
    p._pub_truth = types.SimpleNamespace(wait_for_all_acked=wait_for_all_acked)
    p.wall_ns = collections.defaultdict(int)
    p._truth_waits_given_up = False
    p.stats = collections.defaultdict(float)
    p._truth_acknowledged(25_000 * MS)
    assert p.stats["truth_ack_waits"] == 1 and p.stats["truth_ack_timeouts"] == 0
    assert p.stats["truth_ack_ms_max"] == pytest.approx(2_500.0)
    assert p.wall_ns["truth_ack"] == 2_500_000_000 and p.wall_ns["publish"] == -2_500_000_000
    (warning,) = p.node.get_logger().warnings
    assert "t = 25.000 s: waited 2.5 s for a reader of sim/truth (the recorder)" in warning
    answers[:] = [False]  # never again
    p._truth_acknowledged(50_000 * MS)
    assert p.stats["truth_ack_timeouts"] == 1 and p.stats["truth_ack_ms_max"] == pytest.approx(10_000.0)
    assert "has not acknowledged the samples before t = 50.000 s within 10 s" in p.node.get_logger().warnings[-1]
    before = wall[0]
    wall[0] += 3600 * 10**9
    p._truth_acknowledged(75_000 * MS)  # given up for the run: no wait, an hour later too
    assert wall[0] == before + 3600 * 10**9 and p.stats["truth_ack_waits"] == 2
