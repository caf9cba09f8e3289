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
    kite-operator --namespace /kite1 check            # pre-flight: data in, sets complete, an actuator listening

Transitions: ``configure``, ``activate``, ``deactivate``, ``cleanup``, ``shutdown`` (one
each), and ``fly`` (whatever leads to active). A value given to ``set`` is read as YAML and
converted to the parameter's declared type (``20`` for a float parameter is 20.0); the node
itself validates it and its refusal is printed as it gives it.

``check`` is docs/hardware.md's pre-flight check in one command: it watches the kite's
/diagnostics for ``--gather`` seconds and the graph, and prints one PASS / WARN / FAIL line
per item (the controller's state; a publisher on each measurement topic; sets completing at
the controller's rate, none dropped for their stamps; a driver, not only the recorder, on
kite/steering; a recorder; every other node's own status). It changes nothing.

Exit status: 0 done (``check``: no FAIL); 1 the node refused (a transition, a value, an
unknown parameter; ``check``: a FAIL); 2 a usage error; 3 the node did not answer within
``--timeout`` (not running, another ``ROS_DOMAIN_ID``, another namespace); 130 interrupted
(Ctrl-C; ``status --watch`` ends so with 0).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from kite_sim.lifecycle import SOURCES, TRANSITIONS

__all__ = ["main", "make_parser", "coerce", "preflight"]

EXIT_REFUSED = 1
EXIT_USAGE = 2
EXIT_UNREACHABLE = 3
EXIT_INTERRUPTED = 130
#: the transitions this tool can send from each primary state (kite_sim.lifecycle.SOURCES turned round)
VALID_TRANSITIONS = {state: tuple(t for t in TRANSITIONS if state in SOURCES[t])
                     for state in ("unconfigured", "inactive", "active", "finalized")}
#: fly: how long to watch the controller's reports for measurement sets completing [s] (it
#: reports once a second)
FLY_DATA_S = 3.0
#: status: how long to gather the other nodes' reports after the first one [s]
STATUS_GATHER_S = 1.5
#: status: how long to wait after the last /diagnostics publisher was matched [s] (a report's
#: period and a little)
STATUS_AFTER_MATCH_S = 1.2
#: status: the longest it gathers after the first status [s]
STATUS_GATHER_MAX_S = 5.0
_COMMANDS = ("state", "fly", "configure", "activate", "deactivate", "cleanup", "shutdown", "get", "set", "status",
             "check")
#: check: sets complete at least this share of the controller's rate to PASS (else WARN)
CHECK_RATE_SHARE = 0.8
#: check: a median age of the sets on arrival above this is worth a WARN [ms] (the thesis:
#: above 100 ms of loop latency the tracking degrades; 130 ms is the pod-grade rehearsal's)
CHECK_SET_AGE_MS = 150.0
#: check: how long to watch the diagnostics after the controller's first status [s]
CHECK_GATHER_S = 3.0
#: check and fly: how long to look again for a driver of the steering topic when none was found [s]
CHECK_READER_GRACE_S = 2.0
#: check: the status name every kite-controller reports under (a second one in the kite's
#: namespace, a fallback beside the primary, is told apart by its node name)
STATUS_CONTROLLER = "kitetrack/controller"
#: check: readers of kite/steering that record it (kite-record, ros2 bag)
RECORDER_NODES = ("kite_recorder", "rosbag2_recorder")
#: check: readers of kite/steering that are tools, not the pod's driver (and every hidden node, "_...")
TOOL_NODES = ("kite_operator", "kite_viz", "foxglove_bridge", "rqt", "rviz", "ros2cli", "_")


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
    p.add_argument("--force", action="store_true", help="fly: activate even when the controller completes no "
                                                         "measurement set (fly waits up to 3 s for two of its "
                                                         "reports to show sets completing)")
    p.add_argument("--watch", action="store_true", help="status: print every status as it comes, until Ctrl-C")
    p.add_argument("--values", action="store_true", help="status: the statuses' values too")
    p.add_argument("--gather", type=float, metavar="S",
                   help="check: how long to watch the diagnostics after the controller's first status [s] "
                        "(default 3; at least 1.5, for two of its once-a-second reports)")
    return p


def coerce(name: str, text: str, type_code: int) -> Any:
    """The value ``text`` (YAML) as the declared type ``type_code`` of ``rcl_interfaces/ParameterType``
    demands; ValueError naming the parameter and the type otherwise."""
    import yaml
    from rcl_interfaces.msg import ParameterType as T

    def number(v, kind):
        """``1e-3`` and ``-.5`` are numbers (PyYAML's YAML 1.1 reads them as strings), ``010``
        the decimal 10 (as the node's parameter files refuse it, nobody means octal 8)."""
        if isinstance(v, str):
            try:
                return int(v.replace("_", ""), 10) if kind is int else float(v)
            except ValueError:
                return v
        return v

    try:
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        value = text
    if type_code in (T.PARAMETER_INTEGER, T.PARAMETER_DOUBLE):
        if ":" in text:  # YAML 1.1's base 60 (1:30 is 90): nobody means it for a parameter
            raise ValueError(f"{name} = {text} has the wrong type: expected "
                             f"{'an integer' if type_code == T.PARAMETER_INTEGER else 'a number'}")
        parsed = number(text.strip(), int if type_code == T.PARAMETER_INTEGER else float)
        value = value if isinstance(parsed, str) else parsed  # (0x10: YAML's 16)
    kinds = {T.PARAMETER_BOOL: (bool, "true or false"), T.PARAMETER_INTEGER: (int, "an integer"),
             T.PARAMETER_DOUBLE: (float, "a number"), T.PARAMETER_STRING: (str, "a string")}
    arrays = {T.PARAMETER_BOOL_ARRAY: T.PARAMETER_BOOL, T.PARAMETER_INTEGER_ARRAY: T.PARAMETER_INTEGER,
              T.PARAMETER_DOUBLE_ARRAY: T.PARAMETER_DOUBLE, T.PARAMETER_STRING_ARRAY: T.PARAMETER_STRING}

    def one(v, code):
        kind, what = kinds[code]
        if kind in (int, float):
            v = number(v, kind)
        if kind is str:
            return v if isinstance(v, str) else text if code == type_code else str(v)
        if kind is float and isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
        if isinstance(v, kind) and (kind is bool or not isinstance(v, bool)):
            return v
        raise ValueError(f"{name} = {text} has the wrong type: expected {what}")

    if type_code in kinds:
        out = one(value, type_code)
        if type_code == T.PARAMETER_INTEGER and not -2**63 <= out < 2**63:
            raise ValueError(f"{name} = {text} is out of range: must be a 64-bit integer")
        return out
    if type_code in arrays:
        try:  # the items as typed (BaseLoader: every scalar a string), each read as one value is
            items = yaml.load(text, Loader=yaml.BaseLoader) if text.strip() else None
        except yaml.YAMLError:
            items = None
        if not isinstance(items, list):
            raise ValueError(f"{name} = {text} has the wrong type: expected a list like [1.0, 2.0]")
        # (read as YAML, a string list's off and 010 became 'False' and '8', a double list's
        # 010 and 1:30 8.0 and 90.0; a review)
        element = arrays[type_code]
        if element == T.PARAMETER_STRING:  # as YAML's flow list gives them (quotes taken off), not read again
            return [item if isinstance(item, str) else one(item, element) for item in items]
        return [coerce(name, item, element) if isinstance(item, str) else one(item, element) for item in items]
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

        try:
            self.node.destroy_node()
            self.executor.shutdown(timeout_sec=1.0)
        finally:
            rclpy.try_shutdown(context=self.context)

    def state(self) -> str | None:
        return self.lifecycle.state(self.target, self.timeout_s, wait_for_service=True)

    def parameters(self):
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, self.target)
        if not client.wait_for_services(timeout_sec=self.timeout_s):
            return None
        self.lifecycle.settle()  # its answers need the services to have matched it too (kite_sim.lifecycle)
        return client


