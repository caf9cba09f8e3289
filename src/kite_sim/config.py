"""Typed configuration of the plant, with the thesis' values as defaults (§3.1.2, §3.2.3, §5.3).

Load from YAML with :meth:`PlantConfig.from_yaml`; every field is validated on load and a
bad value is refused with one line naming the field and its allowed range.
"""

from __future__ import annotations

import dataclasses
import math

from kite_msgs_py.config import Config, ConfigError, param
from kite_msgs_py.measurement import ns_from_seconds

__all__ = ["KiteConfig", "TetherConfig", "InitialStateConfig", "IntegratorConfig", "PlantConfig", "parse_link_outage",
           "LINK_LOST", "link_loses"]


@dataclasses.dataclass(frozen=True)
class KiteConfig(Config):
    """Point-mass kite of thesis §3.1.2."""

    section = "plant.kite"
    mass: float = param(13.0, gt=0.0, unit="kg", doc="kite mass without the control pod")
    area: float = param(11.0, gt=0.0, unit="m^2", doc="projected surface area S")
    span: float = param(6.0, gt=0.0, unit="m", doc="wing span b")
    oswald: float = param(0.7, gt=0.0, le=1.0, doc="span efficiency factor e")
    zero_lift_drag: float = param(0.075, ge=0.0, doc="C_D0")
    power_setting: float = param(0.01, ge=-0.5, le=0.5, unit="rad", doc="θ_p, initial value")
    steering_curve: str = param(
        "lift", choices=("lift", "thin_airfoil"), doc="C_S(u) = C_L(u) (thesis) or 2πu (§5.5)"
    )
    aerodynamics: bool = param(True, doc="aerodynamic forces on (off only for physics tests)")


@dataclasses.dataclass(frozen=True)
class TetherConfig(Config):
    """Tether of thesis §3.2: constraint, single spring-damper or point-mass chain."""

    section = "plant.tether"
    model: str = param("chain", choices=("chain", "spring_damper", "constraint"), doc="tether model")
    length: float = param(300.0, gt=0.0, unit="m", doc="initial unstretched length")
    elements: int = param(25, ge=1, le=400, doc="chain elements (chain model only)")
    min_element_length: float = param(0.5, gt=0.0, unit="m", doc="shortest allowed element")
    radius: float = param(0.002, gt=0.0, lt=0.1, unit="m", doc="Dyneema line radius")
    density: float = param(960.0, ge=0.0, unit="kg/m^3", doc="line material density")
    unit_stiffness: float = param(880_000.0, gt=0.0, unit="N", doc="k0; element k = k0/l0")
    unit_damping: float = param(30_000.0, ge=0.0, unit="N s", doc="c0; element c = c0/l0")
    drag_coefficient: float = param(1.22, ge=0.0, doc="cable drag coefficient C_D^t")
    drag: bool = param(True, doc="cable drag on (off only for physics tests)")
    pod_mass: float = param(7.0, ge=0.0, unit="kg", doc="control pod, on the node below the kite")
    split_factor: float = param(1.5, gt=1.0, le=4.0, doc="ground element splits above this × nominal")
    merge_factor: float = param(0.25, gt=0.0, lt=1.0, doc="ground element merges below this × nominal")
    max_elements: int = param(400, ge=1, le=2000, doc="cap on the element count during reel-out")

    @property
    def element_length(self) -> float:
        """Nominal rest length of one element [m]."""
        return self.length / self.n_elements

    @property
    def n_elements(self) -> int:
        return self.elements if self.model == "chain" else 1

    @property
    def mass_per_length(self) -> float:
        """Line mass per metre [kg/m]."""
        return self.density * math.pi * self.radius**2

    def check(self) -> None:
        if self.model == "chain" and self.length / self.elements < self.min_element_length:
            raise ConfigError(
                f"plant.tether.length = {self.length} m is shorter than {self.elements} elements of at least "
                f"plant.tether.min_element_length = {self.min_element_length} m"
            )
        # after a split the ground element holds (split − 1) nominal lengths and after a merge
        # (merge + 1): both must sit between the thresholds, or the element would flip back
        if self.merge_factor >= self.split_factor - 1.0:
            raise ConfigError(
                f"plant.tether.merge_factor = {self.merge_factor} is out of range: must be < "
                f"plant.tether.split_factor − 1 = {self.split_factor - 1.0:.12g} for hysteresis"
            )
        if self.model == "chain" and self.elements > self.max_elements:
            raise ConfigError(
                f"plant.tether.elements = {self.elements} is out of range: must be <= plant.tether.max_elements"
                f" = {self.max_elements}"
            )


