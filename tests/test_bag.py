"""rosbag2-compatible MCAP bags: identical bytes back through our reader, rosbags'
AnyReader and mcap_ros2; truncated and SIGKILLed writers still yield their old messages."""

import array
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

pytest.importorskip("rclpy")  # the messages and their serialization are ROS 2's
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from kite_msgs_py import bag, diagnostics, topics  # noqa: E402
from kite_msgs_py import conversions as c  # noqa: E402

N = 20
DT = 100_000_000  # [ns]


def sample_message(topic, k):
    """A representative message of each contract topic for sample k."""
    t = k * DT
    x = np.array([k + 0.1, -k / 3, 5e-324 * k])
    kind = topics.TYPES[topic]
    if topic == topics.ATTITUDE:
        return c.quaternion_stamped(t, [0.0, 0.0, np.sin(k), np.cos(k)])
    if kind.endswith("PointStamped"):
        return c.point_stamped(t, x)
    if kind.endswith("Vector3Stamped"):
        return c.vector3_stamped(t, x)
    if kind.endswith("Float64"):
        return c.float64_msg(k * 1e-3)
    if topic == topics.WEIGHTS:
        return c.weights_to_msg(t, x[0] * np.ones(21), np.arange(21.0), -np.arange(21.0))
    if topic == topics.TRACKING:
        return c.tracking_to_msg(t, {n: k + i / 7 for i, n in enumerate(topics.TRACKING_NAMES)})
    if topic == topics.SIM_TRUTH:
        return c.scalars_to_msg(t, topics.SIM_TRUTH_NAMES, [100.0 + k, 3e3, 20, 0.5 * k, 0.01, float(k % 2)])
    if topic == topics.DIAGNOSTICS:
        return diagnostics.array(t, [diagnostics.status("controller", k % 4, f"k={k}", {"sets": k})])
    if topic == topics.CLOCK:
        return c.clock_msg(t)
    if topic == topics.SIM_TETHER:  # a straight line of k + 2 nodes from the ground
        return c.path_to_msg(t, np.outer(np.arange(k + 2.0), [10.0, 0.0, 5.0]))
    if topic == topics.REFERENCE_PATH:  # a small great circle: k + 3 points, unit tangents
        phi = np.linspace(0.0, 1.0, k + 3)
        return c.reference_path_to_msg(t, np.column_stack((np.cos(phi), np.sin(phi), 0 * phi)),
                                       np.column_stack((-np.sin(phi), np.cos(phi), 0 * phi)))
    raise AssertionError(topic)


@pytest.fixture(scope="module")
def full_bag(tmp_path_factory):
    """A closed bag with N messages on every contract topic; returns (path, {topic: [bytes]})."""
    path = tmp_path_factory.mktemp("bags") / "full"
    written = {topics.absolute(t): [] for t in topics.ALL_TOPICS}
    in_order = []
    with bag.BagWriter(path, flush_every=37) as w:
        for k in range(N):
            for t in topics.ALL_TOPICS:
                data = bag.serialize(sample_message(t, k))
                w.write(t, data, k * DT, publish_time_ns=k * DT + 1)
                written[topics.absolute(t)].append(data)
                in_order.append(data)
    return path, written, in_order


@pytest.mark.parametrize(
    "names,pos,vel,eff",
    [([], [], [], []), (["a"], [1.0], [], []), (["abc", "de"], [1.0, 2.0], [3.0, 4.0], []),
     (["a"], [], [], [5.0]), (list(topics.weight_names()), list(range(66)), [], [])],
)
def test_serialize_is_exact_cdr(names, pos, vel, eff):
    """serialize() drops serialize_message's over-allocation: the result is the exact CDR
    length (what a subscription receives) and still decodes to the same message."""
    from sensor_msgs.msg import JointState

    msg = JointState(name=names, position=[float(p) for p in pos], velocity=vel, effort=eff)
    msg.header.frame_id = "ground"
    data = bag.serialize(msg)
    assert len(data) == bag.cdr_length(serialize_message(msg), "sensor_msgs/msg/JointState")
    assert len(serialize_message(msg)) - len(data) == 4 * ((not vel) + (not eff) + (not pos))
    assert deserialize_message(data, JointState) == msg
    store = get_typestore(Stores.ROS2_JAZZY)
    # rosbags (strict about trailing bytes) decodes it and re-encodes to the same length
    assert len(store.serialize_cdr(store.deserialize_cdr(data, "sensor_msgs/msg/JointState"),
                                   "sensor_msgs/msg/JointState")) == len(data)
    for t in topics.ALL_TOPICS:  # every contract sample: exact length
        m = sample_message(t, 3)
        d = bag.serialize(m)
        assert len(d) == bag.cdr_length(d, topics.TYPES[t])
        assert deserialize_message(d, type(m)) == m


