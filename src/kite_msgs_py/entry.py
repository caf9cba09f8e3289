"""The console scripts' entry points: each program's ``main``, with one line instead of a
traceback when ROS 2 is not there to import.

kitetrack installs without ROS 2 (the ``ros`` extra brings the PyPI wheels; an installed ROS 2
Jazzy is found by ``source /opt/ros/jazzy/setup.bash``). The physics, the law, the in-process
runner and its bags, kite-sweep, kite-analyze and kite-identify need neither; the nodes, kite-fly's ROS
transport, kite-replay and kite-operator do. Without them a program says so in one line,
naming the module it could not import and the two ways to provide it, and exits with status 2.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

__all__ = ["ROS_MODULES", "missing_ros_module", "missing_ros_message", "ros_unavailable"]

#: Top-level modules that come with ROS 2 (rclpy and the message packages kitetrack uses):
#: an ImportError for one of these is a missing ROS 2, not a bug.
ROS_MODULES = frozenset({
    "rclpy", "rpyutils", "rosidl_parser", "rosidl_runtime_py", "ament_index_python",
    "rcl_interfaces", "builtin_interfaces", "std_msgs", "geometry_msgs", "nav_msgs", "sensor_msgs",
    "diagnostic_msgs", "rosgraph_msgs", "lifecycle_msgs", "visualization_msgs",
    "unique_identifier_msgs", "action_msgs", "type_description_interfaces", "service_msgs",
})


def missing_ros_module(exc: BaseException) -> str | None:
    """The ROS 2 module whose import failed, if ``exc`` is that (else None): a module of
    :data:`ROS_MODULES` not found, or a compiled module inside one failing to load (rclpy's
    C extension, its libraries not found: a plain ImportError naming it without its package,
    its path inside the package). Any other ImportError, "cannot import name" from a module
    that loaded among them, is a bug to be seen whole, not a missing ROS 2."""
    if isinstance(exc, ModuleNotFoundError):
        if exc.name and exc.name.split(".")[0] in ROS_MODULES:
            return exc.name
        return None
    if isinstance(exc, ImportError) and exc.name and exc.path:
        path = Path(exc.path)
        compiled = any(path.name.endswith(suffix) for suffix in importlib.machinery.EXTENSION_SUFFIXES)
        package = next((p.name for p in path.parents if p.name in ROS_MODULES), None)
        if compiled and package is not None:
            return exc.name if exc.name.split(".")[0] == package else f"{package}.{exc.name}"
    return None


def missing_ros_message(program: str, module: str, alternative: str | None = None) -> str:
    """The one line a program prints when ``module`` (a part of ROS 2) cannot be imported;
    ``alternative``: what else the user can do without ROS, appended. When the package is
    there but the module in it does not load (a ROS 2 for another Python on PYTHONPATH, or its
    libraries not on LD_LIBRARY_PATH), the line says where the package is instead."""
    top = module.split(".")[0]
    try:
        spec = importlib.util.find_spec(top) if top != module else None
    except (ImportError, ValueError):  # a broken stub in sys.modules: say it is missing
        spec = None
    if spec is not None and spec.origin:
        line = (f"{program}: ROS 2's {module!r} does not load for Python {sys.version.split()[0]} "
                f"(the {top} at {Path(spec.origin).parent}): a ROS 2 for another Python on PYTHONPATH "
                "(do not source /opt/ros/jazzy where the 3.11 .venv with the wheels runs), or its "
                "libraries not on LD_LIBRARY_PATH; docs/hardware.md, section 0")
    else:
        line = (f"{program}: ROS 2 is not importable (no module named {module!r}): "
                "source /opt/ros/jazzy/setup.bash first, or install kitetrack with its ros extra "
                "(pip install -e '.[ros]', Python 3.11; docs/hardware.md, section 0)")
    return line + (f"; {alternative}" if alternative else "")


def ros_unavailable(program: str, modules: Iterable[str], alternative: str | None = None) -> str | None:
    """None when every module of ``modules`` imports, else :func:`missing_ros_message`'s line
    for the first that does not: for a program that asks before it starts (kite-fly, before it
    makes a run directory). An ImportError of another module is raised."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as exc:
            module = missing_ros_module(exc)
            if module is None:
                raise
            return missing_ros_message(program, module, alternative)
    return None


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
kite_identify = _entry("kite-identify", "kite_sim.cli.identify:main")
kite_controller = _entry("kite-controller", "kite_controller.node:main")
kite_plant = _entry("kite-plant", "kite_sim.nodes.plant_node:main")
kite_sensors = _entry("kite-sensors", "kite_sim.nodes.sensors_node:main")
kite_record = _entry("kite-record", "kite_sim.nodes.recorder:main")
kite_viz = _entry("kite-viz", "kite_sim.nodes.viz_node:main")
kite_replay = _entry("kite-replay", "kite_sim.replay:main")
kite_clock_bridge = _entry("kite-clock-bridge", "kite_sim.nodes.clock_bridge:main")
kite_nav_adapter = _entry("kite-nav-adapter", "kite_sim.nodes.nav_adapter:main")
kite_actuator_bridge = _entry("kite-actuator-bridge", "kite_sim.nodes.actuator_bridge:main")
kite_operator = _entry("kite-operator", "kite_sim.cli.operator:main")
