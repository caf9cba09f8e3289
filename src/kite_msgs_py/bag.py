"""rosbag2-compatible MCAP bags: writer, crash-tolerant reader and repair.

Layout on disk (as rosbag2 writes it, so that ``rosbags.highlevel.AnyReader`` opens it)::

    <bag>/                      a directory, e.g. run-42/bag
        <bag-name>_0.mcap       MCAP, profile "ros2", schemas "ros2msg", messages "cdr"
        metadata.yaml           rosbag2 metadata version 9, written by close()

The MCAP file holds one Schema per message type (the complete .msg text with every
dependency, concatenated exactly as rosbag2's LocalMessageDefinitionSource does), one
Channel per topic (absolute name; metadata ``offered_qos_profiles`` and
``topic_type_hash`` as rosbag2 Jazzy writes them), messages as the raw CDR bytes that
``rclpy.serialization.serialize_message`` produced (never re-encoded), and at close a
``rosbag2`` Metadata record, the summary section and the footer.

Crash tolerance: messages go into chunks, and a chunk is closed and handed to the kernel
(``write`` + ``flush``; no fsync is needed to survive the *process* dying) at least every
``flush_interval_s`` of wall time (default 0.5 s, by a background thread even when no
message arrives) or every ``flush_every`` messages. A writer killed with SIGKILL thus
leaves a file without summary and footer in which every message written more than
``flush_interval_s`` (plus scheduling slack) before the kill sits in a complete chunk.
:func:`read_messages` reads such a file by a linear scan, and :func:`recover` rewrites
it as a complete, indexed bag with a metadata.yaml.

Needs no ``rclpy.init``; rclpy is imported only by :meth:`BagWriter.write_message` and
when decoding messages.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import io
import json
import os
import re
import shutil
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import yaml
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from . import topics as _topics
from .qos import QosSpec, qos_spec

__all__ = [
    "DEFAULT_FLUSH_INTERVAL_S",
    "RawMessage",
    "BagWriter",
    "BagReader",
    "read_messages",
    "is_complete",
    "recover",
    "mcap_files",
    "message_class",
    "message_definition",
    "ros2_type_name",
    "type_hash",
    "serialize",
    "cdr_length",
]

#: Wall-time bound between chunk flushes [s]; 0.5 s leaves margin for the 1 s promise.
DEFAULT_FLUSH_INTERVAL_S = 0.5
#: rosbag2 metadata.yaml version written (Jazzy).
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
_MAGIC = b"\x89MCAP0\r\n"
_DELIMITER = "=" * 80 + "\n"
_LIBRARY = "kitetrack kite_msgs_py.bag (mcap-python)"


# ====================================================================== message definitions
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string".split()
)
_definition_cache: dict[str, str] = {}


def _share_dirs() -> list[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in prefixes]


def _interface_file(msgtype: str, suffix: str) -> Path | None:
    parts = msgtype.split("/")
    pkg, ns, name = (parts[0], "msg", parts[1]) if len(parts) == 2 else parts
    for share in _share_dirs():
        path = share / pkg / ns / f"{name}{suffix}"
        if path.is_file():
            return path
    return None


def message_definition(msgtype: str) -> str:
    """Complete ``ros2msg`` definition of ``msgtype`` ("pkg/msg/Type") as rosbag2 stores
    it: the type's .msg text, then for each dependency (sorted, each once, depth first) a
    line of 80 ``=``, a line ``MSG: <dep as spelled in the field>`` and that .msg text.

    Reads the installed .msg files (AMENT_PREFIX_PATH, then the Python prefix); falls back
    to rosbags' typestore (same types, comments stripped) if they are not installed.
    """
    if msgtype in _definition_cache:
        return _definition_cache[msgtype]
    seen: set[str] = set()

    def text_of(name: str, depth: int) -> str:
        if depth <= 0:
            raise RuntimeError(f"recursion too deep resolving {msgtype}")
        path = _interface_file(name, ".msg")
        if path is None:
            raise FileNotFoundError(name)
        text = path.read_text()
        package = name.split("/")[0]
        deps = set()
        for match in _FIELD_TYPE.finditer(text):
            t = match.group(1)
            if t in _PRIMITIVES:
                continue
            deps.add(t if "/" in t else f"{package}/{t}")
        out = text
        for dep in sorted(deps):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + _DELIMITER + f"MSG: {dep}\n" + text_of(dep, depth - 1)
        return out

    try:
        definition = text_of(msgtype, 50)
    except FileNotFoundError:
        definition, _ = _typestore().generate_msgdef(msgtype, ros_version=2)
    _definition_cache[msgtype] = definition
    return definition


def type_hash(msgtype: str) -> str:
    """RIHS01 type description hash of ``msgtype`` (from the installed .json type
    description, else computed by rosbags), as rosbag2 stores it."""
    path = _interface_file(msgtype, ".json")
    if path is not None:
        for entry in json.loads(path.read_text()).get("type_hashes", []):
            if entry.get("type_name") == msgtype:
                return entry["hash_string"]
    return _typestore().hash_rihs01(msgtype)


@functools.lru_cache(maxsize=1)
def _typestore():
    """rosbags' Jazzy type store (loaded on first use: it takes ~0.1 s)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


