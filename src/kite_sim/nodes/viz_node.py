"""``kite-viz``: a view of a flight for RViz 2 or Foxglove, from the contract topics alone.

It reads what any kitetrack graph publishes — the measurement set's position and attitude,
the controller's reference point and its latched reference path — and republishes it in
the shapes viewers display, in metres in the ``ground`` frame (set RViz's fixed frame to
``ground``; no TF is needed):

=========================  ===============================  =====================================
``viz/kite_pose``          geometry_msgs/PoseStamped        r [m] and the attitude (body → ground)
``viz/kite_trail``         nav_msgs/Path                    r over the last ``viz.trail_duration``
``viz/reference_path``     nav_msgs/Path (latched)          the reference curve γ_t scaled to |r|
``viz/reference_point``    geometry_msgs/PointStamped       γ_t·|r| of the set it answers
``viz/markers``            visualization_msgs/MarkerArray   ground station, line of sight to the kite
=========================  ===============================  =====================================

The controller flies on the unit sphere (γ = r/|r|); the view puts the reference on the
sphere of the kite's distance, and sends the path again when |r| has changed by more than
``viz.rescale_tolerance`` (reel-out). It works the same against the simulated graph,
``kite-replay`` of a bag, or hardware: it only listens. Every output is stamped with the
stamp of the measurement set it comes from, so a recorded view lines up with the data.

Not part of the loop: nothing waits for it, and a bad or missing message only leaves the
view as it was (counted on ``/diagnostics``). The pure core, :class:`FlightView`, imports
without rclpy and is tested without it.

Usage::

    kite-viz                                   # beside kite-fly --transport ros, a replay or hardware
    kite-viz --ros-args -r __ns:=/kite1 -p viz.trail_duration:=60.0
    kite-fly --viz ...                         # kite-fly starts it in its graph
    kite-viz --bag runs/latest                 # no ROS graph (the message packages all the same): the view of a recorded flight, in runs/latest/view
                                               # (a flight flown with --viz has its view in its bag already)
    kite-viz --rviz-config > kite.rviz         # RViz 2's setup of the view (src/kite_sim/kitetrack.rviz) ...
    kite-viz --rviz-config --namespace /kite1 > kite1.rviz   # ... for the kite under /kite1
    rviz2 -d kite.rviz
"""

from __future__ import annotations

import collections
import dataclasses
import math
import pathlib
import struct
import sys
import time

import numpy as np

from kite_msgs_py import conversions as cv
from kite_msgs_py import diagnostics as dg
from kite_msgs_py import qos, topics
from kite_msgs_py.config import Config, param
from kite_msgs_py.frames import quaternion_is_unit

from . import NODE_OPTIONS, Diagnostics, declare_config, node_main, print_help, spin

__all__ = ["NODE_NAME", "RVIZ_CONFIG", "VizConfig", "KiteTrail", "KiteState", "FlightView", "Markers", "ViewEncoder",
           "VizNode", "view_bag", "main"]

NODE_NAME = "kite_viz"
#: an RViz 2 configuration showing every viz/* topic (``rviz2 -d RVIZ_CONFIG``)
RVIZ_CONFIG = pathlib.Path(__file__).resolve().parent.parent / "kitetrack.rviz"


def rviz_config(namespace: str = "") -> str:
    """:data:`RVIZ_CONFIG`'s text with its topics under ``namespace`` (``/kite1``: the view of
    the kite-viz started with ``-r __ns:=/kite1``, the sim's tether too); "" or "/": as it is.
    A namespace that is no ROS 2 name raises ValueError (one line)."""
    from rclpy.validate_namespace import validate_namespace

    from kite_msgs_py import topics

    text = RVIZ_CONFIG.read_text()
    if not namespace.strip("/"):
        return text
    ns = "/" + namespace.strip("/")
    try:  # rclpy's rule, as kite-operator judges its --namespace
        validate_namespace(ns)
    except Exception:  # noqa: BLE001 - rclpy's InvalidNamespaceException
        raise ValueError(f"{namespace!r} is not a ROS 2 namespace (names of letters, digits and _ joined by /, none "
                         "starting with a digit)") from None
    for topic in (*topics.VIZ_TOPICS, topics.SIM_TETHER):
        text = text.replace(f"Value: {topics.absolute(topic)}\n", f"Value: {topics.absolute(topic, ns)}\n")
    header = ("# Topic names are absolute (/viz/...); for a namespaced kite (kite-viz under /kite1):\n"
              "#   kite-viz --rviz-config --namespace /kite1 > kite1.rviz\n")
    return text.replace(header, f"# The topics of the kite under {ns} (kite-viz --rviz-config --namespace {ns}).\n", 1)
#: how far the stamps of a position and an attitude may lie behind the newest before the
#: half set is dropped [ns] (also: a stream restart, e.g. a replay looping)
_SYNC_HORIZON_NS = 1_000_000_000
#: most stamps held waiting for their other part
_MAX_PENDING = 64
_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time in little-endian CDR
_POINT = struct.Struct("<3d")
#: after SIGINT/SIGTERM, keep taking what arrives until nothing has for DRAIN_S, at most
#: ``viz.drain`` [s of wall time]
DRAIN_S = 0.5
#: |r| of this many recent sets is kept to scale the reference point answering each one
_RADII_KEPT = 64


