"""kite-record whose own thread falls behind the DDS layer loses nothing its reader can hold.

The DDS threads receive and acknowledge while the recorder's Python thread does something
else (a chunk compressed, a disk that stalls). With a keep-last reader history of 1000 the
samples beyond it were acknowledged and overwritten: gone, and no writer knew. The recorder's
readers keep all now (``Recorder._reader_qos``).
"""

from __future__ import annotations

import argparse
import time

import pytest

pytest.importorskip("rclpy")

import rclpy  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from kite_msgs_py import qos, topics  # noqa: E402
from kite_msgs_py.bag import read_messages  # noqa: E402
from kite_msgs_py.cdr import float64_from_cdr  # noqa: E402
from kite_sim.nodes import NODE_OPTIONS  # noqa: E402
from kite_sim.nodes.recorder import NODE_NAME, Recorder  # noqa: E402
from ros_domains import next_domain  # noqa: E402

pytestmark = pytest.mark.ros

#: three times the old reader history, within Fast DDS's 5000 a keep-all reader holds
N = 3000


def test_a_recorder_that_takes_nothing_for_a_while_records_every_sample_it_was_sent(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    domain = next_domain()
    rec_ctx, pub_ctx = rclpy.Context(), rclpy.Context()
    rclpy.init(context=rec_ctx, domain_id=domain)
    rclpy.init(context=pub_ctx, domain_id=domain)
    try:
        node = rclpy.create_node(NODE_NAME, context=rec_ctx, **NODE_OPTIONS)
        cli = argparse.Namespace(out=str(tmp_path / "bag"), topics=[topics.STEERING], require=None, drain=None,
                                 sim_time=False)
        rec = Recorder(stop=None, cli=cli, node=node)
        driver = rclpy.create_node("pod_driver", context=pub_ctx)
        pub = driver.create_publisher(Float64, topics.STEERING, qos.qos_profile(topics.STEERING))
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 1:
            assert time.monotonic() < deadline, "the recorder's reader was not matched"
            time.sleep(0.05)
        for i in range(N):  # the recorder's thread takes nothing meanwhile
            pub.publish(Float64(data=float(i)))
            if i % 50 == 49:
                time.sleep(0.001)
        assert pub.wait_for_all_acked(Duration(seconds=20)), "the reader did not acknowledge what it was sent"
        executor = SingleThreadedExecutor(context=rec_ctx)
        executor.add_node(node)
        deadline = time.monotonic() + 20
        while rec.counts[topics.STEERING] < N and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        rec.close()
        executor.shutdown()
        values = [float64_from_cdr(m.data) for m in read_messages(tmp_path / "bag")]
        assert len(values) == N and values == [float(i) for i in range(N)], (len(values), values[:1])
    finally:
        rclpy.try_shutdown(context=pub_ctx)
        rclpy.try_shutdown(context=rec_ctx)
