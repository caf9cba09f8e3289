"""ROS 2 nodes of the simulated graph: ``kite-plant``, ``kite-sensors`` and ``kite-record``.

What they share lives here: typed-config parameters (every field of the run's config
dataclasses is a ROS parameter ``section.field[.subfield]``, validated by the same
config machinery as the in-process runner, so a bad value ends the node with the
config's one-line reason and exit code 2), clean shutdown on SIGINT/SIGTERM (the nodes
install their own handlers so that they can finish what they are doing: the recorder
closes its bag), the spin loop (one SingleThreadedExecutor per process) and a small
``/diagnostics`` publisher.

See ``docs/ros.md`` for the graph, the lockstep protocol and how to run the nodes.
"""

from __future__ import annotations

import dataclasses
import gc
import signal
import sys
import time
import typing
from collections.abc import Callable, Mapping
from typing import Any

from kite_msgs_py import cdr as _cdr
from kite_msgs_py.config import Config, ConfigError
from kite_msgs_py.rosnode import init_rclpy, is_rclpy_parameter

__all__ = [
    "StartupError",
    "NODE_OPTIONS",
    "flatten",
    "unflatten",
    "declare_config",
    "ShutdownFlag",
    "spin",
    "run_node",
    "Diagnostics",
    "node_args",
    "node_main",
    "monotonic_ns",
    "wait_acknowledged",
    "cdr_joint_state",
    "read_joint_state",
    "names_block",
    "WAITING_FOR_OPERATOR",
]

#: kite-plant's ``waiting_for`` (its start-up diagnostics) when only the operator's start signal
#: is missing: kite-fly --wall-clock activates the controller then
WAITING_FOR_OPERATOR = "the operator"

#: Options of every kitetrack sim node: parameters come from --params-file / -p, declared
#: with their own types, then validated by the typed configs. (Turning the parameter
#: services off to shorten rclpy's wait set made no measurable difference; they stay.)
NODE_OPTIONS = {"automatically_declare_parameters_from_overrides": True}

class StartupError(RuntimeError):
    """A start-up parameter or condition is invalid; the message is one line."""


# ---------------------------------------------------------------------------- parameters
def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"plant": {"kite": {"mass": 13.0}}}`` → ``{"plant.kite.mass": 13.0}``."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of :func:`flatten`."""
    out: dict[str, Any] = {}
    for name, value in flat.items():
        parts = name.split(".")
        d = out
        for p in parts[:-1]:
            nxt = d.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"parameter {name} conflicts with parameter {'.'.join(parts[:-1])}")
            d = nxt
        if isinstance(d.get(parts[-1]), dict):
            raise ConfigError(f"parameter {name} is a section, not a value")
        d[parts[-1]] = value
    return out


def _describe(cls: type[Config], prefix: str) -> dict[str, tuple[Any, str]]:
    """Flattened default and description of every field of ``cls`` (nested configs too)."""
    hints = typing.get_type_hints(cls)
    out: dict[str, tuple[Any, str]] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        hint = hints.get(f.name)
        name = f"{prefix}.{f.name}"
        if isinstance(hint, type) and issubclass(hint, Config):
            out.update(_describe(hint, name))
            continue
        meta = f.metadata
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        else:
            continue
        unit = meta.get("unit") or ""
        out[name] = (default, (meta.get("doc") or "") + (f" [{unit}]" if unit else ""))
    return out


def declare_config(node, sections: Mapping[str, type[Config]]) -> dict[str, Config]:
    """Declare every field of each config section as a parameter and build the configs.

    The node must be made with ``automatically_declare_parameters_from_overrides=True``
    so that ``--params-file`` and ``-p`` values are declared with their own types; the
    fields not given are declared here with their defaults and descriptions. A parameter
    outside the sections, or a value the config refuses, raises :class:`StartupError`
    with one line. Changes at run time are refused (the values are read at start-up).
    """
    from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult

    from kite_msgs_py.rosnode import rclpy_parameter_problem

    if (problem := rclpy_parameter_problem(node)) is not None:
        raise StartupError(problem)
    declared = set(node.list_parameters([], 0).names)
    for section, cls in sections.items():
        for name, (default, doc) in _describe(cls, section).items():
            if name in declared:
                continue
            value = list(default) if isinstance(default, tuple) else default
            node.declare_parameter(name, value, ParameterDescriptor(description=doc, read_only=True))
    values: dict[str, Any] = {}
    for name in node.list_parameters([], 0).names:
        if is_rclpy_parameter(name):
            continue
        head = name.split(".", 1)[0]
        if head not in sections or "." not in name:
            allowed = ", ".join(sorted(sections))
            raise StartupError(f"parameter {name} is unknown: parameters are <section>.<field> with section one of "
                               f"{allowed}")
        value = node.get_parameter(name).value
        values[name] = list(value) if isinstance(value, (list, tuple)) or hasattr(value, "tolist") else value
    nested = unflatten(values)
    configs = {}
    try:
        for section, cls in sections.items():
            configs[section] = cls.from_dict(nested.get(section))
    except (ConfigError, TypeError) as exc:
        raise StartupError(str(exc).splitlines()[0]) from None

    def refuse(params):
        names = ", ".join(p.name for p in params)
        return SetParametersResult(successful=False, reason=f"{names}: read at start-up; restart the node to change")

    node.add_on_set_parameters_callback(refuse)
    return configs


