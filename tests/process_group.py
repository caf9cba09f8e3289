"""Stopping a node process started by a test (each in a session of its own: its group)."""

from __future__ import annotations

import os
import signal
import subprocess


def stop_group(proc: subprocess.Popen, sig: int = signal.SIGTERM, grace_s: float = 10.0) -> int | None:
    """Signal ``proc``'s process group, wait up to ``grace_s``, then kill the group; returns the
    exit code (None if it outlived even that)."""
    for s, wait in ((sig, grace_s), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, s)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            return proc.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            continue
    return proc.poll()
