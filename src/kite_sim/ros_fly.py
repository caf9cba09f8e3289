"""``kite-fly --transport ros``: the ROS 2 graph of a run, started, watched and stopped.

:func:`run_ros` starts four processes — ``kite-record``, ``kite-controller``,
``kite-sensors`` and ``kite-plant`` (and ``kite-viz`` with ``viz``; kite-clock-bridge with
``wall_clock``; kite-nav-adapter with ``ins``; kite-actuator-bridge and a fallback
``kite-controller --role fallback`` with the kite's computer in the loop, a realtime run's
``simulation.fallback`` or ``link_outage``) — in their own ROS domain (``ROS_DOMAIN_ID`` from the
environment, else one picked at random; discovery limited to localhost), gives
them one parameters file written from the :class:`~kite_sim.runner.SimulationConfig`
(``RUN/ros/params.yaml``), and acts as the operator: once the recorder reports that every
topic it records has a publisher, it publishes ``kite/power_setting`` and
``winch/reel_speed``, which is the plant's signal to start. The plant then runs the
lockstep in sim time (see :mod:`kite_sim.nodes.plant_node`) and exits when the run is over;
the others are stopped with SIGINT, the view after the loop's nodes and the recorder last so
the bag closes indexed. The run
directory is the in-process one — ``summary.json`` (built from the bag by
:mod:`kite_sim.bagrun`), ``config.yaml``, ``bag/``, the plots — plus ``ros/`` with the
parameters file, one log per node and the plant's statistics.

SIGINT, SIGTERM or SIGHUP to ``kite-fly`` stops every node the same way (bag closed, summary with
status ``interrupted``); stopped before the plant's start signal went out, nothing was flown:
no summary, and :class:`~kite_sim.stopsignals.Stopped` is raised. No process outlives
:func:`run_ros`: each runs in its own process group, which is killed if it does not stop
within its grace period.
"""

from __future__ import annotations

import collections
import functools
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from kite_msgs_py import topics
from kite_msgs_py.watchdog import watchdog_period_s
from kite_sim import stopsignals
from kite_sim.lifecycle import LifecycleClient
from kite_sim.nodes import WAITING_FOR_OPERATOR, use_kitetrack_profile

__all__ = ["run_ros", "write_params", "pick_domain_id", "kite_computer_error", "NODES"]

#: (name, module, node name) of the processes of the graph, in start order
NODES = (
    ("recorder", "kite_sim.nodes.recorder", "kite_recorder"),
    ("controller", "kite_controller.node", "kite_controller"),
    ("sensors", "kite_sim.nodes.sensors_node", "kite_sensors"),
    ("plant", "kite_sim.nodes.plant_node", "kite_plant"),
)
#: the view (``--viz``): started after the loop's nodes, stopped before the recorder
VIZ_NODE = ("viz", "kite_sim.nodes.viz_node", "kite_viz")
#: ``wall_clock``: the map between the graph's sim time and the controller's wall clock,
#: started before the controller
BRIDGE_NODE = ("bridge", "kite_sim.nodes.clock_bridge", "kite_clock_bridge")
#: ``ins``: kite-sensors reports what an INS in the kite would (nav/odometry, nav/imu, nav/wind)
#: and this node turns it back into the measurement topics, as on hardware; started before the sensors
ADAPTER_NODE = ("adapter", "kite_sim.nodes.nav_adapter", "kite_nav_adapter")
#: the kite's computer (``simulation.fallback``, ``link_outage``; with ``realtime``): the
#: plant flies kite-actuator-bridge's output, and a fallback controller stands by beside it, as
#: ``onboard.launch.py`` starts them on a kite; started before the sensors
ACTUATOR_NODE = ("actuator-bridge", "kite_sim.nodes.actuator_bridge", "kite_actuator_bridge")
FALLBACK_NODE = ("controller-fallback", "kite_controller.node", "kite_controller_fallback")
#: the arguments before ``--ros-args`` of a node that takes some
NODE_ARGS = {FALLBACK_NODE[0]: ("--role", "fallback")}
#: ``wall_clock``: kite-controller's arguments beyond the parameters file: its namespace behind
#: the bridge, its /diagnostics there too (the bridge returns them restamped)
WALL_CLOCK_CONTROLLER_ARGS = ("-r", f"__ns:={topics.HIL_NAMESPACE}",
                              "-r", f"{topics.DIAGNOSTICS}:={topics.HIL_DIAGNOSTICS}")
#: ``wall_clock``: the controller's fully qualified node name there (kite-fly activates it)
WALL_CLOCK_CONTROLLER = f"{topics.HIL_NAMESPACE}/kite_controller"
#: Where the node processes run: ``KITETRACK_ROS_PLACEMENT`` = ``name=cpus[:nice],...``
#: (e.g. ``plant=0,sensors=0,controller=1,recorder=1:5``; cpus joined by ``+`` or a range
#: ``0-1``; nice is an increment); "none" or empty: as the scheduler likes. Entries naming
#: CPUs the machine lacks are ignored, and so is a nice increment the user may not apply.
#: The view (``--viz``) runs at a lower priority: the lockstep does not wait for it either.
#: The default raises the recorder's priority where allowed: the lockstep does not wait for
#: it, and on a loaded machine a starved recorder lost messages from the writers' depth-10
#: histories (2 of 7 runs under two busy loops). The data topics' writer history is now
#: 1000 deep (kite_msgs_py.qos), which is the fix; the priority is a second line of defence.
#: On a machine that gives kite-fly exactly two CPUs the default also pins the serial pair
#: plant + sensors (+ kite-nav-adapter with --ins) to one and controller + recorder to the other
#: (:func:`default_placement`).
#: wait this long after the recorder reports ready before starting the run [s of wall time]
RECORDER_SETTLE_S = 0.5
#: --realtime on sim time: wait at most this long after the recorder is ready for the
#: controller to say it is active before starting anyway [s of wall time]
ACTIVE_WAIT_S = 10.0
PLACEMENT_ENV = "KITETRACK_ROS_PLACEMENT"
DEFAULT_PLACEMENT = "recorder=:-5,viz=:5"
#: the two-CPU default, measured against the scheduler's placement on the 2-vCPU VM in
#: interleaved pairs (docs/ros.md, "Performance (measured)")
TWO_CPU_PLACEMENT = ("plant={a},sensors={a},adapter={a},controller={b},controller-fallback={b},actuator-bridge={b},"
                     "recorder={b}:-5,viz={b}:5")
