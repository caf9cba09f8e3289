"""The prediction model of the model-predictive supervisor (``kite_controller.supervisor``):
the thesis' point-mass plant of chapter 3, started from one measurement set.

What the controller measures is the kite: r, ṙ, r̈ and its attitude. The tether's state is
not measured, so the model assumes it straight from the ground attachment to the control pod,
each node moving at its fraction of the pod's velocity; the pod moves with the kite as one
rigid body and hangs one element below it in the plane of the body x and z axes (body z points away
from the pod, docs/interface.md), leaning along the airflow by the angle, and with the
stretch, that reproduce the measured acceleration of the kite (the attitude does not show the
lean, which sets the angle of attack). The unstretched length is the configured tether length:
the model does not reel. The wind is the mean wind plus the gust
measured now — the measured wind ṙ + (v_w − ṙ) less the mean — decaying at the turbulence's
correlation rate (:class:`kite_sim.wind.DecayingGust`, the Ornstein–Uhlenbeck conditional
mean): the best forecast a causal controller can have, never the future wind.

The plant model is the simulator's own (same parameters), so a run with the supervisor is a
nominal-model experiment: the model is exact, its state and wind are estimates.
"""

from __future__ import annotations

import copy
import functools
import math
import os

import numpy as np

from kite_msgs_py.config import ConfigError, load_yaml
from kite_msgs_py.frames import matrix_from_quaternion
from kite_msgs_py.measurement import MeasurementSet
from kite_sim.config import PlantConfig
from kite_sim.plant import KitePlant
from kite_sim.wind import DecayingGust, MeanWind, WindConfig

__all__ = ["PlantModel", "PlantPredictor", "load_model", "supervise"]

#: the pod's lean β along the airflow searched [rad]: α = asin|sin β| + θ_p up to ~0.6 rad,
#: past the lift curve's stall
BETA_RANGE = 0.6
#: the pod element's trial stretch for its secant step [m], the strain it starts from, and the
#: largest strain it may be given (2 %: 18 kN, four times the tension of crosswind flight)
STRETCH_STEP = 1e-3
STRETCH_START = 1e-3
STRETCH_MAX = 0.02
#: the largest relative difference between the kite's measured distance from the anchor and the
#: model's tether length at which the model is started (at σ = 1.2 the simulated kite flies at
#: 0.998-1.010 of its 300 m; a line reeled on the drum, or a model file of another length,
#: had been flown as a strain of kilonewtons, or slack, and counted as a good choice; a review)
LENGTH_TOLERANCE = 0.03


class PlantModel:
    """One predicted flight (``kite_controller.supervisor.PredictionModel``)."""

    def __init__(self, plant: KitePlant) -> None:
        self.plant = plant

    def copy(self) -> "PlantModel":
        return PlantModel(copy.deepcopy(self.plant))

    def advance(self, steering: float, dt: float) -> bool:
        self.plant.set_controls(steering=steering)
        return self.plant.step(dt) == "running"

    def measurement(self, stamp_ns: int) -> MeasurementSet:
        s = self.plant.sample()
        return MeasurementSet(stamp_ns=int(stamp_ns), position=s.position, velocity=s.velocity,
                              acceleration=s.acceleration, apparent_wind=s.apparent_wind, attitude=s.attitude)


