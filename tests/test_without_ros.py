"""kitetrack where ROS 2 cannot be imported (installed without the ``ros`` extra, and no
/opt/ros/jazzy sourced): the in-process flight and its bag need none of it, and a program
that does need it says so in one line (kite_msgs_py.entry)."""

from __future__ import annotations

import importlib.machinery
import json
import os
import subprocess
import sys
import textwrap

from kite_msgs_py import entry
from kite_msgs_py.bag import read_messages
from kite_sim.cli import fly

#: ROS 2's Python packages that kitetrack or rclpy import, listed here apart from
#: kite_msgs_py.entry.ROS_MODULES, so that a module missing there shows here as a traceback
BLOCKED = ("rclpy", "rpyutils", "rosidl_parser", "rosidl_runtime_py", "ament_index_python", "rcl_interfaces",
           "builtin_interfaces", "std_msgs", "geometry_msgs", "nav_msgs", "sensor_msgs", "diagnostic_msgs",
           "rosgraph_msgs", "lifecycle_msgs", "visualization_msgs", "unique_identifier_msgs", "action_msgs",
           "type_description_interfaces", "service_msgs")

#: run first in the child: every import of a ROS 2 module fails as if it were not installed
NO_ROS = f"""
import importlib.abc, sys
ROS_MODULES = {BLOCKED!r}

class NoRos(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ROS_MODULES:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None

sys.meta_path.insert(0, NoRos())
"""


def _child(code: str, *args: str, pythonpath=None) -> subprocess.CompletedProcess:
    """Run ``code`` in a child with every ROS 2 import blocked; with ``pythonpath``, instead
    with only that on PYTHONPATH (a ROS 2 that is found but broken)."""
    env = None if pythonpath is None else {**os.environ, "PYTHONPATH": str(pythonpath)}
    return subprocess.run([sys.executable, "-c", ("" if env else NO_ROS) + textwrap.dedent(code), *args],
                          capture_output=True, text=True, timeout=300, check=False, env=env)


def _program(name: str) -> str:
    """The code that starts console script ``name`` (its function in kite_msgs_py.entry) as
    its command does."""
    return (f"import sys\nfrom kite_msgs_py import entry\nsys.argv = [{name.replace('_', '-')!r}, *sys.argv[1:]]\n"
            f"sys.exit(entry.{name}())\n")


def test_an_in_process_flight_records_the_same_bag_without_ros(tmp_path):
    flags = ["--transport", "inprocess", "--duration", "40", "--turbulence", "1.2", "--seed", "3", "--no-plots"]
    child = _child("""
        import sys
        from kite_sim.cli import fly
        code = fly.main(sys.argv[1:])
        ros = sorted(m for m in sys.modules if m.split(".")[0] in ROS_MODULES)
        print("ROS modules imported:", ros)
        sys.exit(code)
    """, *flags, "--out", str(tmp_path / "without"))
    assert child.returncode == 0, child.stderr
    assert "ROS modules imported: []" in child.stdout
    assert fly.main([*flags, "--out", str(tmp_path / "with")]) == 0

    summaries = [json.loads((tmp_path / d / "summary.json").read_text()) for d in ("without", "with")]
    assert summaries[0]["status"] == "completed"
    assert summaries[0]["mean_tracking_error"] == summaries[1]["mean_tracking_error"]
    bags = [[(m.topic, m.msgtype, m.log_time_ns, bytes(m.data)) for m in read_messages(tmp_path / d / s["bag"])]
            for d, s in zip(("without", "with"), summaries)]
    assert len(bags[0]) > 2000  # 40 s of the contract topics at 10 Hz
    assert bags[0] == bags[1]  # message for message, byte for byte


def test_kite_analyze_reads_a_bag_without_ros_as_it_does_with(tmp_path):
    assert fly.main(["--transport", "inprocess", "--duration", "40", "--turbulence", "1.2", "--seed", "2",
                     "--no-plots", "--out", str(tmp_path / "run")]) == 0
    code = """
        import sys
        from kite_sim.cli import analyze
        code = analyze.main(sys.argv[1:])
        ros = sorted(m for m in sys.modules if m.split(".")[0] in ROS_MODULES)
        print("ROS modules imported:", ros, file=sys.stderr)
        sys.exit(code)
    """
    without = _child(code, str(tmp_path / "run"), "--json", "--plots", str(tmp_path / "plots"))
    assert without.returncode == 0, without.stderr
    assert "ROS modules imported: []" in without.stderr
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "steering.png", "tracking_error.png", "trajectory.png", "weights.png"]
    with_ros = subprocess.run([sys.executable, "-m", "kite_sim.cli.analyze", str(tmp_path / "run"), "--json"],
                              capture_output=True, text=True, timeout=300, check=True)
    analysed = json.loads(without.stdout)
    assert sorted(analysed.pop("plots")) == sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert analysed == json.loads(with_ros.stdout)  # every figure and count, to the last digit
    run = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert analysed["mean_tracking_error"] == run["mean_tracking_error"]


