"""The view of a flight (kite-viz) and the controller's latched reference path.

The pure core (:class:`kite_sim.nodes.viz_node.FlightView`) and the conversions are tested
without ROS; one ROS test flies ``kite-fly --viz`` while reeling out and checks the recorded
view against the recorded flight, message for message.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")  # the messages and their serialization are ROS 2's

from kite_controller.reference import FigureEight  # noqa: E402
from kite_msgs_py import conversions as cv  # noqa: E402
from kite_msgs_py import topics  # noqa: E402
from kite_msgs_py.frames import matrix_from_quaternion  # noqa: E402
from kite_sim.nodes.viz_node import FlightView, KiteTrail, VizConfig  # noqa: E402

S = 1_000_000_000


def _parts(view: FlightView, stamp: int, r, q=(0.0, 0.0, 0.0, 1.0)):
    """Offer one set's attitude, then its position; the state it releases, or None."""
    assert view.add_part(topics.ATTITUDE, stamp, np.array(q)) == []
    states = view.add_part(topics.POSITION, stamp, np.array(r, dtype=float))
    assert len(states) <= 1
    return states[0] if states else None


def test_reference_path_message_is_the_curve_with_its_tangent_frame():
    """Each pose of kite/controller/reference_path lies on γ_t (the same floats) and its
    orientation's x axis is T_t, its z axis γ_t (radially out), to 1e-12."""
    ref = FigureEight()
    points, tangents = ref.sample_with_tangents(400)
    np.testing.assert_array_equal(points[0], ref.gamma(0.0))
    np.testing.assert_allclose(np.linalg.norm(points, axis=1), 1.0, atol=1e-12)
    msg = cv.reference_path_to_msg(7 * S, points, tangents)
    assert msg.header.frame_id == topics.FRAME_GROUND and len(msg.poses) == 400
    stamp, back = cv.path_from_msg(msg)
    assert stamp == 7 * S
    np.testing.assert_array_equal(back, points)
    for pose, g, t in zip(msg.poses, points, tangents):
        o = pose.pose.orientation
        m = matrix_from_quaternion(np.array([o.x, o.y, o.z, o.w]))
        np.testing.assert_allclose(m[:, 0], t, atol=1e-12)
        np.testing.assert_allclose(m[:, 2], g, atol=1e-12)
    with pytest.raises(ValueError, match=r"shape \(n, 3\)"):
        cv.reference_path_to_msg(0, points, tangents[:-1])
    with pytest.raises(ValueError, match=r"orientations must have shape \(2, 4\)"):
        cv.path_to_msg(0, points[:2], np.zeros((3, 4)))