class PlantPredictor:
    """Builds :class:`PlantModel` s from measurement sets (``kite_controller.supervisor.Predictor``).

    Parameters
    ----------
    plant : PlantConfig
        The model's kite and tether (the simulated plant's, for a nominal-model run).
    wind : WindConfig
        The mean wind the gust is measured against [m/s].
    gust_rate : float
        Decay rate of the measured gust in the forecast [1/s] (δ of the simplified Dryden
        model; 0 holds the gust).
    """

    def __init__(self, plant: PlantConfig, wind: WindConfig, gust_rate: float) -> None:
        self.plant_config, self.wind_config, self.gust_rate = plant, wind, float(gust_rate)
        self._mean = MeanWind(wind)
        self._template = KitePlant(plant, self._mean)  # compiled once; copied for every start
        self._chain = plant.tether.model == "chain"
        self._rest = self._template.rest_lengths

    def start(self, measurement: MeasurementSet, steering: float = 0.0,
              mean_wind_speed: float | None = None) -> PlantModel:
        """The model at the measured kite state, flying ``steering`` [rad] (the command in
        effect); raises ValueError if that state is not finite. ``mean_wind_speed`` [m/s]: the
        mean wind along ground x at the kite as measured (``supervisor_mean_wind: measured``):
        the model's mean wind is scaled to it, its profile kept, and the gust measured against
        it (None: the model's own mean wind).

        Chain tether: the pod hangs one element below the kite, in the plane of the measured
        body x and z axes, at the angle β to −z and the stretch that make the model's kite
        acceleration closest to the measured one. β is what the attitude does not show: the
        pod's lean along the airflow sets the angle of attack, α = asin|sin β| + θ_p, and with
        it the lift; the stretch (from 0.1 % to at most 2 %) sets the element's tension. The pod
        moves with the kite as one rigid body; the tether below it is straight from the anchor,
        its nodes moving with uniform strain rate (each at its fraction of the pod's velocity).
        """
        m = measurement
        if not m.is_finite():
            raise ValueError("measurement set is not finite: no model")
        # the model's own clock starts at 0: a wall-clock stamp (~1.8e9 s since 1970) leaves a
        # float64 time a resolution of 2.4e-7 s, coarser than the integrator's smallest step
        # (1e-8 s), and a model whose step had shrunk made no progress: one plan of
        # kite-controller on the wall clock ran on for the rest of a flight, every later choice
        # late (found by kite-fly --realtime --wall-clock). The mean wind is steady and the gust
        # model decays from the measurement, so nothing else reads the absolute time.
        t = 0.0
        r = np.asarray(m.position, dtype=float)
        v = np.asarray(m.velocity, dtype=float)
        rr = float(np.dot(r, r))
        if not rr > 0.0:
            raise ValueError("kite at the anchor: no model")
        line = float(np.sum(self._rest))
        if abs(math.sqrt(rr) / line - 1.0) > LENGTH_TOLERANCE:
            raise ValueError(f"the kite is {math.sqrt(rr):.1f} m from the anchor and the model's tether {line:.1f} m "
                             f"long, more than {LENGTH_TOLERANCE:.0%} apart: no model (a line reeled, or "
                             "supervisor_model's tether length)")
        n = self._template.node_count
        config, mean_wind = self.wind_config, self._mean
        if mean_wind_speed is not None:
            config, mean_wind = self._mean_wind_at(r, float(mean_wind_speed))
        mean = mean_wind.segment(t, t + 1e-3).at(r, t)
        gust = np.asarray(m.apparent_wind, dtype=float) + v - mean
        plant = copy.deepcopy(self._template)
        plant.set_controls(steering=steering)
        wind = DecayingGust(config, gust, t, self.gust_rate)
        if not (self._chain and n >= 2):  # the kite is the only node: its state is the measurement
            plant.restart(t, r[None, :], v[None, :], self._rest, wind=wind)
            return PlantModel(plant)
        body = matrix_from_quaternion(np.asarray(m.attitude, dtype=float))
        omega = np.cross(r, v) / rr
        rest = float(self._rest[-1])
        # the secant step starts taut: a slack start (the kite nearer than the rest length) would
        # leave the acceleration blind to the length
        pod_element = rest * max(math.sqrt(rr) / float(np.sum(self._rest)), 1.0 + STRETCH_START)
        below = (np.arange(n - 1) + 1.0) / (n - 1)
        measured = np.asarray(m.acceleration, dtype=float)
        X = np.empty((n, 3))
        V = np.empty((n, 3))

        def miss_at(direction: np.ndarray, length: float) -> np.ndarray:
            pod = r + length * direction
            X[: n - 1] = below[:, None] * pod[None, :]
            X[n - 1] = r
            # the pod moves with the kite as one rigid body (its element neither stretching nor
            # damping), the line below with uniform strain rate from the anchor
            V[: n - 1] = below[:, None] * (v + np.cross(omega, pod - r))[None, :]
            V[n - 1] = v
            plant.restart(t, X, V, self._rest, wind=wind)
            return plant.sample().acceleration - measured

        def place(beta: float) -> float:
            # the pod element is stiff (k0/l0 ≈ 73 kN/m): a centimetre of stretch is ~50 m/s² on
            # the kite, so its length is fitted too, by one secant step (the kite's acceleration
            # is linear in it, through the element's tension)
            direction = -math.cos(beta) * body[:, 2] - math.sin(beta) * body[:, 0]
            m0 = miss_at(direction, pod_element)
            slope = (miss_at(direction, pod_element + STRETCH_STEP) - m0) / STRETCH_STEP
            ss = float(np.dot(slope, slope))
            length = pod_element
            if ss > 1.0:  # taut (≈ 5600 m/s² per m when it is): else the length does not matter
                length = min(rest * (1.0 + STRETCH_MAX), max(rest, pod_element - float(np.dot(m0, slope)) / ss))
            miss = miss_at(direction, length)
            return float(np.dot(miss, miss))

        # coarse grid, then golden-section refinement around its best point
        grid = np.linspace(-BETA_RANGE, BETA_RANGE, 13)
        misses = [place(b) for b in grid]
        k = int(np.argmin(misses))
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
        g = (math.sqrt(5.0) - 1.0) / 2.0
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        fa, fb = place(a), place(b)
        for _ in range(10):
            if fa < fb:
                hi, b, fb = b, a, fa
                a = hi - g * (hi - lo)
                fa = place(a)
            else:
                lo, a, fa = a, b, fb
                b = lo + g * (hi - lo)
                fb = place(b)
        place(0.5 * (lo + hi))
        return PlantModel(plant)

    def _mean_wind_at(self, r: np.ndarray, speed: float) -> tuple[WindConfig, MeanWind]:
        """The model's wind config and mean wind with its speed scaled so that the mean wind at
        ``r`` along x is ``speed`` [m/s] (within the config's range; the profile's shape kept)."""
        unit = MeanWind(self.wind_config.replace(speed=1.0)).segment(0.0, 1e-3).at(r, 0.0)[0]
        ref = min(max(speed / unit, 0.0), 60.0) if unit > 0.0 else self.wind_config.speed
        config = self.wind_config.replace(speed=ref)
        return config, MeanWind(config)