def _unreachable(target: str, what: str, timeout_s: float, session: "_Session | None" = None) -> int:
    """One line, exit 3; with ``session``, the nodes of the target's name the graph holds
    elsewhere (a wrong --namespace had said nothing of the controller that was there)."""
    seen = ""
    if session is not None:
        name = target.rsplit("/", 1)[-1]
        try:
            found = sorted(f"{ns.rstrip('/')}/{n}" for n, ns in session.node.get_node_names_and_namespaces()
                           if n == name and f"{ns.rstrip('/')}/{n}" != target)
        except Exception:  # noqa: BLE001 - the graph could not be read: the line without it
            found = []
        if found:
            seen = f"; the graph has {', '.join(found[:5])} (--namespace {found[0].rsplit('/', 1)[0] or '/'}?)"
    print(f"kite-operator: {target} did not answer {what} within {timeout_s:g} s (not running, not a managed "
          f"node, another ROS_DOMAIN_ID or namespace?){seen}", file=sys.stderr)
    return EXIT_UNREACHABLE


def _drivers(readers: list[str]) -> list[str]:
    """The readers of kite/steering that are no recorder and no tool: the pod's driver, or
    kite-actuator-bridge (``check``'s actuator item and ``fly``'s judge them alike)."""
    return [n for n in readers if not n.startswith(RECORDER_NODES + TOOL_NODES)]


def steering_refusal(readers: list[str], bridge: dict | None, steering: str = "kite/steering") -> str:
    """Why ``fly`` must not hand the controller the kite for want of an actuator ("" if it
    may): ``readers``, the node names subscribed to ``steering`` (kite/steering, or a fallback
    controller's kite/steering_fallback); ``bridge``, the latest
    status of kite-actuator-bridge in the kite's namespace (None: none). Nothing but a recorder
    or a tool reads the commands, or the bridge says nothing reads its output (a walkthrough:
    fly had activated a controller whose commands reached no actuator)."""
    if not _drivers(readers):
        return (f"nothing but a recorder or a tool subscribes {steering} ("
                + ("is kite-actuator-bridge running?)" if steering != "kite/steering" else
                   "is the pod's driver running?)"))
    if bridge is not None and bridge.get("message", "").startswith("nothing subscribes "):
        return f"kite-actuator-bridge says {bridge['message'].split(';')[0]}"
    return ""


def _steering_topic(s: _Session) -> str:
    """The relative name the target controller sends its commands on: kite/steering, or
    kite/steering_fallback for a controller started with ``--role fallback`` (from its
    publishers as the graph has them; kite/steering when the graph has none yet)."""
    from kite_msgs_py import topics

    ns, name = s.target.rsplit("/", 1)
    try:
        published = {t for t, _ in s.node.get_publisher_names_and_types_by_node(name, ns or "/")}
    except Exception:  # noqa: BLE001 - not in the graph (yet): the primary's name
        return topics.STEERING
    return topics.STEERING_FALLBACK if f"{ns}/{topics.STEERING_FALLBACK}" in published else topics.STEERING


