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
import os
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


def _run_setup(monkeypatch) -> tuple[dict, dict]:
    """ros/kitetrack/setup.py run in its directory, as colcon runs it: the keyword arguments it
    gives setuptools.setup, and its module namespace."""
    import setuptools

    got = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kwargs: got.update(kwargs))
    monkeypatch.chdir(PACKAGE_DIR)
    namespace = runpy.run_path(str(PACKAGE_DIR / "setup.py"), run_name="__main__")
    return got, namespace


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
    kwargs, _ = _run_setup(monkeypatch)
    assert kwargs["version"] == PROJECT["version"]
    assert kwargs["name"] == "kitetrack"  # the ROS package's: colcon undoes a --symlink-install build by it
    scripts = dict(line.split(" = ") for line in kwargs["entry_points"]["console_scripts"])
    assert scripts == {name: "kitetrack_ros.programs:" + target.split(":")[1]
                       for name, target in PROJECT["scripts"].items()}
    assert len(scripts) == 14
    assert kwargs["extras_require"] == {"test": ["pytest"]}  # colcon test runs test/ with pytest
    assert kwargs["packages"] == ["kitetrack_ros"]  # test/ is not installed
    cfg = (PACKAGE_DIR / "setup.cfg").read_text()
    assert "[tool:pytest]\ntestpaths = test" in cfg  # not the root pyproject's testpaths: the whole suite
    assert "install_scripts=$base/lib/kitetrack" in cfg and "script_dir=$base/lib/kitetrack" in cfg
    files = {dest: sorted(srcs) for dest, srcs in kwargs["data_files"]}
    assert files == {
        "share/ament_index/resource_index/packages": ["resource/kitetrack"],
        "share/kitetrack": ["package.xml"],
        "share/kitetrack/launch": ["launch/kite.launch.py", "launch/onboard.launch.py"],
        "share/kitetrack/config": ["config/actuator_bridge.yaml", "config/controller.yaml",
                                   "config/controller_fallback.yaml", "config/nav_adapter.yaml"],
    }
    for srcs in files.values():
        assert all((PACKAGE_DIR / s).is_file() for s in srcs)


def test_setup_refuses_a_program_that_is_not_a_kite_msgs_py_entry_function(monkeypatch):
    bad = dict(PROJECT, scripts={"kite-x": "kite_sim.cli.fly:main"})
    _, module = _run_setup(monkeypatch)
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


class _Substitution:
    """The stub launch's substitutions: ``perform(values)`` with the launch arguments' values."""

    made: list = []

    def __init__(self, *args) -> None:
        self.args = args
        _Substitution.made.append(self)


class _LaunchConfiguration(_Substitution):
    def perform(self, values: dict) -> str:
        return values[self.args[0]]


class _PathJoinSubstitution(_Substitution):
    def perform(self, values: dict) -> str:
        return os.path.join(*(_perform(p, values) for p in self.args[0]))


class _FindPackageShare(_Substitution):
    def perform(self, values: dict) -> str:
        assert self.args[0] == "kitetrack"
        return values["<share>"]


def _perform(x, values: dict) -> str:
    """A launch argument value: text, a substitution, or a list of them joined (as launch does)."""
    if isinstance(x, str):
        return x
    if isinstance(x, _Substitution):
        return x.perform(values)
    return "".join(_perform(p, values) for p in x)


class _Action:
    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


class _IfCondition(_Action):
    def evaluate(self, values: dict) -> bool:
        text = _perform(self.args[0], values).strip().lower()
        assert text in ("true", "false", "1", "0"), text  # launch refuses anything else
        return text in ("true", "1")


class _Context:
    def __init__(self, values: dict) -> None:
        self.launch_configurations = values


