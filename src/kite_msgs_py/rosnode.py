"""What every kitetrack node shares with rclpy at start-up: initialising it with a one-line
reason instead of a traceback, and the parameters rclpy itself puts on a node.

Importing this module does not import rclpy; :func:`init_rclpy` does.
"""

from __future__ import annotations

import contextlib

__all__ = ["RCLPY_PARAMETERS", "is_rclpy_parameter", "rclpy_parameter_problem", "params_file_problem", "node_name_for",
           "params_file_refusal", "participant_kept", "PARTICIPANT_HOLDER", "init_rclpy"]

#: The hidden node (a leading underscore) that :func:`participant_kept` holds.
PARTICIPANT_HOLDER = "_kitetrack_start_up"

#: Parameters rclpy declares on every node; no kitetrack configuration has them.
RCLPY_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def is_rclpy_parameter(name: str) -> bool:
    """Whether ``name`` is one of rclpy's own parameters (:data:`RCLPY_PARAMETERS`) rather
    than one of a kitetrack node's: how the sim nodes tell a typo from a parameter that is
    not theirs to refuse (kite-controller asks rclpy, ``has_parameter``, which also covers the
    QoS overrides it declares)."""
    return name in RCLPY_PARAMETERS


def rclpy_parameter_problem(node) -> str | None:
    """One line on the first of rclpy's own parameters (:data:`RCLPY_PARAMETERS`, booleans
    both) that ``node`` holds with another type, else None. A node made with
    ``automatically_declare_parameters_from_overrides`` declares ``-p use_sim_time:=maybe`` as
    the string it is, and rclpy's time source only logs an error and runs on the wall clock
    (kite-controller, which declares its own, refused it; the sim nodes, the recorder, the
    view and the adapter ran on; a review)."""
    for name in sorted(RCLPY_PARAMETERS):
        if node.has_parameter(name):
            value = node.get_parameter(name).value
            if not isinstance(value, bool):
                return f"parameter {name} = {value!r} has the wrong type: expected a boolean (true or false)"
    return None


def _params_files(argv: list[str]) -> list[str]:
    """The ``--params-file FILE`` arguments of a command line's ROS arguments, in order."""
    files, ros = [], False
    for k, arg in enumerate(argv):
        if arg == "--ros-args":
            ros = True
        elif arg == "--":
            ros = False
        elif ros and arg == "--params-file" and k + 1 < len(argv):
            files.append(argv[k + 1])
    return files


def _key_matches(key: str, node: str) -> bool:
    """Whether a parameters file's top-level ``key`` applies to the node ``node`` (its fully
    qualified name): rcl's rule, ``/**`` any namespaces (or none), ``*`` one name or part of
    one; a key without a leading slash is taken from the root."""
    import re

    parts = ("/" + key.lstrip("/")).split("/")[1:]
    pattern = "".join("(/[^/]+)*" if part == "**" else "/" + re.escape(part).replace(r"\*", "[^/]*")
                      for part in parts)
    return re.fullmatch(pattern, node) is not None


def _node_paths(data: dict, prefix: str = "") -> list[str]:
    """The node names a parameters file's mapping has entries for: rcl joins nested keys with
    "/" as namespaces down to a ``ros__parameters`` (``/kite1: {kite_controller:
    {ros__parameters: ...}}`` is ``/kite1/kite_controller``; ``/**: {kite_controller: ...}``
    is ``/**/kite_controller``)."""
    out = []
    for key, value in data.items():
        if not isinstance(key, str) or not isinstance(value, dict):
            continue
        path = f"{prefix.rstrip('/')}/{key.strip('/')}" if prefix else key
        if "ros__parameters" in value:
            out.append(path)
        out += _node_paths({k: v for k, v in value.items() if k != "ros__parameters"}, path)
    return out


