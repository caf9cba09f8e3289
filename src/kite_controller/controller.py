"""Common controller API, shared turning-angle tracking pipeline, limits and guards.

Both laws (:mod:`.adaptive`, :mod:`.pi`) share everything but the law itself:

1. validate the measurement (monotonic stamp, finite values, unit quaternion);
2. project onto the unit sphere (:func:`.geometry.sample_kinematics`), guard |γ̇| ≈ 0;
3. advance the corrected path length s_c (Def. 4.2.1, Heun's rule over the actual stamp
   interval) or, at the first sample and after a gap longer than ``measurement_timeout``,
   acquire it as the table point closest to the measured γ (heading breaks the tie where
   the figure eight crosses itself); farther than ``acquire_move_distance`` from the curve,
   the curve is moved through the kite there and carried back to its place at
   ``reference_slew_rate`` (:meth:`TrackingController.move_reference`);
4. measure θ as the unwrapped angle of γ̇ in (e1, e2), on the 2π branch with |θ − θ_t| ≤ π
   at acquisition, continuously afterwards; μ, dμ/dt and e = P(θ − θ_t) + Iμ (4.9);
5. the law proposes a command; magnitude limit and rate limit (per actual interval) apply;
   a law that is ill-defined holds the current command u* and reports why.

The steering command is always finite and within ±steering_limit, and it never moves by
more than steering_rate_limit × dt from the previous command.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import numpy as np

from kite_msgs_py.config import Config, ConfigError, param
from kite_msgs_py.measurement import MeasurementSet, ns_from_seconds

from .geometry import SampleKinematics, sample_kinematics
from .reference import FigureEight

__all__ = ["MOVE_FIELDS", "RETARGET_FIELDS", "OK", "ControllerOutput", "ReferenceSchedule", "TrackingConfig", "TrackingController",
           "CurveAnnouncer", "Sample", "parse_reference_moves", "set_age_value"]

OK = "ok"
#: Config fields a flying law takes without a rebuild (:meth:`TrackingController.retarget`).
MOVE_FIELDS = frozenset({"reference_azimuth", "reference_elevation", "reference_slew_rate", "acquire_move_distance",
                         "reference_moves"})
#: All the fields :meth:`TrackingController.retarget` takes: the moves, and the watchdog's
#: policy, ``on_stale`` (which only :meth:`TrackingController.stale` reads) and
#: ``stale_command_limit`` (which only the watchdog reads): changing what the kite does in a
#: data gap is no reason to forget what the law has learnt.
RETARGET_FIELDS = MOVE_FIELDS | {"on_stale", "stale_command_limit"}
_TWO_PI = 2.0 * math.pi
_NAN = math.nan


def set_age_value(set_age_ns: int | None) -> float:
    """The telemetry's ``set_age`` [s] of an answer: the answering clock minus the stamp
    (``set_age_ns`` [ns], as ``observe_set_age`` was given it); NaN when unknown (None)."""
    return set_age_ns * 1e-9 if set_age_ns is not None else _NAN


@dataclasses.dataclass(frozen=True)
class ControllerOutput:
    """The controller's answer to one measurement set (or to a watchdog call).

    ``steering`` [rad] and ``reference`` (γ_t, unit 3-vector) are always finite. ``status``
    is ``"ok"`` or the reason the command was held. Telemetry is nan where undefined
    (e.g. when the measurement itself was unusable).
    """

    stamp_ns: int  #: stamp of the measurement this answers [ns]
    steering: float  #: u [rad], positive turns counter-clockwise about r/|r|
    reference: np.ndarray  #: γ_t for this measurement, unit 3-vector [-]
    status: str  #: "ok" or why the command is held
    tracking_error: float = _NAN  #: e = P(θ − θ_t) + Iμ of (4.9) [-]
    modified_tracking_error: float = _NAN  #: e_m = e − ζ of (4.15) [-]
    turning_angle: float = _NAN  #: θ, cumulative [rad]
    reference_turning_angle: float = _NAN  #: θ_t(s_c) [rad]
    signed_tracking_error: float = _NAN  #: μ [-]
    signed_tracking_error_rate: float = _NAN  #: dμ/dt [1/s]
    corrected_path_length: float = _NAN  #: s_c, cumulative over laps [-]
    turning_angle_rate: float = _NAN  #: f = dθ/dt at u* [rad/s]
    reference_turning_angle_rate: float = _NAN  #: dθ_t/dt [rad/s]
    steering_unlimited: float = _NAN  #: u* + ũ0 before the limits [rad]
    control_effectiveness: float = _NAN  #: B̂ = Σ λ_i ŵ_i·b [rad/s per rad]
    weights: np.ndarray | None = None  #: estimator weights (3, n): C_x, C_y, C_z networks

    @property
    def ok(self) -> bool:
        return self.status == OK

    def tracking_values(self, set_age_ns: int | None = None) -> dict[str, float]:
        """Telemetry scalars keyed by the names of ``kite_msgs_py.topics.TRACKING_NAMES``
        (plus extras), for the tracking JointState. ``set_age_ns``: the answering clock minus
        the stamp [ns], as ``observe_set_age`` was given it (None: unknown, sent as NaN)."""
        return {
            "tracking_error": self.tracking_error,
            "modified_tracking_error": self.modified_tracking_error,
            "turning_angle": self.turning_angle,
            "reference_turning_angle": self.reference_turning_angle,
            "signed_tracking_error": self.signed_tracking_error,
            "signed_tracking_error_rate": self.signed_tracking_error_rate,
            "corrected_path_length": self.corrected_path_length,
            "turning_angle_rate": self.turning_angle_rate,
            "reference_turning_angle_rate": self.reference_turning_angle_rate,
            "steering_unlimited": self.steering_unlimited,
            "control_effectiveness": self.control_effectiveness,
            # the held answers can be counted from a bag, exactly, as the summaries' held_commands
            "command_held": 0.0 if self.ok else 1.0,
            "set_age": set_age_value(set_age_ns),
        }


@dataclasses.dataclass(frozen=True)
class TrackingConfig(Config):
    """Settings shared by every turning-angle tracking law (section ``controller``)."""

    section: ClassVar[str] = "controller"

    reference_azimuth: float = param(0.0, ge=-math.pi, le=math.pi, unit="rad",
                                     doc="azimuth of the reference's start point γ_t(0), from +x (downwind)")
    # the figure eight reaches 0.0923 rad (5.29°) below its start point (and as far above it):
    # a lower start would put part of the reference below the horizon
    reference_elevation: float = param(math.radians(30.0), ge=0.1, lt=1.3, unit="rad",
                                       doc="elevation of the reference's start point γ_t(0); the curve spans ±5.3° around it")
    reference_direction: str = param("thesis", choices=("thesis", "reversed"),
                                     doc="thesis: θ0 of (5.1), climbing through the crossing; reversed: θ0 + π, the same "
                                         "curve flown the other way, diving through the crossing (docs/results.md)")
    reference_slew_rate: float = param(0.01, ge=0.0, le=1.0, unit="rad/s",
                                       doc="a move of the reference in flight (move_reference; a change of "
                                           "reference_azimuth/_elevation on the node) carries its start point "
                                           "there at this angular speed, the law's state kept (0: at once, the "
                                           "reference re-acquired)")
    steering_limit: float = param(0.015, gt=0.0, le=10.0, unit="rad", doc="magnitude limit on u")
    steering_rate_limit: float = param(0.05, gt=0.0, le=100.0, unit="rad/s", doc="rate limit on u")
    rate: float = param(10.0, gt=0.0, le=1000.0, unit="Hz",
                        doc="nominal update rate (the law itself uses the measurement stamps)")
    measurement_timeout: float = param(0.5, gt=0.0, le=3600.0, unit="s",
                                       doc="a longer gap between measurements is stale: re-acquire the reference")
    on_stale: str = param("hold", choices=("hold", "neutral"),
                          doc="command while measurements are stale: keep u, or ramp it to 0 at the rate limit")
    stale_command_limit: float = param(0.0, ge=0.0, le=3600.0, unit="s",
                                       doc="send on_stale's commands for at most this long once the measurements "
                                           "are stale, then nothing until a set comes, so that a kite's "
                                           "actuator bridge times out and flies its fallback controller through a "
                                           "link that lost the kite's data only (0: for as long as they are stale; "
                                           "else at least 1/rate)")
    mu_definition: str = param("thesis", choices=("thesis", "lateral"),
                               doc="μ as |γ − γ_t| with the side's sign (thesis), or the lateral offset (J T_t)·(γ − γ_t)")
    sphere_term: str = param("exact", choices=("exact", "thesis"),
                             doc="Liouville term of dθ/dt: tan w · ẋ (exact) or sin w · ẋ as printed in (4.4)")
    acquire_heading_weight: float = param(0.05, ge=0.0, le=100.0, unit="rad",
                                          doc="weight of heading mismatch when acquiring s_c (0: nearest point only)")
    acquire_move_distance: float = param(0.01, gt=0.0, le=10.0, unit="rad",
                                         doc="acquiring the reference farther than this from the kite (on the unit "
                                             "sphere), with reference_slew_rate > 0, moves the curve through the kite "
                                             "and carries it back to its place at the slew rate")
    path_length_gain: float = param(1.0, ge=0.0, le=1e3, unit="1/s",
                                    doc="k_s: ds_c/dt = γ̇·T_t + k_s (γ − γ_t)·T_t pulls γ_t to the kite's projection "
                                        "(0: Definition 4.2.1 exactly)")
    reference_lead: float = param(0.5, ge=0.0, le=10.0, unit="periods",
                                  doc="evaluate dθ_t/ds this many nominal periods (1/rate) ahead along the reference, "
                                      "so the held command matches the interval's mean reference rate (0: as in (4.10))")
    min_path_speed: float = param(1e-3, gt=0.0, le=10.0, unit="rad/s", doc="hold below this |γ̇| (θ undefined)")
    max_path_speed: float = param(10.0, gt=0.0, le=1e6, unit="rad/s",
                                  doc="hold above this |γ̇|: no kite flies so fast about the ground station (100 m/s "
                                      "on a 10-m line), so the velocity is wrong; one such sample would carry s_c "
                                      "laps away, for good")
    reference_moves: str = param("", doc="scheduled moves of the reference, 'T:AZ:EL,...': at T s after the first "
                                         "set answered, move the start to azimuth AZ, elevation EL [deg] (as a change "
                                         "of reference_azimuth/_elevation); applied by kite-controller and the "
                                         "in-process runner ('': none)")

    def check(self) -> None:
        parse_reference_moves(self.reference_moves, f"{self.section}.reference_moves")
        if not self.max_path_speed > self.min_path_speed:
            raise ConfigError(f"{self.section}.max_path_speed = {self.max_path_speed} is out of range: must be > "
                              f"{self.section}.min_path_speed ({self.min_path_speed}) [rad/s]")
        if 0.0 < self.stale_command_limit < 1.0 / self.rate:
            raise ConfigError(
                f"{self.section}.stale_command_limit = {self.stale_command_limit!r} is out of range: must be 0 (no "
                f"limit) or >= 1/rate = {1.0 / self.rate:g} [s] (a shorter one could end the stale commands "
                "before the first went out)")
        if not self.measurement_timeout > 1.0 / self.rate:
            raise ConfigError(
                f"{self.section}.measurement_timeout = {self.measurement_timeout!r} is out of range: "
                f"must be > 1/rate = {1.0 / self.rate:g} [s]")
        if not self.path_length_gain < self.rate:
            raise ConfigError(
                f"{self.section}.path_length_gain = {self.path_length_gain!r} is out of range: "
                f"must be < rate = {self.rate:g} [1/s] (explicit correction step)")
        # Heun's step of the projection feedback does not grow while k_s·dt <= 2, and no
        # interval between tracked samples exceeds measurement_timeout (longer: re-acquired)
        if not self.path_length_gain * self.measurement_timeout <= 2.0:
            raise ConfigError(
                f"{self.section}.path_length_gain = {self.path_length_gain!r} is out of range: must be "
                f"<= 2/measurement_timeout = {2.0 / self.measurement_timeout:g} [1/s] (stable correction step; "
                f"or measurement_timeout = {self.measurement_timeout!r} must be <= 2/path_length_gain = "
                f"{2.0 / self.path_length_gain:g} [s])")


def _motion(new, old, dt: float) -> tuple[float, float, float]:
    return ((new[0] - old[0]) / dt, (new[1] - old[1]) / dt, (new[2] - old[2]) / dt)


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _range(field: dataclasses.Field) -> tuple[float, float]:
    """The closed range a float config field allows (its ge/gt and le/lt bounds, nudged inside
    the strict ones by one part in 1e12)."""
    meta = field.metadata
    lo, hi = -math.inf, math.inf
    if meta.get("ge") is not None:
        lo = meta["ge"]
    elif meta.get("gt") is not None:
        lo = meta["gt"] + 1e-12 * max(1.0, abs(meta["gt"]))
    if meta.get("le") is not None:
        hi = meta["le"]
    elif meta.get("lt") is not None:
        hi = meta["lt"] - 1e-12 * max(1.0, abs(meta["lt"]))
    return lo, hi


#: the closed range of ``reference_elevation`` (its strict upper bound nudged inside)
_ELEVATION_RANGE = _range({f.name: f for f in dataclasses.fields(TrackingConfig)}["reference_elevation"])


def parse_reference_moves(text: str, name: str = "controller.reference_moves") -> tuple[tuple[float, float, float], ...]:
    """The entries of ``reference_moves``: (T [s after the first set answered], azimuth [rad],
    elevation [rad]) for each ``T:AZ:EL`` (degrees), separated by commas or blanks, T not
    decreasing. A malformed entry or a value out of range raises ``ConfigError`` naming it and
    the allowed range."""
    if not isinstance(text, str):  # e.g. YAML's reading of an unquoted 5:0:28 (a base-60 integer)
        raise ConfigError(f"{name} = {text!r} has the wrong type: expected a string of T:AZ:EL entries "
                          "(quote it in YAML)")
    lo, hi = _ELEVATION_RANGE
    moves, last = [], 0.0
    for k, entry in enumerate(text.replace(",", " ").split(), start=1):
        parts = entry.split(":")
        try:
            t, az, el = (float(p) for p in parts) if len(parts) == 3 else (None, None, None)
        except ValueError:
            t = az = el = None
        if t is None:
            raise ConfigError(f"{name} = {text!r} is not allowed: entry {k} {entry!r} must be T:AZ:EL "
                              "(seconds after the first set answered, then azimuth and elevation in degrees)")
        if not last <= t < math.inf:
            raise ConfigError(f"{name} = {text!r} is out of range: entry {k} T = {t!r} must be >= {last:g} "
                              "(the previous entry's) and finite [s]")
        if not -180.0 <= az <= 180.0:
            raise ConfigError(f"{name} = {text!r} is out of range: entry {k} AZ = {az!r} must be >= -180 and "
                              "<= 180 [deg]")
        if not lo <= math.radians(el) <= hi:
            raise ConfigError(f"{name} = {text!r} is out of range: entry {k} EL = {el!r} must be >= "
                              f"{math.degrees(lo):.4g} and < {math.degrees(hi):.4g} [deg] (reference_elevation's range)")
        moves.append((t, math.radians(az), math.radians(el)))
        last = t
    return tuple(moves)


class ReferenceSchedule:
    """The clock of ``reference_moves``: :meth:`due` at every set, before the law answers it,
    gives the (azimuth, elevation) [rad] to move the reference to at that set (the last entry
    due, when one or more fell due since the previous set), else None. T counts from the
    stamp of the first set it was asked about (since :meth:`restart`). The node and the
    in-process runner both use it, so a scheduled move lands on the same set in both."""

    def __init__(self, text: str) -> None:
        self.moves = parse_reference_moves(text)
        self.restart()

    def restart(self) -> None:
        """A new flight: T counts from the next set again."""
        self._first_ns: int | None = None
        self._next = 0

    def shift(self, delta_ns: int) -> None:
        """The stamps stepped by ``delta_ns`` [ns] (a clock stepped, the flight going on): T
        counts on from where it was."""
        if self._first_ns is not None:
            self._first_ns += int(delta_ns)

    @property
    def pending(self) -> bool:
        """An entry has yet to fall due (:meth:`due` can still give a target)."""
        return self._next < len(self.moves)

    def due(self, stamp_ns: int) -> tuple[float, float] | None:
        if not self.pending:
            return None
        if self._first_ns is None:
            self._first_ns = int(stamp_ns)
        target = None
        while self._next < len(self.moves) and \
                self._first_ns + round(self.moves[self._next][0] * 1e9) <= stamp_ns:
            target = self.moves[self._next][1:]
            self._next += 1
        return target


class CurveAnnouncer:
    """When ``kite/controller/reference_path`` is (re)sent, for kite-controller and the
    in-process runner alike: whenever the curve tracked is not the one sent last — at start-up,
    after a change that moves it at once, and after an answer (``stamp``: the set's) that finds
    it moved by a move or an acquisition far from it — but while it moves at most once per
    :attr:`PERIOD_NS` of set stamps (and once more when it arrives)."""

    PERIOD_NS = 1_000_000_000

    def __init__(self) -> None:
        self.sent: tuple[float, float, bool] | None = None  # (azimuth, elevation, reverse) last sent
        self.sent_stamp: int | None = None  # the set after which a moving curve was last sent

    def new_period(self) -> None:
        """A move was requested: the next answer that finds the curve moved sends it."""
        self.sent_stamp = None

    def due(self, controller: "TrackingController", stamp: int | None = None) -> bool:
        """True if the curve ``controller`` tracks is to be sent now (and counts it as sent)."""
        ref = controller.reference
        curve = (ref.azimuth, ref.elevation, ref.reverse)
        if curve == self.sent:
            return False
        if (stamp is not None and controller.reference_moving and self.sent_stamp is not None
                and stamp - self.sent_stamp < self.PERIOD_NS):
            return False
        self.sent, self.sent_stamp = curve, stamp
        return True


class Sample:
    """One validated measurement with the quantities every law needs (Python floats)."""

    __slots__ = ("stamp_ns", "kin", "quaternion", "airspeed", "dt", "gamma_ref", "tangent_ref",
                 "theta", "theta_ref", "theta_ref_rate", "mu", "mu_rate", "s_c", "theta_rate")

    def __init__(self, stamp_ns: int, kin: SampleKinematics, quaternion: tuple, airspeed: float):
        self.stamp_ns = stamp_ns
        self.kin = kin
        self.quaternion = quaternion
        self.airspeed = airspeed
        self.dt = _NAN  # interval since the previous sample used by the tracker [s] (nan: acquisition)


class TrackingController:
    """Base class: the tracking pipeline of the module docstring around a law.

    Subclasses implement :meth:`_law` (and :meth:`_reset_law`, :meth:`_restart_law`,
    :meth:`_commit`, :meth:`_errors`).
    """

    #: name used by :func:`kite_controller.make_controller`
    name: ClassVar[str] = ""
    config: TrackingConfig

    def __init__(self, config: TrackingConfig):
        self.config = config
        self.reference = FigureEight(config.reference_azimuth, config.reference_elevation,
                                     reverse=config.reference_direction == "reversed")
        self._limit = config.steering_limit
        self._rate_limit = config.steering_rate_limit
        self._timeout_ns = ns_from_seconds(config.measurement_timeout)
        self._path_gain = config.path_length_gain
        self._lead = config.reference_lead / config.rate
        self.reset()

    # ------------------------------------------------------------------ public API
    def reset(self) -> None:
        """Forget all state: command back to 0, reference re-acquired at the next sample,
        estimator back to its initial weights. A reference move under way ends where it was
        going (the config's start point)."""
        cfg = self.config
        if (self.reference.azimuth, self.reference.elevation) != (cfg.reference_azimuth, cfg.reference_elevation):
            self.reference = self.reference.moved(cfg.reference_azimuth, cfg.reference_elevation)
        self._slew_target: tuple[float, float] | None = None
        self._reacquire = False
        self._acquisition_moves = 0
        self._acquisitions = 0
        self._carried = False  # continue_reference: taking over a flying kite
        self._frozen = False  # freeze_reference: the curve stays where it is
        self._u = 0.0
        self._last_stamp: int | None = None  # last measurement answered (any status)
        self._last_command_ns: int | None = None  # time of the last command change/decision
        self._start_ns: int | None = None  # first usable measurement (adaptation hold-off)
        self._restart_tracker()
        self._reset_law()

    @property
    def steering(self) -> float:
        """The current command u* [rad]."""
        return self._u

    def continue_from(self, steering: float) -> None:
        """Take ``steering`` [rad] as the command in effect (a rebuilt controller taking over a
        flying kite): the next command moves from it within the rate limit, not from 0.
        Clipped to the magnitude limit; a non-finite value is ignored."""
        u = float(steering)
        if math.isfinite(u):
            self._u = min(max(u, -self._limit), self._limit)

    def move_reference(self, azimuth: float | None = None, elevation: float | None = None) -> None:
        """Move the figure eight in flight so that it starts at (``azimuth``, ``elevation``)
        [rad] (None: keep that coordinate), keeping everything the law has learnt.

        Thesis §6.2 asks for "smooth transitions between different regimes of operation": with
        ``reference_slew_rate`` > 0 the start point travels there along a straight line in
        (azimuth, elevation) at that angular speed on the sphere, one step per tracked sample,
        and the curve is always the (5.1) figure eight of its current start
        (:meth:`FigureEight.moved`); μ's rate counts the curve's own motion. With 0 the curve
        moves at once and the reference is re-acquired at the next sample, as after a gap.
        Before the first tracked sample the curve moves at once (there is no flight to carry
        over). The target is validated as the config fields (``ConfigError`` naming the field)
        and becomes :attr:`config`'s ``reference_azimuth``/``reference_elevation``; a move under
        way is redirected.
        """
        cfg = self.config
        self.retarget(cfg.replace(reference_azimuth=cfg.reference_azimuth if azimuth is None else float(azimuth),
                                  reference_elevation=cfg.reference_elevation if elevation is None else float(elevation)))

    def retarget(self, config: TrackingConfig) -> None:
        """Take ``config``'s :data:`RETARGET_FIELDS` in flight: the :data:`MOVE_FIELDS` (where
        the curve goes, how fast, when an acquisition moves it), as :meth:`move_reference`
        does, and ``on_stale``, ``stale_command_limit``; every other field must be the current config's (``ValueError``
        otherwise: those need a new law)."""
        if not isinstance(config, type(self.config)):
            raise TypeError(f"retarget needs a {type(self.config).__name__}, not {type(config).__name__}")
        other = [f.name for f in dataclasses.fields(config)
                 if f.name not in RETARGET_FIELDS and getattr(config, f.name) != getattr(self.config, f.name)]
        if other:
            raise ValueError(f"retarget changes only {', '.join(sorted(RETARGET_FIELDS))}, not {', '.join(other)}")
        self.config = config
        goal = (config.reference_azimuth, config.reference_elevation)
        if goal == (self.reference.azimuth, self.reference.elevation):
            self._slew_target = None
        elif config.reference_slew_rate > 0.0 and (self._last_tracked_ns is not None or self._carried):
            self._slew_target = goal
        else:  # at once; before the first sample there is nothing to carry over
            self.reference = self.reference.moved(*goal)
            self._slew_target = None
            self._reacquire = self._last_tracked_ns is not None

    def continue_reference(self, curve: FigureEight) -> None:
        """A rebuilt law taking over a flying kite: start from the curve the old law was
        tracking (``curve``, e.g. part-way through a move, or moved through the kite at an
        acquisition) and carry it on to this config's start at ``reference_slew_rate``, instead
        of jumping to it. Ignored for a curve flown the other way round, or without a slew."""
        cfg = self.config
        goal = (cfg.reference_azimuth, cfg.reference_elevation)
        self._carried = True  # in flight before its first sample: later moves slew too
        if (curve.reverse != self.reference.reverse or cfg.reference_slew_rate <= 0.0
                or (curve.azimuth, curve.elevation) == goal):
            return
        self.reference = curve
        self._ref = curve.evaluate(0.0)
        self._slew_target = goal

    @property
    def reference_moving(self) -> bool:
        """True while a :meth:`move_reference` is carrying the curve to its target."""
        return self._slew_target is not None

    def freeze_reference(self) -> None:
        """Stop a move where the curve is now, and move it no more, not even at an
        acquisition (a planner's copy of the law flies a frozen curve: moving it costs up to
        ~2 ms a sample)."""
        self._slew_target = None
        self._frozen = True

    @property
    def acquisitions(self) -> int:
        """How often the tracker (re-)acquired its reference: the first set, after a gap, after a
        move at once or a re-acquisition asked for (since the last :meth:`reset`)."""
        return self._acquisitions

    @property
    def acquisition_moves(self) -> int:
        """How often an acquisition far from the curve moved it through the kite (since the
        last :meth:`reset`)."""
        return self._acquisition_moves

    def _move_through(self, gamma, s: float) -> FigureEight:
        """Acquisition far from the curve: move it (at once) so that γ_t(s) is the kite's γ,
        then carry it back to the config's start at ``reference_slew_rate``, as a move. The
        kite then starts on its reference, as in a flight started where it is, instead of
        μ's term pulling it across the sky to the curve. The start's elevation stays within the
        config's range (a kite too low or too high is not reached exactly)."""
        ref, cfg = self.reference, self.config
        v_t, w_t = ref.coordinates(s)
        w = math.asin(max(-1.0, min(1.0, gamma[2])))
        lo, hi = _ELEVATION_RANGE
        elevation = min(max(ref.elevation + (w - w_t), lo), hi)
        # w(s) shifts with the start's elevation; v(s) does not, exactly: one azimuth correction
        at_elevation = ref.moved(ref.azimuth, elevation)
        shift = math.atan2(gamma[1], gamma[0]) - at_elevation.coordinates(s)[0]
        # within π of the config's azimuth, so the slew home takes the short way round
        azimuth = cfg.reference_azimuth + math.remainder(ref.azimuth + shift - cfg.reference_azimuth, _TWO_PI)
        self.reference = at_elevation.moved(azimuth, elevation)
        self._acquisition_moves += 1
        goal = (cfg.reference_azimuth, cfg.reference_elevation)
        self._slew_target = None if goal == (azimuth, elevation) else goal
        return self.reference

    def _slew(self, dt: float) -> FigureEight:
        """Advance a reference move by ``dt`` [s]; returns the curve before the step."""
        before = self.reference
        az, el = before.azimuth, before.elevation
        goal_az, goal_el = self._slew_target
        distance = math.hypot((goal_az - az) * math.cos(el), goal_el - el)
        step = self.config.reference_slew_rate * dt
        if distance <= step:
            az, el = goal_az, goal_el
            self._slew_target = None
        else:
            f = step / distance
            az, el = az + f * (goal_az - az), el + f * (goal_el - el)
        self.reference = before.moved(az, el)
        return before

    def observe_set_age(self, age_ns: int) -> None:
        """The set about to be answered arrived ``age_ns`` [ns] after its stamp (the caller's
        clock). Laws that compensate a measured dead time use it; the default ignores it."""

    def restore_set_ages(self, ages) -> None:
        """Start from these set ages [ns], oldest first (a rebuilt controller taking over the
        stream); the default ignores them."""

    def refusal(self, m: MeasurementSet) -> str | None:
        """Why :meth:`update` would hold its command for ``m`` before tracking it (a stamp not
        after the last, non-finite values, a bad attitude, a path speed out of range), else
        None; changes nothing (a supervisor asks before it plans from a set)."""
        if self._last_stamp is not None and int(m.stamp_ns) <= self._last_stamp:
            return "non_monotonic_stamp"
        checked = self._checked(m)
        return checked if isinstance(checked, str) else None

    def _checked(self, m: MeasurementSet):
        """(r, v, a, aw, q, |q|, kinematics) of ``m``, or the reason it cannot be tracked."""
        try:
            r = m.position.tolist()
            v = m.velocity.tolist()
            a = m.acceleration.tolist()
            aw = m.apparent_wind.tolist()
            q = m.attitude.tolist()
            if not (len(r) == len(v) == len(a) == len(aw) == 3 and len(q) == 4):
                raise ValueError
            finite = math.isfinite(math.fsum(r + v + a + aw + q))
        except (AttributeError, TypeError, ValueError, OverflowError):
            finite = False
        if not finite:
            return "non_finite_input"
        qn = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if abs(qn - 1.0) > 1e-3:
            return "bad_attitude"
        kin = sample_kinematics(r, v, a)
        if isinstance(kin, str):
            return kin
        if not math.isfinite(kin.speed + kin.x_dot + kin.y_dot + kin.x_ddot + kin.y_ddot):
            # finite inputs whose products overflow (|v| ~ 1e154 m/s): held before the state is touched
            return "non_finite_input"
        if kin.speed < self.config.min_path_speed:
            return "path_speed_zero"
        if kin.speed > self.config.max_path_speed:
            return "path_speed_implausible"
        return r, v, a, aw, q, qn, kin

    def update(self, m: MeasurementSet) -> ControllerOutput:
        """Answer one measurement set: the new steering command u [rad] (u* + ũ of the law, within
        the magnitude and rate limits) and telemetry (θ, θ_t, μ, e of (4.9), s_c, ...)."""
        stamp = int(m.stamp_ns)
        if self._last_stamp is not None and stamp <= self._last_stamp:
            return self._held_output(stamp, "non_monotonic_stamp", None)
        dt_cmd = (stamp - self._last_command_ns) * 1e-9 if self._last_command_ns is not None else 1.0 / self.config.rate
        self._last_stamp = stamp
        checked = self._checked(m)
        if isinstance(checked, str):
            return self._hold(stamp, dt_cmd, checked, None)
        r, v, a, aw, q, qn, kin = checked
        sample = Sample(stamp, kin, (q[0] / qn, q[1] / qn, q[2] / qn, q[3] / qn),
                        math.sqrt(aw[0] * aw[0] + aw[1] * aw[1] + aw[2] * aw[2]))
        self._track(sample)
        if self._start_ns is None:
            self._start_ns = stamp
        u_wanted, reason = self._law(sample, dt_cmd)
        if reason is not None:
            return self._hold(stamp, dt_cmd, reason, sample)
        u = self._apply_limits(u_wanted, dt_cmd)
        self._commit(sample, u, u_wanted, dt_cmd)
        self._u = u
        self._last_command_ns = stamp
        return self._output(stamp, OK, sample, u_wanted)

    def stale(self, now_ns: int) -> ControllerOutput:
        """Watchdog answer when no measurement has arrived for a while.

        If the last measurement is older than ``measurement_timeout`` the command is held
        (``on_stale = "hold"``) or ramped towards 0 at the rate limit (``"neutral"``), with
        status ``"stale"``; otherwise the current command is returned with status ``"ok"``.
        The tracker re-acquires the reference at the next measurement.
        """
        now_ns = int(now_ns)
        fresh = self._last_stamp is not None and now_ns - self._last_stamp <= self._timeout_ns
        if fresh:
            return ControllerOutput(now_ns, self._u, self._reference_point(), OK)
        if self.config.on_stale == "neutral":
            # the ramp starts when the data went stale: counted from the last command, the first
            # stale command made up the whole timeout at once (0.05 rad/s × 0.5 s = 0.025 rad,
            # more than the ±0.015 range: a step to neutral in one message; a review)
            since = self._last_command_ns
            if since is not None and self._last_stamp is not None:
                since = max(since, self._last_stamp + self._timeout_ns)
            dt = (now_ns - since) * 1e-9 if since is not None else 0.0
            step = self._rate_limit * max(0.0, min(dt, self.config.measurement_timeout))
            self._u -= max(-step, min(step, self._u))  # towards 0 by at most one rate-limited step
        # a held command is a command too: the next update's rate limit counts from it
        self._last_command_ns = now_ns
        return ControllerOutput(now_ns, self._u, self._reference_point(), "stale")

    # ------------------------------------------------------------------ tracker
    def _restart_tracker(self) -> None:
        self._s: float | None = None  # corrected path length, cumulative
        self._q = 0.0  # ds_c/dt at the last tracked sample
        self._theta: float | None = None
        self._last_tracked_ns: int | None = None
        self._ref = self.reference.evaluate(0.0)

    def _reference_point(self) -> np.ndarray:
        return np.array(self._ref[0])

    def _path_rate(self, kin: SampleKinematics, ref_point) -> float:
        """ds_c/dt at a sample for the reference point ``ref_point`` = evaluate(s_c)."""
        gt, tt = ref_point[0], ref_point[1]
        gd = kin.gamma_dot
        g = kin.gamma
        rate = gd[0] * tt[0] + gd[1] * tt[1] + gd[2] * tt[2]
        if self._path_gain:
            rate += self._path_gain * ((g[0] - gt[0]) * tt[0] + (g[1] - gt[1]) * tt[1] + (g[2] - gt[2]) * tt[2])
        return rate

    def _track(self, smp: Sample) -> None:
        """Steps 3–4 of the module docstring; fills the tracking fields of ``smp``."""
        kin = smp.kin
        gdx, gdy, gdz = kin.gamma_dot
        ref = self.reference
        stale = (self._last_tracked_ns is None or self._reacquire
                 or smp.stamp_ns - self._last_tracked_ns > self._timeout_ns)
        before = None  # the curve before this sample's step of a reference move
        if stale:
            self._reacquire = False
            self._acquisitions += 1
            if self._last_tracked_ns is not None:
                self._restart_law()
            heading = (gdx / kin.speed, gdy / kin.speed, gdz / kin.speed)
            s = ref.closest(kin.gamma, heading, self.config.acquire_heading_weight)
            if not self._frozen and self.config.reference_slew_rate > 0.0 and \
                    math.dist(kin.gamma, ref.evaluate(s)[0]) > self.config.acquire_move_distance:
                ref = self._move_through(kin.gamma, s)
            if self._s is not None:
                # keep s_c cumulative across a re-acquisition: the lap that puts it from a quarter
                # lap behind where it was to three quarters ahead (the kite flew on in the gap).
                # The lap of the old s_c (floor) had moved it back or on by almost a lap when the
                # gap spanned a lap's end, and the run's settling and cycles with it (a review:
                # settle 22.1 s -> 44.4 s for a 1.5-s gap at 21.5 s)
                length = ref.length
                s += length * math.ceil((self._s - 0.25 * length - s) / length)
            self._ref = ref.evaluate(s)
            self._theta = None
        else:
            dt = (smp.stamp_ns - self._last_tracked_ns) * 1e-9
            smp.dt = dt
            if self._slew_target is not None:
                before = self._slew(dt)
                ref = self.reference
            # Heun's rule for ds_c/dt = γ̇·T_t(s_c) + k_s (γ − γ_t(s_c))·T_t(s_c), γ̇ and γ linear
            # between the samples (k_s = path_length_gain; 0 is Definition 4.2.1 exactly).
            s_pred = self._s + dt * self._q
            at_pred = ref.evaluate(s_pred)
            rate = self._path_rate(kin, at_pred)
            if before is not None:  # a moving curve: its own motion along T_t is not the kite's
                rate -= _dot(_motion(at_pred[0], before.evaluate(s_pred)[0], dt), at_pred[1])
            s = self._s + 0.5 * dt * (self._q + rate)
            self._ref = ref.evaluate(s)
        gt, tt, th_t, dth_t = self._ref
        q = self._path_rate(kin, self._ref)
        motion = at_before = None
        if before is not None:  # ∂γ_t/∂t at this s_c, over the sample's step of the move
            at_before = before.evaluate(s)
            motion = _motion(gt, at_before[0], smp.dt)
            q -= _dot(motion, tt)
        self._s, self._q, self._last_tracked_ns = s, q, smp.stamp_ns
        # θ: unwrapped angle of γ̇ in (e1, e2); branch chosen against θ_t at acquisition.
        heading = kin.heading
        if self._theta is None:
            theta = heading + _TWO_PI * round((th_t - heading) / _TWO_PI)
        else:
            theta = self._theta + ((heading - self._theta + math.pi) % _TWO_PI - math.pi)
        self._theta = theta
        # μ and dμ/dt (§4.2.2) with J x = γ_t × x and γ̇_t = T_t ds_c/dt (+ ∂γ_t/∂t while moving).
        gx, gy, gz = kin.gamma
        dx, dy, dz = gx - gt[0], gy - gt[1], gz - gt[2]
        nx = gt[1] * tt[2] - gt[2] * tt[1]
        ny = gt[2] * tt[0] - gt[0] * tt[2]
        nz = gt[0] * tt[1] - gt[1] * tt[0]
        ddx, ddy, ddz = gdx - q * tt[0], gdy - q * tt[1], gdz - q * tt[2]
        if motion is not None:  # γ̇_t = T_t ds_c/dt + ∂γ_t/∂t on a moving curve
            ddx -= motion[0]
            ddy -= motion[1]
            ddz -= motion[2]
        side = nx * dx + ny * dy + nz * dz
        if self.config.mu_definition == "lateral":
            # μ = n·d, dμ/dt = ṅ·d + n·ḋ with ṅ = −(ds_c/dt) κ_g T_t (κ_g of the reference).
            kappa = ref.geodesic_curvature(s)
            mu = side
            mu_rate = -q * kappa * (tt[0] * dx + tt[1] * dy + tt[2] * dz) + nx * ddx + ny * ddy + nz * ddz
            if at_before is not None:  # and the normal's own turn on a moving curve, ∂n/∂t·d
                bg, bt = at_before[0], at_before[1]
                n_old = (bg[1] * bt[2] - bg[2] * bt[1], bg[2] * bt[0] - bg[0] * bt[2], bg[0] * bt[1] - bg[1] * bt[0])
                mu_rate += _dot(_motion((nx, ny, nz), n_old, smp.dt), (dx, dy, dz))
        else:
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            sign = 1.0 if side > 0.0 else (-1.0 if side < 0.0 else 0.0)
            mu = sign * dist
            if dist > 0.0:
                mu_rate = sign * (dx * ddx + dy * ddy + dz * ddz) / dist
            else:
                mu_rate = nx * gdx + ny * gdy + nz * gdz
        smp.gamma_ref, smp.tangent_ref = gt, tt
        smp.theta, smp.theta_ref = theta, th_t
        lead = self._lead
        smp.theta_ref_rate = (ref.dtheta_ds(s + q * lead) if lead else dth_t) * q
        smp.mu, smp.mu_rate, smp.s_c = mu, mu_rate, s
        rate = kin.theta_rate
        if self.config.sphere_term == "thesis":  # (4.4) as printed: sin w instead of tan w
            rate += (kin.tan_w - kin.gamma[2]) * kin.x_dot
        smp.theta_rate = rate

    # ------------------------------------------------------------------ limits and outputs
    def _apply_limits(self, u_wanted: float, dt: float) -> float:
        """Magnitude and rate limits; non-finite wishes keep the current command."""
        if not math.isfinite(u_wanted):
            return self._u
        step = self._rate_limit * max(0.0, min(dt, self.config.measurement_timeout))
        u = min(max(u_wanted, self._u - step), self._u + step)
        return min(max(u, -self._limit), self._limit)

    def _hold(self, stamp: int, dt: float, reason: str, sample: Sample | None) -> ControllerOutput:
        """Keep u* (already within the limits) and let the law drop its interval data."""
        self._hold_law(sample)
        self._last_command_ns = stamp
        return self._held_output(stamp, reason, sample)

    def _held_output(self, stamp: int, reason: str, sample: Sample | None) -> ControllerOutput:
        if sample is None:
            return ControllerOutput(stamp, self._u, self._reference_point(), reason, weights=self._weights())
        return self._output(stamp, reason, sample, _NAN)

    def _output(self, stamp: int, status: str, smp: Sample, u_wanted: float) -> ControllerOutput:
        e, e_m, b_hat = self._errors(smp)
        return ControllerOutput(
            stamp_ns=stamp, steering=self._u, reference=np.array(smp.gamma_ref), status=status,
            tracking_error=e, modified_tracking_error=e_m, turning_angle=smp.theta,
            reference_turning_angle=smp.theta_ref, signed_tracking_error=smp.mu,
            signed_tracking_error_rate=smp.mu_rate, corrected_path_length=smp.s_c,
            turning_angle_rate=smp.theta_rate, reference_turning_angle_rate=smp.theta_ref_rate,
            steering_unlimited=u_wanted, control_effectiveness=b_hat, weights=self._weights())

    # ------------------------------------------------------------------ law hooks
    def _reset_law(self) -> None:
        """Full reset of the law's state."""

    def _restart_law(self) -> None:
        """The tracker re-acquired after a gap: drop interval data (keep learned state)."""

    def _hold_law(self, sample: Sample | None) -> None:
        """The command is being held this step."""

    def _law(self, smp: Sample, dt: float) -> tuple[float, str | None]:
        """The wanted command u [rad] (before limits), or (nan, reason) to hold."""
        raise NotImplementedError

    def _commit(self, smp: Sample, u: float, u_wanted: float, dt: float) -> None:
        """The limited command u has been decided."""

    def _errors(self, smp: Sample) -> tuple[float, float, float]:
        """(e, e_m, B̂) for the telemetry of this sample."""
        raise NotImplementedError

    def _weights(self) -> np.ndarray | None:
        return None