def test_kite_identify_fits_a_bag_without_ros_as_it_does_with(tmp_path):
    assert fly.main(["--transport", "inprocess", "--duration", "20", "--no-plots", "--out", str(tmp_path / "run")]) == 0
    without = _child("""
        import sys
        from kite_msgs_py import entry
        sys.argv = ["kite-identify", *sys.argv[1:]]
        code = entry.kite_identify()
        ros = sorted(m for m in sys.modules if m.split(".")[0] in ROS_MODULES)
        print("ROS modules imported:", ros, file=sys.stderr)
        sys.exit(code)
    """, str(tmp_path / "run"), "--json")
    assert without.returncode == 0, without.stderr
    assert "ROS modules imported: []" in without.stderr
    with_ros = subprocess.run([sys.executable, "-c", _program("kite_identify"), str(tmp_path / "run"), "--json"],
                              capture_output=True, text=True, timeout=300, check=True)
    assert json.loads(without.stdout) == json.loads(with_ros.stdout)


def test_a_program_that_needs_ros_says_so_in_one_line_and_exits_2(tmp_path):
    cases = {  # what each is asked to do needs rclpy (the help of most does not)
        "kite_controller": ["--help"],  # the node module imports rclpy
        "kite_fly": ["--duration", "1", "--out", str(tmp_path / "ros")],  # the ROS transport
        "kite_operator": ["status"],
        "kite_record": ["--help"],
        "kite_viz": ["--help"],
        "kite_actuator_bridge": ["--ros-args", "-p", "bridge.scale:=2.0"],  # the node itself
    }
    for program, argv in cases.items():
        child = _child(_program(program), *argv)
        lines = child.stderr.strip().splitlines()
        assert child.returncode == 2, (program, child.stderr)
        assert len(lines) == 1 and "ROS 2 is not importable (no module named '" in lines[0], lines
        assert lines[0].split("no module named '")[1].split("'")[0].split(".")[0] in entry.ROS_MODULES
        assert lines[0].startswith(program.replace("_", "-") + ":")
        assert "source /opt/ros/jazzy/setup.bash" in lines[0] and ".[ros]" in lines[0]
    assert not (tmp_path / "ros").exists()  # kite-fly asks for rclpy before it makes a run directory
    viz = _child(_program("kite_fly"), "--transport", "inprocess", "--viz", "--duration", "1", "--out", str(tmp_path / "viz"))
    assert viz.returncode == 2 and viz.stderr.strip().endswith("--viz needs ROS 2 (fly without it)"), viz.stderr
    assert not (tmp_path / "viz").exists()


def test_a_ros_found_but_not_loading_is_named_with_where_it_is(tmp_path):
    """A ROS 2 for another Python on PYTHONPATH (/opt/ros/jazzy's 3.12 packages in the 3.11
    venv): rclpy is found, its compiled part is not; the line says which rclpy it found, not
    "source /opt/ros/jazzy", which would be the cause."""
    (tmp_path / "rclpy").mkdir()
    (tmp_path / "rclpy" / "__init__.py").write_text("from rclpy._rclpy_pybind11 import rclpy_implementation\n")
    child = _child(_program("kite_controller"), pythonpath=tmp_path)
    lines = child.stderr.strip().splitlines()
    assert child.returncode == 2 and len(lines) == 1, child.stderr
    assert lines[0].startswith("kite-controller: ROS 2's 'rclpy._rclpy_pybind11' does not load for Python 3.")
    assert f"(the rclpy at {tmp_path / 'rclpy'})" in lines[0]


def test_an_import_error_that_is_not_a_missing_ros_is_shown_whole(tmp_path):
    """A name a ROS module lacks ("cannot import name", a bug or an older distribution) is not a
    missing ROS 2: the traceback is shown; a compiled module in a ROS package that does not load
    (its libraries missing) is named as ROS 2's."""
    missing_name = ImportError("cannot import name 'Nope' from 'rclpy.qos'", name="rclpy.qos",
                               path="/opt/ros/jazzy/lib/python3.12/site-packages/rclpy/qos.py")
    assert entry.missing_ros_module(missing_name) is None
    assert entry.missing_ros_module(ModuleNotFoundError("No module named 'numpy'", name="numpy")) is None
    assert entry.missing_ros_module(ModuleNotFoundError("...", name="geometry_msgs.msg")) == "geometry_msgs.msg"
    so = "/x/site-packages/rclpy/impl/_rclpy_pybind11" + importlib.machinery.EXTENSION_SUFFIXES[0]
    assert entry.missing_ros_module(ImportError("librcl.so: cannot open", name="_rclpy_pybind11", path=so)) \
        == "rclpy._rclpy_pybind11"
    assert entry.missing_ros_module(ImportError("x", name="foo", path="/x/std_msgs/foo.py")) is None
    (tmp_path / "rclpy").mkdir()
    (tmp_path / "rclpy" / "__init__.py").write_text("from rclpy.qos import Nope\n")
    (tmp_path / "rclpy" / "qos.py").write_text("")
    child = _child(_program("kite_controller"), pythonpath=tmp_path)
    assert child.returncode == 1 and "Traceback" in child.stderr
    assert child.stderr.strip().splitlines()[-1].startswith("ImportError: cannot import name 'Nope' from 'rclpy.qos'")