# ---------------------------------------------------------------------------- shutdown, spinning
class ShutdownFlag:
    """Set by SIGINT / SIGTERM / SIGHUP (handlers installed by :meth:`install`): the node
    stops as it does on SIGINT (the recorder drains and closes its bag). A SIGHUP that is
    ignored (``nohup``) stays ignored; one that comes (the terminal closed) had killed the
    node outright, leaving an unindexed bag without its last messages."""

    def __init__(self) -> None:
        self.signal: int | None = None

    def __bool__(self) -> bool:
        return self.signal is not None

    def install(self) -> "ShutdownFlag":
        from kite_sim import stopsignals

        def noted(signum: int) -> None:
            if self.signal is None:  # the first one says why the node stopped
                self.signal = signum

        stopsignals.install(noted, {}, (signal.SIGINT, *stopsignals.STOP_SIGNALS))
        return self


def keep_running_on_hangup(node, doing: str) -> None:
    """SIGHUP (the terminal or SSH session the node was started from closed) would stop the
    node; for kite-controller and kite-actuator-bridge that takes the kite's steering with it,
    so it is logged ("SIGHUP (the terminal closed): <doing>; ...") and the node runs on (stop it
    with SIGINT / SIGTERM). The hung-up terminal's standard streams go to /dev/null first:
    every write to them fails from then on. A SIGHUP already ignored (``nohup``) stays
    ignored. Call it after :meth:`ShutdownFlag.install` (it replaces that SIGHUP handler)."""
    from kite_sim import stopsignals

    if not stopsignals.wanted(signal.SIGHUP):
        return

    def hung_up(_signum, _frame):
        stopsignals.detach_from_terminal()
        node.get_logger().warning(f"SIGHUP (the terminal closed): {doing}; SIGINT or SIGTERM stops the node")

    signal.signal(signal.SIGHUP, hung_up)


def spin(executor, stop: Callable[[], bool], poll: Callable[[], float | None] | None = None,
         wait_s: float = 0.05, batch_s: float = 0.0, wake: Callable[[], Any] | None = None) -> None:
    """Spin the nodes of ``executor`` until ``stop()``, with a :class:`~kite_msgs_py.waitloop.WaitLoop`
    (one reused wait set; callbacks called directly; services through the executor).

    ``poll()`` runs after every wake-up (and every ``wait_s`` when idle); it may return
    how long the loop may sleep before it wants to run again [s]. ``batch_s`` > 0: after a
    wake-up that ran callbacks, sleep ``batch_s``, so that what arrives meanwhile is
    handled in one go (the recorder: one wake-up per batch instead of
    one per message). ``wake()``: the subscriptions worth waking up for before each wait
    (None: all; see ``WaitLoop``).
    """
    from kite_msgs_py.waitloop import WaitLoop

    loop = WaitLoop(executor, wake=wake)
    timeout = wait_s
    while not stop():
        if loop.spin_once(timeout) and batch_s > 0.0:
            time.sleep(batch_s)
        timeout = wait_s
        if poll is not None:
            hint = poll()
            if hint is not None:
                timeout = max(0.0, min(wait_s, hint))


#: the Fast DDS profile of kitetrack's graphs (docs/ros.md, "Fast DDS profile")
FASTDDS_PROFILE = __import__("pathlib").Path(__file__).parents[1] / "fastdds_profile.xml"
FASTDDS_PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"


