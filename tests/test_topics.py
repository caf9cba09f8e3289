"""The contract's topic table: names, types, QoS, and that the pure modules stay ROS-free."""

import importlib
import subprocess
import sys

import pytest

from kite_msgs_py import qos, topics


def test_names_are_relative_except_ros_wide_ones():
    for t in topics.ALL_TOPICS:
        if t in (topics.DIAGNOSTICS, topics.CLOCK):
            assert t.startswith("/")
        else:
            assert not t.startswith("/") and not t.endswith("/"), t


def test_names_unique_and_typed():
    assert len(set(topics.ALL_TOPICS)) == len(topics.ALL_TOPICS) == 17
    assert not set(topics.VIZ_TOPICS) & set(topics.ALL_TOPICS) and len(set(topics.VIZ_TOPICS)) == 5
    for t in (*topics.ALL_TOPICS, *topics.VIZ_TOPICS):
        pkg, ns, name = topics.message_type(t).split("/")
        assert ns == "msg"
        # every type is importable from the installed interfaces
        assert hasattr(importlib.import_module(f"{pkg}.msg"), name)


def test_measurement_topics_match_the_contract_table():
    assert topics.MEASUREMENT_TOPICS == (
        "kite/position",
        "kite/velocity",
        "kite/acceleration",
        "kite/apparent_wind",
        "kite/attitude",
    )
    assert [topics.TYPES[t] for t in topics.MEASUREMENT_TOPICS] == [
        "geometry_msgs/msg/PointStamped",
        "geometry_msgs/msg/Vector3Stamped",
        "geometry_msgs/msg/Vector3Stamped",
        "geometry_msgs/msg/Vector3Stamped",
        "geometry_msgs/msg/QuaternionStamped",
    ]
    assert topics.TYPES["kite/steering"] == "std_msgs/msg/Float64"
    assert topics.TYPES["kite/controller/reference"] == "geometry_msgs/msg/PointStamped"
    assert topics.FRAME_GROUND == "ground"


def test_absolute_and_relative():
    assert topics.absolute(topics.POSITION) == "/kite/position"
    assert topics.absolute(topics.POSITION, "/kite1/") == "/kite1/kite/position"
    assert topics.absolute(topics.CLOCK, "kite1") == "/clock"
    for t in topics.ALL_TOPICS:
        assert topics.relative(topics.absolute(t, "ns")[len("/ns"):] if not t.startswith("/") else t) == t
        assert topics.relative(topics.absolute(t, "a/b"), "a/b") == t
    assert topics.message_type("/wind") == "geometry_msgs/msg/Vector3Stamped"
    assert topics.message_type("/viz/kite_trail") == "nav_msgs/msg/Path"
    assert topics.split_namespace("/kite1/viz/markers") == ("/kite1", topics.VIZ_MARKERS)
    with pytest.raises(KeyError):
        topics.message_type("kite/nope")
    with pytest.raises(ValueError):
        topics.relative("/other/kite/position", "kite1")


def test_bag_topic_lists():
    # issue 4's bag list, absolute
    assert [topics.absolute(t) for t in topics.BAG_TOPICS[:8]] == [
        "/kite/position",
        "/kite/velocity",
        "/kite/acceleration",
        "/kite/apparent_wind",
        "/kite/attitude",
        "/kite/steering",
        "/kite/controller/reference",
        "/wind",
    ]
    assert set(topics.BAG_TOPICS) <= set(topics.RECORDED_TOPICS) <= set(topics.ALL_TOPICS)
    assert topics.CLOCK not in topics.RECORDED_TOPICS


def test_named_scalars():
    names = topics.weight_names()
    assert len(names) == 66 and names[0] == "cx_0" and names[22] == "cy_0" and names[-1] == "cz_21"
    from kite_controller import make_controller

    assert make_controller("adaptive").estimator.weights.shape == (3, topics.WEIGHT_COUNT)  # the default networks' size
    assert len(set(topics.TRACKING_NAMES)) == len(topics.TRACKING_NAMES)
    assert topics.TRACKING_NAMES[:2] == ("tracking_error", "modified_tracking_error")


def test_qos_for_every_topic():
    latched = {topics.REFERENCE_PATH, topics.VIZ_REFERENCE_PATH}
    for t in (*topics.ALL_TOPICS, *topics.VIZ_TOPICS):
        spec = qos.qos_spec(t)
        assert spec.reliability == "reliable"
        assert spec.durability == ("transient_local" if t in latched else "volatile"), t
    for t in latched:  # a viewer that starts late gets the one curve being flown, no older one
        assert qos.qos_spec(t).depth == 1
    for t in (*topics.MEASUREMENT_TOPICS, *topics.COMMAND_TOPICS):
        assert qos.qos_spec(t).depth == 1000  # a lagging recorder must lose nothing
    assert qos.qos_spec(topics.CLOCK).depth == 1
    profile = qos.qos_profile(topics.POSITION)
    from rclpy.qos import ReliabilityPolicy

    assert profile.depth == 1000 and profile.reliability == ReliabilityPolicy.RELIABLE


def test_pure_modules_do_not_import_rclpy():
    code = (
        "import sys, kite_msgs_py, kite_msgs_py.topics, kite_msgs_py.sync, kite_msgs_py.qos, "
        "kite_msgs_py.bag\n"
        "bad = [m for m in ('rclpy', 'geometry_msgs', 'std_msgs') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_split_namespace_finds_the_contract_name_under_any_namespace():
    assert topics.split_namespace("/kite1/kite/position") == ("/kite1", "kite/position")
    assert topics.split_namespace("/a/b/kite/controller/reference") == ("/a/b", "kite/controller/reference")
    assert topics.split_namespace("/kite/apparent_wind") == ("", "kite/apparent_wind")  # not ".../wind"
    assert topics.split_namespace("/kite1/wind") == ("/kite1", "wind")
    # the adapter's INS inputs too: nav/wind is not another kite's wind under /kite1/nav (a review)
    assert topics.split_namespace("/kite1/nav/wind") == ("/kite1", "nav/wind")
    assert topics.split_namespace("/nav/odometry") == ("", "nav/odometry")
    assert topics.split_namespace("/diagnostics") == ("", "/diagnostics")
    assert topics.split_namespace("/foo/bar") == ("", "foo/bar")


def test_namespaced_bag_keeps_contract_qos_and_replay_selects_by_contract_name(tmp_path):
    from kite_msgs_py import conversions as cv
    from kite_msgs_py.bag import BagWriter, read_messages, recover
    from kite_sim.replay import load_messages

    with BagWriter(tmp_path / "ns", namespace="/kite1") as w:
        for k in range(5):
            w.write(topics.POSITION, cv.cdr_point_stamped(k * 100_000_000, (1.0, 2.0, 3.0)), k * 100_000_000)
            w.write(topics.STEERING, cv.cdr_float64(0.01 * k), k * 100_000_000)
    picked = load_messages(tmp_path / "ns", ("kite/position",))
    assert [m.topic for m in picked] == ["/kite1/kite/position"] * 5
    assert len(load_messages(tmp_path / "ns", ("/kite1/kite/steering",))) == 5
    # a bag rewritten from its messages (recover) keeps the contract QoS of namespaced topics
    assert recover(tmp_path / "ns", tmp_path / "rec") == 10
    meta = (tmp_path / "rec" / "metadata.yaml").read_text()
    assert "depth: 1000" in meta and "depth: 10\n" not in meta
    assert len(list(read_messages(tmp_path / "rec"))) == 10
