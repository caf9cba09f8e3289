"""The ROS domain of every graph a test starts: one allocator for the whole test process.

Each module had its own formula (pid × 3, 7, 13 plus a stride of 1, 11, 17 or 19, or a
fixed domain per process), and since they all run in the same pytest-xdist worker (the
"ros" group, tests/conftest.py) two of them could hand out one domain within seconds: a
kite-fly run then found another test's kite_controller nodes still being discovered there
and refused to start ("another graph flies in ROS_DOMAIN_ID 31", a fresh clone's suite in
the twenty-second session). Here every call takes the next of the 101 domains 1..101, from
an offset of this process's pid, so a domain comes round again only after 100 other graphs.
"""

from __future__ import annotations

import itertools
import os

__all__ = ["next_domain"]

_COUNTER = itertools.count()


def next_domain() -> int:
    """A ROS domain no other graph of this test process has had in its last 100 calls."""
    return 1 + (os.getpid() * 13 + next(_COUNTER)) % 101