def use_kitetrack_profile(environ=None) -> bool:
    """Point ``FASTRTPS_DEFAULT_PROFILES_FILE`` of ``environ`` (default ``os.environ``) at
    :data:`FASTDDS_PROFILE` unless it or ``FASTDDS_DEFAULT_PROFILES_FILE`` names a profile
    already: kite-fly does so for its graph, and a node started by hand then gets the same
    discovery and heartbeat timing (with Fast DDS's defaults a graph started by hand took
    ~5 s to come up and the plant waited 1 s for acknowledgements at the end). Returns whether
    it did."""
    import os

    environ = os.environ if environ is None else environ
    if any(environ.get(k) for k in (FASTDDS_PROFILE_ENV, "FASTDDS_DEFAULT_PROFILES_FILE")) or \
            not FASTDDS_PROFILE.exists():
        return False
    environ[FASTDDS_PROFILE_ENV] = str(FASTDDS_PROFILE)
    return True


def run_node(prog: str, argv: list[str] | None, build: Callable[[ShutdownFlag], Any], node_name: str) -> int:
    """Common ``main`` of the nodes: init rclpy without its signal handlers, install ours,
    judge the parameters files for the node called ``node_name`` before it is built
    (:func:`kite_msgs_py.rosnode.params_file_refusal`: the recorder makes its bag then, and a
    refused start had left an empty one in the way; a review), build the node (``build(flag)``
    returns an object with ``node``, ``run(executor)`` and optional ``close()``), run it; a
    :class:`StartupError` / ``ConfigError`` prints one line on stderr and exits 2."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    argv = list(sys.argv if argv is None else argv)
    use_kitetrack_profile()  # before the middleware reads it, at the first participant
    why = init_rclpy(argv, signal_handler_options=SignalHandlerOptions.NO)
    if why is not None:
        print(f"{prog}: error: {why}", file=sys.stderr, flush=True)
        return 2
    flag = ShutdownFlag().install()
    app = None
    code = 0
    try:
        from kite_msgs_py.rosnode import params_file_refusal, participant_kept

        with participant_kept():  # (the probe's participant is the node's: its name never twice in the graph)
            if (problem := params_file_refusal(argv, node_name)) is not None:
                raise StartupError(problem)
            app = build(flag)
        gc.freeze()  # start-up objects (imports, configs, the node) out of the collector's way
        executor = SingleThreadedExecutor()
        executor.add_node(app.node)
        code = app.run(executor) or 0
    except (StartupError, ConfigError) as exc:
        print(f"{prog}: error: {str(exc).splitlines()[0]}", file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if app is not None:
            try:
                close = getattr(app, "close", None)
                if close is not None:
                    close()
            finally:
                app.node.destroy_node()
        rclpy.try_shutdown()
    return code


def print_help(*parts: str | Callable[[], Any]) -> None:
    """A program's ``--help``: each text printed, each callable called (an argparse parser's
    ``print_help``), into a reader that may have gone (`kite-plant --help | head`: it has what
    it wanted), without a BrokenPipeError traceback, at once or at exit."""
    try:
        for part in parts:
            part() if callable(part) else print(part)
        sys.stdout.flush()
    except BrokenPipeError:
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit


def node_main(prog: str, doc: str, argv: list[str] | None, build: Callable[[ShutdownFlag], Any],
              node_name: str) -> int:
    """``main`` of a node whose only own option is ``--help`` (prints ``doc``); ``node_name``
    as :func:`run_node` takes it."""
    own, _ = node_args(argv)
    if own and own[0] in ("-h", "--help"):
        print_help(doc)
        return 0
    return run_node(prog, sys.argv if argv is None else [prog, *argv], build, node_name)


def node_args(argv: list[str] | None) -> tuple[list[str], list[str]]:
    """Split a command line into (own arguments, ROS arguments from ``--ros-args`` on)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i:]
    return argv, []