@dataclasses.dataclass(frozen=True)
class VizConfig(Config):
    """Settings of ``kite-viz`` (parameters ``viz.*``)."""

    section = "viz"
    trail_duration: float = param(30.0, gt=0.0, le=3600.0, unit="s",
                                  doc="how much of the kite's path viz/kite_trail shows (by stamp)")
    trail_period: float = param(0.5, ge=0.0, le=60.0, unit="s",
                                doc="send viz/kite_trail at most this often, by stamp (0: with every set); a "
                                    "300-pose path per set would cost more than the rest of the view")
    rescale_tolerance: float = param(0.01, gt=0.0, le=1.0, unit="-",
                                     doc="send viz/reference_path again when |r| has changed by more than this "
                                         "fraction since it was last sent")
    line_width: float = param(0.5, gt=0.0, le=100.0, unit="m", doc="width of the line of sight in viz/markers")
    station_size: float = param(5.0, gt=0.0, le=1000.0, unit="m", doc="diameter of the ground station in viz/markers")
    drain: float = param(1.0, ge=0.0, le=60.0, unit="s",
                         doc="after SIGINT/SIGTERM, show what still arrives until nothing has for 0.5 s, at most this "
                             "long (kite-fly: 5 s, so a view that lags behind a fast sim catches up before the "
                             "recorder stops)")


class KiteTrail:
    """The kite's positions of the last ``duration_ns`` [ns] of stamps, oldest first.

    A stamp at or before the newest is ignored (the synchroniser lets none through, except
    after a restart, which :meth:`clear` handles); the window is measured from the newest
    stamp, so the trail of a replay at any speed is the same.
    """

    def __init__(self, duration_ns: int) -> None:
        if duration_ns <= 0:
            raise ValueError(f"trail duration {duration_ns} ns must be > 0")
        self.duration_ns = int(duration_ns)
        self._stamps: collections.deque[int] = collections.deque()
        self._points: collections.deque[tuple[float, float, float]] = collections.deque()

    def __len__(self) -> int:
        return len(self._stamps)

    def clear(self) -> None:
        self._stamps.clear()
        self._points.clear()

    def add(self, stamp_ns: int, position) -> None:
        """Append ``position`` (3,) [m] at ``stamp_ns`` and drop what is older than the window."""
        stamp_ns = int(stamp_ns)
        if self._stamps and stamp_ns <= self._stamps[-1]:
            return
        self._stamps.append(stamp_ns)
        self._points.append(tuple(float(c) for c in position))
        oldest = stamp_ns - self.duration_ns
        while self._stamps[0] < oldest:
            self._stamps.popleft()
            self._points.popleft()

    def points(self) -> np.ndarray:
        """(n, 3) [m], oldest first."""
        return np.array(self._points, dtype=np.float64).reshape(-1, 3)


@dataclasses.dataclass(frozen=True)
class KiteState:
    """What one complete (position, attitude) pair gives the view."""

    stamp_ns: int
    position: np.ndarray  #: r [m]
    attitude: np.ndarray  #: body → ground (x, y, z, w)
    #: the reference path scaled to this set's |r| [m], when it is to be sent again; else None
    reference_path: np.ndarray | None
    restart: bool  #: the stream restarted here (the trail starts over)
    send_trail: bool  #: the trail is due (``viz.trail_period`` since it was last sent, or a restart)
    #: (stamp, γ_t·|r| [m]) of the reference points that were waiting for this set (or older)
    reference_points: list = dataclasses.field(default_factory=list)


