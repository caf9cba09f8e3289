"""kitetrack as a ROS 2 package for a colcon workspace (``ros/kitetrack``): what ``colcon
build``, ``ros2 run`` and ``ros2 launch`` read of it agrees with the pip distribution it runs.

colcon is not a dependency of the suite; ``scripts/check_colcon.sh`` builds the package in a
workspace of its own and starts its programs (docs/hardware.md, "A colcon workspace"). These
tests check what that build installs from: package.xml's version and dependencies, setup.py's
programs and files, the programs' entry points, the launch file's executables and the example
parameter files, which the real nodes read.
"""

from __future__ import annotations

import ast
import runpy
import sys
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from kite_msgs_py import entry

REPO = Path(__file__).resolve().parent.parent
PACKAGE_DIR = REPO / "ros" / "kitetrack"
PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


@pytest.fixture
def programs(monkeypatch):
    """kitetrack_ros.programs, imported from the package's source as colcon installs it."""
    monkeypatch.syspath_prepend(str(PACKAGE_DIR))
    monkeypatch.delitem(sys.modules, "kitetrack_ros.programs", raising=False)
    monkeypatch.delitem(sys.modules, "kitetrack_ros", raising=False)
    from kitetrack_ros import programs

    return programs


def _setup_kwargs(monkeypatch) -> dict:
    """The keyword arguments ros/kitetrack/setup.py gives setuptools.setup (run in its directory,
    as colcon runs it)."""
    import setuptools

    got = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kwargs: got.update(kwargs))
    monkeypatch.chdir(PACKAGE_DIR)
    runpy.run_path(str(PACKAGE_DIR / "setup.py"), run_name="__main__")
    return got


def _imported_top_modules(root: Path) -> set[str]:
    names = set()
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names


def test_package_xml_names_the_package_its_version_and_every_ros_package_the_code_imports():
    root = ET.parse(PACKAGE_DIR / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "kitetrack"
    assert root.findtext("version") == PROJECT["version"]
    assert root.findtext("license") == PROJECT["license"]
    assert root.findtext("export/build_type") == "ament_python"
    depends = {e.text for e in root.findall("exec_depend")}
    # the ROS 2 packages that come with rclpy's own install (rpyutils, rosidl_*, ...) are
    # rclpy's dependencies, not kitetrack's
    ros_imports = (_imported_top_modules(REPO / "src") & entry.ROS_MODULES) - {
        "rpyutils", "rosidl_parser", "rosidl_runtime_py", "ament_index_python"}
    assert ros_imports == {"rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "geometry_msgs",
                           "sensor_msgs", "nav_msgs", "diagnostic_msgs", "visualization_msgs", "rosgraph_msgs",
                           "lifecycle_msgs"}
    assert ros_imports <= depends
    launch_imports = _imported_top_modules(PACKAGE_DIR / "launch")
    assert launch_imports == {"launch", "launch_ros"} and launch_imports <= depends


def test_setup_installs_every_pip_program_into_lib_kitetrack_and_the_share_files(monkeypatch):
    kwargs = _setup_kwargs(monkeypatch)
    assert kwargs["version"] == PROJECT["version"]
    assert kwargs["name"] != PROJECT["name"]  # two distributions of one name on sys.path: either is found
    scripts = dict(line.split(" = ") for line in kwargs["entry_points"]["console_scripts"])
    assert scripts == {name: "kitetrack_ros.programs:" + target.split(":")[1]
                       for name, target in PROJECT["scripts"].items()}
    assert len(scripts) == 12
    cfg = (PACKAGE_DIR / "setup.cfg").read_text()
    assert "install_scripts=$base/lib/kitetrack" in cfg and "script_dir=$base/lib/kitetrack" in cfg
    files = {dest: sorted(srcs) for dest, srcs in kwargs["data_files"]}
    assert files == {
        "share/ament_index/resource_index/packages": ["resource/kitetrack"],
        "share/kitetrack": ["package.xml"],
        "share/kitetrack/launch": ["launch/kite.launch.py"],
        "share/kitetrack/config": ["config/controller.yaml", "config/nav_adapter.yaml"],
    }
    for srcs in files.values():
        assert all((PACKAGE_DIR / s).is_file() for s in srcs)


def test_setup_refuses_a_program_that_is_not_a_kite_msgs_py_entry_function(monkeypatch):
    bad = dict(PROJECT, scripts={"kite-x": "kite_sim.cli.fly:main"})
    import setuptools

    monkeypatch.setattr(setuptools, "setup", lambda **kwargs: None)
    monkeypatch.chdir(PACKAGE_DIR)
    module = runpy.run_path(str(PACKAGE_DIR / "setup.py"))
    with pytest.raises(SystemExit) as exc:
        module["console_scripts"](bad)
    assert str(exc.value) == (f"setup.py: kite-x = 'kite_sim.cli.fly:main' in {REPO / 'pyproject.toml'}: "
                              "expected kite_msgs_py.entry:<function>")


def test_a_program_runs_the_entry_function_of_its_name(programs, monkeypatch):
    monkeypatch.setattr(entry, "kite_controller", lambda: 7)
    run = programs.kite_controller
    assert run.__name__ == "kite_controller"
    assert run() == 7
    for target in PROJECT["scripts"].values():
        assert callable(getattr(entry, target.split(":")[1]))


def test_a_python_that_cannot_import_kitetrack_gets_one_line_and_status_2(programs, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "kite_msgs_py.entry", None)  # import raises ModuleNotFoundError
    assert programs.kite_controller() == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"kitetrack: this Python ({sys.executable}) cannot import kitetrack (")
    assert err[0].endswith("build with that Python (python -m colcon build; docs/hardware.md, "
                           "\"A colcon workspace\")")