def _steering_readers(s: _Session, topic: str) -> list:
    """The subscriptions of the steering ``topic`` as the graph has them; with no driver among
    them (:func:`_drivers`) this process may not have discovered it yet (a loaded machine; seen
    in the suite), so the graph is asked again for at most CHECK_READER_GRACE_S: what ``check``
    and ``fly`` judge the actuator by."""
    infos = s.node.get_subscriptions_info_by_topic(topic)
    grace = time.monotonic() + CHECK_READER_GRACE_S
    while not _drivers([i.node_name for i in infos]) and time.monotonic() < grace:
        s.executor.spin_once(timeout_sec=0.1)
        infos = s.node.get_subscriptions_info_by_topic(topic)
    return infos


def _fly_refusal(s: _Session) -> str:
    """Why ``fly`` must not activate the controller ("" if it may), from one watch of
    /diagnostics: its reports must show usable measurement sets completing (its
    ``sets_completed`` less ``sets_rejected`` grew between two of its reports, one a second:
    it had activated a controller with no data, which then takes the kite the moment data
    appear; a walkthrough), and an actuator must hear the commands (:func:`steering_refusal`,
    with kite-actuator-bridge's status if it is among the readers). The watch starts once the
    subscription has matched a publisher of /diagnostics and lasts FLY_DATA_S, within
    ``--timeout`` (if longer). A controller on sim time is not judged for its sets: its reports
    come once a second of the sim's clock, which an inactive controller may hold up (a
    lockstep graph waits for its answers)."""
    from diagnostic_msgs.msg import DiagnosticArray

    from kite_msgs_py import diagnostics, qos, topics

    client = s.parameters()
    sim_time = (_values(s, client, ["use_sim_time"]) or {}).get("use_sim_time") if client is not None else None
    ns = s.target.rsplit("/", 1)[0]
    reports: list[dict] = []
    bridge: dict = {}

    def on_diag(msg) -> None:
        for st in msg.status:
            if st.hardware_id == s.target:
                reports.append(diagnostics.status_to_dict(st))
            elif st.name == "kitetrack/actuator_bridge" and st.hardware_id.rsplit("/", 1)[0] == ns:
                bridge["status"] = diagnostics.status_to_dict(st)

    def count(d: dict, key: str) -> int:
        try:
            return int(d["values"][key])
        except (KeyError, ValueError):
            return 0

    def usable(d: dict) -> int:  # (a rejected set is completed too: NaN from an INS counts there)
        return count(d, "sets_completed") - count(d, "sets_rejected")

    steering = _steering_topic(s)

    def readers() -> list[str]:
        return [i.node_name for i in s.node.get_subscriptions_info_by_topic(f"{ns}/{steering}")]

    sets_ok = sim_time is True
    sub = s.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.qos_profile(topics.DIAGNOSTICS))
    try:
        bound = time.monotonic() + max(FLY_DATA_S, s.timeout_s)
        end = bound
        while time.monotonic() < min(end, bound):
            s.executor.spin_once(timeout_sec=0.05)
            if end == bound and sub.get_publisher_count():  # matched: two of its reports from here
                end = time.monotonic() + FLY_DATA_S
            sets_ok = sets_ok or (len(reports) >= 2 and usable(reports[-1]) > usable(reports[0]))
            # done once the sets flow and the bridge, if it reads the commands, has reported
            if sets_ok and ("status" in bridge or not any(n.startswith("kite_actuator_bridge") for n in readers())):
                break
    finally:
        s.node.destroy_subscription(sub)
    if not sets_ok:
        if not reports:
            return "no status from it on /diagnostics, so no sign that measurement sets complete"
        first, last = reports[0], reports[-1]
        completed = max(0, count(last, "sets_completed") - count(first, "sets_completed"))
        rejected = max(0, count(last, "sets_rejected") - count(first, "sets_rejected"))
        return (f"it completes no usable measurement set ({completed} completed, {rejected} of them rejected, over its "
                f"last {len(reports)} reports)")
    found = [i.node_name for i in _steering_readers(s, f"{ns}/{steering}")]
    return steering_refusal(found, bridge.get("status"), steering)


def _transition(s: _Session, command: str, force: bool = False) -> int:
    state = s.state()
    if state is None:
        return _unreachable(s.target, "on ~/get_state", s.timeout_s, s)
    if command == "fly":
        steps = {"unconfigured": ("configure", "activate"), "inactive": ("activate",), "active": ()}.get(state)
        if steps is None:
            print(f"kite-operator: {s.target} is {state}: fly works from unconfigured, inactive or active"
                  + (" (a finalized node flies again only after a restart)" if state == "finalized" else ""),
                  file=sys.stderr)
            return EXIT_REFUSED
        if steps and not force and (why := _fly_refusal(s)):
            print(f"kite-operator: not flying {s.target}: {why}; activated, it would take the kite "
                  + ("the moment data appear" if why.startswith(("it completes", "no status")) else
                     "with no actuator to steer it") +
                  " (kite-operator check says what is missing; fly --force activates it all the same)",
                  file=sys.stderr)
            return EXIT_REFUSED
    else:
        steps = (command,)
    why = s.lifecycle.change_state(s.target, steps, s.timeout_s)
    now = s.lifecycle.state(s.target, s.timeout_s)
    if why and command == "fly" and now == "active":  # another operator's fly got there first
        why = ""
    if why:
        valid = VALID_TRANSITIONS.get(now or "", ())
        print(f"kite-operator: {why} (it was {state}, it is {now or 'unknown'}; from there: "
              f"{', '.join(valid) if valid else 'none'})", file=sys.stderr)
        return EXIT_UNREACHABLE if "not offered" in why or "no answer" in why else EXIT_REFUSED
    print(now or "?")
    return 0


