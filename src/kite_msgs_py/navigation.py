"""From a navigation solution (an INS/GNSS on the kite or its pod) to the contract's
measurement set: the pure half of ``kite-nav-adapter`` (no rclpy).

A flying kite's sensors rarely speak the contract directly. What an INS driver publishes, in
ROS's own conventions, is

* ``nav_msgs/Odometry`` (REP 105): the sensor's position in a local east-north-up frame
  (``header.frame_id``, REP 103), its orientation (sensor body → that frame) and its velocity,
  expressed in the body frame ``child_frame_id`` (``twist_frame = "body"``) or, as some GNSS
  drivers do, in the navigation frame (``"world"``);
* ``sensor_msgs/Imu`` (REP 145): ``linear_acceleration`` is the **specific force** in the body
  frame (an accelerometer at rest reads +g upwards), ``angular_velocity`` the body rates;

and a wind estimate comes from a ground station (or a constant is assumed). The controller
wants, in the contract's ground frame (docs/interface.md, "Frames": origin at the tether's
ground attachment, x downwind, z up), the kite's r, ṙ, kinematic r̈, the apparent wind
v_w − ṙ and the attitude of the thesis' aerodynamic body frame (§3.1.2: x along ṙ − v_w, z
away from the control pod). :func:`measurement_from_navigation` is that map:

* ground frame: rotated about the vertical so that x points where the mean wind blows to,
  ``wind_from`` being the meteorological direction it comes from (degrees clockwise from
  north); origin at ``station_position`` (ENU coordinates of the ground attachment);
* lever arm: the kite's reference point is ``sensor_offset`` from the sensor (body frame), so
  r = r_s + R o, ṙ = ṙ_s + R(ω × o), r̈ = r̈_s + R(ω × (ω × o) + ω̇ × o). No IMU measures ω̇:
  with ``angular_acceleration_window`` > 0 it is the slope of a least-squares line through
  the body rates stamped within half that window of the set's stamp; with 0 (the default)
  the term is left out, which is exact for a constant turn rate only;
* kinematic acceleration r̈_s = R f + g with g = (0, 0, −``gravity``);
* the pod vector p (kite → pod) is the body axis ``pod_axis`` turned into the ground frame, and
  the attitude is the contract's body frame built from ṙ − v_w and p
  (:func:`kite_msgs_py.frames.body_axes`).

:class:`NavigationAdapter` pairs the odometry with the IMU sample nearest its stamp (within
``imu_tolerance``, once the IMU stream has reached that stamp), takes the newest wind (with
``wind_wait``, the one nearest that stamp, once the wind stream has reached it), and
keeps about one set per 1/``rate`` (the law was tuned at 10 Hz, thesis §5.3; INS solutions
come at 50–200 Hz).
Every set is stamped with its odometry's stamp, so the five parts agree exactly.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import typing

import numpy as np

from .config import Config, ConfigError, param
from .frames import body_axes, matrix_from_quaternion, quaternion_from_matrix, quaternion_is_unit
from .measurement import MeasurementSet
from .topics import FRAME_GROUND

__all__ = ["NavAdapterConfig", "ground_rotation", "rotation_from_quaternion", "measurement_from_navigation",
           "navigation_from_measurement",
           "Odometry", "ImuSample", "NavigationAdapter", "DROP_REASONS", "MIN_AIRSPEED", "RESTART_BACK_NS",
           "WIND_MEAN_NS", "WIND_DIRECTION_MIN_SPEED", "describe_drops"]

#: below this airspeed [m/s] the body frame (x along ṙ − v_w) is rounding noise, whatever
#: ``min_airspeed`` says: no set
MIN_AIRSPEED = 1e-3
#: what :class:`NavigationAdapter` counts when it publishes no set for an odometry message
DROP_REASONS = ("decimated", "no_imu", "no_wind", "invalid", "out_of_order", "glitch", "overflow", "restarted")
#: the measured mean wind's direction is computed over the sets of this span of stamps [ns]
WIND_MEAN_NS = 10_000_000_000
#: below this mean horizontal wind [m/s] its direction is not reported (a calm has none)
WIND_DIRECTION_MIN_SPEED = 1.0
#: a stamp this far behind its stream's newest [ns] is a restart (a clock step, a driver
#: restarted, a bag looped, or the newest was a glitch far ahead): everything is forgotten
RESTART_BACK_NS = 1_000_000_000


def describe_drops(counts: typing.Mapping[str, int]) -> str:
    """The odometry dropped by reason, as the adapter's status and kite-analyze say it:
    "no_imu 2, invalid 1" ("" for none; decimation is no loss and is left out)."""
    return ", ".join(f"{r} {counts[r]}" for r in DROP_REASONS if r != "decimated" and counts.get(r))


def _vector3(name: str, value) -> tuple[float, float, float]:
    if not isinstance(value, (tuple, list)) or len(value) != 3:
        raise ConfigError(f"adapter.{name} = {value!r} is not allowed: must be a list of 3 numbers")
    return tuple(float(v) for v in value)  # type: ignore[return-value]


@dataclasses.dataclass(frozen=True)
class NavAdapterConfig(Config):
    """Settings of ``kite-nav-adapter`` (ROS parameters ``adapter.<field>``)."""

    section: typing.ClassVar[str] = "adapter"

    wind_from: float = param(270.0, ge=0.0, lt=360.0, unit="deg",
                             doc="where the mean wind comes from, clockwise from north (meteorological); the "
                                 "ground frame's x points the other way, downwind")
    station_position: tuple[float, float, float] = param(
        default_factory=lambda: (0.0, 0.0, 0.0), ge=-1e7, le=1e7, unit="m",
        doc="the tether's ground attachment in the navigation (ENU) frame")
    pod_axis: tuple[float, float, float] = param(
        default_factory=lambda: (0.0, 0.0, -1.0), ge=-1.0, le=1.0, unit="-",
        doc="unit vector from the kite towards the control pod in the sensor's body frame")
    sensor_offset: tuple[float, float, float] = param(
        default_factory=lambda: (0.0, 0.0, 0.0), ge=-100.0, le=100.0, unit="m",
        doc="the kite's reference point relative to the sensor, in the sensor's body frame")
    twist_frame: str = param("body", choices=("body", "world"),
                             doc="frame of the odometry's linear velocity: body (REP 105, child_frame_id) or world "
                                 "(the navigation frame)")
    nav_frame: str = param("", doc="the odometry's expected header.frame_id; empty accepts any")
    gravity: float = param(9.81, gt=0.0, le=30.0, unit="m/s^2", doc="gravity added back to the specific force")
    rate: float = param(10.0, ge=0.0, le=1000.0, unit="Hz",
                        doc="about this many sets per second of stamps: an odometry is taken 1/rate (less half its own "
                            "interval) after the last one taken; 0: every one")
    imu_tolerance: float = param(0.02, gt=0.0, le=1.0, unit="s",
                                 doc="largest stamp difference between an odometry message and its IMU sample")
    wind_source: str = param("topic", choices=("topic", "parameter"),
                             doc="topic: nav/wind (the newest message, or with wind_wait the one nearest the "
                                 "odometry's stamp); parameter: wind_speed along the ground x")
    wind_speed: float = param(0.0, ge=0.0, le=100.0, unit="m/s", doc="the wind with wind_source = parameter")
    wind_timeout: float = param(5.0, gt=0.0, le=3600.0, unit="s",
                                doc="a wind message further than this from the odometry's stamp is not used")
    wind_wait: bool = param(False, doc="an odometry message waits for a wind message stamped at or after it and takes "
                                       "the one nearest its stamp (a wind estimated per sample, as kite-fly --ins's "
                                       "simulated INS publishes it); false: the newest wind, at once")
    min_airspeed: float = param(1.0, ge=0.0, le=50.0, unit="m/s",
                                doc="below it the body frame (x along the airflow) is noise: no set")
    angular_acceleration_window: float = param(
        0.0, ge=0.0, le=1.0, unit="s",
        doc="ω̇ for the lever arm's R(ω̇ × o) term: the slope of a least-squares line through the IMU's body rates "
            "stamped within half this of the odometry's stamp (each set then waits for the IMU stream to pass its "
            "stamp by half of it; at least 3 samples, one on each side, or the odometry is dropped as no_imu); "
            "0: the term is left out (exact in a steady turn only)")
    wind_misalignment_warn: float = param(
        20.0, gt=0.0, le=180.0, unit="deg",
        doc="warn on /diagnostics when the measured mean wind (the last sets' nav/wind, horizontal) blows more than "
            "this far off the ground x that wind_from sets (the figure eight is then flown off the wind window's "
            "centre: move it, reference_azimuth, or restart with the wind_from reported)")
    check_frames: bool = param(True, doc="refuse an IMU sample whose frame_id is not the odometry's child_frame_id "
                                         "(their axes must agree; false only if they do under other names)")

    def check(self) -> None:
        for name in ("station_position", "pod_axis", "sensor_offset"):
            object.__setattr__(self, name, _vector3(name, getattr(self, name)))
        if self.wind_source == "parameter" and not self.wind_speed > 0.0:
            raise ConfigError(f"adapter.wind_speed = {self.wind_speed} is out of range: must be > 0 [m/s] with "
                              f"adapter.wind_source = 'parameter' (the attitude follows the airflow)")
        norm = math.hypot(*self.pod_axis)  # not sum(): Python 3.12's compensates, and the check must not move
        if not abs(norm - 1.0) <= 1e-3:
            raise ConfigError(f"adapter.pod_axis = {list(self.pod_axis)!r} is out of range: must be a unit vector "
                              f"(its length is {norm:.6g})")

    @property
    def half_window_ns(self) -> int:
        """Half of ``angular_acceleration_window`` [ns]; 0 without the ω̇ term."""
        return int(round(self.angular_acceleration_window * 0.5e9))

    @property
    def period_ns(self) -> int:
        """Length of one decimation interval [ns]; 0 without decimation."""
        return 0 if self.rate == 0.0 else int(round(1e9 / self.rate))


def ground_rotation(wind_from_deg: float) -> np.ndarray:
    """Rotation matrix R_gn taking east-north-up vectors into the ground frame, v_g = R_gn v_n.

    Ground x points downwind: the wind coming from ``wind_from_deg`` (clockwise from north)
    blows towards (−sin ψ, −cos ψ, 0) in ENU; z is up, y = z × x.
    """
    psi = math.radians(wind_from_deg)
    s, c = math.sin(psi), math.cos(psi)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 1.0]])


def rotation_from_quaternion(q) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w) (body → frame), normalised first: a
    driver's quaternion is unit only to its float precision."""
    q = np.asarray(q, dtype=float)
    return matrix_from_quaternion(q / np.linalg.norm(q))