# ====================================================================== serialization
# rclpy.serialization.serialize_message (rmw_fastrtps' rmw_serialize) returns a buffer of
# Fast-CDR's *estimated* size, which is 4 bytes too long for every empty float64 sequence
# (a JointState with empty velocity and effort gains 8 bytes of junk). The bytes a ROS
# subscription receives are exact, and rosbags refuses a message with > 3 trailing
# bytes. serialize() trims to the exact CDR length, so the in-process runner and the ROS
# recorder store the same bytes for the same message.
_EXACT_TYPES = frozenset(
    {
        "geometry_msgs/msg/PointStamped",
        "geometry_msgs/msg/Vector3Stamped",
        "geometry_msgs/msg/QuaternionStamped",
        "std_msgs/msg/Float64",
        "rosgraph_msgs/msg/Clock",
    }
)


def _align(offset: int, n: int) -> int:
    return (offset + n - 1) // n * n


def _joint_state_length(msg) -> int:
    # CDR offsets count from the end of the 4-byte encapsulation header.
    o = 8  # stamp: int32 sec, uint32 nanosec
    o = _align(o, 4) + 4 + len(msg.header.frame_id.encode()) + 1
    o = _align(o, 4) + 4
    for name in msg.name:
        o = _align(o, 4) + 4 + len(name.encode()) + 1
    for seq in (msg.position, msg.velocity, msg.effort):
        o = _align(o, 4) + 4
        if len(seq):
            o = _align(o, 8) + 8 * len(seq)
    return 4 + o


def _msgtype_of(msg) -> str:
    cls = type(msg)
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def cdr_length(data: bytes, msgtype: str) -> int:
    """Exact length [bytes] of the CDR message at the start of ``data`` (rosbags' parser)."""
    store = _typestore()
    md = store.get_msgdef(msgtype)
    func = md.deserialize_cdr_le if data[1] else md.deserialize_cdr_be
    _, pos = func(memoryview(data)[4:], 0, md.cls, store)
    return 4 + pos


def serialize(msg) -> bytes:
    """CDR bytes of an rclpy message, exactly as a ROS subscription receives them in
    length (``serialize_message`` trimmed of its over-allocation; no rclpy.init needed)."""
    from rclpy.serialization import serialize_message

    data = serialize_message(msg)
    msgtype = _msgtype_of(msg)
    if msgtype in _EXACT_TYPES:
        return data
    if msgtype == "sensor_msgs/msg/JointState":
        return data[: _joint_state_length(msg)]
    return data[: cdr_length(data, msgtype)]


# ====================================================================== writer
def _bag_paths(path: Path) -> tuple[Path, Path]:
    return path / f"{path.name}_0.mcap", path / "metadata.yaml"


class _HeldFile:
    """The bag's file as the MCAP writer sees it: what it writes is held in memory and put on
    disk at each ``flush()`` (the writer flushes after every chunk and its index). A flush that
    fails (a full disk, an I/O error) is cut back off the file, which so always ends at a
    record boundary, and the bytes are held and written at the next flush. The mcap writer
    itself had lost the chunk (it empties its buffer before writing it) and left its broken
    record in the file, which a scan stopped at: every chunk after it unreadable after a
    crash, and stale index entries in a closed bag (a review). ``held`` is the number of
    bytes not on disk yet."""

    #: held beyond this, a write puts what is held on disk at once (the writer writes whole
    #: records, so this is a record boundary too): chunks the writer closes by size between
    #: flushes do not pile up in memory [bytes]
    SPILL_BYTES = 8 * 1024 * 1024

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._on_disk = 0  # [bytes]
        self._held = bytearray()
        self._refused = False  # the last attempt failed: only flush() tries again

    @property
    def held(self) -> int:
        return len(self._held)

    def write(self, data) -> int:
        self._held += data
        if len(self._held) >= self.SPILL_BYTES and not self._refused:
            try:
                self.flush()
            except OSError:  # held, and counted by the next flush(), which tries again
                pass
        return len(data)

    def tell(self) -> int:
        return self._on_disk + len(self._held)

    def flush(self) -> None:
        done = 0
        try:
            with memoryview(self._held) as view:
                while done < len(view):  # at the offsets it reports: a failed cut-back cannot shift them
                    done += os.pwrite(self._fd, view[done:], self._on_disk + done)
        except OSError:
            self._refused = True
            try:  # back to the last record boundary: a part-written record would end every scan there
                os.ftruncate(self._fd, self._on_disk)
            except OSError:
                pass
            raise
        self._refused = False
        self._on_disk += done
        del self._held[:]

    def close(self) -> None:
        """Put what is held on disk (a last try), then close the file, whatever the disk says."""
        try:
            if self._held:
                self.flush()
        finally:
            os.close(self._fd)