def _types(s: _Session, client, names: list[str]) -> list[int] | None:
    """The declared type code of each name (PARAMETER_NOT_SET for a name the node has not
    declared, also when its answer is short); None without an answer."""
    from rcl_interfaces.msg import ParameterType

    answer = s.lifecycle.ask(lambda: client.get_parameter_types(names), s.timeout_s)
    if answer is None:
        return None
    if len(answer.types) == len(names):
        return list(answer.types)
    # rclpy answers with an empty list when one name is undeclared: ask name by name
    codes = []
    for name in names:
        one = s.lifecycle.ask(lambda: client.get_parameter_types([name]), s.timeout_s)
        if one is None:
            return None
        codes.append(one.types[0] if len(one.types) == 1 else ParameterType.PARAMETER_NOT_SET)
    return codes


def _values(s: _Session, client, names: list[str]) -> dict[str, Any] | None:
    """{name: value} of declared parameters ``names``, as Python values; None without a
    whole answer."""
    from rclpy.parameter import parameter_value_to_python

    answer = s.lifecycle.ask(lambda: client.get_parameters(names), s.timeout_s)
    if answer is None or len(answer.values) != len(names):
        return None
    return dict(zip(names, map(parameter_value_to_python, answer.values)))


def _get(s: _Session, names: list[str]) -> int:
    from rcl_interfaces.msg import ParameterType

    client = s.parameters()
    if client is None:
        return _unreachable(s.target, "on its parameter services", s.timeout_s)
    # the node answers get_parameters with nothing for a name it has not declared: ask the types first
    codes = _types(s, client, names)
    if codes is None:
        return _unreachable(s.target, "get_parameter_types", s.timeout_s)
    known = [n for n, code in zip(names, codes) if code != ParameterType.PARAMETER_NOT_SET]
    values = _values(s, client, known) if known else {}
    if values is None:
        return _unreachable(s.target, "get_parameters", s.timeout_s)
    for name in names:
        if name in values:
            print(f"{name} = {values[name]!r}")
        else:
            print(f"kite-operator: {s.target} has no parameter {name}", file=sys.stderr)
    return 0 if len(values) == len(names) else EXIT_REFUSED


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
    codes = _types(s, client, [n for n, _ in pairs])
    if codes is None:
        return _unreachable(s.target, "get_parameter_types", s.timeout_s)
    params = []
    for (name, text), code in zip(pairs, codes):
        if code == ParameterType.PARAMETER_NOT_SET:
            print(f"kite-operator: {s.target} has no parameter {name}", file=sys.stderr)
            return EXIT_REFUSED
        try:
            # typed as declared: an empty list would otherwise be taken for a byte array
            params.append(Parameter(name, Parameter.Type(code), coerce(name, text, code)))
        except ValueError as exc:
            print(f"kite-operator: {exc}", file=sys.stderr)
            return EXIT_REFUSED
    # atomically: all the values are taken or none (one by one, a pair moving the figure eight
    # with a bad second value moved it half-way and exited 1; a review). The node validates
    # them together, and a move of the curve's place is one retarget
    # asked again after 1 s unanswered, as get is (a lost answer was exit 3 "not running", the
    # values perhaps set): absolute values set twice are the same change, the second none
    result = s.lifecycle.ask(lambda: client.set_parameters_atomically(params), s.timeout_s)
    if result is None:
        return _unreachable(s.target, "set_parameters_atomically", s.timeout_s)
    if not result.result.successful:
        what = ", ".join(f"{p.name} = {p.value!r}" for p in params)
        none = " (none of them set)" if len(params) > 1 else ""
        print(f"kite-operator: {what} refused{none}: {result.result.reason}", file=sys.stderr)
        return EXIT_REFUSED
    for p in params:
        print(f"{p.name} = {p.value!r}")
    return 0


def _kite_nodes(s: _Session, namespace: str) -> set[str]:
    """The names of the nodes in ``namespace`` now that no node in another namespace has (a
    driver's diagnostic_updater names its statuses "<node>: <task>" and sets a hardware_id of
    its own, a device or a host; /diagnostics is shared, so the bare name of a node every kite
    runs, pod_driver, would take another kite's status). ``namespace`` as main() normalised it."""
    graph = s.node.get_node_names_and_namespaces()
    elsewhere = {name for name, node_ns in graph if node_ns != namespace}
    return {name for name, node_ns in graph if node_ns == namespace and name not in elsewhere}


def _reports_for(d: dict, prefix: str, nodes: set[str]) -> bool:
    """Whether status ``d`` is of the kite's namespace: by its hardware_id (kitetrack's nodes
    give their full name), or by the node its name begins with (diagnostic_updater's
    "<node>: <task>"; such statuses had been left out, a driver's ERROR unseen; a review)."""
    return d["hardware_id"].startswith(prefix) or _of_node(d, nodes)


def _of_node(d: dict, nodes: set[str]) -> bool:
    """Whether status ``d``'s name begins with one of ``nodes`` (diagnostic_updater's "<node>: <task>")."""
    return d["name"].split(":", 1)[0].strip() in nodes