class FlightView:
    """The view's state, without ROS: feed it parts and the reference, read what to publish.

    Parameters
    ----------
    config : VizConfig
    """

    def __init__(self, config: VizConfig | None = None) -> None:
        self.config = config or VizConfig()
        self.trail = KiteTrail(round(self.config.trail_duration * 1e9))
        self._pending: dict[int, dict[str, np.ndarray]] = {}  # stamp -> the parts received so far
        self._released_ns: int | None = None  # stamp of the newest pair released
        self._restart = False  # a new stream began: the next usable state starts the trail over
        self._candidate: tuple[int, dict[str, np.ndarray]] | None = None  # a part far before the stream
        self._waiting_points: collections.deque[tuple[int, np.ndarray]] = collections.deque()  # γ_t before its set
        self._completed = 0
        self._radii: collections.OrderedDict[int, float] = collections.OrderedDict()
        self.reference_unit: np.ndarray | None = None  #: the reference curve on the unit sphere, (n, 3)
        self.reference_orientations: np.ndarray | None = None  #: its poses' quaternions, (n, 4)
        self._sent_radius: float | None = None  # |r| the reference path was last sent at
        self._trail_sent_ns: int | None = None  # stamp the trail was last sent at
        self.radius: float | None = None  #: |r| of the newest set [m]
        #: what was ignored, by reason (reported on /diagnostics)
        self.ignored = {"non_finite_position": 0, "zero_position": 0, "bad_attitude": 0, "bad_reference_path": 0,
                        "bad_reference_point": 0, "late_part": 0, "duplicate_part": 0, "unpaired_part": 0,
                        "unpaired_reference_point": 0, "bad_reference_orientation": 0}

    @property
    def sets(self) -> int:
        """Complete (position, attitude) pairs taken (usable or not)."""
        return self._completed

    def add_part(self, topic: str, stamp_ns: int, value) -> list[KiteState]:
        """Offer a position (3,) [m] or attitude (4,) at ``stamp_ns``; returns the usable
        states of the pairs this releases, oldest first.

        Pairs are released in stamp order: the view is not in lockstep, so when it lags, one
        topic's parts run ahead of the other's, and a pair that completes waits for an older
        one still missing its other part — until a complete pair lies more than
        ``_SYNC_HORIZON_NS`` of stamps beyond it (or ``_MAX_PENDING`` stamps are held): then
        the lone part is dropped and counted. A lone part more than the horizon *ahead* of a
        pair that completes is dropped too (a garbage stamp must not hold anything up), and
        only complete pairs move the view's time, so one such part changes nothing.

        A part at or before the newest pair released is late (counted). A whole pair more than
        the horizon before it starts a new stream (a replay looping): the view starts over
        from it; a lone old part only waits, alone, for its other half.
        """
        if topic not in (topics.POSITION, topics.ATTITUDE):
            raise ValueError(f"{topic!r} is neither {topics.POSITION} nor {topics.ATTITUDE}")
        stamp_ns = int(stamp_ns)
        value = np.asarray(value, dtype=np.float64)
        done = self._released_ns
        if done is not None and stamp_ns <= done:
            if stamp_ns >= done - _SYNC_HORIZON_NS:
                self.ignored["late_part"] += 1
                return []
            return self._old_part(topic, stamp_ns, value)
        parts = self._pending.setdefault(stamp_ns, {})
        if topic in parts:
            self.ignored["duplicate_part"] += 1
            return []
        parts[topic] = value
        if len(parts) == 2:  # a complete pair: stray lone parts far ahead of it go
            for stamp in [t for t, p in self._pending.items() if len(p) < 2 and t > stamp_ns + _SYNC_HORIZON_NS]:
                del self._pending[stamp]
                self.ignored["unpaired_part"] += 1
        return self._release()

    def _old_part(self, topic: str, stamp_ns: int, value: np.ndarray) -> list[KiteState]:
        """A part far before the newest pair released: a new stream if its pair completes."""
        candidate = self._candidate
        if candidate is None or candidate[0] != stamp_ns:
            if candidate is not None:
                self.ignored["unpaired_part"] += 1
            self._candidate = (stamp_ns, {topic: value})
            return []
        if topic in candidate[1]:
            self.ignored["duplicate_part"] += 1
            return []
        candidate[1][topic] = value
        self._candidate = None
        self.ignored["unpaired_part"] += sum(len(p) for p in self._pending.values())
        self._pending = {stamp_ns: candidate[1]}
        self._released_ns = None
        self._waiting_points.clear()
        self._restart = True  # reported with the first usable state of the new stream
        return self._release()

    def _release(self) -> list[KiteState]:
        out = []
        pending = self._pending
        while pending:
            oldest = min(pending)
            pair = pending[oldest]
            if len(pair) < 2:
                complete = [t for t, p in pending.items() if len(p) == 2]
                if (not complete or max(complete) - oldest <= _SYNC_HORIZON_NS) and len(pending) <= _MAX_PENDING:
                    break
                del pending[oldest]
                self.ignored["unpaired_part"] += 1
                continue
            del pending[oldest]
            self._released_ns = oldest
            self._completed += 1
            state = self._take(oldest, pair[topics.POSITION], pair[topics.ATTITUDE], self._restart)
            if state is not None:
                self._restart = False
                out.append(state)
        return out

    def _take(self, stamp_ns: int, r: np.ndarray, q: np.ndarray, restart: bool) -> KiteState | None:
        if r.shape != (3,) or not np.all(np.isfinite(r)):
            self.ignored["non_finite_position"] += 1
            return None
        with np.errstate(over="ignore"):  # (said below as a count, not as a RuntimeWarning on stderr)
            radius = float(np.linalg.norm(r))
        if not math.isfinite(radius):  # finite components whose length overflows (1e154 m): it scaled the view to NaN
            self.ignored["non_finite_position"] += 1
            return None
        if radius == 0.0:
            self.ignored["zero_position"] += 1
            return None
        if q.shape != (4,) or not quaternion_is_unit(q):
            self.ignored["bad_attitude"] += 1
            return None
        if restart:
            self.trail.clear()
            self._radii.clear()
            self._trail_sent_ns = None
        self.radius = radius
        self._radii[stamp_ns] = radius
        while len(self._radii) > _RADII_KEPT:
            self._radii.popitem(last=False)
        self.trail.add(stamp_ns, r)
        last = self._trail_sent_ns
        send_trail = last is None or stamp_ns - last >= round(self.config.trail_period * 1e9)
        if send_trail:
            self._trail_sent_ns = stamp_ns
        return KiteState(stamp_ns, r, q, self._reference_to_send(), restart, send_trail, self._points_due())

    def set_reference_path(self, points, orientations=None) -> np.ndarray | None:
        """Take the controller's reference curve (n, 3) on the unit sphere, and its poses'
        quaternions (n, 4) if any; returns it scaled to the newest |r| to send now (None
        before the first set, or when the curve is unusable: then the old one is kept)."""
        pts = np.asarray(points, dtype=np.float64)
        usable = pts.ndim == 2 and pts.shape[0] >= 2 and pts.shape[1] == 3 and bool(np.all(np.isfinite(pts)))
        if not usable or np.any(np.abs(np.linalg.norm(pts, axis=1) - 1.0) > 1e-6):
            self.ignored["bad_reference_path"] += 1
            return None
        quats = None if orientations is None else np.asarray(orientations, dtype=np.float64)
        if quats is not None and (quats.shape != (pts.shape[0], 4) or not all(quaternion_is_unit(q) for q in quats)):
            quats = None  # the points are good; their frames are not: identity poses
            self.ignored["bad_reference_orientation"] += 1
        self.reference_unit = pts
        self.reference_orientations = quats
        self._sent_radius = None
        return self._reference_to_send()

    @property
    def last_stamp_ns(self) -> int | None:
        """Stamp of the newest set taken [ns] (the view's time), None before the first."""
        return next(reversed(self._radii)) if self._radii else None

    def reference_point(self, stamp_ns: int, gamma_t) -> list[tuple[int, np.ndarray]]:
        """Take γ_t answering the set stamped ``stamp_ns``; returns the (stamp, γ_t·|r| [m])
        pairs that can be shown now. γ_t is scaled by the |r| of its own set: if that set has
        not been released yet (the controller answered before the view caught up), γ_t waits
        for it (:attr:`KiteState.reference_points`); a set that is gone or never came gives the
        newest |r|. A γ_t that is not a unit vector is ignored and counted."""
        g = np.asarray(gamma_t, dtype=np.float64)
        if g.shape != (3,) or not np.all(np.isfinite(g)) or abs(float(np.linalg.norm(g)) - 1.0) > 1e-6:
            self.ignored["bad_reference_point"] += 1
            return []
        stamp_ns = int(stamp_ns)
        if self._released_ns is None or stamp_ns > self._released_ns:
            self._waiting_points.append((stamp_ns, g))
            while len(self._waiting_points) > _MAX_PENDING:
                self._waiting_points.popleft()
                self.ignored["unpaired_reference_point"] += 1
            return []
        return self._scaled(stamp_ns, g)

    def _scaled(self, stamp_ns: int, g: np.ndarray) -> list[tuple[int, np.ndarray]]:
        radius = self._radii.get(stamp_ns, self.radius)
        return [] if radius is None else [(stamp_ns, g * radius)]

    def _points_due(self) -> list[tuple[int, np.ndarray]]:
        out = []
        waiting = self._waiting_points
        while waiting and waiting[0][0] <= self._released_ns:
            out += self._scaled(*waiting.popleft())
        return out

    def _reference_to_send(self) -> np.ndarray | None:
        if self.reference_unit is None or self.radius is None:
            return None
        sent = self._sent_radius
        if sent is not None and abs(self.radius - sent) <= self.config.rescale_tolerance * sent:
            return None
        self._sent_radius = self.radius
        return self.reference_unit * self.radius