# ---------------------------------------------------------------------------- diagnostics
class Diagnostics:
    """``/diagnostics`` for one node: :meth:`publish` when the level changes or at least
    every ``period_ns`` of the given clock (sim or wall time)."""

    def __init__(self, node, name: str, period_ns: int = 1_000_000_000) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        from kite_msgs_py import qos, topics

        self.node = node
        self.name = name
        self.period_ns = period_ns
        self._pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.qos_profile(topics.DIAGNOSTICS))
        self._level = None
        self._message = None
        self._last_ns: int | None = None
        self._last_wall_ns: int | None = None

    def due(self, now_ns: int, level: Any = None, message: str | None = None) -> bool:
        if self._last_ns is None or level != self._level or message is not None and message != self._message:
            return True
        return now_ns - self._last_ns >= self.period_ns or now_ns < self._last_ns

    def due_wall(self, level: Any = None) -> bool:
        """As :meth:`due` while a node's clock stands still (start-up: sim time is 0 until
        the run begins): at least every ``period_ns`` of wall time, and on level changes."""
        now = time.monotonic_ns()
        if level != self._level or self._last_wall_ns is None or now - self._last_wall_ns >= self.period_ns:
            self._last_wall_ns = now
            return True
        return False

    def publish(self, now_ns: int, level: Any, message: str, values: Mapping[str, Any]) -> None:
        from kite_msgs_py import diagnostics

        st = diagnostics.status(self.name, level, message, values, hardware_id=self.node.get_fully_qualified_name())
        try:
            self._pub.publish(diagnostics.array(now_ns, [st]))
        except Exception:  # context already shut down
            return
        self._level, self._message, self._last_ns = level, message, now_ns

    def flush(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until every reader has acknowledged what was published (a
        node's last report before it exits); whether they did."""
        from rclpy.duration import Duration

        try:
            return bool(self._pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9))))
        except Exception:  # noqa: BLE001 - context already shut down
            return False


def monotonic_ns() -> int:
    return time.monotonic_ns()


def wait_acknowledged(publisher, chunk_ns: int, max_ns: int, stopped: Callable[[], bool],
                      clock: Callable[[], int] = time.monotonic_ns) -> bool:
    """Wait until every reliable reader of ``publisher`` has acknowledged all it was sent:
    in waits of ``chunk_ns`` (``stopped()``, a signal, is looked at between them), for at most
    about ``max_ns`` of ``clock`` [ns] (the wall clock). Whether they did (False when stopped
    or out of time)."""
    from rclpy.duration import Duration

    start = clock()
    while not stopped() and clock() - start < max_ns:
        if publisher.wait_for_all_acked(Duration(nanoseconds=chunk_ns)):
            return True
    return False


# ---------------------------------------------------------------------------- JointState CDR
# The internal lockstep topics are JointStates of named scalars. rclpy needs ~75 µs to
# deserialize one with 40 names; these read and write the canonical CDR directly (~5 µs).
_U32 = __import__("struct").Struct("<I")


def _align(off: int, n: int) -> int:
    return off + (-(off - 4) % n)  # CDR alignment counts from the end of the 4-byte encapsulation


def cdr_joint_state(stamp_ns: int, names, position, velocity=(), effort=()) -> bytes:
    """CDR of a JointState (frame ``ground``) with the three float64 sequences."""
    import numpy as np

    from kite_msgs_py import conversions as cv

    buf = bytearray(cv.cdr_scalars(stamp_ns, names, position)[:-8])  # drop the two empty counts
    for seq in (velocity, effort):
        arr = np.ascontiguousarray(np.asarray(seq, dtype="<f8").reshape(-1))
        buf.extend(b"\x00" * (-(len(buf) - 4) % 4))
        buf.extend(_U32.pack(arr.size))
        if arr.size:
            buf.extend(b"\x00" * (-(len(buf) - 4) % 8))
            buf.extend(arr.tobytes())
    return bytes(buf)


def read_joint_state(data: bytes, names_block: tuple[bytes, tuple[str, ...]] | None = None):
    """(stamp [ns], names, position, velocity, effort) of a JointState's CDR bytes
    (:func:`kite_msgs_py.cdr.joint_state_from_cdr`).

    ``names_block`` = (the CDR bytes of a known name sequence, its names) skips decoding
    the names when the message carries exactly those (see :func:`names_block`).
    Raises ValueError on malformed data, and on any encoding but little-endian plain CDR
    (what rclpy writes here; the caller may let rclpy decode the others).
    """
    if data[:2] != b"\x00\x01":
        raise ValueError("not little-endian plain CDR")
    try:
        return _cdr.joint_state_from_cdr(data, names_block)
    except ValueError as exc:
        raise ValueError(f"malformed JointState ({exc})") from None


def names_block(names) -> tuple[bytes, tuple[str, ...]]:
    """The CDR bytes of a name sequence as it follows the frame id ``ground``."""
    from kite_msgs_py import conversions as cv

    data = cv.cdr_scalars(0, names, [0.0] * len(names))
    off = _align(12 + 4 + len(b"ground") + 1, 4)
    end = off + 4
    for name in names:
        end = _align(end, 4) + 4 + len(name.encode()) + 1
    return bytes(data[off:end]), tuple(names)


def _import_type(msgtype: str):
    """The rclpy message class of "pkg/msg/Type" (or a bag's "pkg/Type")."""
    from kite_msgs_py.bag import message_class

    return message_class(msgtype)
