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

Timing: a choice may take effect ``supervisor_delay`` after the measurement it starts from;
the rollouts fly the bias in effect until then, and the choice can be computed beside the
loop (an executor; kite-controller runs one worker thread), so on hardware the answer to a
sample never waits for the 9 rollouts of 4 s. The model's commands act the law's current
dead time (``dead_time_ns``: ``dead_time``, or measured) after the stamp they answer, as in
the loop it predicts.

Cost: 9 rollouts of 4 s every 0.5 s, ~0.1-0.2 s of CPU. In-process the planning takes no
simulated time.
"""

from __future__ import annotations

import collections
import copy
import math
import time
from concurrent.futures import Executor, Future
from typing import Any, Protocol

from kite_msgs_py.measurement import MeasurementSet, ns_from_seconds

from .adaptive import AdaptiveController
from .controller import ControllerOutput

__all__ = ["CRASH_COST", "PredictionModel", "Predictor", "ModelPredictiveSupervisor", "choose_bias", "supervised"]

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
        in effect, with the wind forecast the set implies (a predictor that takes a keyword
        ``mean_wind_speed`` [m/s, along ground x at the kite] is given the measured mean wind with
        ``supervisor_mean_wind: measured``)."""


class ModelPredictiveSupervisor:
    """The adaptive law with the supervisor of the module docstring on top.

    It answers like the law (``update``, ``stale``, ``reset``, ``config``, ``reference``,
    ``steering`` ...; anything else is the law's), so the runner and the analysis see one
    controller. The law's config gives the supervisor's settings (``supervisor_*`` fields of
    :class:`.adaptive.AdaptiveControllerConfig`).

    A choice starts from the measurement set it is due at and takes effect
    ``supervisor_delay`` later, rounded up to whole samples (d samples; 0: at once). The
    rollouts fly the bias in effect over those d samples, so the choice is made for the
    instant it acts. With d > 0 the choice can be computed beside the loop: give an
    ``executor`` (one worker, e.g. ``concurrent.futures.ThreadPoolExecutor(1)``) and the
    answer to a sample never waits for planning, unless a choice takes longer than d samples,
    in which case the d-th sample waits for it (``plan_wait_s``). The choice is computed from
    a copy of the state taken when it was due, so with or without an executor the same
    measurements give the same commands.

    Parameters
    ----------
    law : AdaptiveController
        The law that flies; its bias is what the supervisor sets. It is reset here (the
        supervisor's own state starts with it).
    predictor : Predictor
        The prediction model. With an executor it is used from the worker, one choice at a
        time.
    executor : concurrent.futures.Executor, optional
        Where choices with d > 0 are computed (None: inline, at the sample they are due at).
    """

    name = "adaptive"

    def __init__(self, law: AdaptiveController, predictor: Predictor, executor: Executor | None = None) -> None:
        if not isinstance(law, AdaptiveController):
            raise ValueError(f"the supervisor needs the adaptive law, not {type(law).__name__}")
        self.law = law
        self.predictor = predictor
        self.executor = executor
        #: how long [s] the sample a choice takes effect at may wait for a worker's choice that is
        #: not ready (None: as long as it takes, so that lockstep runs stay deterministic; 0 on a
        #: wall clock, where a late choice is dropped and counted in ``late_plans``)
        self.wait_limit_s: float | None = None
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
        #: samples from the one a choice is due at to the one its bias takes effect at
        self.delay_samples = math.ceil(cfg.supervisor_delay * cfg.rate - 1e-9)
        self._start_after_ns = ns_from_seconds(cfg.supervisor_start)
        self._timeout_ns = ns_from_seconds(cfg.measurement_timeout)
        self._measure_mean_wind = cfg.supervisor_mean_wind == "measured"
        self._mean_wind_time = cfg.supervisor_mean_wind_time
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
        """Forget all state, the law's too; no bias until the next choice (one being computed
        is dropped)."""
        self.law.reset()
        self.cancel()
        self._next_plan_ns: int | None = None  # None until the first sample
        self._index: int | None = None  # the reference table point the kite is nearest to
        self._last_ns: int | None = None
        #: supervisor_mean_wind measured: the wind along ground x [m/s], averaged over the sets
        #: (None before the first, and without the option); its stamp [ns]
        self.mean_wind_speed: float | None = None
        self._mean_wind_ns: int | None = None
        #: the choice being made: (the stamp it takes effect at [ns], its Future, result or exception)
        self._pending: tuple | None = None
        #: choices made, and how many of them were a bias other than (0, 0)
        self.plans = 0
        self.biased_plans = 0
        #: the cost of each candidate at the last choice (None before)
        self.last_costs: list[float] | None = None
        #: wall time of the last 10 000 choices [s] (for the benchmark: must stay below the period to plan in real time)
        self.plan_wall_s: collections.deque[float] = collections.deque(maxlen=10_000)
        #: how long the sample a choice takes effect at waited for it [s], last 10 000 (0 when it was ready)
        self.plan_wait_s: collections.deque[float] = collections.deque(maxlen=10_000)
        self.plan_wait_max_s = 0.0  #: the longest of those waits since the reset [s]
        #: choices given up because the model could not be started or a rollout failed (the bias is kept)
        self.failed_plans = 0
        #: worker choices not ready within ``wait_limit_s`` when they were to take effect (dropped)
        self.late_plans = 0
        #: choices dropped before they were due: after a gap in the measurements, when the next
        #: one was due first (stamps closer than 1/rate), or by any other :meth:`cancel` call
        self.dropped_plans = 0

    def cancel(self) -> None:
        """Drop the choice being made, if any (a worker that has not started it never will);
        it counts in ``dropped_plans`` (of this supervisor: a rebuilt node's new one starts at 0)."""
        pending = self.__dict__.get("_pending")  # not the law's attribute of that name
        if pending is not None:
            if isinstance(pending[1], Future):
                pending[1].cancel()
            # reset() cancels before it declares the counter (and the law has none to find)
            self.dropped_plans = self.__dict__.get("dropped_plans", 0) + 1
        self._pending = None

    def stale(self, now_ns: int) -> ControllerOutput:
        return self.law.stale(now_ns)

    def update(self, m: MeasurementSet) -> ControllerOutput:
        """Put a choice into effect if it is due, start the next one if it is due, then answer
        ``m`` with the law."""
        stamp = int(m.stamp_ns)
        if self._last_ns is not None and stamp <= self._last_ns:
            return self.law.update(m)  # the law answers a stale stamp with a held command
        if self._last_ns is not None and stamp - self._last_ns > self._timeout_ns:
            self._after_acquisition(stamp)  # the law re-acquires at this set (a gap)
        self._last_ns = stamp
        # a set the law will refuse (implausible path speed, bad attitude, ...) moves nothing here:
        # no lap point from it (a spiked position had carried the index 200 points on), no choice
        # planned from it (asked first: a choice acting at once had been put into effect; a review)
        refused = self.law.refusal(m) is not None
        gamma = None if refused else _unit(m.position)
        if self._measure_mean_wind and not refused:
            self._average_wind(m, stamp)
        if gamma is not None and self._index is not None:
            self._index = self.law.reference.cross_track(self._index, gamma)[0]
        elif gamma is not None and self.law.acquisitions == 0:
            # the first set the law takes: the whole lap (after a re-acquisition, the law's own point)
            self._index = self.law.reference.table_index(gamma)
        # by the stamp, so a lost sample does not move the instant the rollouts assumed (half a
        # sample's tolerance for jittery stamps)
        if self._pending is not None and stamp >= self._pending[0] - self._dt_ns // 2:
            self._take_effect()
        if self._next_plan_ns is None:
            self._next_plan_ns = stamp + self._start_after_ns
        # (gamma is None for a set the law refuses: non-finite values among them)
        if stamp >= self._next_plan_ns - self._dt_ns // 2 and gamma is not None and self._index is not None:
            # the cadence by the schedule, half a sample's tolerance as above (from the jittered
            # stamp itself, a sample 1 ns early put every choice a sample later: 179 choices in
            # 100 s instead of 200; a review); a sample lost at the instant due re-anchors it
            late = stamp - self._next_plan_ns >= self._dt_ns // 2
            self._next_plan_ns = (stamp if late else self._next_plan_ns) + self._period_ns
            if self._pending is not None:  # not due yet (stamps closer than 1/rate): it was made for an instant now past
                self.cancel()
            self._start_choice(m)
        acquisitions = self.law.acquisitions
        out = self.law.update(m)
        if self.law.acquisitions != acquisitions and acquisitions > 0:
            # a re-acquisition the stamps did not show (a move at once, one asked for): the
            # choice made for the flight before it, or from the copy of the law before it, is void
            self._after_acquisition(stamp)
        if self._index is None and math.isfinite(out.corrected_path_length):
            # after a re-acquisition the lap point is the law's own, chosen by its heading too:
            # the nearest table point alone took the other lobe near the crossing (a review)
            self._index = self.law.reference.index_of(out.corrected_path_length)
        return out

    def _after_acquisition(self, stamp: int) -> None:
        """The law re-acquires its reference at the set stamped ``stamp`` (after a gap, the kite
        anywhere on the lap; or a move at once): its place on the lap is searched again (from
        the law's, once it has answered), the choice being made is dropped, and the next starts
        a period later, from a law that has settled on the curve (a copy of the law before the
        acquisition, which moves the curve through a kite far from it, planned towards the old
        curve; a review)."""
        self._index = None
        self.cancel()
        if self._next_plan_ns is not None:
            self._next_plan_ns = max(self._next_plan_ns, stamp + self._period_ns)

    def _average_wind(self, m: MeasurementSet, stamp: int) -> None:
        """The measured wind along ground x (ṙ + v_a: the air's velocity at the kite), into an
        exponential average over ``supervisor_mean_wind_time`` of set stamps."""
        wind = float(m.velocity[0]) + float(m.apparent_wind[0])
        if self._mean_wind_ns is None:
            self.mean_wind_speed = wind
        else:
            dt = (stamp - self._mean_wind_ns) * 1e-9
            share = -math.expm1(-dt / self._mean_wind_time)
            self.mean_wind_speed += share * (wind - self.mean_wind_speed)
        self._mean_wind_ns = stamp

    # ------------------------------------------------------------------ planning
    def _start_choice(self, m: MeasurementSet) -> None:
        law = self.law
        due_ns = int(m.stamp_ns) + self.delay_samples * self._dt_ns
        try:
            args = (_copy_law(law), self.predictor, m, self._index, self.candidates, self.delay_samples, self._steps,
                    self._dt, self._dt_ns, self.mean_wind_speed)
            if self.delay_samples > 0 and self.executor is not None:
                outcome = self.executor.submit(choose_bias, *args)
            else:
                outcome = choose_bias(*args)
        except Exception as exc:  # noqa: BLE001 - counted when the choice would have taken effect
            outcome = exc
        self._pending = (due_ns, outcome)
        if self.delay_samples == 0:
            self._take_effect()

    def _take_effect(self) -> None:
        outcome = self._pending[1]
        self._pending = None
        t0 = time.perf_counter()
        try:
            if isinstance(outcome, Exception):
                raise outcome
            if isinstance(outcome, Future):
                try:
                    outcome = outcome.result(self.wait_limit_s)
                except TimeoutError:  # the worker's choice is late (concurrent.futures.TimeoutError since 3.11)
                    outcome.cancel()
                    self.late_plans += 1
                    return
            costs, wall = outcome
        except Exception:  # noqa: BLE001 - a model that fails must not cost the answer: the law flies on
            self.failed_plans += 1
            return
        finally:
            wait = time.perf_counter() - t0
            self.plan_wait_s.append(wait)
            self.plan_wait_max_s = max(self.plan_wait_max_s, wait)
        best = min(range(len(costs)), key=costs.__getitem__)
        if not costs[0] > costs[best]:  # the law itself wins ties
            best = 0
        self.last_costs = costs
        self.plans += 1
        self.biased_plans += best != 0
        self.law.set_bias(*self.candidates[best])
        self.plan_wall_s.append(wall)