class Markers:
    """``visualization_msgs/MarkerArray`` of the view: the ground station (a sphere at the
    origin, id 0) and the line of sight from it to the kite (id 1), namespace ``kitetrack``,
    frame ``ground``. The line is straight: the contract carries no tether shape. Built once;
    :meth:`at` moves the kite's end and the stamps (a Marker costs ~0.2 ms to build)."""

    def __init__(self, config: VizConfig) -> None:
        from geometry_msgs.msg import Point
        from visualization_msgs.msg import Marker, MarkerArray

        station = Marker(ns="kitetrack", id=0, type=Marker.SPHERE, action=Marker.ADD)
        station.header.frame_id = topics.FRAME_GROUND
        station.pose.orientation.w = 1.0
        station.scale.x = station.scale.y = station.scale.z = config.station_size
        station.color.r, station.color.g, station.color.b, station.color.a = 0.4, 0.4, 0.4, 1.0
        line = Marker(ns="kitetrack", id=1, type=Marker.LINE_LIST, action=Marker.ADD)
        line.header.frame_id = topics.FRAME_GROUND
        line.pose.orientation.w = 1.0
        line.scale.x = config.line_width
        line.color.r, line.color.g, line.color.b, line.color.a = 0.9, 0.9, 0.9, 0.8
        line.points = [Point(), Point()]
        self.message = MarkerArray(markers=[station, line])
        self._kite_end = line.points[1]
        self._template, self._stamp_offsets, self._point_offset = self._layout()

    def _layout(self) -> tuple[bytes, tuple[int, ...], int]:
        """The CDR of the array with zero padding (rclpy's serializer leaves its padding bytes
        uninitialised, so its output differs from call to call; rosbags' writes zeros), and
        where the two header stamps and the kite's end lie in it: found by encoding sentinel
        values once (~0.4 s with rosbags' type store, the first time in a process; here, not
        at the first set, where it would stall the view)."""
        from rclpy.serialization import serialize_message

        from kite_msgs_py.bag import _typestore

        msgtype = topics.VIZ_TYPES[topics.VIZ_MARKERS]
        stamp_ns, point = 123_456_789 * 1_000_000_000 + 987_654_321, (1.25e-300, -2.5e-299, 3.75e-298)
        store = _typestore()
        clean = bytes(store.serialize_cdr(store.deserialize_cdr(serialize_message(self.at(stamp_ns, point)), msgtype),
                                          msgtype))
        stamp_bytes = _STAMP.pack(*divmod(stamp_ns, 1_000_000_000))
        stamps = tuple(i for i in range(len(clean) - 7) if clean[i:i + 8] == stamp_bytes)
        point_at = clean.find(_POINT.pack(*point))
        if len(stamps) != 2 or point_at < 0 or clean.find(_POINT.pack(*point), point_at + 1) >= 0:
            raise RuntimeError("the marker array's CDR layout was not found")  # a changed message definition
        # the DDS payload is padded to a multiple of 4 bytes with zeros (533 -> 536 here): what a
        # subscriber, and so the ROS recorder, gets; the in-process bag then holds the same bytes
        return clean + b"\x00" * (-len(clean) % 4), stamps, point_at

    def at(self, stamp_ns: int, position):
        """The message for the kite at ``position`` (3,) [m], stamped ``stamp_ns``."""
        stamp = cv.time_from_ns(stamp_ns)
        for marker in self.message.markers:
            marker.header.stamp = stamp
        end = self._kite_end
        end.x, end.y, end.z = (float(c) for c in position)
        return self.message

    def cdr(self, stamp_ns: int, position) -> bytes:
        """CDR of :meth:`at`: the zero-padded template with the stamps and the kite's end
        written in (the same bytes for the same set, in any process; ~2 µs)."""
        buf = bytearray(self._template)
        sec_nsec = divmod(int(stamp_ns), 1_000_000_000)
        for offset in self._stamp_offsets:
            _STAMP.pack_into(buf, offset, *sec_nsec)
        _POINT.pack_into(buf, self._point_offset, *(float(c) for c in position))
        return bytes(buf)


