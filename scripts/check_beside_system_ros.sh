#!/usr/bin/env bash
# kitetrack beside an installed ROS 2 Jazzy, rehearsed on this machine: ROS 2 lives outside
# kitetrack's venv, on PYTHONPATH and LD_LIBRARY_PATH as `source /opt/ros/jazzy/setup.bash`
# puts it, and the venv holds Ubuntu 24.04's NumPy 1.26.4 and SciPy 1.11.4, against which
# /opt/ros/jazzy's message modules are built (docs/hardware.md, "Installing beside an installed
# ROS 2 Jazzy"). Then the whole test suite runs there. ~8 min on the 2-vCPU VM.
#
#   scripts/check_beside_system_ros.sh [DIR [PYTEST ARGS...]]
#
# DIR: where the two venvs go (default: a new temporary directory, left for inspection; remove
# it when done). PYTEST ARGS after it go to pytest, e.g. `-q -x` or a test file.
#
# What it cannot rehearse: Python 3.12 (Ubuntu 24.04's) with ROS 2, and the apt packages
# themselves. The "installed ROS" here is the PyPI wheels (Python 3.11) in a venv of its own,
# NumPy removed. Python 3.12 without ROS 2: scripts/check_python312.sh.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
dir="${1:-$(mktemp -d -t kitetrack-system-ros.XXXXXX)}"
mkdir -p "$dir"
echo "venvs in $dir"
py="${PYTHON:-python3}"
ros_pins="$(grep -Eiv '^(numpy|scipy)==|^#' "$repo/constraints.txt")"

# 1. "the installed ROS 2": rclpy and the message packages, outside kitetrack's venv
"$py" -m venv "$dir/ros"
"$dir/ros/bin/python" -m pip install --quiet -c <(echo "$ros_pins") \
    "ros-jazzy-rclpy[fastrtps]==7.1.6" "ros-jazzy-common-interfaces==5.3.6"
"$dir/ros/bin/python" -m pip uninstall --quiet -y numpy   # the system's NumPy is kitetrack's venv's
site="$("$dir/ros/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
cat > "$dir/setup.sh" <<SETUP
# what 'source /opt/ros/jazzy/setup.bash' does for Python: ROS on the paths, not in the venv
export PYTHONPATH="$site"
export LD_LIBRARY_PATH="$(ls -d "$site"/ros_*.libs | tr '\n' ':')$dir/ros/lib"
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1   # the wheels' own re-exec, which /opt/ros does not have
SETUP

# 2. kitetrack without the ros extra, on Ubuntu 24.04's NumPy and SciPy
"$py" -m venv "$dir/venv"
"$dir/venv/bin/python" -m pip install --quiet -c <(echo "$ros_pins"; echo "numpy==1.26.4"; echo "scipy==1.11.4") \
    -e "$repo[dev]"

# 3. the suite, with rclpy from "the installed ROS"
# shellcheck disable=SC1091
source "$dir/setup.sh"
"$dir/venv/bin/python" -c 'import numpy, scipy, rclpy; print("numpy", numpy.__version__, "scipy", scipy.__version__, "rclpy from", rclpy.__file__)'
cd "$repo"
"$dir/venv/bin/python" -m pytest -n 2 --dist loadgroup -p no:cacheprovider "${@:2}"