START_TIMEOUT_S = 90.0
STALL_TIMEOUT_S = 60.0
STOP_GRACE_S = 10.0


#: the domain ids ROS 2 takes (Fast DDS's ports: 232 the highest)
DOMAIN_ID_MAX = 232


def pick_domain_id() -> int:
    """``ROS_DOMAIN_ID`` if set, else one in 1..101 at random (a run's own graph; from the
    process id it had been, and in containers that share the host's network, whose first
    processes have the same ids, two runs started at once met in one domain). ValueError,
    one line, for one that is not an integer in 0..232."""
    env = os.environ.get("ROS_DOMAIN_ID")
    if not env:
        import random

        return 1 + random.SystemRandom().randrange(101)
    try:
        domain = int(env)
    except ValueError:
        domain = -1
    if not 0 <= domain <= DOMAIN_ID_MAX:
        raise ValueError(f"ROS_DOMAIN_ID = {env!r} is out of range: must be an integer >= 0 and <= {DOMAIN_ID_MAX}")
    return domain


def environment_error() -> str | None:
    """Why the environment cannot start a graph, in one line, else None: ``ROS_DOMAIN_ID`` not
    an integer in 0..232, or ``KITETRACK_ROS_PLACEMENT`` not of its form. Asked before the run
    directory is made (they had ended a run half-written, in a traceback; a review)."""
    try:
        pick_domain_id()
    except ValueError as exc:
        return str(exc)
    try:
        placement()
    except ValueError as exc:
        return f"{PLACEMENT_ENV}: {exc}"
    return None


def _cpus(text: str) -> set[int]:
    out: set[int] = set()
    for part in text.split("+"):
        lo, _, hi = part.partition("-")
        try:
            first, last = int(lo), int(hi or lo)
        except ValueError:
            raise ValueError(f"CPUs {text!r} are not numbers joined by + or - (0+1, 0-3)") from None
        out.update(range(first, last + 1))
    return out


def default_placement() -> str:
    """The placement used when ``KITETRACK_ROS_PLACEMENT`` is unset: :data:`TWO_CPU_PLACEMENT`
    when this process may run on exactly two CPUs (the case measured), else
    :data:`DEFAULT_PLACEMENT` (the scheduler places the nodes; only the recorder's priority)."""
    try:
        available = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return DEFAULT_PLACEMENT
    if len(available) == 2:
        return TWO_CPU_PLACEMENT.format(a=available[0], b=available[1])
    return DEFAULT_PLACEMENT


def placement(text: str | None = None) -> dict[str, tuple[set[int] | None, int]]:
    """{node: (CPU set or None, nice increment)} from ``KITETRACK_ROS_PLACEMENT`` syntax
    (CPUs joined by ``+``: ``0+1`` or ``0-1``). Entries naming a CPU the machine does not
    have are ignored."""
    text = os.environ.get(PLACEMENT_ENV, default_placement()) if text is None else text
    out: dict[str, tuple[set[int] | None, int]] = {}
    if not text or text.strip() == "none":
        return out
    try:
        available = os.sched_getaffinity(0)
    except (AttributeError, OSError):
        return out
    known = {n for n, _, _ in (*NODES, VIZ_NODE, BRIDGE_NODE, ADAPTER_NODE, ACTUATOR_NODE, FALLBACK_NODE)}
    for item in text.split(","):
        if not item.strip():  # (a trailing comma)
            continue
        name, _, spec = item.strip().partition("=")
        if name not in known:
            raise ValueError(f"{item.strip()!r}: {name!r} is not a node ({', '.join(sorted(known))}; "
                             "the form: name=CPUS:NICE, e.g. recorder=1:-5)")
        cpus_text, _, nice = spec.partition(":")
        cpus = _cpus(cpus_text) if cpus_text else None
        try:
            niceness = int(nice or 0)
        except ValueError:
            niceness = 99
        if not -20 <= niceness <= 19:
            raise ValueError(f"{item.strip()!r}: the nice increment {nice!r} must be an integer >= -20 and <= 19")
        if cpus is not None and not cpus <= available:
            continue
        out[name] = (cpus, niceness)
    return out


def _place(name: str, pid: int, where: dict[str, tuple[set[int] | None, int]]) -> None:
    cpus, nice = where.get(name, (None, 0))
    try:
        if cpus:
            os.sched_setaffinity(pid, cpus)
        if nice:
            os.setpriority(os.PRIO_PROCESS, pid, os.getpriority(os.PRIO_PROCESS, pid) + nice)
    except (AttributeError, OSError):
        pass


def _controller_settings(cfg) -> dict[str, Any]:
    """The controller parameters the in-process loop flies with (tuned profile and all)."""
    settings = getattr(cfg, "controller_settings", None)
    return dict(settings()) if settings is not None else dict(cfg.controller)


def _section(data: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in data.items() if v is not None}


def _write_model(path: Path, plant_config, wind_config) -> None:
    """The supervisor's prediction model for kite-controller: the run's plant and mean wind."""
    import yaml

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({"plant": plant_config.to_dict(), "wind": wind_config.to_dict()}, sort_keys=False))