class ViewEncoder:
    """The view's messages as (topic, CDR bytes): what ``kite-viz`` publishes and what the
    in-process runner records with ``--viz``, from the same :class:`FlightView` states, so
    both transports give the same view. Poses, paths and points are written with NumPy
    (``conversions.cdr_*``); the marker array through rclpy's serializer
    (:meth:`Markers.cdr`)."""

    def __init__(self, view: FlightView) -> None:
        self.view = view
        self._markers = Markers(view.config)

    def state(self, state: KiteState) -> list[tuple[str, bytes]]:
        """Everything one released set shows: its pose, the trail when due, the markers, the
        rescaled reference path when due, and the reference points waiting for it."""
        stamp = state.stamp_ns
        out = [(topics.VIZ_KITE_POSE, cv.cdr_pose_stamped(stamp, state.position, state.attitude))]
        if state.send_trail:
            out.append((topics.VIZ_KITE_TRAIL, cv.cdr_path(stamp, self.view.trail.points())))
        out.append((topics.VIZ_MARKERS, self._markers.cdr(stamp, state.position)))
        if state.reference_path is not None:
            out.append(self.reference_path(stamp, state.reference_path))
        return out + self.points(state.reference_points)

    def reference_path(self, stamp_ns: int, scaled: np.ndarray) -> tuple[str, bytes]:
        return topics.VIZ_REFERENCE_PATH, cv.cdr_path(stamp_ns, scaled, self.view.reference_orientations)

    # what the node, the in-process runner and view_bag feed the view, and what it shows then
    def part(self, topic: str, stamp_ns: int, value) -> list[tuple[str, bytes]]:
        """A position or attitude part (:meth:`FlightView.add_part`): the messages of the sets
        it releases."""
        return [x for state in self.view.add_part(topic, stamp_ns, value) for x in self.state(state)]

    def reference(self, stamp_ns: int, gamma_t) -> list[tuple[str, bytes]]:
        """γ_t answering the set ``stamp_ns`` (:meth:`FlightView.reference_point`)."""
        return self.points(self.view.reference_point(stamp_ns, gamma_t))

    def curve(self, stamp_ns: int, points, orientations=None) -> list[tuple[str, bytes]]:
        """The controller's reference curve (:meth:`FlightView.set_reference_path`): the scaled
        path, stamped with the newest set's stamp (``stamp_ns`` before any), once there is a
        kite to scale it to."""
        scaled = self.view.set_reference_path(points, orientations)
        return [] if scaled is None else [self.reference_path(self.view.last_stamp_ns or stamp_ns, scaled)]

    @staticmethod
    def points(points) -> list[tuple[str, bytes]]:
        return [(topics.VIZ_REFERENCE_POINT, cv.cdr_point_stamped(stamp, point)) for stamp, point in points]