@dataclasses.dataclass
class _TopicInfo:
    channel_id: int
    msgtype: str
    qos: QosSpec
    type_hash: str
    count: int = 0
    #: the offered QoS profiles as another bag stored them (recover: kept as they were), else None
    profiles: list | None = None


class BagWriter:
    """Write a rosbag2-compatible MCAP bag directory.

    Parameters
    ----------
    path : str or Path
        Bag directory to create (must not exist, or be empty); the MCAP file inside is
        ``<name>_0.mcap`` with ``name`` the directory's name.
    namespace : str
        Namespace pushed onto relative contract topic names (bags store absolute names).
    flush_interval_s : float or None
        Close the open chunk at least this often [s of wall time]; None disables the
        time-based flush (then only ``flush_every``/``chunk_size`` close chunks).
    flush_every : int or None
        Also close the chunk after this many messages.
    chunk_size : int
        Also close the chunk when it exceeds this size [bytes] (rosbag2 uses ~768 KiB).
    compression : "zstd" | "lz4" | "none"
        Chunk compression (readable by mcap, mcap_ros2 and rosbags).

    The writer is thread-safe: a background thread closes chunks on time, so a recorder
    that stops receiving still gets its last messages onto disk.
    """

    #: bytes held in memory while the disk refuses them before the writer gives up (``failed``) [bytes]
    MAX_HELD_BYTES = 256 * 1024 * 1024

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        namespace: str = "",
        flush_interval_s: float | None = DEFAULT_FLUSH_INTERVAL_S,
        flush_every: int | None = None,
        chunk_size: int = 768 * 1024,
        compression: str = "zstd",
    ) -> None:
        self.path = Path(path)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        # every check before the file is made (a refused flush_interval_s had left an open file
        # and a bag of its header only, which refused the next writer; a review)
        if compression not in comp:
            raise ValueError(f"compression must be one of {sorted(comp)}, not {compression!r}")
        if flush_interval_s is not None and not flush_interval_s > 0:
            raise ValueError("flush_interval_s must be > 0 or None")
        if self.path.exists() and any(self.path.iterdir()):
            raise FileExistsError(f"bag directory {str(self.path)!r} exists and is not empty")
        self.path.mkdir(parents=True, exist_ok=True)
        self.mcap_path, self.metadata_path = _bag_paths(self.path)
        self.namespace = namespace
        self.flush_interval_s = flush_interval_s
        #: chunk flushes that failed (e.g. disk full; their bytes are held and written at the next
        #: flush, up to MAX_HELD_BYTES), and the last error
        self.flush_errors = 0
        self.last_flush_error = ""
        self.flush_every = flush_every
        #: why the writer stopped (more than MAX_HELD_BYTES the disk refused), else ""
        self.failed = ""
        self._file = _HeldFile(self.mcap_path)
        # chunked, no data-section CRC: _write_definition writes records of its own beside the
        # writer's, which is right only while the writer's record builder is empty between its
        # calls (chunked mode) and no CRC runs over the data section (enable_data_crcs False)
        self._mcap = McapWriter(self._file, chunk_size=chunk_size, compression=comp[compression],
                                use_chunking=True, enable_data_crcs=False)
        self._mcap.start(profile="ros2", library=_LIBRARY)
        # Push the header to the kernel at once: even an instantly killed writer leaves a
        # file that is recognisably MCAP.
        self._file.flush()
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _TopicInfo] = {}
        self._lock = threading.Lock()
        self._unflushed = 0
        self._last_flush = time.monotonic()
        self._min_time: int | None = None
        self._max_time: int | None = None
        self._closed = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if flush_interval_s is not None:
            self._thread = threading.Thread(target=self._flush_loop, name="bag-flush", daemon=True)
            self._thread.start()

    # ---------------------------------------------------------------- topics
    def _name(self, topic: str) -> str:
        return _topics.absolute(topic, self.namespace)

    def add_topic(self, topic: str, msgtype: str | None = None, qos: QosSpec | None = None, *,
                  definition: bytes | None = None, channel_metadata: dict[str, str] | None = None) -> str:
        """Register a topic (done implicitly by the first write); returns its bag name.

        ``msgtype`` and ``qos`` default to the contract's for contract topics. ``definition``
        (the schema's ``ros2msg`` text) and ``channel_metadata`` (``offered_qos_profiles``,
        ``topic_type_hash``) are another bag's, stored as they are (:func:`recover`: a type
        not installed here, and the QoS and hash it was recorded with).
        """
        name = self._name(topic)
        with self._lock:
            if self._closed:  # as write(): its definitions would be held for a file already closed
                raise ValueError("bag is closed")
            if self.failed:
                raise OSError(self.failed)
            self._add_topic_locked(name, topic, msgtype, qos, definition, channel_metadata)
        return name

    def _add_topic_locked(self, name: str, topic: str, msgtype: str | None, qos: QosSpec | None,
                          definition: bytes | None = None, channel_metadata: dict[str, str] | None = None
                          ) -> _TopicInfo:
        info = self._topics.get(name)
        if info is not None:
            if msgtype is not None and msgtype != info.msgtype:
                raise ValueError(f"{name} was registered as {info.msgtype}, not {msgtype}")
            return info
        if msgtype is None:
            msgtype = _topics.message_type(topic)
        if qos is None:
            try:  # a contract topic under any namespace has the contract's QoS
                qos = qos_spec(_topics.split_namespace(name)[1])
            except (KeyError, ValueError):
                qos = QosSpec()
        schema_id = self._schemas.get(msgtype)
        if schema_id is None:
            text = definition if definition is not None else message_definition(msgtype).encode()
            schema_id = self._mcap.register_schema(msgtype, "ros2msg", text)
            self._schemas[msgtype] = schema_id
            self._write_definition(Schema(id=schema_id, name=msgtype, encoding="ros2msg", data=text))
        profiles = None
        if channel_metadata is not None and "offered_qos_profiles" in channel_metadata:
            metadata = dict(channel_metadata)
            digest = metadata.get("topic_type_hash", "")
            try:
                profiles = yaml.safe_load(metadata["offered_qos_profiles"]) or []
            except yaml.YAMLError:
                profiles = []
        else:
            digest = type_hash(msgtype)
            metadata = {
                "offered_qos_profiles": yaml.safe_dump([qos.to_rosbag2()], sort_keys=False).strip(),
                "topic_type_hash": digest,
            }
        channel_id = self._mcap.register_channel(name, "cdr", schema_id, metadata)
        self._write_definition(Channel(id=channel_id, topic=name, message_encoding="cdr", schema_id=schema_id,
                                       metadata=metadata))
        info = self._topics[name] = _TopicInfo(channel_id, msgtype, qos, digest, profiles=profiles)
        return info

    def _write_definition(self, record: Schema | Channel) -> None:
        """A copy of a schema or channel definition in the data section, outside the chunks.
        The MCAP writer puts a definition only into the chunk open when the topic is registered
        (and into the summary when the bag is closed), so in a bag left unclosed a first chunk
        that no longer decompresses took every channel registered with it, and every message
        on them after it was lost (a review: 0 of 100 kept). Between the writer's calls its
        stream is at a record boundary, and MCAP allows identical definitions more than once."""
        builder = RecordBuilder()
        record.write(builder)
        self._file.write(builder.end())

    # ---------------------------------------------------------------- writing
    def write(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        msgtype: str | None = None,
    ) -> None:
        """Append one message given as serialized CDR bytes (stored as is).

        topic : relative contract name (namespace is pushed) or absolute name.
        log_time_ns : receive / sample time [ns] (sim time in sim runs).
        publish_time_ns : send time [ns]; defaults to ``log_time_ns``.
        msgtype : "pkg/msg/Type"; defaults to the contract type of ``topic``.
        """
        name = self._name(topic)
        log_time_ns = int(log_time_ns)
        publish = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        for what, t in (("log_time_ns", log_time_ns), ("publish_time_ns", publish)):
            if not 0 <= t < 2**64:  # MCAP times are unsigned 64-bit: refused here, not when the chunk is written
                raise ValueError(f"{what} = {t} is out of range: must be >= 0 and < 2**64 [ns]")
        with self._lock:
            if self._closed:
                raise ValueError("bag is closed")
            if self.failed:
                raise OSError(self.failed)
            info = self._topics.get(name) or self._add_topic_locked(name, topic, msgtype, None)
            if msgtype is not None and msgtype != info.msgtype:
                raise ValueError(f"{name} was registered as {info.msgtype}, not {msgtype}")
            self._mcap.add_message(
                channel_id=info.channel_id,
                log_time=log_time_ns,
                data=bytes(data),
                publish_time=publish,
                sequence=info.count,
            )
            info.count += 1
            self._min_time = log_time_ns if self._min_time is None else min(self._min_time, log_time_ns)
            self._max_time = log_time_ns if self._max_time is None else max(self._max_time, log_time_ns)
            self._unflushed += 1
            if (self.flush_every is not None and self._unflushed >= self.flush_every) or (
                self.flush_interval_s is not None
                and time.monotonic() - self._last_flush >= self.flush_interval_s
            ):
                self._flush_locked()

    def write_message(self, topic: str, msg: Any, stamp_ns: int, publish_time_ns: int | None = None) -> None:
        """Serialize ``msg`` with rclpy (:func:`serialize`; no rclpy.init needed) and
        :meth:`write` it with log time ``stamp_ns``; the type is taken from the message."""
        self.write(topic, serialize(msg), stamp_ns, publish_time_ns, _msgtype_of(msg))

    def flush(self) -> None:
        """Close the open chunk and hand everything to the kernel."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def _flush_locked(self) -> None:
        """Close the open chunk and put what is held on disk. A failure is counted, not
        raised: the bytes are held for the next flush (the chunk's messages are not lost while
        the disk is full, nor the file broken), unless more than :attr:`MAX_HELD_BYTES` are
        held; then the writer stops (``failed``), the file on disk readable to its last
        flush, and every message after it is refused with the reason."""
        self._unflushed = 0
        self._last_flush = time.monotonic()
        try:
            self._mcap.flush()
        except OSError as exc:
            self.flush_errors += 1
            self.last_flush_error = repr(exc)
            if self._file.held > self.MAX_HELD_BYTES:
                self.failed = (f"{self._file.held} bytes could not be written to {self.mcap_path} "
                               f"({self.last_flush_error}); the bag ends at its last flush")

    def _flush_loop(self) -> None:
        assert self.flush_interval_s is not None
        # Wake at half the interval so a chunk is never older than the interval on disk
        # even when the wake-up is late by up to half of it.
        while not self._stop.wait(self.flush_interval_s / 2):
            with self._lock:
                if (
                    not self._closed
                    and self._unflushed
                    and time.monotonic() - self._last_flush >= self.flush_interval_s / 2
                ):
                    try:
                        self._flush_locked()
                    except Exception as exc:  # noqa: BLE001 - not a disk error (those are held): keep the thread, say so
                        self.flush_errors += 1
                        self.last_flush_error = repr(exc)

    @property
    def held_bytes(self) -> int:
        """Bytes written but not on disk yet, held after a failed flush (a full disk) [bytes]."""
        return self._file.held

    # ---------------------------------------------------------------- closing
    @property
    def message_count(self) -> int:
        return sum(i.count for i in self._topics.values())

    def close(self) -> None:
        """Finish the MCAP (rosbag2 metadata record, summary, footer) and write
        metadata.yaml. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            info = self._metadata()
            try:
                if self.failed:  # its summary would index what is not on disk: the file stays as a crash leaves it
                    raise OSError(self.failed)
                self._mcap.add_metadata(
                    "rosbag2",
                    {"serialized_metadata": yaml.safe_dump(info, sort_keys=False), "ROS_DISTRO": ROS_DISTRO},
                )
                self._mcap.finish()
            finally:  # a failed finish (a full disk) still leaves the chunks written and the file closed
                self._file.close()
            tmp = self.metadata_path.with_suffix(".yaml.tmp")
            tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
            tmp.replace(self.metadata_path)

    def _metadata(self) -> dict:
        start = self._min_time or 0
        duration = (self._max_time or 0) - start
        return _metadata_dict(
            self.mcap_path.name,
            start,
            duration,
            [(name, i.msgtype, i.profiles if i.profiles is not None else [i.qos.to_rosbag2()], i.type_hash, i.count)
             for name, i in self._topics.items()],
        )

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _metadata_dict(file_name: str, start: int, duration: int, rows: list[tuple]) -> dict:
    """rosbag2 ``rosbag2_bagfile_information`` (version 9)."""
    count = sum(r[4] for r in rows)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": int(duration)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": count,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": name,
                    "type": msgtype,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": profiles,
                    "type_description_hash": digest,
                },
                "message_count": n,
            }
            for name, msgtype, profiles, digest, n in rows
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [
            {
                "path": file_name,
                "starting_time": {"nanoseconds_since_epoch": int(start)},
                "duration": {"nanoseconds": int(duration)},
                "message_count": count,
            }
        ],
        "custom_data": {},
        "ros_distro": ROS_DISTRO,
    }


