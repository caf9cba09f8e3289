"""A process pool that is safe to fork from a process that has used rclpy.

The experiment scripts fan runs out over ``multiprocessing.Pool`` (fork: the workers start at
once and share the parent's imports). When the parent has had a ROS context — the test suite
runs the scripts in the same process as the node tests — a forked worker inherits Python
objects that hold rclpy/DDS handles whose threads did not survive the fork. If the worker's
garbage collector finalizes one of them, it crashes (a segmentation fault seen once in a
fresh-clone CI run, inside ``FigureEight.__init__`` during a collection), the pool loses
the task, and ``map`` waits forever.

:func:`process_pool` moves every object the parent has at that moment into the collector's
permanent generation (:func:`gc.freeze`, meant for exactly this) for as long as the pool
lives, so no worker, including those re-forked by ``maxtasksperchild``, ever collects an
inherited object. Workers exit through ``os._exit`` and never run the interpreter's teardown.
The parent's own collector ignores the frozen objects until the pool closes; the objects are
thawed then.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator
from multiprocessing import Pool
from multiprocessing.pool import Pool as PoolType

__all__ = ["process_pool"]


@contextlib.contextmanager
def process_pool(processes: int | None = None, **kwargs) -> Iterator[PoolType]:
    """``multiprocessing.Pool(processes, **kwargs)`` with the parent's objects frozen for the
    pool's lifetime (see the module docstring); terminated on exit, as ``with Pool(...)``
    does."""
    gc.collect()
    gc.freeze()
    try:
        with Pool(processes, **kwargs) as pool:
            yield pool
    finally:
        gc.unfreeze()