def _launch_description(monkeypatch, file: str = "kite.launch.py"):
    """ros/kitetrack/launch/<file>'s description (kite.launch.py: the ground station's), built
    on a stub of the launch and launch_ros APIs it uses (neither is on PyPI): the actions with
    their arguments."""
    import types

    stubs = {
        "launch": {"LaunchDescription": lambda entities: list(entities)},
        "launch.actions": {"DeclareLaunchArgument": type("DeclareLaunchArgument", (_Action,), {}),
                           "OpaqueFunction": type("OpaqueFunction", (_Action,), {}),
                           "Shutdown": type("Shutdown", (_Action,), {})},
        "launch.conditions": {"IfCondition": _IfCondition},
        "launch.substitutions": {"LaunchConfiguration": _LaunchConfiguration,
                                 "PathJoinSubstitution": _PathJoinSubstitution},
        "launch_ros": {}, "launch_ros.actions": {"Node": type("Node", (_Action,), {})},
        "launch_ros.substitutions": {"FindPackageShare": _FindPackageShare},
    }
    for name, attrs in stubs.items():
        monkeypatch.setitem(sys.modules, name, types.SimpleNamespace(**attrs))
    _Substitution.made = []
    module = runpy.run_path(str(PACKAGE_DIR / "launch" / file))
    return module, module["generate_launch_description"]()


def _values(actions, **given) -> dict:
    values = {"<share>": str(PACKAGE_DIR)}
    for a in actions:
        if type(a).__name__ == "DeclareLaunchArgument":
            values[a.args[0]] = _perform(a.kwargs["default_value"], values)
    unknown = set(given) - set(values)
    assert not unknown, f"not launch arguments: {unknown}"
    return {**values, **given}


def _namespace(pushed: str | None, namespace: str) -> str:
    """launch_ros' namespace of a Node: a relative one under the namespace an including launch
    file pushed (``ros_namespace``, PushROSNamespace), made absolute, no trailing slash; an
    absolute one as it is (launch_ros.utilities.namespace_utils)."""
    if pushed and not namespace.startswith("/"):
        namespace = pushed.rstrip("/") + "/" + namespace if namespace else pushed
    namespace = "/" + namespace.lstrip("/")
    return namespace.rstrip("/") or "/"


def _command(node: _Action, values: dict) -> list[str] | None:
    """The command line launch_ros (Jazzy) makes of a Node action: the program, its
    ``arguments``, ``--ros-args`` and its ``ros_arguments``, then ``--ros-args`` with the
    namespace, the ``parameters`` files and the remappings; None when its condition is false.
    Not emulated: global parameters and remappings of an including launch file (SetParameter,
    SetRemap), which launch_ros puts after the namespace."""
    kw = node.kwargs
    if "condition" in kw and not kw["condition"].evaluate(values):
        return None
    cmd = [_perform(kw["executable"], values), *(_perform(a, values) for a in kw.get("arguments", []))]
    if "ros_arguments" in kw:
        cmd += ["--ros-args", *(_perform(a, values) for a in kw["ros_arguments"])]
    cmd += ["--ros-args"]
    if "namespace" in kw:
        cmd += ["-r", "__ns:=" + _namespace(values.get("ros_namespace"), _perform(kw["namespace"], values))]
    for file in kw.get("parameters", []):
        cmd += ["--params-file", _perform(file, values)]
    for source, target in kw.get("remappings", []):
        cmd += ["-r", f"{_perform(source, values)}:={_perform(target, values)}"]
    return cmd