# ====================================================================== reading
@dataclasses.dataclass(frozen=True)
class RawMessage:
    """One stored message: absolute topic, type (the schema's name), times [ns], the bytes and
    their encoding."""

    topic: str
    msgtype: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    sequence: int = 0
    #: the channel's message encoding ("cdr" for ROS 2; "" when not known)
    encoding: str = ""
    #: the schema's text (``ros2msg``) and the channel's metadata as stored (b"" and None when not known)
    schema_data: bytes = b""
    channel_metadata: dict | None = dataclasses.field(default=None, compare=False)


def mcap_files(path: str | os.PathLike) -> list[Path]:
    """The MCAP file(s) of a bag directory (or ``[path]`` for a file), in split order: as
    ``metadata.yaml`` lists them, then any other ``*.mcap`` file of the directory (a split the
    metadata does not list: its half was silently left unread, a review), by name; without a
    readable ``metadata.yaml``, the directory's ``*.mcap`` files by name. A file too short to
    hold even the MCAP magic holds no record and is left out (a recorder killed just after
    a split leaves an empty newest file, which had refused the whole bag)."""
    p = Path(path)
    if p.is_file():
        return [p]
    files: list[Path] = []
    meta = p / "metadata.yaml"
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            files = [p / Path(f).name for f in info["relative_file_paths"]]
        except (OSError, UnicodeDecodeError, yaml.YAMLError, TypeError, KeyError):
            files = []  # a damaged metadata.yaml (empty, cut off, edited): the data is in the .mcap files
    files += [f for f in sorted(p.glob("*.mcap"), key=lambda f: (len(f.name), f.name)) if f not in files]
    return [f for f in files if not (f.is_file() and f.stat().st_size < len(_MAGIC))]


