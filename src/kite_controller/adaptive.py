"""The adaptive turning-angle tracking law of thesis §4.2.2 with the estimator of (4.15)–(4.16)
and the drift remedies of §5.5.

Law (4.10) on the increment ũ = u − u* (u* the current command):

    ũ0 = −[P (f − dθ_t/dt) + I dμ/dt + K e] / (P B̂),   B̂ = Σ_i λ_i ŵ_i·b(u*)   (4.8)

with f = dθ/dt at u* measured from r, ṙ, r̈ (see :mod:`.geometry`), e = P(θ − θ_t) + Iμ,
dθ_t/dt = θ_t'(s_c) ds_c/dt. The sensitivities (4.5) are the tangential components of
∂γ̈/∂u = (ρ v_a² S / (2 m r)) R C, with C = (C_x, C_y, C_z) the body-frame control derivatives
and R the attitude (body → ground); inserted in (4.7),

    λ_i = ρ v_a² S / (2 m r |γ̇|²) · (γ × γ̇) · R e_i        (γ × γ̇ = ẋ e2 − ẏ e1).

Estimator (4.15), (4.16): e_m = e − ζ, dζ/dt = −Kζ + P B̂ (ũ − ũ0), dŵ_i/dt = Γ e_m P λ_i ũ b,
integrated between two measurements with e and λ_i interpolated linearly and ũ, ũ0, b(u*)
held (they are decided at the earlier measurement). Only the ``order`` weights with
b_j(u*) ≠ 0 move, and every update of the active block is along b, so
ŵ_i(t) = φ(t) ŵ_i(t0) + b G_i(t) with three scalars G_i and a common leakage factor φ: the
implicit trapezoidal rule then needs no Newton iteration (the system is linear in
(G, ζ) for a frozen remedy state) and each substep costs ~40 floating-point operations.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import statistics

import numpy as np

from kite_msgs_py.measurement import ns_from_seconds
from kite_msgs_py.config import ConfigError, param

from .bspline import UniformBSpline, dot
from .controller import ControllerOutput, Sample, TrackingConfig, TrackingController

__all__ = [
    "AGE_WINDOW",
    "DEAD_TIME_STEP_NS",
    "REMEDIES",
    "THESIS_VALUES",
    "PRINTED_LAW_VALUES",
    "TUNED_VALUES",
    "AdaptiveControllerConfig",
    "AdaptiveController",
    "WeightEstimator",
    "control_increment",
    "sensitivities",
]

#: dead_time_source = measured: D follows the median age of this many of the last sets answered.
AGE_WINDOW = 50
_MAX_AGE_NS = 1_000_000_000  # an older "age" is a clock out of step, not latency (dead_time <= 1 s)
#: the measured D changes only by this much or more [ns] (5 ms: half a 100 Hz period, a twentieth of 10 Hz)
DEAD_TIME_STEP_NS = 5_000_000

#: Drift remedies of §5.5 (``modified_dead_zone`` is the thesis' choice).
REMEDIES = ("none", "dead_zone", "projection", "sigma_modification", "e_modification", "modified_dead_zone")

#: "The thesis' values": ``AdaptiveControllerConfig(**THESIS_VALUES)``. The defaults are the
#: thesis' (§5.3) and the interface contract's values plus one guard the thesis does not have
#: (``sign_projection``, docs/controller.md deviation 14); this dict turns the guard off and names
#: the fields kitetrack's tuned profile changes (or fills in: ``kite_mass``), at their thesis values.
#: It keeps kitetrack's reading of the law (docs/controller.md, deviations 1–9), including two
#: additions that can be switched off: the projection feedback of s_c (5) and the reference
#: lead (6); :data:`PRINTED_LAW_VALUES` switches them off too.
THESIS_VALUES = {"I": 0.1, "kite_mass": 20.0, "estimator_error": "interpolated", "preview_horizon": 0.0,
                 "sign_projection": False}

#: "The law as printed": :data:`THESIS_VALUES` with s_c of Definition 4.2.1 exactly
#: (``path_length_gain`` 0), (4.10) without the reference lead and (4.4)'s sin w
#: (``sphere_term`` "thesis"), i.e. every deviation of docs/controller.md that is a switch off.
#: What stays is what cannot be read otherwise: the corrected γ̈ (1), θ measured directly
#: (3, equal to Liouville's integral), μ's sign from J T_t (4), the implicit estimator
#: integration (7) and the B-spline reading (8).
PRINTED_LAW_VALUES = {**THESIS_VALUES, "path_length_gain": 0.0, "reference_lead": 0.0, "sphere_term": "thesis"}

#: kitetrack's tuned profile (docs/controller.md, deviations 10–12 and 15): what the simulation runner
#: flies unless a run configures otherwise. ``kite_mass`` is set by the runner to the mass the
#: side force moves in the simulated plant (13 kg for the chain tether, whose pod is a separate
#: node 12 m below the kite); on hardware set it to what your kite's steering accelerates.
TUNED_VALUES = {"I": 2.0, "estimator_error": "end", "preview_horizon": 2.0}

#: dC_S/du of the default plant: the NACA 0018 lift slope 0.11 per degree [1/rad].
DEFAULT_CY = 0.11 * 180.0 / math.pi


@dataclasses.dataclass(frozen=True)
class AdaptiveControllerConfig(TrackingConfig):
    """The adaptive law (4.10) with estimator (4.16); defaults are the thesis' §5.3 values."""

    K: float = param(3.0, ge=1e-6, le=1e3, unit="1/s", doc="decay rate of e, (4.10)")
    P: float = param(0.1, ge=1e-6, le=1e3, unit="-", doc="weight of the turning-angle error in e, (4.9)")
    I: float = param(0.1, ge=0.0, le=1e3, unit="-", doc="weight of μ in e, (4.9); kitetrack's tuned profile uses 2.0 (docs/controller.md)")
    Gamma: float = param(1e5, ge=0.0, le=1e12, unit="-", doc="adaptation gain Γ of (4.16); 0 freezes the weights")
    kite_mass: float = param(20.0, ge=0.01, le=1e4, unit="kg", doc="m of (4.5), kite plus pod (thesis); in the simulated chain plant the side force moves the 13 kg kite node only (docs/controller.md)")
    kite_area: float = param(11.0, ge=0.01, le=1e4, unit="m^2", doc="projected area S of (4.5)")
    air_density: float = param(1.225, ge=0.01, le=10.0, unit="kg/m^3", doc="ρ of (4.5)")
    initial_cx: float = param(0.0, ge=-1e3, le=1e3, unit="1/rad", doc="initial C_x (body x) control derivative")
    initial_cy: float = param(DEFAULT_CY, ge=-1e3, le=1e3, unit="1/rad", doc="initial C_y (body y, side force) control derivative")
    initial_cz: float = param(0.0, ge=-1e3, le=1e3, unit="1/rad", doc="initial C_z (body z) control derivative")
    initial_weight_scale: float = param(1.0, ge=1e-3, le=1e3, unit="-", doc="factor on all initial weights (0.5x / 2x runs)")
    spline_order: int = param(3, ge=1, le=6, unit="-", doc="de Boor order of the B-splines (3: quadratic)")
    spline_knots: int = param(21, ge=2, le=1001, unit="-", doc="uniform knots over [−steering_limit, steering_limit]")
    remedy: str = param("modified_dead_zone", choices=REMEDIES, doc="parameter-drift remedy of §5.5")
    dead_zone_width: float = param(1e-3, ge=0.0, le=10.0, unit="-", doc="D: no adaptation while |e_m| ≤ D (dead zones)")
    dead_zone_rate_threshold: float = param(0.01, ge=0.0, le=100.0, unit="rad/s",
                                            doc="modified dead zone: adapt regardless of D while |du/dt| exceeds this")
    projection_bound: float = param(2.0 * DEFAULT_CY, gt=0.0, le=1e6, unit="1/rad", doc="M: projection keeps |w| ≤ M")
    sigma_leakage: float = param(1e-7, ge=0.0, le=1.0, unit="-", doc="L of the σ-modification: leak −Γ L ŵ")
    e_leakage: float = param(1e-4, ge=0.0, le=1.0, unit="-", doc="L of the e-modification: leak −Γ L |e_m| ŵ")
    mu_saturation: float = param(0.0, ge=0.0, le=10.0, unit="-",
                                 doc="shape the μ term of (4.9) as I·m tanh(μ/m) with this m (0: linear Iμ as in the thesis); "
                                     "bounds the heading correction to I·m/P far from the track")
    estimator_error: str = param("interpolated", choices=("interpolated", "end"),
                                 doc="e over an estimator interval: linear between the two measurements (thesis §5.1), "
                                     "or held at its end value, where the effect of the held increment ũ first shows")
    adaptation_delay: float = param(10.0, ge=0.0, le=1e6, unit="s", doc="no adaptation for this long after the first sample")
    estimator_substeps: int = param(8, ge=1, le=4096, unit="-", doc="implicit trapezoidal substeps per interval")
    preview_horizon: float = param(0.0, ge=0.0, le=10.0, unit="s",
                                   doc="look this far ahead along the reference for turn rates beyond the steering "
                                       "limit and start turning early by the predicted shortfall (0: off, as (4.10); "
                                       "docs/controller.md, deviation 15)")
    preview_gain: float = param(1.0, ge=0.0, le=10.0, unit="-", doc="fraction of the predicted shortfall turned early")
    preview_gravity: float = param(9.81, ge=0.0, le=30.0, unit="m/s^2",
                                   doc="g of the preview's turn-rate model (how gravity's share changes with heading)")
    dead_time: float = param(0.0, ge=0.0, le=1.0, unit="s",
                             doc="loop dead time D from a measurement's stamp to when the command answering it acts "
                                 "(measurement + actuation latency); > 0 compensates it: the turn rate is corrected for "
                                 "the commands already sent but not yet seen in the data, and e is predicted to the "
                                 "stamp + D at which the new command acts (thesis §6.2's short-horizon prediction; "
                                 "0: the law as (4.10)); with dead_time_source = measured, the part of D the stamps "
                                 "do not show (the actuation latency)")
    dead_time_source: str = param("fixed", choices=("fixed", "measured"),
                                  doc="fixed: D = dead_time; measured: D = dead_time + the median age of the last "
                                      "50 sets when they were answered (observe_set_age: arrival clock minus stamp, "
                                      "the measurement latency when the clocks agree)")
    supervisor: str = param("none", choices=("none", "model_predictive"),
                            doc="supervisory layer over the law: 'model_predictive' re-chooses, every "
                                "supervisor_period, a turning-angle and a lateral bias of e from rollouts of the "
                                "law itself on a prediction model of the kite (kite_controller.supervisor; "
                                "docs/controller.md, deviation 17); 'none': the law alone")
    supervisor_period: float = param(0.5, ge=0.05, le=10.0, unit="s", doc="how often the supervisor re-chooses the bias")
    supervisor_horizon: float = param(4.0, ge=0.1, le=30.0, unit="s", doc="how far ahead each candidate bias is flown")
    supervisor_turn_bias: float = param(0.15, ge=0.0, le=1.0, unit="rad",
                                        doc="candidate turning-angle biases are 0 and ± this (θ_t moved by it in e)")
    supervisor_lateral_bias: float = param(0.006, ge=0.0, le=0.1, unit="-",
                                           doc="candidate lateral biases are 0 and ± this (μ's set point on the unit sphere)")
    supervisor_delay: float = param(0.4, ge=0.0, le=10.0, unit="s",
                                    doc="from the measurement a choice starts at to the sample its bias takes effect at "
                                        "(rounded up to whole samples); the rollouts fly the bias in effect until then. "
                                        "0: plan inside the answer to that sample; > 0: kite-controller plans in a "
                                        "background thread, so the answer is not delayed (set it above the choice's "
                                        "wall time). Must be < supervisor_period")
    supervisor_start: float = param(12.0, ge=0.0, le=1e6, unit="s",
                                    doc="no supervision for this long after the first sample (the law acquires the reference)")
    supervisor_gust_rate: float = param(1.0, ge=0.0, le=100.0, unit="1/s",
                                        doc="the prediction's gust forecast: the gust measured now decays as e^(−rate·τ) "
                                            "(the simplified Dryden correlation rate δ; 0 holds it)")
    supervisor_mean_wind: str = param("model", choices=("model", "measured"),
                                      doc="the prediction's mean wind: model, the supervisor_model's (the run's "
                                          "in-process), fixed; measured, its speed along ground x taken from the sets "
                                          "(ṙ + apparent wind, averaged over supervisor_mean_wind_time), for a kite "
                                          "whose mean wind drifts from the model file's")
    supervisor_mean_wind_time: float = param(60.0, gt=0.0, le=3600.0, unit="s",
                                             doc="supervisor_mean_wind measured: the time constant of its average")
    supervisor_model: str = param("", doc="the supervisor's prediction model: a YAML file whose plant and wind sections "
                                         "(kite_sim's) describe the kite and the mean wind; '' = in-process, the run's "
                                         "own plant and wind (kite-controller needs the file)")
    sign_projection: bool = param(True, doc="guard: keep the C_y weights within [weight_floor, weight_ceiling] × their "
                                            "initial value and the C_x, C_z weights within ±cross_weight_bound × |initial C_y|, "
                                            "so no estimate of the control effectiveness can cross zero (docs/controller.md, "
                                            "deviation 14; the thesis has no such guard)")
    weight_floor: float = param(0.2, ge=0.0, le=1.0, unit="-", doc="sign projection: smallest C_y weight / initial")
    weight_ceiling: float = param(5.0, ge=1.0, le=1e3, unit="-", doc="sign projection: largest C_y weight / initial")
    cross_weight_bound: float = param(0.5, ge=0.0, le=1e3, unit="-",
                                      doc="sign projection: largest |C_x|, |C_z| weight / |initial C_y|")
    min_control_effectiveness: float = param(1e-3, gt=0.0, le=1e3, unit="rad/s/rad", doc="hold when |B̂| is below this")
    min_tangential_ratio: float = param(1e-3, ge=0.0, lt=1.0, unit="-",
                                        doc="hold when the tangential part of ∂γ̈/∂u is below this fraction of it (Thm 4.2.1)")

    def check(self) -> None:
        super().check()
        if self.supervisor_horizon < self.supervisor_period:
            raise ConfigError(f"{self.section}.supervisor_horizon = {self.supervisor_horizon!r} is out of range: must be "
                              f">= supervisor_period = {self.supervisor_period!r} [s]")
        if self.supervisor_delay >= self.supervisor_period:
            raise ConfigError(f"{self.section}.supervisor_delay = {self.supervisor_delay!r} is out of range: must be "
                              f"< supervisor_period = {self.supervisor_period!r} [s]")
        if self.remedy == "projection":
            worst = max(abs(self.initial_cx), abs(self.initial_cy), abs(self.initial_cz)) * self.initial_weight_scale
            if worst > self.projection_bound:
                raise ConfigError(
                    f"{self.section}.projection_bound = {self.projection_bound!r} is out of range: must be >= "
                    f"the largest initial weight {worst:g} [1/rad]")


