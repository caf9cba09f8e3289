"""The kite-and-tether plant: point-mass kite (thesis §3.1.2) on one of three tethers (§3.2).

Usage::

    plant = KitePlant(PlantConfig(), MeanWind())
    plant.set_controls(steering=0.0)
    while plant.time < 60.0 and plant.status == "running":
        plant.step(0.1)
    print(plant.sample())

Controls (steering u [rad], power setting θ_p [rad], reel speed [m/s]) are held over each
:meth:`KitePlant.step`, as a zero-order hold between control updates. The wind model is
asked once per step for a :class:`~kite_sim.wind.WindSegment`.

Ground contact of the kite ends the run with status ``crashed``; a non-finite or runaway
state, or an integrator that cannot make progress, with ``diverged``. Both record the time
and never raise.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from kite_sim import dynamics as dyn
from kite_sim.aero import induced_drag_factor, lift_curve
from kite_sim.config import PlantConfig
from kite_sim.sample import PlantSample
from kite_sim.sensors import attitude_from_state
from kite_sim.wind import MeanWind, WindModel, WindSegment

__all__ = ["KitePlant", "KiteAerodynamics", "PlantStats"]

_STATUS_NAMES = {
    dyn.STATUS_OK: "running",
    dyn.STATUS_CRASHED: "crashed",
    dyn.STATUS_DIVERGED: "diverged",
    dyn.STATUS_STEP_FAILED: "diverged",
}

#: longest interval integrated with fixed ground-element bookkeeping while reeling [s]
REEL_CHECK_INTERVAL = 0.1
#: the longest interval :meth:`KitePlant.step` asks the wind for at once [s] (a turbulent
#: wind builds its gust grid for the whole interval: 1e8 s would be 224 GiB)
WIND_CHUNK = 10.0
#: largest |input| :meth:`KitePlant.set_controls` accepts, and its unit: far beyond any real
#: kite (the thesis limits steering to 0.015 rad), but a finite garbage command is refused
CONTROL_LIMITS = {"steering": (0.5, "rad"), "power_setting": (0.5, "rad"), "reel_speed": (20.0, "m/s")}


def control_error(name: str, value: float) -> str | None:
    """Why the plant refuses ``value`` for input ``name`` (one line), or None when it takes it:
    finite and within :data:`CONTROL_LIMITS`."""
    limit, unit = CONTROL_LIMITS[name]
    if not math.isfinite(value):
        return f"{name} = {value} is not finite"
    if abs(value) > limit:
        return f"{name} = {value!r} is out of range: must be within ±{limit:g} [{unit}]"
    return None


@dataclasses.dataclass(frozen=True, eq=False)  # eq: its force is an array
class KiteAerodynamics:
    """The kite's aerodynamics at one instant (thesis §3.1.2), from :meth:`KitePlant.aerodynamics`.

    force : (3,) array
        Aerodynamic force on the kite, ground frame [N] (zero with ``kite.aerodynamics`` off).
    airspeed : float
        |v_a| = |ṙ − v_w| [m/s].
    angle_of_attack : float
        α = arccos(p·e_z) + θ_p [rad].
    lift_coefficient, drag_coefficient, side_coefficient : float
        C_L(α), C_D = C_D0 + k C_L² and C_S(u) [-].
    lift_to_drag : float
        C_L / C_D [-].
    """

    force: np.ndarray
    airspeed: float
    angle_of_attack: float
    lift_coefficient: float
    drag_coefficient: float
    side_coefficient: float
    lift_to_drag: float


@dataclasses.dataclass
class PlantStats:
    """Integrator work counters since construction."""

    steps: int = 0
    rejected_steps: int = 0
    force_evaluations: int = 0
    newton_failures: int = 0
    splits: int = 0
    merges: int = 0


class KitePlant:
    """Point-mass kite on a constraint, spring-damper or point-mass-chain tether.

    Parameters
    ----------
    config : PlantConfig
        Kite, tether, initial state and integrator settings (thesis defaults).
    wind : WindModel, optional
        Wind model; :class:`~kite_sim.wind.MeanWind` (6 m/s along +x) by default.
    """

    def __init__(self, config: PlantConfig | None = None, wind: WindModel | None = None) -> None:
        if config is not None and not isinstance(config, PlantConfig):
            raise TypeError(f"config must be a PlantConfig (PlantConfig.from_dict for a mapping), not "
                            f"{type(config).__name__}")
        if wind is not None and not callable(getattr(wind, "segment", None)):
            raise TypeError(f"wind must be a wind model (kite_sim.wind: MeanWind(config), make_wind(...)), not "
                            f"{type(wind).__name__}")
        self.config = config or PlantConfig()
        self.wind: WindModel = wind if wind is not None else MeanWind()
        self._curve = lift_curve()
        self.stats = PlantStats()
        #: accumulated change of paid-out length made by merges to keep the tension [m]
        self.merge_length_correction = 0.0
        self._build()

    # ------------------------------------------------------------------ construction
    def _build(self) -> None:
        cfg = self.config
        kite, tether = cfg.kite, cfg.tether
        self._model = dyn.MODEL_CONSTRAINT if tether.model == "constraint" else dyn.MODEL_CHAIN
        n = tether.n_elements
        self._element_length = tether.element_length
        p = np.zeros(dyn.N_PARAMS)
        p[dyn.P_GRAVITY] = cfg.gravity
        p[dyn.P_RHO] = cfg.air_density
        p[dyn.P_AREA] = kite.area
        p[dyn.P_CD0] = kite.zero_lift_drag
        p[dyn.P_K_INDUCED] = induced_drag_factor(kite.span, kite.area, kite.oswald)
        p[dyn.P_POWER] = kite.power_setting
        p[dyn.P_CS_MODE] = 0.0 if kite.steering_curve == "lift" else 1.0
        p[dyn.P_K0] = tether.unit_stiffness
        p[dyn.P_C0] = tether.unit_damping
        p[dyn.P_DIAMETER] = 2.0 * tether.radius
        p[dyn.P_CDT] = tether.drag_coefficient
        p[dyn.P_MODEL] = self._model
        p[dyn.P_AERO_ON] = 1.0 if kite.aerodynamics else 0.0
        p[dyn.P_DRAG_ON] = 1.0 if tether.drag and self._model == dyn.MODEL_CHAIN else 0.0
        p[dyn.P_MIN_REST] = 1e-3 * self._element_length
        p[dyn.P_GROUND_ON] = 1.0 if cfg.ground_contact else 0.0
        self._p = p
        self._capacity = max(n, 1)
        self._n = n
        self._rest = np.full(self._capacity, self._element_length)
        self._X = np.zeros((self._capacity, 3))
        self._V = np.zeros((self._capacity, 3))
        self._A = np.zeros((self._capacity, 3))
        self._mass = np.zeros(self._capacity)
        self._aux = np.zeros(7)
        self._stats = np.zeros(4, dtype=np.int64)
        self._tol = np.array(
            [cfg.integrator.rtol, cfg.integrator.atol_position, cfg.integrator.atol_velocity, cfg.integrator.max_step]
        )
        self._h = cfg.integrator.initial_step
        self.time = 0.0
        self.status = "running"
        self.status_time: float | None = None
        self.status_reason = ""
        self._set_initial_state()
        self._update_masses()
        self._anchor_interval()
        self._last_segment = self.wind.segment(0.0, 1e-3, self._X[n - 1].copy(), 0.0)
        self._refresh_readout()
        self._compile_kernels()

    def _compile_kernels(self) -> None:
        """Compile (or load from numba's cache) the integrator for this plant's argument types
        now, on throwaway copies of the state, so that the first step of a run does not stall:
        with an empty cache that is ~5 s, which would stop a real-time (HIL) graph at t = 0
        and distort the first run's realtime factor. The state is not touched."""
        n = self._n
        p = self._p.copy()
        seg = self._last_segment
        X, V, A = self._X[:n].copy(), self._V[:n].copy(), self._A[:n].copy()
        dyn.advance(self.time, self.time + 1e-9, 1e-9, X, V, A, n, self._rest[:n].copy(), self._mass[:n].copy(), p,
                    self._curve.breaks, self._curve.coefficients, seg.params, seg.gust, self._tol, self._aux.copy(),
                    self._stats.copy())
        seg.at(self._X[n - 1].copy(), self.time)  # the step's airspeed estimate, from Python
        if self._model == dyn.MODEL_CHAIN:
            dyn.ground_rest_length(self.time, p)
            dyn.ground_strain_rate_offset(self.time, float(self._rest[0]), float(self._rest[0]), p)

    def _set_initial_state(self) -> None:
        ini = self.config.initial
        n = self._n
        el, az = ini.elevation, ini.azimuth
        radial = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        e1 = np.array([-math.sin(az), math.cos(az), 0.0])
        e2 = np.array([-math.cos(az) * math.sin(el), -math.sin(az) * math.sin(el), math.cos(el)])
        tangent = math.cos(ini.heading) * e1 + math.sin(ini.heading) * e2
        length = self.config.tether.length
        for i in range(n):
            frac = (i + 1) / n
            self._X[i] = frac * length * radial
            # rigid rotation about the anchor: speed grows linearly along the tether
            self._V[i] = frac * ini.speed * tangent

    def _update_masses(self) -> None:
        """Node masses from element rest lengths (half of each adjacent element), kite, pod."""
        tether = self.config.tether
        n = self._n
        mu = tether.mass_per_length
        rest = self._rest[:n]
        m = np.zeros(n)
        if self._model == dyn.MODEL_CONSTRAINT:
            # the constraint tether is massless: the kite carries kite and pod
            m[0] = self.config.kite.mass + tether.pod_mass
        else:
            m += 0.5 * mu * rest
            m[:-1] += 0.5 * mu * rest[1:]
            m[-1] += self.config.kite.mass
            m[max(n - 2, 0)] += tether.pod_mass
        self._mass[:n] = m

    # ------------------------------------------------------------------ controls
    @property
    def steering(self) -> float:
        return float(self._p[dyn.P_STEERING])

    @property
    def power_setting(self) -> float:
        return float(self._p[dyn.P_POWER])

    @property
    def reel_speed(self) -> float:
        return float(self._p[dyn.P_REEL])

    def set_controls(
        self, steering: float | None = None, power_setting: float | None = None, reel_speed: float | None = None
    ) -> None:
        """Set the inputs held over the next steps; ``None`` keeps a value.

        Non-finite inputs and inputs beyond :data:`CONTROL_LIMITS` are refused (ValueError,
        nothing is changed) so that a bad command cannot poison the state: a finite but huge
        power setting or reel speed would otherwise stall or diverge the integrator.
        """
        new = []
        for name, value, index in (
            ("steering", steering, dyn.P_STEERING),
            ("power_setting", power_setting, dyn.P_POWER),
            ("reel_speed", reel_speed, dyn.P_REEL),
        ):
            if value is None:
                continue
            value = float(value)
            why = control_error(name, value)
            if why is not None:
                raise ValueError(why)
            new.append((index, value))
        for index, value in new:
            self._p[index] = value

    # ------------------------------------------------------------------ stepping
    def step(self, dt: float) -> str:
        """Integrate over [t, t + dt] [s] with the current controls; return the status. The
        wind is read for at most :data:`WIND_CHUNK` at a time (a step of at most that is one
        read, as always; the simplified-Dryden gusts do not depend on how a longer one is
        split, the full Dryden model's scales are set at each read's start)."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt = {dt} is out of range: must be > 0 and finite [s]")
        t_end = self.time + dt
        while self.status == "running" and self.time < t_end - 1e-12:
            self._step_to(min(t_end, self.time + WIND_CHUNK))
        return self.status

    def _step_to(self, t_end: float) -> None:
        n = self._n
        kite = self._X[n - 1].copy()
        airspeed = float(np.linalg.norm(self._V[n - 1] - self._last_segment.at(kite, self.time)))
        seg = self.wind.segment(self.time, t_end, kite, airspeed)
        self._last_segment = seg
        while self.time < t_end - 1e-12 and self.status == "running":
            t_stop = t_end
            reel = self._p[dyn.P_REEL]
            if reel != 0.0 and self._model == dyn.MODEL_CHAIN:
                t_stop = min(t_end, self.time + REEL_CHECK_INTERVAL)
                if reel < 0.0 and self._n > 2:
                    # reeling in fast past a fine element: stop where the ground element is half
                    # its merge length, so it is merged before it reaches the floor of its rest
                    # length (it had, and the line stopped shortening while the winch counted on:
                    # 37 of 50 m reeled in at 200 elements, 10 m/s; a review). Never at the
                    # default elements and speeds (0.2 m a check against a 3-m merge length).
                    half = 0.5 * self.config.tether.merge_factor * self._element_length
                    if self._rest[0] > half:
                        t_stop = min(t_stop, max(self.time + 1e-6, self.time + (self._rest[0] - half) / -reel))
            self._advance(t_stop, seg)
            if self._p[dyn.P_REEL] != 0.0 and self.status == "running":
                self._reel_bookkeeping()
        self._refresh_readout()

    def _anchor_interval(self) -> None:
        """Anchor the time-dependent length at the current time: the ground element's rest
        length (chain) or the sphere radius (constraint) that the reel speed changes."""
        self._p[dyn.P_T_START] = self.time
        if self._model == dyn.MODEL_CONSTRAINT:
            self._p[dyn.P_REST0] = float(np.linalg.norm(self._X[0]))
        else:
            self._p[dyn.P_REST0] = self._rest[0]

    def _advance(self, t_stop: float, seg: WindSegment) -> None:
        n = self._n
        X, V, A = self._X[:n], self._V[:n], self._A[:n]
        self._anchor_interval()
        t, h, code = dyn.advance(
            self.time, t_stop, self._h, X, V, A, n, self._rest[:n], self._mass[:n], self._p,
            self._curve.breaks, self._curve.coefficients, seg.params, seg.gust, self._tol, self._aux, self._stats,
        )
        if self._model == dyn.MODEL_CHAIN:
            self._rest[0] = dyn.ground_rest_length(t, self._p)
        self.time = float(t)
        self._h = float(h)
        self.stats.steps, self.stats.rejected_steps, self.stats.force_evaluations, self.stats.newton_failures = (
            int(v) for v in self._stats
        )
        if code != dyn.STATUS_OK:
            self.status = _STATUS_NAMES[code]
            self.status_time = self.time
            self.status_reason = {
                dyn.STATUS_CRASHED: "kite reached the ground",
                dyn.STATUS_DIVERGED: "state became non-finite or ran away",
                dyn.STATUS_STEP_FAILED: "integrator step size underflow",
            }[code]
            if code != dyn.STATUS_CRASHED and not np.all(np.isfinite(seg.at(self._X[n - 1].copy(), self.time))):
                self.status_reason += " (the wind model gave a non-finite wind at the kite)"

    # ------------------------------------------------------------------ reel-out / reel-in
    def _reel_bookkeeping(self) -> None:
        """Split or merge the ground element when its rest length crosses a threshold (as often
        as it takes: a fast reel-out had split once a check, the ground element growing on). A
        lumped tether (``spring_damper``, or a chain of one element) stays one element: a split
        had moved the pod's mass from the kite to the new node near the ground (a review)."""
        tether = self.config.tether
        if self._model != dyn.MODEL_CHAIN:
            return
        self._update_masses()
        if tether.model != "chain" or tether.elements < 2:
            return
        nominal = self._element_length
        while self._rest[0] > tether.split_factor * nominal and self._n < tether.max_elements:
            self.split_ground_element()
        if self._rest[0] < tether.merge_factor * nominal and self._n > 2:
            self.merge_ground_element()

    def split_ground_element(self) -> None:
        """Insert a node into the ground element, keeping the force at its upper end (§3.2.3).

        The upper part gets the nominal rest length l0' and C = l0'/l0; its stretched length
        is l' = C(l − l0) + l0' (so its strain force is unchanged) and the new node sits at
        distance l' from the old lowest node along the original element, with velocity
        interpolated so that the upper part's extension rate is C times the old one (so the
        damping force is unchanged too). The lower part carries the same tension.
        """
        n = self._n
        self._ensure_capacity(n + 1)
        l0 = self._rest[0]
        l0_up = self._element_length
        c = l0_up / l0
        top_x = self._X[0].copy()
        top_v = self._V[0].copy()
        length = float(np.linalg.norm(top_x))
        l_up = c * (length - l0) + l0_up
        new_x = top_x * (1.0 - l_up / length)
        # upper part's extension rate = C × the old strain rate (paid-out line excluded)
        paid_out_rate = dyn.ground_strain_rate_offset(self.time, length, l0, self._p)
        new_v = top_v * (1.0 - c) + c * paid_out_rate * top_x / length
        self._X[1 : n + 1] = self._X[0:n].copy()
        self._V[1 : n + 1] = self._V[0:n].copy()
        self._A[1 : n + 1] = self._A[0:n].copy()
        self._rest[1 : n + 1] = self._rest[0:n].copy()
        self._X[0] = new_x
        self._V[0] = new_v
        self._rest[1] = l0_up
        self._rest[0] = l0 - l0_up
        self._n = n + 1
        self._update_masses()
        self.stats.splits += 1

    def merge_ground_element(self) -> None:
        """Remove the lowest node and join the two lowest elements (§3.2.3).

        The merged rest length is chosen so that the tension at the element's upper end
        (spring and damping) is unchanged: l0' = (k0 L + c0 v·d)/(T + k0) when not reeling
        (a quadratic in l0' while reeling, through the strain-rate term). It differs from
        the sum of the two rest lengths by the strain difference of the removed node's
        elements; the difference is accumulated in :attr:`merge_length_correction`.
        """
        n = self._n
        tether = self.config.tether
        k0, c0 = tether.unit_stiffness, tether.unit_damping
        old_sum = self._rest[0] + self._rest[1]
        tension = self.element_tension(1)
        x2, v2 = self._X[1].copy(), self._V[1].copy()
        length = float(np.linalg.norm(x2))
        d = x2 / length
        reel = self.reel_speed
        if tension > 0.0:
            # T = (k0 (L − l0') + c0 (v·d − (L/l0') ṙ_reel)) / l0'  ⇒  quadratic in l0'
            a, b, cc = tension + k0, -(k0 * length + c0 * float(np.dot(v2, d))), c0 * length * reel
            roots = np.roots([a, b, cc]) if cc != 0.0 else np.array([-b / a])
            roots = roots[np.isreal(roots)].real
            new_rest = float(roots[np.argmin(np.abs(roots - old_sum))]) if roots.size else old_sum
        else:
            new_rest = old_sum
        self._X[0 : n - 1] = self._X[1:n].copy()
        self._V[0 : n - 1] = self._V[1:n].copy()
        self._A[0 : n - 1] = self._A[1:n].copy()
        self._rest[1 : n - 1] = self._rest[2:n].copy()
        self._rest[0] = new_rest
        self._n = n - 1
        self.merge_length_correction += new_rest - old_sum
        self._update_masses()
        self.stats.merges += 1

    def _ensure_capacity(self, n: int) -> None:
        if n <= self._capacity:
            return
        cap = max(n, 2 * self._capacity)
        for name, shape in (("_X", (cap, 3)), ("_V", (cap, 3)), ("_A", (cap, 3))):
            new = np.zeros(shape)
            new[: self._capacity] = getattr(self, name)
            setattr(self, name, new)
        for name in ("_rest", "_mass"):
            new = np.zeros(cap)
            new[: self._capacity] = getattr(self, name)
            setattr(self, name, new)
        self._capacity = cap

    # ------------------------------------------------------------------ readout
    def element_tension(self, element: int) -> float:
        """Tension of an element [N] at the current time, element 0 at the ground. Chain and
        spring-damper: spring plus damping, 0 when slack. Constraint: the line's force along
        it, which is negative when the rigid link pushes the kite out (it cannot go slack)."""
        n = self._n
        if isinstance(element, bool) or not (isinstance(element, (int, np.integer)) and 0 <= element < n):
            raise IndexError(f"element = {element!r} is out of range: must be an integer >= 0 and < {n} "
                             "(node_count; 0 is the ground element)")
        if self._model == dyn.MODEL_CONSTRAINT:
            r = self._X[0]
            return float(np.dot(self._aux[0:3], r) / np.linalg.norm(r))
        lower_x = self._X[element - 1] if element > 0 else np.zeros(3)
        lower_v = self._V[element - 1] if element > 0 else np.zeros(3)
        dx = self._X[element] - lower_x
        length = float(np.linalg.norm(dx))
        l0 = self._rest[element]
        if element >= n or length < l0:
            return 0.0
        d = dx / length
        tether = self.config.tether
        rate = float(np.dot(self._V[element] - lower_v, d))
        if element == 0 and self._model == dyn.MODEL_CHAIN:
            rate -= dyn.ground_strain_rate_offset(self.time, length, l0, self._p)
        return float((tether.unit_stiffness * (length - l0) + tether.unit_damping * rate) / l0)

    def aerodynamics(self) -> KiteAerodynamics:
        """The kite's aerodynamic force and coefficients at the current time (thesis §3.1.2),
        computed as the integrator does."""
        n = self._n
        x, v, wind, pod = self._X[n - 1], self._V[n - 1], self._wind_at_kite, self._aux[4:7]
        p = self._p
        force = np.zeros(3)
        alpha = dyn.kite_aero_force(x.copy(), v.copy(), wind.copy(), pod.copy(), p, self._curve.breaks,
                                    self._curve.coefficients, force)
        cl = float(self._curve(alpha))
        cd = float(p[dyn.P_CD0] + p[dyn.P_K_INDUCED] * cl * cl)
        u = float(p[dyn.P_STEERING])
        cs = float(self._curve(u)) if p[dyn.P_CS_MODE] == 0.0 else 2.0 * math.pi * u
        if not self.config.kite.aerodynamics:
            force[:] = 0.0
        return KiteAerodynamics(force=force, airspeed=float(np.linalg.norm(v - wind)), angle_of_attack=float(alpha),
                                lift_coefficient=cl, drag_coefficient=cd, side_coefficient=cs,
                                lift_to_drag=cl / cd if cd > 0.0 else math.nan)

    def _refresh_readout(self) -> None:
        n = self._n
        F = np.empty((n, 3))
        W = np.empty((n, 3))
        self._anchor_interval()
        seg = self._last_segment
        dyn.accelerations(
            self.time, self._X[:n], self._V[:n], n, self._rest[:n], self._mass[:n], self._p,
            self._curve.breaks, self._curve.coefficients, seg.params, seg.gust, F, W, self._aux, self._A[:n],
        )
        self._wind_at_kite = W[n - 1].copy()

    @property
    def node_count(self) -> int:
        """Moving point masses, the kite included."""
        return self._n

    @property
    def positions(self) -> np.ndarray:
        """Node positions (n, 3) [m], ground to kite (a copy)."""
        return self._X[: self._n].copy()

    @property
    def velocities(self) -> np.ndarray:
        """Node velocities (n, 3) [m/s], ground to kite (a copy)."""
        return self._V[: self._n].copy()

    @property
    def rest_lengths(self) -> np.ndarray:
        """Element rest lengths (n,) [m], ground element first (a copy); the constraint
        tether's one element has the paid-out length."""
        if self._model == dyn.MODEL_CONSTRAINT:
            return np.array([self.tether_length])
        return self._rest[: self._n].copy()

    @property
    def masses(self) -> np.ndarray:
        """Node masses (n,) [kg], ground to kite: tether mass lumped at the nodes, the pod's
        on the node below the kite (chain) or on the kite (lumped models)."""
        return self._mass[: self._n].copy()

    @property
    def tether_length(self) -> float:
        """Unstretched (paid-out) tether length [m]."""
        if self._model == dyn.MODEL_CONSTRAINT:
            return float(np.linalg.norm(self._X[0]))
        return float(np.sum(self._rest[: self._n]))

    def set_state(self, positions: np.ndarray, velocities: np.ndarray, rest_lengths: np.ndarray | None = None) -> None:
        """Replace the node states [m, m/s] (for tests and restarts): (n, 3) arrays, ground to
        kite, finite. A different node count than now needs the n rest lengths [m] as well
        (chain); the constraint and spring-damper tethers have one node."""
        positions, velocities, rest_lengths = self._checked_state(positions, velocities, rest_lengths)
        n = positions.shape[0]
        self._ensure_capacity(n)
        self._n = n
        self._X[:n] = positions
        self._V[:n] = velocities
        if rest_lengths is not None:
            self._rest[:n] = np.asarray(rest_lengths, dtype=float)
        self._update_masses()
        self._refresh_readout()

    def _checked_state(self, positions, velocities, rest_lengths):
        positions = np.asarray(positions, dtype=float)
        velocities = np.asarray(velocities, dtype=float)
        n = positions.shape[0] if positions.ndim == 2 else 0
        if n < 1 or positions.shape != (n, 3) or velocities.shape != (n, 3):
            raise ValueError(f"positions and velocities must both be (n, 3) arrays, not {positions.shape} and "
                             f"{velocities.shape}")
        if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(velocities))):
            raise ValueError("positions and velocities must be finite")
        if not np.linalg.norm(positions[-1]) > 0.0:
            raise ValueError("the kite (the last node) must not be at the ground attachment")
        if self.config.tether.model != "chain":  # the constraint and spring-damper tethers: the kite alone
            if n != 1:
                raise ValueError(f"positions has {n} nodes: the {self.config.tether.model} tether has 1 (the kite)")
        if rest_lengths is not None:
            rest_lengths = np.asarray(rest_lengths, dtype=float)
            if rest_lengths.shape != (n,) or not np.all(rest_lengths > 0.0) or not np.all(np.isfinite(rest_lengths)):
                raise ValueError(f"rest_lengths must be {n} finite lengths > 0 [m], one per element")
        elif n != self._n and self._model == dyn.MODEL_CHAIN:
            raise ValueError(f"positions has {n} nodes, the tether {self._n}: give the {n} rest_lengths too")
        return positions, velocities, rest_lengths

    def restart(self, time: float, positions: np.ndarray, velocities: np.ndarray,
                rest_lengths: np.ndarray | None = None, wind: WindModel | None = None) -> None:
        """Start flying again at ``time`` [s] from the given node states (as for
        :meth:`set_state`), in ``wind`` if given: status back to running, the wind read afresh.
        A prediction model's entry point (``kite_sim.predictor``); the controls are kept, and
        so are the integrator's step size and statistics (so a restart is not bit for bit a
        new plant: build one for that). Nothing changes if it raises (a state of the wrong
        shape, a wind that cannot be read at ``time``)."""
        if not math.isfinite(time):
            raise ValueError(f"time = {time!r} is out of range: must be finite [s]")
        positions, velocities, rest_lengths = self._checked_state(positions, velocities, rest_lengths)
        model = wind if wind is not None else self.wind
        segment = model.segment(float(time), float(time) + 1e-3, positions[-1].copy(), 0.0)
        self.wind = model
        self.time = float(time)
        self.status, self.status_time, self.status_reason = "running", None, ""
        self._last_segment = segment
        self.set_state(positions, velocities, rest_lengths)

    def sample(self) -> PlantSample:
        """The readout at the current time."""
        n = self._n
        x = self._X[n - 1].copy()
        v = self._V[n - 1].copy()
        wind = self._wind_at_kite.copy()
        pod = self._aux[4:7].copy()
        try:
            attitude = attitude_from_state(v, wind, pod)
        except ValueError:
            attitude = np.array([0.0, 0.0, 0.0, 1.0])
        return PlantSample(
            time=self.time,
            position=x,
            velocity=v,
            acceleration=self._A[n - 1].copy(),
            wind=wind,
            apparent_wind=wind - v,
            pod_vector=pod,
            attitude=attitude,
            angle_of_attack=float(self._aux[3]),
            tether_length=self.tether_length,
            ground_force=self._aux[0:3].copy(),
            node_count=n,
        )
