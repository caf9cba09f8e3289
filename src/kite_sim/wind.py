"""Mean wind and the wind-segment contract between wind models and the plant.

The plant integrates one control interval at a time inside compiled code, so it cannot
call a Python wind callable at every right-hand-side evaluation. Instead, before each
interval [t0, t1] it asks its wind model for a :class:`WindSegment`: the mean-wind profile
parameters plus gust samples on a uniform time grid covering the interval. Inside the
interval the plant evaluates

    v_w(z, t) = U · f(z) · e_x + g(t)

where U is the mean speed, f the height profile (1 for ``uniform``), e_x the downwind
unit vector (+x of the ground frame) and g(t) the gust, linearly interpolated between
samples (and held constant beyond the last one). Gusts are evaluated at the kite and
applied to every node of the tether: a gust field frozen over the 300 m of line, as
Makani's simulator does. The thesis says nothing of where its gust applies (§5.3 names only
"simplified Dryden [4] turbulence"), so this is our reading.

Any model that can produce a ``WindSegment`` plugs in: :class:`MeanWind` here, the
turbulence models in :mod:`kite_sim.turbulence`, or :class:`CallableWind`, which wraps an
arbitrary ``wind(t) -> (3,)`` function by sampling it on the segment grid.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Protocol

import numba
import numpy as np

from kite_msgs_py.config import Config, ConfigError, param

__all__ = [
    "PROFILE_CODES",
    "WindConfig",
    "WindSegment",
    "WindModel",
    "MeanWind",
    "CallableWind",
    "wind_velocity",
]

#: numeric codes used in the compiled wind evaluation
PROFILE_CODES = {"uniform": 0, "log": 1, "power": 2}

# layout of WindSegment.params (float64 array) read by wind_velocity()
_P_SPEED, _P_PROFILE, _P_ZREF, _P_Z0, _P_EXP, _P_T0, _P_DT = range(7)


@dataclasses.dataclass(frozen=True)
class WindConfig(Config):
    """Mean wind along +x of the ground frame (thesis §5.3: uniform 6 m/s).

    With ``profile = 'log'`` the speed at height z is U·ln(z/z0)/ln(z_ref/z0); with
    ``'power'`` it is U·(z/z_ref)^α. Below ``roughness_length`` (log) or 0.1 m (power) the
    profile is clamped so that it stays finite and non-negative at the ground.
    """

    section = "wind"
    speed: float = param(6.0, ge=0.0, le=60.0, unit="m/s", doc="mean wind speed at the reference height")
    profile: str = param("uniform", choices=("uniform", "log", "power"), doc="height profile")
    reference_height: float = param(10.0, gt=0.0, unit="m", doc="height at which `speed` holds")
    roughness_length: float = param(0.03, gt=0.0, lt=10.0, unit="m", doc="z0 of the log profile")
    exponent: float = param(1.0 / 7.0, ge=0.0, le=1.0, doc="α of the power-law profile")

    def check(self) -> None:
        if self.profile == "log" and self.roughness_length >= self.reference_height:
            raise ConfigError(
                f"wind.roughness_length = {self.roughness_length} must be < wind.reference_height "
                f"= {self.reference_height} [m]"
            )


@dataclasses.dataclass(frozen=True)
class WindSegment:
    """Wind over one control interval, in the form the compiled plant evaluates.

    Attributes
    ----------
    params : (7,) float64 array
        speed [m/s], profile code, reference height [m], roughness length [m], exponent,
        time of the first gust sample t0 [s], gust sample spacing dt [s] (> 0).
    gust : (k, 3) float64 array, k ≥ 1
        Gust velocity [m/s] in the ground frame at t0 + j·dt.
    """

    params: np.ndarray
    gust: np.ndarray

    @staticmethod
    def make(config: WindConfig, t0: float, dt: float, gust: np.ndarray) -> "WindSegment":
        g = np.ascontiguousarray(np.asarray(gust, dtype=np.float64).reshape(-1, 3))
        if not dt > 0.0:
            raise ValueError(f"wind segment dt = {dt} must be > 0 s")
        params = np.array(
            [
                config.speed,
                PROFILE_CODES[config.profile],
                config.reference_height,
                config.roughness_length,
                config.exponent,
                t0,
                dt,
            ],
            dtype=np.float64,
        )
        return WindSegment(params=params, gust=g)

    def at(self, position: np.ndarray, time: float) -> np.ndarray:
        """Wind velocity [m/s] at a ground-frame position and time (for readouts and tests)."""
        out = np.empty(3)
        wind_velocity(float(position[2]), float(time), self.params, self.gust, out)
        return out


class WindModel(Protocol):
    """Anything the plant can fly in."""

    config: WindConfig

    def segment(
        self,
        t0: float,
        t1: float,
        kite_position: np.ndarray | None = None,
        airspeed: float | None = None,
    ) -> WindSegment:
        """Wind over [t0, t1] (t1 > t0); called once per control interval, in time order.

        ``kite_position`` [m] and ``airspeed`` [m/s] at t0 are hints for models whose gust
        statistics depend on altitude and airspeed (full Dryden); others ignore them.
        """
        ...


class MeanWind:
    """Steady wind with an optional height profile and no gusts."""

    def __init__(self, config: WindConfig | None = None) -> None:
        self.config = config or WindConfig()
        self._zero = np.zeros((1, 3))

    def segment(self, t0, t1, kite_position=None, airspeed=None) -> WindSegment:
        return WindSegment.make(self.config, t0, max(t1 - t0, 1e-9), self._zero)


class DecayingGust:
    """The mean wind plus a gust g0 measured at ``t_now`` decaying as g0·e^(−rate·(t − t_now)):
    the conditional mean of the simplified Dryden (Ornstein–Uhlenbeck) gust given its value now,
    i.e. the best causal forecast of it (``rate`` = its correlation rate δ [1/s]; 0 holds g0,
    g0 = 0 is the mean wind). Sampled every ``step`` seconds from t0."""

    def __init__(self, config: WindConfig, g0: np.ndarray, t_now: float, rate: float, step: float = 0.05) -> None:
        if not step > 0.0:
            raise ConfigError(f"step = {step} is out of range: must be > 0 [s]")
        self.config, self.g0, self.t_now, self.rate, self.step = config, np.asarray(g0, float), t_now, rate, step

    def segment(self, t0, t1, kite_position=None, airspeed=None) -> WindSegment:
        times = t0 + self.step * np.arange(int(np.ceil((t1 - t0) / self.step - 1e-9)) + 1)
        decay = np.exp(-self.rate * np.maximum(times - self.t_now, 0.0))
        return WindSegment.make(self.config, float(t0), self.step, decay[:, None] * self.g0[None, :])


class CallableWind:
    """Wrap a gust function ``g(t) -> (3,)`` [m/s], added to a mean wind.

    The function is sampled every ``sample_period`` seconds on a grid anchored at t = 0, so
    the result does not depend on how the interval boundaries fall.
    """

    def __init__(
        self,
        gust: Callable[[float], np.ndarray],
        config: WindConfig | None = None,
        sample_period: float = 0.01,
    ) -> None:
        if not sample_period > 0.0:
            raise ConfigError(f"sample_period = {sample_period} is out of range: must be > 0 [s]")
        self.config = config or WindConfig()
        self.gust = gust
        self.sample_period = sample_period

    def segment(self, t0, t1, kite_position=None, airspeed=None) -> WindSegment:
        h = self.sample_period
        j0 = math.floor(t0 / h + 1e-9)
        j1 = math.ceil(t1 / h - 1e-9)
        times = h * np.arange(j0, max(j1, j0 + 1) + 1)
        samples = np.array([np.asarray(self.gust(float(t)), dtype=float) for t in times])
        return WindSegment.make(self.config, float(times[0]), h, samples)


@numba.njit(cache=True, fastmath=False)
def wind_velocity(z: float, t: float, params: np.ndarray, gust: np.ndarray, out: np.ndarray) -> None:
    """Evaluate a :class:`WindSegment` at height z [m] and time t [s] into ``out`` (3,)."""
    speed = params[_P_SPEED]
    code = int(params[_P_PROFILE])
    if code == 1:
        z0 = params[_P_Z0]
        zz = z if z > z0 else z0
        speed = speed * math.log(zz / z0) / math.log(params[_P_ZREF] / z0)
    elif code == 2:
        zz = z if z > 0.1 else 0.1
        speed = speed * (zz / params[_P_ZREF]) ** params[_P_EXP]
    k = gust.shape[0]
    s = (t - params[_P_T0]) / params[_P_DT]
    if k == 1 or s <= 0.0:
        gx, gy, gz = gust[0, 0], gust[0, 1], gust[0, 2]
    elif s >= k - 1:
        gx, gy, gz = gust[k - 1, 0], gust[k - 1, 1], gust[k - 1, 2]
    else:
        j = int(s)
        f = s - j
        gx = gust[j, 0] + f * (gust[j + 1, 0] - gust[j, 0])
        gy = gust[j, 1] + f * (gust[j + 1, 1] - gust[j, 1])
        gz = gust[j, 2] + f * (gust[j + 1, 2] - gust[j, 2])
    out[0] = speed + gx
    out[1] = gy
    out[2] = gz