def write_params(path: Path, cfg, plant_config, out: Path, realtime: bool, viz: bool = False,
                 wall_clock: bool = False, ins: bool = False) -> Path:
    """The one parameters file of the graph, ``/**/<node>: ros__parameters: ...``; with
    ``viz`` the recorder records (and waits for) the view's topics too; with ``wall_clock``
    kite-controller runs on the wall clock behind kite-clock-bridge; with ``ins`` the sensors
    report as an INS would and kite-nav-adapter makes the measurement sets of it."""
    import yaml

    ros_dir = out / "ros"
    open_loop = cfg.settings.controller == "none"
    computer = kite_computer_nodes(cfg)
    bridged, fallback = ACTUATOR_NODE in computer, FALLBACK_NODE in computer
    sim = {"simulation": cfg.settings.to_dict(), "wind": cfg.wind.to_dict(), "turbulence": cfg.turbulence.to_dict(),
           "sensors": cfg.sensors.to_dict()}
    recorded = [t for t in topics.RECORDED_TOPICS
                if not (open_loop and t in (*topics.TELEMETRY_TOPICS, topics.STEERING, topics.REFERENCE_PATH))]
    if bridged:  # what the kite's computer did, as in the in-process loop's bag
        recorded += [topics.ACTUATOR_COMMAND, *((topics.STEERING_FALLBACK,) if fallback else ())]
    if viz:  # the view and the tether's shape; open loop there is no reference to view
        recorded += [topics.SIM_TETHER, *(t for t in topics.VIZ_TOPICS
                                          if not (open_loop and t in (topics.VIZ_REFERENCE_PATH,
                                                                      topics.VIZ_REFERENCE_POINT)))]
    params = {
        "/**/kite_plant": {"ros__parameters": {
            **sim, "plant": plant_config.to_dict(),
            "ros": {"stats_file": str((ros_dir / "plant_stats.json").resolve()), "expect_answers": not open_loop,
                    "wait_for_operator": True, "realtime": bool(realtime), "truth_subscribers": 1,
                    # /clock's readers: the recorder's, the controller's two (rclpy's and its
                    # watchdog's) or, on the wall clock, the bridge's, the view's; all matched
                    # before the first instant, so none misses t = 0
                    # (kite-nav-adapter's rclpy one too, with --ins; the fallback's two and
                    # kite-actuator-bridge's rclpy one with the kite's computer in the loop)
                    "clock_subscribers": (1 + (0 if open_loop else 1 if wall_clock else 2) + int(viz) + int(ins)
                                          + int(bridged) + 2 * int(fallback)),
                    "publish_tether": bool(viz), "actuator": bridged},
            **({"bridge": cfg.bridge.to_dict()} if bridged else {}),
        }},
        "/**/kite_sensors": {"ros__parameters": {
            "sensors": sim["sensors"], "wind": sim["wind"], "turbulence": sim["turbulence"],
            "ros": {"min_subscribers": (1 if open_loop or ins else 2) + int(fallback and not ins),
                    **({"output": "ins"} if ins else {})},
        }},
        "/**/kite_recorder": {"ros__parameters": {
            "ros": {"output": str((out / "bag").resolve()), "topics": " ".join(recorded),
                    "require": " ".join(recorded), "sim_time": True,
                    **({"actuator_message": cfg.bridge.message} if bridged else {})},
        }},
    }
    if ins:
        # every INS solution makes a set (the sensors sample at the law's rate already) and no
        # set the sensors released may be dropped (the plant waits for its answer); its inputs
        # are read once the controller and the recorder read its outputs, so the sensors'
        # readiness (their INS topics matched) means theirs too
        adapter = {"rate": 0.0, "imu_tolerance": 0.001, "min_airspeed": 0.0, "wind_wait": True}
        params["/**/kite_sensors"]["ros__parameters"]["adapter"] = adapter
        params["/**/kite_nav_adapter"] = {"ros__parameters": {
            "use_sim_time": True, "adapter": adapter,
            "ros": {"min_subscribers": (1 if open_loop else 2) + int(fallback), "reliable_inputs": True}}}
    if viz:  # its /diagnostics in the bag's time, like every other node's
        params["/**/kite_viz"] = {"ros__parameters": {"use_sim_time": True, "viz": {"drain": 5.0}}}
    if not open_loop:
        controller = _section(_controller_settings(cfg))
        if controller.get("supervisor", "none") != "none" and not controller.get("supervisor_model"):
            # in-process the supervisor's model is the run's plant; the node reads it from a file
            model = ros_dir / "supervisor_model.yaml"
            _write_model(model, plant_config, cfg.wind)
            controller["supervisor_model"] = str(model.resolve())
        params["/**/kite_controller"] = {"ros__parameters": {
            "controller": cfg.settings.controller, **controller, "use_sim_time": not wall_clock,
            # on the wall clock kite-fly activates it just before the start, as an operator would:
            # active while the graph comes up, its watchdog would report that wait as stale data
            # (in sim time its /clock reader is reliable: the plant waits for it to acknowledge
            # each release instant's /clock, docs/ros.md "An answer on an older clock")
            **({"autostart": False} if wall_clock else {"autostart": True, "reliable_clock": True})}}
        if wall_clock:  # (the link: with link_outage it loses the sets and answers in it)
            params["/**/kite_clock_bridge"] = {"ros__parameters": {
                "use_sim_time": False,
                **({"link": {"outage": cfg.settings.link_outage, "lost": cfg.settings.link_lost,
                             "reliable_clock": True}} if bridged else {})}}
        if bridged:
            # the kite's computer: the bridge on its steady clock (its reports in sim time, as
            # every node's), the fallback on the sets in the graph (no link), autostarted
            params["/**/kite_actuator_bridge"] = {"ros__parameters": {"use_sim_time": True,
                                                                      "bridge": cfg.bridge.to_dict()}}
        if fallback:
            params["/**/kite_controller_fallback"] = {"ros__parameters": {
                "controller": cfg.settings.fallback, **_section(cfg.fallback_settings()), "use_sim_time": True,
                "autostart": True, "reliable_clock": True}}
        # the plant waits for the controller's watchdog commands where they are due in sim time;
        # on the wall clock they come from a wall timer, not at those instants: the plant takes
        # them as they come, at its next instant, as a kite would
        law = cfg.law_config()
        params["/**/kite_plant"]["ros__parameters"]["ros"].update(
            watchdog_timeout=0.0 if wall_clock else law.measurement_timeout,
            watchdog_period=watchdog_period_s(law.rate, law.measurement_timeout),
            watchdog_limit=law.stale_command_limit)

    class NoAliases(yaml.SafeDumper):  # rcl's parameter parser refuses YAML anchors
        def ignore_aliases(self, data):
            return True

    path.write_text(yaml.dump(params, Dumper=NoAliases, sort_keys=False))
    return path


