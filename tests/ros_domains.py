"""The ROS domain of every graph a test starts: one allocator for the whole test process.

Each module had its own formula (pid × 3, 7, 13 plus a stride of 1, 11, 17 or 19, or a
fixed domain per process), and since they all run in the same pytest-xdist worker (the
"ros" group, tests/conftest.py) two of them could hand out one domain within seconds: a
kite-fly run then found another test's kite_controller nodes still being discovered there
and refused to start ("another graph flies in ROS_DOMAIN_ID 31", a fresh clone's suite in
the twenty-second session). Here every call takes the next of the 101 domains 1..101, so a
domain comes round again only after 100 other graphs.

The offset the sequence starts from is drawn at random, not taken from the process id: in
containers that share the host's network (CI runners, ``docker --network host``) the test
processes of two runs of the suite can have the same process ids, and a pid-based offset would
give both the same domains at the same moments. (CI of the thirty-second session stopped on
"another graph shares ROS_DOMAIN_ID 48 (2 node(s) kite_sensors)"; that was no other run but
the graph's own node seen twice, a probe node's participant outliving it:
``kite_msgs_py.rosnode.participant_kept``. The random offset stays, for the containers.)
"""

from __future__ import annotations

import itertools
import random

__all__ = ["next_domain"]

_COUNTER = itertools.count()
_OFFSET = random.SystemRandom().randrange(101)


def next_domain() -> int:
    """A ROS domain no other graph of this test process has had in its last 100 calls."""
    return 1 + (_OFFSET + next(_COUNTER)) % 101
