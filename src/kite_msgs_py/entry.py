"""The console scripts' entry points: each program's ``main``, with one line instead of a
traceback when ROS 2 is not there to import.

kitetrack installs without ROS 2 (the ``ros`` extra brings the PyPI wheels; an installed ROS 2
Jazzy is found by ``source /opt/ros/jazzy/setup.bash``). The physics, the law, the in-process
runner and its bags need neither, but the nodes, the ROS transport of kite-fly, and the bag
tools that decode with rclpy do. Without them a program says so in one line, naming the
module it could not import and the two ways to provide it, and exits with status 2.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable

__all__ = ["ROS_MODULES", "missing_ros_module", "missing_ros_message"]

#: Top-level modules that come with ROS 2 (rclpy and the message packages kitetrack uses):
#: an ImportError for one of these is a missing ROS 2, not a bug.
ROS_MODULES = frozenset({
    "rclpy", "rpyutils", "rcl_interfaces", "builtin_interfaces", "std_msgs", "geometry_msgs",
    "nav_msgs", "sensor_msgs", "diagnostic_msgs", "rosgraph_msgs", "lifecycle_msgs",
    "unique_identifier_msgs", "action_msgs", "type_description_interfaces", "service_msgs",
})


def missing_ros_module(exc: BaseException) -> str | None:
    """The ROS 2 module whose import failed, if ``exc`` is that (else None)."""
    if isinstance(exc, ModuleNotFoundError) and exc.name:
        top = exc.name.split(".")[0]
        if top in ROS_MODULES:
            return exc.name
    return None


def missing_ros_message(program: str, module: str, alternative: str | None = None) -> str:
    """The one line a program prints when ``module`` (a part of ROS 2) cannot be imported;
    ``alternative``: what else the user can do without ROS, appended."""
    return (f"{program}: ROS 2 is not importable (no module named {module!r}): "
            "source /opt/ros/jazzy/setup.bash first, or install kitetrack with its ros extra "
            "(pip install -e '.[ros]', Python 3.11; docs/hardware.md, section 0)"
            + (f"; {alternative}" if alternative else ""))


def _entry(program: str, target: str) -> Callable[[], int]:
    module_name, _, attr = target.partition(":")

    def run() -> int:
        try:
            main = getattr(importlib.import_module(module_name), attr)
            return main()
        except ImportError as exc:
            module = missing_ros_module(exc)
            if module is None:
                raise
            print(missing_ros_message(program, module), file=sys.stderr)
            return 2

    run.__name__ = run.__qualname__ = program.replace("-", "_")
    run.__doc__ = f"``{program}``: {target}"
    return run


kite_fly = _entry("kite-fly", "kite_sim.cli.fly:main")
kite_sweep = _entry("kite-sweep", "kite_sim.cli.sweep:main")
kite_analyze = _entry("kite-analyze", "kite_sim.cli.analyze:main")
kite_controller = _entry("kite-controller", "kite_controller.node:main")
kite_plant = _entry("kite-plant", "kite_sim.nodes.plant_node:main")
kite_sensors = _entry("kite-sensors", "kite_sim.nodes.sensors_node:main")
kite_record = _entry("kite-record", "kite_sim.nodes.recorder:main")
kite_viz = _entry("kite-viz", "kite_sim.nodes.viz_node:main")
kite_replay = _entry("kite-replay", "kite_sim.replay:main")
kite_clock_bridge = _entry("kite-clock-bridge", "kite_sim.nodes.clock_bridge:main")
kite_nav_adapter = _entry("kite-nav-adapter", "kite_sim.nodes.nav_adapter:main")
kite_operator = _entry("kite-operator", "kite_sim.cli.operator:main")
