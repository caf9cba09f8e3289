"""Test-session housekeeping shared by every test module."""

from __future__ import annotations

import pytest

from kite_msgs_py.shm import remove_stale_fastdds_shm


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