class _Graph:
    """The node processes of one run."""

    def __init__(self, out: Path, params: Path, env: dict[str, str], open_loop: bool, viz: bool = False,
                 wall_clock: bool = False, ins: bool = False, kite_computer: tuple = ()) -> None:
        """``kite_computer``: :data:`ACTUATOR_NODE` and :data:`FALLBACK_NODE`, those flown."""
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        where = placement()
        nodes = [n for n in ((*NODES, VIZ_NODE) if viz else NODES) if not (open_loop and n[0] == "controller")]
        if wall_clock and not open_loop:
            nodes.insert(1, BRIDGE_NODE)
        if ins:
            nodes.insert(nodes.index(NODES[2]), ADAPTER_NODE)
        for extra in kite_computer:
            nodes.insert(nodes.index(ADAPTER_NODE if ins else NODES[2]), extra)
        #: the ROS node names of this graph's processes in the root namespace (on the wall clock
        #: the controller is in /hil: a kite_controller in the root is another stack's)
        self.node_names = frozenset(node_name for name, _, node_name in nodes
                                    if not (wall_clock and name == "controller"))
        try:
            for name, module, _ in nodes:
                log = out / "ros" / f"{name}.log"
                self.logs[name] = log
                with open(log, "wb") as fh:
                    extra = WALL_CLOCK_CONTROLLER_ARGS if wall_clock and name == "controller" else ()
                    self.procs[name] = subprocess.Popen(
                        [sys.executable, "-m", module, *NODE_ARGS.get(name, ()), "--ros-args", "--params-file",
                         str(params), *extra],
                        stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True,
                        preexec_fn=functools.partial(_die_with_parent, os.getpid()))
                _place(name, self.procs[name].pid, where)  # before the node has started its DDS threads
        except BaseException:  # a start that failed part-way: the nodes started go now, not at kite-fly's exit
            self.stop(list(self.procs), grace_s=2.0)
            raise

    def exited(self) -> dict[str, int]:
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def tail(self, name: str) -> str:
        """What node ``name``'s log says about its end (``log_gist``), and where the log is."""
        try:
            text = self.logs[name].read_text(errors="replace")
        except OSError:
            return ""
        gist = log_gist(text)
        where = f"ros/{self.logs[name].name}"
        return f"{gist} (see {where})" if gist else f"see {where}"

    def stop(self, names, grace_s: float = STOP_GRACE_S) -> None:
        """SIGINT to each process group, wait up to ``grace_s``, then SIGKILL."""
        procs = [self.procs[n] for n in names if n in self.procs]
        for p in procs:
            if p.poll() is None:
                _signal_group(p, signal.SIGINT)
                _signal_group(p, signal.SIGCONT)  # a stopped node (SIGSTOP) must run to finish, e.g. close its bag
        deadline = time.monotonic() + grace_s
        for p in procs:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in procs:
            stuck = p.poll() is None
            _signal_group(p, signal.SIGKILL)  # anything left in the group (children of the node) goes too
            if stuck:
                p.wait(timeout=5.0)


_RCLPY_PREFIX = re.compile(r"^\[(DEBUG|INFO|WARN|ERROR|FATAL)\] \[\d+(\.\d+)?\] \[[^\]]*\]: ")
_GIST_CHARS = 300


def log_gist(text: str) -> str:
    """The line of a node's log that says why it ended, without rclpy's "[LEVEL] [stamp]
    [node]: " prefix, at most 300 characters: a traceback's exception line (and where it was
    raised), else the last ERROR or FATAL line, else the last line ("" for an empty log)."""
    lines = [line.rstrip() for line in text.splitlines() if line.strip()]
    if not lines:
        return ""
    gist = None
    if any(line.startswith("Traceback (most recent call last):") for line in lines):
        start = max(i for i, line in enumerate(lines) if line.startswith("Traceback (most recent call last):"))
        frames = [line.strip() for line in lines[start:] if line.strip().startswith("File ")]
        error = next((line for line in reversed(lines[start + 1:]) if not line.startswith((" ", "\t"))), None)
        if error is not None:
            gist = error + (f" ({frames[-1]})" if frames else "")
    if gist is None:
        errors = [line for line in lines if _RCLPY_PREFIX.match(line) and _RCLPY_PREFIX.match(line).group(1)
                  in ("ERROR", "FATAL")]
        gist = errors[-1] if errors else lines[-1]
    gist = _RCLPY_PREFIX.sub("", gist)
    return gist if len(gist) <= _GIST_CHARS else gist[:_GIST_CHARS - 1] + "…"


def _prctl():
    """libc's prctl, looked up in kite-fly itself (None: not Linux). The child only calls it:
    kite-fly has DDS threads by then, and a forked child of a threaded process must not load
    or allocate much before exec."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _prctl()


def _die_with_parent(parent: int) -> None:
    """In a node's process before exec: SIGTERM to it when kite-fly dies, SIGKILL included
    (Linux PR_SET_PDEATHSIG), so no node outlives kite-fly holding the domain; a node stops
    on SIGTERM as on SIGINT (the recorder closes its bag)."""
    if _PRCTL is None:  # not Linux: kite-fly's own stop() remains the only way
        return
    _PRCTL(1, 15)  # PR_SET_PDEATHSIG, SIGTERM
    if os.getppid() != parent:  # kite-fly died before the request was in place
        os.kill(os.getpid(), 15)


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


#: how long kite-fly looks for another graph in its domain before starting its own [s]. With the
#: Fast DDS profile's announcements every 0.2 s this check found a flying graph within 0.0-0.49 s
#: (30 probes, 15 of them with both CPUs saturated; docs/performance.md); 0.5 s with
#: announcements every second missed one in CI.
DOMAIN_CHECK_S = 1.0
#: domains a run tries when it picked its own (ROS_DOMAIN_ID unset) and finds them taken
DOMAIN_TRIES = 5
#: node names that belong to one run's graph: a second of any of them in the domain is another run
#: (or a hardware stack) whose topics would mix with this one's. kite_viz counts only for a run
#: that records the view's topics (--viz).
GRAPH_NODE_NAMES = ("kite_fly", *(name for _, _, name in NODES), ADAPTER_NODE[2], ACTUATOR_NODE[2], FALLBACK_NODE[2])


def _exit_text(code: int) -> str:
    """A node's exit status in words: "code 1", or "code -9 (killed by SIGKILL)"."""
    if code < 0:
        try:
            return f"code {code} (killed by {signal.Signals(-code).name})"
        except ValueError:
            pass
    return f"code {code}"


#: what the domain checks' errors tell the user to do
_OWN_DOMAIN = "give each run its own ROS_DOMAIN_ID (unset, kite-fly picks one)"