class _Flight:
    """A prediction model and the commands sent to it but not yet acting: each command acts
    ``dead_ns`` after the stamp of the sample it answers (the law's ``dead_time``; 0: at once),
    as in the loop being predicted."""

    __slots__ = ("model", "u", "queue", "dead_ns")

    def __init__(self, model: PredictionModel, u: float, queue: list[tuple[int, float]], dead_ns: int) -> None:
        self.model, self.u, self.queue, self.dead_ns = model, u, collections.deque(queue), dead_ns

    def copy(self) -> "_Flight":
        return _Flight(self.model.copy(), self.u, list(self.queue), self.dead_ns)

    def fly(self, stamp_ns: int, command: float, dt: float, dt_ns: int) -> bool:
        """Send ``command`` in answer to the sample at ``stamp_ns`` and fly to the next one,
        ``dt`` [s] = ``dt_ns`` later; False once the model has crashed or diverged."""
        queue = self.queue
        queue.append((stamp_ns + self.dead_ns, command))
        t, end = stamp_ns, stamp_ns + dt_ns
        while True:
            while queue and queue[0][0] <= t:  # a command acting at t acts over [t, ...)
                self.u = queue.popleft()[1]
            if not queue or queue[0][0] >= end:
                return self.model.advance(self.u, dt if t == stamp_ns else (end - t) * 1e-9)
            if not self.model.advance(self.u, (queue[0][0] - t) * 1e-9):
                return False
            t = queue[0][0]