def control_increment(P: float, I: float, K: float, theta_rate: float, theta_ref_rate: float,
                      mu_rate: float, e: float, b_hat: float) -> float:
    """ũ0 of (4.10) [rad]: the increment that makes de/dt = −K e if B̂ is exact."""
    return -(P * (theta_rate - theta_ref_rate) + I * mu_rate + K * e) / (P * b_hat)


def sensitivities(kin, quaternion, airspeed: float, mass: float, area: float, density: float):
    """(λ_x, λ_y, λ_z) of (4.8) [rad/s per rad per unit control derivative] and the body axes.

    λ_i = ρ v_a² S / (2 m r |γ̇|²) (γ × γ̇)·R e_i, from the sample kinematics ``kin``
    (:class:`.geometry.SampleKinematics`), the unit attitude quaternion (x, y, z, w)
    body → ground and the airspeed |v_a| [m/s].
    """
    x, y, z, w = quaternion
    bx = (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + z * w), 2.0 * (x * z - y * w))
    by = (2.0 * (x * y - z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + x * w))
    bz = (2.0 * (x * z + y * w), 2.0 * (y * z - x * w), 1.0 - 2.0 * (x * x + y * y))
    gx, gy, gz = kin.gamma
    hx, hy, hz = kin.gamma_dot
    nx, ny, nz = gy * hz - gz * hy, gz * hx - gx * hz, gx * hy - gy * hx
    k = density * airspeed * airspeed * area / (2.0 * mass * kin.rho * kin.speed * kin.speed)
    lam = (k * (nx * bx[0] + ny * bx[1] + nz * bx[2]),
           k * (nx * by[0] + ny * by[1] + nz * by[2]),
           k * (nx * bz[0] + ny * bz[1] + nz * bz[2]))
    return lam, (bx, by, bz)


