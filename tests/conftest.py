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
