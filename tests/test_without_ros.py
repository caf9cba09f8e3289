"""kitetrack where ROS 2 cannot be imported (installed without the ``ros`` extra, and no
/opt/ros/jazzy sourced): the in-process flight and its bag need none of it, and a program
that does need it says so in one line (kite_msgs_py.entry)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

from kite_msgs_py.bag import read_messages
from kite_sim.cli import fly

#: run first in the child: every import of a ROS 2 module fails as if it were not installed
NO_ROS = textwrap.dedent("""
    import importlib.abc, sys
    from kite_msgs_py.entry import ROS_MODULES

    class NoRos(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ROS_MODULES:
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, NoRos())
""")


def _child(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", NO_ROS + textwrap.dedent(code), *args],
                          capture_output=True, text=True, timeout=300, check=False)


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


def test_a_program_that_needs_ros_says_so_in_one_line_and_exits_2(tmp_path):
    assert fly.main(["--transport", "inprocess", "--duration", "5", "--no-plots", "--out", str(tmp_path / "run")]) == 0
    cases = {  # what each is asked to do needs rclpy (the help of most does not)
        "kite_controller": ["--help"],  # the node module imports rclpy
        "kite_fly": ["--duration", "1", "--out", str(tmp_path / "ros")],  # the ROS transport
        "kite_operator": ["status"],
        "kite_analyze": [str(tmp_path / "run")],  # decodes the bag with rclpy
    }
    for program, argv in cases.items():
        child = _child(f"""
            import sys
            from kite_msgs_py import entry
            sys.argv = ["{program}", *sys.argv[1:]]
            sys.exit(entry.{program}())
        """, *argv)
        lines = child.stderr.strip().splitlines()
        assert child.returncode == 2, (program, child.stderr)
        assert len(lines) == 1 and "ROS 2 is not importable (no module named 'rclpy')" in lines[0], lines
        assert lines[0].startswith(program.replace("_", "-") + ":")
        assert "source /opt/ros/jazzy/setup.bash" in lines[0] and ".[ros]" in lines[0]
    assert not (tmp_path / "ros").exists()  # kite-fly asks for rclpy before it makes a run directory