class WeightEstimator:
    """B-spline weights ŵ_x, ŵ_y, ŵ_z and the filter state ζ of (4.15)–(4.16).

    ``weights`` has shape (3, spline.size); rows are the C_x, C_y, C_z networks.
    """

    def __init__(self, spline: UniformBSpline, initial: tuple[float, float, float], *, Gamma: float, P: float,
                 K: float, remedy: str = "modified_dead_zone", dead_zone_width: float = 0.0,
                 dead_zone_rate_threshold: float = 0.01, projection_bound: float = math.inf,
                 sigma_leakage: float = 0.0, e_leakage: float = 0.0, substeps: int = 8,
                 sign_bounds: tuple[float, float, float] | None = None):
        if remedy not in REMEDIES:
            raise ValueError(f"unknown remedy {remedy!r}; choose one of {', '.join(REMEDIES)}")
        self.spline = spline
        self.initial = tuple(float(c) for c in initial)
        self.Gamma, self.P, self.K = float(Gamma), float(P), float(K)
        self.remedy = remedy
        self.dead_zone_width = float(dead_zone_width)
        self.dead_zone_rate_threshold = float(dead_zone_rate_threshold)
        self.projection_bound = float(projection_bound)
        self.sigma_leakage = float(sigma_leakage)
        self.e_leakage = float(e_leakage)
        self.substeps = int(substeps)
        #: per-row weight bounds (lo, hi) of the sign projection, or None
        self.bounds = self._sign_bounds(sign_bounds)
        self.reset()

    def _sign_bounds(self, sign_bounds):
        """(lo, hi) arrays of shape (3, 1) from (floor, ceiling, cross) relative to the initial C_y
        weight; None without bounds or when C_y starts at 0 (no known sign)."""
        cy = self.initial[1]
        if sign_bounds is None or cy == 0.0:
            return None
        floor, ceiling, cross = (float(v) for v in sign_bounds)
        y = sorted((floor * cy, ceiling * cy))
        m = cross * abs(cy)
        return np.array([[-m], [y[0]], [-m]]), np.array([[m], [y[1]], [m]])

    def reset(self) -> None:
        self.weights = np.array([[c] * self.spline.size for c in self.initial], dtype=float)
        self.zeta = 0.0
        #: substeps used in the last interval (grows when the implicit step would be unsafe)
        self.last_substeps = 0
        #: intervals whose update was dropped, unsafe or not finite (the weights kept)
        self.rejected_intervals = 0

    def derivatives(self, u_star: float) -> tuple[int, list[float], tuple[float, float, float]]:
        """(j, b values, (Ĉ_x, Ĉ_y, Ĉ_z)) at u*: active basis and estimated control derivatives."""
        j, c = self.spline.active(u_star)
        k = len(c)
        rows = self.weights[:, j:j + k].tolist()
        est = tuple(dot(row, c) for row in rows)
        return j, c, est  # type: ignore[return-value]

    def integrate(self, dt: float, e0: float, e1: float, lam0, lam1, du: float, du0: float, j: int,
                  c: list[float], adapt: bool = True) -> None:
        """Advance (ŵ, ζ) over one interval of length dt [s]: the estimator update (4.16) driven
        by the modified tracking error e_m = e − ζ of (4.15), implicitly (docs/controller.md,
        "Estimator integration").

        e0, e1: tracking error at the start and end; lam0, lam1: (λ_x, λ_y, λ_z) at the start
        and end (both linearly interpolated); du = ũ, du0 = ũ0 decided at the start and held;
        (j, c) the active basis at that u*. ``adapt`` False (the hold-off, a preview's or a
        supervisor's correction) integrates ζ only: no gradient term and no leakage of the σ-
        or e-modification either (the leakage had gone on shrinking every weight while
        adaptation was off: C_y 6.30 → 5.70 over a 10-s hold-off, and with the preview, which
        holds adaptation while it corrects, the e-modification's weights down to the sign
        projection's floor at σ = 1.2; a review).
        """
        if not dt > 0.0:
            return
        kappa = self.Gamma * self.P * du if adapt else 0.0
        n = self.substeps
        while True:
            result = self._trapezoid(dt, n, e0, e1, lam0, lam1, du, du0, j, c, kappa, adapt)
            if result is not None or n >= 4096:
                break
            n *= 2
        if result is not None and not all(math.isfinite(x) for x in (result[0], result[2], *result[1])):
            result = None  # an overflow that slipped past the step-size guard (a finite but absurd sample)
        if result is None:  # pathological data: keep the weights, let ζ decay
            self.zeta *= math.exp(-self.K * dt)
            self.last_substeps = n
            self.rejected_intervals += 1
            return
        phi, G, zeta = result
        self.last_substeps = n
        self.zeta = zeta
        w = self.weights
        saved = w.copy()
        if phi != 1.0:
            w *= phi
        k = len(c)
        for i in range(3):
            if G[i] != 0.0:
                w[i, j:j + k] += np.multiply(c, G[i])
        if self.remedy == "projection":
            m = self.projection_bound
            np.clip(w, -m, m, out=w)
        if self.bounds is not None:  # only the active block moved, unless a leakage scaled all
            block = w if phi != 1.0 else w[:, j:j + k]
            np.clip(block, self.bounds[0], self.bounds[1], out=block)
        if not np.isfinite(w[:, j:j + k]).all() or (phi != 1.0 and not np.isfinite(w).all()):
            # finite G and φ can still overflow a weight (unbounded weights, absurd data)
            w[...] = saved
            self.rejected_intervals += 1

    def _trapezoid(self, dt, n, e0, e1, lam0, lam1, du, du0, j, c, kappa, adapt=True):
        """n implicit trapezoidal substeps in the reduced variables (φ, G, ζ); None if unsafe."""
        h = dt / n
        half = 0.5 * h
        K = self.K
        dU = self.P * (du - du0)
        cc = dot(c, c)
        rows = self.weights[:, j:j + len(c)].tolist()
        a = [dot(row, c) for row in rows]  # ŵ_i(t0)·b
        remedy = self.remedy
        D = self.dead_zone_width
        fast = abs(du) / dt > self.dead_zone_rate_threshold
        sigma_fixed = self.Gamma * self.sigma_leakage if adapt and remedy == "sigma_modification" else 0.0
        e_leak = self.Gamma * self.e_leakage if adapt and remedy == "e_modification" else 0.0
        l0x, l0y, l0z = lam0
        dlx, dly, dlz = lam1[0] - l0x, lam1[1] - l0y, lam1[2] - l0z
        de = e1 - e0
        phi = 1.0
        gx = gy = gz = 0.0
        zeta = self.zeta
        lx, ly, lz, e_n = l0x, l0y, l0z, e0
        b_n = lx * a[0] + ly * a[1] + lz * a[2]
        for step in range(n):
            tau = (step + 1) / n
            mx, my, mz = l0x + dlx * tau, l0y + dly * tau, l0z + dlz * tau
            e_np = e0 + de * tau
            em = e_n - zeta
            # Remedy state frozen over the substep at its start value (lagged switching).
            if remedy == "dead_zone":
                gain = kappa if abs(em) > D else 0.0
            elif remedy == "modified_dead_zone":
                gain = kappa if (abs(em) > D or fast) else 0.0
            else:
                gain = kappa
            sigma = sigma_fixed + e_leak * abs(em)
            q = 1.0 / (1.0 + half * sigma)
            p = 1.0 - half * sigma
            phi_np = phi * p * q
            g_n = gain * em
            hx = q * (gx * p + half * g_n * lx)
            hy = q * (gy * p + half * g_n * ly)
            hz = q * (gz * p + half * g_n * lz)
            beta = q * half * gain
            b_pred = mx * (phi_np * a[0] + cc * hx) + my * (phi_np * a[1] + cc * hy) + mz * (phi_np * a[2] + cc * hz)
            s = cc * beta * (mx * mx + my * my + mz * mz)
            den = 1.0 + half * K + half * dU * s
            if den < 0.5:  # the unstable (G, ζ) mode is too fast for this step
                return None
            zeta_np = (zeta * (1.0 - half * K) + half * dU * (b_n + b_pred + s * e_np)) / den
            r = beta * (e_np - zeta_np)
            gx, gy, gz = hx + r * mx, hy + r * my, hz + r * mz
            b_n = b_pred + s * (e_np - zeta_np)
            phi, zeta = phi_np, zeta_np
            lx, ly, lz, e_n = mx, my, mz, e_np
        return phi, (gx, gy, gz), zeta