def _status(s: _Session, namespace: str, watch: bool, values: bool) -> int:
    from diagnostic_msgs.msg import DiagnosticArray

    from kite_msgs_py import diagnostics, qos, topics

    prefix = "" if namespace in ("", "/") else namespace.rstrip("/") + "/"
    seen: dict[tuple[str, str], dict] = {}
    first_seen: dict[str, float] = {}

    def line(d: dict) -> str:
        text = f"{d['level']:<5} {d['name']} ({d['hardware_id']}): {d['message']}"
        if values:
            text += "".join(f"\n      {k} = {v}" for k, v in d["values"].items())
        return text

    nodes: set[str] = set()
    looked = [0.0]  # when the node names were last looked up [monotonic s]

    def on_diag(msg) -> None:
        if time.monotonic() - looked[0] > 1.0:
            nodes.clear()
            nodes.update(_kite_nodes(s, namespace))
            looked[0] = time.monotonic()
        for st in msg.status:
            d = diagnostics.status_to_dict(st)
            if not _reports_for(d, prefix, nodes):
                continue
            seen[(d["hardware_id"], d["name"])] = d
            if watch:
                print(line(d), flush=True)

    sub = s.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag,
                                     qos.qos_profile(topics.DIAGNOSTICS))
    # up to --timeout for discovery and a first status; then STATUS_GATHER_S for the others
    # (every node reports at least once a second), and at least a report's period after the
    # last /diagnostics publisher was matched: a node on the middleware's discovery defaults
    # (a controller started by hand) can be matched seconds after the first, and had been left
    # out of 2 in 10 answers (a walkthrough)
    timeout_end = time.monotonic() + (float("inf") if watch else s.timeout_s)
    end = timeout_end
    writers, matched_at = sub.get_publisher_count(), time.monotonic()
    try:
        while time.monotonic() < end:
            s.executor.spin_once(timeout_sec=0.1)
            if sub.get_publisher_count() != writers:
                writers, matched_at = sub.get_publisher_count(), time.monotonic()
            if seen and not watch:
                first = first_seen.setdefault("t", time.monotonic())
                # (at most STATUS_GATHER_MAX_S after the first: other kites' nodes coming and going
                # in the domain change the count too; a review)
                end = min(timeout_end, first + STATUS_GATHER_MAX_S,
                          max(first + STATUS_GATHER_S, matched_at + STATUS_AFTER_MATCH_S))
    except KeyboardInterrupt:
        if not watch:
            raise
        return 0  # the way --watch ends
    if not seen:
        print(f"kite-operator: no /diagnostics from {prefix or '/'}* within {s.timeout_s:g} s", file=sys.stderr)
        return EXIT_UNREACHABLE
    for key in sorted(seen):
        print(line(seen[key]))
    return 0