def load_model(path: str) -> tuple[PlantConfig, WindConfig]:
    """The prediction model of a YAML file: its ``plant`` and ``wind`` sections, both required
    (a run's ``config.yaml`` will do; other sections are not read). ConfigError, one line, if
    the file cannot be read, a section is missing or not a mapping, or a value is invalid.

    A file read before and unchanged since (same path, modification time and size) is not
    read again: ``SimulationConfig.check`` validates it at every construction of a supervised
    configuration and ``make_controller`` builds from it (the configs are frozen, so sharing
    them is safe)."""
    try:
        st = os.stat(path)
    except OSError:
        return _read_model(path)  # the one-line error of a file that cannot be read
    return _read_model_once((os.path.realpath(path), st.st_mtime_ns, st.st_size), path)


@functools.lru_cache(maxsize=16)
def _read_model_once(identity: tuple[str, int, int], path: str) -> tuple[PlantConfig, WindConfig]:
    return _read_model(path)


def _read_model(path: str) -> tuple[PlantConfig, WindConfig]:
    try:
        data = load_yaml(path)
    except ConfigError as exc:  # "config file ... does not exist" would not say which setting named it
        raise ConfigError(f"supervisor_model {str(path)!r} cannot be used: {exc}") from None
    for section in ("plant", "wind"):  # load_yaml gives a mapping; each section must be one too
        if not isinstance(data.get(section), dict):
            raise ConfigError(f"supervisor_model {str(path)!r} has no {section} section: the file must map plant and "
                              f"wind to their settings (a run's config.yaml will do)")
    try:
        return PlantConfig.from_dict(data["plant"]), WindConfig.from_dict(data["wind"])
    except ConfigError as exc:  # a value of the model, not of the run: say which file holds it
        raise ConfigError(f"supervisor_model {str(path)!r}: {exc}") from None


def supervise(law, plant: PlantConfig, wind: WindConfig, executor=None):
    """``law`` (the adaptive law) under the model-predictive supervisor, its model ``plant`` in
    the mean ``wind`` (``kite_controller.supervisor``; the law's config gives the settings),
    its choices computed on ``executor`` when they take effect later (None: inline)."""
    from kite_controller.supervisor import ModelPredictiveSupervisor

    return ModelPredictiveSupervisor(law, PlantPredictor(plant, wind, law.config.supervisor_gust_rate), executor)