class AdaptiveController(TrackingController):
    """Adaptive tracking controller of §4.2.2 (law (4.10), estimator (4.16), remedies §5.5)."""

    name = "adaptive"
    config: AdaptiveControllerConfig

    def __init__(self, config: AdaptiveControllerConfig | None = None):
        config = config or AdaptiveControllerConfig()
        lim = config.steering_limit
        self.spline = UniformBSpline(-lim, lim, config.spline_knots, config.spline_order)
        scale = config.initial_weight_scale
        self.estimator = WeightEstimator(
            self.spline, (config.initial_cx * scale, config.initial_cy * scale, config.initial_cz * scale),
            Gamma=config.Gamma, P=config.P, K=config.K, remedy=config.remedy,
            dead_zone_width=config.dead_zone_width, dead_zone_rate_threshold=config.dead_zone_rate_threshold,
            projection_bound=config.projection_bound, sigma_leakage=config.sigma_leakage,
            e_leakage=config.e_leakage, substeps=config.estimator_substeps,
            sign_bounds=((config.weight_floor, config.weight_ceiling, config.cross_weight_bound)
                         if config.sign_projection else None))
        super().__init__(config)

    # ------------------------------------------------------------------ hooks
    def _reset_law(self) -> None:
        self._dead_ns = ns_from_seconds(self.config.dead_time)
        #: ages of the last sets answered [ns] (dead_time_source = measured)
        self._set_ages: collections.deque[int] = collections.deque(maxlen=AGE_WINDOW)
        # dead-time compensation: (time the command acts [ns], command [rad]) not yet in effect
        # at the last measurement's stamp, and the command in effect there
        self._in_flight: collections.deque[tuple[int, float]] = collections.deque()
        self._u_effective = 0.0
        # ... and for the estimator: (time it acts [ns], the decided sample's tuple) of the
        # increments in flight, and (stamp, e) of the last sample, where the next interval starts
        self._pending_flight: collections.deque[tuple[int, tuple]] = collections.deque()
        self._last_measured: tuple[int, float] | None = None
        self.estimator.reset()
        self._prev = None  # (stamp, e, λ, ũ, ũ0, j, c) of the last decided sample
        self._e = self._b_hat = math.nan
        self._preview = 0.0  # turning-angle lead δ of the preview [rad]
        self._preview_prev = 0.0  # δ at the previous sample
        self._turn_bias = self._lateral_bias = 0.0  # set by a supervisor (set_bias)
        self._bias_step = False  # the bias changed since the last sample

    def set_bias(self, turn: float, lateral: float) -> None:
        """Bias e = P(θ − θ_t − δ − turn) + I(φ(μ) − lateral) from now on: the turning-angle
        target moved by ``turn`` [rad] and μ's set point by ``lateral`` [-, unit sphere]. A
        supervisor's handle (:mod:`.supervisor`); (0, 0), the default, is the law itself."""
        turn, lateral = float(turn), float(lateral)
        if not (math.isfinite(turn) and math.isfinite(lateral)):
            raise ValueError(f"bias ({turn!r}, {lateral!r}) is out of range: must be finite")
        if (turn, lateral) != (self._turn_bias, self._lateral_bias):
            # e steps by P Δb_θ + I Δb_μ at the next sample, which no model error caused: the
            # estimator interval that ends there must not learn from it (as for the preview)
            self._bias_step = True
        self._turn_bias, self._lateral_bias = turn, lateral

    def commands_in_flight(self, stamp_ns: int) -> tuple[float, list[tuple[int, float]]]:
        """The command [rad] the sample stamped ``stamp_ns`` shows the kite under, and the (time
        it acts [ns], command [rad]) of those sent but not in that sample, under the law's
        ``dead_time`` D (each command acts D after the stamp it answers). One that acts at the
        very stamp is not in the sample yet (as for the law's own compensation), so it is in
        the list. With D = 0 every command acts at once: (the last command sent, [])."""
        if not self._dead_ns:
            return self.steering, []
        u = self._u_effective
        later = []
        for acts_ns, command in self._in_flight:
            if acts_ns < stamp_ns:
                u = command
            else:
                later.append((acts_ns, command))
        return u, later

    def continue_from(self, steering: float) -> None:
        super().continue_from(steering)
        self._u_effective = self._u  # what the kite flies under; nothing of this law is in flight

    def continue_flight(self, effective: float, in_flight) -> None:
        """Take over the commands of the law this one replaces that have not acted yet, as its
        :meth:`commands_in_flight` gave them at the last stamp: the kite flies ``effective``
        [rad] there, and each (time it acts [ns], command [rad]) of ``in_flight`` acts at its
        time, so the compensation predicts from them as the old law would have. Call after
        :meth:`continue_from` and :meth:`restore_set_ages` (which may change D). Without a
        dead time every command acts at once, and nothing is taken. Commands are clipped to
        the magnitude limit; non-finite ones are ignored."""
        if not self._dead_ns:
            return
        lim = self._limit
        u = float(effective)
        if math.isfinite(u):
            self._u_effective = min(max(u, -lim), lim)
        self._in_flight.clear()
        for acts_ns, command in in_flight:
            c = float(command)
            if math.isfinite(c):
                self._in_flight.append((self._in_order(int(acts_ns)), min(max(c, -lim), lim)))

    def observe_set_age(self, age_ns: int) -> None:
        """The set about to be answered arrived ``age_ns`` after its stamp. With
        ``dead_time_source`` = measured, D becomes ``dead_time`` + the median of the last
        ``AGE_WINDOW`` ages in [0, 1 s] (others are clock trouble, not latency, and are
        ignored), at the first age and then whenever that differs from D by
        ``DEAD_TIME_STEP_NS`` or more; with fixed, nothing changes."""
        if self.config.dead_time_source != "measured":
            return
        age_ns = int(age_ns)
        if not 0 <= age_ns <= _MAX_AGE_NS:
            return
        self._set_ages.append(age_ns)
        dead_ns = self._measured_dead_ns()
        # jitter moves the median by a little at almost every set; each change of D costs the
        # estimator an interval, so D follows only changes of DEAD_TIME_STEP or more
        if abs(dead_ns - self._dead_ns) >= DEAD_TIME_STEP_NS or len(self._set_ages) == 1:
            self._set_dead_ns(dead_ns)

    def restore_set_ages(self, ages) -> None:
        """With ``dead_time_source`` = measured: the window becomes the last ``AGE_WINDOW`` of
        ``ages`` [ns, oldest first] in [0, 1 s], and D = ``dead_time`` + their median at once
        (so within ``DEAD_TIME_STEP_NS`` of the D of the law they came from)."""
        if self.config.dead_time_source != "measured":
            return
        self._set_ages.clear()
        self._set_ages.extend(int(a) for a in ages if 0 <= int(a) <= _MAX_AGE_NS)
        if self._set_ages:
            self._set_dead_ns(self._measured_dead_ns())

    def _measured_dead_ns(self) -> int:
        """D from the window: ``dead_time`` + the median (low) of the ages in it [ns]."""
        return ns_from_seconds(self.config.dead_time) + int(statistics.median_low(self._set_ages))

    def _set_dead_ns(self, dead_ns: int) -> None:
        """Change D. Commands in flight keep the instants they were sent for, and a later
        command never acts before an earlier one (:meth:`_in_order`), so after a fall of D the
        next commands act when the last one in flight does. Switching the compensation on
        starts from the command in effect now (with D = 0 all have acted). The estimator skips
        the intervals whose increment was sent under the old D (none is matched to them)."""
        if dead_ns == self._dead_ns:
            return
        if not self._dead_ns or not dead_ns:
            self._in_flight.clear()
            self._u_effective = self._u
        self._pending_flight.clear()
        self._last_measured = None
        self._dead_ns = dead_ns

    def _in_order(self, acts_ns: int) -> int:
        """When a command meant to act at ``acts_ns`` acts: not before the last one in flight
        (D may have fallen since that was sent, and a watchdog command acts when issued; the
        actuator keeps the order)."""
        return max(acts_ns, self._in_flight[-1][0]) if self._in_flight else acts_ns

    @property
    def dead_time_ns(self) -> int:
        """D of ``dead_time`` [ns]: from a measurement's stamp to when the command answering it acts."""
        return self._dead_ns

    @property
    def bias(self) -> tuple[float, float]:
        """The supervisor's (turning-angle [rad], lateral [-]) bias of e now."""
        return self._turn_bias, self._lateral_bias

    def _restart_law(self) -> None:
        self._prev = None
        self.estimator.zeta = 0.0
        # the commands in flight stay: a watchdog command issued just before the data came back
        # (on_stale = neutral) has not acted at the first new stamps; old ones pop by their times
        self._pending_flight.clear()
        self._last_measured = None

    def _hold_law(self, sample: Sample | None) -> None:
        # No increment is applied, so the next interval carries no adaptation; ζ decays.
        if sample is not None:
            self._e, _ = self._error(sample)
        self._prev = None
        if self._dead_ns:
            self._last_measured = (sample.stamp_ns, self._e) if sample is not None else None

    def _error(self, smp: Sample) -> tuple[float, float]:
        """(e, de/dt contribution of μ): e = P(θ − θ_t − δ − b_θ) + I (φ(μ) − b_μ) (4.9) and
        I φ'(μ) dμ/dt, φ(μ) = μ (thesis) or m tanh(μ/m) with m = ``mu_saturation``; δ the
        preview's early turn (0 unless ``preview_horizon`` > 0), (b_θ, b_μ) a supervisor's bias
        (0 unless :meth:`set_bias`)."""
        cfg = self.config
        m = cfg.mu_saturation
        dtheta = smp.theta - smp.theta_ref - self._preview  # the preview's early turn moves θ_t ahead
        if m > 0.0:
            t = math.tanh(smp.mu / m)
            e, mu_term = cfg.P * dtheta + cfg.I * m * t, cfg.I * (1.0 - t * t) * smp.mu_rate
        else:
            e, mu_term = cfg.P * dtheta + cfg.I * smp.mu, cfg.I * smp.mu_rate
        if self._turn_bias or self._lateral_bias:
            e -= cfg.P * self._turn_bias + cfg.I * self._lateral_bias
        return e, mu_term

    def _turn_shortfall(self, smp: Sample) -> float:
        """Predicted turning-angle shortfall [rad] over the next ``preview_horizon`` seconds.

        The reachable turn rates now are f + B̂ (±u_max − u*) (f = dθ/dt at u*, B̂ of the last
        step). Along the reference ahead (s_c advancing at the current ds_c/dt) only gravity's
        share −g cos w cos θ / v of the turn rate is taken to change with the heading θ (the
        speed v and the aerodynamic authority are held). The shortfall is the integral of the
        reference rate beyond that reachable band: turning by it early spreads over the whole
        turn the error that the kite would otherwise collect where the turn is infeasible.
        """
        cfg = self.config
        b = self._b_hat
        kin = smp.kin
        f = smp.theta_rate
        if not (math.isfinite(b) and b != 0.0 and math.isfinite(f) and kin.speed > 0.0 and kin.rho > 0.0):
            return 0.0
        lim, u = self._limit, self._u
        r1, r2 = f + b * (lim - u), f + b * (-lim - u)
        hi, lo = (r1, r2) if r1 > r2 else (r2, r1)
        gk = cfg.preview_gravity * kin.cos_w / (kin.speed * kin.rho)
        g_now = -gk * math.cos(smp.theta)
        ref, q, s = self.reference, self._q, smp.s_c
        n = 8
        h = cfg.preview_horizon / n
        short = 0.0
        for k in range(n):
            sf = s + q * (k + 0.5) * h
            r = ref.dtheta_ds(sf) * q
            dg = -gk * math.cos(ref.theta(sf)) - g_now
            if r > hi + dg:
                short += r - hi - dg
            elif r < lo + dg:
                short += r - lo - dg
        return short * h

    def _law(self, smp: Sample, dt: float) -> tuple[float, str | None]:
        cfg = self.config
        est = self.estimator
        bias_step, self._bias_step = self._bias_step, False
        if cfg.preview_horizon > 0.0 and math.isfinite(smp.dt):
            self._preview_prev = self._preview
            self._preview = cfg.preview_gain * self._turn_shortfall(smp)
        else:
            self._preview = self._preview_prev = 0.0
        e, mu_term = self._error(smp)
        self._e = e
        lam, axes = sensitivities(smp.kin, smp.quaternion, smp.airspeed, cfg.kite_mass, cfg.kite_area,
                                  cfg.air_density)
        prev = self._delayed_prev(smp.stamp_ns) if self._dead_ns else self._prev
        if prev is not None and prev[0] < smp.stamp_ns:
            interval = (smp.stamp_ns - prev[0]) * 1e-9
            adapt = cfg.Gamma > 0.0 and (prev[0] - self._start_ns) * 1e-9 >= cfg.adaptation_delay
            if self._preview or self._preview_prev or bias_step:
                # (4.16) assumes de/dt = −Ke under the model; while the preview moves the target
                # (δ ≠ 0, its rate not in the feedforward) that fails by P dδ/dt, which the
                # estimator would learn as a model error (from 0.5×, weights sagged after 60 s);
                # a supervisor's bias step likewise
                adapt = False
            e0 = e if cfg.estimator_error == "end" else prev[1]
            est.integrate(interval, e0, e, prev[2], lam, prev[3], prev[4], prev[5], prev[6], adapt)
        elif est.zeta != 0.0 and math.isfinite(smp.dt):
            est.zeta *= math.exp(-cfg.K * smp.dt)
        self._prev = None
        u_star = self._u
        j, c, (cx, cy, cz) = est.derivatives(u_star)
        b_hat = lam[0] * cx + lam[1] * cy + lam[2] * cz
        self._b_hat = b_hat
        # Geometric condition of Thm 4.2.1: ∂γ̈/∂u ∝ R Ĉ must not be parallel to r.
        bx, by, bz = axes
        g0 = cx * bx[0] + cy * by[0] + cz * bz[0]
        g1 = cx * bx[1] + cy * by[1] + cz * bz[1]
        g2 = cx * bx[2] + cy * by[2] + cz * bz[2]
        gam = smp.kin.gamma
        radial = g0 * gam[0] + g1 * gam[1] + g2 * gam[2]
        total2 = g0 * g0 + g1 * g1 + g2 * g2
        tangential2 = total2 - radial * radial
        if not total2 > 0.0 or tangential2 <= (cfg.min_tangential_ratio ** 2) * total2:
            return math.nan, "geometric_condition"
        if not abs(b_hat) >= cfg.min_control_effectiveness:
            return math.nan, "control_effectiveness_zero"
        if self._dead_ns:
            theta_rate, e_acting = self._compensate(smp, e, mu_term, b_hat, u_star)
        else:
            theta_rate, e_acting = smp.theta_rate, e
        du0 = control_increment(cfg.P, 1.0, cfg.K, theta_rate, smp.theta_ref_rate, mu_term, e_acting, b_hat)
        if not math.isfinite(du0):
            return math.nan, "non_finite_law"
        self._pending = (smp.stamp_ns, e, lam, du0, j, c)
        return u_star + du0, None

    def _compensate(self, smp: Sample, e: float, mu_term: float, b_hat: float, u_star: float) -> tuple[float, float]:
        """Dead-time compensation (a Smith predictor on the linearised turn rate).

        The sample shows the kite under the command in effect at its stamp t, u_t, not under
        u* (the last command sent): dθ/dt at u* = dθ/dt measured + B̂ (u* − u_t). And the new
        command acts only at t + D, by when the commands in flight have acted: e(t + D) =
        e(t) + ∫ [P (dθ/dt(u(τ)) − dθ_t/dt) + I dμ/dt] dτ over (t, t + D] with u(τ) the
        commands in flight at the times they act (dθ_t/dt, dμ/dt held). Returns (dθ/dt at u*,
        e(t + D)) for (4.10). Exact when B̂ is, and the rates change only through u.
        """
        stamp = smp.stamp_ns
        flight = self._in_flight
        # acted before this sample; one that acts at its very stamp is not in it yet (in the
        # lockstep sim a command issued at the sample's instant is applied after its sample)
        while flight and flight[0][0] < stamp:
            self._u_effective = flight.popleft()[1]
        u_t = self._u_effective
        f_t = smp.theta_rate
        drift = self.config.P * (f_t - smp.theta_ref_rate) + mu_term  # de/dt under u_t
        horizon = stamp + self._dead_ns
        e_pred, t, u = e, stamp, u_t
        for acts_ns, u_next in flight:
            if acts_ns > horizon:
                break
            e_pred += (drift + self.config.P * b_hat * (u - u_t)) * (acts_ns - t) * 1e-9
            t, u = acts_ns, u_next
        e_pred += (drift + self.config.P * b_hat * (u - u_t)) * (horizon - t) * 1e-9
        return f_t + b_hat * (u_star - u_t), e_pred

    def _delayed_prev(self, stamp_ns: int) -> tuple | None:
        """With a dead time, the estimator's interval [t_prev, t] is driven by the increment
        that acts over it, decided D earlier, not by the one decided at t_prev: (4.16) is fed
        e measured at t_prev and t with that increment's λ, ũ, ũ0 and basis. Each increment is
        used once (none acting: no adaptation, as after a hold)."""
        if self._last_measured is None:
            return None
        t_prev, e_prev = self._last_measured
        tolerance = (stamp_ns - t_prev) // 2  # an increment acting within the interval's first half
        acting = None
        queue = self._pending_flight
        while queue and queue[0][0] <= t_prev + tolerance:
            acting = queue.popleft()[1]
        if acting is None:
            return None
        return (t_prev, e_prev, *acting[2:])

    def stale(self, now_ns: int) -> ControllerOutput:
        out = super().stale(now_ns)
        if self._dead_ns and out.status == "stale" and (not self._in_flight or self._in_flight[-1][1] != out.steering):
            # a watchdog command (the neutral ramp) acts when issued: the controller cannot tell
            # how D splits into measurement and actuation latency, so it counts none of it
            self._in_flight.append((self._in_order(int(now_ns)), out.steering))
        return out

    def _commit(self, smp: Sample, u: float, u_wanted: float, dt: float) -> None:
        stamp, e, lam, du0, j, c = self._pending
        self._prev = (stamp, e, lam, u - self._u, du0, j, c)
        if self._dead_ns:
            acts = self._in_order(stamp + self._dead_ns)
            self._in_flight.append((acts, u))
            self._pending_flight.append((acts, self._prev))
            self._last_measured = (stamp, e)

    def _errors(self, smp: Sample) -> tuple[float, float, float]:
        return self._e, self._e - self.estimator.zeta, self._b_hat

    def _weights(self) -> np.ndarray:
        return self.estimator.weights.copy()
