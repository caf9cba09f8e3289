#!/usr/bin/env bash
# kitetrack on Python 3.12, Ubuntu 24.04's interpreter, rehearsed on this machine without ROS 2:
# no ROS 2 Jazzy for 3.12 can be installed here (the PyPI wheels are for 3.11 only, and apt's
# /opt/ros/jazzy is Ubuntu's), so this checks everything that needs no ROS 2, on Ubuntu 24.04's
# NumPy 1.26.4 and SciPy 1.11.4 (docs/hardware.md, section 0):
#
#   1. the same flights as make's .venv (Python 3.11, NumPy 2) to the last bit: J of a calm and
#      of a turbulent 120-s flight, and every message of a turbulent 60-s flight's bag;
#   2. the test suite without its ROS tests: those marked `ros` (they start ROS 2 graphs) are
#      deselected, and a test that fails only because it imports ROS 2 is reported as skipped,
#      "needs ROS 2" (KITETRACK_TESTS_WITHOUT_ROS, tests/conftest.py); every other failure fails.
#
#   scripts/check_python312.sh [DIR [PYTEST ARGS...]]
#
# DIR: where the venv and the flights go (default: a new temporary directory, left for
# inspection). PYTHON: the 3.12 interpreter (default: python3.12 on PATH). Needs make's .venv
# (`make fly` makes it) for the comparison. ~4 min on the 2-vCPU VM.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
py="${PYTHON:-python3.12}"
if ! "$py" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null; then
    echo "check_python312.sh: PYTHON=$py is not a Python 3.12 (set PYTHON to one)" >&2
    exit 2
fi
if [ ! -x "$repo/.venv/bin/kite-fly" ]; then
    echo "check_python312.sh: no $repo/.venv to compare with (run make fly first)" >&2
    exit 2
fi
dir="${1:-$(mktemp -d -t kitetrack-py312.XXXXXX)}"
mkdir -p "$dir"
echo "venv and flights in $dir"

# 1. kitetrack without the ros extra, on Ubuntu 24.04's NumPy and SciPy
"$py" -m venv "$dir/venv"
"$dir/venv/bin/python" -m pip install --quiet \
    -c <(grep -Eiv '^(numpy|scipy)==|^#' "$repo/constraints.txt"; echo "numpy==1.26.4"; echo "scipy==1.11.4") \
    -e "$repo[dev]"
"$dir/venv/bin/python" -c 'import sys, numpy, scipy; print("python", sys.version.split()[0], "numpy", numpy.__version__, "scipy", scipy.__version__)'

# 2. the same flights on both interpreters
fly() {  # venv name, run name, kite-fly options...
    "$1/bin/kite-fly" --transport inprocess --no-plots --json --out "$dir/$2" "${@:3}" | tail -n 1 \
        | "$dir/venv/bin/python" -c 'import json, sys; print(repr(json.loads(sys.stdin.read())["mean_tracking_error"]))'
}
for case in "calm:--duration 120" "gusty:--duration 120 --turbulence 1.2 --seed 1"; do
    name="${case%%:*}"
    # shellcheck disable=SC2086
    j311="$(fly "$repo/.venv" "$name-311" ${case#*:})"
    # shellcheck disable=SC2086
    j312="$(fly "$dir/venv" "$name-312" ${case#*:})"
    echo "$name: J $j311 on 3.11, $j312 on 3.12"
    [ "$j311" = "$j312" ] || { echo "check_python312.sh: $name J differs between 3.11 and 3.12" >&2; exit 1; }
done
fly "$repo/.venv" bag-311 --duration 60 --turbulence 1.2 --seed 3 > /dev/null
fly "$dir/venv" bag-312 --duration 60 --turbulence 1.2 --seed 3 > /dev/null
"$dir/venv/bin/python" - "$dir/bag-311/bag" "$dir/bag-312/bag" <<'COMPARE'
import sys
from kite_msgs_py.bag import read_messages

a, b = ([(m.topic, m.log_time_ns, m.data) for m in read_messages(bag)] for bag in sys.argv[1:])
if a != b:
    sys.exit(f"check_python312.sh: the bags differ ({len(a)} and {len(b)} messages)")
print(f"bag: the same {len(a)} messages, byte for byte, on 3.11 and 3.12")
COMPARE

# 3. the suite, but what needs ROS 2
cd "$repo"
KITETRACK_TESTS_WITHOUT_ROS=1 "$dir/venv/bin/python" -m pytest -n 2 -m "not ros" -p no:cacheprovider "${@:2}"
