"""Exact-stamp synchroniser for the measurement set (pure Python, no rclpy).

The five measurement topics of one sample carry the same ``header.stamp``. The
controller must answer every *complete* set exactly once, promptly from the callback
that completes it, so this is exact matching (not message_filters' approximate policy):

* :meth:`StampSynchronizer.add` returns the complete set the moment its last part
  arrives, and never again for that stamp;
* when a set completes, every pending partial set with an older stamp is dropped (it
  can no longer be answered in order) and counted;
* a pending set older than ``horizon_ns`` behind the newest stamp seen is dropped and
  counted, and at most ``max_pending`` stamps are held (oldest dropped first), so memory
  stays bounded when a topic goes silent;
* a repeated (topic, stamp) with the same value is counted as a duplicate and ignored; with
  another value under a pending stamp (two streams meeting at it: a driver restarted a little
  way back) it is counted as a conflict and the pending set starts over from it, the newer
  stream's part winning (parts of the old stream that come after it can still join it; two
  publishers on one topic with different bytes for the same stamps complete no set, which
  the conflicts show); a part arriving for a stamp at or before the last completed one is
  counted as late (or, at that stamp, as a duplicate) and ignored;
* the stream may restart (a bag replayed in a loop, a simulator restarted, a sensor clock
  reset): parts more than ``horizon_ns`` *behind* the last completed stamp are collected
  by stamp as restart candidates (at most ``max_pending``, the one added to longest ago
  dropped first), and when one completes it is returned with ``restart=True`` and the
  synchroniser starts over from it, the newer candidates within the horizon carrying on as
  its pending sets (stray old parts cannot trigger this, nor hold a restart up; one topic
  lagging the others by more than a period does not keep the restarted stream from
  completing);
* stray parts far *ahead* (a garbage stamp, also on several topics at once, as a GNSS time
  glitch on position and velocity) do not block the stream: the horizon is measured from
  the newest stamp the stream reached, a completed set or one that at least two parts agree
  on; a stamp agreed by parts alone moves it at most ``horizon_ns`` ahead (and not before
  the first set completed), so a jump beyond that needs a set completing there; and a
  completing set drops partial sets more than ``horizon_ns`` ahead of it.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from collections.abc import Iterable
from typing import Any

from .topics import MEASUREMENT_TOPICS

__all__ = ["CompleteSet", "SyncCounters", "StampSynchronizer", "pending_capacity"]

#: room for the partial sets of parts stamped at up to this rate [Hz], whatever the set rate
PART_RATE_ROOM_HZ = 1000.0
#: and never more than this many (garbage stamps, one part each, must not fill the memory)
MAX_PENDING_SETS = 100_000


def pending_capacity(horizon_s: float, rate_hz: float) -> int:
    """``max_pending`` for sets at ``rate_hz`` [Hz] kept for ``horizon_s`` [s]: every stamp within
    the horizon and half again (jitter), at least for a part stamped at 1 kHz — a driver that
    publishes one part faster than the others (an IMU's acceleration at 200 Hz beside a 10-Hz
    GNSS position) makes a partial set of each extra stamp, and a capacity from the set rate
    had evicted the very sets the lagging GNSS parts would complete (3 of 50; a review) — and at
    most :data:`MAX_PENDING_SETS`. The horizon bounds them as well."""
    return min(MAX_PENDING_SETS, max(64, math.ceil(1.5 * horizon_s * max(rate_hz, PART_RATE_ROOM_HZ)) + 8))


@dataclasses.dataclass(frozen=True)
class CompleteSet:
    """One complete sample: ``values[topic]`` for every synchronised topic, in topic order."""

    stamp_ns: int
    values: dict[str, Any]
    #: True when this set restarted the stream (its stamp lies more than the horizon before
    #: the previous set's): whoever integrates over sets should start over too
    restart: bool = False


@dataclasses.dataclass
class SyncCounters:
    """Counters for diagnostics [messages or sets, as named]."""

    received: int = 0  #: messages offered to add()
    completed: int = 0  #: complete sets returned
    dropped_sets: int = 0  #: partial sets discarded (overtaken, beyond horizon, over capacity)
    dropped_messages: int = 0  #: messages inside those discarded sets
    duplicates: int = 0  #: repeated (topic, stamp) with the same value, ignored
    conflicts: int = 0  #: repeated (topic, stamp) with another value: the pending set started over from it
    late: int = 0  #: parts for stamps at or before the last completed one, ignored
    restarts: int = 0  #: complete sets far behind the last one that restarted the stream


class StampSynchronizer:
    """Match messages of several topics by identical integer stamp.

    Parameters
    ----------
    topics : iterable of str
        Topics that make up one set (default: the five measurement topics).
    horizon_ns : int or None
        Drop a partial set whose stamp is more than this behind the newest stamp the
        stream reached [ns]; a set completing more than this behind the last one restarts
        the stream. None keeps partial sets until overtaken or over capacity and never
        restarts.
    max_pending : int
        Most partial sets held at once; the oldest is dropped beyond it.
    """

    def __init__(
        self,
        topics: Iterable[str] = MEASUREMENT_TOPICS,
        horizon_ns: int | None = None,
        max_pending: int = 64,
    ) -> None:
        self.topics: tuple[str, ...] = tuple(topics)
        if len(set(self.topics)) != len(self.topics) or not self.topics:
            raise ValueError("topics must be non-empty and unique")
        if max_pending < 1:
            raise ValueError("max_pending must be >= 1")
        self.horizon_ns = horizon_ns
        self.max_pending = max_pending
        self.counters = SyncCounters()
        self._topic_set = frozenset(self.topics)
        # stamp -> {topic: value}; stamps may arrive out of order, so the oldest is found from a
        # heap of the pending stamps (entries of stamps no longer pending are skipped as they
        # come up): a part costs O(log n), not a scan of every pending set (a topic published
        # at 1 kHz beside 10-Hz ones holds hundreds; a review measured 111 µs a part at 4000)
        self._pending: dict[int, dict[str, Any]] = {}
        self._heap: list[int] = []
        self._last_completed: int | None = None
        # newest stamp the stream has reached (a completed set, or two parts of one set)
        self._newest: int | None = None
        # stamp -> parts of the sets seen far behind the last completed one (a restart?)
        self._candidates: dict[int, dict[str, Any]] = {}

    # ---------------------------------------------------------------- queries
    @property
    def last_completed_ns(self) -> int | None:
        """Stamp of the last complete set returned [ns], or None."""
        return self._last_completed

    @property
    def pending(self) -> int:
        """Number of partial sets held."""
        return len(self._pending)

    @property
    def restart_candidates(self) -> int:
        """Number of partial sets held far behind the last completed one (a restart under way,
        or stray old parts)."""
        return len(self._candidates)

    @property
    def parts_held(self) -> int:
        """Parts held in partial sets, restart candidates included: every part offered is in a
        set returned, dropped, a duplicate, late, or held (``counters`` add up with this)."""
        return sum(len(p) for p in self._pending.values()) + sum(len(p) for p in self._candidates.values())

    # ---------------------------------------------------------------- core
    def add(self, topic: str, stamp_ns: int, value: Any) -> CompleteSet | None:
        """Offer one message; return the set it completes, else None.

        Raises ValueError for a topic that is not part of the set (a wiring error, not
        data to count).
        """
        if topic not in self._topic_set:
            raise ValueError(f"{topic!r} is not one of the synchronised topics {self.topics}")
        stamp_ns = int(stamp_ns)
        c = self.counters
        c.received += 1
        last = self._last_completed
        if last is not None and stamp_ns <= last:
            if self.horizon_ns is not None and stamp_ns < last - self.horizon_ns:
                return self._restart_part(topic, stamp_ns, value)
            if stamp_ns == last:
                c.duplicates += 1
            else:
                c.late += 1
            return None
        parts = self._pending.get(stamp_ns)
        if parts is None:
            parts = self._pending[stamp_ns] = {}
            heapq.heappush(self._heap, stamp_ns)
        if topic in parts:
            if parts[topic] == value:  # the same message again (a redelivery, a bag replayed twice)
                c.duplicates += 1
                return None
            # another message with this stamp: two streams meet at it (a driver restarted a
            # little way back, a clock stepped back less than the horizon). The parts of one
            # set must be of one instant, so the set starts over from this part
            c.conflicts += 1
            self._dropped(parts)
            parts = self._pending[stamp_ns] = {}
        parts[topic] = value
        if len(parts) == len(self.topics):
            del self._pending[stamp_ns]
            self._complete(stamp_ns)
            return CompleteSet(stamp_ns, {t: parts[t] for t in self.topics})
        if len(parts) >= 2 and self._advances_by_parts(stamp_ns):
            self._newest = stamp_ns  # two parts agree: a stamp the stream really reached
        self._expire()
        return None

    def _advances_by_parts(self, stamp_ns: int) -> bool:
        """Whether parts agreeing on ``stamp_ns`` move the newest stamp: only forward, from a
        stamp already reached, and by at most the horizon (agreeing garbage, such as one
        glitching clock stamping two topics, would otherwise expire every real set as it
        arrives)."""
        newest = self._newest
        if newest is None or stamp_ns <= newest:
            return False
        return self.horizon_ns is None or stamp_ns - newest <= self.horizon_ns

    def _complete(self, stamp_ns: int) -> None:
        self._last_completed = stamp_ns
        if self._newest is None or stamp_ns > self._newest:
            self._newest = stamp_ns
        self._drop_before(stamp_ns + 1)  # every older partial set (and this stamp's heap entry)
        if self.horizon_ns is not None:  # stray parts far ahead of the stream
            ahead = stamp_ns + self.horizon_ns
            self._drop(lambda s: s > ahead)
            if len(self._heap) > 2 * len(self._pending) + 64:  # their entries would stay for ever (a review)
                self._heap = list(self._pending)
                heapq.heapify(self._heap)
        if self._candidates:  # the stream goes on: no restart
            self._drop(lambda s: True, self._candidates)
        self.counters.completed += 1

    def _restart_part(self, topic: str, stamp_ns: int, value: Any) -> CompleteSet | None:
        """A part far behind the last completed set: collected by stamp, as the stream's own
        parts are; when one such set completes, the stream has restarted there. Nothing is
        late against a candidate (none has completed), so stray old parts hold no restart up:
        beyond ``max_pending`` candidates the one added to longest ago is dropped."""
        c = self.counters
        cands = self._candidates
        parts = cands.pop(stamp_ns, None)  # re-inserted last: the dict's order is the recency
        if parts is None:
            parts = {}
            while len(cands) >= self.max_pending:
                self._dropped(cands.pop(next(iter(cands))))
        cands[stamp_ns] = parts
        if topic in parts:
            c.duplicates += 1
            return None
        parts[topic] = value
        if len(parts) < len(self.topics):
            return None
        del cands[stamp_ns]
        newer = {s: p for s, p in cands.items() if s > stamp_ns}
        for s in newer:
            del cands[s]
        self._drop(lambda s: True)  # everything pending belongs to the old stream
        self._heap.clear()
        self._newest = None
        c.restarts += 1
        self._complete(stamp_ns)  # the candidates older than it are overtaken, and counted
        ahead = stamp_ns + self.horizon_ns
        for s, p in newer.items():  # the restarted stream's next sets, under way
            if s > ahead:
                self._dropped(p)
            else:
                self._pending[s] = p
                heapq.heappush(self._heap, s)
        return CompleteSet(stamp_ns, {t: parts[t] for t in self.topics}, restart=True)

    def _expire(self) -> None:
        if self.horizon_ns is not None and self._newest is not None:
            self._drop_before(self._newest - self.horizon_ns)
        heap, pending = self._heap, self._pending
        while len(pending) > self.max_pending:
            s = heapq.heappop(heap)
            if s in pending:
                self._dropped(pending.pop(s))

    def _drop_before(self, limit: int) -> None:
        """Drop, and count, the pending partial sets stamped before ``limit``, the oldest first."""
        heap, pending = self._heap, self._pending
        while heap and heap[0] < limit:
            s = heapq.heappop(heap)
            if s in pending:
                self._dropped(pending.pop(s))

    def _drop(self, predicate, held: dict[int, dict[str, Any]] | None = None) -> None:
        """Drop, and count, the partial sets of ``held`` (the pending ones by default, or the
        restart candidates) whose stamp satisfies ``predicate``."""
        held = self._pending if held is None else held
        for s in [s for s in held if predicate(s)]:
            self._dropped(held.pop(s))

    def _dropped(self, parts: dict[str, Any]) -> None:
        self.counters.dropped_sets += 1
        self.counters.dropped_messages += len(parts)

    def reset(self) -> None:
        """Forget all pending parts and the last completed stamp (e.g. after the sim
        clock jumps back on a replay restart); counters are kept."""
        self._pending.clear()
        self._heap.clear()
        self._last_completed = None
        self._newest = None
        self._candidates.clear()