def test_the_launch_file_starts_the_controller_with_its_parameters_file_and_the_others_on_request(monkeypatch):
    module, actions = _launch_description(monkeypatch)
    declared = [a.args[0] for a in actions if type(a).__name__ == "DeclareLaunchArgument"]
    used = {s.args[0] for s in _Substitution.made if isinstance(s, _LaunchConfiguration)}
    assert used == set(declared) == {"namespace", "controller_params", "adapter", "adapter_params", "odometry_topic",
                                     "imu_topic", "wind_topic", "viz", "record", "record_out"}
    nodes = [a for a in actions if type(a).__name__ == "Node"]
    assert all(n.kwargs["package"] == "kitetrack" for n in nodes)
    assert {_perform(n.kwargs["executable"], {}) for n in nodes} <= set(PROJECT["scripts"])

    defaults = _values(actions)
    config = PACKAGE_DIR / "config"
    assert [_command(n, defaults) for n in nodes] == [
        ["kite-controller", "--ros-args", "--params-file", str(config / "controller.yaml"), "--ros-args", "-r",
         "__ns:=/kite1"], None, None, None]
    flight = _values(actions, namespace="kite2", controller_params="/site/kite2.yaml", adapter="true",
                     adapter_params="/site/ins.yaml", odometry_topic="/ins/odometry", imu_topic="/ins/imu",
                     wind_topic="/station/wind", viz="1", record="True", record_out="flights/kite2")
    # a relative namespace goes under the one an including launch file pushed, an absolute one does not
    controller = nodes[0]
    assert _command(controller, {**defaults, "ros_namespace": "/site"})[-1] == "__ns:=/site/kite1"
    assert _command(controller, {**defaults, "namespace": "/kite1", "ros_namespace": "/site"})[-1] == "__ns:=/kite1"
    assert _command(controller, {**defaults, "namespace": "kite1/"})[-1] == "__ns:=/kite1"
    assert [_perform(n.kwargs["executable"], {}) for n in nodes] == ["kite-controller", "kite-nav-adapter", "kite-viz",
                                                                      "kite-record"]
    assert [_command(n, flight) for n in nodes] == [
        ["kite-controller", "--ros-args", "--params-file", "/site/kite2.yaml", "--ros-args", "-r", "__ns:=/kite2"],
        ["kite-nav-adapter", "--ros-args", "--params-file", "/site/ins.yaml", "--ros-args", "-r", "__ns:=/kite2",
         "-r", "nav/odometry:=/ins/odometry", "-r", "nav/imu:=/ins/imu", "-r", "nav/wind:=/station/wind"],
        ["kite-viz", "--ros-args", "-r", "__ns:=/kite2"],
        ["kite-record", "--out", "flights/kite2", "--topics", "all", "--ros-args", "-r", "__ns:=/kite2"]]
    # not launch_ros' `parameters`: a missing file there is a warning and a node on its defaults
    assert not any("parameters" in n.kwargs for n in nodes)
    # the controller's end ends the launch (the recorder closes its bag); the recorder's does not
    assert [type(n.kwargs.get("on_exit")).__name__ for n in nodes] == ["Shutdown", "NoneType", "NoneType", "NoneType"]
    # what each program takes before --ros-args
    from kite_sim.nodes import node_args
    from kite_sim.nodes.recorder import make_parser

    own = make_parser().parse_args(node_args(_command(nodes[3], flight)[1:])[0])
    assert (own.out, own.topics) == ("flights/kite2", ["all"])
    assert all(node_args(_command(n, flight)[1:])[0] == [] for n in nodes[:3])


def test_the_onboard_launch_file_starts_the_bridge_the_fallback_and_on_request_the_adapter(monkeypatch):
    """onboard.launch.py, the kite's own computer: kite-actuator-bridge (its output remapped
    onto the actuator's topic, its end the launch's), the fallback controller
    (kite-controller --role fallback, before --ros-args, as its main reads it) and, with
    adapter:=true, kite-nav-adapter, each with its parameters file as a ROS argument."""
    _, actions = _launch_description(monkeypatch, "onboard.launch.py")
    declared = [a.args[0] for a in actions if type(a).__name__ == "DeclareLaunchArgument"]
    used = {s.args[0] for s in _Substitution.made if isinstance(s, _LaunchConfiguration)}
    assert used == set(declared) == {"namespace", "bridge_params", "actuator_topic", "fallback", "fallback_params",
                                     "adapter", "adapter_params", "odometry_topic", "imu_topic", "wind_topic"}
    nodes = [a for a in actions if type(a).__name__ == "Node"]
    config = PACKAGE_DIR / "config"
    defaults = _values(actions)
    assert [_command(n, defaults) for n in nodes] == [
        ["kite-actuator-bridge", "--ros-args", "--params-file", str(config / "actuator_bridge.yaml"), "--ros-args",
         "-r", "__ns:=/kite1", "-r", "actuator/command:=steering_controller/commands"],
        ["kite-controller", "--role", "fallback", "--ros-args", "--params-file", str(config / "controller_fallback.yaml"),
         "--ros-args", "-r", "__ns:=/kite1"],
        None]
    site = _values(actions, namespace="kite2", fallback="false", adapter="true", adapter_params="/site/ins.yaml",
                   odometry_topic="/ins/odometry")
    assert [_command(n, site) for n in nodes][1:] == [None, [
        "kite-nav-adapter", "--ros-args", "--params-file", "/site/ins.yaml", "--ros-args", "-r", "__ns:=/kite2",
        "-r", "nav/odometry:=/ins/odometry", "-r", "nav/imu:=nav/imu", "-r", "nav/wind:=nav/wind"]]
    assert [type(n.kwargs.get("on_exit")).__name__ for n in nodes] == ["Shutdown", "NoneType", "NoneType"]
    assert not any("parameters" in n.kwargs for n in nodes)
    # the fallback's main takes the role from before --ros-args
    from kite_controller.node import _role
    from kite_sim.nodes import node_args

    assert _role(node_args(_command(nodes[1], defaults)[1:])[0]) == ("fallback", "")


