"""kite_sim.pool.process_pool: workers forked from a process that has used rclpy never
garbage-collect an object they inherited (the fork-safety of the experiment scripts)."""

from __future__ import annotations

import gc

from kite_sim.pool import process_pool


def _inherited_state(_):
    """In a worker: how many objects are frozen (inherited, never collected there), and a
    full collection survives."""
    frozen = gc.get_freeze_count()
    gc.collect()
    return frozen


def test_workers_inherit_the_parents_objects_frozen_and_the_parent_is_thawed_after():
    keep = [object() for _ in range(1000)]  # objects the parent has when the pool forks
    assert gc.get_freeze_count() == 0
    with process_pool(2, maxtasksperchild=1) as pool:  # re-forked for every task: frozen each time
        counts = pool.map(_inherited_state, range(4))
        assert gc.get_freeze_count() > len(keep)
    assert all(c > len(keep) for c in counts)
    assert gc.get_freeze_count() == 0