def _storage_problem(p: Path) -> str:
    """Why a rosbag2 bag at ``p`` is not one kitetrack reads (its storage or compression), in
    one line; "" when none is known (a review: a sqlite3 bag was "not an MCAP file")."""
    if p.is_file():
        return (f"{p} is a rosbag2 sqlite3 file: kitetrack reads MCAP bags; convert it with `ros2 bag convert` "
                "(storage_id: mcap)") if p.suffix == ".db3" else ""
    info = {}
    try:
        info = yaml.safe_load((p / "metadata.yaml").read_text())["rosbag2_bagfile_information"] or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError, TypeError, KeyError):
        pass
    storage = info.get("storage_identifier") if isinstance(info, dict) else None
    if (storage not in (None, "mcap")) or (storage is None and not any(p.glob("*.mcap")) and any(p.glob("*.db3"))):
        return (f"{p} is a rosbag2 bag in {storage or 'sqlite3'} storage: kitetrack reads MCAP bags; convert it "
                "with `ros2 bag convert` (storage_id: mcap)")
    if isinstance(info, dict) and str(info.get("compression_mode", "") or "").lower() == "file":
        return (f"{p} is compressed by file ({info.get('compression_format') or 'zstd'}): decompress it first "
                "(`ros2 bag decompress`, or the format's own tool on each file)")
    return ""