def test_the_fallback_example_flies_the_controller_example_under_its_own_node_name():
    """config/controller_fallback.yaml is controller.yaml's entry under the fallback's node name
    (rcl's parameter files have no YAML aliases to share one), every value the same but
    stale_command_limit: the ground controller's stops its held commands so that the bridge
    flies the fallback through a link that lost the kite's data; the fallback, the kite's last
    controller, holds through any gap."""
    import yaml

    primary = yaml.safe_load((PACKAGE_DIR / "config" / "controller.yaml").read_text())
    fallback = yaml.safe_load((PACKAGE_DIR / "config" / "controller_fallback.yaml").read_text())
    assert list(primary) == ["/**/kite_controller"] and list(fallback) == ["/**/kite_controller_fallback"]
    own = fallback["/**/kite_controller_fallback"]["ros__parameters"]
    ground = primary["/**/kite_controller"]["ros__parameters"]
    assert own.pop("stale_command_limit") == 0.0 and ground.pop("stale_command_limit") == 0.5
    assert own == ground


def test_the_launch_file_refuses_a_recorder_without_a_bag_directory(monkeypatch):
    module, actions = _launch_description(monkeypatch)
    check, = [a.kwargs["function"] for a in actions if type(a).__name__ == "OpaqueFunction"]
    assert check(_Context(_values(actions))) == []
    assert check(_Context(_values(actions, record="true", record_out="flights/x"))) == []
    with pytest.raises(RuntimeError, match=r"^record:=true needs record_out:=DIR, the bag directory kite-record "
                                           r"writes$"):
        check(_Context(_values(actions, record="true")))


@pytest.fixture
def launched_context(monkeypatch):
    """An rclpy context of its own initialised with the ROS arguments the launch file gives
    the node of ``executable`` (its default arguments), shut down afterwards."""
    rclpy = pytest.importorskip("rclpy")
    from ros_domains import next_domain

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    made = []

    def init(executable: str, **launch_arguments):
        _, actions = _launch_description(monkeypatch)
        node, = [a for a in actions if type(a).__name__ == "Node" and a.kwargs["executable"] == executable]
        cmd = _command(node, _values(actions, **launch_arguments))
        context = rclpy.Context()
        rclpy.init(args=cmd, context=context, domain_id=next_domain())
        made.append(context)
        return context

    yield init
    for context in made:
        rclpy.try_shutdown(context=context)


