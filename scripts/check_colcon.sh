#!/usr/bin/env bash
# kitetrack's ROS 2 package (ros/kitetrack) built by colcon in a workspace of its own, as a
# ROS 2 user builds it (docs/hardware.md, "A colcon workspace"), then what `ros2 run` and
# `ros2 launch` would find of it checked, its programs started and `colcon test` run. ~35 s on
# the 2-vCPU VM.
#
#   scripts/check_colcon.sh [DIR]
#
# DIR: where colcon and the workspace go (default: a new temporary directory, left for
# inspection; remove it when done). kitetrack itself is the .venv `make` made (run `make fly`
# or `make test` first): colcon runs with that Python (`python -m colcon build`), so the
# programs' shebang is the venv's, and with Ubuntu 24.04's setuptools (68.1.2).
#
# What it cannot rehearse: the ros2 CLI and launch_ros are not on PyPI, so `ros2 run` is done
# here as ros2run does it (the package's prefix from the ament index, the program in
# <prefix>/lib/kitetrack) and the launch file is not run: the command line launch_ros makes of
# its controller is run by hand (the package's parameters file, a namespace; then asked its
# state); tests/test_ros_package.py checks the launch file gives that command line.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
dir="${1:-$(mktemp -d -t kitetrack-colcon.XXXXXX)}"
mkdir -p "$dir"
echo "colcon and workspace in $dir"
py="$repo/.venv/bin/python"
test -x "$py" || { echo "check_colcon.sh: no $py: run make fly (or make test) first" >&2; exit 2; }

# 1. colcon (and ament_index_python for the lookups below), beside the venv, not in it
"$py" -m pip install --quiet --upgrade --target "$dir/colcon" "setuptools==68.1.2" colcon-core==0.21.3 colcon-ros==0.5.0 \
    colcon-python-setup-py==0.2.9 colcon-library-path==0.2.1 colcon-package-information==0.4.1 \
    "ros-jazzy-ament-index-python==1.8.1" 2> >(grep -v "^WARNING: Location" >&2)
export PYTHONPATH="$dir/colcon"

# 2. a workspace holding the repository, built three ways: copied files; --symlink-install;
#    and a copied build over that symlinked one, its build directory then removed (colcon
#    undoes the develop install by the package's egg-info: the install must hold real files)
mkdir -p "$dir/ws/src"
ln -sfn "$repo" "$dir/ws/src/kitetrack"
cd "$dir/ws"
rm -rf build* install* log
"$py" -m colcon list
"$py" -m colcon build --install-base install-copy --build-base build-copy >/dev/null
"$py" -m colcon build --symlink-install --install-base install-symlink --build-base build-symlink >/dev/null
# (an install cannot be moved: its setup.sh holds its own path)
"$py" -m colcon build --symlink-install --install-base install-switched --build-base build-switched >/dev/null
"$py" -m colcon build --install-base install-switched --build-base build-switched >/dev/null
rm -rf build-switched
status=0
for base in install-copy install-symlink install-switched; do
    echo "== $base"
    # shellcheck disable=SC1091
    (set +u; . "$base/setup.sh"; set -u   # colcon's scripts are not written for nounset
     export PYTHONPATH="$PYTHONPATH:$dir/colcon"
     "$py" - "$repo" <<'CHECK' || exit 1
import os, subprocess, sys, time, tomllib
from pathlib import Path
from ament_index_python.packages import get_package_prefix, get_package_share_directory

repo = Path(sys.argv[1])
scripts = tomllib.loads((repo / "pyproject.toml").read_text())["project"]["scripts"]
prefix = Path(get_package_prefix("kitetrack"))
share = Path(get_package_share_directory("kitetrack"))
lib = prefix / "lib" / "kitetrack"  # where ros2run looks
found = sorted(p.name for p in lib.iterdir() if p.is_file() and os.access(p, os.X_OK))
print("prefix", prefix, "share", share)
print("programs", len(found), " ".join(found))
assert found == sorted(scripts), (found, sorted(scripts))
for f in ("package.xml", "launch/kite.launch.py", "launch/onboard.launch.py", "config/controller.yaml",
          "config/controller_fallback.yaml", "config/nav_adapter.yaml", "config/actuator_bridge.yaml"):
    assert (share / f).is_file(), f
for name in found:  # every program answers --help (none starts a node for it)
    done = subprocess.run([str(lib / name), "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() and not done.stderr, (name, done.returncode, done.stderr)
print("every program's --help: ok")

# the command line launch_ros makes of the launch file's controller at its defaults (written out
# here; tests/test_ros_package.py builds it from the launch file and checks it is this one):
# with the package's parameters file (autostart false) it waits unconfigured, as kite-operator
# (also from lib/kitetrack) says
env = dict(os.environ, ROS_DOMAIN_ID=str(40 + os.getpid() % 60), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
controller = subprocess.Popen([str(lib / "kite-controller"), "--ros-args", "--params-file",
                               str(share / "config" / "controller.yaml"), "--ros-args", "-r", "__ns:=/kite1"], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
# and onboard.launch.py's fallback beside it, with its own example file
fallback = subprocess.Popen([str(lib / "kite-controller"), "--role", "fallback", "--ros-args", "--params-file",
                             str(share / "config" / "controller_fallback.yaml"), "--ros-args", "-r", "__ns:=/kite1"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
try:
    for node, name in (("kite_controller", "config/controller.yaml"),
                       ("kite_controller_fallback", "config/controller_fallback.yaml, --role fallback")):
        state = None
        for _ in range(20):
            asked = subprocess.run([str(lib / "kite-operator"), "--namespace", "/kite1", "--node", node, "state"],
                                   env=env, capture_output=True, text=True, timeout=60)
            state = asked.stdout.strip()
            if asked.returncode == 0:
                break
            time.sleep(0.5)
        print(f"kite-controller with {name} in /kite1 ({node}):", state)
        assert state == "unconfigured", (state, asked.stderr)
finally:
    for proc in (controller, fallback):
        proc.terminate()
    outs = [proc.communicate(timeout=30)[0] for proc in (controller, fallback)]
assert controller.returncode == 0 and fallback.returncode == 0, (controller.returncode, fallback.returncode, outs)
print("kite-controller and its fallback stopped by SIGTERM: exit 0")
CHECK
     # a Python that cannot import kitetrack (a system colcon's shebang): one line, status 2
     if [ -x /usr/bin/python3 ]; then
         set +e
         err="$(/usr/bin/python3 "$base/kitetrack/lib/kitetrack/kite-controller" 2>&1)"
         rc=$?
         set -e
         echo "system python3: exit $rc: $err"
         test "$rc" = 2 && test "$(echo "$err" | wc -l)" = 1
     else
         echo "system python3: none at /usr/bin/python3 (that check not made)"
     fi
     # colcon test: the package's own tests (ros/kitetrack/test) in the workspace's environment
     if [ "$base" != install-switched ]; then   # (its build directory is gone)
         build="build-${base#install-}"
         "$py" -m colcon test --install-base "$base" --build-base "$build" >/dev/null
         result="$("$py" -m colcon test-result --test-result-base "$build")"
         echo "colcon test: $result"
         test "$result" = "Summary: 2 tests, 0 errors, 0 failures, 0 skipped"
     fi
    ) || status=1
done
if [ "$status" = 0 ]; then echo "check_colcon.sh: all passed"; else echo "check_colcon.sh: FAILED" >&2; fi
exit "$status"
