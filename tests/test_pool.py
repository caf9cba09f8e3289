"""kite_sim.pool.process_pool: workers forked from a process that has used rclpy never
garbage-collect an object they inherited, and a worker that dies ends ``map`` with an
error instead of a hang (the fork-safety of the experiment scripts)."""

from __future__ import annotations

import gc
import os
import signal
import time
from concurrent.futures.process import BrokenProcessPool

import pytest

from kite_sim.pool import process_pool


def _inherited_state(_):
    """In a worker: how many objects are frozen (inherited, never collected there); a full
    collection survives."""
    frozen = gc.get_freeze_count()
    gc.collect()
    return frozen


def _square_or_crash(k):
    if k == 3:
        os.kill(os.getpid(), signal.SIGKILL)  # dies as the worker that collected an inherited rclpy object did
    return k * k


@pytest.mark.parametrize("maxtasksperchild", [None, 1])
def test_workers_inherit_the_parents_objects_frozen_and_the_parent_is_thawed_after(maxtasksperchild):
    keep = [object() for _ in range(1000)]  # objects the parent has when the pool forks
    # 0, but Python 3.12 starts with a few hundred objects frozen (375 on 3.12.1; 0 on 3.11 and
    # 3.13), until a gc.unfreeze(): this test's first run in a process on 3.12 had failed here
    before = gc.get_freeze_count()
    with process_pool(2, maxtasksperchild=maxtasksperchild) as pool:  # 1: re-forked for every task
        counts = pool.map(_inherited_state, range(4))
        assert gc.get_freeze_count() > before + len(keep)
        assert pool.map(abs, [-3, 2, -1]) == [3, 2, 1]  # results in order, as Pool.map
    assert all(c > len(keep) for c in counts)
    assert gc.get_freeze_count() == 0


@pytest.mark.parametrize("maxtasksperchild", [None, 1])
def test_a_worker_that_dies_ends_map_with_an_error_not_a_hang(maxtasksperchild):
    """With maxtasksperchild too (a review: that multiprocessing.Pool waited for ever)."""
    t0 = time.monotonic()
    with pytest.raises(BrokenProcessPool):
        with process_pool(2, maxtasksperchild=maxtasksperchild) as pool:
            pool.map(_square_or_crash, range(6))
    assert time.monotonic() - t0 < 30.0 and gc.get_freeze_count() == 0
