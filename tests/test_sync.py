"""Exact-stamp synchroniser: exact counts under shuffled arrival, drops and duplicates."""

import random

import pytest

from kite_msgs_py.sync import StampSynchronizer
from kite_msgs_py.topics import MEASUREMENT_TOPICS

DT = 100_000_000  # 10 Hz [ns]


def parts(stamp):
    return [(t, stamp, (t, stamp)) for t in MEASUREMENT_TOPICS]


def test_in_order_every_set_once_when_last_part_arrives():
    s = StampSynchronizer()
    for k in range(50):
        got = [s.add(*p) for p in parts(k * DT)]
        assert got[:-1] == [None] * 4  # nothing before the last part
        assert got[-1].stamp_ns == k * DT
        assert list(got[-1].values) == list(MEASUREMENT_TOPICS)
        assert got[-1].values["kite/attitude"] == ("kite/attitude", k * DT)
    c = s.counters
    assert (c.received, c.completed, c.dropped_sets, c.duplicates, c.late) == (250, 50, 0, 0, 0)
    assert s.pending == 0


def test_shuffled_within_a_window_of_sets():
    # Parts of sets k and k+1 interleave arbitrarily, but set k completes before k+1's
    # last part: nothing may be lost.
    rng = random.Random(7)
    s = StampSynchronizer()
    out = []
    n = 200
    for k in range(0, n, 2):
        a, b = parts(k * DT), parts((k + 1) * DT)
        last_b = b.pop()
        mixed = a + b
        rng.shuffle(mixed)
        # ensure set k is complete before set k+1 can complete
        for p in mixed + [last_b]:
            r = s.add(*p)
            if r:
                out.append(r.stamp_ns)
    assert out == [k * DT for k in range(n)]
    assert s.counters.completed == n and s.counters.dropped_sets == 0


def test_fully_shuffled_counts_are_exact():
    # Arbitrary order: a set is returned iff it completes before any newer set completes.
    rng = random.Random(3)
    msgs = [p for k in range(100) for p in parts(k * DT)]
    rng.shuffle(msgs)
    s = StampSynchronizer(max_pending=1000)
    got = [r.stamp_ns for r in (s.add(*p) for p in msgs) if r]
    # reference model
    seen, done, last = {}, [], -1
    for t, st, _ in msgs:
        if st <= last:
            continue
        seen.setdefault(st, set()).add(t)
        if len(seen[st]) == 5:
            done.append(st)
            last = st
            seen = {k: v for k, v in seen.items() if k > st}
    assert got == done and got == sorted(got)
    c = s.counters
    assert c.completed == len(done)
    assert c.received == 500
    assert c.completed * 5 + c.dropped_messages + c.late + c.duplicates + sum(
        len(v) for v in seen.values()) == 500
    assert c.duplicates == 0


def test_overtaken_partial_sets_are_dropped_and_late_parts_counted():
    s = StampSynchronizer()
    for t, st, v in parts(0)[:3]:  # set 0 incomplete (3 of 5)
        s.add(t, st, v)
    for t, st, v in parts(DT)[:2]:  # set 1 incomplete (2 of 5)
        s.add(t, st, v)
    results = [s.add(*p) for p in parts(2 * DT)]
    assert results[-1].stamp_ns == 2 * DT
    assert s.counters.dropped_sets == 2 and s.counters.dropped_messages == 5
    assert s.pending == 0
    # the missing parts of set 0 arrive late: ignored, counted, never completed
    for p in parts(0)[3:]:
        assert s.add(*p) is None
    assert s.counters.late == 2 and s.counters.completed == 1


def test_duplicates_and_conflicts():
    """The same message again is a duplicate, ignored; another value under a pending (topic,
    stamp) is a conflict: two streams meet at that stamp, and the set starts over from the new
    part (it was "first value wins", which made a set of two instants' parts; a review)."""
    s = StampSynchronizer()
    first = parts(DT)
    s.add(*first[0])
    s.add(*first[1])
    assert s.add(*first[0]) is None  # the same message again
    assert s.add(first[0][0], DT, "again") is None  # another message with this stamp
    assert s.pending == 1
    for p in first[1:]:
        r = s.add(*p)
    assert r.values[first[0][0]] == "again" and r.values[first[1][0]] == first[1][2]
    assert s.add(*first[2]) is None  # after completion
    c = s.counters
    assert (c.duplicates, c.conflicts, c.dropped_sets, c.dropped_messages, c.completed) == (2, 1, 1, 2, 1)


