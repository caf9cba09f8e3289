"""A process pool that is safe to fork from a process that has used rclpy, and that fails
instead of hanging when a worker dies.

The experiment scripts fan runs out over forked worker processes (the workers start at once
and share the parent's imports). When the parent has had a ROS context — the test suite
runs the scripts in the same process as the node tests — a forked worker inherits Python
objects that hold rclpy/DDS handles whose threads did not survive the fork. If the worker's
garbage collector finalizes one of them, it crashes (a segmentation fault in a fresh-clone CI
run, inside ``FigureEight.__init__`` during a collection), and a ``multiprocessing.Pool``
then waits for the lost task for ever.

:func:`process_pool` therefore

* moves every object the parent has into the collector's permanent generation
  (:func:`gc.freeze`, meant for exactly this) for as long as the pool lives, so no worker
  ever collects an inherited object (workers leave through ``os._exit``, without the
  interpreter's teardown); the objects are thawed when the pool closes;
* runs the tasks on a :class:`concurrent.futures.ProcessPoolExecutor` over ``fork``, whose
  ``map`` raises :class:`~concurrent.futures.process.BrokenProcessPool` when a worker dies,
  so a crash ends the script with an error instead of a hang. With ``maxtasksperchild``
  (which that executor cannot combine with ``fork``) the tasks go in batches of ``processes ×
  maxtasksperchild``, each on a fresh executor, so every worker is re-forked after about that
  many tasks and a dead worker still ends ``map`` with the error (a ``multiprocessing.Pool``
  here had waited for ever for a killed worker's task; a review).
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any

__all__ = ["process_pool"]


def _fork_executor(processes: int | None) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("fork"))


class _RecyclingPool:
    """``Pool.map`` over batches of ``processes × maxtasksperchild`` tasks, each batch on a
    fresh fork ProcessPoolExecutor: a worker lives for at most one batch (``maxtasksperchild``
    tasks on average, up to the batch), each batch waits for its slowest task, and a worker that
    dies raises BrokenProcessPool, as without the option."""

    def __init__(self, processes: int | None, maxtasksperchild: int) -> None:
        import os

        if processes is not None and processes < 1:  # (as Pool(0) and ProcessPoolExecutor(0) refuse it)
            raise ValueError(f"processes = {processes!r} is out of range: must be >= 1")
        self.processes = processes or os.cpu_count() or 1
        self.batch = self.processes * maxtasksperchild

    def map(self, fn: Callable[[Any], Any], iterable: Iterable[Any], chunksize: int = 1) -> list:
        items = list(iterable)
        out: list = []
        for start in range(0, len(items), self.batch):
            executor = _fork_executor(self.processes)
            try:
                out += _ExecutorPool(executor).map(fn, items[start:start + self.batch], chunksize=chunksize)
            finally:
                executor.shutdown(wait=True, cancel_futures=True)
        return out


class _ExecutorPool:
    """``Pool.map`` on a ProcessPoolExecutor: the results as a list, in order."""

    def __init__(self, executor: ProcessPoolExecutor) -> None:
        self.executor = executor

    def map(self, fn: Callable[[Any], Any], iterable: Iterable[Any], chunksize: int = 1) -> list:
        return list(self.executor.map(fn, iterable, chunksize=chunksize))


@contextlib.contextmanager
def process_pool(processes: int | None = None, maxtasksperchild: int | None = None) -> Iterator[Any]:
    """A pool of ``processes`` forked workers with ``map(fn, iterable, chunksize=1)``, the
    parent's objects frozen for its lifetime (see the module docstring). On exit the workers
    are stopped, as ``with Pool(...)`` does."""
    gc.collect()
    gc.freeze()
    try:
        if maxtasksperchild is not None:
            if not (isinstance(maxtasksperchild, int) and maxtasksperchild >= 1):
                raise ValueError(f"maxtasksperchild = {maxtasksperchild!r} is out of range: must be an integer >= 1")
            yield _RecyclingPool(processes, maxtasksperchild)
        else:
            executor = _fork_executor(processes)
            try:
                yield _ExecutorPool(executor)
            finally:
                executor.shutdown(wait=True, cancel_futures=True)
    finally:
        gc.unfreeze()
