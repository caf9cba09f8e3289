"""Helpers to build ``/diagnostics`` messages (there is no diagnostic_updater here).

Each node publishes one ``diagnostic_msgs/DiagnosticArray`` holding one
``DiagnosticStatus`` per node, named ``kitetrack/<node>``, with its level (OK, WARN,
ERROR, STALE), a one-line reason and its counters as key-value pairs. Publish at least
once a second and whenever the level changes.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .conversions import make_header, ns_from_time

__all__ = ["OK", "WARN", "ERROR", "STALE", "LEVEL_NAMES", "status", "array", "status_to_dict", "status_name", "array_stamp_ns"]

# Levels are bytes on the wire; rclpy exposes them as bytes constants.
OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}
_BY_NAME = {v: k for k, v in LEVEL_NAMES.items()}


def status_name(node: str) -> str:
    """Status name of a node: ``kitetrack/<node>``."""
    return f"kitetrack/{node}"


def _level(level: Any) -> bytes:
    if isinstance(level, str):
        try:
            return _BY_NAME[level.upper()]
        except KeyError:
            raise ValueError(f"unknown diagnostic level {level!r}") from None
    if isinstance(level, int):
        return bytes([level])
    return level


def _text(value: Any) -> str:
    # repr keeps floats exact and readable; bools in lower case like YAML/ROS.
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def status(
    node: str,
    level: Any,
    message: str,
    values: Mapping[str, Any] | None = None,
    hardware_id: str = "",
) -> DiagnosticStatus:
    """One DiagnosticStatus.

    level : OK/WARN/ERROR/STALE constant, its name ("ERROR"), or 0..3.
    message : short human reason ("no complete measurement set for 0.62 s").
    values : counters and figures, rendered as strings in insertion order.
    """
    return DiagnosticStatus(
        level=_level(level),
        name=status_name(node),
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=_text(v)) for k, v in (values or {}).items()],
    )


def array(stamp_ns: int, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    """DiagnosticArray stamped ``stamp_ns`` [ns] (node clock: sim time in sim runs)."""
    return DiagnosticArray(header=make_header(stamp_ns, ""), status=list(statuses))


def status_to_dict(s: DiagnosticStatus) -> dict[str, Any]:
    """``{"level": "ERROR", "name": ..., "message": ..., "hardware_id": ..., "values": {key: str}}``
    (``hardware_id``: kitetrack's nodes put their fully qualified name there)."""
    level = s.level if isinstance(s.level, bytes) else bytes([s.level])
    return {
        "level": LEVEL_NAMES.get(level, repr(level)),
        "name": s.name,
        "message": s.message,
        "hardware_id": s.hardware_id,
        "values": {kv.key: kv.value for kv in s.values},
    }


def array_stamp_ns(a: DiagnosticArray) -> int:
    return ns_from_time(a.header.stamp)