def test_horizon_and_capacity_bound_memory():
    s = StampSynchronizer(horizon_ns=3 * DT)
    feed(s, [0])
    for k in range(1, 11):  # then attitude never arrives
        for p in parts(k * DT)[:4]:
            s.add(*p)
    # sets older than newest - horizon are gone: stamps 7..10 remain (10 - 3 = 7)
    assert s.pending == 4
    assert s.counters.dropped_sets == 6 and s.counters.dropped_messages == 24
    s = StampSynchronizer(max_pending=5)
    for k in range(1000):
        s.add(MEASUREMENT_TOPICS[0], k * DT, None)
    assert s.pending == 5 and s.counters.dropped_sets == 995


def test_unknown_topic_and_reset():
    s = StampSynchronizer()
    with pytest.raises(ValueError):
        s.add("kite/steering", 0, 0.0)
    for p in parts(5 * DT):
        s.add(*p)
    s.reset()
    assert s.last_completed_ns is None
    assert [s.add(*p) for p in parts(0)][-1].stamp_ns == 0  # replay restart from t = 0
    with pytest.raises(ValueError):
        StampSynchronizer(topics=("a", "a"))


def feed(s, stamps):
    """Offer every part of each stamp in order; the stamps of the sets returned."""
    out = []
    for stamp in stamps:
        for p in parts(stamp):
            done = s.add(*p)
            if done is not None:
                out.append((done.stamp_ns, done.restart))
    return out


def test_stream_restart_is_followed_once_its_first_set_completes():
    # a bag replayed in a loop: stamps 0..99 twice; the first set of the second pass is
    # more than the horizon behind the last one, so it restarts the stream
    s = StampSynchronizer(horizon_ns=5 * DT)
    out = feed(s, [k * DT for k in range(100)] * 2)
    assert len(out) == 200
    assert [r for _, r in out].count(True) == 1 and out[100] == (0, True)
    assert [st for st, _ in out[100:]] == [k * DT for k in range(100)]
    assert s.counters.restarts == 1 and s.counters.late == 0


def test_stray_old_part_neither_restarts_nor_blocks():
    s = StampSynchronizer(horizon_ns=5 * DT)
    feed(s, [k * DT for k in range(50)])
    assert s.add("kite/position", 0, "stray") is None  # far behind: only a restart candidate
    out = feed(s, [k * DT for k in range(50, 100)])
    assert [r for _, r in out] == [False] * 50 and s.counters.restarts == 0
    # a part between the horizon and the last set is plainly late
    assert s.add("kite/position", 97 * DT, "late") is None and s.counters.late == 1


def test_stray_part_far_ahead_does_not_block_the_stream():
    s = StampSynchronizer(horizon_ns=5 * DT)
    feed(s, [k * DT for k in range(10)])
    assert s.add("kite/position", 2**31 * 10**9, "garbage") is None
    out = feed(s, [k * DT for k in range(10, 1010)])
    assert len(out) == 1000  # every later set is answered
    assert s.pending == 0  # the stray part was dropped by the first set completing after it
    assert s.counters.dropped_sets == 1 and s.counters.dropped_messages == 1
    # and a stray part only a little ahead (inside the horizon) costs nothing either
    s.add("kite/position", 1012 * DT, "early")
    assert len(feed(s, [k * DT for k in range(1010, 1020)])) == 10