class _DomainTaken(RuntimeError):
    """Another graph runs in this run's ROS domain."""


class _Operator:
    """kite-fly's own node: publishes the operator's commands and watches /diagnostics."""

    def __init__(self, power_setting: float = 0.0, reel_speed: float = 0.0) -> None:
        """``power_setting`` [rad] and ``reel_speed`` [m/s]: the start signal's values (``values``,
        settable until it is sent)."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64

        from kite_msgs_py import qos

        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("kite_fly", context=self.context)
        self.created = time.monotonic()  # its discovery of the domain starts here
        self._closed = False
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._pub_power = self.node.create_publisher(Float64, topics.POWER_SETTING,
                                                     qos.qos_profile(topics.POWER_SETTING))
        self._pub_reel = self.node.create_publisher(Float64, topics.REEL_SPEED, qos.qos_profile(topics.REEL_SPEED))
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag,
                                      qos.qos_profile(topics.DIAGNOSTICS))
        self.values = (power_setting, reel_speed)
        self.status: dict[str, dict] = {}
        self.recorder_ready = False
        self.recorder_ready_since = 0.0
        self.sent = False
        #: a managed node to configure and activate just before the start signal (its node name)
        self.activate_first: str | None = None
        #: true once the run is to stop: no activation goes on, no start signal goes out
        self.stopping = lambda: False
        #: --realtime on sim time: the controller (autostarted) whose lifecycle state must be
        #: active before the start signal goes out, at most ACTIVE_WAIT_S after the recorder is ready
        self.await_controller: str | None = None
        # ``stopping`` is looked up at each wait: kite-fly sets it once the run's signals are known
        self.lifecycle = LifecycleClient(self.node, self.executor, lambda: self.stopping())
        self.start_error = ""  # why the start signal did not go out ("" while none)
        self.sim_time_s = 0.0
        self.last_progress = time.monotonic()

    def other_graph(self, ours: frozenset[str] = frozenset(), viz: bool = False) -> str:
        """What this node sees of another graph in its domain, "" for nothing. ``ours``: the node
        names of this run's graph once it is started (empty before). Another graph is a /clock
        publisher or a node of ``GRAPH_NODE_NAMES`` in this node's namespace (the root; a
        namespaced stack has its own topics) that is not this run's: a kite-plant, a bag
        player, a run still starting with only its kite_fly node, a hardware stack's
        kite_controller; with ``viz`` (this run records the view's topics) a kite_viz too.
        Once this run's graph is started another kite_fly alone does not count: that is a run
        looking before it starts, and it will refuse (or move to another domain, in one it
        picked itself). Any node in /hil (``topics.HIL_NAMESPACE``) counts too, but for the
        controller of a --wall-clock run (``ours`` holds its bridge)."""
        clocks = self.node.count_publishers(topics.CLOCK)
        here = self.node.get_namespace()
        graph = self.node.get_node_names_and_namespaces()
        seen = collections.Counter(name for name, ns in graph if ns == here)
        seen[self.node.get_name()] -= 1  # this node itself
        names = (*GRAPH_NODE_NAMES, VIZ_NODE[2]) if viz or VIZ_NODE[2] in ours else GRAPH_NODE_NAMES
        found = [f"{clocks} publisher(s) of {topics.CLOCK}"] if clocks > (1 if ours else 0) else []
        found += [f"{seen[name]} node(s) {name}" for name in names
                  if seen[name] > (name in ours) and not (ours and name == "kite_fly")]
        # --wall-clock's controller lives in /hil: any node there that is not this run's would be
        # activated and fly beside it (a QA pass: both answered every set, the run "completed")
        hil = sum(1 for _, ns in graph if ns == topics.HIL_NAMESPACE)
        if hil > (1 if BRIDGE_NODE[2] in ours else 0):
            found.append(f"{hil} node(s) in {topics.HIL_NAMESPACE}")
        return ", ".join(found)

    def other_graph_before_start(self, wait_s: float, viz: bool = False, until=lambda: False) -> str:
        """``other_graph()`` as seen within ``wait_s`` of this node's creation (its discovery
        of the domain), before this run's graph exists; returns as soon as something is seen,
        or ``until()`` is true."""
        deadline = self.created + wait_s
        while True:
            found = self.other_graph(viz=viz)
            if found or until() or time.monotonic() >= deadline:
                return found
            self.spin(0.05)

    def _on_diag(self, msg) -> None:
        from kite_msgs_py.diagnostics import status_to_dict
        from kite_sim.bagrun import status_key

        for st in msg.status:
            d = status_to_dict(st)
            self.status[status_key(d)] = d  # (a fallback controller's apart from the ground's)
            if d["name"] == "kitetrack/recorder" and d["values"].get("ready") == "true" and not self.recorder_ready:
                self.recorder_ready = True
                self.recorder_ready_since = time.monotonic()
            if d["name"] == "kitetrack/plant":
                try:
                    t = float(d["values"].get("sim_time_s", "0"))
                except ValueError:
                    t = 0.0
                if t > self.sim_time_s:
                    self.sim_time_s = t
                    self.last_progress = time.monotonic()

    def activate(self, node: str, timeout_s: float = 5.0) -> str:
        """Configure and activate the managed node ``node`` (fully qualified) through its
        ``~/change_state``, as an operator does before a flight; "" when done, else why not."""
        return self.lifecycle.change_state(node, ("configure", "activate"), timeout_s)

    def status_values(self, name: str) -> dict[str, str]:
        """The values of the last /diagnostics status ``name`` seen ({} before any)."""
        return self.status.get(name, {}).get("values", {})

    def plant_ended(self) -> bool:
        """Whether kite-plant has said its run is over (its last instant answered or given up)."""
        return self.status_values("kitetrack/plant").get("phase") == "done"

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.05, end - time.monotonic())))
            if time.monotonic() >= end:
                return

    def maybe_send(self) -> None:
        """Publish power setting and reel speed once the recorder is ready and both the
        plant and the recorder are matched (they are the plant's start signal)."""
        from kite_msgs_py import conversions as cv

        if self.sent or not self.recorder_ready:
            return
        # the recorder's readers see the publishers; give the publishers' writers a moment to
        # match the readers too (discovery is not symmetric), or the first messages are lost
        if time.monotonic() - self.recorder_ready_since < RECORDER_SETTLE_S:
            return
        if self._pub_power.get_subscription_count() < 2 or self._pub_reel.get_subscription_count() < 2:
            return
        if self.await_controller is not None:
            # the plant paced to the wall clock waits half a sample for an answer: a start before
            # the controller is active leaves the first sets unanswered (a QA pass, with --viz)
            # (~/get_state: a request, so no report can be missed)
            if self.lifecycle.state(self.await_controller) != "active":
                if time.monotonic() - self.recorder_ready_since < ACTIVE_WAIT_S:
                    return
                print(f"kite-fly: warning: {self.await_controller} is not active {ACTIVE_WAIT_S:g} s after the "
                      "recorder was ready; starting anyway (its first answers may come too late)", file=sys.stderr)
            self.await_controller = None
        if self.activate_first is not None and not self.start_error:
            # only once the plant waits for nothing but this signal: activated earlier, a
            # controller on the wall clock would count the graph's coming up as stale data
            plant = self.status_values("kitetrack/plant")
            if plant.get("waiting_for") != WAITING_FOR_OPERATOR:
                return
            self.start_error = self.activate(self.activate_first)
            self.activate_first = None
        if self.start_error or self.stopping():  # a signal while it activated: nothing is flown
            return
        self._pub_power.publish(cv.float64_msg(self.values[0]))
        self._pub_reel.publish(cv.float64_msg(self.values[1]))
        self.sent = True
        self.last_progress = time.monotonic()

    def close(self) -> None:
        """Shut the node and its context down (once; a second call does nothing)."""
        import rclpy

        if self._closed:
            return
        self._closed = True
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)