def _curve_from_msg(msg) -> tuple[int, np.ndarray, list[tuple[float, float, float, float]]]:
    """(stamp [ns], points (n, 3), orientations (x, y, z, w)) of a ``nav_msgs/Path``."""
    stamp, points = cv.path_from_msg(msg)
    return stamp, points, [(p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w)
                           for p in msg.poses]


class VizNode:
    """The ``kite-viz`` node (see the module docstring)."""

    def __init__(self, stop, node=None) -> None:
        from rclpy.node import Node
        from geometry_msgs.msg import PointStamped, PoseStamped, QuaternionStamped
        from nav_msgs.msg import Path
        from visualization_msgs.msg import MarkerArray

        self.stop = stop
        self.node = node or Node(NODE_NAME, **NODE_OPTIONS)
        self.view = FlightView(declare_config(self.node, {"viz": VizConfig})["viz"])
        n = self.node
        self._pub_pose = n.create_publisher(PoseStamped, topics.VIZ_KITE_POSE, qos.qos_profile(topics.VIZ_KITE_POSE))
        self._pub_trail = n.create_publisher(Path, topics.VIZ_KITE_TRAIL, qos.qos_profile(topics.VIZ_KITE_TRAIL))
        self._pub_path = n.create_publisher(Path, topics.VIZ_REFERENCE_PATH,
                                            qos.qos_profile(topics.VIZ_REFERENCE_PATH))
        self._pub_point = n.create_publisher(PointStamped, topics.VIZ_REFERENCE_POINT,
                                             qos.qos_profile(topics.VIZ_REFERENCE_POINT))
        self._pub_markers = n.create_publisher(MarkerArray, topics.VIZ_MARKERS, qos.qos_profile(topics.VIZ_MARKERS))
        self._subs = [
            n.create_subscription(PointStamped, topics.POSITION, self._on_position, qos.qos_profile(topics.POSITION)),
            n.create_subscription(QuaternionStamped, topics.ATTITUDE, self._on_attitude,
                                  qos.qos_profile(topics.ATTITUDE)),
            n.create_subscription(PointStamped, topics.REFERENCE, self._on_reference, qos.qos_profile(topics.REFERENCE)),
            n.create_subscription(Path, topics.REFERENCE_PATH, self._on_reference_path,
                                  qos.qos_profile(topics.REFERENCE_PATH)),
        ]
        self.encoder = ViewEncoder(self.view)
        self._pubs = {topics.VIZ_KITE_POSE: self._pub_pose, topics.VIZ_KITE_TRAIL: self._pub_trail,
                      topics.VIZ_REFERENCE_PATH: self._pub_path, topics.VIZ_REFERENCE_POINT: self._pub_point,
                      topics.VIZ_MARKERS: self._pub_markers}
        self._cpu_first = 0.0  # process CPU time when the first set was shown [s]
        self._callbacks = 0  # messages taken (the drain at shutdown waits until they stop coming)
        self.counters = {"poses": 0, "trails": 0, "reference_paths": 0, "reference_points": 0, "callback_errors": 0}
        self.diag = Diagnostics(n, "viz")
        n.get_logger().info(f"kite-viz: viewing {n.resolve_topic_name(topics.POSITION)} in frame "
                            f"'{topics.FRAME_GROUND}' on {n.resolve_topic_name('viz')}/*")

    # ------------------------------------------------------------------ callbacks
    def _guarded(self, fn, msg) -> None:
        self._callbacks += 1
        try:
            fn(msg)
        except Exception as exc:  # noqa: BLE001 - a view must never take the node down
            self.counters["callback_errors"] += 1
            self.node.get_logger().error(f"kite-viz: message ignored: {exc!r}", throttle_duration_sec=1.0)

    def _on_position(self, msg) -> None:
        self._guarded(lambda m: self._take(topics.POSITION, cv.stamp_ns(m), cv.vector_from_msg(m)), msg)

    def _on_attitude(self, msg) -> None:
        self._guarded(lambda m: self._take(topics.ATTITUDE, cv.stamp_ns(m), cv.quaternion_from_msg(m)), msg)

    def _take(self, topic: str, stamp_ns: int, value: np.ndarray) -> None:
        messages = self.encoder.part(topic, stamp_ns, value)
        if messages and self.counters["poses"] == 0:
            self._cpu_first = time.process_time()
        self._send(messages)

    _COUNTED = {topics.VIZ_KITE_POSE: "poses", topics.VIZ_KITE_TRAIL: "trails",
                topics.VIZ_REFERENCE_PATH: "reference_paths", topics.VIZ_REFERENCE_POINT: "reference_points"}

    def _send(self, messages) -> None:
        for topic, data in messages:
            self._pubs[topic].publish(data)
            counter = self._COUNTED.get(topic)
            if counter is not None:
                self.counters[counter] += 1

    def _on_reference_path(self, msg) -> None:
        self._guarded(lambda m: self._send(self.encoder.curve(*_curve_from_msg(m))), msg)

    def _on_reference(self, msg) -> None:
        self._guarded(lambda m: self._send(self.encoder.reference(cv.stamp_ns(m), cv.vector_from_msg(m))), msg)

    # ------------------------------------------------------------------ diagnostics, run
    def _status(self) -> tuple[int, str]:
        ignored = sum(self.view.ignored.values()) + self.counters["callback_errors"]
        level, message = (dg.WARN, f"{ignored} message(s) ignored") if ignored else (dg.OK, "viewing")
        if self.view.reference_unit is None:
            message += "; no reference path yet"
        return level, message

    def poll(self) -> None:
        """``/diagnostics`` at least every second of wall time and when the level changes,
        whether sets arrive or not (a view that shows nothing must still say why)."""
        level, _ = self._status()
        if self.diag.due_wall(level):
            self._publish_diagnostics(self.node.get_clock().now().nanoseconds)

    def _publish_diagnostics(self, stamp_ns: int) -> None:
        level, message = self._status()
        values = {"sets": self.view.sets, **self.counters, **{f"ignored_{k}": v for k, v in self.view.ignored.items()}}
        if self.view.radius is not None:
            values["distance_m"] = round(self.view.radius, 3)
        self.diag.publish(stamp_ns, level, message, values)

    def run(self, executor) -> int:
        spin(executor, lambda: bool(self.stop), self.poll, wait_s=0.1)
        # what has arrived is still shown: a recorder stopped after the view gets all of it.
        # Until nothing has come for DRAIN_S (a view that lags has a backlog), at most viz.drain.
        start = time.monotonic()
        quiet_since, seen = start, self._callbacks
        while time.monotonic() - quiet_since < DRAIN_S and time.monotonic() - start < self.view.config.drain:
            executor.spin_once(timeout_sec=0.02)
            if self._callbacks != seen:
                quiet_since, seen = time.monotonic(), self._callbacks
        shown = self.counters["poses"]
        per_set = (f", {(time.process_time() - self._cpu_first) / (shown - 1) * 1e3:.2f} ms of CPU per set after the "
                   "first" if shown > 1 else "")
        self.node.get_logger().info(f"kite-viz: {shown} sets shown{per_set}")
        return 0


