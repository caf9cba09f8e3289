"""``kite-operator``: the ground station's command line for a running kite-controller (there is
no ``ros2`` CLI here): hand the kite to the controller and take it back (its lifecycle), read
and change its parameters (a reference move is a parameter change), watch the stack's
diagnostics.

    kite-operator --namespace /kite1 state            # unconfigured / inactive / active / finalized
    kite-operator --namespace /kite1 fly              # configure (if needed) and activate: the controller flies
    kite-operator --namespace /kite1 deactivate       # commands stop at once: the kite is the pilot's again
    kite-operator --namespace /kite1 set reference_azimuth=0.14 reference_elevation=0.49   # [rad]
    kite-operator --namespace /kite1 get steering_limit on_stale
    kite-operator --namespace /kite1 status           # the latest /diagnostics line of every node of the kite
    kite-operator --namespace /kite1 status --watch   # ... as they come, until Ctrl-C

Transitions: ``configure``, ``activate``, ``deactivate``, ``cleanup``, ``shutdown`` (one
each), and ``fly`` (whatever leads to active). A value given to ``set`` is read as YAML and
converted to the parameter's declared type (``20`` for a float parameter is 20.0); the node
itself validates it and its refusal is printed as it gives it.

Exit status: 0 done; 1 the node refused (a transition, a value, an unknown parameter); 2 a
usage error; 3 the node did not answer within ``--timeout`` (not running, another
``ROS_DOMAIN_ID``, another namespace).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

__all__ = ["main", "make_parser", "coerce"]

EXIT_REFUSED = 1
EXIT_USAGE = 2
EXIT_UNREACHABLE = 3
_COMMANDS = ("state", "fly", "configure", "activate", "deactivate", "cleanup", "shutdown", "get", "set", "status")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints the usage too)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def make_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="kite-operator", description="Operate a running kite-controller: lifecycle, parameters, "
                                                  "diagnostics.", epilog=__doc__.split("\n\n", 1)[1],
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--namespace", default="/", metavar="NS", help="the kite's namespace (default: /)")
    p.add_argument("--node", default="kite_controller", metavar="NAME", help="the controller's node name "
                                                                              "(default: kite_controller)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="how long to wait for the node's services [s] (default 10; discovery takes 1-5 s)")
    p.add_argument("command", choices=_COMMANDS, metavar="COMMAND", help=", ".join(_COMMANDS))
    p.add_argument("args", nargs="*", metavar="ARG", help="get: NAME ...; set: NAME=VALUE ...")
    p.add_argument("--watch", action="store_true", help="status: print every status as it comes, until Ctrl-C")
    p.add_argument("--values", action="store_true", help="status: the statuses' values too")
    return p


def coerce(name: str, text: str, type_code: int) -> Any:
    """The value ``text`` (YAML) as the declared type ``type_code`` of ``rcl_interfaces/ParameterType``
    demands; ValueError naming the parameter and the type otherwise."""
    import yaml
    from rcl_interfaces.msg import ParameterType as T

    try:
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        value = text
    kinds = {T.PARAMETER_BOOL: (bool, "true or false"), T.PARAMETER_INTEGER: (int, "an integer"),
             T.PARAMETER_DOUBLE: (float, "a number"), T.PARAMETER_STRING: (str, "a string")}
    arrays = {T.PARAMETER_BOOL_ARRAY: T.PARAMETER_BOOL, T.PARAMETER_INTEGER_ARRAY: T.PARAMETER_INTEGER,
              T.PARAMETER_DOUBLE_ARRAY: T.PARAMETER_DOUBLE, T.PARAMETER_STRING_ARRAY: T.PARAMETER_STRING}

    def one(v, code):
        kind, what = kinds[code]
        if kind is str:
            return v if isinstance(v, str) else text if code == type_code else str(v)
        if kind is float and isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
        if isinstance(v, kind) and (kind is bool or not isinstance(v, bool)):
            return v
        raise ValueError(f"{name} = {text} has the wrong type: expected {what}")

    if type_code in kinds:
        return one(value, type_code)
    if type_code in arrays:
        if not isinstance(value, list):
            raise ValueError(f"{name} = {text} has the wrong type: expected a list like [1.0, 2.0]")
        return [one(v, arrays[type_code]) for v in value]
    raise ValueError(f"{name} has a type this tool does not set ({type_code})")


class _Session:
    """The operator's node on its own context, and the clients it needs."""

    def __init__(self, target: str, timeout_s: float) -> None:
        import os

        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from kite_sim.lifecycle import LifecycleClient

        self.target = target
        self.timeout_s = timeout_s
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f"kite_operator_{os.getpid()}", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.lifecycle = LifecycleClient(self.node, self.executor)

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=self.context)

    def state(self) -> str | None:
        return self.lifecycle.state(self.target, self.timeout_s, wait_for_service=True)

    def parameters(self):
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, self.target)
        return client if client.wait_for_services(timeout_sec=self.timeout_s) else None