def kite_computer_nodes(cfg) -> tuple:
    """The kite's computer of ``cfg``'s graph: :data:`ACTUATOR_NODE` with the bridge in the loop
    (only with a controller), and :data:`FALLBACK_NODE` with a fallback; () otherwise."""
    if not cfg.bridge_in_loop:
        return ()
    return (ACTUATOR_NODE, FALLBACK_NODE) if cfg.settings.fallback != "none" else (ACTUATOR_NODE,)


def kite_computer_error(cfg, realtime: bool, wall_clock: bool) -> str:
    """Why the ROS graph cannot fly ``cfg``'s kite-actuator-bridge and fallback ("" if it can,
    or if ``cfg`` has no bridge in the loop): the bridge keeps its timeouts on its steady clock,
    as on a kite, so the sim must be paced to it; the link an outage cuts is kite-clock-bridge's,
    to the controller on the wall clock; and the plant delays what reaches it, the bridge's
    output, which would delay the fallback's commands (on the kite, no link) as the ground's."""
    if not cfg.bridge_in_loop:
        return ""
    if not realtime:
        return ("--fallback and --link-outage (simulation.fallback, link_outage) on --transport ros need --realtime: "
                "kite-actuator-bridge keeps its timeouts on its steady clock, as on a kite, and the lockstep "
                "runs faster than it (or fly --transport inprocess)")
    if cfg.settings.link_outage.strip() and not wall_clock:
        return ("--link-outage on --transport ros needs --wall-clock: the link it cuts is kite-clock-bridge's, "
                "between the graph and the ground controller on the wall clock")
    if cfg.settings.actuation_latency > 0.0:
        return (f"simulation.actuation_latency = {cfg.settings.actuation_latency!r} with kite-actuator-bridge in the "
                "ROS graph: the plant would delay the bridge's output, the fallback's commands (on the kite, no "
                "link) as the ground's; fly it with --transport inprocess")
    return ""


def run_ros(cfg, out: str | os.PathLike, realtime: bool = False, plots: bool = True,
            progress: bool = True, viz: bool = False, wall_clock: bool = False, ins: bool = False) -> dict[str, Any]:
    """Fly ``cfg`` on the ROS graph and write the run directory ``out``; returns the summary.
    ``viz``: run ``kite-viz`` in the graph too and record its topics. ``wall_clock`` (with
    ``realtime``): kite-controller on the wall clock, as on hardware, behind kite-clock-bridge
    (:mod:`kite_sim.nodes.clock_bridge`). ``ins``: the measurement sets reach the controller
    as on a kite with an INS, through kite-nav-adapter (:mod:`kite_sim.nodes.nav_adapter`)."""
    if wall_clock and not realtime:
        raise ValueError("wall_clock needs realtime: a controller on the wall clock flies only a sim paced to it")
    if why := kite_computer_error(cfg, realtime, wall_clock):
        raise ValueError(why)
    from kite_sim.rundir import _write_yaml
    from kite_sim.runner import ClosedLoop

    wall0 = time.perf_counter()
    out = Path(out)
    bag_before = (out / "bag").exists()  # someone else's (the recorder refuses it): never removed here
    (out / "ros").mkdir(parents=True, exist_ok=True)
    stats_path = out / "ros" / "plant_stats.json"
    stats_path.unlink(missing_ok=True)  # an earlier run's in this directory must not become this one's
    from kite_msgs_py.shm import remove_stale_fastdds_shm

    remove_stale_fastdds_shm()  # dead ports of SIGKILLed ROS processes would swallow messages
    chosen = bool(os.environ.get("ROS_DOMAIN_ID"))  # the user's: never changed
    domain = pick_domain_id()
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    use_kitetrack_profile()  # for kite-fly's own node and, through env, the graph's
    env = dict(os.environ)
    # kite-fly's own node first: discovery runs in the middleware's threads, so the check for
    # another graph in the domain (DOMAIN_CHECK_S from the node's creation) runs while the loop
    # is built below (0.6-1.4 s) instead of after it
    operator = _Operator()
    try:
        # the exact configuration the in-process loop would fly: seeds derived, start on the reference
        loop = ClosedLoop(cfg)
        seeded, plant_config = loop.config, loop.plant.config
        params = write_params(out / "ros" / "params.yaml", seeded, plant_config, out, realtime, viz, wall_clock, ins)
        _write_yaml(out / "config.yaml", seeded.to_dict())  # first: what was asked for, whatever follows
        operator.values = (plant_config.kite.power_setting, seeded.settings.reel_speed)
        open_loop = seeded.settings.controller == "none"

        stop = {"signal": None}

        def noted(signum: int) -> None:
            stop["signal"] = signum

        old = {}
        try:  # the handlers are put back whatever happens (they are installed inside the try)
            stopsignals.install(noted, old, (signal.SIGINT, *stopsignals.STOP_SIGNALS))
            if not chosen:
                operator, domain = _free_domain(operator, domain, env, viz, stop)
            operator.await_controller = f"/{NODES[1][2]}" if realtime and not wall_clock and not open_loop else None
            status, reason = _fly(operator, out, seeded, params, env, open_loop, viz, domain, progress, stop,
                                  wall_clock, ins)
            if status == "interrupted" and not operator.sent:
                # stopped while the graph started: the plant never had its start signal, so nothing
                # was flown (as the in-process run before its loop); the bag holds the static topics
                # only. kite-fly removes what the run added, so the same --out can be tried again
                if not bag_before:
                    import shutil

                    shutil.rmtree(out / "bag", ignore_errors=True)
                raise stopsignals.Stopped(stop["signal"])
            # a SIGINT / SIGTERM / SIGHUP from here on is noted (stop), not a cut-off summary of a flown run
            return _finish(out, seeded, status, reason, stats_path, operator, domain, plots, wall0, realtime,
                           wall_clock and not open_loop, ins)
        finally:
            stopsignals.restore(old)
    finally:
        operator.close()  # (_fly closed it after the flight; a second close does nothing)


