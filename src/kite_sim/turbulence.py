"""Wind turbulence: the thesis' "simplified Dryden" model and the full MIL-F-8785C Dryden model.

Both models produce gust velocities g(t) [m/s] in the ground frame, added to the mean wind
of :class:`kite_sim.wind.WindConfig` (see :mod:`kite_sim.wind` for how the plant evaluates
them). Components: longitudinal = along the mean wind (+x), lateral = +y, vertical = +z.

Simplified Dryden (thesis §5.3, Figures 5.5, 5.8, 5.13)
    The thesis names the model, its intensities σ_lo, σ_la, σ_ve [m/s] and one correlation
    rate δ [1/s], but gives no formula. Our reading: each component is an independent
    Ornstein–Uhlenbeck process with autocorrelation R(τ) = σ² e^(−δ|τ|), i.e. one-sided
    power spectral density Φ(ω) = (2σ²/π)·δ/(δ² + ω²) — the first-order Dryden form
    with δ standing for V/L. It is generated on a fixed grid t_k = k·Δt by its exact
    discretisation x_{k+1} = a x_k + σ√(1−a²) η_k, a = e^(−δΔt), η_k ~ N(0, 1), started
    from the stationary law x_0 ~ N(0, σ²).

Full Dryden (MIL-F-8785C §3.7.2.2 and §3.7.2.3 (low altitude); MIL-HDBK-1797 §B.5.5.3.2)
    Spectra in time-frequency ω = ΩV (Taylor's frozen-field hypothesis, V = airspeed):
        Φ_u(ω) = σ_u² (2L_u/πV) / (1 + (L_u ω/V)²)
        Φ_v(ω) = σ_v² (L_v/πV) (1 + 3(L_v ω/V)²) / (1 + (L_v ω/V)²)²,   Φ_w likewise
    realised by the shaping filters H_u(s) = σ_u √(2L_u/πV) / (1 + (L_u/V)s) and
    H_v(s) = σ_v √(L_v/πV) (1 + √3(L_v/V)s) / (1 + (L_v/V)s)² (H_w likewise). Autocorrelations:
    R_u(τ) = σ_u² e^(−Vτ/L_u), R_v(τ) = σ_v² e^(−Vτ/L_v)(1 − Vτ/(2L_v)).
    Low-altitude scales and intensities (h in ft, h ≤ 1000 ft; MIL-F-8785C §3.7.2.3, Fig. 10,
    MIL-HDBK-1797 eqs. for "low altitude"):
        L_w = h,  L_u = L_v = h / (0.177 + 0.000823 h)^1.2,
        σ_w = 0.1 W20,  σ_u/σ_w = σ_v/σ_w = 1 / (0.177 + 0.000823 h)^0.4,
    W20 the wind speed at 20 ft (15 kt light, 30 kt moderate, 45 kt severe turbulence).
    Simplification (documented in docs/turbulence.md): the MIL axes u, v, w are the
    aircraft's body axes; we apply u, v, w along the mean wind / lateral / vertical
    ground axes instead, so the gust field does not rotate with the kite.

Both are linear Gauss–Markov processes written with a *normalised* state z (stationary
covariance I) whose dynamics matrix is λ·M, λ = δ or V/L [1/s]:

    first order:  M = [-1],               y = σ z
    second order: M = [[0, 1], [-1, -2]], y = σ (z₁/2 + (√3/2) z₂)

(the second is the similarity transform of H_v's companion form that makes the stationary
covariance the identity). Discretisation is exact: z_{k+1} = Φ z_k + G η_k with Φ = e^(λΔt M)
and G Gᵀ = I − Φ Φᵀ in closed form, so the grid values have exactly the continuous model's
statistics whatever Δt is. Because the state stays normalised, a change of λ or σ between
segments (full Dryden: altitude and airspeed change) never makes the variance jump.

Determinism: one ``numpy.random.Generator(PCG64(seed))`` stream, consumed in grid order
(row k of normals drives grid point k), drawn in fixed blocks. Grid values therefore depend
only on the seed (and, for full Dryden, on the parameter hints) — not on where the plant's
interval boundaries fall, how large its integrator steps are, or the block size.
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from kite_msgs_py.config import SEED_MAX, Config, ConfigError, param
from kite_sim.wind import MeanWind, WindConfig, WindModel, WindSegment

__all__ = [
    "TurbulenceConfig",
    "GustGenerator",
    "TurbulentWind",
    "make_wind",
    "grid_span",
    "transition",
    "dryden_scales",
    "ou_psd",
    "ar1_psd",
    "dryden_psd",
    "dryden_autocorrelation",
    "FOOT",
    "KNOT",
]

FOOT = 0.3048  #: [m]
KNOT = 1852.0 / 3600.0  #: [m/s]
#: upper end of the MIL-F-8785C low-altitude model [m] (1000 ft); altitudes are clamped to it
LOW_ALTITUDE_CEILING = 1000.0 * FOOT
#: midpoint variance kept by linear interpolation is σ²(1 + a)/2; δΔt ≤ 0.1 keeps ≥ 95 %
MAX_RATE_TIMES_STEP = 0.1


@dataclasses.dataclass(frozen=True)
class TurbulenceConfig(Config):
    """Turbulence model and its parameters (thesis §5.3: σ_lo = σ_la = σ_ve = 1.2 m/s, δ = 1).

    ``model``: ``'none'``, ``'simplified_dryden'`` (thesis §5.3, our reading: three
    independent OU processes with rate ``correlation_rate``) or ``'dryden'`` (MIL-F-8785C
    low-altitude shaping filters; length scales from the kite altitude, time constants from
    its airspeed). With ``dryden_intensity = 'sigma'`` the full model uses the three
    ``sigma_*`` fields as σ_u, σ_v, σ_w; with ``'mil_low_altitude'`` it derives them from
    ``wind_speed_20ft`` and the altitude.
    """

    section = "turbulence"
    model: str = param("none", choices=("none", "simplified_dryden", "dryden"), doc="turbulence model")
    sigma_longitudinal: float = param(0.0, ge=0.0, le=30.0, unit="m/s", doc="σ_lo, gust along the mean wind")
    sigma_lateral: float = param(0.0, ge=0.0, le=30.0, unit="m/s", doc="σ_la, gust along +y")
    sigma_vertical: float = param(0.0, ge=0.0, le=30.0, unit="m/s", doc="σ_ve, gust along +z")
    correlation_rate: float = param(1.0, gt=0.0, unit="1/s", doc="δ of the simplified model")
    grid_step: float = param(0.01, gt=0.0, le=1.0, unit="s", doc="fixed gust generation grid Δt")
    seed: int = param(0, ge=0, le=SEED_MAX, doc="seed of the PCG64 gust stream")
    dryden_intensity: str = param(
        "sigma", choices=("sigma", "mil_low_altitude"), doc="full Dryden: σ from the sigma_* fields or from W20"
    )
    wind_speed_20ft: float = param(
        15.0 * KNOT, ge=0.0, le=60.0, unit="m/s", doc="W20 for 'mil_low_altitude' (15 kt: light)"
    )
    altitude_min: float = param(10.0 * FOOT, gt=0.0, le=LOW_ALTITUDE_CEILING, unit="m",
                                doc="full Dryden: altitude clamp (L_w = h must stay > 0)")
    airspeed_min: float = param(1.0, gt=0.0, unit="m/s", doc="full Dryden: airspeed clamp (V/L must stay > 0)")

    def check(self) -> None:
        if self.model == "none":  # (a run file's sigma under the default model had flown calm without a word; a review)
            for name in ("sigma_longitudinal", "sigma_lateral", "sigma_vertical"):
                if getattr(self, name) != 0.0:
                    raise ConfigError(f"turbulence.{name} = {getattr(self, name)!r} does nothing with turbulence.model = "
                                      "'none': set turbulence.model (simplified_dryden or dryden), or the sigma to 0")
        if self.model == "simplified_dryden" and self.correlation_rate * self.grid_step > MAX_RATE_TIMES_STEP:
            raise ConfigError(
                f"turbulence.grid_step = {self.grid_step} is too coarse for turbulence.correlation_rate = "
                f"{self.correlation_rate}: need grid_step·correlation_rate <= {MAX_RATE_TIMES_STEP} [-]"
            )

    @property
    def is_calm(self) -> bool:
        """True when the configured model produces no gusts at all."""
        if self.model == "none":
            return True
        if self.model == "dryden" and self.dryden_intensity == "mil_low_altitude":
            return self.wind_speed_20ft == 0.0
        return self.sigma_longitudinal == self.sigma_lateral == self.sigma_vertical == 0.0


# --------------------------------------------------------------------------- discretisation
_OUTPUT = {1: np.array([1.0]), 2: np.array([0.5, 0.5 * math.sqrt(3.0)])}


def transition(order: int, rate_step: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation (Φ, G) of the normalised order-1 or order-2 filter over λΔt.

    Φ = e^(λΔt M) and G the lower Cholesky factor of Q = I − Φ Φᵀ, both in closed form so
    that Q stays accurate (and positive definite) when λΔt is tiny. For order 2, M + I is
    nilpotent, so e^(tM) = e^(−t) (I + t(M + I)); with u = 2t, Q₁₁ = 1 − e^(−u)(1 + u + u²/2)
    is the regularised incomplete gamma P(3, u), computed without cancellation.
    """
    t = float(rate_step)
    if order == 1:
        a = math.exp(-t)
        return np.array([[a]]), np.array([[math.sqrt(-math.expm1(-2.0 * t))]])
    if order != 2:
        raise ValueError(f"filter order {order} is not 1 or 2")
    e = math.exp(-t)
    phi = e * np.array([[1.0 + t, t], [-t, 1.0 - t]])
    u = 2.0 * t
    from scipy.special import gammainc  # here: scipy.special costs the node processes 0.2 s at start-up

    q11 = float(gammainc(3.0, u))
    q12 = 2.0 * t * t * e * e
    q22 = -math.expm1(-u) + e * e * (u - 2.0 * t * t)  # 1 − e^(−u)(1 − u + u²/2)
    g11 = math.sqrt(q11)
    g21 = q12 / g11 if g11 > 0.0 else 0.0
    g22 = math.sqrt(max(q22 - g21 * g21, 0.0))
    return phi, np.array([[g11, 0.0], [g21, g22]])


