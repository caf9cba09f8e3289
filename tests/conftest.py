"""Test-session housekeeping shared by every test module."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

_SHM = Path("/dev/shm")


def _mapped_shm_files() -> set[str]:
    """Names of /dev/shm files some live process has mapped or open."""
    used: set[str] = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for line in (proc / "maps").read_text().splitlines():
                if "/dev/shm/" in line:
                    used.add(line.rsplit("/", 1)[-1].split()[0])
            for fd in (proc / "fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("/dev/shm/"):
                    used.add(target.rsplit("/", 1)[-1])
        except OSError:  # the process ended meanwhile, or is not ours to read
            continue
    return used


def remove_stale_fastdds_shm() -> int:
    """Delete Fast DDS shared-memory files (segments, ports, their locks) that no live process
    uses. A ROS process killed with SIGKILL — as the recorder tests do on purpose — leaves its
    port files behind; a later participant in the same domain can then open the dead port and
    lose the messages sent to it (seen as a node that never receives /clock or a measurement
    set). Returns how many files were removed."""
    if not _SHM.is_dir():
        return 0
    used = _mapped_shm_files()
    removed = 0
    for f in _SHM.iterdir():
        name = f.name
        if not (name.startswith("fastrtps_") or name.startswith("sem.fastrtps_")) or name in used:
            continue
        base = name[4:] if name.startswith("sem.") else name
        if base.split("_mutex")[0] in used or base.removesuffix("_el") in used:
            continue
        try:
            f.unlink()
            removed += 1
        except OSError:
            pass
    return removed


@pytest.fixture(autouse=True)
def _clean_fastdds_shm(request):
    """Before every test that starts ROS processes: no stale Fast DDS ports from earlier ones."""
    if request.node.get_closest_marker("ros") is not None:
        remove_stale_fastdds_shm()
    yield