def choose_bias(law: AdaptiveController, predictor: Predictor, m: MeasurementSet, index: int | None,
                candidates: list[tuple[float, float]], delay_samples: int, steps: int, dt: float,
                dt_ns: int, mean_wind_speed: float | None = None) -> tuple[list[float], float]:
    """The cost of each candidate bias: Σ cross-track distance of the ``steps`` predicted
    samples after it takes effect, ``delay_samples`` after ``m``, with the law flying its
    present bias until then (a crash costs :data:`CRASH_COST` per sample lost). The model's
    commands act the law's ``dead_time`` after the stamp they answer, those already sent
    included. ``law`` is a copy the caller no longer uses; it is flown. ``mean_wind_speed``: the
    measured mean wind for the model [m/s, along ground x at the kite] (None: the model's own).
    Returns (costs, wall time [s])."""
    t0 = time.perf_counter()
    ref = law.reference
    stamp = int(m.stamp_ns)
    u, queue = law.commands_in_flight(stamp)
    model = (predictor.start(m, u) if mean_wind_speed is None
             else predictor.start(m, u, mean_wind_speed=mean_wind_speed))
    flight = _Flight(model, u, queue, law.dead_time_ns)
    sample = m
    for i in range(delay_samples):  # common to every candidate: flown once
        reached = _next_sample(flight, stamp, law.update(sample).steering, dt, dt_ns)
        if reached is None:  # before any candidate acts: nothing to choose between, the model failed
            # (it had tied every candidate at the crash cost, so the bias went back to none,
            # counted as a choice; a review)
            raise RuntimeError(f"the prediction model crashed or diverged within the {delay_samples} sample(s) "
                               "before the choice takes effect")
        stamp += dt_ns
        sample, gamma = reached
        index = ref.cross_track(index, gamma)[0]
    costs = [_rollout(law, flight, sample, index, bias, steps, dt, dt_ns) for bias in candidates]
    if all(c >= CRASH_COST * steps for c in costs):  # every candidate lost at its first step: the model failed
        # (the tie had gone to the law, the bias reset and counted as a choice; a review)
        raise RuntimeError("the prediction model crashed or diverged at the first step of every candidate")
    return costs, time.perf_counter() - t0