@numba.njit(cache=True)
def _propagate(z, phi, g, out_matrix, eta, out):  # pragma: no cover - compiled
    """z ← Φ z + G η_k, out[k] = C z for every row k of η (z updated in place)."""
    d = z.shape[0]
    tmp = np.empty(d)
    for k in range(eta.shape[0]):
        for i in range(d):
            s = 0.0
            for j in range(d):
                s += phi[i, j] * z[j] + g[i, j] * eta[k, j]
            tmp[i] = s
        for i in range(d):
            z[i] = tmp[i]
        for c in range(out.shape[1]):
            s = 0.0
            for j in range(d):
                s += out_matrix[c, j] * z[j]
            out[k, c] = s


class GustGenerator:
    """Three gust components on the grid t_k = k·Δt, generated lazily in time order.

    Parameters
    ----------
    orders : three filter orders (1 or 2) for longitudinal, lateral, vertical.
    grid_step : Δt [s].
    seed : PCG64 seed.
    block_steps : how many grid rows of normals are drawn at once (does not affect values).

    Row k of the normal stream drives grid point k (row 0 draws the stationary start), so a
    grid value depends only on the seed and on the parameters in force when it was made.
    Values are kept from the oldest index still needed (see :meth:`discard_before`).
    """

    def __init__(self, orders: tuple[int, int, int], grid_step: float, seed: int, block_steps: int = 4096) -> None:
        if not grid_step > 0.0:
            raise ValueError(f"grid_step = {grid_step} must be > 0 s")
        self.orders = tuple(int(o) for o in orders)
        self.grid_step = float(grid_step)
        self._dim = sum(self.orders)
        self._slices = []
        start = 0
        for o in self.orders:
            self._slices.append(slice(start, start + o))
            start += o
        self._rng = np.random.Generator(np.random.PCG64(seed))
        self._block_steps = int(block_steps)
        self._block = np.empty((0, self._dim))
        self._block_start = 0
        self._phi = np.eye(self._dim)
        self._g = np.zeros((self._dim, self._dim))
        self._out = np.zeros((3, self._dim))
        self._rates: tuple | None = None
        self._z = self._noise(0, 1)[0].copy()  # stationary start: z₀ ~ N(0, I)
        self._values = np.empty((0, 3))
        self._first = 0  # grid index of self._values[0]
        self._next = 0  # next grid index to generate

    def set_parameters(self, rates, sigmas) -> None:
        """Rates λ [1/s] and intensities σ [m/s] of the three components for new grid points."""
        rates = tuple(float(r) for r in rates)
        if rates != self._rates:
            for sl, order, lam in zip(self._slices, self.orders, rates):
                self._phi[sl, sl], self._g[sl, sl] = transition(order, lam * self.grid_step)
            self._rates = rates
        for c, (sl, order, sigma) in enumerate(zip(self._slices, self.orders, sigmas)):
            self._out[c, sl] = float(sigma) * _OUTPUT[order]

    def values(self, j0: int, j1: int) -> np.ndarray:
        """Gust values [m/s] at grid indices j0..j1 inclusive, shape (j1 − j0 + 1, 3)."""
        if j0 < self._first:
            raise ValueError(
                f"gust grid index {j0} was already discarded (oldest kept is {self._first}): "
                "segments must be requested in time order"
            )
        if self._rates is None:
            raise ValueError("GustGenerator.set_parameters() must be called before values()")
        if j1 >= self._next:
            self._generate(j1)
        return self._values[j0 - self._first : j1 - self._first + 1].copy()

    def discard_before(self, j: int) -> None:
        """Forget values at grid indices < j (keeps memory bounded over long runs)."""
        drop = min(max(j - self._first, 0), len(self._values))
        if drop:
            self._values = self._values[drop:]
            self._first += drop

    def _generate(self, j1: int) -> None:
        n = j1 - self._next + 1
        new = np.empty((n, 3))
        k = 0
        if self._next == 0:  # grid point 0 is the stationary start itself
            new[0] = self._out @ self._z
            k = 1
        if n > k:
            eta = self._noise(self._next + k, n - k)
            _propagate(self._z, self._phi, self._g, self._out, eta, new[k:])
        self._values = np.concatenate((self._values, new)) if len(self._values) else new
        self._next = j1 + 1

    def _noise(self, row: int, count: int) -> np.ndarray:
        """Rows row..row+count−1 of the normal stream, drawn block by block in order."""
        parts = []
        while count > 0:
            if row >= self._block_start + len(self._block):
                self._block_start += len(self._block)
                self._block = self._rng.standard_normal((self._block_steps, self._dim))
            i = row - self._block_start
            take = min(count, len(self._block) - i)
            parts.append(self._block[i : i + take])
            row += take
            count -= take
        return np.concatenate(parts)