def params_file_problem(argv: list[str], node: str) -> str | None:
    """One line when the ``--params-file`` arguments of ``argv`` hold entries for nodes but none
    for the node ``node`` (its fully qualified name, ``/kite1/kite_actuator_bridge``), else
    None: rcl then reads none of them, silently, and the node runs on its defaults (a mistyped
    node name, ``/**/kite_actuator_brigde``, had been said nowhere; a walkthrough). The files
    are judged together (a shared file with other nodes' entries beside one with this node's
    is fine); one that is not a mapping of nodes is not judged here (rcl refuses it first)."""
    import yaml

    files, paths = [], []
    for path in _params_files(argv):
        try:
            with open(path, encoding="utf-8") as fh:
                data = yaml.safe_load(fh)
        except (OSError, yaml.YAMLError):
            continue
        found = _node_paths(data) if isinstance(data, dict) else []
        if found:
            files.append(path)
            paths += found
    if not paths or any(_key_matches(key, node) for key in paths):
        return None
    keys = ", ".join(repr(k) for k in paths[:4])
    return (f"--params-file {', '.join(files)} has no entry for this node ({node}): its entries are for {keys}, so "
            f"none of it would be read (a typo in the node's name? /**/{node.rsplit('/', 1)[-1]} matches it in any "
            "namespace)")


def node_name_for(node_name: str) -> str:
    """The fully qualified name a node called ``node_name`` gets in rclpy's default context
    (initialised: its ``-r __ns:=`` / ``__node:=`` remaps applied), from a node made and
    destroyed for it: for :func:`params_file_problem` before the real node is built (it may
    make files, a bag, or activate itself)."""
    import rclpy

    probe = rclpy.create_node(node_name)
    try:
        return probe.get_fully_qualified_name()
    finally:
        probe.destroy_node()


@contextlib.contextmanager
def participant_kept():
    """Hold this process's DDS participant, in rclpy's default context, from before the probe
    node of :func:`params_file_refusal` until the real node is built in the ``with`` block: a
    hidden node (:data:`PARTICIPANT_HOLDER`, no parameter services, no rosout) lives as long.

    rmw_fastrtps makes a context's participant with its first node and destroys it with its
    last, so the probe's destruction had ended the participant and the real node started a
    second one, under the same node name. The holder takes none of the process's arguments
    (a ``__node:=`` remap would give it the node's name). Until the first one's end reached the other
    processes (best effort; at worst its 20-s lease) the graph held the node twice: kite-fly
    saw "2 node(s) kite_sensors" of its own graph, took it for another graph and stopped the
    run (CI of the thirty-second session; ``acceptance.py outage_ros`` with
    kite_controller_fallback). With the holder the probe and the real node are one
    participant's, one after the other. A holder that cannot be made (rclpy refuses the
    arguments: the real node's build says why) holds nothing."""
    import rclpy

    try:
        # (use_global_arguments False: no -r __node:= / __ns:= of the process renames or moves it,
        # --role fallback's among them; it stays the hidden root node it is)
        holder = rclpy.create_node(PARTICIPANT_HOLDER, start_parameter_services=False, enable_rosout=False,
                                   use_global_arguments=False)
    except Exception:  # noqa: BLE001 - rclpy's own refusal, which the real node gives again
        holder = None
    try:
        yield
    finally:
        if holder is not None:
            holder.destroy_node()


def params_file_refusal(argv: list[str], node_name: str) -> str | None:
    """:func:`params_file_problem` for the node called ``node_name``, judged before it is built
    (every kitetrack node's start-up, inside :func:`participant_kept` with the build): None
    without a ``--params-file``, and when the probe node cannot be made (``-p
    use_sim_time:=maybe``: the node's own build then says why, in one line)."""
    if "--params-file" not in argv:
        return None
    try:
        node = node_name_for(node_name)
    except Exception:  # noqa: BLE001 - rclpy's own refusal, which the real node gives again
        return None
    return params_file_problem(argv, node)


def init_rclpy(args: list[str], **kwargs) -> str | None:
    """``rclpy.init(args=args, **kwargs)``; None when it worked, else why not in one line (a
    params file that is missing or not YAML, a malformed ``-p`` rule), without rcl's source
    locations, for a node's ``main`` to print and exit 2 instead of a traceback."""
    import rclpy

    try:
        rclpy.init(args=args, **kwargs)
    except RuntimeError as exc:  # rclpy's RCLError
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return text.split(", at /")[0].rstrip(". ") + " (ROS arguments)"
    return None