def view_bag(source, out, namespace: str | None = None,
             config: VizConfig | None = None) -> tuple[dict[str, int], dict[str, int]]:
    """Write the view of a recorded flight (any kitetrack bag: sim, replay or hardware) to a
    new bag ``out``: the same :class:`FlightView` and :class:`ViewEncoder` as the node, fed
    the bag's positions, attitudes, references and reference path in log-time order, each
    output logged at the log time of the message it comes from. ``sim/tether`` is copied as
    it is. No ROS graph is needed. Returns (messages written per topic, what the view
    ignored, by reason, as :attr:`FlightView.ignored`).

    ``namespace``: the kite to view when the bag holds several (``/kite1``); None: the only
    one. Raises ValueError when the bag already holds a view, holds no positions, or holds
    several kites and none was chosen."""
    from nav_msgs.msg import Path
    from rclpy.serialization import deserialize_message

    from kite_msgs_py.bag import BagWriter, is_complete, read_messages

    wanted = {topics.POSITION, topics.ATTITUDE, topics.REFERENCE, topics.REFERENCE_PATH, topics.SIM_TETHER}
    split: dict[str, tuple[str, str]] = {}
    messages = []
    for m in read_messages(source):  # only what the view reads is kept (a long bag is mostly other topics)
        ns_rel = split.get(m.topic) or split.setdefault(m.topic, topics.split_namespace(m.topic))
        if ns_rel[1] in wanted:
            messages.append(m)
    if not is_complete(source):  # a truncated bag is read in file order
        messages.sort(key=lambda m: m.log_time_ns)
    namespace = topics.kite_namespace(split, namespace)
    if namespace is None:
        raise ValueError(f"the bag holds no {topics.POSITION}: nothing to view")
    if any(ns == namespace and rel in topics.VIZ_TYPES for ns, rel in split.values()):
        raise ValueError(f"{source} already holds the view (viz/*): open it as it is")
    view = FlightView(config)
    encoder = ViewEncoder(view)
    counts: collections.Counter = collections.Counter()
    with BagWriter(out, namespace=namespace, flush_interval_s=None) as bag:
        for m in messages:
            ns, rel = split[m.topic]
            if ns != namespace:
                continue
            t = m.log_time_ns
            if rel == topics.POSITION:
                made = encoder.part(rel, *cv.vector_from_cdr(m.data))
            elif rel == topics.ATTITUDE:
                made = encoder.part(rel, *cv.quaternion_from_cdr(m.data))
            elif rel == topics.REFERENCE:
                made = encoder.reference(*cv.vector_from_cdr(m.data))
            elif rel == topics.REFERENCE_PATH:
                made = encoder.curve(*_curve_from_msg(deserialize_message(m.data, Path)))
            elif rel == topics.SIM_TETHER:
                made = [(rel, m.data)]
            else:
                continue
            for topic, data in made:
                bag.write(topic, data, t)
                counts[topic] += 1
    return dict(counts), dict(view.ignored)