# --------------------------------------------------------------------------- MIL-F-8785C
def dryden_scales(altitude: float, config: TurbulenceConfig) -> tuple[np.ndarray, np.ndarray]:
    """Length scales (L_u, L_v, L_w) [m] and intensities (σ_u, σ_v, σ_w) [m/s] at an altitude [m].

    MIL-F-8785C §3.7.2.3 / MIL-HDBK-1797 low-altitude model (h in ft, clamped to
    [altitude_min, 1000 ft]): L_w = h, L_u = L_v = h/(0.177 + 0.000823h)^1.2;
    σ_w = 0.1·W20, σ_u = σ_v = σ_w/(0.177 + 0.000823h)^0.4 (``dryden_intensity =
    'mil_low_altitude'``), else σ = the configured sigma_* fields.
    """
    h_ft = min(max(float(altitude), config.altitude_min), LOW_ALTITUDE_CEILING) / FOOT
    base = 0.177 + 0.000823 * h_ft
    l_uv = h_ft / base**1.2 * FOOT
    scales = np.array([l_uv, l_uv, h_ft * FOOT])
    if config.dryden_intensity == "mil_low_altitude":
        sigma_w = 0.1 * config.wind_speed_20ft
        sigma_uv = sigma_w / base**0.4
        sigmas = np.array([sigma_uv, sigma_uv, sigma_w])
    else:
        sigmas = np.array([config.sigma_longitudinal, config.sigma_lateral, config.sigma_vertical])
    return scales, sigmas