def check_bag(path: str | os.PathLike) -> list[Path]:
    """The bag's MCAP files; ValueError (one line) when ``path`` holds none or a file does
    not start with the MCAP magic (a text file named ``.mcap``, an empty directory)."""
    problem = _storage_problem(Path(path))
    if problem:
        raise ValueError(problem)
    files = mcap_files(path)
    if not files:
        raise ValueError(f"{path} holds no .mcap file: not a bag")
    for f in files:
        try:
            with open(f, "rb") as fh:
                head = fh.read(len(_MAGIC))
        except OSError as exc:
            raise ValueError(f"{f} cannot be read: {exc.strerror or exc}") from None
        if head != _MAGIC:
            raise ValueError(f"{f} is not an MCAP file (no MCAP magic at its start)")
    return files


def is_complete(path: str | os.PathLike) -> bool:
    """True when the bag has MCAP files and every one ends with a footer and magic (closed cleanly)."""
    files = mcap_files(path)
    if not files:
        return False
    for f in files:
        with open(f, "rb") as fh:
            fh.seek(0, io.SEEK_END)
            if fh.tell() < 2 * len(_MAGIC) + 37:
                return False
            fh.seek(-len(_MAGIC), io.SEEK_END)
            if fh.read() != _MAGIC:
                return False
    return True


def _scan(fh, damaged: list[str] | None = None, name: str = "",
          known: tuple[dict, dict] | None = None) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """Linear scan of a possibly truncated MCAP: yields messages of every complete
    record (in file order) and stops quietly at the first incomplete one. A chunk whose
    bytes do not match its CRC (or do not decompress) is skipped and the scan goes on, its
    length being intact (it had stopped there, the chunks after it lost too; a review), and
    said in ``damaged``. ``known``: the schemas and channels of the file's summary (a closed
    file), so that a damaged first chunk, which holds every channel's definition, does not
    leave every message after it without one (a review: 0 of 100 messages kept)."""
    schemas: dict[int, Schema] = dict(known[0]) if known else {}
    channels: dict[int, Channel] = dict(known[1]) if known else {}
    reader = StreamReader(fh, emit_chunks=True, validate_crcs=False)
    records = reader.records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except Exception:  # McapError/EndOfFile or garbage: the truncated tail, or a length destroyed
            return
        if isinstance(record, Chunk):
            try:
                inner = breakup_chunk(record, validate_crc=True)
            except Exception as exc:  # noqa: BLE001 - a bad CRC, a chunk that does not decompress
                if damaged is not None:
                    damaged.append(f"{name}: the chunk of log times {record.message_start_time}-{record.message_end_time} ns "
                                   f"({type(exc).__name__})")
                try:  # its definitions, if it still decompresses (the channels of the chunks after it); no message
                    inner = [r for r in breakup_chunk(record, validate_crc=False) if isinstance(r, (Schema, Channel))]
                except Exception:  # noqa: BLE001 - nothing to take from it
                    continue
        else:
            inner = [record]
        for rec in inner:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                channel = channels.get(rec.channel_id)
                if channel is not None:
                    yield schemas.get(channel.schema_id), channel, rec