def preflight(ns: str, state: str | None, publishers: dict[str, int], steering_readers: list[str],
              controller: list[tuple[float, dict]], rate_hz: float | None, others: dict[str, dict],
              parameters: dict[str, Any] | None = None,
              incompatible: dict[str, str] | None = None,
              steering_topic: str = "kite/steering") -> list[tuple[str, str, str]]:
    """The pre-flight check's verdicts, ROS-free: (PASS | WARN | FAIL, item, why) per item.

    ``ns`` the kite's namespace ("" at the root); ``state`` the controller's lifecycle state
    (None: no answer); ``publishers`` the publisher count of each measurement topic (relative
    name); ``steering_readers`` the node names subscribed to kite/steering; ``controller``
    the controller's statuses as (their stamp on its clock [s], status dict) in order;
    ``rate_hz`` its ``rate`` parameter; ``others`` the latest status of every other node of
    the kite by status name (kite-actuator-bridge's settings judged from its status,
    :func:`_bridge_verdict`); ``parameters`` the controller's ``controller``, ``kite_mass``,
    ``kite_area`` and ``initial_cy`` as it answered them (the adaptive law's kite: the thesis'
    defaults are a WARN), and its ``rate``, ``steering_limit``, ``measurement_timeout`` and
    ``stale_command_limit`` (the bridge's against them);
    ``incompatible`` {reader of kite/steering: why} whose QoS the controller's publisher cannot
    match (a FAIL: it receives nothing); ``steering_topic`` the relative name the controller
    sends on (a fallback controller's kite/steering_fallback: the readers are of it).
    """
    from kite_msgs_py import topics

    out: list[tuple[str, str, str]] = []
    if state in ("unconfigured", "inactive"):
        out.append(("PASS", "controller", f"{state}: not commanding; `kite-operator fly` hands it the kite"))
    elif state == "active":
        out.append(("WARN", "controller", "active: it commands the kite already"))
    else:
        out.append(("FAIL", "controller", f"{state or 'no answer on ~/get_state'}: it cannot fly the kite"))
    p = parameters or {}
    if p.get("controller") == "adaptive":
        from kite_controller.adaptive import AdaptiveControllerConfig

        mass, area, cy = p.get("kite_mass"), p.get("kite_area"), p.get("initial_cy")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (mass, area)):
            out.append(("WARN", "kite", "kite_mass and kite_area not answered"))
        else:
            default = AdaptiveControllerConfig()
            known = isinstance(cy, (int, float)) and not isinstance(cy, bool)
            kite = f"kite_mass {mass:g} kg, kite_area {area:g} m²" + (f", initial_cy {cy:.4g} /rad" if known else "")
            left = [n for n, v, d in (("kite_mass", mass, default.kite_mass), ("kite_area", area, default.kite_area))
                    if v == d]
            # within 0.1 %: the default, also typed by hand as 6.3 (0.04 % off); a fitted C_y of the
            # simulated kite itself, 6.27–6.30 for its 13.07 kg, is the user's own
            if known and abs(cy - default.initial_cy) <= 1e-3 * default.initial_cy:
                left.append("initial_cy")
            what = (f"{', '.join(left[:-1])} and {left[-1]} are the library's defaults" if len(left) > 1 else
                    f"{left[0]} is the library's default" if left else "")
            # a C_y left at the thesis' kite's lift slope: kite-identify fits the kite's own from a flight
            hint = "; kite-identify fits initial_cy from a flight" if "initial_cy" in left else ""
            said = [f"{what}, the thesis' kite's (is it yours? the parameters file{hint})"] if left else []
            if known and cy <= 0.0:
                said.append("a C_y that is not positive steers against the contract's sign (positive u turns the "
                            "kite counter-clockwise; kite-identify checks it)")
            out.append(("WARN", "kite", f"{kite}: {'; '.join(said)}") if said else ("PASS", "kite", kite))
    missing = [f"{ns}/{t}" for t in topics.MEASUREMENT_TOPICS if not publishers.get(t)]
    out.append(("FAIL", "measurements", f"no publisher on {', '.join(missing)}") if missing else
               ("PASS", "measurements", "a publisher on each of the five measurement topics"))
    if len(controller) < 2:
        out.append(("FAIL" if not controller else "WARN", "sets",
                    "no status from the controller on /diagnostics" if not controller else
                    "one status from the controller only: the sets' rate not measured (a longer --gather?)"))
    else:
        (t0, first), (t1, last) = controller[0], controller[-1]

        def grew(key: str) -> int:
            try:
                return int(last["values"][key]) - int(first["values"][key])
            except (KeyError, ValueError):
                return 0

        seen = grew("sets_completed") / (t1 - t0) if t1 > t0 else 0.0
        want = f"the controller's rate {rate_hz:g} Hz" if rate_hz else "the controller's rate unknown"
        keys = ("sets_completed", "parts_rejected_stamp", "sets_rejected")
        if t1 < t0 or any(grew(k) < 0 for k in keys):
            out.append(("WARN", "sets", "the controller's counters or clock went back during the check (a restart?): "
                                        "check again"))
        elif t1 == t0:  # its clock stood still (a sim graph that waits): no rate to measure
            out.append(("WARN" if grew("sets_completed") else "FAIL", "sets",
                        f"the controller's clock stood still over its reports; {grew('sets_completed')} sets completed"))
        elif seen == 0.0:
            # (the span of its reports, once a second: a --gather of 1.5 s sees two, 1 s apart; a review)
            out.append(("FAIL", "sets", f"none completed in the {t1 - t0:.1f} s between the controller's first and "
                                        f"last report: {last['message']}"))
        elif rate_hz and seen < CHECK_RATE_SHARE * rate_hz:
            out.append(("WARN", "sets", f"{seen:.1f} sets/s complete, {want}"))
        else:
            out.append(("PASS", "sets", f"{seen:.1f} sets/s complete, {want}"))
        if grew("parts_rejected_stamp") > 0:
            out.append(("FAIL", "stamps", f"{grew('parts_rejected_stamp')} parts dropped for their stamps in "
                                          f"{t1 - t0:.1f} s (stamp_check: are the drivers on the controller's clock?)"))
        try:
            age_ms = float(last["values"].get("set_age_ms_median", ""))
        except ValueError:  # (none yet)
            age_ms = None
        if age_ms is not None and age_ms > CHECK_SET_AGE_MS:
            # a walkthrough: drivers 0.4 s off the controller's clock passed every item, and with
            # dead_time_source measured the law took the offset for dead time (J +15 % in the sim)
            out.append(("WARN", "stamps", f"the sets reach the controller {age_ms:.0f} ms after their stamps (median): "
                                          "latency, or the drivers' clock off the controller's? With dead_time_source "
                                          "measured the law compensates it as dead time"))
        rejected, completed = grew("sets_rejected"), grew("sets_completed")
        if rejected > 0:  # the controller validates the sets while inactive too: what it would hold for
            many = rejected >= (1.0 - CHECK_RATE_SHARE) * completed
            out.append(("FAIL" if many else "WARN", "sets",
                        f"{rejected} of {completed} sets rejected (not finite, not a unit quaternion, or undecodable: "
                        "the controller's sets_rejected_*); flying, it holds its command for each"))
    recorders = [n for n in steering_readers if n.startswith(RECORDER_NODES)]
    drivers = _drivers(steering_readers)
    steering = f"{ns}/{steering_topic}"
    deaf = {n: why for n, why in (incompatible or {}).items() if n in drivers}
    drivers = [n for n in drivers if n not in deaf]
    for n, why in sorted(deaf.items()):
        out.append(("FAIL", "actuator", f"{n} subscribes {steering} with a QoS the controller's publisher cannot "
                                        f"match, so it receives nothing: {why}"))
    if drivers or not deaf:
        out.append(("PASS", "actuator", f"{', '.join(sorted(set(drivers)))} subscribes {steering}") if drivers else
                   ("FAIL", "actuator", f"nothing {'but the recorder ' if recorders else ''}subscribes {steering}: "
                                        + ("is kite-actuator-bridge running?" if steering_topic == topics.STEERING_FALLBACK
                                           else "is the pod's driver running?")))
    bridge = others.get("kitetrack/actuator_bridge")
    if bridge is not None:
        out.append(_bridge_verdict(bridge["values"], parameters or {}, fallback=steering_topic == topics.STEERING_FALLBACK))
    if not recorders and "kitetrack/recorder" not in others:
        out.append(("WARN", "recorder", "nothing records this flight (kite-record)"))
    for name, d in sorted(others.items()):
        level = {"OK": "PASS", "WARN": "WARN"}.get(d["level"], "FAIL")
        out.append((level, name.removeprefix("kitetrack/"), f"{d['level']}: {d['message']}"))
    return out


