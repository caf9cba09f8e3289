"""Stale Fast DDS shared-memory files (pure Python, Linux /dev/shm, no rclpy).

A ROS 2 process killed with SIGKILL leaves its Fast DDS segment and port files in /dev/shm.
A later participant in the same domain may open such a dead port, and messages sent to it
are lost: a node then never receives ``/clock`` or a measurement set, and a lockstep graph
stalls until its timeouts. :func:`remove_stale_fastdds_shm` deletes the files that no live
process maps or holds open; ``kite-fly`` calls it before starting the graph and the test
suite before every ROS test.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["remove_stale_fastdds_shm", "remove_unused"]

SHM_DIR = Path("/dev/shm")


def _shm_files_in_use(shm_dir: Path = SHM_DIR) -> set[str]:
    """Names of files in ``shm_dir`` mapped or open in a process we may inspect."""
    prefix = str(shm_dir.resolve()) + "/"
    used: set[str] = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for line in (proc / "maps").read_text().splitlines():
                where = line.find(prefix)
                if where >= 0:
                    used.add(line[where + len(prefix):].split()[0])
            for fd in (proc / "fd").iterdir():
                target = os.readlink(fd)
                if target.startswith(prefix):
                    used.add(target[len(prefix):])
        except OSError:  # ended meanwhile, or another user's: its files are not ours to judge
            continue
    return used


def remove_stale_fastdds_shm(shm_dir: Path = SHM_DIR) -> int:
    """Delete this user's Fast DDS files (``fastrtps_*`` segments and ports, their ``_el``
    and ``sem.*_mutex`` companions) that no live process uses; returns how many. Files of
    other users are never touched (their processes' maps cannot be read)."""
    if not shm_dir.is_dir():
        return 0
    used = _shm_files_in_use(shm_dir)
    stale = []
    for f in shm_dir.iterdir():
        name = f.name
        if not (name.startswith("fastrtps_") or name.startswith("sem.fastrtps_")) or name in used:
            continue
        base = name[4:] if name.startswith("sem.") else name
        if base.split("_mutex")[0] in used or base.removesuffix("_el") in used:
            continue
        stale.append(f)
    return _unlink_own(stale)


def remove_unused(names, shm_dir: Path = SHM_DIR) -> int:
    """Delete those of ``names`` (file names in ``shm_dir``) that are this user's and that no
    live process maps or holds open; returns how many. For what a killed process group left
    behind, e.g. the named semaphores (``sem.mp-*``) of Python multiprocessing, which its
    resource tracker unlinks at exit unless it is killed with the rest."""
    wanted = set(names)
    if not wanted or not shm_dir.is_dir():
        return 0
    return _unlink_own(shm_dir / name for name in wanted - _shm_files_in_use(shm_dir))


def _unlink_own(paths) -> int:
    """Delete those of ``paths`` this user owns; how many (one gone meanwhile is skipped)."""
    uid = os.getuid()
    removed = 0
    for f in paths:
        try:
            if f.stat().st_uid != uid:
                continue
            f.unlink()
            removed += 1
        except OSError:
            pass
    return removed
