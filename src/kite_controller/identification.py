"""The side-force control derivative C_y and the actuation delay, identified from flight data.

The adaptive law needs initial estimates of the body-frame control derivatives C of (4.5).
On the simulated plant they come from its model (``initial_cy`` = the NACA 0018 lift slope,
C_S = C_L); on a real kite nobody knows them. The thesis obtained its multi-body kite's by
"fitting the linear model C_i = C_i,0 + C_i,u u to the aerodynamic forces observed in manually
controlled simulations using the method of least squares" (§5.4). This module does that for
the side force, from what the controller itself measures (a kite-record bag of a flight under
a pilot, the PI law or the adaptive law, or a simulated run):

* the specific force f = r̈ − g (the measured kinematic acceleration less gravity, g along
  −z of the ground frame);
* its component along body y, f·y_b, from the attitude (docs/interface.md: body y is the
  thesis' −e_y, the direction a positive side-force coefficient pushes);
* the dynamic pressure times the area, q S = ½ ρ |v_a|² S, from the apparent wind;
* the steering in effect at each sample: the last command sent more than a delay d before
  the sample's stamp (a zero-order hold, the actuator's), if it is at most
  ``max_command_age`` old there (a controller sends one per set, so an older one means it
  stopped sending: deactivated, handed back to a pilot, a gap; such samples are left out).

and the least-squares fit, over the samples, of

    m f·y_b = q S (C_y0 + C_y u(t − d)),                                                 (1)

for each delay d of a scan, on the samples that have a command in effect at every scanned
delay (so that each delay is judged on the same samples), keeping the d of the smallest
residual. Fitting forces (both sides times q S) rather than coefficients keeps slow samples,
whose coefficient is mostly noise, from dominating. Times are compared in integer nanoseconds:
in a lockstep simulation a command often acts exactly at a sample's stamp, and a sample taken
at that instant was taken before it (float seconds had rounded such ties either way).

Why body y only. Along body y the tether pulls nothing: the pod under the kite keeps the line
perpendicular to the sideways steering direction, the argument of the thesis for Assumption
4.2.2 ("the sideways steering forces are unaffected by the cable dynamics"), and on the
simulated chain tether exactly so (its kite–pod element lies in the body x–z plane; only the
element's own drag leaks in). Along body x and z the line's tension (kilonewtons, varying over
every lap) would enter (1) and bias any fit against u, so C_x and C_z are not identified here;
the law's defaults (0) stay.

Why the configured mass. (4.5) uses C only as ρ v_a² S C / (2 m r): the law flies on C/m. So
C_y is identified for the mass ``kite_mass`` the law will be told of: what the data fix is the
sensitivity of the measured acceleration to u, and C_y = m × that sensitivity × 2/(ρ v_a² S).
(On the simulated chain tether the side force moves the 13.07-kg kite node only, so with the
thesis' m = 20 kg the identified C_y is 20/13.07 of the lift slope: docs/controller.md,
deviation 11, found by hand, comes out of the data.)

The delay. A residual over d is constant between the instants at which a command's switching
time, sent + d, crosses a sample stamp, so the data fix a delay only to an interval: the best
one is reported whole, ``delay_range_s`` = [lo, hi) (on a 10-Hz lockstep simulation up to one
sample period wide). Noise can make a neighbouring interval fit nearly as well, so
``delay_consistent_s`` is the span of the delays the data cannot tell from the best: those
whose residual exceeds the best one's by less than ``delay_significance`` standard errors
(batch means over the ``segments`` below). The delay is the time from a command's log time to
its effect on the side force: the actuation latency plus the actuator's own lag, less the
recorder's clock's lead on the sensor's if they differ (so a recorder ahead gives negative
delays: the scan starts at −0.5 s). Delays not told from the best that reach an end of the
scan are no fit: the true one may lie beyond it (:meth:`SideForceFit.problem`).

The figures' uncertainty: the samples are split into ``segments`` consecutive batches, each
fitted at the chosen delay; ``cy_standard_error`` is the batches' standard deviation over
√(batches used) (batch means: the samples' errors are correlated from one to the next, so the
textbook least-squares error would be too small). A batch whose steering hardly varied shows
no derivative and is not used; fewer than half the batches used is too little steering to
tell the error (:meth:`SideForceFit.problem`).

Plain NumPy; no rclpy. ``kite-identify RUN_OR_BAG`` (kite_sim.cli.identify) reads a bag.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from kite_msgs_py.config import Config, ConfigError, param
from kite_msgs_py.frames import matrix_from_quaternion
from kite_msgs_py.measurement import MeasurementSet

__all__ = ["IdentificationConfig", "FlightData", "SideForceFit", "identify_side_force", "MAX_DELAY_SPREAD_S"]

#: delays not told from the best spanning more than this beyond the best interval [s] (three
#: sample periods at 10 Hz) are said (:meth:`SideForceFit.notes`)
MAX_DELAY_SPREAD_S = 0.3


@dataclasses.dataclass(frozen=True)
class IdentificationConfig(Config):
    """What the identification assumes and scans; the mass, area and density are the law's (4.5)."""

    section = "identify"

    kite_mass: float = param(20.0, ge=0.01, le=1e4, unit="kg",
                             doc="m of (4.5) the law is told of (its kite_mass): C_y is identified for it")
    kite_area: float = param(11.0, ge=0.01, le=1e4, unit="m^2", doc="S of (4.5), the law's kite_area")
    air_density: float = param(1.225, ge=0.01, le=10.0, unit="kg/m^3", doc="ρ of (4.5), the law's air_density")
    gravity: float = param(9.81, ge=0.0, le=30.0, unit="m/s^2", doc="gravity taken out of the measured acceleration")
    min_airspeed: float = param(5.0, ge=0.0, le=100.0, unit="m/s",
                                doc="samples slower than this are left out (their side force is mostly noise)")
    min_delay: float = param(-0.5, ge=-10.0, le=10.0, unit="s",
                             doc="the shortest actuation delay scanned (negative: the recorder's clock ahead of the "
                                 "sensor's, or a steering logged after it acted)")
    max_delay: float = param(1.0, ge=-10.0, le=10.0, unit="s", doc="the longest actuation delay scanned")
    delay_step: float = param(0.001, ge=1e-6, le=1.0, unit="s", doc="the scan's step")
    max_command_age: float = param(0.5, gt=0.0, le=60.0, unit="s",
                                   doc="a command older than this at a sample (from its effect) is no longer in "
                                       "effect: the sender stopped; the sample is left out")
    segments: int = param(10, ge=2, le=1000, unit="-", doc="consecutive batches for the standard errors")
    delay_significance: float = param(2.0, gt=0.0, le=100.0, unit="-",
                                      doc="standard errors by which a delay's residual must exceed the best one's "
                                          "to be told from it")
    min_samples: int = param(100, ge=10, le=10**9, unit="-", doc="fewer usable samples are refused")
    min_steering_std: float = param(1e-4, gt=0.0, le=1.0, unit="rad",
                                    doc="steering that varied less is refused: it cannot show a derivative")

    def check(self) -> None:
        if self.max_delay < self.min_delay:
            raise ConfigError(f"{self.section}.min_delay = {self.min_delay!r} and max_delay = {self.max_delay!r} are "
                              "out of range: min_delay must be <= max_delay [s]")
        if (self.max_delay - self.min_delay) / self.delay_step > 20_000:
            raise ConfigError(f"{self.section}.delay_step = {self.delay_step!r} is out of range: must be >= "
                              f"(max_delay - min_delay) / 20000 = {(self.max_delay - self.min_delay) / 2e4:g} [s]")


