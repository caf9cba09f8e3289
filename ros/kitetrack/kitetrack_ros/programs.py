"""The programs ``ros2 run kitetrack <program>`` starts: each is the kite_msgs_py.entry
function of the same name as the pip-installed program (``[project.scripts]`` of kitetrack's
pyproject.toml, which setup.py reads).

The workspace's Python must import kitetrack: colcon writes the programs with the shebang of
the Python that built the workspace, and a system colcon (``/usr/bin/python3``) does not see a
venv's kitetrack. Then the program says so in one line and exits with status 2, instead of a
traceback.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable

ENTRY = "kite_msgs_py.entry"


def not_importable(exc: ModuleNotFoundError) -> str:
    """The one line for a Python that cannot import kitetrack's entry points."""
    return (f"kitetrack: this Python ({sys.executable}) cannot import kitetrack ({exc}): install it with pip "
            "into the Python that builds the workspace and build with that Python "
            "(python -m colcon build; docs/hardware.md, \"A colcon workspace\")")


def program(function: str) -> Callable[[], int | None]:
    """The console script's callable for kite_msgs_py.entry's ``function``."""
    def run() -> int | None:
        try:
            entry = importlib.import_module(ENTRY)
        except ModuleNotFoundError as exc:  # kitetrack, or a package it needs (numpy, ...)
            print(not_importable(exc), file=sys.stderr)
            return 2
        main = getattr(entry, function, None)
        if not callable(main):
            print(f"kitetrack: {ENTRY} has no program {function!r}: the workspace was built from another "
                  "kitetrack than the one installed; rebuild it (colcon build)", file=sys.stderr)
            return 2
        return main()
    run.__name__ = run.__qualname__ = function
    return run


def __getattr__(name: str) -> Callable[[], int | None]:
    # setup.py's console scripts import `kitetrack_ros.programs:<function>` for every program
    # of the pyproject, so the list lives in one place.
    if name.startswith("_"):
        raise AttributeError(name)
    return program(name)