def _rollout(law: AdaptiveController, start: _Flight, m: MeasurementSet, index: int | None,
             bias: tuple[float, float], steps: int, dt: float, dt_ns: int) -> float:
    """Σ cross-track distance of a copy of ``law`` flying with ``bias`` on a copy of the
    flight, from the sample ``m`` it is at."""
    twin = _copy_law(law)
    twin.set_bias(*bias)
    flight = start.copy()
    ref = law.reference
    stamp = int(m.stamp_ns)
    u = twin.update(m).steering
    cost = 0.0
    for i in range(steps):
        reached = _next_sample(flight, stamp, u, dt, dt_ns)
        if reached is None:
            return cost + CRASH_COST * (steps - i)
        stamp += dt_ns
        sample, gamma = reached
        index, distance = ref.cross_track(index, gamma)
        cost += distance
        u = twin.update(sample).steering
    return cost


def _copy_law(law: AdaptiveController) -> AdaptiveController:
    """A copy of the law's state; the reference tables and the basis are read-only, so shared.
    A reference move under way is not continued in the copy: its curve stays where it is for
    the rollout (at the default 0.01 rad/s it is 0.04 rad off the moving curve at the end of a
    4 s horizon), and an acquisition in the copy does not move it either: moving it would cost
    up to ~2 ms a sample."""
    twin = copy.deepcopy(law, {id(law.reference): law.reference, id(law.spline): law.spline})
    twin.freeze_reference()
    return twin


def _next_sample(flight: _Flight, stamp_ns: int, command: float, dt: float,
                 dt_ns: int) -> tuple[MeasurementSet, tuple[float, float, float]] | None:
    """Answer the sample at ``stamp_ns`` with ``command`` and fly to the next: that sample and
    its direction γ, or None once the model has crashed or its position is zero or not finite."""
    if not flight.fly(stamp_ns, command, dt, dt_ns):
        return None
    sample = flight.model.measurement(stamp_ns + dt_ns)
    gamma = _unit(sample.position)
    return None if gamma is None else (sample, gamma)


def _unit(r) -> tuple[float, float, float] | None:
    x, y, z = (float(c) for c in r)
    n = math.sqrt(x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        return None
    return x / n, y / n, z / n
