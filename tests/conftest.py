"""Test-session housekeeping shared by every test module."""

from __future__ import annotations

import os

import pytest

from kite_msgs_py.entry import missing_ros_module
from kite_msgs_py.shm import remove_stale_fastdds_shm

#: Set by scripts/check_python312.sh, which runs the suite on a Python for which no ROS 2 is
#: installed here (3.12, Ubuntu 24.04's): a test that fails only because it imports ROS 2 is
#: reported as skipped, "needs ROS 2", and every other failure stays a failure. Without it
#: (make test, CI: ROS 2 is there) nothing is skipped.
WITHOUT_ROS = os.environ.get("KITETRACK_TESTS_WITHOUT_ROS") == "1"


def pytest_configure(config):
    try:
        import rclpy
    except ImportError as exc:
        if WITHOUT_ROS:
            return
        # several modules importorskip rclpy: without this a broken ROS 2 would skip them and
        # the suite would pass
        raise pytest.UsageError(f"the suite needs ROS 2 and rclpy does not import ({exc}); "
                                f"KITETRACK_TESTS_WITHOUT_ROS=1 runs what needs none") from None
    if WITHOUT_ROS:
        raise pytest.UsageError(f"KITETRACK_TESTS_WITHOUT_ROS=1 is for a Python without ROS 2, "
                                f"but rclpy imports (from {rclpy.__file__})")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    report = yield
    if WITHOUT_ROS and report.failed and call.excinfo is not None:
        module = missing_ros_module(call.excinfo.value)
        if module is not None:
            report.outcome = "skipped"
            report.longrepr = (str(item.path), item.location[1] or 0, f"Skipped: needs ROS 2 ({module})")
    return report


@pytest.fixture(autouse=True)
def _clean_fastdds_shm(request):
    """Before every test that starts ROS processes: no stale Fast DDS ports from earlier ones
    (the recorder tests SIGKILL a process on purpose; see kite_msgs_py.shm)."""
    if request.node.get_closest_marker("ros") is not None:
        remove_stale_fastdds_shm()
    yield


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (`make test` runs two workers) every test that starts ROS
    processes goes to the same worker, one after another, as without xdist: two graphs at
    once would share the Fast DDS shared-memory directory that `_clean_fastdds_shm` tidies,
    and their lockstep and wall-clock phases would compete for the two cores. The ROS-free
    tests run beside them on the other worker."""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        if item.get_closest_marker("ros") is not None:
            item.add_marker(pytest.mark.xdist_group("ros"))