@dataclasses.dataclass(frozen=True)
class FlightData:
    """Measured samples and the commands sent, on one clock [ns].

    ``stamp_ns`` (n,) sample times (int64); ``acceleration`` (n, 3) kinematic r̈ [m/s²] and
    ``apparent_wind`` (n, 3) v_w − ṙ [m/s] in the ground frame; ``attitude`` (n, 4) body → ground
    quaternions (x, y, z, w); ``command_ns`` (k,) when each steering command was sent (a bag's
    log time, int64), ``command`` (k,) its value [rad]; ``release_ns`` (n,) or None: when each
    set was complete on the commands' clock (the log time of its last part), which bounds the
    delay from below (a command answers a set only after it is complete)."""

    stamp_ns: np.ndarray
    acceleration: np.ndarray
    apparent_wind: np.ndarray
    attitude: np.ndarray
    command_ns: np.ndarray
    command: np.ndarray
    release_ns: np.ndarray | None = None

    @classmethod
    def from_sets(cls, sets: Sequence[MeasurementSet], commands_ns: Sequence[tuple[int, float]],
                  release_ns: Sequence[int] | None = None) -> "FlightData":
        """From measurement sets, (time sent [ns], steering [rad]) pairs and optionally each
        set's release time [ns] (in the sets' order); sorted by time here."""
        order = sorted(range(len(sets)), key=lambda i: sets[i].stamp_ns)
        commands_ns = sorted(commands_ns, key=lambda c: c[0])
        return cls(
            stamp_ns=np.array([sets[i].stamp_ns for i in order], dtype=np.int64),
            acceleration=np.array([sets[i].acceleration for i in order], dtype=float).reshape(-1, 3),
            apparent_wind=np.array([sets[i].apparent_wind for i in order], dtype=float).reshape(-1, 3),
            attitude=np.array([sets[i].attitude for i in order], dtype=float).reshape(-1, 4),
            command_ns=np.array([t for t, _ in commands_ns], dtype=np.int64),
            command=np.array([u for _, u in commands_ns], dtype=float),
            release_ns=None if release_ns is None else np.array([release_ns[i] for i in order], dtype=np.int64),
        )

    def release_lags_s(self) -> tuple[float, float, float] | None:
        """(smallest, median, largest) release − stamp [s] (None without release times). Each is
        the measurement latency plus the commands' clock's lead on the sensor's, so that lead is at
        most the smallest, and the delay from a command's log time to its effect at least its
        negative (a late straggler or the sets queued over a link outage only raise the largest)."""
        if self.release_ns is None or not len(self.stamp_ns):
            return None
        lag = (self.release_ns - self.stamp_ns) * 1e-9
        return float(lag.min()), float(np.median(lag)), float(lag.max())

    def window(self, start_s: float | None = None, end_s: float | None = None) -> "FlightData":
        """Only the samples stamped within [start_s, end_s] seconds after the first one."""
        if not len(self.stamp_ns):
            return self
        rel = (self.stamp_ns - self.stamp_ns[0]) * 1e-9
        keep = np.ones(len(rel), dtype=bool)
        if start_s is not None:
            keep &= rel >= start_s
        if end_s is not None:
            keep &= rel <= end_s
        return dataclasses.replace(self, stamp_ns=self.stamp_ns[keep], acceleration=self.acceleration[keep],
                                   apparent_wind=self.apparent_wind[keep], attitude=self.attitude[keep],
                                   release_ns=None if self.release_ns is None else self.release_ns[keep])


