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
  the sample's stamp (a zero-order hold, the actuator's).

and the least-squares fit, over the samples, of

    m f·y_b = q S (C_y0 + C_y u(t − d)),                                                 (1)

for each delay d of a scan, keeping the d of the smallest residual. Fitting forces (both
sides times q S) rather than coefficients keeps slow samples, whose coefficient is mostly
noise, from dominating.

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
one is reported whole, ``delay_range_s`` = [lo, hi). On a 10-Hz lockstep simulation it is one
sample period wide; commands logged on a wall clock, with jitter, narrow it. It is the time
from a command's log time to its effect on the side force: the actuation latency plus the
actuator's own lag, with the clock offset between the recorder (log times) and the sensor
(stamps) if they differ.

The figures' uncertainty: the samples are split into ``segments`` consecutive batches, each
fitted at the chosen delay; ``cy_standard_error`` is the batches' standard deviation over
√segments (batch means: the samples' errors are correlated from one to the next, so the
textbook least-squares error would be too small).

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

__all__ = ["IdentificationConfig", "FlightData", "SideForceFit", "identify_side_force"]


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
    min_delay: float = param(0.0, ge=-10.0, le=10.0, unit="s",
                             doc="the shortest actuation delay scanned (negative: the recorder's clock behind the sensor's)")
    max_delay: float = param(0.5, ge=-10.0, le=10.0, unit="s", doc="the longest actuation delay scanned")
    delay_step: float = param(0.001, gt=0.0, le=1.0, unit="s", doc="the scan's step")
    segments: int = param(10, ge=2, le=1000, unit="-", doc="consecutive batches for the standard error")
    min_samples: int = param(100, ge=10, le=10**9, unit="-", doc="fewer usable samples are refused")
    min_steering_std: float = param(1e-4, gt=0.0, le=1.0, unit="rad",
                                    doc="steering that varied less is refused: it cannot show a derivative")

    def check(self) -> None:
        if self.max_delay < self.min_delay:
            raise ConfigError(f"{self.section}.max_delay = {self.max_delay!r} is out of range: must be >= "
                              f"min_delay = {self.min_delay!r} [s]")
        if (self.max_delay - self.min_delay) / self.delay_step > 100_000:
            raise ConfigError(f"{self.section}.delay_step = {self.delay_step!r} is out of range: must be >= "
                              f"(max_delay - min_delay) / 100000 = {(self.max_delay - self.min_delay) / 1e5:g} [s]")


@dataclasses.dataclass(frozen=True)
class FlightData:
    """Measured samples and the commands sent, on one time axis [s].

    ``stamp_s`` (n,) sample times; ``acceleration`` (n, 3) kinematic r̈ [m/s²] and
    ``apparent_wind`` (n, 3) v_w − ṙ [m/s] in the ground frame; ``attitude`` (n, 4) body → ground
    quaternions (x, y, z, w); ``command_time_s`` (k,) when each steering command was sent (a bag's
    log time), ``command`` (k,) its value [rad]."""

    stamp_s: np.ndarray
    acceleration: np.ndarray
    apparent_wind: np.ndarray
    attitude: np.ndarray
    command_time_s: np.ndarray
    command: np.ndarray

    @classmethod
    def from_sets(cls, sets: Sequence[MeasurementSet], commands_ns: Sequence[tuple[int, float]]) -> "FlightData":
        """From measurement sets and (time sent [ns], steering [rad]) pairs, on one clock; times
        become seconds since the first set's stamp (in integer nanoseconds first: epoch stamps,
        ~1.8e18 ns, would lose their microseconds as float seconds)."""
        sets = sorted(sets, key=lambda m: m.stamp_ns)
        commands_ns = sorted(commands_ns, key=lambda c: c[0])
        origin = sets[0].stamp_ns if sets else 0
        return cls(
            stamp_s=np.array([(m.stamp_ns - origin) * 1e-9 for m in sets], dtype=float),
            acceleration=np.array([m.acceleration for m in sets], dtype=float).reshape(-1, 3),
            apparent_wind=np.array([m.apparent_wind for m in sets], dtype=float).reshape(-1, 3),
            attitude=np.array([m.attitude for m in sets], dtype=float).reshape(-1, 4),
            command_time_s=np.array([(t - origin) * 1e-9 for t, _ in commands_ns], dtype=float),
            command=np.array([u for _, u in commands_ns], dtype=float),
        )