def _summary_definitions(fh) -> tuple[dict, dict] | None:
    """The schemas and channels of a closed file's summary section (None without one), the
    file's position left at its start."""
    try:
        summary = make_reader(fh).get_summary()
    except Exception:  # noqa: BLE001 - no summary, or a damaged one: the chunks' own definitions
        summary = None
    finally:
        fh.seek(0)
    return (summary.schemas, summary.channels) if summary is not None else None


def _damaged(f: Path, exc: Exception) -> ValueError:
    """The one-line error for an MCAP file whose records the reader could not decode."""
    why = f"{type(exc).__name__}: {str(exc).splitlines()[0]}" if str(exc) else type(exc).__name__
    return ValueError(f"{f} is damaged: a record does not decode or its CRC does not match ({why}); "
                      "kite_msgs_py.bag.recover() keeps the rest")


def bag_topics(path: str | os.PathLike) -> set[str]:
    """The topic names a bag's messages are on: from the summary of a complete file (no
    message read), by a scan of a truncated one."""
    out: set[str] = set()
    for f in mcap_files(path):
        if is_complete(f):
            try:
                with open(f, "rb") as fh:
                    summary = make_reader(fh, validate_crcs=True).get_summary()
            except Exception as exc:  # noqa: BLE001 - as read_messages: one line naming the file
                raise _damaged(f, exc) from None
            if summary is not None:
                counts = summary.statistics.channel_message_counts if summary.statistics else None
                out.update(c.topic for i, c in summary.channels.items() if counts is None or counts.get(i, 0))
                continue
        out.update(m.topic for m in read_messages(f))
    return out


def read_messages(
    path: str | os.PathLike, topics: Iterable[str] | None = None, *, damaged: list[str] | None = None,
    scan: bool = False,
) -> Iterator[RawMessage]:
    """Every message of a bag directory or MCAP file, raw.

    A complete file is read through its index, in log-time order, every chunk's CRC checked
    (it was not: a flipped bit gave changed bytes silently, in a third of the positions
    tried; a review). A truncated one (writer killed) is scanned linearly in file order up to
    its last complete chunk; sort by ``log_time_ns`` if order matters. ``topics``: absolute
    names to keep (default all). A complete file with a record that does not decode or a CRC
    that does not match raises ValueError, one line naming the file; a scan skips such a
    chunk and goes on, and says so in ``damaged`` (a list, when given). ``scan``: scan
    complete files too (what :func:`recover` falls back to).
    """
    wanted = None if topics is None else set(topics)
    for f in mcap_files(path):
        complete = is_complete(f) and not scan
        with open(f, "rb") as fh:
            if complete:
                source = make_reader(fh, validate_crcs=True).iter_messages(topics=wanted, log_time_order=True)
            else:
                source = _scan(fh, damaged, f.name, _summary_definitions(fh) if scan else None)
            source = iter(source)
            while True:
                try:  # only the reading: what a consumer throws in is its own
                    schema, channel, message = next(source)
                except StopIteration:
                    break
                except Exception as exc:  # noqa: BLE001 - the mcap reader's errors on damaged bytes vary
                    raise _damaged(f, exc) from None
                if wanted is not None and channel.topic not in wanted:
                    continue
                yield RawMessage(
                    topic=channel.topic,
                    msgtype=schema.name if schema is not None else "",
                    log_time_ns=message.log_time,
                    publish_time_ns=message.publish_time,
                    data=message.data,
                    sequence=message.sequence,
                    encoding=channel.message_encoding,
                    schema_data=schema.data if schema is not None else b"",
                    channel_metadata=channel.metadata,
                )


def ros2_type_name(msgtype: str) -> str:
    """``pkg/msg/Type`` for a ROS 2 message type, also when a bag's schema names it ``pkg/Type``
    (as some tools do); any other name as it is."""
    if msgtype.count("/") == 1:
        package, name = msgtype.split("/")
        return f"{package}/msg/{name}"
    return msgtype


def message_class(msgtype: str):
    """The rclpy message class of ``msgtype`` (``pkg/msg/Type`` or ``pkg/Type``); ImportError
    or AttributeError when it is not installed, ValueError for a name that is no ROS 2 type's."""
    parts = ros2_type_name(msgtype).split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"{msgtype!r} is not a ROS 2 message type name (pkg/msg/Type)")
    pkg, ns, name = parts
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