@dataclasses.dataclass(frozen=True)
class SideForceFit:
    """The fit of (1) at the best delay (see the module docstring).

    Attributes
    ----------
    cy : C_y [1/rad], the law's ``initial_cy`` for ``kite_mass``.
    cy0 : the side-force coefficient at u = 0 [-] (a real kite's asymmetry; 0 on the plant).
    trim_steering : −cy0/cy [rad], the steering at which the side force vanishes.
    cy_standard_error : batch-means standard error of ``cy`` [1/rad] (NaN with under 2 batches).
    batches_used, segments : batches whose steering varied enough to be fitted, of how many.
    delay_range_s : (lo, hi) [s], the delays that fit best (the residual is the same over it).
    delay_consistent_s : (lo, hi) [s], the span of the delays not told from the best.
    delay_scan_s : (first, last) [s], the delays scanned.
    delay_at_scan_end : whether the delays not told from the best include the scan's first or
        last (the true one may lie beyond it).
    samples : samples in the fit; ``left_out``: samples not finite, slower than
        ``min_airspeed``, without a command in effect at the best delay (``no_recent_command``),
        or only at some other scanned delay (``scan_overlap``: each delay is judged on the same
        samples), by reason.
    r_squared : 1 − residual / variance of m f·y_b [-].
    residual_rms_n : rms of the fit's residual [N] (of the side force per the configured mass).
    steering_std : standard deviation of the steering in the fit [rad] (its excitation).
    delays_s, mean_square : the scan: each delay [s] and the fit's mean square residual there [N²].
    kite_mass, kite_area, air_density : what it was identified for.
    """

    cy: float
    cy0: float
    trim_steering: float
    cy_standard_error: float
    batches_used: int
    segments: int
    delay_range_s: tuple[float, float]
    delay_consistent_s: tuple[float, float]
    delay_scan_s: tuple[float, float]
    delay_at_scan_end: bool
    samples: int
    left_out: dict[str, int]
    r_squared: float
    residual_rms_n: float
    steering_std: float
    delays_s: np.ndarray
    mean_square: np.ndarray
    kite_mass: float
    kite_area: float
    air_density: float

    def as_dict(self) -> dict:
        """JSON-ready figures (the scan left out)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("delays_s", "mean_square")}
        for name in ("delay_range_s", "delay_consistent_s", "delay_scan_s"):
            out[name] = [round(v, 9) for v in out[name]]
        return out

    def problem(self) -> str | None:
        """Why these figures must not fly the law (one line), or None.

        * Fewer than half the batches with steering that varied: too little to tell the error.
        * A steering that explains less than a tenth of the side force (R² < 0.1; a flight
          measures 0.998 on the simulator, a steering unrelated to the side force 0.01–0.05): no
          clear side force from the steering (a command that never reached the actuator, a slack
          steering line).
        * A C_y less than ten standard errors from 0 (an error over 10 %): the flight's stretches
          disagree (too little or too noisy, or a delay that changed: a clock step).
        * The delays not told from the best reaching an end of the scan: the true one may lie
          beyond it.
        * A negative C_y: an actuator that steers the wrong way round. The contract's positive u
          turns the kite counter-clockwise about r/|r| (docs/interface.md), its side force along
          body +y, and the PI law and the preview count on that sign."""
        error = self.cy_standard_error
        if 2 * self.batches_used < self.segments or not math.isfinite(error):
            return (f"the steering varied in only {self.batches_used} of {self.segments} stretches of the flight: too "
                    "little steering to tell C_y's error (steer through the whole range, and often)")
        if not self.r_squared >= 0.1:
            share = math.floor(max(self.r_squared, 0.0) * 100.0)
            return (f"the steering explains only {share} % of the side force (C_y = {self.cy:.3g} ± {error:.2g} 1/rad): "
                    "the flight shows no clear side force from the steering (does the command reach the actuator? did "
                    "the flight steer?)")
        if abs(self.cy) < 10.0 * error:
            return (f"C_y = {self.cy:.3g} ± {error:.2g} 1/rad, an error over 10 %: the flight's stretches disagree (the "
                    "steering too sparse or the side force too noisy, or a delay that changed during the flight: a "
                    "recorder clock that stepped? cut the flight with --start / --end)")
        first, last = self.delay_scan_s
        if self.delay_at_scan_end:
            return (f"the delays that fit best reach the end of the scan [{first:g}, {last:g}] s: the true one may lie "
                    "beyond it (widen --min-delay / --max-delay; a recorder clock ahead of the sensor's gives "
                    "negative delays)")
        if self.cy < 0.0:
            return (f"C_y = {self.cy:.3g} 1/rad is negative: positive steering pushes this kite to its right "
                    "(body -y), against the contract's sign (docs/interface.md: a positive u turns the kite "
                    "counter-clockwise about r/|r|); reverse the actuator's sign and identify again")
        return None

    def notes(self) -> list[str]:
        """What a user should know of a fit that may fly (one line each): delays not told from
        the best spanning more than ``MAX_DELAY_SPREAD_S`` beyond the best interval, a delay the
        flight does not time (noise, or a delay that changed during it; C_y's own error says
        whether that matters, :meth:`problem`)."""
        (lo, hi), (c_lo, c_hi) = self.delay_range_s, self.delay_consistent_s
        if (lo - c_lo) + (c_hi - hi) > MAX_DELAY_SPREAD_S + 1e-9:
            return [f"the delay is not well timed: delays from {round(c_lo, 3):g} to {round(c_hi, 3):g} s fit about as "
                    f"well as the best, {round(lo, 3):g} to {round(hi, 3):g} s (a noisy side force, or a delay that "
                    "changed during the flight)"]
        return []

    def parameters(self) -> dict[str, float]:
        """The kite-controller parameters the fit gives (with the mass, area and density it is for)."""
        return {"kite_mass": self.kite_mass, "kite_area": self.kite_area, "air_density": self.air_density,
                "initial_cy": self.cy}


def _prepared(data: FlightData, config: IdentificationConfig) -> tuple[np.ndarray, ...]:
    """(stamps [ns], m f·y_b [N], q S [N], left-out counts) of the usable samples."""
    n = len(data.stamp_ns)
    for name, arr, width in (("acceleration", data.acceleration, 3), ("apparent_wind", data.apparent_wind, 3),
                             ("attitude", data.attitude, 4)):
        if np.shape(arr) != (n, width):
            raise ValueError(f"{name} has shape {np.shape(arr)}: must be ({n}, {width}), one row per stamp")
    if np.shape(data.command) != np.shape(data.command_ns) or np.ndim(data.command) != 1:
        raise ValueError(f"command has shape {np.shape(data.command)} and command_ns "
                         f"{np.shape(data.command_ns)}: must be one equal length")
    finite = (np.all(np.isfinite(data.acceleration), axis=1) & np.all(np.isfinite(data.apparent_wind), axis=1)
              & np.all(np.isfinite(data.attitude), axis=1))
    norms = np.linalg.norm(np.where(finite[:, None], data.attitude, 1.0), axis=1)
    finite &= np.abs(norms - 1.0) < 1e-3  # not a rotation: no body axis to project on
    airspeed = np.linalg.norm(np.where(finite[:, None], data.apparent_wind, 0.0), axis=1)
    fast = finite & (airspeed >= config.min_airspeed)
    left_out = {"not_finite": int(n - finite.sum()), "slow": int((finite & ~fast).sum())}
    idx = np.flatnonzero(fast)
    y_body = np.array([matrix_from_quaternion(q)[:, 1] for q in data.attitude[idx]]).reshape(-1, 3)
    specific = data.acceleration[idx] - np.array([0.0, 0.0, -config.gravity])
    side = config.kite_mass * np.einsum("ij,ij->i", specific, y_body)
    qs = 0.5 * config.air_density * airspeed[idx] ** 2 * config.kite_area
    return np.asarray(data.stamp_ns, dtype=np.int64)[idx], side, qs, left_out


def _in_effect(command_ns: np.ndarray, stamps_ns: np.ndarray, delay_ns: int, max_age_ns: int) -> np.ndarray:
    """Index of the command in effect at each stamp under ``delay_ns``: the last one with
    sent + delay < stamp (a sample taken at the instant a command acts was taken before it),
    if it acted at most ``max_age_ns`` before the stamp; −1: none."""
    j = np.searchsorted(command_ns + delay_ns, stamps_ns, side="left") - 1
    stale = (j >= 0) & (stamps_ns - (command_ns[np.maximum(j, 0)] + delay_ns) > max_age_ns)
    j[stale] = -1
    return j


def _fit(side: np.ndarray, qs: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(C_y0, C_y) of (1) by least squares."""
    coef, *_ = np.linalg.lstsq(np.column_stack((qs, qs * u)), side, rcond=None)
    return coef


