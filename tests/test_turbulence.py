"""Turbulence: statistics of the simplified and full Dryden models, determinism, the wind-model
contract and config validation. Every tolerance is set by the sampling error of the series
length used (fixed seeds, so the outcome is reproducible)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad_vec, trapezoid
from scipy.linalg import expm
from scipy.signal import welch

from kite_msgs_py.config import ConfigError
from kite_sim.turbulence import (
    FOOT,
    KNOT,
    GustGenerator,
    TurbulenceConfig,
    TurbulentWind,
    ar1_psd,
    dryden_autocorrelation,
    dryden_psd,
    dryden_scales,
    make_wind,
    ou_psd,
    transition,
)
from kite_sim.wind import MeanWind, WindConfig

SIGMAS = (1.2, 0.8, 0.5)  # m/s, longitudinal / lateral / vertical
RATE = 1.0  # δ [1/s], thesis Figure 5.8
STEP = 0.01  # s
DURATION = 20_000.0  # s: δT = 2e4, so the variance estimate has ~1 % standard error


def simplified(**changes) -> TurbulenceConfig:
    base = dict(
        model="simplified_dryden",
        sigma_longitudinal=SIGMAS[0],
        sigma_lateral=SIGMAS[1],
        sigma_vertical=SIGMAS[2],
        correlation_rate=RATE,
        grid_step=STEP,
        seed=7,
    )
    base.update(changes)
    return TurbulenceConfig(**base)


@pytest.fixture(scope="module")
def ou_series() -> np.ndarray:
    wind = TurbulentWind(WindConfig(), simplified())
    return wind.generator.values(0, int(DURATION / STEP))


def autocorrelation(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / (len(x) - lag) / np.dot(x, x) * len(x))


def band_errors(f, measured, expected, f_max, first_bin=5, min_bins=10):
    """Max relative error of band-averaged spectra, skipping the lowest `first_bin` bins.

    Bands are runs of Welch bins, each max(min_bins, 20 % of its first index) wide: narrow
    enough to follow the spectrum's shape, wide enough that one band's average has a few
    per cent of sampling error (adjacent Hann-windowed bins are correlated).
    """
    errors = []
    start = first_bin
    while True:
        stop = start + max(min_bins, start // 5)
        if stop > len(f) or f[stop - 1] > f_max:
            break
        sel = slice(start, stop)
        errors.append(abs(measured[sel].mean() / expected[sel].mean() - 1.0))
        start = stop
    assert len(errors) >= 10
    return max(errors)


# ----------------------------------------------------------------------------- simplified Dryden
def test_simplified_variance_within_3_percent(ou_series):
    rel = np.abs(ou_series.var(axis=0) / np.square(SIGMAS) - 1.0)
    assert np.all(rel < 0.03), rel


@pytest.mark.parametrize("tau", [0.1, 1.0 / RATE, 3.0 / RATE])
def test_simplified_autocorrelation_is_exponential(ou_series, tau):
    lag = round(tau / STEP)
    for c in range(3):
        assert abs(autocorrelation(ou_series[:, c], lag) - math.exp(-RATE * tau)) < 0.03


def test_simplified_welch_psd_matches_exact_ar1_spectrum(ou_series):
    fs = 1.0 / STEP
    for c in range(3):
        f, p = welch(ou_series[:, c], fs=fs, nperseg=2**12)  # Δf = 0.024 Hz, ~1000 segments
        expected = ar1_psd(f, SIGMAS[c], RATE, STEP)
        # above the lowest bins (f ≥ 5 Δf = 0.12 Hz, below the knee δ/2π = 0.16 Hz) to near Nyquist
        # (scipy does not double the Nyquist bin)
        assert band_errors(f, p, expected, 0.49 * fs) < 0.10


def test_ar1_spectrum_tends_to_the_continuous_ou_spectrum():
    f = np.linspace(0.01, 2.0, 50)
    np.testing.assert_allclose(ar1_psd(f, 1.2, RATE, STEP), ou_psd(f, 1.2, RATE), rtol=2e-3)
    # and the OU spectrum integrates to σ² (one-sided, per Hz)
    grid = np.linspace(0.0, 2e4, 2_000_001)
    assert trapezoid(ou_psd(grid, 1.2, RATE), grid) == pytest.approx(1.44, rel=1e-3)


def test_simplified_is_the_exact_ar1_recursion_of_the_pcg64_stream():
    """x₀ = σ η₀, x_{k+1} = a x_k + σ √(1 − a²) η_{k+1}, normals drawn row by row."""
    n = 500
    values = TurbulentWind(None, simplified(seed=3)).generator.values(0, n - 1)
    eta = np.random.Generator(np.random.PCG64(3)).standard_normal((n, 3))
    a = math.exp(-RATE * STEP)
    expected = np.empty((n, 3))
    expected[0] = np.array(SIGMAS) * eta[0]
    for k in range(1, n):
        expected[k] = a * expected[k - 1] + np.array(SIGMAS) * math.sqrt(1 - a * a) * eta[k]
    np.testing.assert_allclose(values, expected, rtol=0, atol=1e-12)


def test_simplified_starts_stationary():
    starts = []
    for seed in range(4000):
        g = GustGenerator((1, 1, 1), STEP, seed, block_steps=1)
        g.set_parameters((RATE,) * 3, SIGMAS)
        starts.append(g.values(0, 0)[0])
    starts = np.array(starts)
    # 4000 draws: the variance estimate has ~2.2 % standard error
    assert np.all(np.abs(starts.var(axis=0) / np.square(SIGMAS) - 1.0) < 0.08)


# ----------------------------------------------------------------------------- determinism
def segment_values(wind: TurbulentWind, interval: float, times: np.ndarray, end: float) -> np.ndarray:
    """Evaluate the wind at `times` using the segments of a run split every `interval` s."""
    out = np.empty((len(times), 3))
    t0, i = 0.0, 0
    position = np.array([0.0, 0.0, 100.0])
    while t0 < end:
        t1 = min(t0 + interval, end)
        seg = wind.segment(t0, t1, kite_position=position, airspeed=25.0)
        while i < len(times) and times[i] <= t1:
            out[i] = seg.at(position, times[i])
            i += 1
        t0 = t1
    assert i == len(times)
    return out


@pytest.mark.parametrize("model", ["simplified_dryden", "dryden"])
def test_same_seed_same_gusts_whatever_the_interval_split(model):
    config = simplified(model=model)
    times = np.sort(np.random.default_rng(0).uniform(0.0, 20.0, 3000))
    a = segment_values(TurbulentWind(WindConfig(), config), 0.1, times, 20.0)
    b = segment_values(TurbulentWind(WindConfig(), config), 0.037, times, 20.0)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    assert np.std(a[:, 1]) > 0.1  # there are gusts to compare
    c = segment_values(TurbulentWind(WindConfig(), simplified(model=model, seed=8)), 0.1, times, 20.0)
    assert np.max(np.abs(a - c)) > 0.1


def test_grid_values_do_not_depend_on_block_size_or_request_pattern():
    ref = TurbulentWind(None, simplified(), block_steps=4096).generator.values(0, 9999)
    other = TurbulentWind(None, simplified(), block_steps=37).generator
    pieces = []
    j = 0
    for n in [1, 5, 333, 2, 4096, 5563]:
        pieces.append(other.values(j, j + n - 1))
        j += n
    assert np.array_equal(np.concatenate(pieces), ref)


# ----------------------------------------------------------------------------- wind-model contract
def test_segments_cover_the_interval_on_the_fixed_grid():
    wind = TurbulentWind(WindConfig(speed=6.0), simplified())
    seg = wind.segment(0.123, 0.2234)
    t_first, dt = seg.params[5], seg.params[6]
    assert dt == STEP
    assert t_first == pytest.approx(0.12) and t_first <= 0.123
    assert t_first + (len(seg.gust) - 1) * dt >= 0.2234
    # at a grid time the wind is the mean wind plus the grid gust value
    grid = wind.generator.values(13, 13)[0]
    np.testing.assert_allclose(seg.at(np.zeros(3), 0.13), np.array([6.0, 0.0, 0.0]) + grid, atol=1e-12)
    with pytest.raises(ValueError, match="time order"):
        wind.segment(0.0, 0.1)


def test_make_wind_returns_mean_wind_when_calm():
    assert isinstance(make_wind(WindConfig(), TurbulenceConfig()), MeanWind)
    assert isinstance(make_wind(WindConfig(), simplified(sigma_longitudinal=0, sigma_lateral=0, sigma_vertical=0)),
                      MeanWind)
    assert isinstance(make_wind(WindConfig(), TurbulenceConfig(model="dryden", dryden_intensity="mil_low_altitude",
                                                               wind_speed_20ft=0.0)), MeanWind)
    assert isinstance(make_wind(WindConfig(), simplified()), TurbulentWind)
    model = make_wind(WindConfig(), TurbulenceConfig(model="dryden", dryden_intensity="mil_low_altitude"))
    assert isinstance(model, TurbulentWind)
    assert np.all(np.isfinite(model.segment(0.0, 0.1).gust))


# ----------------------------------------------------------------------------- full Dryden
def test_exact_discretisation_matches_expm_and_covariance():
    m2 = np.array([[0.0, 1.0], [-1.0, -2.0]])
    for t in [1e-6, 1e-3, 0.05, 0.7, 3.0]:
        phi, g = transition(2, t)
        np.testing.assert_allclose(phi, expm(t * m2), rtol=0, atol=1e-14)
        # Q = ∫₀ᵗ e^(sM) B Bᵀ e^(sMᵀ) ds with B Bᵀ = −(M + Mᵀ) (stationary covariance I),
        # integrated directly so that the reference has no cancellation at small t
        bbt = -(m2 + m2.T)
        q, _ = quad_vec(lambda s: expm(s * m2) @ bbt @ expm(s * m2).T, 0.0, t, epsrel=1e-12)
        np.testing.assert_allclose(g @ g.T, q, rtol=1e-8, atol=0)
        if t > 1e-3:
            np.testing.assert_allclose(q, np.eye(2) - phi @ phi.T, atol=1e-14)
        phi1, g1 = transition(1, t)
        assert phi1[0, 0] == pytest.approx(math.exp(-t)) and g1[0, 0] ** 2 == pytest.approx(1 - math.exp(-2 * t))


def test_mil_low_altitude_scales_and_intensities():
    config = TurbulenceConfig(model="dryden", dryden_intensity="mil_low_altitude", wind_speed_20ft=15 * KNOT)
    scales, sigmas = dryden_scales(100 * FOOT, config)
    base = 0.177 + 0.000823 * 100
    np.testing.assert_allclose(scales / FOOT, [100 / base**1.2, 100 / base**1.2, 100.0])
    assert scales[0] / FOOT == pytest.approx(505.17, abs=0.01)
    assert sigmas[2] == pytest.approx(0.1 * 15 * KNOT)
    assert sigmas[0] / sigmas[2] == pytest.approx(1.716, abs=1e-3) == sigmas[1] / sigmas[2]
    # at the 1000 ft ceiling the low-altitude model is isotropic: L = 1000 ft, σ_u = σ_v = σ_w
    scales, sigmas = dryden_scales(5000.0, config)
    np.testing.assert_allclose(scales, 1000 * FOOT)
    np.testing.assert_allclose(sigmas, 0.1 * 15 * KNOT)
    low, _ = dryden_scales(0.0, config)
    assert low[2] == pytest.approx(config.altitude_min)


def test_dryden_analytic_forms_are_consistent():
    """The PSDs integrate to σ², and are the Fourier transforms of the autocorrelations."""
    f = np.linspace(0.0, 2000.0, 4_000_001)
    for order in (1, 2):
        assert trapezoid(dryden_psd(f, 1.1, 30.0, 25.0, order), f) == pytest.approx(1.21, rel=2e-3)
        tau = np.linspace(0.0, 60.0, 600_001)
        r = dryden_autocorrelation(tau, 1.1, 30.0, 25.0, order)
        for fk in (0.05, 0.3):
            transform = 4.0 * trapezoid(r * np.cos(2 * np.pi * fk * tau), tau)
            assert transform == pytest.approx(dryden_psd(fk, 1.1, 30.0, 25.0, order), rel=1e-4)


DRYDEN_ALTITUDE = 10.0  # m: L_w = 10 m, L_u = L_v = 67.4 m
DRYDEN_AIRSPEED = 50.0  # m/s: V/L_u = 0.74 1/s, V/L_w = 5 1/s
DRYDEN_DURATION = 30_000.0


@pytest.fixture(scope="module")
def dryden_series():
    config = simplified(model="dryden")
    wind = TurbulentWind(WindConfig(), config)
    rates, sigmas = wind.dryden_parameters(np.array([0.0, 0.0, DRYDEN_ALTITUDE]), DRYDEN_AIRSPEED)
    wind.generator.set_parameters(rates, sigmas)
    scales = DRYDEN_AIRSPEED / rates
    return wind.generator.values(0, int(DRYDEN_DURATION / STEP)), scales, sigmas


def test_dryden_variance(dryden_series):
    x, _, sigmas = dryden_series
    np.testing.assert_allclose(sigmas, SIGMAS)
    assert np.all(np.abs(x.var(axis=0) / np.square(SIGMAS) - 1.0) < 0.03)


@pytest.mark.parametrize("lag_lengths", [0.1, 0.5, 1.0, 2.0])
def test_dryden_autocorrelation(dryden_series, lag_lengths):
    x, scales, _ = dryden_series
    for c, order in enumerate((1, 2, 2)):
        tau = lag_lengths * scales[c] / DRYDEN_AIRSPEED  # lags of 0.1 … 2 length scales
        lag = max(round(tau / STEP), 1)
        expected = dryden_autocorrelation(lag * STEP, 1.0, scales[c], DRYDEN_AIRSPEED, order)
        assert abs(autocorrelation(x[:, c], lag) - expected) < 0.03


def test_dryden_welch_psd_matches_mil_spectra(dryden_series):
    x, scales, sigmas = dryden_series
    for c, order in enumerate((1, 2, 2)):
        f, p = welch(x[:, c], fs=1.0 / STEP, nperseg=2**12)
        expected = dryden_psd(f, sigmas[c], scales[c], DRYDEN_AIRSPEED, order)
        # from 5 Δf = 0.12 Hz (knee of u: 0.12 Hz) to 5 Hz = fs/20, where aliasing is < 1 %
        assert band_errors(f, p, expected, 5.0) < 0.10


def test_dryden_state_stays_stationary_when_airspeed_changes():
    """The normalised state keeps variance σ² across parameter changes between segments."""
    wind = TurbulentWind(WindConfig(), simplified(model="dryden", seed=11))
    position = np.array([0.0, 0.0, 3.048])  # L_w = 3 m, L_u = 23 m
    values = []
    t = 0.0
    for i in range(30_000):  # 3000 s of 0.1 s segments, airspeed alternating 30 / 60 m/s
        seg = wind.segment(t, t + 0.1, kite_position=position, airspeed=30.0 if i % 2 else 60.0)
        values.append(seg.gust[:-1])
        t += 0.1
    x = np.concatenate(values)
    assert np.all(np.abs(x.var(axis=0) / np.square(SIGMAS) - 1.0) < 0.06)


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "changes, field",
    [
        (dict(sigma_longitudinal=-0.1), "turbulence.sigma_longitudinal"),
        (dict(sigma_lateral=-1.0), "turbulence.sigma_lateral"),
        (dict(sigma_vertical=float("nan")), "turbulence.sigma_vertical"),
        (dict(correlation_rate=0.0), "turbulence.correlation_rate"),
        (dict(correlation_rate=-1.0), "turbulence.correlation_rate"),
        (dict(grid_step=0.0), "turbulence.grid_step"),
        (dict(correlation_rate=20.0), "turbulence.grid_step"),  # δΔt = 0.2: grid too coarse
        (dict(seed=-1), "turbulence.seed"),
        (dict(seed=1.5), "turbulence.seed"),
        (dict(model="von_karman"), "turbulence.model"),
        (dict(dryden_intensity="severe"), "turbulence.dryden_intensity"),
        (dict(wind_speed_20ft=-3.0), "turbulence.wind_speed_20ft"),
        (dict(altitude_min=0.0), "turbulence.altitude_min"),
        (dict(airspeed_min=0.0), "turbulence.airspeed_min"),
    ],
)
def test_invalid_turbulence_config_is_refused(changes, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")) as info:
        simplified(**changes)
    assert "\n" not in str(info.value)


def test_unknown_turbulence_key_is_refused():
    with pytest.raises(ConfigError, match="turbulence: unknown key 'sigma'"):
        TurbulenceConfig.from_dict({"model": "dryden", "sigma": 1.0})


def test_reported_intensity_names_the_sigma_a_run_flew():
    from kite_sim.turbulence import reported_intensity

    assert reported_intensity(TurbulenceConfig()) == 0.0
    assert reported_intensity(TurbulenceConfig(model="simplified_dryden", sigma_longitudinal=0.4,
                                               sigma_lateral=1.2, sigma_vertical=0.3)) == 1.2
    # MIL low altitude: σ_w = 0.1 W20 whatever the sigma_* fields say
    mil = TurbulenceConfig(model="dryden", dryden_intensity="mil_low_altitude", wind_speed_20ft=7.5)
    assert reported_intensity(mil) == pytest.approx(0.75, rel=1e-15)


def test_full_dryden_ignores_nonfinite_hints():
    wind = make_wind(turbulence=TurbulenceConfig(model="dryden", sigma_longitudinal=1.0, sigma_lateral=1.0,
                                                 sigma_vertical=1.0))
    rates, sigmas = wind.dryden_parameters(np.array([0.0, 0.0, math.nan]), math.nan)
    assert np.all(np.isfinite(rates)) and np.all(np.isfinite(sigmas))
    assert np.array_equal(rates, wind.dryden_parameters(None, None)[0])  # the configured defaults


def test_full_dryden_counts_segments_whose_grid_is_too_coarse_for_their_rates():
    """The config cannot bound the full model's rates V/L (they follow the kite), so the wind
    counts them: 150 m up at 25 m/s the fastest rate is V/L_w = 25/150 (×0.01 s ≪ 0.1); at the
    altitude clamp (10 ft) at 50 m/s it is 50/3.048 = 16.4 /s, ×0.01 s = 0.164 > 0.1."""
    wind = make_wind(WindConfig(), simplified(model="dryden"))
    wind.segment(0.0, 0.1, np.array([0.0, 0.0, 150.0]), 25.0)
    assert wind.coarse_segments == 0 and wind.max_rate_times_step == pytest.approx(25.0 / 150.0 * 0.01, rel=1e-12)
    wind.segment(0.1, 0.2, np.array([0.0, 0.0, 1.0]), 50.0)
    assert wind.coarse_segments == 1 and wind.max_rate_times_step == pytest.approx(50.0 / (10 * FOOT) * 0.01, rel=1e-12)
    wind.segment(0.2, 0.3, np.array([0.0, 0.0, 150.0]), 25.0)
    assert wind.coarse_segments == 1  # the largest value is kept, the count only grows