@dataclasses.dataclass(frozen=True)
class Odometry:
    """The fields of one ``nav_msgs/Odometry`` the adapter reads (navigation frame: ENU)."""

    stamp_ns: int
    frame_id: str
    position: np.ndarray  #: sensor position [m], navigation frame
    orientation: np.ndarray  #: sensor body → navigation frame, (x, y, z, w)
    linear_velocity: np.ndarray  #: [m/s], body or navigation frame (``twist_frame``)
    child_frame_id: str = ""  #: the sensor's body frame


@dataclasses.dataclass(frozen=True)
class ImuSample:
    """The fields of one ``sensor_msgs/Imu`` the adapter reads (body frame)."""

    stamp_ns: int
    angular_velocity: np.ndarray  #: ω [rad/s]
    specific_force: np.ndarray  #: f = r̈ − g [m/s²] (REP 145's linear_acceleration)
    frame_id: str = ""  #: the frame of both vectors


def _finite(name: str, value, size: int = 3) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise ValueError(f"{name} has {arr.size} components, not {size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} is not finite")
    return arr


def measurement_from_navigation(odometry: Odometry, imu: ImuSample, wind, config: NavAdapterConfig,
                                wind_in_ground: bool = False, angular_acceleration=None) -> MeasurementSet:
    """The contract's measurement set for one navigation sample (see the module docstring).

    Parameters
    ----------
    odometry, imu
        The sensor's state; the set is stamped with ``odometry.stamp_ns``.
    wind : (3,) array
        The velocity the air moves with at the kite [m/s], in the navigation frame (ENU), or
        in the ground frame if ``wind_in_ground``.
    config
        Frame, lever arm, pod axis, gravity.
    angular_acceleration : (3,) array, optional
        ω̇ of the sensor's body frame [rad/s²], in that frame, for the lever arm's R(ω̇ × o);
        None leaves that term out.

    Raises
    ------
    ValueError
        With a short reason: a component not finite, an orientation that is not a unit
        quaternion (tolerance 1e-3), or an attitude that is undefined (no airflow, or airflow
        along the pod axis).
    """
    position = _finite("position", odometry.position)
    orientation = _finite("orientation", odometry.orientation, 4)
    velocity = _finite("linear velocity", odometry.linear_velocity)
    omega = _finite("angular velocity", imu.angular_velocity)
    force = _finite("specific force", imu.specific_force)
    wind = _finite("wind", wind)
    if not quaternion_is_unit(orientation):
        raise ValueError(f"orientation is not a unit quaternion (length {np.linalg.norm(orientation):.6g})")
    r_nb = rotation_from_quaternion(orientation)
    r_gn = ground_rotation(config.wind_from)
    offset = np.asarray(config.sensor_offset)
    v_sensor = r_nb @ velocity if config.twist_frame == "body" else velocity
    lever = np.cross(omega, offset)
    r = r_gn @ (position + r_nb @ offset - np.asarray(config.station_position))
    v = r_gn @ (v_sensor + r_nb @ lever)
    turning = np.cross(omega, lever)
    if angular_acceleration is not None:
        turning = turning + np.cross(_finite("angular acceleration", angular_acceleration), offset)
    a = r_gn @ (r_nb @ (force + turning) + np.array([0.0, 0.0, -config.gravity]))
    w = wind if wind_in_ground else r_gn @ wind
    apparent = w - v
    pod = r_gn @ (r_nb @ np.asarray(config.pod_axis))
    airspeed, floor = float(np.linalg.norm(apparent)), max(config.min_airspeed, MIN_AIRSPEED)
    if not airspeed >= floor:
        raise ValueError(f"attitude undefined: airspeed {airspeed:.3g} m/s is below {floor:g} m/s")
    try:
        axes = body_axes(-apparent, pod)
    except ValueError as exc:
        raise ValueError(f"attitude undefined: {str(exc).removeprefix('body frame undefined: ')}") from None
    return MeasurementSet(int(odometry.stamp_ns), r, v, a, apparent, quaternion_from_matrix(axes))