def reported_intensity(config: TurbulenceConfig) -> float:
    """The one σ [m/s] a run summary reports as ``turbulence``: 0 without turbulence, the
    largest configured ``sigma_*``, or — for the full Dryden model with
    ``dryden_intensity = 'mil_low_altitude'`` — σ_w = 0.1·W20, the vertical intensity, which
    the low-altitude model makes independent of altitude (σ_u = σ_v are larger below
    1000 ft, see :func:`dryden_scales`)."""
    if config.model == "none":
        return 0.0
    if config.model == "dryden" and config.dryden_intensity == "mil_low_altitude":
        return 0.1 * config.wind_speed_20ft
    return max(config.sigma_longitudinal, config.sigma_lateral, config.sigma_vertical)


# --------------------------------------------------------------------------- wind model
def grid_span(t0: float, t1: float, step: float) -> tuple[int, int]:
    """First and last grid index (k·step) whose samples cover [t0, t1], at least two points.

    The 1e-9 tolerance keeps a boundary that is a grid time up to rounding on that grid time.
    """
    j0 = math.floor(t0 / step + 1e-9)
    j1 = math.ceil(t1 / step - 1e-9)
    return j0, max(j1, j0 + 1)


class TurbulentWind:
    """Mean wind plus turbulence, as a :class:`kite_sim.wind.WindModel`.

    Each :meth:`segment` returns the grid values covering [t0, t1] (grid anchored at t = 0,
    spacing ``turbulence.grid_step``), which the plant interpolates linearly. For the full
    Dryden model the altitude (``kite_position[2]``) and ``airspeed`` hints at t0 set the
    length scales and time constants of the grid points generated for this segment; without
    hints the wind's reference height and mean speed are used (a fixed observer's view).
    """

    def __init__(self, wind: WindConfig | None = None, turbulence: TurbulenceConfig | None = None,
                 block_steps: int = 4096) -> None:
        self.config = wind or WindConfig()
        self.turbulence = turbulence or TurbulenceConfig()
        tc = self.turbulence
        orders = (1, 2, 2) if tc.model == "dryden" else (1, 1, 1)
        self.generator = GustGenerator(orders, tc.grid_step, tc.seed, block_steps)
        #: full Dryden: the largest rate·grid_step met so far and the segments over
        #: MAX_RATE_TIMES_STEP (the config cannot check it: the rates V/L follow the kite's
        #: airspeed and altitude; near the ground at speed L_w = h is metres)
        self.max_rate_times_step = 0.0
        self.coarse_segments = 0
        if tc.model != "dryden":
            sigmas = (tc.sigma_longitudinal, tc.sigma_lateral, tc.sigma_vertical)
            if tc.model == "none":
                sigmas = (0.0, 0.0, 0.0)
            self.generator.set_parameters((tc.correlation_rate,) * 3, sigmas)

    def dryden_parameters(self, kite_position=None, airspeed=None) -> tuple[np.ndarray, np.ndarray]:
        """Rates V/L [1/s] and intensities σ [m/s] of the full Dryden model for these hints."""
        altitude = self.config.reference_height if kite_position is None else float(kite_position[2])
        speed = self.config.speed if airspeed is None else float(airspeed)
        if not math.isfinite(altitude):  # a bad hint must not turn every later gust into NaN
            altitude = self.config.reference_height
        if not math.isfinite(speed):
            speed = self.config.speed
        speed = max(speed, self.turbulence.airspeed_min)
        scales, sigmas = dryden_scales(altitude, self.turbulence)
        return speed / scales, sigmas

    def segment(self, t0, t1, kite_position=None, airspeed=None) -> WindSegment:
        step = self.turbulence.grid_step
        j0, j1 = grid_span(t0, t1, step)
        if self.turbulence.model == "dryden":
            rates, sigmas = self.dryden_parameters(kite_position, airspeed)
            fineness = float(np.max(rates)) * step
            self.max_rate_times_step = max(self.max_rate_times_step, fineness)
            if fineness > MAX_RATE_TIMES_STEP:
                # linear interpolation between grid points then loses more than ~5 % of σ²
                self.coarse_segments += 1
            self.generator.set_parameters(rates, sigmas)
        gust = self.generator.values(j0, j1)
        self.generator.discard_before(j0)
        return WindSegment.make(self.config, j0 * step, step, gust)


