"""A model-predictive supervisor over the adaptive law (docs/controller.md, deviation 17).

The law (4.10) answers every sample; the supervisor only moves its target. Every
``supervisor_period`` it flies the law itself — a copy of the running controller, estimator
and all — on a prediction model of the kite for ``supervisor_horizon`` seconds, once for each
candidate bias of the tracking error

    e = P(θ − θ_t − δ − b_θ) + I(μ − b_μ),   b_θ ∈ {−B_θ, 0, B_θ},  b_μ ∈ {−B_μ, 0, B_μ},

and keeps, until the next choice, the bias whose rollout stays closest to the reference (the
sum of the cross-track distances of the predicted 10 Hz samples; a predicted crash costs more
than any distance). The law with no bias is always a candidate and wins ties, so the
supervisor departs from it only where the model shows a bias doing better.

Why: within the thesis' steering limit the figure eight is infeasible where the kite turns
upward against gravity, and in turbulence the law collects most of its error there, at the
limit. The preview (deviation 15) starts those turns early from a one-line model of gravity;
the supervisor asks a full model what to do, including the gust measured now (the apparent
wind plus the velocity, less the mean wind) decaying at the turbulence's correlation rate.
It is causal: it uses the measurements and the model, never the future wind.

The model is a :class:`Predictor` (a protocol; ``kite_sim.predictor.PlantPredictor`` builds
the point-mass plant of chapter 3 from one measurement set), so this module stays free of
the simulator. Nothing here imports rclpy.

Cost: 9 rollouts of 4 s every 0.5 s. In-process the planning takes no simulated time; a
real-time deployment must plan beside the control loop (see docs/controller.md).
"""

from __future__ import annotations

import collections
import copy
import math
import time
from typing import Any, Protocol

from kite_msgs_py.measurement import MeasurementSet, ns_from_seconds

from .adaptive import AdaptiveController
from .controller import ControllerOutput

__all__ = ["CRASH_COST", "PredictionModel", "Predictor", "ModelPredictiveSupervisor", "supervised"]

#: Cost of every predicted sample a rollout loses to a crash: above any distance on the unit
#: sphere (≤ 2), so a later crash is always the better rollout.
CRASH_COST = 10.0


def supervised(config) -> bool:
    """Whether a law's config asks for the supervisor (``supervisor`` ≠ 'none'; the PI law's
    config has no such field): the one test the runner and the ROS node both make."""
    return getattr(config, "supervisor", "none") != "none"


class PredictionModel(Protocol):
    """One predicted flight, started at a measurement set."""

    def copy(self) -> "PredictionModel":
        """An independent copy at the same state."""

    def advance(self, steering: float, dt: float) -> bool:
        """Fly ``dt`` seconds with the steering input ``steering`` [rad] held; False once the
        model has crashed or diverged."""

    def measurement(self, stamp_ns: int) -> MeasurementSet:
        """What ideal sensors would read now, stamped ``stamp_ns``."""


class Predictor(Protocol):
    """Builds prediction models from measurements."""

    def start(self, measurement: MeasurementSet, steering: float) -> PredictionModel:
        """A model at the state the measurement set shows, flying the command ``steering`` [rad]
        in effect, with the wind forecast the set implies."""