def _free_domain(operator: _Operator, domain: int, env: dict[str, str], viz: bool,
                 stop: dict) -> tuple[_Operator, int]:
    """A domain kite-fly picked itself (``ROS_DOMAIN_ID`` unset) in which another graph flies
    (another run that picked the same domain): another one, picked at random
    among those not tried, up to :data:`DOMAIN_TRIES` in all, each checked as the first
    (:data:`DOMAIN_CHECK_S`), with a new node of kite-fly's own there. Returns that node and
    its domain; ``env`` (the nodes' environment) and ``os.environ`` name it. The last one
    tried is checked again by :func:`_fly`, which refuses it if it is taken too."""
    import random

    first, tried = operator, {domain}
    pick = random.Random(os.getpid() ^ time.monotonic_ns())  # two runs moving at once should not meet again
    try:
        for _ in range(DOMAIN_TRIES - 1):
            foreign = operator.other_graph_before_start(DOMAIN_CHECK_S, viz, until=lambda: stop["signal"] is not None)
            if not foreign or stop["signal"] is not None:
                break
            following = pick.choice([d for d in range(1, 102) if d not in tried])
            print(f"kite-fly: ROS_DOMAIN_ID {domain} is taken ({foreign}); trying {following}", file=sys.stderr)
            values = operator.values
            operator.close()
            domain = following
            tried.add(domain)
            os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"] = str(domain)
            operator = _Operator(*values)
    except BaseException:
        if operator is not first:  # the caller closes only the node it gave
            operator.close()
        raise
    return operator, domain


def _fly(operator: _Operator, out: Path, seeded, params: Path, env: dict[str, str], open_loop: bool, viz: bool,
         domain: int, progress: bool, stop: dict, wall_clock: bool = False, ins: bool = False) -> tuple[str, str]:
    """Start the graph, fly until the plant ends the run (or a node dies, another graph
    appears, a signal comes: ``stop``), stop the graph; returns the status and its reason.
    ``operator``: kite-fly's own node, closed on return (what it saw of the diagnostics stays)."""
    graph = None
    status, reason = "error", ""
    bar = None
    try:
        foreign = operator.other_graph_before_start(DOMAIN_CHECK_S, viz, until=lambda: stop["signal"] is not None)
        if foreign:  # another graph flies in this domain: its nodes would answer ours (a stalled run)
            raise _DomainTaken(f"another graph flies in ROS_DOMAIN_ID {domain} ({foreign} before this run's "
                               f"graph started): {_OWN_DOMAIN}")
        if stop["signal"] is not None:  # during the check: nothing flown, no node started, no summary
            raise stopsignals.Stopped(stop["signal"])
        graph = _Graph(out, params, env, open_loop, viz, wall_clock, ins, kite_computer_nodes(seeded))
        if wall_clock and not open_loop:
            operator.activate_first = WALL_CLOCK_CONTROLLER
        operator.stopping = lambda: stop["signal"] is not None
        if progress and sys.stderr.isatty():
            from tqdm import tqdm

            bar = tqdm(total=round(seeded.settings.duration), unit="sim s", file=sys.stderr, leave=False)
        start = time.monotonic()
        ended = set()  # nodes stopped because the run is over: their exit is no failure
        deactivated = False  # wall_clock: the controller deactivated at the run's end
        while True:
            operator.spin(0.05)
            operator.maybe_send()
            if bar is not None:
                bar.n = min(round(operator.sim_time_s), bar.total)
                bar.refresh()
            if stop["signal"] is not None:
                status, reason = "interrupted", f"kite-fly received {signal.Signals(stop['signal']).name}"
                break
            done = graph.exited()
            if "plant" in done:
                status, reason = ("completed", "") if done["plant"] == 0 else (
                    "error", f"kite-plant exited with {_exit_text(done['plant'])}: {graph.tail('plant')}")
                break
            if wall_clock and not deactivated and operator.plant_ended():
                # on the wall clock the controller's watchdog would take the end of the data for a
                # stale gap (measurement_timeout after the last set) and the bag would show a
                # stale command after the flight: the operator deactivates it as soon as the plant
                # says the run is over (an inactive controller commands nothing; what it sent
                # before still passes the bridge, stopped with the others). Stopped if it will not.
                deactivated = True
                if operator.lifecycle.change_state(WALL_CLOCK_CONTROLLER, ("deactivate",)):
                    ended = {"controller"}
                    graph.stop(sorted(ended))
                continue
            dead = {n: c for n, c in done.items() if n != "plant" and n not in ended}
            if dead:
                name, code = next(iter(dead.items()))
                status, reason = "error", f"kite-{name} exited with {_exit_text(code)}: {graph.tail(name)}"
                break
            foreign = operator.other_graph(graph.node_names)  # ~15 µs: every round, so a short overlap is seen
            if foreign:  # only this graph's kite-plant publishes /clock: the runs would mix
                status, reason = "error", (f"another graph shares ROS_DOMAIN_ID {domain} ({foreign}): the runs "
                                           f"would mix each other's messages; {_OWN_DOMAIN}")
                break
            if operator.start_error:
                status, reason = "error", f"the run did not start: {operator.start_error}"
                break
            if not operator.sent and time.monotonic() - start > START_TIMEOUT_S:
                status, reason = "error", f"the graph did not come up within {START_TIMEOUT_S:g} s"
                break
            if operator.sent and time.monotonic() - operator.last_progress > STALL_TIMEOUT_S:
                status, reason = "error", f"no progress for {STALL_TIMEOUT_S:g} s at t = {operator.sim_time_s:g} s"
                break
        if status == "completed":
            operator.spin(0.2)  # the last messages reach the recorder
    except _DomainTaken as exc:
        status, reason = "error", str(exc)
    finally:
        if bar is not None:
            bar.close()
        if graph is not None:
            graph.stop(["plant"])
            graph.stop(["sensors", ADAPTER_NODE[0], "controller", BRIDGE_NODE[0], FALLBACK_NODE[0], ACTUATOR_NODE[0]])
            graph.stop([VIZ_NODE[0]])  # it shows what has arrived before it exits, then the recorder drains
            graph.stop(["recorder"])
        operator.close()
    return status, reason