def _bridge_verdict(values: dict[str, str], parameters: dict[str, Any], fallback: bool = False) -> tuple[str, str, str]:
    """kite-actuator-bridge's settings (from its status) against the example's and the
    controller's: a scale and offset still the example's (1, 0), a steering limit under the
    controller's (the bridge would clip its commands), a command_timeout the controller's own
    watchdog could not beat (a gap in the data would trip the fail-safe first), a fallback
    standing by while the controller holds through any gap (``stale_command_limit`` 0: the
    fallback would never fly through a link that lost the kite's data only); for a
    ``fallback`` controller its fallback_timeout instead (a gap would end the fallback's
    flight)."""
    from kite_msgs_py.actuator import ActuatorBridgeConfig
    from kite_msgs_py.watchdog import watchdog_reach_s

    try:
        scale, offset = float(values["scale"]), float(values["offset"])
        limit = float(values["steering_limit"])
        timeout_name = "fallback_timeout" if fallback else "command_timeout"
        timeout = float(values[timeout_name])
    except (KeyError, ValueError):
        return ("WARN", "bridge", "kite-actuator-bridge's status has no settings (an older version?): not checked")
    example = ActuatorBridgeConfig()
    said = []
    if (scale, offset) == (example.scale, example.offset):
        said.append(f"scale {scale:g} and offset {offset:g} are the example's: are they your actuator's?")
    own_limit, own_timeout, rate = (parameters.get(k) for k in ("steering_limit", "measurement_timeout", "rate"))
    if isinstance(own_limit, float) and limit < own_limit:
        said.append(f"its steering_limit {limit:g} rad is below the controller's {own_limit:g}: it clips the "
                    "controller's commands")
    if isinstance(own_timeout, float) and isinstance(rate, float) and rate > 0:
        slowest = watchdog_reach_s(rate, own_timeout)
        if timeout <= slowest:
            said.append(f"its {timeout_name} {timeout:g} s is not above the controller's measurement_timeout plus "
                        f"its watchdog's period ({slowest:g} s): a gap in the data trips "
                        + ("it past the fallback first" if fallback else "its fail-safe first"))
    try:
        max_gap = float(values["handback_max_gap"])
    except (KeyError, ValueError):  # (a bridge without a fallback input)
        max_gap = None
    if not fallback and max_gap is not None and isinstance(rate, float) and rate > 0 and 1.0 / rate >= max_gap:
        said.append(f"its handback_max_gap {max_gap:g} s is not above the controller's command period "
                    f"{1.0 / rate:g} s: a fallback that took over would never hand the kite back")
    try:
        standing_by = int(values.get("fallback_received", "0")) > 0
    except ValueError:
        standing_by = False
    hold = parameters.get("stale_command_limit")
    older = hold is None and "measurement_timeout" in parameters  # a kite-controller before the parameter
    if not fallback and standing_by and (older or isinstance(hold, float) and hold == 0.0):
        why = ("the controller has no stale_command_limit (an older kite-controller: it holds without limit)"
               if older else "the controller's stale_command_limit is 0")
        said.append(f"a fallback controller stands by (its commands reach the bridge) but {why}: through a link "
                    "that loses the kite's data only, its held commands keep the bridge forwarding and the "
                    "fallback never flies (set it > 0, e.g. 0.5 s; docs/hardware.md, section 3)")
    if fallback and isinstance(hold, float) and hold > 0.0:
        said.append(f"its stale_command_limit is {hold:g} s: through a gap in the kite's own data the fallback falls "
                    "silent and the bridge's fail-safe takes over (neutral, which does not save a kite in crosswind "
                    "flight); the kite's last controller should hold (0)")
    text = f"scale {scale:g}, offset {offset:g}, steering_limit {limit:g} rad, {timeout_name} {timeout:g} s"
    return ("WARN", "bridge", f"{text}; " + "; ".join(said)) if said else ("PASS", "bridge", text)


def _incompatible_readers(infos, offered) -> dict[str, str]:
    """{node name: why} of the subscriptions in ``infos`` that the controller's publisher of
    ``offered`` QoS cannot match (a pod driver asking transient_local durability gets nothing)."""
    from rclpy.qos import QoSCompatibility, qos_check_compatible

    out = {}
    for info in infos:
        try:
            compatibility, reason = qos_check_compatible(offered, info.qos_profile)
        except Exception:  # noqa: BLE001 - a profile rclpy cannot judge: not ours to fail
            continue
        if compatibility == QoSCompatibility.ERROR:
            out[info.node_name] = reason.strip().removeprefix("ERROR: ").rstrip(";") or "incompatible QoS"
    return out