def test_trail_keeps_exactly_the_last_duration_of_stamps():
    """10 Hz for 60 s with a 30-s window: the 301 positions stamped in [t − 30 s, t], oldest
    first; a repeated or older stamp changes nothing."""
    trail = KiteTrail(30 * S)
    for k in range(601):
        trail.add(k * S // 10, (k, 0.0, 1.0))
    pts = trail.points()
    assert len(trail) == 301 and pts.shape == (301, 3)
    assert pts[0, 0] == 300.0 and pts[-1, 0] == 600.0
    trail.add(60 * S, (-1.0, 0.0, 0.0))
    trail.add(59 * S, (-1.0, 0.0, 0.0))
    assert len(trail) == 301 and trail.points()[-1, 0] == 600.0
    with pytest.raises(ValueError, match="must be > 0"):
        KiteTrail(0)


def test_view_puts_the_reference_on_the_kite_sphere_and_resends_it_as_the_line_pays_out():
    """The unit-sphere reference is sent scaled to |r| (to 1e-12) at the first set, again
    only when |r| has moved by more than rescale_tolerance (1 %) from where it was sent, and
    a reference point answering a set is γ_t·|r| of that very set."""
    view = FlightView(VizConfig(trail_period=0.0))
    ref = FigureEight()
    unit = ref.sample(200)
    assert view.set_reference_path(unit) is None  # no kite yet: nothing to scale to
    direction = ref.gamma(0.0)
    sent = []
    for k, radius in enumerate([300.0, 301.0, 302.9, 303.1, 305.0, 306.2]):
        state = _parts(view, k * S // 10, radius * direction)
        assert state is not None and state.stamp_ns == k * S // 10 and state.send_trail
        if state.reference_path is not None:
            np.testing.assert_allclose(np.linalg.norm(state.reference_path, axis=1), radius, rtol=1e-12)
            sent.append(radius)
    assert sent == [300.0, 303.1, 306.2]  # 302.9 is within 1 % of 300, 305.0 within 1 % of 303.1
    g = ref.gamma(0.3)
    ((stamp, point),) = view.reference_point(S // 10, g)
    assert stamp == S // 10
    np.testing.assert_allclose(point, 301.0 * g, rtol=1e-15)
    # γ_t for a set the view has not seen yet waits for it, then takes its |r|
    assert view.reference_point(6 * S // 10, g) == [] and view.reference_point(7 * S // 10, -g) == []
    state = _parts(view, 6 * S // 10, 310.0 * direction)
    assert [s for s, _ in state.reference_points] == [6 * S // 10]
    np.testing.assert_allclose(state.reference_points[0][1], 310.0 * g, rtol=1e-15)
    state = _parts(view, 8 * S // 10, 312.0 * direction)  # the set of 0.7 s never came: the newest |r|
    np.testing.assert_allclose(state.reference_points[0][1], -312.0 * g, rtol=1e-15)
    # a new curve (a parameter change moved it) is sent at once, at the newest |r|
    np.testing.assert_allclose(np.linalg.norm(view.set_reference_path(FigureEight(elevation=0.4).sample(50)), axis=1),
                               312.0, rtol=1e-12)
    assert view.sets == 8 and sum(view.ignored.values()) == 0


def test_the_marker_array_is_the_same_bytes_for_the_same_set_and_decodes_to_the_message():
    """Markers.cdr writes the stamps and the kite's end into a zero-padded template: equal to
    rosbags' (zero-padded) encoding of the message for 100 random sets, padded to a multiple
    of 4 bytes as a DDS subscriber receives it, the same bytes when called again, and rclpy
    decodes it to the message's values."""
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray

    from kite_msgs_py.bag import _typestore
    from kite_sim.nodes.viz_node import Markers

    markers, store, msgtype = Markers(VizConfig()), _typestore(), topics.VIZ_TYPES[topics.VIZ_MARKERS]
    rng = np.random.default_rng(3)
    for _ in range(100):
        stamp = int(rng.integers(0, 2**31 - 1)) * S + int(rng.integers(0, S))
        r = rng.normal(size=3) * 300.0
        data = markers.cdr(stamp, r)
        assert data == markers.cdr(stamp, r)
        clean = store.serialize_cdr(store.deserialize_cdr(serialize_message(markers.at(stamp, r)), msgtype), msgtype)
        assert data == bytes(clean) + b"\x00" * (-len(clean) % 4) and len(data) % 4 == 0  # as DDS delivers it
        back = deserialize_message(data, MarkerArray)
        assert [cv.stamp_ns(m) for m in back.markers] == [stamp, stamp]
        end = back.markers[1].points[1]
        assert (end.x, end.y, end.z) == tuple(r)


def test_view_sends_the_trail_at_most_every_trail_period():
    view = FlightView(VizConfig(trail_period=0.5))
    due = [_parts(view, k * S // 10, (300.0, 0.0, 100.0)).send_trail for k in range(12)]
    assert [k for k, d in enumerate(due) if d] == [0, 5, 10]


def test_view_ignores_bad_input_and_counts_it():
    """A NaN or zero position, a non-unit attitude, an off-sphere or malformed reference
    path, a non-unit reference point: ignored, counted by reason; the view goes on."""
    view = FlightView()
    assert _parts(view, 1, (math.nan, 0.0, 1.0)) is None
    assert _parts(view, 2, (0.0, 0.0, 0.0)) is None
    assert _parts(view, 3, (300.0, 0.0, 10.0), q=(0.0, 0.0, 0.0, 1.1)) is None
    assert view.set_reference_path(2.0 * FigureEight().sample(10)) is None
    assert view.set_reference_path(np.zeros((5, 2))) is None
    assert view.reference_point(4, (0.0, 0.0, 2.0)) == []
    assert _parts(view, 5, (2e154, 1e154, 1e154)) is None  # finite, its length not: it scaled the view to NaN
    assert view.ignored == {"non_finite_position": 2, "zero_position": 1, "bad_attitude": 1, "bad_reference_path": 2,
                            "bad_reference_point": 1, "late_part": 0, "duplicate_part": 0, "unpaired_part": 0,
                            "unpaired_reference_point": 0, "bad_reference_orientation": 0}
    view.add_part(topics.POSITION, 9, (300.0, 0.0, 10.0))
    view.add_part(topics.POSITION, 9, (300.0, 0.0, 11.0))
    assert view.ignored["duplicate_part"] == 1
    assert view.reference_unit is None
    state = _parts(view, 6, (300.0, 0.0, 10.0))
    assert state is not None and view.radius == pytest.approx(math.hypot(300.0, 10.0), rel=1e-15)


def test_pairs_that_complete_out_of_order_are_released_in_stamp_order():
    """A lagging view takes one topic's parts ahead of the other's: every pair is still
    released, in stamp order; a pair missing its attitude holds the newer ones back until a
    complete pair lies more than 1 s of stamps beyond it, then it alone is dropped and
    counted."""
    view = FlightView()
    for k in range(5):
        assert view.add_part(topics.POSITION, k * S // 10, (300.0, float(k), 50.0)) == []
    released = [st.stamp_ns for k in (2, 0, 1, 4, 3) for st in view.add_part(topics.ATTITUDE, k * S // 10, (0, 0, 0, 1.0))]
    assert released == [k * S // 10 for k in range(5)] and view.sets == 5
    base = 10 * S
    view.add_part(topics.POSITION, base, (300.0, 0.0, 50.0))  # its attitude never comes
    held = [st for k in range(1, 11) for st in _parts_list(view, base + k * S // 10)]
    assert held == []  # 1.0 s of stamps behind: still waited for
    late = _parts_list(view, base + 11 * S // 10)
    assert [st.stamp_ns for st in late] == [base + k * S // 10 for k in range(1, 12)]
    assert view.ignored["unpaired_part"] == 1 and view.sets == 16
    assert view.add_part(topics.POSITION, base + 5 * S // 10, (1.0, 0.0, 0.0)) == []  # at or before the newest
    assert view.ignored["late_part"] == 1
    with pytest.raises(ValueError, match="neither"):
        view.add_part(topics.VELOCITY, 0, (0.0, 0.0, 0.0))


def test_one_garbage_stamp_holds_nothing_up_and_one_stale_part_restarts_nothing():
    """A lone part stamped far in the future is dropped once a pair completes (it never
    moves the view's time); a lone part far in the past only waits for its other half: the
    trail stays. A whole pair far in the past is a new stream: the view starts over, and the
    reference points waiting for the old stream are forgotten."""
    view = FlightView(VizConfig(trail_duration=3600.0))
    shown = [st for k in range(10) for st in _parts_list(view, 100 * S + k * S // 10)]
    assert view.add_part(topics.POSITION, 10**18, (300.0, 0.0, 50.0)) == []
    shown += [st for k in range(10, 200) for st in _parts_list(view, 100 * S + k * S // 10)]
    assert [st.stamp_ns for st in shown] == [100 * S + k * S // 10 for k in range(200)]
    assert view.ignored["unpaired_part"] == 1 and len(view.trail) == 200
    assert view.add_part(topics.ATTITUDE, 50 * S, (0.0, 0.0, 0.0, 1.0)) == []  # a stray, long ago
    again = _parts_list(view, 120 * S)
    assert len(again) == 1 and not again[0].restart and len(view.trail) == 201
    assert view.reference_point(121 * S, (1.0, 0.0, 0.0)) == []  # waits for a set of the old stream
    new = _parts_list(view, 5 * S)
    assert len(new) == 1 and new[0].restart and len(view.trail) == 1 and new[0].reference_points == []
    assert _parts_list(view, 5 * S + S // 10)[0].reference_points == []  # the old one was dropped, not shown


def test_a_reference_path_with_bad_frames_keeps_its_points_with_identity_poses():
    view = FlightView()
    pts, tangents = FigureEight().sample_with_tangents(20)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (20, 1))
    quats[3] = [0.0, 0.0, 0.0, math.nan]
    view.set_reference_path(pts, quats)
    np.testing.assert_array_equal(view.reference_unit, pts)
    assert view.reference_orientations is None and view.ignored["bad_reference_orientation"] == 1


def _parts_list(view: FlightView, stamp: int) -> list:
    """Offer one set's attitude, then its position; every state the two release."""
    return [*view.add_part(topics.ATTITUDE, stamp, np.array([0.0, 0.0, 0.0, 1.0])),
            *view.add_part(topics.POSITION, stamp, np.array([300.0, 0.0, 50.0]))]


def test_a_stream_that_restarts_starts_the_trail_over():
    """Stamps that jump back by more than the synchroniser's horizon (a replay looping) are
    a new stream: the trail holds only the new set, and it is sent at once."""
    view = FlightView(VizConfig(trail_period=10.0))
    for k in range(30):
        _parts(view, 100 * S + k * S // 10, (300.0, float(k), 50.0))
    assert len(view.trail) == 30
    state = _parts(view, 5 * S, (300.0, 0.0, 50.0))
    assert state.restart and state.send_trail and len(view.trail) == 1 and view.last_stamp_ns == 5 * S


# ---------------------------------------------------------------------------- ROS
@pytest.mark.ros
def test_kite_fly_viz_records_a_view_of_every_set(tmp_path):
    """kite-fly --viz while reeling out at 2 m/s: the bag holds the controller's latched
    reference path once (the curve of FigureEight() bit for bit), one pose, marker array and
    reference point per measurement set, equal to the recorded set (the point to 1e-12), the
    trail every 0.5 s of stamps, and the scaled reference path each time |r| moved by more
    than 1 %, and the tether at every sample; the loop flies exactly as in-process, and the
    in-process run with --viz records the same view."""
    from test_ros_stack import assert_same_values, decoded, inprocess, run_kite_fly
    from rclpy.serialization import deserialize_message

    from kite_msgs_py.bag import message_class, read_messages

    opts = ("--duration", "5", "--reel-speed", "2", "--turbulence", "1.2", "--seed", "2", "--viz")
    ref = inprocess(tmp_path / "inprocess", *opts)
    ros = run_kite_fly(tmp_path / "ros", *opts)
    assert ros["status"] == ref["status"] == "completed", ros.get("status_reason")
    assert_same_values(decoded(tmp_path / "inprocess" / "bag"), decoded(tmp_path / "ros" / "bag"))
    msgs: dict[str, list] = {}
    for m in read_messages(tmp_path / "ros" / "bag"):
        msgs.setdefault(topics.relative(m.topic), []).append(deserialize_message(m.data, message_class(m.msgtype)))
    positions = {cv.stamp_ns(m): cv.vector_from_msg(m) for m in msgs[topics.POSITION]}
    attitudes = {cv.stamp_ns(m): cv.quaternion_from_msg(m) for m in msgs[topics.ATTITUDE]}
    stamps = sorted(positions)
    assert len(stamps) == 51

    (path,) = msgs[topics.REFERENCE_PATH]
    points, tangents = FigureEight().sample_with_tangents(400)
    np.testing.assert_array_equal(cv.path_from_msg(path)[1], points)
    # the in-process runner records the same latched curve, byte for byte, at log time 0
    (mine,) = [m for m in read_messages(tmp_path / "inprocess" / "bag") if m.topic == "/" + topics.REFERENCE_PATH]
    (theirs,) = [m for m in read_messages(tmp_path / "ros" / "bag") if m.topic == "/" + topics.REFERENCE_PATH]
    assert mine.data == theirs.data and mine.log_time_ns == theirs.log_time_ns == 0

    poses = msgs[topics.VIZ_KITE_POSE]  # in stamp order, even if the view lagged behind the loop
    assert [cv.stamp_ns(p) for p in poses] == stamps
    for p in poses:
        s, pos, o = cv.stamp_ns(p), p.pose.position, p.pose.orientation
        np.testing.assert_array_equal([pos.x, pos.y, pos.z], positions[s])
        np.testing.assert_array_equal([o.x, o.y, o.z, o.w], attitudes[s])
    assert [cv.stamp_ns(m.markers[1]) for m in msgs[topics.VIZ_MARKERS]] == stamps
    last = msgs[topics.VIZ_MARKERS][-1].markers[1].points[1]
    np.testing.assert_array_equal([last.x, last.y, last.z], positions[stamps[-1]])

    points_by_stamp = {cv.stamp_ns(m): cv.vector_from_msg(m) for m in msgs[topics.VIZ_REFERENCE_POINT]}
    references = {cv.stamp_ns(m): cv.vector_from_msg(m) for m in msgs[topics.REFERENCE]}
    assert sorted(points_by_stamp) == sorted(references) == stamps
    for s, g in references.items():
        np.testing.assert_allclose(points_by_stamp[s], g * np.linalg.norm(positions[s]), rtol=1e-12)

    trails = msgs[topics.VIZ_KITE_TRAIL]
    assert [cv.stamp_ns(t) for t in trails] == stamps[::5]  # 0.5 s of stamps at 10 Hz
    np.testing.assert_array_equal(cv.path_from_msg(trails[-1])[1], [positions[s] for s in stamps])

    # |r| grows ~2 m/s from 300 m: re-sent whenever it moved > 1 % from where it was last sent
    expected, sent = [], None
    for s in stamps:
        radius = float(np.linalg.norm(positions[s]))
        if sent is None or abs(radius - sent) > 0.01 * sent:
            expected.append(s)
            sent = radius
    scaled = msgs[topics.VIZ_REFERENCE_PATH]
    assert len(expected) >= 2 and [cv.stamp_ns(m) for m in scaled] == expected
    for m in scaled:
        np.testing.assert_allclose(np.linalg.norm(cv.path_from_msg(m)[1], axis=1),
                                   np.linalg.norm(positions[cv.stamp_ns(m)]), rtol=1e-12)
    # the tether's shape at every sample: ground attachment first, the kite (ideal sensors: the
    # measured position) last, one node per element (sim/truth's node_count) in between
    tethers = msgs[topics.SIM_TETHER]
    assert [cv.stamp_ns(m) for m in tethers] == stamps
    nodes = {cv.stamp_ns(m): cv.scalars_from_msg(m)[1]["node_count"] for m in msgs[topics.SIM_TRUTH]}
    for m in tethers:
        s, shape = cv.path_from_msg(m)
        assert len(shape) == nodes[s] + 1
        np.testing.assert_array_equal(shape[0], [0.0, 0.0, 0.0])
        np.testing.assert_array_equal(shape[-1], positions[s])
    assert ros["diagnostics"]["kitetrack/viz"]["worst"] == "OK"

    # the in-process run records the same view from the same FlightView: the same bytes
    mine: dict[str, list] = {}
    for m in read_messages(tmp_path / "inprocess" / "bag"):
        mine.setdefault(topics.relative(m.topic), []).append(m.data)
    theirs: dict[str, list] = {}
    for m in read_messages(tmp_path / "ros" / "bag"):
        theirs.setdefault(topics.relative(m.topic), []).append(m.data)
    for topic in (*topics.VIZ_TOPICS, topics.SIM_TETHER):
        assert mine[topic] == theirs[topic], topic


def test_the_rviz_config_shows_every_view_topic_in_the_ground_frame_with_the_contract_qos():
    """src/kite_sim/kitetrack.rviz: fixed frame ``ground``; one display per viz/* topic and
    the sim's tether (by absolute name), each asking for the QoS the view publishes with (a latched path needs a
    transient-local display, or RViz never shows a curve sent before it subscribed)."""
    import yaml

    from kite_msgs_py import qos
    from kite_sim.nodes.viz_node import RVIZ_CONFIG

    config = yaml.safe_load(RVIZ_CONFIG.read_text())
    manager = config["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == topics.FRAME_GROUND
    shown = {}
    for display in manager["Displays"]:
        if "Topic" in display:
            shown[display["Topic"]["Value"]] = display["Topic"]
    assert sorted(shown) == sorted(topics.absolute(t) for t in (*topics.VIZ_TOPICS, topics.SIM_TETHER))
    for t in (*topics.VIZ_TOPICS, topics.SIM_TETHER):
        spec, asked = qos.qos_spec(t), shown[topics.absolute(t)]
        assert asked["Reliability Policy"].lower().replace(" ", "_") == spec.reliability
        assert asked["Durability Policy"].lower().replace(" ", "_") == spec.durability
        assert asked["Depth"] == spec.depth


def test_the_view_of_a_recorded_flight_equals_the_view_recorded_with_it(tmp_path, capsys):
    """kite-viz --bag: the view computed afterwards from a bag without one is the in-process
    --viz run's view, topic by topic, byte for byte and log time for log time; a namespaced
    (hardware-style) bag gets its view under the same namespace; a bag that already holds a
    view, or holds two kites with none chosen, is refused with one line."""
    from kite_msgs_py.bag import BagWriter, read_messages
    from kite_sim.cli.fly import main as fly
    from kite_sim.nodes.viz_node import main as viz

    opts = ["--transport", "inprocess", "--duration", "12", "--reel-speed", "2", "--turbulence", "1.2",
            "--seed", "4", "--no-plots", "--json"]
    assert fly([*opts, "--out", str(tmp_path / "plain")]) == 0
    assert fly([*opts, "--viz", "--out", str(tmp_path / "viewed")]) == 0
    assert viz(["--bag", str(tmp_path / "plain")]) == 0

    def by_topic(path, prefix="/viz/"):
        out: dict[str, list] = {}
        for m in read_messages(path):
            if m.topic.startswith(prefix):
                out.setdefault(m.topic, []).append((m.log_time_ns, m.data))
        return out

    after, during = by_topic(tmp_path / "plain" / "view"), by_topic(tmp_path / "viewed" / "bag")
    assert sorted(after) == sorted(topics.absolute(t) for t in topics.VIZ_TOPICS)
    assert after == during and len(after[topics.absolute(topics.VIZ_KITE_POSE)]) == 121

    # the same flight as a hardware bag of kite /kite1
    with BagWriter(tmp_path / "kite1", namespace="/kite1", flush_interval_s=None) as bag:
        for m in read_messages(tmp_path / "plain" / "bag"):
            bag.write(topics.relative(m.topic), m.data, m.log_time_ns)
    assert viz(["--bag", str(tmp_path / "kite1")]) == 0
    assert by_topic(tmp_path / "kite1_view", "/kite1/viz/") == {
        t.replace("/viz/", "/kite1/viz/"): v for t, v in during.items()}

    assert viz(["--bag", str(tmp_path / "viewed")]) == 2  # already holds the view
    with BagWriter(tmp_path / "two", flush_interval_s=None) as bag:
        for ns in ("/a", "/b"):
            bag.write(f"{ns}/{topics.POSITION}", cv.cdr_point_stamped(0, (300.0, 0.0, 100.0)), 0,
                      msgtype=topics.TYPES[topics.POSITION])
    capsys.readouterr()
    assert viz(["--bag", str(tmp_path / "two")]) == 2
    assert capsys.readouterr().err.strip() == ("kite-viz: the bag holds several kites (/a, /b); choose one with "
                                               "--namespace")
    # /a has a position but no attitude: nothing to view, said so (exit 1), and the bag made for
    # the view goes (it was left, and refused the next try's --out)
    assert viz(["--bag", str(tmp_path / "two"), "--namespace", "/a", "--out", str(tmp_path / "a_view")]) == 1
    assert capsys.readouterr().err.strip().endswith(f"no set could be viewed (a position and an attitude with the "
                                                    f"same stamp); {tmp_path / 'a_view'} removed")
    assert not (tmp_path / "a_view").exists()
    # the default place of the view of a lone bag file; ROS arguments, and --out alone, refused
    (tmp_path / "loose").mkdir()
    mcap = next((tmp_path / "plain" / "bag").glob("*.mcap"))
    (tmp_path / "loose" / "f.mcap").write_bytes(mcap.read_bytes())
    assert viz(["--bag", str(tmp_path / "loose" / "f.mcap")]) == 0 and (tmp_path / "loose" / "f.mcap_view").is_dir()
    assert viz(["--bag", str(tmp_path / "plain"), "--ros-args", "-p", "viz.trail_period:=0.0"]) == 2
    assert viz(["--out", str(tmp_path / "x")]) == 2 and not (tmp_path / "x").exists()
    (tmp_path / "fake.mcap").write_text("not a bag")
    capsys.readouterr()
    assert viz(["--bag", str(tmp_path / "fake.mcap")]) == 2
    assert capsys.readouterr().err.strip().endswith("is not an MCAP file (no MCAP magic at its start)")


def test_the_rviz_config_for_a_namespaced_kite_shows_its_topics(capsys):
    """A review: the RViz configuration's topics are absolute, so the view of a kite under
    /kite1 (the launch file's default namespace) showed nothing unless edited. `kite-viz
    --rviz-config --namespace /kite1` prints it with every topic under the namespace, the rest
    unchanged; without a namespace it is the file; a name ROS would refuse is one line."""
    import yaml

    from kite_sim.nodes.viz_node import RVIZ_CONFIG, main

    assert main(["--rviz-config"]) == 0
    assert capsys.readouterr().out == RVIZ_CONFIG.read_text()
    assert main(["--rviz-config", "--namespace", "/kite1"]) == 0
    text = capsys.readouterr().out
    config, plain = yaml.safe_load(text), yaml.safe_load(RVIZ_CONFIG.read_text())
    shown = [d["Topic"]["Value"] for d in config["Visualization Manager"]["Displays"] if "Topic" in d]
    assert sorted(shown) == sorted(topics.absolute(t, "/kite1") for t in (*topics.VIZ_TOPICS, topics.SIM_TETHER))
    for display in plain["Visualization Manager"]["Displays"]:  # nothing else changed
        if "Topic" in display:
            display["Topic"]["Value"] = topics.absolute(topics.relative(display["Topic"]["Value"]), "/kite1")
    assert config == plain
    assert "# The topics of the kite under /kite1 (kite-viz --rviz-config --namespace /kite1)." in text
    assert main(["--rviz-config", "--namespace", "kite 1"]) == 2
    assert capsys.readouterr().err.strip() == ("kite-viz: --namespace: 'kite 1' is not a ROS 2 namespace (names of "
                                               "letters, digits and _ joined by /, none starting with a digit)")