def make_wind(wind: WindConfig | None = None, turbulence: TurbulenceConfig | None = None) -> WindModel:
    """The wind model a config asks for: :class:`MeanWind` when calm, else :class:`TurbulentWind`."""
    turbulence = turbulence or TurbulenceConfig()
    if turbulence.is_calm:
        return MeanWind(wind)
    return TurbulentWind(wind, turbulence)


# --------------------------------------------------------------------------- analytic forms
def ou_psd(f, sigma: float, rate: float):
    """One-sided PSD [(m/s)²/Hz] of an OU process at frequency f [Hz]: 2π·(2σ²/π)δ/(δ² + ω²)."""
    omega = 2.0 * np.pi * np.asarray(f, dtype=float)
    return 4.0 * sigma**2 * rate / (rate**2 + omega**2)


def ar1_psd(f, sigma: float, rate: float, step: float):
    """One-sided PSD [(m/s)²/Hz] of the exact AR(1) discretisation sampled every ``step`` s.

    S(f) = 2σ²(1 − a²)Δt / |1 − a e^(−i2πfΔt)|², a = e^(−δΔt), for 0 < f < 1/(2Δt).
    """
    a = math.exp(-rate * step)
    z = np.exp(-2j * np.pi * np.asarray(f, dtype=float) * step)
    return 2.0 * sigma**2 * (1.0 - a * a) * step / np.abs(1.0 - a * z) ** 2