def navigation_from_measurement(m: MeasurementSet, config: NavAdapterConfig, mounting=None,
                                angular_velocity=(0.0, 0.0, 0.0), frame_id: str = "map",
                                child_frame_id: str = "ins",
                                angular_acceleration=(0.0, 0.0, 0.0)) -> tuple[Odometry, ImuSample, np.ndarray]:
    """What an INS would report for the kite state ``m``: the inverse of
    :func:`measurement_from_navigation`, which gives ``m`` back from these to rounding if
    ``m``'s attitude is the body frame of its own airflow (x along −apparent wind), as a
    noise-free set's is. With attitude or apparent-wind noise it is not: the adapter builds
    the attitude from the airflow and the pod axis, not from the sensor's orientation.

    The sensor's body frame is the contract's body frame turned by ``mounting`` (a rotation
    matrix, sensor body → contract body; default none), so the pod vector it sees is the
    contract body's −z, ``mounting.T @ (0, 0, −1)``: ``config.pod_axis`` must be that. It sits
    ``config.sensor_offset`` from the kite's point and turns at ``angular_velocity`` (body
    frame) [rad/s], changing at ``angular_acceleration`` [rad/s²]. Returns (odometry, IMU
    sample, wind in the ENU frame [m/s]), all stamped ``m.stamp_ns``. For ``kite-sensors``'
    INS output (``ros.output: ins``) and the tests.
    """
    mounting = np.eye(3) if mounting is None else np.asarray(mounting, dtype=float)
    r_ng = ground_rotation(config.wind_from).T
    r_nb = r_ng @ matrix_from_quaternion(m.attitude) @ mounting
    offset = np.asarray(config.sensor_offset)
    omega = np.asarray(angular_velocity, dtype=float)
    lever = np.cross(omega, offset)
    position = r_ng @ m.position + np.asarray(config.station_position) - r_nb @ offset
    velocity = r_ng @ m.velocity - r_nb @ lever
    acceleration = r_ng @ m.acceleration - r_nb @ (np.cross(omega, lever)
                                                   + np.cross(np.asarray(angular_acceleration, dtype=float), offset))
    force = r_nb.T @ (acceleration - np.array([0.0, 0.0, -config.gravity]))
    twist = r_nb.T @ velocity if config.twist_frame == "body" else velocity
    odometry = Odometry(m.stamp_ns, frame_id, position, quaternion_from_matrix(r_nb), twist, child_frame_id)
    imu = ImuSample(m.stamp_ns, omega, force, child_frame_id)
    return odometry, imu, r_ng @ (m.apparent_wind + m.velocity)


