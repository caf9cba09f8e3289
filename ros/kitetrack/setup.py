"""kitetrack as a ROS 2 package (ament_python) for a colcon workspace.

kitetrack's code is one Python distribution (the repository's pyproject.toml), installed with
pip. This package adds what a ROS 2 workspace expects of it: the package in the ament index,
its programs in ``lib/kitetrack`` (so ``ros2 run kitetrack kite-controller``), launch files and
parameter files in ``share/kitetrack``. The programs are the pyproject's ``[project.scripts]``,
read from it here, so the two lists cannot drift apart; each starts the same entry point as
the pip-installed program of that name (``kitetrack_ros.programs``), or says in one line that
the Python running it cannot import kitetrack.

The distribution has the ROS package's name, as colcon expects: a build after a
``--symlink-install`` one undoes the develop install only by ``build/kitetrack/kitetrack.egg-info``
(under another name it left links into build/, and the package vanished with it). The pip
distribution is called kitetrack too; the programs find this one, the first on sys.path
(``install/setup.sh`` puts the workspace on PYTHONPATH, ahead of the venv's site-packages).

Kept apart from pyproject.toml on purpose: colcon's ament_python build runs ``setup.py`` with
the system's setuptools (68 on Ubuntu 24.04) and parses its metadata, which the root
pyproject's PEP 639 licence and ``requires-python`` break (docs/hardware.md).
"""

import re
import tomllib
from glob import glob
from pathlib import Path

from setuptools import setup

HERE = Path(__file__).resolve().parent
PYPROJECT = HERE.parent.parent / "pyproject.toml"
PACKAGE = "kitetrack"  # the ROS package (package.xml), and this distribution's name


def pyproject() -> dict:
    with open(PYPROJECT, "rb") as f:
        return tomllib.load(f)["project"]


def console_scripts(project: dict) -> list[str]:
    """``name = kitetrack_ros.programs:attr`` for every program of ``[project.scripts]``; attr
    is the kite_msgs_py.entry function the pip-installed program of that name calls."""
    scripts = []
    for name, target in sorted(project["scripts"].items()):
        module, _, function = target.partition(":")
        if module != "kite_msgs_py.entry" or not re.fullmatch(r"[a-z_][a-z0-9_]*", function):
            raise SystemExit(f"setup.py: {name} = {target!r} in {PYPROJECT}: expected kite_msgs_py.entry:<function>")
        scripts.append(f"{name} = kitetrack_ros.programs:{function}")
    return scripts


project = pyproject()
setup(
    name=PACKAGE,
    version=project["version"],
    description=project["description"],
    license="Apache-2.0",
    packages=["kitetrack_ros"],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},  # colcon test runs test/ with pytest
    zip_safe=True,
    entry_points={"console_scripts": console_scripts(project)},
)