@pytest.mark.ros
def test_the_launched_controller_reads_the_example_parameters_in_its_namespace(launched_context):
    from kite_controller.node import NODE_NAME, ControllerNode

    path = PACKAGE_DIR / "config" / "controller.yaml"
    (key, body), = yaml.safe_load(path.read_text()).items()
    assert key == f"/**/{NODE_NAME}"
    values = body["ros__parameters"]
    node = ControllerNode(context=launched_context("kite-controller"))
    try:
        assert node.get_fully_qualified_name() == "/kite1/kite_controller"
        for name, value in values.items():
            assert node.get_parameter(name).value == value, name
        config = node.config
        for name in ("kite_mass", "kite_area", "steering_limit", "on_stale", "reference_elevation",
                     "dead_time_source"):
            assert getattr(config, name) == values[name]
        # on_stale not the default; autostart false, the default too, written out in the file
        assert values["autostart"] is False and node.get_parameter("autostart").value is False
        assert values["on_stale"] == "neutral"
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_the_launched_adapter_reads_the_example_parameters_and_the_drivers_topics(launched_context):
    from rclpy.node import Node

    from kite_sim.nodes import NODE_OPTIONS, flatten
    from kite_sim.nodes.nav_adapter import NODE_NAME, NavAdapterNode

    path = PACKAGE_DIR / "config" / "nav_adapter.yaml"
    (key, body), = yaml.safe_load(path.read_text()).items()
    assert key == f"/**/{NODE_NAME}"
    values = flatten(body["ros__parameters"])
    node = Node(NODE_NAME, context=launched_context("kite-nav-adapter", adapter="true", odometry_topic="/ins/odom"),
                **NODE_OPTIONS)
    try:
        adapter = NavAdapterNode(stop=None, node=node)
        assert node.get_fully_qualified_name() == "/kite1/kite_nav_adapter"
        assert node.resolve_topic_name("nav/odometry") == "/ins/odom"
        assert node.resolve_topic_name("nav/imu") == "/kite1/nav/imu"
        assert values["adapter.nav_frame"] == "map"  # not the default: the file was read
        for name, value in values.items():
            section, field = name.split(".")
            assert section == "adapter"
            got = getattr(adapter.config, field)
            assert (list(got) if isinstance(got, tuple) else got) == value, name
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_the_example_bridge_parameters_are_what_the_bridge_reads_and_its_defaults_written_out(monkeypatch):
    """config/actuator_bridge.yaml, given to kite-actuator-bridge as its --params-file in a
    namespace: every value read as written; they are the library's defaults, written out to
    edit (scale and offset are the actuator's)."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.node import Node

    from kite_msgs_py.actuator import ActuatorBridgeConfig
    from kite_sim.nodes import NODE_OPTIONS, flatten
    from kite_sim.nodes.actuator_bridge import NODE_NAME, ActuatorBridgeNode
    from ros_domains import next_domain

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    path = PACKAGE_DIR / "config" / "actuator_bridge.yaml"
    (key, body), = yaml.safe_load(path.read_text()).items()
    assert key == f"/**/{NODE_NAME}"
    values = flatten(body["ros__parameters"])
    context = rclpy.Context()
    rclpy.init(args=["kite-actuator-bridge", "--ros-args", "--params-file", str(path), "-r", "__ns:=/kite1"],
               context=context, domain_id=next_domain())
    try:
        node = Node(NODE_NAME, context=context, **NODE_OPTIONS)
        try:
            bridge = ActuatorBridgeNode(stop=None, node=node)
            assert node.get_fully_qualified_name() == "/kite1/kite_actuator_bridge"
            assert {f"bridge.{k}" for k in ActuatorBridgeConfig().to_dict()} == set(values)
            for name, value in values.items():
                assert getattr(bridge.config, name.split(".")[1]) == value, name
            assert bridge.config == ActuatorBridgeConfig()
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_every_program_s_help_into_a_closed_pipe_is_no_traceback():
    """A review: `kite-viz --help | head` ended in a BrokenPipeError traceback. Every program's
    --help written to a pipe whose reader is gone (as `| head` leaves it) exits 0, silently."""
    import subprocess

    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    bin_dir = Path(sys.executable).parent
    for name in sorted(scripts):
        read, write = os.pipe()
        os.close(read)  # the reader is gone before the first write
        try:
            done = subprocess.run([str(bin_dir / name), "--help"], stdout=write, stderr=subprocess.PIPE, text=True,
                                  timeout=120)
        finally:
            os.close(write)
        assert done.returncode == 0 and "Traceback" not in done.stderr, (name, done.returncode, done.stderr[-800:])


def test_a_parameters_file_with_no_entry_for_the_node_is_found_by_rcl_s_matching_rule(tmp_path):
    """A walkthrough: a mistyped node name in a parameters file (/**/kite_actuator_brigde)
    made the node ignore the whole file without a word. params_file_problem applies rcl's
    rule (/** any namespaces or none, * one name) and names the file, its keys and the fix;
    each example file has its node's entry."""
    from kite_msgs_py.rosnode import _key_matches, params_file_problem

    node = "/site/kite1/kite_controller"
    for key in ("/**", "/**/kite_controller", "/site/kite1/kite_controller", "/site/*/kite_controller", "/**/kite_*",
                "/site/**"):
        assert _key_matches(key, node), key
    for key in ("/kite1/kite_controller", "/**/kite_controler", "kite_controller", "/site/*", "/*/kite_controller"):
        assert not _key_matches(key, node), key
    assert _key_matches("kite_controller", "/kite_controller")  # (no leading slash: from the root)
    typo = tmp_path / "typo.yaml"
    typo.write_text("/**/kite_controler:\n  ros__parameters: {kite_mass: 30.0}\n")
    argv = ["kite-controller", "--ros-args", "-r", "__ns:=/kite1", "--params-file", str(typo)]
    assert params_file_problem(argv, "/kite1/kite_controller") == (
        f"--params-file {typo} has no entry for this node (/kite1/kite_controller): its entries are for '/**/kite_controler', "
        "so none of it would be read (a typo in the node's name? /**/kite_controller matches it in any namespace)")
    assert params_file_problem(argv[:-2], "/kite1/kite_controller") is None  # no file
    # rcl's nested form: namespaces as keys down to ros__parameters (a review: refused, and a
    # typo inside /**: passed)
    nested = tmp_path / "nested.yaml"
    nested.write_text("/kite1:\n  kite_controller:\n    ros__parameters: {kite_mass: 30.0}\n"
                      "fleet:\n  kite2:\n    kite_controller:\n      ros__parameters: {kite_mass: 31.0}\n")
    for fqn in ("/kite1/kite_controller", "/fleet/kite2/kite_controller"):
        assert params_file_problem(["x", "--ros-args", "--params-file", str(nested)], fqn) is None, fqn
    assert params_file_problem(["x", "--ros-args", "--params-file", str(nested)], "/kite3/kite_controller")
    inner_typo = tmp_path / "inner.yaml"
    inner_typo.write_text("/**:\n  kite_controler:\n    ros__parameters: {kite_mass: 30.0}\n")
    assert params_file_problem(["x", "--ros-args", "--params-file", str(inner_typo)], "/kite1/kite_controller")
    # judged together: a shared file of other nodes' entries beside this node's own is fine
    two = ["x", "--ros-args", "--params-file", str(inner_typo), "--ros-args", "--params-file", str(nested)]
    assert params_file_problem(two, "/kite1/kite_controller") is None
    for name, node_name in (("controller.yaml", "kite_controller"), ("nav_adapter.yaml", "kite_nav_adapter"),
                            ("actuator_bridge.yaml", "kite_actuator_bridge")):
        example = ["x", "--ros-args", "--params-file", str(PACKAGE_DIR / "config" / name)]
        assert params_file_problem(example, f"/kite1/{node_name}") is None, name
        assert params_file_problem(example, "/kite1/another_node") is not None, name