def test_a_program_the_installed_kitetrack_does_not_have_gets_one_line_and_status_2(programs, capsys):
    assert programs.kite_levitate() == 2
    assert capsys.readouterr().err.strip() == (
        "kitetrack: kite_msgs_py.entry has no program 'kite_levitate': the workspace was built from another "
        "kitetrack than the one installed; rebuild it (colcon build)")
    with pytest.raises(AttributeError):
        programs._private  # noqa: B018 (not a program)


def _launch_calls(name: str) -> list[ast.Call]:
    tree = ast.parse((PACKAGE_DIR / "launch" / "kite.launch.py").read_text())
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == name]


def _keywords(call: ast.Call) -> dict[str, ast.AST]:
    return {k.arg: k.value for k in call.keywords}


def test_the_launch_file_starts_installed_programs_with_its_declared_arguments():
    nodes = [_keywords(c) for c in _launch_calls("Node")]
    assert [ast.literal_eval(n["executable"]) for n in nodes] == ["kite-controller", "kite-nav-adapter", "kite-record"]
    assert all(ast.unparse(n["package"]) == "PACKAGE" for n in nodes)
    assert {ast.literal_eval(n["executable"]) for n in nodes} <= set(PROJECT["scripts"])
    declared = {ast.literal_eval(c.args[0]) for c in _launch_calls("DeclareLaunchArgument")}
    used = {ast.literal_eval(c.args[0]) for c in _launch_calls("LaunchConfiguration")}
    assert used == declared == {"namespace", "controller_params", "adapter", "adapter_params", "record",
                                "record_out"}
    # the default parameter files are the package's config files
    defaults = {ast.literal_eval(c.args[0]): _keywords(c)["default_value"] for c in _launch_calls("DeclareLaunchArgument")}
    for arg, file in (("controller_params", "controller.yaml"), ("adapter_params", "nav_adapter.yaml")):
        assert f"'{file}'" in ast.unparse(defaults[arg]) and (PACKAGE_DIR / "config" / file).is_file()


def _flat(params: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in params.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


@pytest.fixture
def params_context(monkeypatch):
    """An rclpy context of its own initialised with ``--params-file FILE`` (as launch_ros and
    ``--ros-args`` start a node), shut down afterwards."""
    rclpy = pytest.importorskip("rclpy")
    from ros_domains import next_domain

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    made = []

    def init(path: Path):
        context = rclpy.Context()
        rclpy.init(args=["--ros-args", "--params-file", str(path)], context=context, domain_id=next_domain())
        made.append(context)
        return context

    yield init
    for context in made:
        rclpy.try_shutdown(context=context)


@pytest.mark.ros
def test_the_example_controller_parameters_are_what_the_controller_node_reads(params_context):
    from kite_controller.node import NODE_NAME, ControllerNode

    path = PACKAGE_DIR / "config" / "controller.yaml"
    (key, body), = yaml.safe_load(path.read_text()).items()
    assert key == f"/**/{NODE_NAME}"
    values = body["ros__parameters"]
    node = ControllerNode(context=params_context(path))
    try:
        for name, value in values.items():
            assert node.get_parameter(name).value == value, name
        config = node.config
        for name in ("kite_mass", "kite_area", "steering_limit", "on_stale", "reference_elevation",
                     "dead_time_source"):
            assert getattr(config, name) == values[name]
        assert values["autostart"] is False and values["on_stale"] == "neutral"  # not the defaults
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_the_example_adapter_parameters_are_what_the_adapter_node_reads(params_context):
    from rclpy.node import Node

    from kite_sim.nodes import NODE_OPTIONS
    from kite_sim.nodes.nav_adapter import NODE_NAME, NavAdapterNode

    path = PACKAGE_DIR / "config" / "nav_adapter.yaml"
    (key, body), = yaml.safe_load(path.read_text()).items()
    assert key == f"/**/{NODE_NAME}"
    values = _flat(body["ros__parameters"])
    node = Node(NODE_NAME, context=params_context(path), **NODE_OPTIONS)
    try:
        adapter = NavAdapterNode(stop=None, node=node)
        assert values["adapter.nav_frame"] == "map"  # not the default: the file was read
        for name, value in values.items():
            section, field = name.split(".")
            assert section == "adapter"
            got = getattr(adapter.config, field)
            assert (list(got) if isinstance(got, tuple) else got) == value, name
    finally:
        node.destroy_node()