@dataclasses.dataclass(frozen=True)
class SideForceFit:
    """The fit of (1) at the best delay (see the module docstring).

    Attributes
    ----------
    cy : C_y [1/rad], the law's ``initial_cy`` for ``kite_mass``.
    cy0 : the side-force coefficient at u = 0 [-] (a real kite's asymmetry; 0 on the plant).
    trim_steering : −cy0/cy [rad], the steering at which the side force vanishes.
    cy_standard_error : batch-means standard error of ``cy`` [1/rad].
    delay_range_s : (lo, hi) [s], the delays that fit best (the residual is the same over it).
    samples : samples in the fit; ``left_out``: samples with no command before them yet,
        slower than ``min_airspeed`` or not finite, by reason.
    r_squared : 1 − residual / variance of m f·y_b [-].
    residual_rms_n : rms of the fit's residual [N] (of the side force per the configured mass).
    steering_std : standard deviation of the steering in the fit [rad] (its excitation).
    delays_s, mean_square : the scan: each delay [s] and the fit's mean square residual there [N²]
        (inf where the delay leaves too few samples).
    kite_mass, kite_area, air_density : what it was identified for.
    """

    cy: float
    cy0: float
    trim_steering: float
    cy_standard_error: float
    delay_range_s: tuple[float, float]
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
        out["delay_range_s"] = list(self.delay_range_s)
        return out

    def problem(self) -> str | None:
        """Why these figures must not fly the law (one line), or None. A fit in which the
        steering explains less than half of the side force (R² < 0.5; a flight measures 0.998
        on the simulator, a steering unrelated to the side force ~0.01–0.05), or a C_y within
        three standard errors of 0, shows no side force from the steering (a command that never
        reached the actuator, a slack steering line); a negative C_y, an actuator that steers the
        wrong way round: the contract's positive u turns the kite counter-clockwise about r/|r|
        (docs/interface.md), its side force along body +y, and the PI law and the preview count
        on that sign."""
        error = self.cy_standard_error if math.isfinite(self.cy_standard_error) else 0.0
        if not self.r_squared >= 0.5 or abs(self.cy) <= 3.0 * error:
            return (f"the steering explains {max(self.r_squared, 0.0):.0%} of the side force (C_y = {self.cy:.3g} "
                    f"± {error:.2g} 1/rad): the flight shows no clear side force from the steering (does the "
                    "command reach the actuator? did the flight steer?)")
        if self.cy < 0.0:
            return (f"C_y = {self.cy:.3g} 1/rad is negative: positive steering pushes this kite to its right "
                    "(body -y), against the contract's sign (docs/interface.md: a positive u turns the kite "
                    "counter-clockwise about r/|r|); reverse the actuator's sign and identify again")
        return None

    def parameters(self) -> dict[str, float]:
        """The kite-controller parameters the fit gives (with the mass, area and density it is for)."""
        return {"kite_mass": self.kite_mass, "kite_area": self.kite_area, "air_density": self.air_density,
                "initial_cy": self.cy}


def _prepared(data: FlightData, config: IdentificationConfig) -> tuple[np.ndarray, ...]:
    """(stamps, m f·y_b [N], q S [N], left-out counts) of the usable samples."""
    n = len(data.stamp_s)
    for name, arr, width in (("acceleration", data.acceleration, 3), ("apparent_wind", data.apparent_wind, 3),
                             ("attitude", data.attitude, 4)):
        if np.shape(arr) != (n, width):
            raise ValueError(f"{name} has shape {np.shape(arr)}: must be ({n}, {width}), one row per stamp")
    if np.shape(data.command) != np.shape(data.command_time_s) or np.ndim(data.command) != 1:
        raise ValueError(f"command has shape {np.shape(data.command)} and command_time_s "
                         f"{np.shape(data.command_time_s)}: must be one equal length")
    finite = (np.isfinite(data.stamp_s) & np.all(np.isfinite(data.acceleration), axis=1)
              & np.all(np.isfinite(data.apparent_wind), axis=1) & np.all(np.isfinite(data.attitude), axis=1))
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
    return data.stamp_s[idx], side, qs, left_out


def _in_effect(command_time_s: np.ndarray, stamps: np.ndarray, delay: float) -> np.ndarray:
    """Index of the command in effect at each stamp under ``delay`` (the last one with
    time + delay < stamp: a sample taken at the instant a command acts was taken before it); −1: none."""
    return np.searchsorted(command_time_s + delay, stamps, side="left") - 1