@pytest.mark.parametrize("ahead_ns", [2 * 10**9, 10**11, 10**18])
def test_parts_agreeing_on_a_stamp_far_ahead_do_not_block_the_stream(ahead_ns):
    """Position and velocity of one set stamped far ahead (one glitching clock): the parts
    agree, but a stamp beyond the horizon is reached only by a set completing there, so every
    real set after the glitch is answered and the glitch is dropped by the first of them."""
    s = StampSynchronizer(horizon_ns=5 * DT)
    feed(s, [k * DT for k in range(40)])
    glitch = 40 * DT + ahead_ns
    assert s.add("kite/position", glitch, "glitch") is None and s.add("kite/velocity", glitch, "glitch") is None
    out = feed(s, [k * DT for k in range(40, 70)])
    assert out == [(k * DT, False) for k in range(40, 70)]
    c = s.counters
    assert (c.completed, c.dropped_sets, c.dropped_messages, c.restarts) == (70, 1, 2, 0) and s.pending == 0


def test_parts_alone_advance_the_horizon_step_by_step_not_by_a_jump():
    """With a topic silent, agreeing parts move the newest stamp forward one sample at a time
    (old partial sets expire), but not past the horizon in one step, and not before a set
    has completed."""
    s = StampSynchronizer(horizon_ns=3 * DT)
    for p in parts(0)[:2]:
        s.add(*p)
    for p in parts(100 * DT)[:2]:  # nothing completed yet: no newest stamp to expire from
        s.add(*p)
    assert s.pending == 2
    s = StampSynchronizer(horizon_ns=3 * DT)
    feed(s, [0])
    for p in parts(10 * DT)[:2]:  # a jump of 10 samples: not taken from parts alone
        s.add(*p)
    for k in range(1, 4):
        for p in parts(k * DT)[:2]:
            s.add(*p)
    assert s.pending == 4 and s.counters.dropped_sets == 0  # newest 3: nothing older than 0 to expire
    for k in range(4, 7):  # one sample at a time the newest stamp moves to 6: 1 and 2 expire (< 6 - 3)
        for p in parts(k * DT)[:2]:
            s.add(*p)
    assert sorted(s._pending) == [k * DT for k in (3, 4, 5, 6, 10)] and s.counters.dropped_sets == 2
    assert [st for st, _ in feed(s, [7 * DT])] == [7 * DT]  # completes; 3..6 overtaken, 10 within the horizon
    assert sorted(s._pending) == [10 * DT]


def lagging(stamps, lag_sets, topic="kite/position"):
    """The parts of each stamp in arrival order when ``topic`` arrives ``lag_sets`` sets after
    the others (a driver with more latency than the rest)."""
    out = []
    for k, stamp in enumerate(stamps):
        out += [p for p in parts(stamp) if p[0] != topic]
        if k >= lag_sets:
            out += [p for p in parts(stamps[k - lag_sets]) if p[0] == topic]
    return out


@pytest.mark.parametrize("lag_sets", [1, 2, 4])
def test_a_restarted_stream_completes_with_one_topic_lagging_by_sets(lag_sets):
    """A restart was followed only if all five parts of one stamp came before any part of the
    next: with one driver a period or more behind the rest, a restarted stream never completed
    a set again (a review: 0 sets in 20 s). Every set of the restarted stream whose lagging
    part has arrived is answered, in order, as without a restart."""
    s = StampSynchronizer(horizon_ns=5 * DT)
    first = [100 * DT + k * DT for k in range(50)]
    again = [k * DT for k in range(60)]
    out = []
    for p in lagging(first, lag_sets) + lagging(again, lag_sets):
        done = s.add(*p)
        if done is not None:
            out.append((done.stamp_ns, done.restart))
    restarted = [st for st, _ in out[out.index((0, True)):]]
    assert restarted == again[:60 - lag_sets] and s.counters.restarts == 1


@pytest.mark.parametrize("strays", [1, 2])
def test_stray_old_parts_do_not_hold_up_a_restart(strays):
    """Parts of an old set delivered late (a driver flushing a backlog), 0.9 s behind the last
    set, then the stream restarts at 0 whole and in order: the stray was the restart candidate
    and every part older than it was counted late, for good (two reviews: 0 sets in 60 s)."""
    s = StampSynchronizer(horizon_ns=5 * DT)
    feed(s, [k * DT for k in range(1000)])
    for topic in MEASUREMENT_TOPICS[:strays]:
        assert s.add(topic, 990 * DT, "stray") is None
    assert (s.restart_candidates, s.pending, s.parts_held) == (1, 0, strays)
    out = feed(s, [k * DT for k in range(100)])
    assert s.restart_candidates == 0
    assert out[0] == (0, True) and [st for st, _ in out] == [k * DT for k in range(100)]
    assert s.counters.late == 0 and (s.counters.dropped_sets, s.counters.dropped_messages) == (1, strays)