def test_layout_and_metadata(full_bag):
    path, written, in_order = full_bag
    assert sorted(os.listdir(path)) == ["full_0.mcap", "metadata.yaml"]
    assert bag.is_complete(path)
    with open(path / "full_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {ch.message_encoding for ch in summary.channels.values()} == {"cdr"}
        assert len(summary.chunk_indexes) >= len(topics.ALL_TOPICS) * N // 37
        ch = next(ch for ch in summary.channels.values() if ch.topic == "/kite/position")
        assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        assert "reliability: reliable" in ch.metadata["offered_qos_profiles"]
        assert [m.name for m in reader.iter_metadata()] == ["rosbag2"]
    schema = bag.message_definition("geometry_msgs/msg/PointStamped")
    assert schema.count("=" * 80 + "\nMSG: ") == 3  # Point, Header, Time


def test_own_reader_identical_bytes(full_bag):
    path, written, in_order = full_bag
    got = {}
    for m in bag.read_messages(path):
        got.setdefault(m.topic, []).append(m.data)
        assert m.publish_time_ns == m.log_time_ns + 1
        assert m.msgtype == topics.message_type(m.topic)
    assert got == written
    # decoded iteration (rclpy classes, then dicts) with the sample stamp
    rows = list(bag.BagReader(path, topics=[topics.POSITION]))
    assert [s for _, s, _ in rows] == [k * DT for k in range(N)]
    assert c.vector_from_msg(rows[3][2]).tolist() == [3.1, -1.0, 5e-324 * 3]
    d = list(bag.BagReader(path, topics=[topics.TRACKING], decode="dict"))[2][2]
    assert d["header"]["stamp"] == 2 * DT and d["name"][0] == "tracking_error"


def test_rosbags_anyreader_identical_bytes(full_bag):
    path, written, in_order = full_bag
    got = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert {x.topic: x.msgtype for x in reader.connections} == {
            topics.absolute(t): ty for t, ty in topics.TYPES.items()}
        assert all(x.msgcount == N for x in reader.connections)
        for conn, stamp, raw in reader.messages():
            got.setdefault(conn.topic, []).append(bytes(raw))
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/kite/attitude":
                k = stamp // DT
                assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp
                assert msg.quaternion.w == np.cos(k)
    assert got == written


def _same(ros, dyn):
    """Field-by-field equality of an rclpy message and an mcap_ros2 decoded one."""
    if hasattr(ros, "get_fields_and_field_types"):
        return all(_same(getattr(ros, f), getattr(dyn, f)) for f in ros.get_fields_and_field_types())
    if isinstance(ros, (list, array.array)):
        return len(ros) == len(dyn) and all(_same(a, b) for a, b in zip(ros, dyn))
    if isinstance(ros, bytes):
        return ros == bytes([dyn])
    return ros == dyn and type(ros) is type(dyn)


def test_mcap_ros2_decodes_every_message(full_bag):
    path, written, in_order = full_bag
    counts = {}
    with open(path / "full_0.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            i = counts.get(channel.topic, 0)
            data = written[channel.topic][i]
            assert message.data == data
            ros = deserialize_message(data, bag.message_class(schema.name))
            assert _same(ros, decoded), channel.topic
            counts[channel.topic] = i + 1
    assert counts == {t: N for t in written}


def test_truncated_file_yields_every_complete_chunk(full_bag, tmp_path):
    path, written, in_order = full_bag
    src = path / "full_0.mcap"
    with open(src, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    size = src.stat().st_size
    total = sum(len(v) for v in written.values())
    for cut in (size // 3, size // 2, size - 40):
        damaged = tmp_path / f"cut{cut}"
        damaged.mkdir()
        (damaged / f"cut{cut}_0.mcap").write_bytes(src.read_bytes()[:cut])
        assert not bag.is_complete(damaged)
        got = list(bag.read_messages(damaged))
        # exactly the messages of chunks that lie wholly before the cut
        expect = sum(_chunk_count(src, ci) for ci in chunks if ci.chunk_start_offset + ci.chunk_length <= cut)
        assert len(got) == expect
        assert 0 < len(got) < total or (cut == size - 40 and len(got) == total)
        # a truncated file is read in file order = write order: a prefix of what was written
        assert [m.data for m in got] == in_order[: len(got)]
        # repair: a complete bag that AnyReader opens, same messages
        out = tmp_path / f"fixed{cut}"
        assert bag.recover(damaged, out) == expect
        assert bag.is_complete(out)
        with AnyReader([out], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            assert sorted(bytes(r) for _, _, r in reader.messages()) == sorted(m.data for m in got)


def _chunk_count(path, chunk_index):
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk
    from mcap.data_stream import ReadDataStream

    with open(path, "rb") as f:
        f.seek(chunk_index.chunk_start_offset + 1 + 8)
        chunk = Chunk.read(ReadDataStream(f))
    return sum(isinstance(r, Message) for r in breakup_chunk(chunk))


CHILD = textwrap.dedent(
    """
    import sys, time
    from kite_msgs_py import bag, topics, conversions as c
    path, active_s = sys.argv[1], float(sys.argv[2])
    w = bag.BagWriter(path)  # defaults: time-based flush every 0.5 s, no message count
    print("started", flush=True)
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < active_s:
        now = time.time_ns()  # log time = wall time, so the parent can judge age
        w.write_message(topics.POSITION, c.point_stamped(k, [k, 0.0, 0.0]), now)
        w.write_message(topics.STEERING, c.float64_msg(k), now)
        k += 1
        time.sleep(0.002)
    print("idle", k, flush=True)
    time.sleep(60)
    """
)


@pytest.mark.parametrize("active_s", [10.0, 1.2], ids=["writing-when-killed", "idle-when-killed"])
def test_sigkill_leaves_messages_older_than_1s_readable(tmp_path, active_s):
    """Kill -9 a writer 1.8 s into writing (still writing), or 0.8 s after its last write
    (idle: only the background flush can have saved the last messages)."""
    path = tmp_path / "killed"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(active_s)],
                            stdout=subprocess.PIPE, env=env)
    try:
        assert proc.stdout.readline().strip() == b"started"
        written = None
        if active_s < 1.8:
            line = proc.stdout.readline().split()
            assert line[0] == b"idle"
            written = int(line[1])
            time.sleep(0.8)
        else:
            time.sleep(1.8)
    finally:
        kill_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    assert not bag.is_complete(path)
    got = list(bag.read_messages(path))
    by_topic = {}
    for m in got:
        by_topic.setdefault(m.topic, []).append(m)
    pos = by_topic["/kite/position"]
    ks = [c.vector_from_msg(deserialize_message(m.data, bag.message_class(m.msgtype)))[0] for m in pos]
    assert ks == list(range(len(ks)))  # a gap-free prefix
    assert len(by_topic["/kite/steering"]) == len(pos)
    newest_lost_allowed = kill_ns - 1_000_000_000
    # every message older than 1 s is there: the first missing one (if any) is younger
    assert sum(m.log_time_ns < newest_lost_allowed for m in pos) > 50
    if written is None:  # still writing: what is missing is younger than 1 s
        assert pos[-1].log_time_ns >= newest_lost_allowed
    else:  # idle for 0.8 s: every message written reached the disk
        assert len(pos) == written
    fixed = tmp_path / "fixed"
    assert bag.recover(path, fixed) == len(got)
    with AnyReader([fixed], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert sum(1 for _ in reader.messages()) == len(got)
    shutil.rmtree(path)


def test_failed_background_flush_is_counted_not_silent(tmp_path):
    from kite_msgs_py import conversions as cv
    from kite_msgs_py.bag import BagWriter, read_messages

    w = BagWriter(tmp_path / "b", flush_interval_s=0.02)
    real = w._mcap.flush

    def disk_full():
        raise OSError(28, "No space left on device")

    w._mcap.flush = disk_full
    w.write("kite/steering", cv.cdr_float64(0.01), 1)
    deadline = time.monotonic() + 5.0
    while w.flush_errors == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert w.flush_errors >= 1 and "No space left" in w.last_flush_error
    w._mcap.flush = real  # the disk has room again: the bag still closes with every message
    w.close()
    assert [m.topic for m in read_messages(tmp_path / "b")] == ["/kite/steering"]


def test_check_bag_refuses_what_is_not_a_bag(tmp_path):
    from kite_msgs_py.bag import check_bag, is_complete

    (tmp_path / "empty").mkdir()
    (tmp_path / "fake.mcap").write_text("hello")
    with pytest.raises(ValueError, match="no .mcap file"):
        check_bag(tmp_path / "empty")
    with pytest.raises(ValueError, match="not an MCAP file"):
        check_bag(tmp_path / "fake.mcap")
    assert not is_complete(tmp_path / "empty")  # nothing to be complete


@pytest.mark.parametrize("damage", ["", "rosbag2_bagfile_information: [\n", "version: 9\n",
                                    "rosbag2_bagfile_information:\n  version: 9\n"])
def test_a_damaged_metadata_yaml_does_not_hide_the_data(full_bag, tmp_path, damage):
    """metadata.yaml empty, cut off, or without the file list: the messages are read from the
    bag's .mcap files all the same (kite-analyze and kite-viz --bag had ended with a TypeError,
    a ParserError or a KeyError traceback, a QA pass)."""
    path = full_bag[0]
    copy = tmp_path / "bag"
    shutil.copytree(path, copy)
    (copy / "metadata.yaml").write_text(damage)
    assert bag.mcap_files(copy) == [copy / p.name for p in bag.mcap_files(path)]
    assert [(m.topic, m.log_time_ns, m.data) for m in bag.read_messages(copy)] == \
        [(m.topic, m.log_time_ns, m.data) for m in bag.read_messages(path)]


def _flip_in_chunk(src, dst_dir, chunk: int, cut: int | None = None) -> int:
    """A copy of ``src`` in ``dst_dir`` with one byte flipped inside chunk ``chunk``'s
    compressed data (and cut at ``cut``: a writer killed); returns the chunk's message count."""
    with open(src, "rb") as f:
        index = make_reader(f).get_summary().chunk_indexes[chunk]
    data = bytearray(src.read_bytes())
    # opcode, length, start and end times, uncompressed size and CRC, "zstd", records length
    data[index.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + 4 + 8 + 20] ^= 0x10
    dst_dir.mkdir()
    (dst_dir / f"{dst_dir.name}_0.mcap").write_bytes(bytes(data[:cut]))
    return _chunk_count(src, index)


@pytest.mark.parametrize("chunk", [0, 2])
def test_a_damaged_chunk_is_an_error_in_a_closed_bag_and_skipped_in_an_unclosed_one(full_bag, tmp_path, chunk):
    """A flipped bit in a closed bag's chunk: its CRC was not checked, and a third of the
    positions a review tried gave changed bytes silently; it is a one-line error now. In an
    unclosed bag the scan stopped at the damaged chunk and lost every one after it; it skips
    it and says so. recover() keeps everything else of both, also when the damaged chunk is
    the first, which holds every channel's definition (a review: 0 kept), and so does a scan
    of the unclosed bag (it kept none: the definitions are now also outside the chunks)."""
    path, written, in_order = full_bag
    src = path / "full_0.mcap"
    total = sum(len(v) for v in written.values())
    rest = in_order[:chunk * 37] + in_order[(chunk + 1) * 37:]  # (a chunk every 37 messages)
    closed = tmp_path / "closed"
    lost = _flip_in_chunk(src, closed, chunk)
    with pytest.raises(ValueError, match=r"is damaged: .*CRC does not match.*recover\(\) keeps the rest") as err:
        list(bag.read_messages(closed))
    assert len(str(err.value).splitlines()) == 1
    assert bag.recover(closed) == total - lost > 0
    kept = [m.data for m in bag.read_messages(tmp_path / "closed-recovered")]
    assert sorted(kept) == sorted(rest)
    with open(src, "rb") as f:
        summary_start = make_reader(f).get_summary().chunk_indexes[-1]
    unclosed = tmp_path / "unclosed"
    _flip_in_chunk(src, unclosed, chunk, cut=summary_start.chunk_start_offset + summary_start.chunk_length)
    damaged: list[str] = []
    got = [m.data for m in bag.read_messages(unclosed, damaged=damaged)]
    assert len(damaged) == 1 and damaged[0].startswith("unclosed_0.mcap: the chunk of")
    # also for the first chunk: an unclosed bag has no summary, and the first chunk, not
    # decompressing, had taken every channel's definition (0 kept); the writer now puts a copy
    # of each definition outside the chunks
    assert got == rest[:len(got)] and len(got) == total - lost


def test_recover_keeps_a_type_not_installed_here_and_the_stored_qos(tmp_path):
    """A driver's own type in an unclosed bag: recover() rebuilt every schema from this
    installation, raised a traceback for the unknown one, and left an empty bag that looked
    complete and blocked a retry (a review). It copies the stored schema text and channel
    metadata, and the recovered bag appears only whole."""
    from mcap.writer import Writer

    (tmp_path / "drv").mkdir()
    fh = open(tmp_path / "drv" / "drv_0.mcap", "wb")
    w = Writer(fh)
    w.start(profile="ros2")
    own = w.register_schema("acme_ins/msg/Fix", "ros2msg", b"float64 data\n")
    float64 = w.register_schema("std_msgs/msg/Float64", "ros2msg", bag.message_definition("std_msgs/msg/Float64").encode())
    qos = "- history: 1\n  depth: 7\n  reliability: 2\n  durability: 2\n"
    fix = w.register_channel("/acme/fix", "cdr", own, {"offered_qos_profiles": qos, "topic_type_hash": "RIHS01_ab"})
    steer = w.register_channel("/kite/steering", "cdr", float64, {})
    for i in range(10):
        w.add_message(fix, i, c.cdr_float64(1.0 + i), i)
        w.add_message(steer, i, c.cdr_float64(2.0 + i), i)
    w.flush()  # the writer dies here: no summary
    fh.close()
    (tmp_path / "drv-recovered").mkdir()
    (tmp_path / "drv-recovered" / "x").write_text("")  # not empty: refused, nothing written
    with pytest.raises(FileExistsError):
        bag.recover(tmp_path / "drv")
    (tmp_path / "drv-recovered" / "x").unlink()
    assert bag.recover(tmp_path / "drv") == 20 and bag.is_complete(tmp_path / "drv-recovered")
    assert sorted(p.name for p in (tmp_path / "drv-recovered").iterdir()) == ["drv-recovered_0.mcap", "metadata.yaml"]
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())
    got = list(bag.read_messages(tmp_path / "drv-recovered"))
    assert [(m.topic, m.data) for m in got if m.topic == "/acme/fix"] == [("/acme/fix", c.cdr_float64(1.0 + i))
                                                                         for i in range(10)]
    fixed = next(m for m in got if m.topic == "/acme/fix")
    assert fixed.msgtype == "acme_ins/msg/Fix" and fixed.schema_data == b"float64 data\n"
    assert fixed.channel_metadata == {"offered_qos_profiles": qos, "topic_type_hash": "RIHS01_ab"}
    import yaml

    info = yaml.safe_load((tmp_path / "drv-recovered" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    topics_ = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]}
    assert topics_["/acme/fix"]["offered_qos_profiles"][0]["depth"] == 7
    assert topics_["/kite/steering"]["type_description_hash"] == bag.type_hash("std_msgs/msg/Float64")


@pytest.mark.parametrize("bad", [{"flush_interval_s": 0}, {"compression": "gzip"}])
def test_a_refused_writer_setting_leaves_no_file_behind(tmp_path, bad):
    """flush_interval_s was checked after the file was made: its header written, the file left
    open, and the next writer refused the directory as not empty (a review)."""
    with pytest.raises(ValueError):
        bag.BagWriter(tmp_path / "b", **bad)
    assert not (tmp_path / "b").exists()
    with bag.BagWriter(tmp_path / "b") as w:
        w.write(topics.STEERING, c.cdr_float64(0.5), 1)
    assert [m.data for m in bag.read_messages(tmp_path / "b")] == [c.cdr_float64(0.5)]


def test_a_replay_and_an_analysis_of_an_unclosed_damaged_bag_say_what_is_missing(full_bag, tmp_path, capsys):
    """kite-replay replayed an unclosed bag as if it were the whole flight, and a damaged chunk
    skipped went unsaid (a review): load_messages' notes say both, kite-analyze counts the chunk."""
    from kite_sim import bagrun
    from kite_sim.replay import load_messages

    path, written, in_order = full_bag
    src = path / "full_0.mcap"
    with open(src, "rb") as f:
        last = make_reader(f).get_summary().chunk_indexes[-1]
    unclosed = tmp_path / "unclosed"
    lost = _flip_in_chunk(src, unclosed, 1, cut=last.chunk_start_offset + last.chunk_length)
    notes: list[str] = []
    msgs = load_messages(unclosed, notes=notes)
    kept = sum(len(v) for v in written.values()) - lost
    assert len(notes) == 2 and notes[0].startswith(f"{unclosed} was not closed (its writer killed?): replaying the ")
    assert notes[1].startswith(f"{unclosed}: skipped unclosed_0.mcap: the chunk of log times ")
    scanned = list(bag.read_messages(unclosed))
    assert len(scanned) == kept and len(msgs) == sum(m.topic != topics.CLOCK for m in scanned)  # (no /clock replayed)
    assert bagrun.read_bag(unclosed).counts["damaged_chunks"] == 1
    assert load_messages(path, notes=(closed := [])) and closed == []
    # kite-analyze says the bag was not closed too (it had said it in a table row only; a review)
    from kite_sim.cli.analyze import main

    capsys.readouterr()
    assert main([str(unclosed), "--json"]) == 0
    assert f"kite-analyze: note: {unclosed} was not closed (its writer killed?)" in capsys.readouterr().err


class _FlakyDisk:
    """os.pwrite that writes half of what it is given and then says the disk is full, while
    ``full``; else os.pwrite."""

    def __init__(self, real):
        self.real, self.full, self.failures = real, 0, 0

    def __call__(self, fd, data, offset):
        if self.full:
            self.full -= 1
            self.failures += 1
            self.real(fd, bytes(data[: len(data) // 2]), offset)
            raise OSError(28, "No space left on device")
        return self.real(fd, data, offset)


def test_a_chunk_the_disk_refused_once_is_written_later_and_breaks_nothing(tmp_path, monkeypatch):
    """A full disk for one flush: the mcap writer had lost that chunk's messages and left half a
    record in the file, so after a crash a scan read 5 of 1000 messages, and a closed bag had
    stale index entries (a review). The bytes are held and cut back off the file, and written
    at the next flush: a crash then leaves all 1000 readable, and the closed bag is whole."""
    disk = _FlakyDisk(os.pwrite)
    monkeypatch.setattr(bag.os, "pwrite", disk)
    w = bag.BagWriter(tmp_path / "b", flush_interval_s=None)
    values = [c.cdr_float64(float(i)) for i in range(1000)]
    for i in range(5):
        w.write(topics.STEERING, values[i], i * DT)
    w.flush()
    disk.full = 1
    for i in range(5, 10):
        w.write(topics.STEERING, values[i], i * DT)
    w.flush()  # refused: counted, held, not raised
    assert disk.failures == 1 and w.flush_errors == 1 and "No space left" in w.last_flush_error and w.held_bytes > 0
    assert [m.data for m in bag.read_messages(tmp_path / "b")] == values[:5]  # a crash now: the first chunk whole
    for i in range(10, 1000):
        w.write(topics.STEERING, values[i], i * DT)
    w.flush()
    assert w.held_bytes == 0 and not w.failed
    assert [m.data for m in bag.read_messages(tmp_path / "b")] == values  # a crash now: every message
    w.close()
    assert bag.is_complete(tmp_path / "b")
    assert [m.data for m in bag.read_messages(tmp_path / "b")] == values  # through the index
    with AnyReader([tmp_path / "b"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert [bytes(r) for _, _, r in reader.messages()] == values


def test_a_disk_that_stays_full_stops_the_writer_with_its_reason(tmp_path, monkeypatch):
    """Beyond MAX_HELD_BYTES held the writer stops: every later message is refused naming why,
    close() says so, and the file on disk is what a crash leaves, readable to its last flush."""
    disk = _FlakyDisk(os.pwrite)
    monkeypatch.setattr(bag.os, "pwrite", disk)
    w = bag.BagWriter(tmp_path / "b", flush_interval_s=None, compression="none")
    w.MAX_HELD_BYTES = 1000
    for i in range(3):
        w.write(topics.STEERING, c.cdr_float64(float(i)), i * DT)
    w.flush()
    disk.full = 10**6
    k = 3
    while not w.failed:
        w.write(topics.STEERING, c.cdr_float64(float(k)), k * DT)
        w.flush()
        k += 1
    assert w.failed.endswith("(OSError(28, 'No space left on device')); the bag ends at its last flush")
    with pytest.raises(OSError, match="could not be written"):
        w.write(topics.STEERING, c.cdr_float64(0.0), k * DT)
    with pytest.raises(OSError):
        w.close()
    assert not bag.is_complete(tmp_path / "b")
    assert [m.data for m in bag.read_messages(tmp_path / "b")] == [c.cdr_float64(float(i)) for i in range(3)]


def test_chunks_closed_by_size_between_flushes_go_to_disk(tmp_path):
    """Without a flush the writer's own chunks (closed at chunk_size) reach the disk once
    SPILL_BYTES are held: a long bag written without flushes (recover) is not held whole."""
    w = bag.BagWriter(tmp_path / "b", flush_interval_s=None, chunk_size=64 * 1024, compression="none")
    spill = bag._HeldFile.SPILL_BYTES
    payload = bytes(1004)
    k = 0
    while w._file.tell() < 3 * spill:
        w.write(topics.STEERING, payload, k)
        k += 1
    assert w.held_bytes < spill + 64 * 1024 + 2000 and (tmp_path / "b" / "b_0.mcap").stat().st_size >= 2 * spill
    w.close()
    assert sum(1 for _ in bag.read_messages(tmp_path / "b")) == k


def test_bag_reader_reads_pkg_type_schemas_and_names_a_type_not_installed(tmp_path):
    """A review: BagReader (and kite-replay) refused CDR under a schema named ``pkg/Type`` (some
    tools' spelling; kite-analyze read it), and a driver's own type raised ModuleNotFoundError
    part-way through the bag."""
    from mcap.writer import Writer

    (tmp_path / "two").mkdir()
    with open(tmp_path / "two" / "two_0.mcap", "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        float64 = w.register_schema("std_msgs/Float64", "ros2msg", b"float64 data\n")
        own = w.register_schema("acme_ins/msg/Fix", "ros2msg", b"float64 data\n")
        steer = w.register_channel("/kite/steering", "cdr", float64, {})
        fix = w.register_channel("/acme/fix", "cdr", own, {})
        for i in range(3):
            w.add_message(steer, i, c.cdr_float64(0.01 * i), i)
        w.add_message(fix, 5, c.cdr_float64(1.0), 5)
        w.finish()
    got = list(bag.BagReader(tmp_path / "two", topics=["kite/steering"], decode="dict"))
    assert [(t, s, v["data"]) for t, s, v in got] == [("/kite/steering", i, 0.01 * i) for i in range(3)]
    assert bag.message_class("std_msgs/Float64") is bag.message_class("std_msgs/msg/Float64")
    with pytest.raises(ValueError, match=r"^/acme/fix holds acme_ins/msg/Fix, a type not installed here"):
        list(bag.BagReader(tmp_path / "two"))
    with pytest.raises(ValueError, match="is not a ROS 2 message type name"):
        bag.message_class("std_msgs/msg/Float64/x")


def test_a_bag_of_another_storage_is_named_and_a_split_the_metadata_misses_is_read(full_bag, tmp_path):
    """A review: a sqlite3 bag was "not an MCAP file" (kite-replay: "no messages to replay"), a
    split file that metadata.yaml does not list was silently left unread (534 of 801 sets, J
    off), and an empty newest split (a recorder killed just after a split) refused the bag."""
    from kite_sim.replay import load_messages
    from kite_sim.nodes import StartupError

    sq = tmp_path / "sq"
    sq.mkdir()
    (sq / "sq_0.db3").write_bytes(b"SQLite format 3\x00")
    (sq / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n"
                                      "  relative_file_paths: [sq_0.db3]\n")
    with pytest.raises(ValueError, match=r"is a rosbag2 bag in sqlite3 storage: kitetrack reads MCAP bags; convert"):
        bag.check_bag(sq)
    with pytest.raises(StartupError, match="sqlite3 storage"):
        load_messages(sq)
    (sq / "metadata.yaml").unlink()  # no metadata: the .db3 file tells
    with pytest.raises(ValueError, match="sqlite3 storage"):
        bag.check_bag(sq)
    # a split the metadata does not list, and an empty newest split: read, left out
    split = tmp_path / "split"
    shutil.copytree(full_bag[0], split)
    (first,) = bag.mcap_files(split)
    everything = [(m.topic, m.log_time_ns, m.data) for m in bag.read_messages(split)]
    shutil.copy(first, split / "split_1.mcap")
    (split / "split_2.mcap").write_bytes(b"")
    assert bag.mcap_files(split) == [first, split / "split_1.mcap"]
    assert len(list(bag.read_messages(split))) == 2 * len(everything)
    assert bag.check_bag(split) == [first, split / "split_1.mcap"]


def test_recover_leaves_out_a_channel_whose_schema_went_with_a_damaged_chunk(tmp_path):
    """A bag written before BagWriter copied the definitions outside the chunks: a schema in
    the first chunk, a channel on it registered in the second. With the first chunk damaged
    and the bag unclosed, that channel's messages have no type; recover() had raised a
    traceback (message_definition('')), it leaves them out and keeps the rest."""
    from mcap.writer import Writer

    src = tmp_path / "src.mcap"
    with open(src, "wb") as fh:  # written by the mcap library alone, as BagWriter did before
        w = Writer(fh)  # zstd chunks
        w.start(profile="ros2")
        float64 = w.register_schema("std_msgs/msg/Float64", "ros2msg",
                                    bag.message_definition("std_msgs/msg/Float64").encode())
        first = w.register_channel("/kite/steering", "cdr", float64, {})
        for i in range(5):
            w.add_message(first, i, c.cdr_float64(float(i)), i)
        w.flush()  # chunk 0: the schema, the first channel and its five messages
        later = w.register_channel("/kite/power_setting", "cdr", float64, {})
        other = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
        text = w.register_channel("/note", "cdr", other, {})
        for i in range(5, 10):
            w.add_message(later, i, c.cdr_float64(float(i)), i)
            w.add_message(text, i, bytes([0, 1, 0, 0, 2, 0, 0, 0, 104, 0]), i)
        w.flush()  # chunk 1: the second channel (its schema only in chunk 0) and a third with its own
        w.finish()
    with open(src, "rb") as f:
        last = make_reader(f).get_summary().chunk_indexes[-1]
    _flip_in_chunk(src, tmp_path / "unclosed", 0, cut=last.chunk_start_offset + last.chunk_length)
    scanned = list(bag.read_messages(tmp_path / "unclosed"))
    assert sorted((m.topic, m.msgtype) for m in scanned) == [("/kite/power_setting", "")] * 5 + \
        [("/note", "std_msgs/msg/String")] * 5
    assert bag.recover(tmp_path / "unclosed", tmp_path / "out") == 5
    assert [(m.topic, m.log_time_ns) for m in bag.read_messages(tmp_path / "out")] == [("/note", i) for i in range(5, 10)]


def test_a_closed_or_failed_writer_refuses_a_new_topic(tmp_path):
    """add_topic() after close() had registered the topic and held its definitions for a file
    already closed; like write(), it refuses, and a writer that gave up says why."""
    w = bag.BagWriter(tmp_path / "a", flush_interval_s=None)
    w.close()
    with pytest.raises(ValueError, match=r"^bag is closed$"):
        w.add_topic("kite/steering")
    failed = bag.BagWriter(tmp_path / "b", flush_interval_s=None)
    failed.failed = "the disk refused 256 MiB held"
    with pytest.raises(OSError, match=r"^the disk refused 256 MiB held$"):
        failed.add_topic("kite/steering")
    failed.failed = ""
    failed.close()