@dataclasses.dataclass(frozen=True)
class InitialStateConfig(Config):
    """Where the kite starts: straight tether at rest length, kite at (azimuth, elevation)."""

    section = "plant.initial"
    elevation: float = param(math.radians(30.0), gt=0.0, lt=math.pi / 2, unit="rad", doc="kite elevation")
    azimuth: float = param(0.0, ge=-math.pi, le=math.pi, unit="rad", doc="kite azimuth from +x (downwind)")
    speed: float = param(0.0, ge=0.0, le=100.0, unit="m/s", doc="initial kite speed (tangential)")
    heading: float = param(
        0.0, ge=-2 * math.pi, le=2 * math.pi, unit="rad", doc="direction of the initial velocity: angle from e1 (4.1)"
    )


@dataclasses.dataclass(frozen=True)
class IntegratorConfig(Config):
    """Adaptive L-stable TR-BDF2 (ESDIRK) integrator with Newton iterations."""

    section = "plant.integrator"
    rtol: float = param(1e-4, gt=0.0, lt=1.0, doc="relative tolerance")
    atol_position: float = param(1e-3, gt=0.0, unit="m", doc="absolute position tolerance")
    atol_velocity: float = param(1e-3, gt=0.0, unit="m/s", doc="absolute velocity tolerance")
    max_step: float = param(0.05, gt=0.0, le=1.0, unit="s", doc="largest step")
    initial_step: float = param(1e-3, gt=0.0, unit="s", doc="first trial step")

    def check(self) -> None:
        if self.initial_step > self.max_step:
            raise ConfigError(f"plant.integrator.initial_step = {self.initial_step!r} is out of range: must be <= "
                              f"plant.integrator.max_step = {self.max_step!r} [s]")


@dataclasses.dataclass(frozen=True)
class PlantConfig(Config):
    """The whole plant: kite, tether, initial state, integrator, environment constants."""

    section = "plant"
    kite: KiteConfig = dataclasses.field(default_factory=KiteConfig)
    tether: TetherConfig = dataclasses.field(default_factory=TetherConfig)
    initial: InitialStateConfig = dataclasses.field(default_factory=InitialStateConfig)
    integrator: IntegratorConfig = dataclasses.field(default_factory=IntegratorConfig)
    gravity: float = param(9.81, ge=0.0, le=30.0, unit="m/s^2", doc="gravitational acceleration")
    air_density: float = param(1.225, gt=0.0, le=2.0, unit="kg/m^3", doc="ρ")
    ground_contact: bool = param(True, doc="end the run when the kite touches z = 0 (off only for hanging tests)")


#: which way a link outage loses (``simulation.link_lost``, kite-clock-bridge's ``link.lost``):
#: both ways; ``data``, the kite's sets to the ground controller only; ``commands``, its
#: commands (and telemetry) to the kite only
LINK_LOST = ("both", "data", "commands")


def link_loses(lost: str, way: str) -> bool:
    """Whether an outage that loses ``lost`` (one of :data:`LINK_LOST`) loses ``way`` ("data"
    or "commands")."""
    return lost in ("both", way)


def parse_link_outage(text: str, name: str = "simulation.link_outage") -> tuple[int, int] | None:
    """``'START:END'`` [s] as (start, end) [ns], START >= 0 and END > START; None for ''.
    ConfigError (one line) otherwise. (The in-process loop's ``simulation.link_outage`` and
    kite-clock-bridge's ``link.outage``: here, where both import it without the runner.)"""
    if not text.strip():
        return None
    try:
        start, end = (float(part) for part in text.split(":"))
    except ValueError:
        raise ConfigError(f"{name} = {text!r} is not allowed: must be 'START:END' in s of sim time (e.g. '40:70')") \
            from None
    if not (math.isfinite(start) and math.isfinite(end) and 0.0 <= start < end <= 1e6):
        raise ConfigError(f"{name} = {text!r} is out of range: must be 0 <= START < END <= 1e6 [s]")
    return ns_from_seconds(start), ns_from_seconds(end)