def _unreachable(target: str, what: str, timeout_s: float) -> int:
    print(f"kite-operator: {target} did not answer {what} within {timeout_s:g} s (not running, another "
          f"ROS_DOMAIN_ID or namespace?)", file=sys.stderr)
    return EXIT_UNREACHABLE


def _transition(s: _Session, command: str) -> int:
    state = s.state()
    if state is None:
        return _unreachable(s.target, "on ~/get_state", s.timeout_s)
    if command == "fly":
        steps = {"unconfigured": ("configure", "activate"), "inactive": ("activate",), "active": ()}.get(state)
        if steps is None:
            print(f"kite-operator: {s.target} is {state}: it cannot fly again without a restart", file=sys.stderr)
            return EXIT_REFUSED
    else:
        steps = (command,)
    why = s.lifecycle.change_state(s.target, steps, s.timeout_s)
    if why:
        print(f"kite-operator: {why} (it is {state})", file=sys.stderr)
        return EXIT_UNREACHABLE if "not offered" in why or "no answer" in why else EXIT_REFUSED
    print(s.lifecycle.state(s.target, s.timeout_s) or "?")
    return 0


def _get(s: _Session, names: list[str]) -> int:
    from rclpy.parameter import parameter_value_to_python
    from rcl_interfaces.msg import ParameterType

    client = s.parameters()
    if client is None:
        return _unreachable(s.target, "on its parameter services", s.timeout_s)
    # the node answers get_parameters with nothing for a name it has not declared: ask the types first
    types = s.lifecycle.answer(client.get_parameter_types(names), s.timeout_s)
    if types is None:
        return _unreachable(s.target, "get_parameter_types", s.timeout_s)
    missing = [n for n, code in zip(names, types.types) if code == ParameterType.PARAMETER_NOT_SET]
    missing += names[len(types.types):]
    known = [n for n in names if n not in missing]
    result = s.lifecycle.answer(client.get_parameters(known), s.timeout_s) if known else None
    if known and result is None:
        return _unreachable(s.target, "get_parameters", s.timeout_s)
    values = dict(zip(known, result.values)) if known else {}
    for name in names:
        if name in values:
            print(f"{name} = {parameter_value_to_python(values[name])!r}")
        else:
            print(f"kite-operator: {s.target} has no parameter {name}", file=sys.stderr)
    return EXIT_REFUSED if missing else 0