class ModelPredictiveSupervisor:
    """The adaptive law with the supervisor of the module docstring on top.

    It answers like the law (``update``, ``stale``, ``reset``, ``config``, ``reference``,
    ``steering`` ...; anything else is the law's), so the runner and the analysis see one
    controller. The law's config gives the supervisor's settings (``supervisor_*`` fields of
    :class:`.adaptive.AdaptiveControllerConfig`).

    Parameters
    ----------
    law : AdaptiveController
        The law that flies; its bias is what the supervisor sets. It is reset here (the
        supervisor's own state starts with it).
    predictor : Predictor
        The prediction model.
    """

    name = "adaptive"

    def __init__(self, law: AdaptiveController, predictor: Predictor) -> None:
        if not isinstance(law, AdaptiveController):
            raise ValueError(f"the supervisor needs the adaptive law, not {type(law).__name__}")
        self.law = law
        self.predictor = predictor
        cfg = law.config
        bt, bm = cfg.supervisor_turn_bias, cfg.supervisor_lateral_bias
        #: the candidate (turning-angle [rad], lateral [-]) biases, the law itself first
        self.candidates = [(0.0, 0.0)] + [(t, m) for t in (-bt, 0.0, bt) for m in (-bm, 0.0, bm)
                                          if (t, m) != (0.0, 0.0)]
        if bt == 0.0 or bm == 0.0:  # no duplicate rollouts of the same bias
            self.candidates = list(dict.fromkeys(self.candidates))
        self._period_ns = ns_from_seconds(cfg.supervisor_period)
        self._dt = 1.0 / cfg.rate
        self._dt_ns = ns_from_seconds(self._dt)
        self._steps = max(1, round(cfg.supervisor_horizon / self._dt))
        self._start_after_ns = ns_from_seconds(cfg.supervisor_start)
        self._timeout_ns = ns_from_seconds(cfg.measurement_timeout)
        self.reset()

    # ------------------------------------------------------------------ the law's face
    @property
    def config(self):
        return self.law.config

    @property
    def reference(self):
        return self.law.reference

    @property
    def steering(self) -> float:
        return self.law.steering

    def __getattr__(self, name: str) -> Any:  # everything else is the law's
        if name == "law":  # not set yet (copy/unpickle): do not recurse
            raise AttributeError(name)
        return getattr(self.law, name)

    def reset(self) -> None:
        """Forget all state, the law's too; no bias until the next choice."""
        self.law.reset()
        self._next_plan_ns: int | None = None  # None until the first sample
        self._index: int | None = None  # the reference table point the kite is nearest to
        self._last_ns: int | None = None
        #: choices made, and how many of them were a bias other than (0, 0)
        self.plans = 0
        self.biased_plans = 0
        #: the cost of each candidate at the last choice (None before)
        self.last_costs: list[float] | None = None
        #: wall time of the last 10 000 choices [s] (for the benchmark: must stay below the period to plan in real time)
        self.plan_wall_s: collections.deque[float] = collections.deque(maxlen=10_000)
        #: choices given up because the model could not be started or a rollout failed (the bias is kept)
        self.failed_plans = 0

    def stale(self, now_ns: int) -> ControllerOutput:
        return self.law.stale(now_ns)

    def update(self, m: MeasurementSet) -> ControllerOutput:
        """Re-choose the bias if one is due, then answer ``m`` with the law."""
        stamp = int(m.stamp_ns)
        if self._last_ns is not None and stamp <= self._last_ns:
            return self.law.update(m)  # the law answers a stale stamp with a held command
        if self._last_ns is not None and stamp - self._last_ns > self._timeout_ns:
            self._index = None  # after a gap the kite may be anywhere on the lap: search it all again
        self._last_ns = stamp
        gamma = _unit(m.position)
        if gamma is not None:
            ref = self.law.reference
            self._index = (ref.table_index(gamma) if self._index is None
                           else ref.cross_track(self._index, gamma)[0])
        if self._next_plan_ns is None:
            self._next_plan_ns = stamp + self._start_after_ns
        if stamp >= self._next_plan_ns and gamma is not None and m.is_finite():
            self._next_plan_ns = stamp + self._period_ns
            self._choose(m)
        return self.law.update(m)

    # ------------------------------------------------------------------ planning
    def _choose(self, m: MeasurementSet) -> None:
        t0 = time.perf_counter()
        try:
            start = self.predictor.start(m, self.law.steering)
            costs = [self._rollout(start, m, bias) for bias in self.candidates]
        except Exception:  # noqa: BLE001 - a model that fails must not cost the answer: the law flies on
            self.failed_plans += 1
            return
        best = min(range(len(costs)), key=costs.__getitem__)
        if not costs[0] > costs[best]:  # the law itself wins ties
            best = 0
        self.last_costs = costs
        self.plans += 1
        self.biased_plans += best != 0
        self.law.set_bias(*self.candidates[best])
        self.plan_wall_s.append(time.perf_counter() - t0)

    def _rollout(self, start: PredictionModel, m: MeasurementSet, bias: tuple[float, float]) -> float:
        """Σ cross-track distance of the law flying with ``bias`` on a copy of the model."""
        law = self.law
        # the reference tables and the basis are read-only: share them, copy the state
        twin = copy.deepcopy(law, {id(law.reference): law.reference, id(law.spline): law.spline})
        twin.set_bias(*bias)
        model = start.copy()
        ref = law.reference
        index = self._index
        u = twin.update(m).steering
        stamp = int(m.stamp_ns)
        cost = 0.0
        for i in range(self._steps):
            if not model.advance(u, self._dt):
                return cost + CRASH_COST * (self._steps - i)
            stamp += self._dt_ns
            sample = model.measurement(stamp)
            gamma = _unit(sample.position)
            if gamma is None:
                return cost + CRASH_COST * (self._steps - i)
            index, distance = ref.cross_track(index, gamma)
            cost += distance
            u = twin.update(sample).steering
        return cost


def _unit(r) -> tuple[float, float, float] | None:
    x, y, z = (float(c) for c in r)
    n = math.sqrt(x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        return None
    return x / n, y / n, z / n
