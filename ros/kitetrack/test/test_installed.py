"""What ``colcon test`` checks of an installed kitetrack package (run in the workspace's
environment, ``source install/setup.bash``): every program of this package has its entry
point in the kitetrack pip installed beside it (after a ``git pull`` that adds a program, the
workspace needs ``pip install -e`` and ``colcon build`` again), and the share files are there.
kitetrack's own suite runs from the repository (``make test``)."""

import importlib
import importlib.metadata
import os
from pathlib import Path

import yaml
from ament_index_python.packages import get_package_prefix, get_package_share_directory

PACKAGE = "kitetrack"


def _console_scripts() -> dict[str, str]:
    dist = importlib.metadata.distribution(PACKAGE)  # the workspace's: first on PYTHONPATH
    return {ep.name: ep.value for ep in dist.entry_points if ep.group == "console_scripts"}


def test_every_program_in_lib_has_its_entry_point_in_the_installed_kitetrack():
    lib = Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE
    programs = sorted(p.name for p in lib.iterdir() if p.is_file() and os.access(p, os.X_OK))
    scripts = _console_scripts()
    assert programs == sorted(scripts)
    entry = importlib.import_module("kite_msgs_py.entry")  # the pip-installed kitetrack
    missing = [name for name, target in scripts.items() if not callable(getattr(entry, target.split(":")[1], None))]
    assert not missing, f"programs the installed kitetrack does not have (pip install -e, then colcon build): {missing}"


def test_the_share_files_are_installed():
    share = Path(get_package_share_directory(PACKAGE))
    assert (share / "package.xml").is_file() and (share / "launch" / "kite.launch.py").is_file()
    for name, node in (("controller.yaml", "kite_controller"), ("nav_adapter.yaml", "kite_nav_adapter"),
                       ("actuator_bridge.yaml", "kite_actuator_bridge")):
        params = yaml.safe_load((share / "config" / name).read_text())
        assert list(params) == [f"/**/{node}"] and "ros__parameters" in params[f"/**/{node}"]
