"""ROS-free kite controllers: the adaptive turning-angle tracking law of thesis §4.2 and the
linear comparison law of §5.6, with the geometry (§4.2.1), the figure-eight reference (§5.2)
and the B-spline control-derivative networks they use.

The controllers only see :class:`kite_msgs_py.measurement.MeasurementSet` and their own
parameters, so the same objects fly the simulated plant and real hardware::

    ctrl = make_controller("adaptive", {"Gamma": 1e5})
    out = ctrl.update(measurement)   # -> ControllerOutput(steering=..., reference=..., status=...)

See ``docs/controller.md`` for the law as implemented and its deviations from the thesis.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .adaptive import AdaptiveController, AdaptiveControllerConfig
from .controller import OK, ControllerOutput, TrackingConfig, TrackingController
from .pi import PIController, PIControllerConfig
from .reference import FigureEight

__all__ = [
    "OK",
    "CONTROLLERS",
    "ControllerOutput",
    "TrackingConfig",
    "TrackingController",
    "AdaptiveController",
    "AdaptiveControllerConfig",
    "PIController",
    "PIControllerConfig",
    "FigureEight",
    "make_controller",
    "config_class",
]

#: name → (controller class, config class)
CONTROLLERS: dict[str, tuple[type[TrackingController], type[TrackingConfig]]] = {
    "adaptive": (AdaptiveController, AdaptiveControllerConfig),
    "pi": (PIController, PIControllerConfig),
}


def config_class(name: str) -> type[TrackingConfig]:
    """The config class of the controller called ``name`` ("adaptive" or "pi")."""
    try:
        return CONTROLLERS[name][1]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}") from None


def make_controller(name: str, config: Mapping[str, Any] | TrackingConfig | None = None) -> TrackingController:
    """Build the controller ``name`` from a validated config or a plain mapping (section
    ``controller``; unknown keys and out-of-range values raise ``ConfigError``)."""
    cls = config_class(name)
    if not isinstance(config, TrackingConfig):
        config = cls.from_dict(config or {})
    elif not isinstance(config, cls):
        raise TypeError(f"controller {name!r} needs a {cls.__name__}, not {type(config).__name__}")
    return CONTROLLERS[name][0](config)  # type: ignore[call-arg]
