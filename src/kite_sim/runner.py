"""The in-process closed loop: plant + wind + sensors + controller in sim-time lockstep, no ROS.

One run is fully described by a :class:`SimulationConfig` (YAML sections ``simulation``,
``plant``, ``wind``, ``turbulence``, ``sensors``, ``controller``, and ``bridge`` when
kite-actuator-bridge is in the loop) and is deterministic: the same config and seed give the
same numbers and the same bag.

With ``simulation.fallback`` or ``simulation.link_outage`` the commands reach the plant through
kite-actuator-bridge's :class:`~kite_msgs_py.actuator.SteeringBridge` (on sim time, ticked at
every instant), as on a kite whose computer runs the bridge: the ground controller's commands
after their ``actuation_latency``, a fallback controller's (in hot standby on every set, on the
kite: no link, no latency) at once, and with neither live its fail-safe. A link outage keeps
the sets released within it from the ground controller and its commands sent within it from
the kite.

Event order
-----------
Time is kept in integer nanoseconds. Samples are taken on the sensor grid t_k = k/rate;
each measurement set is released ``sensors.latency`` (+ its ``latency_jitter``) after its stamp, answered by the
controller at once, and its command reaches the plant ``actuation_latency`` later. The
plant integrates between consecutive events with its inputs held. At one instant the order
is: set the winch's reel speed (:class:`Winch`), apply due commands, take the sample (a
tension winch sets its speed from the sample's ground force), release due sets to the controller, apply commands
that are due at once (zero actuation latency). The ROS stack (``kite-fly --transport ros``)
follows the same schedule, which :class:`LockstepSchedule` encodes for both.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time
from fractions import Fraction
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from kite_msgs_py import cdr, topics  # (cdr: the bags' encoders, no ROS needed)
from kite_msgs_py.actuator import ActuatorBridgeConfig, SteeringBridge
from kite_msgs_py.config import SEED_MAX, Config, ConfigError, load_yaml, param
from kite_msgs_py.frames import quaternion_is_unit
from kite_msgs_py.measurement import MeasurementSet, ns_from_seconds
from kite_msgs_py.watchdog import LockstepWatchdog, watchdog_reach_s
from kite_sim.config import LINK_LOST, InitialStateConfig, PlantConfig, link_loses, parse_link_outage
from kite_sim.plant import CONTROL_LIMITS, KitePlant
from kite_sim.sensors import SensorConfig, SensorSuite
from kite_sim.turbulence import TurbulenceConfig, make_wind, reported_intensity
from kite_sim.wind import WindConfig

__all__ = [
    "RunSettings",
    "SimulationConfig",
    "LockstepSchedule",
    "WinchSchedule",
    "Winch",
    "sim_truth_values",
    "CycleCounter",
    "RunRecord",
    "ClosedLoop",
    "run_simulation",
    "load_simulation_config",
]


@dataclasses.dataclass(frozen=True)
class RunSettings(Config):
    """Run-level settings (YAML section ``simulation``)."""

    section = "simulation"
    duration: float = param(60.0, ge=1e-9, le=1e6, unit="s", doc="simulated time")
    controller: str = param("adaptive", choices=("adaptive", "pi", "none"), doc="steering law (none: open loop)")
    actuation_latency: float = param(0.0, ge=0.0, le=10.0, unit="s", doc="delay from command to actuator")
    reel_speed: float = param(0.0, ge=-20.0, le=20.0, unit="m/s", doc="winch reel speed, reel-out positive")
    reel_start: float = param(0.0, ge=0.0, le=1e6, unit="s", doc="time at which the winch starts reeling")
    reel_ramp: float = param(0.0, ge=0.0, le=1e4, unit="s",
                             doc="the winch reaches reel_speed in reel_ramp × rate equal steps at the sample "
                                 "instants, the first at reel_start (full speed one sample before reel_start + "
                                 "reel_ramp; 0: a step, as an ideal winch)")
    winch: str = param("speed", choices=("speed", "tension", "pumping"),
                       doc="speed: the winch runs at reel_speed (from reel_start, over reel_ramp); tension: from "
                           "reel_start it pays out at reel_speed × clip((F − winch_force_low)/(winch_force_high − "
                           "winch_force_low), 0, 1) of the ground tether force F at each sample (thesis §6.2: a "
                           "winch targeting a line force), at most winch_max_acceleration; pumping: from reel_start "
                           "a pumping cycle (thesis §6.2, the third open problem): reel-out as tension up to "
                           "pumping_length_high, then depowered to pumping_power_in and reel-in at "
                           "pumping_reel_in_speed down to pumping_length_low, and again")
    winch_force_low: float = param(2000.0, ge=0.0, le=1e6, unit="N", doc="tension winch: no reel-out below this force")
    winch_force_high: float = param(3000.0, ge=0.0, le=1e6, unit="N",
                                    doc="tension winch: the full reel_speed from this force on")
    winch_max_acceleration: float = param(2.0, gt=0.0, le=100.0, unit="m/s^2",
                                          doc="tension winch: largest change of the reel speed per second")
    pumping_length_low: float = param(300.0, gt=0.0, le=1e5, unit="m",
                                      doc="pumping winch: reel-in ends and reel-out starts at this tether length")
    pumping_length_high: float = param(400.0, gt=0.0, le=1e5, unit="m",
                                       doc="pumping winch: reel-out ends and reel-in starts at this tether length")
    pumping_reel_in_speed: float = param(2.0, gt=0.0, le=20.0, unit="m/s",
                                         doc="pumping winch: reel-in speed, reached as the kite is depowered")
    pumping_power_in: float = param(-0.2, ge=-0.5, le=0.5, unit="rad",
                                    doc="pumping winch: power setting θ_p while reeling in (reel-out flies the "
                                        "plant's, or the operator's, power setting)")
    pumping_power_rate: float = param(0.1, gt=0.0, le=10.0, unit="rad/s",
                                      doc="pumping winch: largest change of the power setting per second")
    pumping_min_airspeed: float = param(0.0, ge=0.0, le=100.0, unit="m/s",
                                        doc="pumping winch: while reeling in, power the kite up again when its "
                                            "airspeed at a sample falls below this, reeling in on at "
                                            "pumping_reel_in_speed, until it is pumping_airspeed_margin above "
                                            "(0: never)")
    pumping_airspeed_margin: float = param(2.0, ge=0.0, le=100.0, unit="m/s",
                                           doc="pumping winch: a recovery for pumping_min_airspeed ends once the "
                                               "airspeed is this much above it")
    seed: int = param(0, ge=0, le=SEED_MAX, doc="seeds turbulence (seed) and sensor noise (runner.sensor_seed(seed))")
    cycles: float = param(0.0, ge=0.0, doc="stop after this many figure eights past settling (0: run `duration`)")
    initial_speed: float = param(20.0, ge=0.0, le=100.0, unit="m/s",
                                 doc="closed loop: the kite starts on the reference at this speed and heading")
    fallback: str = param("none", choices=("none", "adaptive", "pi"),
                          doc="a fallback controller on the kite's computer (kite-controller --role fallback) in "
                              "hot standby on every set, whose commands kite-actuator-bridge flies while the "
                              "ground controller's are silent; it puts the bridge in the loop (section bridge); "
                              "none: no fallback")
    link_outage: str = param("", doc="'START:END' [s of sim time]: the link between the ground controller and the "
                                     "kite is lost from START to END (the sets released then do not reach the "
                                     "controller, its commands sent then do not reach the kite); it puts "
                                     "kite-actuator-bridge in the loop (its fallback, or its fail-safe); '': none")
    link_lost: str = param("both", choices=LINK_LOST,
                           doc="what link_outage loses: both ways; data, the kite's sets to the ground controller "
                               "only (its commands, its watchdog's among them, still reach the kite); commands, its "
                               "commands to the kite only")

    @property
    def link_outage_ns(self) -> tuple[int, int] | None:
        """(start, end) of ``link_outage`` [ns of sim time], None for none."""
        return parse_link_outage(self.link_outage)

    def check(self) -> None:
        self.link_outage_ns  # (one line when malformed)
        if self.winch != "speed" and self.reel_ramp > 0.0:
            raise ConfigError(f"simulation.reel_ramp = {self.reel_ramp!r} is out of range for simulation.winch = "
                              f"{self.winch!r}: must be 0 (this winch ramps at winch_max_acceleration) [s]")
        if self.winch != "speed" and not self.winch_force_high > self.winch_force_low:
            raise ConfigError(f"simulation.winch_force_high = {self.winch_force_high!r} is out of range: must be > "
                              f"winch_force_low = {self.winch_force_low!r} [N]")
        if self.winch == "pumping" and not self.pumping_length_high > self.pumping_length_low:
            raise ConfigError(f"simulation.pumping_length_high = {self.pumping_length_high!r} is out of range: must be "
                              f"> pumping_length_low = {self.pumping_length_low!r} [m]")
        if self.winch == "pumping" and not self.reel_speed > 0.0:
            raise ConfigError(f"simulation.reel_speed = {self.reel_speed!r} is out of range for simulation.winch = "
                              "'pumping': must be > 0 (the largest reel-out speed) [m/s]")


#: The ground controller's ``stale_command_limit`` in a run with a fallback controller on board,
#: unless its ``controller`` section sets one [s]. Past it the ground controller stops
#: commanding through a gap in its data, and kite-actuator-bridge hands the kite to the
#: fallback ``bridge.command_timeout`` later: through a link that lost the kite's data only,
#: held commands had kept the bridge from ever doing so (docs/results.md, "A lost link").
#: 0.5 s: a gap up to measurement_timeout + 0.5 s (1 s by default) is still the ground's to ride
#: out, and the fallback flies 2 s after the data stopped. Through the link lost one way a
#: longer limit lets the kite sink further on the held command (``acceptance.py outage``, 11
#: runs each, the lowest elevation: 22.1° at 0.1 s, 21.4° at 0.5 s, 15.0° at 1 s, 17.5° at
#: 2 s, 3.3° at 5 s, a crash at 10 s).
FALLBACK_STALE_COMMAND_LIMIT = 0.5


@dataclasses.dataclass(frozen=True)
class SimulationConfig:
    """Everything one run needs; each part validated by its own typed config."""

    settings: RunSettings = dataclasses.field(default_factory=RunSettings)
    plant: PlantConfig = dataclasses.field(default_factory=PlantConfig)
    wind: WindConfig = dataclasses.field(default_factory=WindConfig)
    turbulence: TurbulenceConfig = dataclasses.field(default_factory=TurbulenceConfig)
    sensors: SensorConfig = dataclasses.field(default_factory=SensorConfig)
    controller: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    bridge: ActuatorBridgeConfig = dataclasses.field(default_factory=ActuatorBridgeConfig)

    SECTIONS = ("simulation", "plant", "wind", "turbulence", "sensors", "controller", "bridge")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "SimulationConfig":
        if data is not None and not isinstance(data, Mapping):  # (a list was a TypeError)
            raise ConfigError(f"config = {data!r} is not allowed: must be a mapping of sections "
                              f"({', '.join(cls.SECTIONS)})")
        data = dict(data or {})
        unknown = sorted(set(data) - set(cls.SECTIONS))
        if unknown:
            raise ConfigError(f"config: unknown section {unknown[0]!r}; allowed sections are {', '.join(cls.SECTIONS)}")
        # each section as it is given: __post_init__ builds and checks it (`simulation: 5`, or 0,
        # or a list, is no section: said, never flown as the defaults); only a missing one is empty
        return cls(**{field: {} if data.get(section) is None else data[section]
                      for field, section in zip(cls.FIELDS, cls.SECTIONS)})

    #: the fields of the sections (SECTIONS), in their order
    FIELDS = ("settings", "plant", "wind", "turbulence", "sensors", "controller", "bridge")

    def __post_init__(self) -> None:
        # each section of its type, a mapping built into it (from Python, replace(settings=5)
        # was an AttributeError further on; a review)
        # (every section's kind first, then the sections built: the first refusal named is the
        # same whatever else is wrong)
        kinds = (RunSettings, PlantConfig, WindConfig, TurbulenceConfig, SensorConfig, dict, ActuatorBridgeConfig)
        for field, section, kind in zip(self.FIELDS, self.SECTIONS, kinds):
            value = getattr(self, field)
            if not isinstance(value, (Mapping, kind)):
                raise ConfigError(f"{section} = {value!r} is not allowed: must be a mapping of {section} settings")
        for field, kind in zip(self.FIELDS, kinds):
            value = getattr(self, field)
            if kind is dict:  # the controller section: a copy of its own, as from_dict had made
                object.__setattr__(self, field, dict(value))
            elif isinstance(value, Mapping):
                object.__setattr__(self, field, kind.from_dict(value))
        self.check()

    def check(self) -> None:
        """ConfigError, one line, if the sections do not fly together. Each section validated
        itself when it was built; this checks what spans them, and the ``controller`` section
        (a plain mapping until the law is built) against the law it configures:

        * a pumping winch's reel-in power setting below the reel-out one (:func:`check_pumping_power`);
        * the controller section as the law takes it (:meth:`controller_settings`: unknown
          keys, ranges, the law's own cross-field rules), its ``measurement_timeout`` longer
          than the sensors' period;
        * its ``steering_limit`` within what the simulated plant accepts (hardware may allow
          more, so the law alone does not refuse it);
        * the supervisor only at constant tether length, and its ``supervisor_model`` file readable;
        * a fallback or a link outage only with a controller; with either, the bridge's steering
          limit at least the controllers' and its timeouts above their watchdogs' (:meth:`_check_bridge`).

        Run by every construction (:meth:`from_dict`, :meth:`replace`, the constructor; not by
        unpickling), so a configuration that exists is one a run can be built from (with
        ``simulation.controller: none`` the controller section is not read, so not checked);
        building the law itself waits for :meth:`make_controller`.
        """
        check_pumping_power(self.settings, self.plant.kite.power_setting)
        if self.settings.controller == "none":
            for field, value in (("fallback", self.settings.fallback), ("link_outage", self.settings.link_outage)):
                if value not in ("none", ""):  # (nothing to fall back from, no link to lose)
                    raise ConfigError(f"simulation.{field} = {value!r} needs a controller: simulation.controller "
                                      "is 'none' (open loop)")
            return
        from kite_controller.supervisor import supervised

        law = self.law_config()
        if self.bridge_in_loop:
            self._check_bridge(law)
        period = 1.0 / self.sensors.rate
        if law.measurement_timeout <= period:  # (1-Hz sensors had flown a whole run stale, "completed"; a review)
            raise ConfigError(f"controller.measurement_timeout = {law.measurement_timeout!r} is out of range for "
                              f"sensors.rate = {self.sensors.rate!r}: must be > the sensors' period {period:g} [s] "
                              "(every set would come stale)")
        limit, unit = CONTROL_LIMITS["steering"]
        if law.steering_limit > limit:
            raise ConfigError(f"controller.steering_limit = {law.steering_limit!r} is out of range for "
                              f"the simulated plant: must be <= {limit} [{unit}] (kite_sim.plant.CONTROL_LIMITS)")
        if supervised(law):
            if law.rate != self.sensors.rate:  # its rollouts fly the loop at controller.rate (a review)
                raise ConfigError(f"controller.rate = {law.rate!r} is out of range for the supervisor with "
                                  f"sensors.rate = {self.sensors.rate!r}: must equal it [Hz] (its model flies the "
                                  "loop at controller.rate)")
            if self.settings.reel_speed != 0.0:
                raise ConfigError(f"controller.supervisor = 'model_predictive' needs a constant tether length: "
                                  f"simulation.reel_speed = {self.settings.reel_speed!r} is out of range: must be 0 "
                                  f"[m/s] (its prediction model does not reel)")
            if law.supervisor_model:
                from kite_sim.predictor import load_model

                load_model(law.supervisor_model)

    def _check_bridge(self, law) -> None:
        """With the bridge in the loop, its settings against the controllers' (kite-operator
        check's rules on hardware, refusals here): a limit under a controller's (it would clip
        its commands), a timeout a controller's watchdog cannot beat (a gap in the data would
        hand the kite over)."""
        bridge = self.bridge
        laws = [("controller", law, "command_timeout", bridge.command_timeout)]
        if self.settings.fallback != "none":
            from kite_controller import config_class

            fallback = config_class(self.settings.fallback).from_dict(self.fallback_settings())
            laws.append((f"the fallback's ({self.settings.fallback})", fallback, "fallback_timeout",
                         bridge.fallback_timeout))
        period = 1.0 / law.rate
        if period >= bridge.handback_max_gap:
            raise ConfigError(f"bridge.handback_max_gap = {bridge.handback_max_gap!r} is out of range for controller "
                              f"rate = {law.rate!r}: must be > its command period {period:g} s (it would never be "
                              "handed the kite back from the fallback) [s]")
        for who, config, field, timeout in laws:
            if bridge.steering_limit < config.steering_limit:
                raise ConfigError(f"bridge.steering_limit = {bridge.steering_limit!r} is out of range for {who} "
                                  f"steering_limit = {config.steering_limit!r}: must be >= it (the bridge would clip "
                                  "its commands; the run file's bridge section sets it) [rad]")
            beaten = watchdog_reach_s(config.rate, config.measurement_timeout)
            if timeout <= beaten:
                raise ConfigError(f"bridge.{field} = {timeout!r} is out of range for {who} measurement_timeout = "
                                  f"{config.measurement_timeout!r}: must be > it plus its watchdog's period "
                                  f"({beaten:g} s; a gap in the data, its watchdog's to answer, would trip the "
                                  "bridge) [s]")

    def to_dict(self) -> dict[str, Any]:
        """The run as it flies: the ``controller`` section is :meth:`controller_settings`
        (the tuned profile and the plant's kite mass written out), so a run directory's
        ``config.yaml`` flies the same law again even under a changed plant; it is not the
        section the user gave (``from_dict(to_dict(c))`` flies as ``c``, but is not equal to it)."""
        out = {
            "simulation": self.settings.to_dict(),
            "plant": self.plant.to_dict(),
            "wind": self.wind.to_dict(),
            "turbulence": self.turbulence.to_dict(),
            "sensors": self.sensors.to_dict(),
            "controller": self.controller_settings(),
        }
        if self.bridge_in_loop:  # (no bridge flew otherwise: no section of it; kite-fly warns of one given)
            out["bridge"] = self.bridge.to_dict()
        return out

    @property
    def bridge_in_loop(self) -> bool:
        """Whether the commands reach the plant through kite-actuator-bridge (a closed loop with
        a fallback or a link outage)."""
        s = self.settings
        return s.controller != "none" and (s.fallback != "none" or bool(s.link_outage.strip()))

    def fallback_settings(self) -> dict[str, Any]:
        """The controller section of ``simulation.fallback``'s law: the ground controller's own
        (unsupervised) when it is the same law, else that law's run defaults
        (:meth:`controller_settings`' for it) with the curve, limits, rate and timeouts of the
        ground controller's section (the fields every tracking law shares): both fly one figure
        eight."""
        from kite_controller.controller import TrackingConfig

        law = self.settings.fallback
        # the kite's last controller holds through a gap in its own data (stale_command_limit 0):
        # it has nobody to hand the kite to, and the bridge's fail-safe, neutral, is worse
        if law == self.settings.controller:
            own = self.controller_settings()
            if law == "adaptive":
                own["supervisor"] = "none"
        else:
            shared = {f.name for f in dataclasses.fields(TrackingConfig)} - {"section"}
            given = {k: v for k, v in self.controller.items() if k in shared}
            own = self.replace(settings=self.settings.replace(controller=law, fallback="none"),
                               controller=given).controller_settings()
        return {**own, "stale_command_limit": 0.0}

    def make_fallback(self):
        """The fallback controller (None without one, or in an open loop)."""
        if self.settings.fallback == "none" or self.settings.controller == "none":
            return None
        from kite_controller import make_controller

        return make_controller(self.settings.fallback, self.fallback_settings())

    def replace(self, **changes: Any) -> "SimulationConfig":
        unknown = [k for k in changes if k not in {f.name for f in dataclasses.fields(self)}]
        if unknown:
            raise ConfigError(f"SimulationConfig: unknown field {unknown[0]!r}; allowed fields are "
                              f"{', '.join(f.name for f in dataclasses.fields(self))}")
        return dataclasses.replace(self, **changes)

    def controller_settings(self) -> dict[str, Any]:
        """The controller section a run flies with: for the adaptive law, kitetrack's tuned
        profile (``kite_controller.adaptive.TUNED_VALUES``) and ``kite_mass`` = the mass the
        plant's side force moves, then whatever the run's ``controller`` section sets.

        The library's own defaults stay the thesis' values (a hardware user gets those); the
        simulation knows its plant, so it fills in the mass: the kite alone on the chain
        tether (the pod is the next node, 12 m below), kite plus pod where the pod is lumped.
        With a fallback controller on board (``simulation.fallback``) it knows that too, and
        bounds the ground controller's stale commands (:data:`FALLBACK_STALE_COMMAND_LIMIT`, or
        one sample interval of a law slower than 2 Hz) unless the section sets a bound.
        """
        if self.settings.controller != "adaptive":
            out = dict(self.controller)
        else:
            from kite_controller.adaptive import TUNED_VALUES

            out = {**TUNED_VALUES, "kite_mass": self.side_force_mass(), **dict(self.controller)}
        if self.settings.fallback != "none" and self.settings.controller != "none" \
                and "stale_command_limit" not in out:
            from kite_controller.controller import TrackingConfig

            # (at least a sample interval, the shortest limit a law takes: a 1-Hz law's is 1 s)
            try:
                interval = 1.0 / float(out.get("rate", TrackingConfig.rate))
            except (TypeError, ValueError, ZeroDivisionError):  # refused by the law's own config, by name
                interval = 0.0
            out["stale_command_limit"] = max(FALLBACK_STALE_COMMAND_LIMIT, interval)
        return out

    def side_force_mass(self) -> float:
        """The mass the runner tells the law the side force moves [kg]: the kite alone on the
        chain tether (the pod is the next node, 12 m below), kite plus pod where the pod is
        lumped. The tether's mass lumped at the kite's node is left out (0.07 kg on the chain,
        1.8 kg on the spring-damper tether, whose node carries half the line: the law flies
        C/m 9 % high there; not changed, every published figure flies it)."""
        plant = self.plant
        lumped = plant.tether.model != "chain" or plant.tether.elements < 2
        return plant.kite.mass + (plant.tether.pod_mass if lumped else 0.0)

    def law_config(self):
        """The typed config of the law the run flies (``controller_settings`` read by its
        class; None for an open-loop run): what kite-controller is given, without building it."""
        if self.settings.controller == "none":
            return None
        from kite_controller import config_class

        return config_class(self.settings.controller).from_dict(self.controller_settings())

    def make_controller(self):
        """The configured controller (None for an open-loop run)."""
        if self.settings.controller == "none":
            return None
        from kite_controller import make_controller
        from kite_controller.supervisor import supervised

        controller = make_controller(self.settings.controller, self.controller_settings())
        if supervised(controller.config):
            return self._supervised(controller)
        return controller

    def _supervised(self, law):
        """The law under the model-predictive supervisor, its model this run's plant and mean
        wind or those of ``controller.supervisor_model`` (kite_sim.predictor); where the model
        is wrong by construction (a reeling run) :meth:`check` has refused it."""
        from kite_sim.predictor import load_model, supervise

        path = law.config.supervisor_model
        plant, wind = load_model(path) if path else (self.plant, self.wind)
        return supervise(law, plant, wind)

    def seeded(self) -> "SimulationConfig":
        """Turbulence and sensor seeds derived from the run seed (they replace any set in
        the sections): the gusts from ``seed`` itself, the sensor noise and dropout from
        :func:`sensor_seed` — a stream of its own, so that no run's noise is another run's
        gusts (``seed + 1``, as before, was exactly the next seed's gust stream)."""
        seed = self.settings.seed
        return self.replace(
            turbulence=self.turbulence.replace(seed=seed),
            sensors=self.sensors.replace(seed=sensor_seed(seed)),
        )


def sensor_seed(run_seed: int) -> int:
    """The sensor stream's seed for a run seed: 63 bits from ``SeedSequence([run_seed, 1])``,
    independent of every gust stream ``PCG64(k)``."""
    return int(np.random.SeedSequence([int(run_seed), 1]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def load_simulation_config(path: str | Path) -> SimulationConfig:
    """Read a run configuration from YAML (sections as in :class:`SimulationConfig`)."""
    return SimulationConfig.from_dict(load_yaml(path))


#: the in-process loop advances in 1 s chunks, so whole seconds are step boundaries too
CHUNK_NS = 1_000_000_000


def next_instant_ns(now_ns: int, end_ns: int, candidates: "list[int | None]") -> int:
    """The lockstep event rule shared by :class:`ClosedLoop` and the ROS plant node.

    The next instant after ``now_ns`` is the earliest of ``end_ns``, the next whole second
    and the given candidate times (next sample, next release, next command, one-off events;
    ``None`` entries are ignored).
    """
    later = [c for c in (end_ns, (now_ns // CHUNK_NS + 1) * CHUNK_NS, *candidates) if c is not None and c > now_ns]
    return min(later, default=end_ns)


class LockstepSchedule:
    """Event times of one run in integer ns: samples, releases and command applications."""

    def __init__(self, sensors: SensorSuite, actuation_latency_s: float, end_ns: int) -> None:
        self.sensors = sensors
        self.actuation_ns = ns_from_seconds(actuation_latency_s)
        self.end_ns = end_ns
        self.commands: collections.deque[tuple[int, float]] = collections.deque()
        #: one-off instants the plant must stop at (e.g. the winch starting)
        self.extra_events_ns: list[int] = []

    def schedule_command(self, now_ns: int, steering: float) -> None:
        self.commands.append((now_ns + self.actuation_ns, steering))

    def due_commands(self, now_ns: int) -> list[float]:
        out = []
        while self.commands and self.commands[0][0] <= now_ns:
            out.append(self.commands.popleft()[1])
        return out

    def next_event_ns(self, now_ns: int) -> int:
        """The next instant after ``now_ns`` at which something happens (≤ end)."""
        command = self.commands[0][0] if self.commands else None
        return next_instant_ns(now_ns, self.end_ns, [self.sensors.next_sample_ns, self.sensors.next_release_ns,
                                                     command, *self.extra_events_ns])


class WinchSchedule:
    """The winch's reel speed over sim time, shared by :class:`ClosedLoop` and the ROS plant node.

    The winch stands still before ``simulation.reel_start`` and reaches the target reel speed
    (``simulation.reel_speed``, or the operator's ``winch/reel_speed`` on the ROS graph)
    ``simulation.reel_ramp`` after it, in N = ⌈reel_ramp · rate⌉ equal steps (at least one):
    the first at reel_start, then one at each sensor sample instant after it. The steps sit
    on instants the plant stops at anyway, so a finite winch acceleration costs no extra
    integration steps. Pure in sim time: :meth:`fraction` depends only on the instant.

    Parameters
    ----------
    settings : RunSettings
        ``reel_start`` [s] and ``reel_ramp`` [s].
    sensors : SensorSuite
        Its sample grid (:meth:`SensorSuite.sample_time_ns`) and ``config.rate`` [Hz].
    """

    def __init__(self, settings: RunSettings, sensors: SensorSuite) -> None:
        self.start_ns = ns_from_seconds(settings.reel_start)
        self.step_count = max(1, math.ceil(settings.reel_ramp * sensors.config.rate - 1e-9))
        self._sample_time_ns = sensors.sample_time_ns
        self._period_ns = Fraction(10**9) / Fraction(sensors.config.rate)  # the sensors' exact grid period
        self._samples_to_start = self._samples_up_to(self.start_ns)

    @property
    def immediate(self) -> bool:
        """True when the winch runs at the target speed from t = 0 (no delay, no ramp)."""
        return self.start_ns == 0 and self.step_count == 1

    @property
    def event_ns(self) -> int | None:
        """The one instant the plant must stop at for the winch (reel_start), None at 0."""
        return self.start_ns if self.start_ns > 0 else None

    def _samples_up_to(self, t_ns: int) -> int:
        """Number of sample instants ≤ t_ns."""
        k = max(math.floor(Fraction(t_ns) / self._period_ns) - 1, 0)  # exact: no walk from a float guess
        while self._sample_time_ns(k) <= t_ns:
            k += 1
        while k > 0 and self._sample_time_ns(k - 1) > t_ns:
            k -= 1
        return k

    def fraction(self, now_ns: int) -> float:
        """Share of the target reel speed the winch runs at from the instant ``now_ns`` [-]."""
        if now_ns < self.start_ns:
            return 0.0
        steps = 1 + self._samples_up_to(now_ns) - self._samples_to_start
        return min(1.0, steps / self.step_count)

    def speed(self, now_ns: int, target: float) -> float:
        """Reel speed [m/s] from the instant ``now_ns`` towards ``target`` [m/s]."""
        return target * self.fraction(now_ns)


def check_pumping_power(settings: RunSettings, power_setting: float | None) -> None:
    """ConfigError, one line, if a pumping winch would not depower the kite to reel in:
    ``pumping_power_in`` must be below ``power_setting`` [rad], the one flown before
    reel_start (reeling in powered multiplies the line force and spends what reel-out made)."""
    if settings.winch == "pumping" and power_setting is not None and not settings.pumping_power_in < power_setting:
        raise ConfigError(f"simulation.pumping_power_in = {settings.pumping_power_in!r} is out of range: must be < "
                          f"plant.kite.power_setting = {power_setting!r}, the reel-out power setting [rad]")


class Winch:
    """The ground station's winch, shared by :class:`ClosedLoop` and the ROS plant node: the
    reel speed it runs at each instant (``simulation.winch``).

    * ``speed``: :class:`WinchSchedule` of the target (``reel_speed``, or the operator's).
    * ``tension``: stands still before ``reel_start``; from then on, at each sample instant,
      after the sample is taken, it reads the tether force F at the ground (the winch's load
      cell) and runs towards target × clip((F − F_lo)/(F_hi − F_lo), 0, 1) (a negative
      target: reel-in at that speed, whatever the force), changing by at most
      ``winch_max_acceleration`` / rate per sample. It pays out while the kite pulls hard
      and stops where the kite slows, so the kite keeps the airspeed it steers with.
      ``reel_ramp`` is not used (the acceleration limit is the ramp).
    * ``pumping``: the pumping cycle of a ground-generation kite (thesis §6.2, the third open
      problem: "the winch might perhaps be controlled together with the power setting of the
      kite, in order to target an appropriate line force"). From ``reel_start``, at each
      sample, from the tether length ℓ of the sample: **reel-out** as the tension winch, at
      the power setting the kite flew before (the plant's, or the operator's), until
      ℓ ≥ ``pumping_length_high``; then **reel-in**: the power setting moves to
      ``pumping_power_in`` at ``pumping_power_rate`` and the winch reels in at
      ``pumping_reel_in_speed`` × the share of that depowering done (so the kite is not
      reeled in powered, which multiplies the line force), until ℓ ≤ ``pumping_length_low``;
      then it powers up again and reels out. Speed changes obey ``winch_max_acceleration``.
      With ``pumping_min_airspeed`` > 0 a reel-in **recovers** when the kite's airspeed at a
      sample falls below it: the power setting moves back towards the reel-out one at
      ``pumping_power_rate`` while the drum reels in on at ``pumping_reel_in_speed`` (the
      reel-in adds to the apparent wind; stopping the drum, tried first, lost the figure
      eight more often), until the airspeed is ``pumping_airspeed_margin`` above the
      minimum; then it depowers again, the reel-in speed scaled as before. Depowered in a
      lull, the kite otherwise slows until gravity beats the steering.
      The trajectory controller is not told: it flies its figure eight throughout, and the
      power setting is this ground station's (the operator's is ignored from reel_start on).
    """

    def __init__(self, settings: RunSettings, sensors: SensorSuite, power_setting: float | None = None) -> None:
        """``power_setting`` [rad]: the kite's before reel_start (the plant config's), which a
        pumping winch's ``pumping_power_in`` must be below (None: not checked)."""
        check_pumping_power(settings, power_setting)
        self.schedule = WinchSchedule(settings, sensors)
        self.mode = settings.winch
        self.force_band = (settings.winch_force_low, settings.winch_force_high)
        self.max_step = settings.winch_max_acceleration / sensors.config.rate  # [m/s] per sample
        self.current = 0.0  # tension and pumping: the speed set at the last sample [m/s]
        self.lengths = (settings.pumping_length_low, settings.pumping_length_high)
        self.reel_in_speed = settings.pumping_reel_in_speed
        self.power_in = settings.pumping_power_in
        self.power_step = settings.pumping_power_rate / sensors.config.rate  # [rad] per sample
        self.min_airspeed = settings.pumping_min_airspeed
        self.resume_airspeed = settings.pumping_min_airspeed + settings.pumping_airspeed_margin
        self.recovering = False  #: pumping: a reel-in is powering the kite up for its airspeed
        self.recoveries = 0  #: pumping: recoveries begun
        #: pumping: None before reel_start, then "out" or "in"
        self.phase: str | None = None
        self.power_out: float | None = None  #: pumping: the power setting of reel-out [rad]
        self.power: float | None = None  #: pumping: the power setting set at the last sample [rad]
        self.reel_ins = 0  #: pumping: reel-in phases begun
        #: pumping: the reel-out power setting the cycle started from was not above pumping_power_in
        self.cannot_depower = False

    @property
    def uses_force(self) -> bool:
        return self.mode != "speed"

    @property
    def immediate(self) -> bool:
        """True when the winch runs at the target speed from t = 0 (speed mode, no delay or ramp)."""
        return self.mode == "speed" and self.schedule.immediate

    @property
    def event_ns(self) -> int | None:
        return self.schedule.event_ns

    def speed(self, now_ns: int, target: float) -> float:
        """Reel speed [m/s] at the start of the instant ``now_ns`` (before its sample)."""
        if self.mode == "speed":
            return self.schedule.speed(now_ns, target)
        return self.current

    def power_setting(self, requested: float) -> float:
        """The power setting [rad] the kite flies: ``requested`` (the plant's or the operator's),
        except while the pumping winch runs the cycle."""
        return requested if self.power is None else self.power

    def _accelerate(self, want: float) -> float:
        change = want - self.current
        # exactly the wanted speed once within a step (adding the difference can land an ulp
        # past it, e.g. beyond the plant's ±20 m/s)
        self.current = want if abs(change) <= self.max_step else self.current + math.copysign(self.max_step, change)
        return self.current

    def _tension_speed(self, target: float, ground_force: float) -> float:
        lo, hi = self.force_band
        return target * min(1.0, max(0.0, (ground_force - lo) / (hi - lo)))

    def after_sample(self, now_ns: int, target: float, ground_force: float) -> float:
        """Tension mode: the reel speed [m/s] from the sample at ``now_ns`` on, given the
        ground tether force [N] measured there."""
        if now_ns < self.schedule.start_ns:
            want = 0.0
        elif target <= 0.0:
            want = target
        else:
            want = self._tension_speed(target, ground_force)
        return self._accelerate(want)

    def pumping_after_sample(self, now_ns: int, target: float, ground_force: float, tether_length: float,
                             power_setting: float, airspeed: float = math.inf) -> tuple[float, float]:
        """Pumping mode: (reel speed [m/s], power setting [rad]) from the sample at ``now_ns``
        on, given the ground force [N], the tether length [m] measured there, the power
        setting the kite flies at it and the kite's airspeed [m/s] there (for
        ``pumping_min_airspeed``)."""
        if now_ns < self.schedule.start_ns:
            return self._accelerate(0.0), power_setting
        if self.phase is None:
            self.phase, self.power_out = "out", power_setting
            # an operator's reel-out power at or below pumping_power_in (the config's is checked):
            # reel-in then keeps it rather than power the kite up to reel in
            self.cannot_depower = not self.power_in < power_setting
        low, high = self.lengths
        if self.phase == "out" and tether_length >= high:
            self.phase = "in"
            self.reel_ins += 1
        elif self.phase == "in" and tether_length <= low:
            self.phase = "out"
        if self.phase != "in":
            self.recovering = False
        elif not self.recovering and airspeed < self.min_airspeed and not self.cannot_depower:
            # (a kite that was never depowered has nothing to recover: not counted)
            self.recovering = True
            self.recoveries += 1
        elif self.recovering and airspeed >= self.resume_airspeed:
            self.recovering = False
        goal = min(self.power_in, self.power_out) if self.phase == "in" and not self.recovering else self.power_out
        change = goal - power_setting
        self.power = goal if abs(change) <= self.power_step else power_setting + math.copysign(self.power_step, change)
        if self.phase == "out":
            want = self._tension_speed(max(target, 0.0), ground_force)
        elif self.recovering:
            want = -self.reel_in_speed
        else:
            span = self.power_out - self.power_in
            done = 1.0 if span <= 0.0 else min(1.0, max(0.0, (self.power_out - self.power) / span))
            want = -self.reel_in_speed * done
        return self._accelerate(want), self.power

    def summary(self) -> dict[str, int]:
        """The pumping winch's recoveries, for kite-plant's statistics (run summaries count
        them from ``sim/truth``'s ``winch_recovering``, :func:`reeling_summary`)."""
        return {"pumping_reel_in_recoveries": self.recoveries} if self.mode == "pumping" else {}

    def set_for_instant(self, plant: KitePlant, now_ns: int, target: float) -> None:
        """Give ``plant`` the reel speed of the instant ``now_ns`` (before its sample)."""
        reel = self.speed(now_ns, target)
        if reel != plant.reel_speed:
            plant.set_controls(reel_speed=reel)

    def set_after_sample(self, plant: KitePlant, now_ns: int, target: float, sample) -> None:
        """Tension and pumping modes: give ``plant`` the speed (and, pumping, the power setting)
        read from ``sample`` (the load cell and the line counter at the sample, and for
        ``pumping_min_airspeed`` the kite's airspeed, |apparent wind|, an ideal pitot), flown
        from it on; nothing in speed mode."""
        if not self.uses_force:
            return
        force = float(np.linalg.norm(sample.ground_force))
        if self.mode == "pumping":
            reel, power = self.pumping_after_sample(now_ns, target, force, sample.tether_length, plant.power_setting,
                                                    float(np.linalg.norm(sample.apparent_wind)))
            if power != plant.power_setting:
                plant.set_controls(power_setting=power)
        else:
            reel = self.after_sample(now_ns, target, force)
        if reel != plant.reel_speed:
            plant.set_controls(reel_speed=reel)


class CycleCounter:
    """When a run has settled and flown ``simulation.cycles`` figure eights, from the
    controller's corrected path length s_c; shared by :class:`ClosedLoop` and the ROS plant
    node, so both transports settle and stop at the same instant.

    Settling is the first figure eight: s_c − (first finite s_c) ≥ L, first reached at the
    stamp :attr:`settle_ns`. The run is done once the last answer's s_c (finite or not) is
    (1 + cycles)·L past the first finite one; ``cycles`` = 0 never ends a run.

    Parameters
    ----------
    cycles : float
        ``simulation.cycles`` [-].
    length : float
        L of (5.1), the reference's length on the unit sphere [-].
    """

    def __init__(self, cycles: float, length: float) -> None:
        self.cycles, self.length = cycles, length
        self.first: float | None = None  #: the first finite s_c
        self.settle_ns: int | None = None  #: stamp of the answer that completed the first figure eight
        self.last = math.nan  #: s_c of the last answer

    def observe(self, stamp_ns: int, s_c: float) -> None:
        """Take the s_c of one answer, in answer order."""
        self.last = s_c
        if math.isfinite(s_c):
            if self.first is None:
                self.first = s_c
            elif self.settle_ns is None and s_c - self.first >= self.length:
                self.settle_ns = stamp_ns

    @property
    def done(self) -> bool:
        return (self.cycles > 0 and self.settle_ns is not None
                and self.last - self.first >= (1.0 + self.cycles) * self.length)


def sim_truth_values(sample, reel_speed: float, power_setting: float, recovering: bool = False) -> list[float]:
    """The ``sim/truth`` scalars of one plant sample, in ``topics.SIM_TRUTH_NAMES`` order
    (both transports record them through this one function); ``reel_speed`` [m/s],
    ``power_setting`` [rad] and ``recovering`` (:attr:`Winch.recovering`) are the winch's and
    the kite's from the sample on."""
    return [sample.tether_length, float(np.linalg.norm(sample.ground_force)), float(sample.node_count),
            float(reel_speed), float(power_setting), 1.0 if recovering else 0.0]


@dataclasses.dataclass
class RunRecord:
    """Per-measurement history of a run (what summaries and plots are made of)."""

    stamp_ns: list[int] = dataclasses.field(default_factory=list)
    release_ns: list[int] = dataclasses.field(default_factory=list)
    gamma: list[np.ndarray] = dataclasses.field(default_factory=list)
    reference: list[np.ndarray] = dataclasses.field(default_factory=list)
    steering: list[float] = dataclasses.field(default_factory=list)
    status: list[str] = dataclasses.field(default_factory=list)
    tracking: list[dict[str, float]] = dataclasses.field(default_factory=list)
    weights: list[np.ndarray] = dataclasses.field(default_factory=list)
    tether_length: list[float] = dataclasses.field(default_factory=list)
    truth_time: list[float] = dataclasses.field(default_factory=list)
    truth_position: list[np.ndarray] = dataclasses.field(default_factory=list)
    truth_ground_force: list[float] = dataclasses.field(default_factory=list)  #: [N], per truth sample
    truth_reel_speed: list[float] = dataclasses.field(default_factory=list)  #: [m/s], flown from the sample on
    #: 1 while the pumping winch recovers the airspeed, else 0 (NaN: a bag recorded before the name)
    truth_recovering: list[float] = dataclasses.field(default_factory=list)

    def add_truth(self, time_s: float, values: Mapping[str, float]) -> None:
        """One ``sim/truth`` sample at ``time_s`` [s], its scalars by ``topics.SIM_TRUTH_NAMES``
        (the run's own, or a bag's, whose older recordings may lack some names)."""
        self.truth_time.append(time_s)
        self.tether_length.append(values.get("tether_length", math.nan))
        self.truth_ground_force.append(values.get("ground_force", math.nan))
        self.truth_reel_speed.append(values.get("reel_speed", 0.0))
        self.truth_recovering.append(values.get("winch_recovering", math.nan))


def reeling_summary(record: RunRecord, settings: RunSettings | None = None) -> dict[str, Any]:
    """The winch's energies and pumping cycles of a run that reeled
    (:func:`kite_sim.analysis.winch_summary` of its truth samples; {} for one that did not),
    and a pumping run's ``pumping_reel_in_recoveries``
    (:func:`kite_sim.analysis.recovery_count`; without ``settings`` only if there were any).
    Both transports' summaries use it, in-process from the run, ROS from the bag, as
    ``kite-analyze`` does; ``settings`` (the run's) tell a pumping run's first stroke from the
    band's start."""
    from kite_sim.analysis import recovery_count, winch_summary

    out: dict[str, Any] = {}
    pumping = settings is not None and settings.winch == "pumping"
    if any(record.truth_reel_speed):
        start = settings.pumping_length_low if pumping else None
        out = winch_summary(record.truth_time, record.truth_ground_force, record.truth_reel_speed,
                            record.tether_length if start is not None else None, start)
    recoveries = recovery_count(record.truth_recovering)
    if recoveries is not None and (pumping or (settings is None and recoveries)):
        out["pumping_reel_in_recoveries"] = recoveries
    return out


class ClosedLoop:
    """Plant, wind, sensors and controller of one run, stepped in lockstep sim time.

    ``recorder`` (optional) is called as ``recorder(topic, cdr_bytes, log_time_ns)`` for
    every message of the contract the run produces, so a bag of an in-process run holds
    the same topics, stamps and bytes as one recorded from the ROS graph. With ``view`` it
    also gets the view of ``kite-viz`` (``viz/*``, from the same
    :class:`~kite_sim.nodes.viz_node.FlightView`) and the tether's shape (``sim/tether``), as
    ``kite-fly --viz`` records them from the graph.
    """

    def __init__(self, config: SimulationConfig, recorder: Callable[[str, bytes, int], None] | None = None,
                 view: bool = False) -> None:
        self.config = config.seeded()
        cfg = self.config
        self.controller = cfg.make_controller()
        plant_cfg = cfg.plant
        if self.controller is not None:
            ref = self.controller.reference
            plant_cfg = plant_cfg.replace(
                initial=InitialStateConfig(
                    elevation=ref.elevation, azimuth=ref.azimuth, speed=cfg.settings.initial_speed,
                    heading=float(ref.theta(0.0)),
                )
            )
        self.wind = make_wind(cfg.wind, cfg.turbulence)
        self.plant = KitePlant(plant_cfg, self.wind)
        self.sensors = SensorSuite(cfg.sensors)
        self.winch = Winch(cfg.settings, self.sensors, cfg.plant.kite.power_setting)
        self.plant.set_controls(steering=0.0, reel_speed=cfg.settings.reel_speed if self.winch.immediate else 0.0)
        self.end_ns = ns_from_seconds(cfg.settings.duration)
        self.schedule = LockstepSchedule(self.sensors, cfg.settings.actuation_latency, self.end_ns)
        if self.winch.event_ns is not None:
            self.schedule.extra_events_ns.append(self.winch.event_ns)
        self.record = RunRecord()
        self.recorder = recorder
        self._view_encoder = None  # the view's state is its FlightView (``.view``)
        if view and recorder is not None:
            from kite_sim.nodes.viz_node import FlightView, ViewEncoder

            self._view_encoder = ViewEncoder(FlightView())
        self.now_ns = 0
        self.last_release_ns: int | None = None
        self._last_release_stamp_ns: int | None = None
        self.controller_wall_s: list[float] = []
        self.stale_events = 0  # transitions into stale, as kite-controller counts them
        self.stale_commands = 0  # steering commands of the watchdog
        self._stale = False
        #: the watchdog's commands at the instants kite-controller sends them in sim time
        self._watchdog = None
        if self.controller is not None:
            self._watchdog = LockstepWatchdog.for_controller(self.controller.config)
        # reference_moves: the schedule kite-controller keeps, and its cadence for the moving curve
        from kite_controller.controller import CurveAnnouncer, ReferenceSchedule

        self._schedule = ReferenceSchedule(self.controller.config.reference_moves if self.controller is not None else "")
        self._start_curve = self.controller.reference if self.controller is not None else None  # as configured
        #: (from [s], configured start (azimuth, elevation)): where the controller was set to fly
        self._configured = [(-math.inf, (self._start_curve.azimuth, self._start_curve.elevation))] \
            if self.controller is not None else []
        self._announcer = CurveAnnouncer()
        #: kite-actuator-bridge between the commands and the plant (a fallback, a link outage),
        #: the fallback controller beside it, and the link's outage
        self.bridge = SteeringBridge(cfg.bridge) if cfg.bridge_in_loop else None
        self.fallback = cfg.make_fallback() if self.bridge is not None else None
        self._fallback_schedule = ReferenceSchedule(self.fallback.config.reference_moves
                                                    if self.fallback is not None else "")
        #: the fallback's own watchdog (its stale commands keep kite/steering_fallback live
        #: through a gap in the data, as the node's do), and the last set it answered
        self._fallback_watchdog = None
        self._fallback_stamp_ns: int | None = None
        if self.fallback is not None:
            self._fallback_watchdog = LockstepWatchdog.for_controller(self.fallback.config)
        self.outage_ns = cfg.settings.link_outage_ns if self.bridge is not None else None
        self.link_lost = {"sets": 0, "commands": 0}  #: the ground controller's, lost with the link
        self.fallback_stale_commands = 0  #: its watchdog's commands
        #: (instant [ns], the bridge's state from then on), at each change
        self.bridge_states: list[tuple[int, str]] = []
        self.cycle_counter = CycleCounter(cfg.settings.cycles,
                                          self.controller.reference.length if self.controller is not None else math.nan)
        self._emit_static()

    # ---------------------------------------------------------------- recording
    def _emit(self, topic: str, data: bytes, log_ns: int, msgtype: str | None = None) -> None:
        """To the bag; ``msgtype`` for a topic whose type is not the contract table's (the bridge's
        Float64 actuator/command: written under the table's Float64MultiArray it was unreadable)."""
        if self.recorder is not None:
            if msgtype is None:
                self.recorder(topic, data, log_ns)
            else:
                self.recorder(topic, data, log_ns, msgtype=msgtype)

    def _emit_static(self) -> None:
        if self.recorder is None:
            return
        self._emit(topics.POWER_SETTING, cdr.cdr_float64(self.plant.power_setting), 0)
        # the operator's command, as on the ROS graph; the winch's speed over time (reel_start,
        # reel_ramp) is in sim/truth
        self._emit(topics.REEL_SPEED, cdr.cdr_float64(self.config.settings.reel_speed), 0)
        if self.controller is not None:  # the curve being tracked, as kite-controller latches it at start-up
            self._emit_reference_path(None, 0)

    def _emit_reference_path(self, stamp_ns: int | None, log_ns: int) -> None:
        """``kite/controller/reference_path`` (``cdr_reference_path``'s bytes) and the view's
        curve, at the start and again when the curve has moved, on kite-controller's cadence
        (:class:`~kite_controller.controller.CurveAnnouncer`): stamped with the set
        (``stamp_ns``) or, at the start and for a move made at once, with the time (``None``).
        Before the first set the view has nothing to scale the curve to and shows none."""
        if self.recorder is None or not self._announcer.due(self.controller, stamp_ns):
            return
        points, frames = cdr.curve_frames(
            *self.controller.reference.sample_with_tangents(topics.REFERENCE_PATH_POINTS))
        header = log_ns if stamp_ns is None else stamp_ns
        self._emit(topics.REFERENCE_PATH, cdr.cdr_path(header, points, frames), log_ns)
        if self._view_encoder is not None:
            self._emit_view(self._view_encoder.curve(header, points, frames), log_ns)

    def _emit_view(self, messages, log_ns: int) -> None:
        for topic, data in messages:
            self._emit(topic, data, log_ns)

    def _emit_measurement(self, m: MeasurementSet, log_ns: int) -> None:
        if self.recorder is None:
            return
        for topic, data in cdr.cdr_measurement(m).items():
            self._emit(topic, data, log_ns)
        if self._view_encoder is not None:
            for topic, value in ((topics.POSITION, m.position), (topics.ATTITUDE, m.attitude)):
                self._emit_view(self._view_encoder.part(topic, m.stamp_ns, value), log_ns)

    def _emit_truth(self, stamp_ns: int, sample, truth: list[float]) -> None:
        """The wind and ``sim/truth`` of one sample (``truth``: its :func:`sim_truth_values`)."""
        if self.recorder is None:
            return
        self._emit(topics.WIND, cdr.cdr_vector3_stamped(stamp_ns, sample.wind), stamp_ns)
        self._emit(topics.SIM_TRUTH, cdr.cdr_scalars(stamp_ns, topics.SIM_TRUTH_NAMES, truth), stamp_ns)
        if self._view_encoder is not None:  # as kite-plant with ros.publish_tether
            self._emit(topics.SIM_TETHER, cdr.cdr_path(stamp_ns, np.vstack((np.zeros((1, 3)), self.plant.positions))),
                       stamp_ns)

    def _emit_steering(self, steering: float, log_ns: int) -> None:
        if self.recorder is None:
            return
        self._emit(topics.STEERING, cdr.cdr_float64(steering), log_ns)

    def _emit_output(self, out, tracking: dict[str, float], log_ns: int) -> None:
        if self.recorder is None:
            return
        self._emit_steering(out.steering, log_ns)
        self._emit(topics.REFERENCE, cdr.cdr_point_stamped(out.stamp_ns, out.reference), log_ns)
        if self._view_encoder is not None:
            self._emit_view(self._view_encoder.reference(out.stamp_ns, out.reference), log_ns)
        self._emit(topics.TRACKING, cdr.cdr_tracking(out.stamp_ns, tracking), log_ns)
        if out.weights is not None:
            w = out.weights
            self._emit(topics.WEIGHTS, cdr.cdr_weights(out.stamp_ns, w[0], w[1], w[2]), log_ns)

    # ---------------------------------------------------------------- stepping
    @property
    def running(self) -> bool:
        return self.plant.status == "running" and self.now_ns < self.end_ns

    def _apply(self, steering: float) -> None:
        """A command of the controller reaching the kite: to the plant, or through the bridge."""
        if self.bridge is None:
            self.plant.set_controls(steering=steering)
        else:
            self._actuate(self.bridge.command(self.now_ns, steering))

    def _actuate(self, value: float | None) -> None:
        """The bridge's actuator command (None: nothing sent) to the plant, as the steering it
        stands for, and to the bag as kite-actuator-bridge sends it."""
        bridge = self.bridge
        if not self.bridge_states or self.bridge_states[-1][1] != bridge.state:
            self.bridge_states.append((self.now_ns, bridge.state))
        if value is None:
            return
        self.plant.set_controls(steering=bridge.sent_steering)
        message = bridge.config.message
        self._emit(topics.ACTUATOR_COMMAND, cdr.cdr_float64(value) if message == "float64" else
                   cdr.cdr_float64_multi_array([value]), self.now_ns, topics.ACTUATOR_MESSAGE_TYPES[message])

    def _link_down(self, now: int, way: str) -> bool:
        """Whether the link's ``way`` ("data": the kite's sets to the ground; "commands": the
        ground's commands to the kite) is lost at ``now`` (simulation.link_outage, link_lost)."""
        return (self.outage_ns is not None and self.outage_ns[0] <= now < self.outage_ns[1]
                and link_loses(self.config.settings.link_lost, way))

    def _send(self, now: int, steering: float) -> None:
        """A command of the ground controller sent at ``now``: on its way to the kite (its
        actuation latency), or lost with the link."""
        if self._link_down(now, "commands"):
            self.link_lost["commands"] += 1
        else:
            self.schedule.schedule_command(now, steering)

    def _move_reference(self, controller, schedule, m: MeasurementSet) -> bool:
        """``reference_moves``, as kite-controller applies them: over the sets it would answer
        (it rejects non-finite sets and non-unit attitudes before the law sees them), and only a
        target that changes the config (the node's parameters then do not change either).
        Whether ``controller`` was moved."""
        target = (schedule.due(m.stamp_ns)
                  if schedule.pending and m.is_finite() and quaternion_is_unit(m.attitude) else None)
        law = controller.config
        if target is None or target == (law.reference_azimuth, law.reference_elevation):
            return False
        controller.retarget(law.replace(reference_azimuth=target[0], reference_elevation=target[1]))
        return True

    def _fly_fallback(self, released: list[MeasurementSet], now: int) -> None:
        """The fallback controller on the kite's computer at this instant: its watchdog's stale
        command when no set came for its measurement_timeout, then every set released now (no
        link); each command to the bridge (flown while the ground controller's are silent)."""
        fallback, wd = self.fallback, self._fallback_watchdog
        commands = []
        if self._fallback_stamp_ns is not None and wd.due(now):
            commands.append(fallback.stale(wd.stamp_at(now, self._fallback_stamp_ns)).steering)
            self.fallback_stale_commands += 1
        for m in released:
            self._move_reference(fallback, self._fallback_schedule, m)
            fallback.observe_set_age(now - m.stamp_ns)
            commands.append(fallback.update(m).steering)
            wd.used(now)
            self._fallback_stamp_ns = m.stamp_ns
        for steering in commands:
            self._emit(topics.STEERING_FALLBACK, cdr.cdr_float64(steering), now)
            self._actuate(self.bridge.fallback_command(now, steering))

    def _handle_instant(self) -> None:
        now = self.now_ns
        sampled = now == self.sensors.next_sample_ns
        self.winch.set_for_instant(self.plant, now, self.config.settings.reel_speed)
        for u in self.schedule.due_commands(now):
            self._apply(u)
        if sampled:
            sample = self.plant.sample()
            self.winch.set_after_sample(self.plant, now, self.config.settings.reel_speed, sample)
            self.sensors.take(sample, stamp_ns=now)
            truth = sim_truth_values(sample, self.plant.reel_speed, self.plant.power_setting, self.winch.recovering)
            self.record.add_truth(now * 1e-9, dict(zip(topics.SIM_TRUTH_NAMES, truth)))
            self.record.truth_position.append(sample.position)
            self._emit_truth(now, sample, truth)
        if self._watchdog is not None:
            self._watch(now)
        released = self.sensors.release(now)
        for m in released:
            self._emit_measurement(m, now)
            if self._link_down(now, "data"):  # the kite's data do not reach the ground controller
                self.link_lost["sets"] += 1
                continue
            self.last_release_ns = now
            if self.controller is None:
                continue
            self._last_release_stamp_ns = m.stamp_ns
            self._watchdog.used(now)
            self._stale = False
            if self._move_reference(self.controller, self._schedule, m):
                self._announcer.new_period()
                if not self.controller.reference_moving:  # moved at once: sent now, as the node does
                    self._emit_reference_path(None, now)
            self._note_configured_curve(m.stamp_ns)
            t0 = time.perf_counter()
            self.controller.observe_set_age(now - m.stamp_ns)  # released now: its latency, as a node measures it
            out = self.controller.update(m)
            self.controller_wall_s.append(time.perf_counter() - t0)
            self._record_output(m, out, now)
            self._send(now, out.steering)
            self._emit_reference_path(m.stamp_ns, now)  # the curve moved (a move, an acquisition far from it)
        for u in self.schedule.due_commands(now):
            self._apply(u)
        if self.bridge is not None:
            # the fallback after the ground controller's commands due now (the bridge flies it
            # only once the ground's have stopped; never before their first)
            if self.fallback is not None:
                self._fly_fallback(released, now)
            self._actuate(self.bridge.tick(now))  # its fallback's takeover, or its fail-safe

    def _watch(self, now: int) -> None:
        """The watchdog at this instant, before its sets (kite_msgs_py.watchdog): no set for
        measurement_timeout → controller.stale's command, at most once per watchdog period."""
        wd = self._watchdog
        # stale as kite-controller reports it: no set for the timeout, counted from t = 0 before
        # the first (an ERROR without a command: nothing to hold yet)
        waited = now - (self.last_release_ns if self.last_release_ns is not None else 0)
        if waited > wd.timeout_ns and not self._stale:
            self._stale = True
            self.stale_events += 1
        if wd.due(now):
            # in the controller's stamp time, as kite-controller converts its clock: the last
            # set's stamp plus the time since it was answered
            out = self.controller.stale(wd.stamp_at(now, self._last_release_stamp_ns))
            self.stale_commands += 1
            self._emit_steering(out.steering, now)
            self._send(now, out.steering)

    def _record_output(self, m: MeasurementSet, out, release_ns: int) -> None:
        rec = self.record
        rec.stamp_ns.append(m.stamp_ns)
        rec.release_ns.append(release_ns)
        rec.gamma.append(m.position / np.linalg.norm(m.position))
        rec.reference.append(np.asarray(out.reference, dtype=float))
        rec.steering.append(out.steering)
        rec.status.append(out.status)
        tracking = out.tracking_values(release_ns - m.stamp_ns)  # the age observe_set_age was given
        rec.tracking.append(tracking)
        if out.weights is not None:
            rec.weights.append(np.array(out.weights, dtype=float))
        self.cycle_counter.observe(m.stamp_ns, out.corrected_path_length)
        self._emit_output(out, tracking, release_ns)

    @property
    def settle_ns(self) -> int | None:
        """Stamp of the answer that completed the first figure eight (None before) [ns]."""
        return self.cycle_counter.settle_ns

    def advance_to(self, target_ns: int) -> None:
        """Run events and plant steps up to ``target_ns`` (or until the run ends)."""
        target_ns = min(target_ns, self.end_ns)
        if self.now_ns == 0 and not self.record.truth_time:
            self._handle_instant()
        while self.plant.status == "running" and self.now_ns < target_ns:
            nxt = min(self.schedule.next_event_ns(self.now_ns), target_ns)
            self.plant.step((nxt - self.now_ns) * 1e-9)
            self.now_ns = nxt
            if self.plant.status != "running":
                break
            self._handle_instant()
            if self.cycle_counter.done:
                self.end_ns = self.now_ns
                break

    def run(self, progress: Callable[[float], None] | None = None) -> "ClosedLoop":
        while self.running:
            self.advance_to(self.now_ns + CHUNK_NS)
            if progress is not None:
                progress(self.now_ns * 1e-9)
        return self

    # ---------------------------------------------------------------- results
    def _bridge_summary(self) -> dict[str, Any]:
        """What the bridge did (its counters, how long in each state) and, with a link outage,
        what became of the kite from the outage on: its lowest elevation, and the mean
        cross-track error (the distance to the figure eight the ground controller was configured
        to fly, from the plant's positions at the samples, whoever steered; a plain mean over the
        samples) during the outage and after it."""
        from kite_sim.analysis import outage_figures

        settings = self.config.settings
        spans: dict[str, float] = collections.defaultdict(float)
        ends = [t for t, _ in self.bridge_states[1:]] + [self.now_ns]
        for (start, state), end in zip(self.bridge_states, ends):
            spans[state] += (end - start) * 1e-9
        out: dict[str, Any] = {
            "fallback": settings.fallback, "link_outage": settings.link_outage,
            "link_lost_sets": self.link_lost["sets"], "link_lost_commands": self.link_lost["commands"],
            "fallback_stale_commands": self.fallback_stale_commands,
            "bridge_counters": dict(self.bridge.counters),
            "bridge_state_s": {state: round(spans[state], 9) for state in spans},
        }
        if self.outage_ns is not None and self.record.truth_time:
            out.update(outage_figures(np.asarray(self.record.truth_time), np.asarray(self.record.truth_position),
                                      self._configured_curves(), self.outage_ns))
        return out

    def _note_configured_curve(self, stamp_ns: int) -> None:
        """Before each answer: if the controller's configured start has changed (its
        ``reference_moves``, or a ``move_reference``/``retarget`` on the running loop), the
        configured curve is the moved one from this set on."""
        cfg = self.controller.config
        start = (cfg.reference_azimuth, cfg.reference_elevation)
        if start != self._configured[-1][1]:
            self._configured.append((stamp_ns * 1e-9, start))

    def _configured_curves(self):
        """[(from [s], curve)]: the figure eights the controller was configured to fly, from
        when (the sets at which its configured start changed). An acquisition far from the curve
        moves the curve flown, not the one configured, so the cross-track figures measure the
        distance to the curve the run was set to fly. For a schedule this is what
        :func:`kite_sim.analysis.scheduled_curves` gives ``kite-fly`` for a ROS run's bag."""
        first = self._start_curve
        return [(t, first if start == (first.azimuth, first.elevation) else first.moved(*start))
                for t, start in self._configured]

    def summary(self) -> dict[str, Any]:
        """The run's figures: status, J of (5.2) after settling, cycles, timing."""
        from kite_sim.analysis import tracking_summary

        cfg = self.config
        status = "completed" if self.plant.status == "running" else self.plant.status
        result: dict[str, Any] = {
            "status": status,
            "status_reason": self.plant.status_reason,
            "duration_s": self.now_ns / 1e9,
            "controller": cfg.settings.controller,
            "seed": cfg.settings.seed,
            "turbulence": reported_intensity(cfg.turbulence),
            "turbulence_model": cfg.turbulence.model,
            "correlation_rate": cfg.turbulence.correlation_rate,
            "latency": cfg.sensors.latency,
            "latency_jitter": cfg.sensors.latency_jitter,
            "actuation_latency": cfg.settings.actuation_latency,
            "reel_speed": cfg.settings.reel_speed,
            "tether_length_start_m": self.record.tether_length[0] if self.record.tether_length else None,
            "tether_length_end_m": self.plant.tether_length,
            "measurements": len(self.record.stamp_ns),
            "held_commands": sum(1 for s in self.record.status if s != "ok"),
            "stale_events": self.stale_events,
            "stale_commands": self.stale_commands,
            "plant_steps": self.plant.stats.steps,
        }
        result.update(reeling_summary(self.record, cfg.settings))
        if self.controller is not None:
            result.update(
                tracking_summary(
                    np.array(self.record.stamp_ns, dtype=np.int64) * 1e-9,
                    np.array(self.record.gamma),
                    np.array(self.record.reference),
                    np.array([t["corrected_path_length"] for t in self.record.tracking]),
                    np.array(self.record.steering),
                    self.controller.reference.length,
                    curve=self._configured_curves(),
                    gap_s=self.controller.config.measurement_timeout,
                )
            )
        else:  # open loop: nothing to track, but the summary keeps its keys
            result.update({"settle_s": None, "mean_tracking_error": None, "max_tracking_error": None, "cycles": None})
        if cfg.turbulence.model == "dryden":
            # grid fineness of the full model, which the config cannot check in advance
            result["turbulence_max_rate_times_step"] = self.wind.max_rate_times_step
            result["turbulence_coarse_segments"] = self.wind.coarse_segments
        if self.controller_wall_s:
            result["controller_step_us_median"] = float(np.median(self.controller_wall_s) * 1e6)
        if self.bridge is not None:
            result.update(self._bridge_summary())
        if hasattr(self.controller, "biased_plans"):  # the model-predictive supervisor's choices
            sup = self.controller
            result.update(supervisor_plans=sup.plans, supervisor_biased_plans=sup.biased_plans,
                          supervisor_failed_plans=sup.failed_plans, supervisor_dropped_plans=sup.dropped_plans)
        return result


def run_simulation(config: SimulationConfig, out_dir: str | Path | None = None, progress: bool = False,
                   plots: bool = True) -> dict[str, Any]:
    """Run one simulation; with ``out_dir`` write the run directory (summary, bag, plots)."""
    from kite_sim import rundir

    return rundir.run_to_directory(config, out_dir, progress=progress, plots=plots)