def _check(s: _Session, namespace: str, gather_s: float) -> int:
    from diagnostic_msgs.msg import DiagnosticArray

    from kite_msgs_py import diagnostics, qos, topics

    prefix = "" if namespace in ("", "/") else namespace.rstrip("/")
    controller: list[tuple[float, dict]] = []
    others: dict[str, dict] = {}
    arrived: dict[str, float] = {}  # when the first status counted came [monotonic s]

    foreign: dict[str, dict] = {}  # the other statuses, judged by their node's name at the end

    def on_diag(msg) -> None:
        for st in msg.status:
            d = diagnostics.status_to_dict(st)
            if st.hardware_id == s.target:  # timed on its own clock: arrivals may bunch up
                controller.append((diagnostics.array_stamp_ns(msg) * 1e-9, d))
                arrived.setdefault("first", time.monotonic())
            elif st.hardware_id.startswith(prefix + "/") and st.hardware_id.count("/") == prefix.count("/") + 1:
                # another controller of the kite (a fallback beside the primary) by its node name
                others[d["name"] if d["name"] != STATUS_CONTROLLER else
                       f"{d['name']} ({st.hardware_id.rsplit('/', 1)[1]})"] = d
            else:
                foreign[d["name"]] = d

    s.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.qos_profile(topics.DIAGNOSTICS))
    state = s.state()
    if state is None:
        return _unreachable(s.target, "on ~/get_state", s.timeout_s, s)
    parameters: dict[str, Any] = {}
    client = s.parameters()
    if client is not None:
        parameters = _values(s, client, ["rate", "controller", "steering_limit", "measurement_timeout"]) or {}
        # apart: a controller older than the parameter answers nothing for a list that names it
        parameters.update(_values(s, client, ["stale_command_limit"]) or {})
        if parameters.get("controller") == "adaptive":  # (the PI law has no kite)
            parameters.update(_values(s, client, ["kite_mass", "kite_area", "initial_cy"]) or {})
    rate = parameters.get("rate")
    # count from here: the statuses that queued while the services were asked for came in a
    # bunch, and the drivers may have matched the controller only meanwhile
    controller.clear()
    arrived.clear()
    end = time.monotonic() + s.timeout_s  # for the first status; then gather_s from it
    while time.monotonic() < end:
        s.executor.spin_once(timeout_sec=0.1)
        if "first" in arrived:
            end = arrived["first"] + gather_s
    nodes = _kite_nodes(s, namespace)
    others.update({k: d for k, d in foreign.items() if k not in others and _of_node(d, nodes)})
    steering = _steering_topic(s)
    name = f"{prefix}/{steering}"
    infos = _steering_readers(s, name)
    readers = [i.node_name for i in infos]
    # the controller's publisher as the graph reports it: the same encoding of "no deadline"
    # as its readers' (the contract's profile, 0 for infinite, read as a deadline against them)
    own = [i for i in s.node.get_publishers_info_by_topic(name)
           if f"{i.node_namespace.rstrip('/')}/{i.node_name}" == s.target]
    incompatible = _incompatible_readers(infos, own[0].qos_profile) if own else {}
    publishers = {t: s.node.count_publishers(f"{prefix}/{t}") for t in topics.MEASUREMENT_TOPICS}
    verdicts = preflight(prefix, state, publishers, readers, controller, rate if isinstance(rate, float) else None,
                         others, parameters, incompatible, steering)
    if "rate" not in parameters:  # (the services were found, or not: either way its rate and kite went unjudged)
        verdicts.insert(1, ("WARN", "parameters", f"the controller did not answer get_parameters within "
                                                  f"{s.timeout_s:g} s: its rate and kite not checked"))
    for level, item, why in verdicts:
        print(f"{level:<4} {item:<12} {why}")
    return EXIT_REFUSED if any(level == "FAIL" for level, _, _ in verdicts) else 0


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    namespace = "/" + args.namespace.strip("/") if args.namespace.strip("/") else "/"
    target = f"{namespace.rstrip('/')}/{args.node}"
    if not 0 < args.timeout <= 3600:  # (inf: a `state` against an absent node waited for ever; a review)
        print(f"kite-operator: error: --timeout {args.timeout:g} is out of range: must be > 0 and <= 3600 [s]",
              file=sys.stderr)
        return EXIT_USAGE
    if args.command in ("get", "set") and not args.args:
        print(f"kite-operator: error: {args.command} needs {'NAME' if args.command == 'get' else 'NAME=VALUE'} ...",
              file=sys.stderr)
        return EXIT_USAGE
    names = [a.partition("=")[0] for a in args.args]
    twice = sorted({n for n in names if names.count(n) > 1})
    if args.command in ("get", "set") and twice:  # (`get rate rate` printed both, then exited 1 saying nothing)
        print(f"kite-operator: error: {', '.join(twice)} given more than once", file=sys.stderr)
        return EXIT_USAGE
    if args.command not in ("get", "set") and args.args:
        print(f"kite-operator: error: {args.command} takes no arguments (got {' '.join(args.args)})", file=sys.stderr)
        return EXIT_USAGE
    if (args.watch or args.values) and args.command != "status":
        print("kite-operator: error: --watch and --values go with status", file=sys.stderr)
        return EXIT_USAGE
    if args.force and args.command != "fly":
        print("kite-operator: error: --force goes with fly", file=sys.stderr)
        return EXIT_USAGE
    if args.gather is not None and args.command != "check":
        print("kite-operator: error: --gather goes with check", file=sys.stderr)
        return EXIT_USAGE
    gather = CHECK_GATHER_S if args.gather is None else args.gather
    if not 1.5 <= gather <= 600.0:
        print(f"kite-operator: error: --gather {gather:g} is out of range: must be >= 1.5 and <= 600 [s]",
              file=sys.stderr)
        return EXIT_USAGE
    from rclpy.validate_namespace import validate_namespace
    from rclpy.validate_node_name import validate_node_name

    for option, value, check in (("--namespace", namespace, validate_namespace), ("--node", args.node, validate_node_name)):
        try:
            check(value)
        except Exception as exc:  # rclpy's InvalidNamespaceException / InvalidNodeNameException
            why = str(exc).splitlines()[0].split(": ", 1)[-1].rstrip(":")
            print(f"kite-operator: error: {option} {value!r} is not a ROS name: {why}", file=sys.stderr)
            return EXIT_USAGE
    from kite_sim.nodes import use_kitetrack_profile

    use_kitetrack_profile()  # the stack's discovery timing, before the first participant
    session = None
    try:
        session = _Session(target, args.timeout)
        if args.command == "state":
            state = session.state()
            if state is None:
                return _unreachable(target, "on ~/get_state", args.timeout, session)
            print(state)
            return 0
        if args.command == "get":
            return _get(session, args.args)
        if args.command == "set":
            return _set(session, args.args)
        if args.command == "status":
            return _status(session, namespace, args.watch, args.values)
        if args.command == "check":
            return _check(session, namespace, gather)
        return _transition(session, args.command, force=args.force)
    except KeyboardInterrupt:
        sent = {"set": " (the values may have been set: see `get`)"}.get(
            args.command, " (a transition may have been sent: see `state`)")
        print("kite-operator: interrupted" + (sent if args.command not in ("state", "get", "status", "check") else ""),
              file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if session is not None:
            session.close()


if __name__ == "__main__":
    sys.exit(main())
