"""What every benchmark's JSON says about the machine it ran on."""

from __future__ import annotations

import os
import platform


def machine() -> dict:
    return {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count()}