def test_every_part_offered_is_accounted_for_whatever_the_stream_does():
    """Random streams of parts, late, repeated, conflicting, stray and restarting, with a small
    capacity: every part is in a set returned, a dropped set, a duplicate, late, or held (the
    restart candidates had lost one at capacity; a review)."""
    for seed in range(300):
        rng = random.Random(seed)
        s = StampSynchronizer(horizon_ns=3 * DT, max_pending=rng.choice([1, 2, 4, 64]))
        base = rng.choice([0, 1000]) * DT
        for _ in range(rng.randint(1, 400)):
            if rng.random() < 0.02:
                base = rng.choice([0, 500, 1000]) * DT  # a restart, or back to where it was
            stamp = base + rng.randint(-6, 6) * DT
            base += DT // 5
            topic = rng.choice(MEASUREMENT_TOPICS)
            s.add(topic, stamp, rng.choice(["x", "y"]))  # a second value: a conflict
        c = s.counters
        assert c.received == c.completed * 5 + c.dropped_messages + c.duplicates + c.late + s.parts_held, seed


def test_a_part_published_faster_than_the_others_still_lets_every_set_complete():
    """A review: an IMU's acceleration, attitude and apparent wind at 200 Hz beside a GNSS
    position and velocity at 10 Hz, 0.4 s late: every extra IMU stamp is a partial set, and a
    capacity from the 10-Hz rate (64) evicted the very sets the late GNSS parts would complete
    (3 of 50). With room for the stamps of a 1-kHz topic within the horizon (kite-controller's
    max_pending), all 50 complete, and each part costs a heap step, not a scan of the sets."""
    from kite_msgs_py import topics
    from kite_msgs_py.sync import pending_capacity

    timeout = 0.5
    assert pending_capacity(timeout, 10.0) == 758 and pending_capacity(3600.0, 1000.0) == 100_000
    s = StampSynchronizer(MEASUREMENT_TOPICS, horizon_ns=int(timeout * 1e9), max_pending=pending_capacity(timeout, 10.0))
    events = []
    for k in range(1000):  # 5 s
        stamp = k * 5_000_000
        events += [(stamp + 5_000_000, stamp, t) for t in (topics.ACCELERATION, topics.APPARENT_WIND, topics.ATTITUDE)]
        if stamp % 100_000_000 == 0:
            events += [(stamp + 400_000_000, stamp, t) for t in (topics.POSITION, topics.VELOCITY)]
    done = [d.stamp_ns for _, stamp, t in sorted(events) if (d := s.add(t, stamp, b"%d" % stamp)) is not None]
    assert done == [k * 100_000_000 for k in range(50)]
    # the extra IMU stamps: partial sets dropped as the sets complete, and counted
    assert s.counters.dropped_sets == 49 * 19 and s.pending == 19  # the 19 after the last GNSS stamp wait


def test_stray_parts_far_ahead_leave_no_memory_behind():
    """A review of the heap: a partial set dropped far ahead of a completing one left its heap
    entry for ever (200 000 sets with a stray part each: 8.8 MB held, nothing pending)."""
    s = StampSynchronizer(MEASUREMENT_TOPICS, horizon_ns=5 * DT, max_pending=64)
    for k in range(5000):
        s.add(MEASUREMENT_TOPICS[0], 10**18 + k, b"stray")  # a garbage stamp far ahead
        for t in MEASUREMENT_TOPICS:
            s.add(t, k * DT, b"%d" % k)
    assert s.counters.completed == 5000 and s.pending == 0
    assert len(s._heap) <= 2 * s.pending + 64 + 1