def identify_side_force(data: FlightData, config: IdentificationConfig | None = None,
                        delay: float | None = None) -> SideForceFit:
    """Fit (1) (module docstring) to ``data``; ``delay`` [s] fixes the actuation delay instead
    of scanning ``config.min_delay`` … ``config.max_delay``.

    Raises ValueError, in one line, for data that cannot fix C_y: fewer than
    ``config.min_samples`` usable samples, or steering that varied by less than
    ``config.min_steering_std`` over them."""
    config = config or IdentificationConfig()
    if delay is not None and not (math.isfinite(delay) and abs(delay) <= 10.0):
        raise ValueError(f"delay = {delay!r} is out of range: must be >= -10 and <= 10 [s]")
    cmd_ns = np.asarray(data.command_ns, dtype=np.int64)
    cu = np.asarray(data.command, dtype=float)
    stamps, side, qs, left_out = _prepared(data, config)
    keep = np.isfinite(cu)
    order = np.argsort(cmd_ns[keep], kind="stable")
    cmd_ns, cu = cmd_ns[keep][order], cu[keep][order]
    if delay is not None:
        delays_ns = np.array([round(delay * 1e9)], dtype=np.int64)
    else:
        count = int(math.floor((config.max_delay - config.min_delay) / config.delay_step + 1e-9)) + 1
        delays_ns = np.round((config.min_delay + config.delay_step * np.arange(count)) * 1e9).astype(np.int64)
    max_age = round(config.max_command_age * 1e9)
    # the samples with a command in effect at every delay: each delay judged on the same ones
    common = np.ones(len(stamps), dtype=bool)
    for d in delays_ns:
        common &= _in_effect(cmd_ns, stamps, int(d), max_age) >= 0
    all_stamps = stamps
    stamps, side, qs = stamps[common], side[common], qs[common]
    n = len(stamps)
    needed = max(config.min_samples, 3 * config.segments)  # (a stretch of fewer than 3 fits nothing)
    if n < needed:
        raise ValueError(f"{n} usable samples (finite, at least {config.min_airspeed:g} m/s of airspeed, a steering "
                         f"command in effect at most {config.max_command_age:g} s old at every delay scanned): at "
                         f"least {needed} are needed")
    bounds = np.linspace(0, n, config.segments + 1).astype(int)
    q2, qy = qs * qs, qs * side
    s_q2, s_qy = q2.sum(), qy.sum()
    mean_square = np.full(len(delays_ns), np.inf)
    batch_rss = np.full((len(delays_ns), config.segments), np.nan)
    steering_ok = False
    for i, d in enumerate(delays_ns):
        u = cu[_in_effect(cmd_ns, stamps, int(d), max_age)]
        if np.std(u) < config.min_steering_std:
            continue
        steering_ok = True
        q2u = q2 * u
        s_q2u = q2u.sum()
        a = np.array([[s_q2, s_q2u], [s_q2u, (q2u * u).sum()]])
        coef = np.linalg.solve(a, np.array([s_qy, (qy * u).sum()]))
        r = side - qs * (coef[0] + coef[1] * u)
        r2 = r * r
        mean_square[i] = float(r2.sum()) / n
        batch_rss[i] = np.add.reduceat(r2, bounds[:-1])
    if not steering_ok:
        raise ValueError(f"the steering varied by less than {config.min_steering_std:g} rad (standard deviation) over "
                         "the samples: a flight that does not steer cannot show the side force's derivative")
    best = int(np.argmin(mean_square))
    # the plateau of the same residual around the best delay: the data fix the delay only to it
    tie = mean_square == mean_square[best]
    lo = best
    while lo > 0 and tie[lo - 1]:
        lo -= 1
    hi = best
    while hi + 1 < len(delays_ns) and tie[hi + 1]:
        hi += 1
    step = round(config.delay_step * 1e9) if delay is None else 0
    # the delays not told from the best: their excess residual is under delay_significance
    # standard errors both as a paired batch-means t (robust to the residuals' correlation from
    # sample to sample) and against the spread of the best delay's own batches (the paired t
    # alone cannot reject an excess that sits in few batches: with it in 3 of 10, t <= 1.96)
    excess = batch_rss - batch_rss[best]
    k = config.segments
    spread = float(np.std(batch_rss[best], ddof=1) / math.sqrt(k))
    with np.errstate(invalid="ignore", divide="ignore"):
        t = excess.mean(axis=1) / (excess.std(axis=1, ddof=1) / math.sqrt(k))
        scaled = excess.mean(axis=1) / spread if spread > 0.0 else np.where(excess.mean(axis=1) > 0.0, np.inf, 0.0)
    same = np.isfinite(mean_square) & ~(t > config.delay_significance) & ~(scaled > config.delay_significance)
    same[lo:hi + 1] = True
    consistent = np.flatnonzero(same)
    d_best = int(delays_ns[lo])
    at_best = _in_effect(cmd_ns, all_stamps, d_best, max_age) >= 0
    left_out["no_recent_command"] = int((~at_best).sum())
    left_out["scan_overlap"] = int((at_best & ~common).sum())
    u = cu[_in_effect(cmd_ns, stamps, d_best, max_age)]
    cy0, cy = _fit(side, qs, u)
    residual = side - qs * (cy0 + cy * u)
    variance = float(((side - side.mean()) ** 2).sum())
    slopes = [_fit(side[a:b], qs[a:b], u[a:b])[1] for a, b in zip(bounds[:-1], bounds[1:])
              if b - a >= 3 and np.std(u[a:b]) >= config.min_steering_std]
    error = float(np.std(slopes, ddof=1) / math.sqrt(len(slopes))) if len(slopes) >= 2 else math.nan
    return SideForceFit(
        cy=float(cy), cy0=float(cy0), trim_steering=float(-cy0 / cy) if cy != 0.0 else math.nan,
        cy_standard_error=error, batches_used=len(slopes), segments=config.segments,
        delay_range_s=(d_best * 1e-9, min(int(delays_ns[hi]) + step, int(delays_ns[-1])) * 1e-9 if delay is None
                       else d_best * 1e-9),
        delay_consistent_s=(int(delays_ns[consistent[0]]) * 1e-9,
                            min(int(delays_ns[consistent[-1]]) + step, int(delays_ns[-1])) * 1e-9 if delay is None
                            else d_best * 1e-9),
        delay_scan_s=(int(delays_ns[0]) * 1e-9, int(delays_ns[-1]) * 1e-9),
        delay_at_scan_end=delay is None and len(delays_ns) > 1 and (consistent[0] == 0
                                                                    or consistent[-1] == len(delays_ns) - 1),
        samples=n, left_out=left_out,
        r_squared=1.0 - float(residual @ residual) / variance if variance > 0.0 else math.nan,
        residual_rms_n=math.sqrt(float(residual @ residual) / n), steering_std=float(np.std(u)),
        delays_s=delays_ns * 1e-9, mean_square=mean_square, kite_mass=config.kite_mass, kite_area=config.kite_area,
        air_density=config.air_density)