def _set(s: _Session, assignments: list[str]) -> int:
    from rclpy.parameter import Parameter
    from rcl_interfaces.msg import ParameterType

    pairs = []
    for item in assignments:
        name, sep, text = item.partition("=")
        if not sep or not name:
            print(f"kite-operator: error: {item!r} is not NAME=VALUE", file=sys.stderr)
            return EXIT_USAGE
        pairs.append((name, text))
    client = s.parameters()
    if client is None:
        return _unreachable(s.target, "on its parameter services", s.timeout_s)
    types = s.lifecycle.answer(client.get_parameter_types([n for n, _ in pairs]), s.timeout_s)
    if types is None:
        return _unreachable(s.target, "get_parameter_types", s.timeout_s)
    codes = [*types.types, *[ParameterType.PARAMETER_NOT_SET] * (len(pairs) - len(types.types))]
    params = []
    for (name, text), code in zip(pairs, codes):
        if code == ParameterType.PARAMETER_NOT_SET:
            print(f"kite-operator: {s.target} has no parameter {name}", file=sys.stderr)
            return EXIT_REFUSED
        try:
            params.append(Parameter(name, value=coerce(name, text, code)))
        except ValueError as exc:
            print(f"kite-operator: {exc}", file=sys.stderr)
            return EXIT_REFUSED
    # one request: the node applies the values one by one, each validated on its own
    result = s.lifecycle.answer(client.set_parameters(params), s.timeout_s)
    if result is None:
        return _unreachable(s.target, "set_parameters", s.timeout_s)
    code = 0
    for p, r in zip(params, result.results):
        if r.successful:
            print(f"{p.name} = {p.value!r}")
        else:
            print(f"kite-operator: {p.name} = {p.value!r} refused: {r.reason}", file=sys.stderr)
            code = EXIT_REFUSED
    return code


def _status(s: _Session, namespace: str, watch: bool, values: bool) -> int:
    from diagnostic_msgs.msg import DiagnosticArray

    from kite_msgs_py import diagnostics, qos, topics

    prefix = "" if namespace in ("", "/") else namespace.rstrip("/") + "/"
    seen: dict[tuple[str, str], dict] = {}

    def line(d: dict) -> str:
        text = f"{d['level']:<5} {d['name']} ({d['hardware_id']}): {d['message']}"
        if values:
            text += "".join(f"\n      {k} = {v}" for k, v in d["values"].items())
        return text

    def on_diag(msg) -> None:
        for st in msg.status:
            d = {**diagnostics.status_to_dict(st), "hardware_id": st.hardware_id}
            if not d["hardware_id"].startswith(prefix):
                continue
            seen[(d["hardware_id"], d["name"])] = d
            if watch:
                print(line(d), flush=True)

    s.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.qos_profile(topics.DIAGNOSTICS))
    end = time.monotonic() + (float("inf") if watch else min(s.timeout_s, 3.0))
    try:
        while time.monotonic() < end:
            s.executor.spin_once(timeout_sec=0.1)
    except KeyboardInterrupt:
        return 0
    if not seen:
        print(f"kite-operator: no /diagnostics from {prefix or '/'}* within {min(s.timeout_s, 3.0):g} s",
              file=sys.stderr)
        return EXIT_UNREACHABLE
    for key in sorted(seen):
        print(line(seen[key]))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    namespace = "/" + args.namespace.strip("/") if args.namespace.strip("/") else "/"
    target = f"{namespace.rstrip('/')}/{args.node}"
    if not args.timeout > 0:
        print(f"kite-operator: error: --timeout {args.timeout:g} is out of range: must be > 0 [s]", file=sys.stderr)
        return EXIT_USAGE
    if args.command in ("get", "set") and not args.args:
        print(f"kite-operator: error: {args.command} needs {'NAME' if args.command == 'get' else 'NAME=VALUE'} ...",
              file=sys.stderr)
        return EXIT_USAGE
    if args.command not in ("get", "set") and args.args:
        print(f"kite-operator: error: {args.command} takes no arguments (got {' '.join(args.args)})", file=sys.stderr)
        return EXIT_USAGE
    if (args.watch or args.values) and args.command != "status":
        print("kite-operator: error: --watch and --values go with status", file=sys.stderr)
        return EXIT_USAGE
    from kite_sim.nodes import use_kitetrack_profile

    use_kitetrack_profile()  # the stack's discovery timing, before the first participant
    session = _Session(target, args.timeout)
    try:
        if args.command == "state":
            state = session.state()
            if state is None:
                return _unreachable(target, "on ~/get_state", args.timeout)
            print(state)
            return 0
        if args.command == "get":
            return _get(session, args.args)
        if args.command == "set":
            return _set(session, args.args)
        if args.command == "status":
            return _status(session, namespace, args.watch, args.values)
        return _transition(session, args.command)
    except KeyboardInterrupt:
        return 130
    finally:
        session.close()


if __name__ == "__main__":
    sys.exit(main())