def dryden_psd(f, sigma: float, scale: float, airspeed: float, order: int):
    """One-sided Dryden PSD [(m/s)²/Hz] (MIL-F-8785C §3.7.2.2) in time frequency f [Hz].

    order 1 (u): σ²(2L/πV)/(1 + (Lω/V)²); order 2 (v, w): σ²(L/πV)(1 + 3(Lω/V)²)/(1 + (Lω/V)²)²;
    multiplied by 2π to convert per rad/s to per Hz.
    """
    x = scale * 2.0 * np.pi * np.asarray(f, dtype=float) / airspeed
    per_rad = sigma**2 * scale / (np.pi * airspeed)
    if order == 1:
        return 2.0 * np.pi * 2.0 * per_rad / (1.0 + x * x)
    return 2.0 * np.pi * per_rad * (1.0 + 3.0 * x * x) / (1.0 + x * x) ** 2


def dryden_autocorrelation(tau, sigma: float, scale: float, airspeed: float, order: int):
    """Dryden autocorrelation [(m/s)²]: σ²e^(−Vτ/L) (u) or σ²e^(−Vτ/L)(1 − Vτ/2L) (v, w)."""
    s = airspeed * np.abs(np.asarray(tau, dtype=float)) / scale
    if order == 1:
        return sigma**2 * np.exp(-s)
    return sigma**2 * np.exp(-s) * (1.0 - 0.5 * s)