class NavigationAdapter:
    """Odometry + IMU (+ wind) → measurement sets, in stamp order (see the module docstring).

    Feed it with :meth:`add_imu`, :meth:`add_wind` and :meth:`add_odometry` as messages
    arrive, in any order across the topics; each call returns the sets it completed (a list,
    oldest first).

    * **Pairing.** An odometry message waits until the IMU stream has reached its stamp, then
      takes the sample nearest to it within ``imu_tolerance`` (so one that arrives before its
      IMU sample pairs as if it had come after); it is dropped (``no_imu``) once the IMU stream
      has passed its stamp by more than the tolerance without one. With
      ``angular_acceleration_window`` it waits until the stream has passed its stamp by half
      the window, and is dropped (``no_imu``) if fewer than 3 samples, or none on one side of
      its stamp, lie within that half window: a one-sided slope would be a lagged ω̇
      (``last_invalid`` says how many it found). The IMU history spans :attr:`IMU_SPAN_NS` of
      stamps, so odometry that lags its IMU samples by up to that (less half the window)
      still pairs, at any IMU rate.
    * **Rate.** An odometry message is taken when it is at least 1/``rate`` minus half the
      odometry's own interval after the last one taken (so jittered stamps of a 10-Hz INS all
      count, and a 50-Hz one gives a set every 0.1 s); the others are ``decimated``.
    * **Restarts.** A stamp more than :data:`RESTART_BACK_NS` behind its stream's newest
      forgets everything but the wind (``restarts``, ``last_restart``): a clock step or a
      restarted driver, or a single stamp far ahead that would otherwise stop the stream. A
      smaller step back is ``out_of_order`` (odometry) or ``imu_out_of_order``, but when up to
      :attr:`IMU_GLITCH_MAX` IMU samples jumped ahead and the stream goes on from before them,
      those are dropped instead (``imu_glitches``), and so is the newest odometry, still
      waiting for its IMU sample, that jumped ahead of the one after it (``glitch``).

    ``counters`` counts the sets made and every odometry message that made none, by reason
    (:data:`DROP_REASONS`); ``last_invalid`` is the reason of the last invalid one (or of the
    last unusable wind, or why the last ``no_imu`` or ``no_wind`` drop was one), ``wind_invalid`` counts non-finite wind messages, ``wind_upwind`` the
    sets whose measured wind blew against the ground frame's x (``wind_from`` the wrong way
    round?). :attr:`wind_azimuth_deg` and :attr:`wind_from_measured_deg` say where the measured
    wind of the sets of the last :data:`WIND_MEAN_NS` of stamps blows and comes from.
    :attr:`waiting_long` counts the odometry messages that wait longer than the pairing needs.
    """

    #: the IMU history's span of stamps [ns]
    IMU_SPAN_NS = 2_000_000_000
    #: at most this many IMU samples (2 s at 5 kHz)
    IMU_MAX = 10_000
    #: at most this many IMU samples stamped ahead of one that comes after them are taken for
    #: a glitch and dropped (:meth:`_glitch_ahead_of`)
    IMU_GLITCH_MAX = 3
    #: a jump ahead shorter than this is no glitch (samples lost, then a late one, look the same;
    #: a shorter glitch costs at most this much of the stream) [ns]
    GLITCH_MIN_NS = 100_000_000
    #: odometry messages waiting for their IMU sample (or wind) beyond what the pairing needs:
    #: more of them than this, and the oldest is dropped (``overflow``)
    PENDING_MAX = 50
    #: wind messages kept (``wind_wait``: the one nearest an odometry's stamp is taken)
    WIND_HISTORY = 50

    def __init__(self, config: NavAdapterConfig | None = None) -> None:
        self.config = config or NavAdapterConfig()
        self._winds: collections.deque[tuple[int, np.ndarray, str]] = collections.deque(maxlen=self.WIND_HISTORY)
        self.counters = {"sets": 0, "odometry": 0, "imu": 0, "wind": 0, **{r: 0 for r in DROP_REASONS},
                         "imu_out_of_order": 0, "imu_glitches": 0, "wind_invalid": 0, "wind_upwind": 0, "restarts": 0}
        self.last_invalid = ""
        self.last_restart = ""
        #: (stamp [ns], ground-frame horizontal wind x, y [m/s]) of the sets made from nav/wind
        self._set_winds: collections.deque[tuple[int, float, float]] = collections.deque()
        self._forget()

    def _mean_wind(self) -> tuple[float, float] | None:
        if not self._set_winds:
            return None
        x = y = 0.0  # added in order, as Python 3.11's sum(): the same figure on 3.12 (no compensation)
        for _, wx, wy in self._set_winds:
            x += wx
            y += wy
        x, y = x / len(self._set_winds), y / len(self._set_winds)
        return (x, y) if math.hypot(x, y) >= WIND_DIRECTION_MIN_SPEED else None

    @property
    def wind_azimuth_deg(self) -> float | None:
        """Where the measured mean wind blows to, as an azimuth of the ground frame [deg]
        (from +x towards +y, the controller's ``reference_azimuth`` sense): 0 when
        ``wind_from`` is right, −10 for a wind that veered 10° clockwise. None before a set
        from nav/wind, or in a mean wind under :data:`WIND_DIRECTION_MIN_SPEED`."""
        mean = self._mean_wind()
        return None if mean is None else math.degrees(math.atan2(mean[1], mean[0]))

    @property
    def wind_from_measured_deg(self) -> float | None:
        """Where the measured mean wind comes from, clockwise from north [deg, 0–360), as
        ``wind_from`` is set; None as :attr:`wind_azimuth_deg`."""
        azimuth = self.wind_azimuth_deg
        return None if azimuth is None else (self.config.wind_from - azimuth) % 360.0

    @property
    def pending(self) -> int:
        """Odometry messages waiting for their IMU sample (or, with ``wind_wait``, their wind)."""
        return len(self._pending)

    def _waits_long(self, odometry: Odometry) -> bool:
        """Whether ``odometry`` has waited longer than the pairing needs: the odometry stream has
        gone on by more than half the window and the IMU tolerance past it (an IMU or a wind
        that lags)."""
        newest = self._newest_odometry_ns
        need = self.config.half_window_ns + int(round(self.config.imu_tolerance * 1e9))
        return newest is not None and newest - odometry.stamp_ns > need

    @property
    def waiting_long(self) -> int:
        """Odometry messages waiting longer than the pairing needs (:meth:`_waits_long`): what
        the node warns of, not those a window makes wait for the body rates after them."""
        return sum(1 for o in self._pending if self._waits_long(o))

    def _forget(self) -> None:
        self._imu: collections.deque[ImuSample] = collections.deque(maxlen=self.IMU_MAX)
        self._pending: collections.deque[Odometry] = collections.deque()
        self._last_stamp_ns: int | None = None  # of the last set made
        self._newest_odometry_ns: int | None = None  # of the newest odometry taken or decimated
        self._previous_odometry_ns: int | None = None  # of the one before it (a glitch ahead?)

    def _restart(self, why: str, imu_only: bool = False) -> None:
        """Forget the history of a clock that went away. ``imu_only``: the IMU's stamps went
        back while the odometry's did not (one IMU stamp glitching far ahead, then the real ones):
        only the IMU history goes; the odometry waiting, the last set's stamp (the decimation)
        and the measured winds stay, or a set would follow the last one 20 ms later (a review)."""
        self.counters["restarts"] += 1
        self.last_restart = why
        if imu_only:
            self._imu = collections.deque(maxlen=self.IMU_MAX)
            return
        self.counters["restarted"] += len(self._pending)  # odometry waiting on the old clock: no set
        self._set_winds.clear()  # stamped on the clock that went away
        self._forget()

    def wind_misalignment(self) -> str:
        """A warning when the measured mean wind blows more than ``wind_misalignment_warn``
        off the ground frame's x, else ""."""
        azimuth = self.wind_azimuth_deg
        if azimuth is None or abs(azimuth) <= self.config.wind_misalignment_warn:
            return ""
        measured = round(self.wind_from_measured_deg) % 360  # (359.6 is 0: wind_from must be < 360)
        text = (f"the measured mean wind comes from {measured} deg, {abs(azimuth):.0f} deg off adapter.wind_from "
                f"{self.config.wind_from:g}")
        if abs(azimuth) > 90.0:  # no figure eight flies there: the frame itself is wrong
            return text + f" (it blows against ground x: restart with adapter.wind_from about {measured})"
        return text + f" (it blows to azimuth {math.radians(azimuth):+.2f} rad: move the figure eight, reference_azimuth)"

    # ------------------------------------------------------------------ inputs
    def add_imu(self, sample: ImuSample) -> list[MeasurementSet]:
        self.counters["imu"] += 1
        if self._imu and sample.stamp_ns <= self._imu[-1].stamp_ns:
            if sample.stamp_ns >= self._imu[-1].stamp_ns - RESTART_BACK_NS:
                ahead = self._glitch_ahead_of(sample.stamp_ns)
                if not ahead:
                    self.counters["imu_out_of_order"] += 1
                    return []
                for _ in range(ahead):
                    self._imu.pop()
                self.counters["imu_glitches"] += ahead
            else:
                # the odometry's clock stepped too if its newest stamp is far ahead of this sample
                newest = self._newest_odometry_ns
                odometry_stepped = newest is None or newest > sample.stamp_ns + RESTART_BACK_NS
                self._restart(f"IMU stamps went back {(self._imu[-1].stamp_ns - sample.stamp_ns) * 1e-9:.3g} s",
                              imu_only=not odometry_stepped)
        self._imu.append(sample)
        while self._imu[0].stamp_ns < sample.stamp_ns - self.IMU_SPAN_NS:
            self._imu.popleft()
        return self._complete()

    def _glitch_ahead_of(self, stamp_ns: int) -> int:
        """How many of the newest IMU samples, stamped after ``stamp_ns`` that came after them,
        were a glitch ahead (0: none, ``stamp_ns`` itself is the one out of order). They are if
        they are at most :attr:`IMU_GLITCH_MAX` and ``stamp_ns`` continues the stream from the
        sample before them, the jump to them more than twice the step from it: a driver's
        stamp glitching less than :data:`RESTART_BACK_NS` ahead would otherwise have every
        real sample refused as out of order until the stream caught up with it (0.5 s ahead:
        4 of 40 sets lost in 4 s of a 50-Hz INS; a review). A sample swapped with its
        neighbour in transport, or one arriving late behind several, is not such a run."""
        imu = self._imu
        ahead = 0
        while ahead < len(imu) and imu[-1 - ahead].stamp_ns > stamp_ns:
            ahead += 1
            if ahead > self.IMU_GLITCH_MAX:
                return 0
        if ahead == len(imu) or imu[-1 - ahead].stamp_ns == stamp_ns:
            return 0  # nothing before it to judge the step by, or a repeated stamp
        # the stream's own step (the median of its last intervals before the run), not the step
        # to this sample alone: jittered stamps bunched together had made a glitch of two good
        # samples (a review)
        before = [imu[i].stamp_ns for i in range(max(0, len(imu) - ahead - 9), len(imu) - ahead)]
        steps = sorted(b - a for a, b in zip(before, before[1:]))
        step = steps[len(steps) // 2] if steps else stamp_ns - imu[-1 - ahead].stamp_ns
        continues = stamp_ns - imu[-1 - ahead].stamp_ns <= 2 * step
        jump = imu[-ahead].stamp_ns - stamp_ns
        return ahead if continues and jump > max(2 * step, self.GLITCH_MIN_NS) else 0

    def add_wind(self, stamp_ns: int, wind, frame_id: str = "") -> list[MeasurementSet]:
        """The wind at the kite [m/s]: in frame ``ground`` or in the odometry's frame (ENU)."""
        self.counters["wind"] += 1
        vector = np.asarray(wind, dtype=float)
        if vector.shape == (3,) and np.all(np.isfinite(vector)):
            if self._winds and int(stamp_ns) < self._winds[-1][0]:
                self._winds.clear()  # a clock step: the history was of another time
            self._winds.append((int(stamp_ns), vector, frame_id))
            while self._winds[0][0] < int(stamp_ns) - self.config.wind_timeout * 1e9:
                self._winds.popleft()  # too old for any odometry to come
        else:
            self.counters["wind_invalid"] += 1
            self.last_invalid = "wind is not finite"
        return self._complete()

    def add_odometry(self, odometry: Odometry) -> list[MeasurementSet]:
        self.counters["odometry"] += 1
        cfg = self.config
        newest = self._newest_odometry_ns
        if newest is not None and odometry.stamp_ns <= newest:
            if odometry.stamp_ns < newest - RESTART_BACK_NS:
                self._restart(f"odometry stamps went back {(newest - odometry.stamp_ns) * 1e-9:.3g} s")
                newest = None
            elif self._drop_glitch_ahead_of(odometry.stamp_ns):
                newest = self._newest_odometry_ns
            else:
                self.counters["out_of_order"] += 1
                return []
        if cfg.nav_frame and odometry.frame_id != cfg.nav_frame:
            self._invalid(f"odometry frame {odometry.frame_id!r} is not adapter.nav_frame {cfg.nav_frame!r}")
            return []
        self._previous_odometry_ns, self._newest_odometry_ns = newest, odometry.stamp_ns
        if self._decimated(odometry.stamp_ns, newest):
            self.counters["decimated"] += 1
            return []
        # the oldest goes when too many wait for an IMU sample or a wind that lag too far; those a
        # window makes wait for the body rates after them are bounded by the window itself
        if self.waiting_long >= self.PENDING_MAX or len(self._pending) >= self.IMU_MAX:
            self._pending.popleft()
            self.counters["overflow"] += 1
        self._pending.append(odometry)
        return self._complete()

    def _drop_glitch_ahead_of(self, stamp_ns: int) -> bool:
        """Whether the newest odometry, stamped after ``stamp_ns`` that came after it, was a stamp
        glitching ahead (less than :data:`RESTART_BACK_NS`), and is dropped (``glitch``): it
        still waits for its IMU sample, and ``stamp_ns`` continues the stream from the one before
        it, the jump to it more than twice the step from there. Kept, it was made into a set of
        one instant's position stamped with a later instant's IMU sample, and every real
        odometry until the stream caught up with it was refused as out of order (0.5 s ahead at
        50 Hz: 4 of 40 sets lost; the sets' phase of the decimation shifted)."""
        newest, previous = self._newest_odometry_ns, self._previous_odometry_ns
        if previous is None or not previous < stamp_ns < newest:
            return False
        jump = newest - stamp_ns
        if not self._pending or self._pending[-1].stamp_ns != newest or jump <= max(2 * (stamp_ns - previous),
                                                                                   self.GLITCH_MIN_NS):
            return False
        self._pending.pop()
        self.counters["glitch"] += 1
        self._newest_odometry_ns, self._previous_odometry_ns = previous, None
        return True

    # ------------------------------------------------------------------ pairing
    def _decimated(self, stamp_ns: int, previous_ns: int | None) -> bool:
        """Whether this odometry comes too soon after the last one taken (made or waiting)."""
        period = self.config.period_ns
        last = self._pending[-1].stamp_ns if self._pending else self._last_stamp_ns
        if period == 0 or last is None:
            return False
        slack = min(period // 2, (stamp_ns - previous_ns) // 2) if previous_ns is not None else 0
        return stamp_ns - last < period - slack

    def _imu_for(self, stamp_ns: int) -> tuple[ImuSample, np.ndarray | None] | None | bool:
        """(The IMU sample nearest ``stamp_ns`` within the tolerance, ω̇ there or None without
        the window); None while the samples it needs may still come; False when they will not."""
        half = self.config.half_window_ns
        if not self._imu or self._imu[-1].stamp_ns < stamp_ns + half:
            return None
        tol = int(round(self.config.imu_tolerance * 1e9))
        near = self._imu_around(stamp_ns, max(tol, half))  # one scan for the pairing and the fit
        candidates = [s for s in near if abs(s.stamp_ns - stamp_ns) <= tol]
        best = min(candidates, key=lambda s: abs(s.stamp_ns - stamp_ns)) if candidates else None
        if best is None:
            self.last_invalid = f"no IMU sample within adapter.imu_tolerance ({self.config.imu_tolerance * 1e3:g} ms)"
            return False
        if half == 0:
            return best, None
        omega_dot = self._angular_acceleration(stamp_ns, half, [s for s in near if abs(s.stamp_ns - stamp_ns) <= half])
        return False if omega_dot is None else (best, omega_dot)

    def _imu_around(self, stamp_ns: int, span_ns: int) -> list[ImuSample]:
        """The IMU samples stamped within ``span_ns`` of ``stamp_ns``, oldest first. Scanned from
        the newest back (the stamps increase), so a set costs the samples near it, not the
        whole 2-s history (10 000 samples at 5 kHz)."""
        found = []
        for sample in reversed(self._imu):
            if sample.stamp_ns < stamp_ns - span_ns:
                break
            if sample.stamp_ns <= stamp_ns + span_ns:
                found.append(sample)
        found.reverse()
        return found

    def _angular_acceleration(self, stamp_ns: int, half_ns: int, around: list[ImuSample]) -> np.ndarray | None:
        """ω̇ [rad/s²] at ``stamp_ns``: the least-squares slope of the body rates of ``around``
        (the samples stamped within ``half_ns`` of it, oldest first), or None with fewer than
        3 of them or none on one side."""
        try:  # (one array for all: a per-sample check cost 1.8 ms per set at a 5-kHz IMU)
            rates = np.array([s.angular_velocity for s in around], dtype=float).reshape(len(around), 3)
        except (TypeError, ValueError):  # a malformed sample among them: sort them out one by one
            around = [s for s in around if np.shape(s.angular_velocity) == (3,)]
            rates = np.array([s.angular_velocity for s in around], dtype=float).reshape(len(around), 3)
        usable = np.isfinite(rates).all(axis=1)
        # seconds from the stamp: the ns stamps' size would cost the fit its precision
        t = np.array([(s.stamp_ns - stamp_ns) * 1e-9 for s in around])[usable]
        omega = rates[usable]
        before, after = int(np.count_nonzero(t < 0.0)), int(np.count_nonzero(t > 0.0))
        if t.size < 3 or not before or not after:
            self.last_invalid = (f"{before} body rate(s) before and {after} after the stamp within ±{half_ns * 1e-6:g} ms "
                                 f"(adapter.angular_acceleration_window): ω̇ needs 3, one on each side")
            return None
        t = t - t.mean()
        return (t @ (omega - omega.mean(axis=0))) / (t @ t)

    def _wind_waits(self, odometry: Odometry) -> bool:
        """``wind_wait``: whether the wind stream has yet to reach this odometry's stamp."""
        return (self.config.wind_wait and self.config.wind_source == "topic"
                and (not self._winds or self._winds[-1][0] < odometry.stamp_ns))

    def _wind_for(self, odometry: Odometry) -> tuple[np.ndarray, bool] | None:
        """(wind, whether it is in the ground frame) for this odometry, or None."""
        cfg = self.config
        if cfg.wind_source == "parameter":
            return np.array([cfg.wind_speed, 0.0, 0.0]), True
        if not self._winds:
            self.last_invalid = "no nav/wind received yet"
            return None
        if cfg.wind_wait:
            wind = min(self._winds, key=lambda w: abs(w[0] - odometry.stamp_ns))
        else:
            wind = self._winds[-1]
        if abs(wind[0] - odometry.stamp_ns) > cfg.wind_timeout * 1e9:
            self.last_invalid = f"no nav/wind within adapter.wind_timeout ({cfg.wind_timeout:g} s) of the stamp"
            return None
        stamp, vector, frame = wind
        if frame not in (FRAME_GROUND, odometry.frame_id):
            self.last_invalid = f"wind frame {frame!r} is neither {FRAME_GROUND!r} nor the odometry's {odometry.frame_id!r}"
            return None
        return vector, frame == FRAME_GROUND

    def _complete(self) -> list[MeasurementSet]:
        made: list[MeasurementSet] = []
        cfg = self.config
        while self._pending:
            odometry = self._pending[0]
            imu = self._imu_for(odometry.stamp_ns)
            if imu is not False and self._wind_waits(odometry):
                newest = self._newest_odometry_ns
                if newest is not None and newest - odometry.stamp_ns > cfg.wind_timeout * 1e9:
                    self._pending.popleft()  # the wind stream stopped: it will not come
                    self.counters["no_wind"] += 1
                    self.last_invalid = (f"no nav/wind stamped at or after the odometry within adapter.wind_timeout "
                                         f"({cfg.wind_timeout:g} s; adapter.wind_wait)")
                    continue
                break
            if imu is None:
                break  # the oldest waits, and the ones after it with it: sets leave in stamp order
            self._pending.popleft()
            if imu is False:
                self.counters["no_imu"] += 1
                continue
            imu, omega_dot = imu
            if cfg.check_frames and imu.frame_id and odometry.child_frame_id and imu.frame_id != odometry.child_frame_id:
                self._invalid(f"IMU frame {imu.frame_id!r} is not the odometry's child frame "
                              f"{odometry.child_frame_id!r} (adapter.check_frames)")
                continue
            wind = self._wind_for(odometry)
            if wind is None:
                self.counters["no_wind"] += 1
                continue
            try:
                m = measurement_from_navigation(odometry, imu, wind[0], cfg, wind_in_ground=wind[1],
                                                angular_acceleration=omega_dot)
            except ValueError as exc:
                self._invalid(str(exc))
                continue
            if cfg.wind_source == "topic":
                wind_x, wind_y = (m.apparent_wind + m.velocity)[:2]
                self._set_winds.append((m.stamp_ns, float(wind_x), float(wind_y)))
                while self._set_winds[0][0] <= m.stamp_ns - WIND_MEAN_NS:  # (the last 10 s: 100 sets at 10 Hz)
                    self._set_winds.popleft()
                if wind_x < 0.0:
                    self.counters["wind_upwind"] += 1
            self._last_stamp_ns = odometry.stamp_ns
            self.counters["sets"] += 1
            made.append(m)
        return made

    def _invalid(self, reason: str) -> None:
        self.counters["invalid"] += 1
        self.last_invalid = reason
