"""Stale shared-memory files are removed; files in use and foreign files are kept."""

from __future__ import annotations

import mmap

from kite_msgs_py.shm import remove_stale_fastdds_shm, remove_unused


def test_only_unused_fastdds_files_are_removed(tmp_path):
    stale = [tmp_path / n for n in ("fastrtps_port7411", "fastrtps_port7411_el", "sem.fastrtps_port7411_mutex",
                                   "fastrtps_0123456789abcdef")]
    other = tmp_path / "sem.mp-abc"  # Python multiprocessing: not Fast DDS
    live = tmp_path / "fastrtps_port7413"
    for f in (*stale, other, live):
        f.write_bytes(b"\0" * 4096)
    with open(live, "r+b") as fh, mmap.mmap(fh.fileno(), 4096):  # mapped by this live process
        assert remove_stale_fastdds_shm(tmp_path) == len(stale)
        assert live.exists() and other.exists()
    assert not any(f.exists() for f in stale)


def test_remove_unused_deletes_only_the_named_files_no_process_uses(tmp_path):
    """What a SIGKILLed process group left (a multiprocessing semaphore its resource tracker
    never unlinked) goes; a named file still mapped, and a file not named, stay."""
    left = tmp_path / "sem.mp-left"
    live = tmp_path / "sem.mp-live"
    unnamed = tmp_path / "sem.mp-other"
    for f in (left, live, unnamed):
        f.write_bytes(b"\0" * 4096)
    with open(live, "r+b") as fh, mmap.mmap(fh.fileno(), 4096):
        assert remove_unused([left.name, live.name, "sem.mp-gone"], tmp_path) == 1
    assert not left.exists() and live.exists() and unnamed.exists()