class BagReader:
    """Iterate a bag as ``(topic, stamp_ns, value)``.

    ``stamp_ns`` is the log time [ns]: the recorder's receive time (in a kite-fly sim bag the
    sample time of contract topics; in a hardware bag not the header stamp). ``decode``:
    ``"message"`` (rclpy message objects; no rclpy.init needed), ``"dict"`` (plain dicts
    via :func:`kite_msgs_py.conversions.msg_to_dict`, stamps as int ns) or ``"raw"``
    (CDR bytes). ``topics`` may be relative contract names (``namespace`` is pushed) or
    absolute. Truncated bags are read as far as they are complete.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        topics: Iterable[str] | None = None,
        decode: str = "message",
        namespace: str = "",
    ):
        if decode not in ("message", "dict", "raw"):
            raise ValueError("decode must be 'message', 'dict' or 'raw'")
        self.path = Path(path)
        self.topics = None if topics is None else [_topics.absolute(t, namespace) for t in topics]
        self.decode = decode

    @property
    def complete(self) -> bool:
        return is_complete(self.path)

    def __iter__(self) -> Iterator[tuple[str, int, Any]]:
        if self.decode == "raw":
            for m in read_messages(self.path, self.topics):
                yield m.topic, m.log_time_ns, m.data
            return
        from rclpy.serialization import deserialize_message

        to_dict = None
        if self.decode == "dict":
            from .conversions import msg_to_dict as to_dict
        classes: dict[str, Any] = {}
        for m in read_messages(self.path, self.topics):
            if m.encoding != "cdr":  # a ROS 1 channel's bytes are no ROS 2 message (a review)
                raise ValueError(f"{m.topic} holds {m.msgtype} in {m.encoding or 'an unknown'} encoding, not ROS 2's "
                                 "CDR: read it with decode='raw', or leave the topic out (topics=...)")
            cls = classes.get(m.msgtype)
            if cls is None:
                try:
                    cls = classes[m.msgtype] = message_class(m.msgtype)
                except (ImportError, AttributeError, ValueError):  # (a ModuleNotFoundError part-way through; a review)
                    raise ValueError(f"{m.topic} holds {m.msgtype}, a type not installed here (a driver's own?): "
                                     "read it with decode='raw', or leave the topic out (topics=...)") from None
            msg = deserialize_message(m.data, cls)
            yield m.topic, m.log_time_ns, (to_dict(msg) if to_dict else msg)


# ====================================================================== repair
def recover(path: str | os.PathLike, out: str | os.PathLike | None = None) -> int:
    """Rewrite a bag whose writer died, or whose bytes were damaged, into a complete, indexed
    bag; returns the number of messages kept.

    ``path`` is the bag directory (or an .mcap file). The readable messages are written,
    unchanged (same bytes and times, each topic's schema text, QoS and type hash as stored,
    so a driver's own type not installed here is kept), to the bag directory ``out``
    (default: ``<bag or file stem>-recovered`` beside it); the source is left untouched. A
    complete file whose index or a chunk's CRC is damaged is scanned instead, its damaged
    chunks left out, and so are the messages of a channel whose schema was only in a damaged
    chunk (bags written before BagWriter copied definitions outside the chunks). ``out``
    appears only when all is written (a failed recovery left an
    empty, complete-looking bag that blocked the next try; a review).
    """
    src = Path(path)
    stem = src.stem if src.is_file() else src.name
    dst = Path(out) if out is not None else src.with_name(stem + "-recovered")
    if dst.exists() and any(dst.iterdir()):
        raise FileExistsError(f"bag directory {str(dst)!r} exists and is not empty")
    try:
        messages = list(read_messages(src))
    except ValueError:  # a complete file with damaged bytes: what a scan can still read
        messages = list(read_messages(src, scan=True))
    # a channel whose schema went with a damaged chunk (a bag written before the definitions
    # were copied outside the chunks) has no type to write its messages under: left out (it
    # had raised a traceback; a review)
    messages = [m for m in messages if m.msgtype or m.schema_data]
    messages.sort(key=lambda m: m.log_time_ns)
    staging = dst.with_name(f".{dst.name}.recovering")  # beside it: the rename stays on one file system
    if staging.exists():
        shutil.rmtree(staging)
    tmp = staging / dst.name  # the MCAP file is named after its directory, as rosbag2 names it
    try:
        with BagWriter(tmp, flush_interval_s=None) as writer:
            registered = set()
            for m in messages:
                if m.topic not in registered and (m.schema_data or m.channel_metadata):
                    writer.add_topic(m.topic, m.msgtype, definition=m.schema_data or None,
                                     channel_metadata=m.channel_metadata)
                registered.add(m.topic)
                writer.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns, m.msgtype)
        if dst.exists():
            dst.rmdir()
        tmp.rename(dst)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return len(messages)