def _default_out(given: pathlib.Path, source: pathlib.Path) -> pathlib.Path:
    """RUN/view for a run directory (or its bag, or a file in it); BAG_view beside a bag
    directory (or beside the directory of a bag file)."""
    bag_dir = source.parent if source.is_file() else source
    if bag_dir.name == "bag" and (bag_dir.parent / "config.yaml").exists():
        return bag_dir.parent / "view"
    if source.is_file() and not (bag_dir / "metadata.yaml").exists():  # a lone .mcap file
        return source.with_name(source.name + "_view")
    return bag_dir.with_name(bag_dir.name + "_view")


def _print_rviz_config(own: list[str], ros: list[str]) -> int:
    """``kite-viz --rviz-config [--namespace NS]``: :func:`rviz_config` on stdout."""
    import argparse

    p = argparse.ArgumentParser(prog="kite-viz --rviz-config", description="print RViz 2's configuration of the view")
    p.add_argument("--rviz-config", action="store_true", required=True)
    p.add_argument("--namespace", default="", help="the kite's namespace (e.g. /kite1)")
    if ros:
        print("kite-viz: --rviz-config takes no ROS arguments (--namespace names the kite)", file=sys.stderr)
        return 2
    try:
        args = p.parse_args(own)
    except SystemExit as exc:  # --help, or a usage error (argparse printed it)
        return int(exc.code or 0)
    try:
        text = rviz_config(args.namespace)
    except ValueError as exc:
        print(f"kite-viz: --namespace: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    print_help(text.rstrip("\n"))  # (into `| head` too, without a traceback)
    return 0


def _offline(argv: list[str]) -> int:
    import argparse

    from kite_msgs_py.bag import check_bag

    p = argparse.ArgumentParser(prog="kite-viz", usage="kite-viz [-h] [--bag BAG [--out OUT] [--namespace NAMESPACE] | "
                                "--ros-args ...]", description="With --bag: write the view of a recorded flight to a "
                                "new bag, no ROS graph needed, with the view's default settings (docs/ros.md, "
                                "'Viewing a flight'). Without --bag: the kite-viz node, configured with ROS "
                                "arguments after --ros-args.")
    p.add_argument("--bag", type=pathlib.Path, required=True, help="run directory, bag directory or .mcap file")
    p.add_argument("--out", type=pathlib.Path,
                   help="bag directory to create (default: RUN/view for a run, else BAG_view beside the bag)")
    p.add_argument("--namespace", help="the kite to view when the bag holds several (e.g. /kite1)")
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:  # --help, or a usage error (argparse printed it)
        return int(exc.code or 0)
    source = args.bag / "bag" if (args.bag / "bag").is_dir() else args.bag
    try:
        if not source.exists():
            raise ValueError(f"{args.bag} is neither a run directory, a bag directory nor an .mcap file")
        check_bag(source)
        out = args.out or _default_out(args.bag, source)
        if out.exists():
            raise ValueError(f"{out} exists; choose another --out")
        view_counts = view_bag(source, out, args.namespace)
    except (ValueError, OSError) as exc:
        print(f"kite-viz: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    counts, ignored = view_counts
    if any(ignored.values()):
        print("kite-viz: ignored: " + ", ".join(f"{n} {k}" for k, n in sorted(ignored.items()) if n), file=sys.stderr)
    if not counts.get(topics.VIZ_KITE_POSE):
        # no kite to show: the bag made for the view goes (it would refuse the next try's --out)
        import shutil

        shutil.rmtree(out, ignore_errors=True)
        print(f"kite-viz: no set could be viewed (a position and an attitude with the same stamp); {out} removed",
              file=sys.stderr)
        return 1
    shown = ", ".join(f"{n} {t}" for t, n in sorted(counts.items()))
    print(f"kite-viz: the view of {source} in {out}: {shown}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Console script ``kite-viz``: the node, or with ``--bag`` the view of a recorded flight."""
    args = list(sys.argv[1:] if argv is None else argv)
    ros_at = args.index("--ros-args") if "--ros-args" in args else len(args)
    own, ros = args[:ros_at], args[ros_at:]
    offline = {"--bag", "--out", "--namespace", "--rviz-config"}
    named = [a.split("=")[0] for a in args if a.split("=")[0] in offline]
    if "--rviz-config" in named:
        return _print_rviz_config(own, ros)
    if "--bag" in named:
        if ros or any(a.split("=")[0] in offline for a in ros):
            print("kite-viz: --bag takes no ROS arguments (--namespace chooses the kite; the view's settings are "
                  "its defaults)", file=sys.stderr)
            return 2
        return _offline(own)
    if named:
        print(f"kite-viz: {named[0]} needs --bag (the node takes its namespace and settings as ROS arguments)",
              file=sys.stderr)
        return 2
    if own and own[0] in ("-h", "--help"):  # the node's text, then the options of --bag
        print_help(__doc__, lambda: _offline(["--help"]))  # (`| head` had been a traceback; a review)
        return 0
    return node_main("kite-viz", __doc__, argv, lambda stop: VizNode(stop), NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