_PARTICIPANTS = r"""
import json, sys
import rclpy
from rclpy.node import Node
from kite_msgs_py.rosnode import node_name_for, participant_kept

rclpy.init(args=["kite-controller", "--ros-args", "-r", "__node:=kite_controller_fallback", "-r", "__ns:=/kite1"])


def participant(node):  # the GUID prefix of its /parameter_events writer: its participant's
    return next(bytes(i.endpoint_gid[:12]).hex() for i in node.get_publishers_info_by_topic("/parameter_events")
                if i.node_name == node.get_name() and i.node_namespace == node.get_namespace())


out = {}
for kept in (False, True):
    with participant_kept() if kept else __import__("contextlib").nullcontext():
        probe = Node("kite_controller")
        first = participant(probe)
        name = probe.get_fully_qualified_name()
        probe.destroy_node()  # (node_name_for's probe, made and destroyed as it does)
        real = Node("kite_controller")
        names = sorted(real.get_node_names_and_namespaces())
    out[str(kept)] = {"same": participant(real) == first, "name": name, "names": names}
    real.destroy_node()
print(json.dumps(out))
"""


@pytest.mark.ros
def test_a_node_s_probe_and_the_node_are_one_participant_so_its_name_is_never_twice_in_the_graph(tmp_path):
    """rmw_fastrtps ends a context's participant with its last node: params_file_refusal's
    probe node, destroyed before the real node was built, had left the real node in a second
    participant, and until the first one's end reached the others the graph held the node's
    name twice; kite-fly took its own graph for another and stopped the run ("2 node(s)
    kite_sensors", CI). participant_kept holds the participant across (a hidden root node that
    takes none of the process's remaps, so --role fallback's __node:= does not name it)."""
    import json
    import subprocess

    from ros_domains import next_domain

    env = dict(os.environ, ROS_DOMAIN_ID=str(next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    done = subprocess.run([sys.executable, "-c", _PARTICIPANTS], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["False"]["same"] is False  # the premise: without the holder, a second participant
    assert out["True"]["same"] is True and out["True"]["name"] == "/kite1/kite_controller_fallback"
    assert out["True"]["names"] == [["_kitetrack_start_up", "/"], ["kite_controller_fallback", "/kite1"]]
