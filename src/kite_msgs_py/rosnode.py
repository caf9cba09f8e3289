"""What every kitetrack node shares with rclpy at start-up: initialising it with a one-line
reason instead of a traceback, and the parameters rclpy itself puts on a node.

Importing this module does not import rclpy; :func:`init_rclpy` does.
"""

from __future__ import annotations

__all__ = ["RCLPY_PARAMETERS", "is_rclpy_parameter", "rclpy_parameter_problem", "init_rclpy"]

#: Parameters rclpy declares on every node; no kitetrack configuration has them.
RCLPY_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def is_rclpy_parameter(name: str) -> bool:
    """Whether ``name`` is one of rclpy's own parameters (:data:`RCLPY_PARAMETERS`) rather
    than one of a kitetrack node's: how the sim nodes tell a typo from a parameter that is
    not theirs to refuse (kite-controller asks rclpy, ``has_parameter``, which also covers the
    QoS overrides it declares)."""
    return name in RCLPY_PARAMETERS


def rclpy_parameter_problem(node) -> str | None:
    """One line on the first of rclpy's own parameters (:data:`RCLPY_PARAMETERS`, booleans
    both) that ``node`` holds with another type, else None. A node made with
    ``automatically_declare_parameters_from_overrides`` declares ``-p use_sim_time:=maybe`` as
    the string it is, and rclpy's time source only logs an error and runs on the wall clock
    (kite-controller, which declares its own, refused it; the sim nodes, the recorder, the
    view and the adapter ran on; a review)."""
    for name in sorted(RCLPY_PARAMETERS):
        if node.has_parameter(name):
            value = node.get_parameter(name).value
            if not isinstance(value, bool):
                return f"parameter {name} = {value!r} has the wrong type: expected a boolean (true or false)"
    return None


def init_rclpy(args: list[str], **kwargs) -> str | None:
    """``rclpy.init(args=args, **kwargs)``; None when it worked, else why not in one line (a
    params file that is missing or not YAML, a malformed ``-p`` rule), without rcl's source
    locations, for a node's ``main`` to print and exit 2 instead of a traceback."""
    import rclpy

    try:
        rclpy.init(args=args, **kwargs)
    except RuntimeError as exc:  # rclpy's RCLError
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return text.split(", at /")[0].rstrip(". ") + " (ROS arguments)"
    return None
