"""The prediction model of the model-predictive supervisor (``kite_controller.supervisor``):
the thesis' point-mass plant of chapter 3, started from one measurement set.

What the controller measures is the kite: r, ṙ and its attitude. The tether's state is not
measured, so the model assumes it straight from the ground attachment to the kite, each node
moving with the velocity of a rigid rotation about the attachment (the shape the plant itself
starts from), and the control pod one element below the kite opposite the body z axis (the
body frame's z points away from the pod, docs/interface.md). The unstretched length is the
configured tether length: the model does not reel. The wind is the mean wind plus the gust
measured now — the measured wind ṙ + (v_w − ṙ) less the mean — decaying at the turbulence's
correlation rate (:class:`kite_sim.wind.DecayingGust`, the Ornstein–Uhlenbeck conditional
mean): the best forecast a causal controller can have, never the future wind.

The plant model is the simulator's own (same parameters), so a run with the supervisor is a
nominal-model experiment: the model is exact, its state and wind are estimates.
"""

from __future__ import annotations

import copy

import numpy as np

from kite_msgs_py.config import ConfigError, load_yaml
from kite_msgs_py.frames import matrix_from_quaternion
from kite_msgs_py.measurement import MeasurementSet
from kite_sim.config import PlantConfig
from kite_sim.plant import KitePlant
from kite_sim.wind import DecayingGust, MeanWind, WindConfig

__all__ = ["PlantModel", "PlantPredictor", "load_model", "supervise"]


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
        n = self._template.node_count
        self._fractions = (np.arange(n) + 1.0) / n
        self._rest = self._template.rest_lengths

    def start(self, measurement: MeasurementSet) -> PlantModel:
        """The model at the measured kite state; raises ValueError if that state is not finite."""
        m = measurement
        if not m.is_finite():
            raise ValueError("measurement set is not finite: no model")
        t = m.stamp_ns * 1e-9
        r = np.asarray(m.position, dtype=float)
        v = np.asarray(m.velocity, dtype=float)
        f = self._fractions
        X = f[:, None] * r[None, :]
        V = f[:, None] * v[None, :]
        n = len(f)
        if self._chain and n >= 2:
            body_z = matrix_from_quaternion(np.asarray(m.attitude, dtype=float))[:, 2]
            X[n - 2] = r - (np.linalg.norm(r) / n) * body_z
        mean = self._mean.segment(t, t + 1e-3).at(r, t)
        gust = np.asarray(m.apparent_wind, dtype=float) + v - mean
        plant = copy.deepcopy(self._template)
        plant.restart(t, X, V, self._rest, wind=DecayingGust(self.wind_config, gust, t, self.gust_rate))
        return PlantModel(plant)


def load_model(path: str) -> tuple[PlantConfig, WindConfig]:
    """The prediction model of a YAML file: its ``plant`` and ``wind`` sections (a run's
    ``config.yaml`` will do; other sections are not read). ConfigError, one line, if the file
    cannot be read or a section is invalid."""
    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"supervisor_model {str(path)!r} is not a mapping with plant and wind sections")
    return PlantConfig.from_dict(data.get("plant")), WindConfig.from_dict(data.get("wind"))


def supervise(law, plant: PlantConfig, wind: WindConfig):
    """``law`` (the adaptive law) under the model-predictive supervisor, its model ``plant`` in
    the mean ``wind`` (``kite_controller.supervisor``; the law's config gives the settings)."""
    from kite_controller.supervisor import ModelPredictiveSupervisor

    return ModelPredictiveSupervisor(law, PlantPredictor(plant, wind, law.config.supervisor_gust_rate))