def _fit(side: np.ndarray, qs: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, float]:
    """((C_y0, C_y), residual sum of squares [N²]) of (1) by least squares."""
    X = np.column_stack((qs, qs * u))
    coef, *_ = np.linalg.lstsq(X, side, rcond=None)
    r = X @ coef - side
    return coef, float(r @ r)


def identify_side_force(data: FlightData, config: IdentificationConfig | None = None,
                        delay: float | None = None) -> SideForceFit:
    """Fit (1) (module docstring) to ``data``; ``delay`` [s] fixes the actuation delay instead
    of scanning ``config.min_delay`` … ``config.max_delay``.

    Raises ValueError, in one line, for data that cannot fix C_y: fewer than
    ``config.min_samples`` usable samples, or steering that varied by less than
    ``config.min_steering_std`` over them."""
    config = config or IdentificationConfig()
    if delay is not None and not math.isfinite(delay):
        raise ValueError(f"delay = {delay!r} is out of range: must be finite [s]")
    order = np.argsort(data.command_time_s, kind="stable")
    ct, cu = np.asarray(data.command_time_s, dtype=float)[order], np.asarray(data.command, dtype=float)[order]
    keep = np.isfinite(ct) & np.isfinite(cu)
    ct, cu = ct[keep], cu[keep]
    stamps, side, qs, left_out = _prepared(data, config)
    left_out["before_first_command"] = 0
    if delay is not None:
        delays = np.array([float(delay)])
    else:
        count = int(math.floor((config.max_delay - config.min_delay) / config.delay_step + 1e-9)) + 1
        delays = config.min_delay + config.delay_step * np.arange(count)
    rss = np.full(len(delays), np.inf)
    usable = np.zeros(len(delays), dtype=int)
    for i, d in enumerate(delays):
        j = _in_effect(ct, stamps, d)
        ok = j >= 0
        usable[i] = int(ok.sum())
        if usable[i] >= config.min_samples and np.std(cu[j[ok]]) >= config.min_steering_std:
            # a delay that leaves out more samples is compared per sample: the longest scanned
            # would otherwise win by fitting fewer
            rss[i] = _fit(side[ok], qs[ok], cu[j[ok]])[1] / usable[i]
    if not np.any(np.isfinite(rss)):
        n = int(usable.max()) if len(usable) else 0
        if n < config.min_samples:
            raise ValueError(f"{n} usable samples (with a steering command before them, at least "
                             f"{config.min_airspeed:g} m/s of airspeed, finite): at least {config.min_samples} are needed")
        raise ValueError(f"the steering varied by less than {config.min_steering_std:g} rad (standard deviation) over "
                         "the samples: a flight that does not steer cannot show the side force's derivative")
    best = int(np.argmin(rss))
    # the plateau of equal residual around the best delay: the data fix the delay to that interval
    tie = np.isclose(rss, rss[best], rtol=1e-12, atol=0.0)
    lo = best
    while lo > 0 and tie[lo - 1]:
        lo -= 1
    hi = best
    while hi + 1 < len(delays) and tie[hi + 1]:
        hi += 1
    d_best = float(delays[lo])
    upper = float(delays[hi] + config.delay_step) if delay is None else d_best
    j = _in_effect(ct, stamps, d_best)
    ok = j >= 0
    left_out["before_first_command"] = int((~ok).sum())
    u = cu[j[ok]]
    (cy0, cy), residual = _fit(side[ok], qs[ok], u)
    y = side[ok]
    variance = float(((y - y.mean()) ** 2).sum())
    batches = np.array_split(np.arange(int(ok.sum())), config.segments)
    slopes = []
    for b in batches:
        if len(b) >= 3 and np.std(u[b]) >= config.min_steering_std:
            slopes.append(_fit(y[b], qs[ok][b], u[b])[0][1])
    error = float(np.std(slopes, ddof=1) / math.sqrt(len(slopes))) if len(slopes) >= 2 else math.nan
    return SideForceFit(
        cy=float(cy), cy0=float(cy0), trim_steering=float(-cy0 / cy) if cy != 0.0 else math.nan,
        cy_standard_error=error, delay_range_s=(d_best, upper), samples=int(ok.sum()), left_out=left_out,
        r_squared=1.0 - residual / variance if variance > 0.0 else math.nan,
        residual_rms_n=math.sqrt(residual / ok.sum()), steering_std=float(np.std(u)),
        delays_s=delays, mean_square=rss, kite_mass=config.kite_mass, kite_area=config.kite_area,
        air_density=config.air_density)