def bag_shortfall(stats: dict[str, Any], record) -> dict[str, tuple[int, str]]:
    """What a run's bag lacks of what kite-plant counted: ``bag_missing_samples`` (sim/truth
    samples) and ``bag_missing_answers`` (answered sets without their position, command or
    reference in the bag: a recorder that fell behind loses them on other topics than
    sim/truth), each with the warning kite-fly prints. Empty when the bag has everything."""
    out: dict[str, tuple[int, str]] = {}
    for key, counted, held, what in (
            ("bag_missing_samples", stats.get("samples"), len(record.truth_time),
             "samples the plant took (the recorder fell behind or stopped)"),
            ("bag_missing_answers", stats.get("answers"), len(record.stamp_ns),
             "answered sets whole (position, command and reference; the recorder fell behind or stopped)")):
        if isinstance(counted, int) and held < counted:
            out[key] = (counted - held, f"the bag holds {held} of the {counted} {what}")
    return out


def _finish(out: Path, seeded, status: str, reason: str, stats_path: Path, operator, domain: int, plots: bool,
            wall0: float, realtime: bool = False, wall_clock: bool = False, ins: bool = False) -> dict[str, Any]:
    """The run directory from what the graph left: the summary (from the bag and the plant's
    statistics) and the plots."""
    from kite_sim import bagrun
    from kite_sim.rundir import write_plots, write_summary

    stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    if status == "completed":
        status = stats.get("status", "error")
        reason = stats.get("status_reason", "") or ("" if status == "completed" else "kite-plant wrote no statistics")
    summary: dict[str, Any] = {"status": status, "status_reason": reason, "transport": "ros"}
    bag = out / "bag"
    record = None
    if bag.exists():
        try:
            from_bag, record = bagrun.summary_from_bag(bag, seeded)
        except Exception as exc:  # noqa: BLE001 - a damaged bag still gets a summary
            from_bag, record = {"bag_error": repr(exc)}, None
        summary.update(from_bag)
        summary["bag"] = "bag"
        if record is not None:
            # the recorder fell behind by more than its history (or stopped): say so, loudly
            for key, line in bag_shortfall(stats, record).items():
                summary[key] = line[0]
                print(f"kite-fly: warning: {line[1]}; the figures are of what was recorded", file=sys.stderr)
        if plots and record is not None and record.stamp_ns:
            try:
                summary["plots"] = write_plots(record, bagrun.reference_curve(seeded, record=record),
                                               summary.get("settle_s"), out)
            except OSError as exc:  # a full disk: the summary matters more
                summary["plots_error"] = f"{type(exc).__name__}: {exc}"
    if "duration_s" in stats:
        summary["duration_s"] = stats["duration_s"]
    else:
        # kite-plant wrote no statistics (killed, or it crashed): how far the run got is the
        # last truth sample on disk, or the last sim time the plant reported
        reached = [operator.sim_time_s] if operator is not None else []
        if record is not None and record.truth_time:
            reached.append(float(record.truth_time[-1]))
        summary["duration_s"] = max(reached, default=0.0)
    summary.update(bagrun.config_summary(seeded))
    if seeded.bridge_in_loop and "link_lost_sets" in stats:  # (the sets the plant released in the outage)
        summary["link_lost_sets"] = stats["link_lost_sets"]
    for key in ("tether_length_end_m", "plant_steps", "answer_timeouts", "unanswered_sets", "missing_watchdog_commands",
                "late_answers",
                "unsolicited_commands", "watchdog_commands", "rejected_commands",
                "command_latency_ms_median", "command_latency_ms_p99", "command_latency_ms_max", "startup_wall_s",
                "run_wall_s", *(("realtime_late_instants", "realtime_lag_ms_max") if realtime
                                else ("stale_clock_answers", "stale_clock_ms_max", "truth_ack_ms_max",
                                      "truth_ack_timeouts")),
                "clock_ack_waits", "clock_ack_timeouts"):
        if key in stats:
            summary[key] = stats[key]
    wall = time.perf_counter() - wall0
    summary["wall_s"] = wall
    run_wall = stats.get("run_wall_s")
    summary["realtime_factor"] = summary["duration_s"] / run_wall if run_wall else None
    summary["realtime_factor_total"] = summary["duration_s"] / wall if wall > 0 else None
    summary["ros_domain_id"] = domain
    summary["controller_clock"] = ("none" if seeded.settings.controller == "none" else
                                   "wall" if wall_clock else "sim")
    summary["measurement_source"] = "ins" if ins else "sensors"  # (with ins, the bag's nav_adapter counts)
    if wall_clock and operator is not None:  # what its stamp check dropped (0 when every set was fresh)
        values = operator.status_values("kitetrack/controller")
        if "parts_rejected_stamp" in values:
            summary["controller_parts_rejected_stamp"] = int(values["parts_rejected_stamp"])
    if operator is not None:
        summary["final_diagnostics"] = {n: f"{d['level']}: {d['message']}" for n, d in sorted(operator.status.items())}
    write_summary(out, summary)
    if status != "completed" and reason:
        print(f"kite-fly: {status}: {reason}", file=sys.stderr)
    return summary
