"""Typed, validated configuration shared by every kitetrack component.

Each component (kite, tether, wind, sensors, controller, ...) declares one frozen
dataclass whose defaults are the thesis' values. Fields carry their allowed range in
their metadata (see :func:`param`), and every instance is validated when it is made,
whether from Python, a YAML file or ROS parameters, so a bad value is refused with a
one-line message naming the field and its allowed range::

    ConfigError: plant.kite.mass = -1.0 is out of range: must be > 0 [kg]

The machinery is deliberately small (no pydantic): a ROS node maps its declared
parameters onto the same dataclass, so the node and the in-process runner validate
with one code path.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["ConfigError", "param", "Config", "constraint_text", "load_yaml", "parameters_markdown", "range_text",
           "SEED_MAX"]

T = TypeVar("T", bound="Config")


def _is_number(value: Any) -> bool:
    """A real number, NumPy's too (np.int64(3) had been "the wrong type: expected a number";
    a review), but no bool (NumPy's bool is no numbers.Real)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


#: The largest seed [-]: seeds travel to the ROS nodes as int64 parameters (a larger integer
#: would arrive as a double, a different seed).
SEED_MAX = 2**63 - 1


def param(
    default: Any = dataclasses.MISSING,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: tuple | None = None,
    unit: str = "",
    doc: str = "",
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with its allowed range, unit and description.

    ``gt``/``ge``/``lt``/``le`` bound numeric values (applied elementwise to tuples),
    ``choices`` restricts a value to a fixed set.
    """
    meta = {"gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices, "unit": unit, "doc": doc}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _range_text(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta.get("gt") is not None:
        parts.append(f"> {meta['gt']}")
    if meta.get("ge") is not None:
        parts.append(f">= {meta['ge']}")
    if meta.get("lt") is not None:
        parts.append(f"< {meta['lt']}")
    if meta.get("le") is not None:
        parts.append(f"<= {meta['le']}")
    text = " and ".join(parts) if parts else "finite"
    if meta.get("unit"):
        text += f" [{meta['unit']}]"
    return text


def constraint_text(meta: Mapping[str, Any], default: Any) -> str:
    """The allowed values of a field with metadata ``meta`` and default ``default``, as the
    parameter tables and ROS descriptors give them: ``one of a, b``, ``true or false``, ``a
    string`` (its grammar, if any, in the field's doc), the bounds (``>= 0.0 and < 360.0``), or
    ``finite``; without the unit."""
    if meta.get("choices") is not None:
        return "one of " + ", ".join(str(c) for c in meta["choices"])
    if isinstance(default, bool):
        return "true or false"
    if isinstance(default, str):
        return "a string"
    return _range_text({k: meta.get(k) for k in ("gt", "ge", "lt", "le")})


def parameters_markdown(config_class: type, prefix: str = "") -> str:
    """The Markdown table of ``config_class``'s fields (parameter, type, default, range, unit,
    meaning) as the docs print it, ``prefix`` before each name (``adapter.``): generated from
    the fields' metadata, so that a docs test can check that a page holds it."""
    hints = typing.get_type_hints(config_class)
    rows = ["| parameter | type | default | range | unit | meaning |", "|---|---|---|---|---|---|"]
    for f in dataclasses.fields(config_class):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        kind = hints[f.name]
        args = typing.get_args(kind)
        if args:  # a fixed-length tuple: a ROS array parameter
            type_name, default = f"{args[0].__name__}[{len(args)}]", list(default)
        else:
            type_name = kind.__name__
        meta = f.metadata
        doc = (meta.get("doc") or "").replace("|", "\\|")
        rows.append(f"| `{prefix}{f.name}` | {type_name} | `{default!r}` | {constraint_text(meta, default)} "
                    f"| {meta.get('unit') or ''} | {doc} |")
    return "\n".join(rows)


def range_text(config_class: type, name: str) -> str:
    """The allowed range of field ``name`` of ``config_class`` as its refusal says it, e.g.
    ``">= 0.0 and <= 10.0 [s]"`` (for help texts that must agree with the validation)."""
    return _range_text({f.name: f for f in dataclasses.fields(config_class)}[name].metadata)


def _check_number(name: str, value: float, meta: Mapping[str, Any]) -> None:
    shown = value
    # an integer is compared exactly (2**63 - 1 is no float); anything else as a float
    value = value if isinstance(value, int) and not isinstance(value, bool) else float(value)
    bad = isinstance(value, float) and not math.isfinite(value)
    if meta.get("gt") is not None and not value > meta["gt"]:
        bad = True
    if meta.get("ge") is not None and not value >= meta["ge"]:
        bad = True
    if meta.get("lt") is not None and not value < meta["lt"]:
        bad = True
    if meta.get("le") is not None and not value <= meta["le"]:
        bad = True
    if bad:
        raise ConfigError(f"{name} = {shown!r} is out of range: must be {_range_text(meta)}")


class Config:
    """Mixin for frozen dataclass configs: validation, dict/YAML loading, dumping.

    Subclasses are ``@dataclasses.dataclass(frozen=True)`` and may override
    :meth:`check` for cross-field rules (raise :class:`ConfigError`).
    Nested configs are fields whose type is another :class:`Config`.
    """

    #: prefix used in error messages ("kite", "tether", ...); defaults to the class name
    section: typing.ClassVar[str] = ""

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        prefix = self.section or type(self).__name__
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            name = f"{prefix}.{f.name}"
            meta = f.metadata
            hint = hints.get(f.name)
            if isinstance(hint, type) and issubclass(hint, Config):  # a nested section
                if isinstance(value, Mapping):  # (from Python: taken as its section in a run file is)
                    value = hint.from_dict(value)
                    object.__setattr__(self, f.name, value)
                elif not isinstance(value, hint):  # (5, None or another section had been taken, or failed later)
                    raise ConfigError(f"{name} = {value!r} is not allowed: must be a mapping of {name} settings")
                continue
            if isinstance(value, Config):
                continue
            if hint is bool:  # before the numbers: 0.5 or 2 is not a switch (nor is 1: say true)
                if not isinstance(value, bool):
                    raise ConfigError(f"{name} = {value!r} has the wrong type: expected true or false")
            elif hint is str:  # a frame id or a path given as -p x:=5 arrives as an integer
                if not isinstance(value, str):
                    choices = meta.get("choices")
                    one_of = f" (one of {', '.join(repr(c) for c in choices)})" if choices else ""
                    word = (" (a YAML word such as yes, no, on or off is read as true or false unless quoted)"
                            if isinstance(value, bool) and choices else "")
                    raise ConfigError(f"{name} = {value!r} has the wrong type: expected a string{one_of}{word}")
            elif hint in (float, int) or _is_number(value):
                if not _is_number(value):
                    raise ConfigError(f"{name} = {value!r} has the wrong type: expected a number")
                try:
                    as_float = float(value)
                except OverflowError:  # a 400-digit integer from YAML
                    raise ConfigError(f"{name} = {str(value)[:20]}... is out of range: too large for a float") from None
                if hint is int and not as_float.is_integer():
                    raise ConfigError(f"{name} = {value!r} has the wrong type: expected an integer")
                if hint is int:
                    object.__setattr__(self, f.name, int(value))
                elif hint is float:
                    object.__setattr__(self, f.name, as_float)
                _check_number(name, value, meta)
            elif isinstance(value, (tuple, list)) and value and all(_is_number(v) for v in value):
                object.__setattr__(self, f.name, tuple(float(v) for v in value))
                for i, v in enumerate(value):
                    _check_number(f"{name}[{i}]", v, meta)
            choices = meta.get("choices")
            if choices is not None and value not in choices:
                allowed = ", ".join(repr(c) for c in choices)
                raise ConfigError(f"{name} = {value!r} is not allowed: must be one of {allowed}")
        self.check()

    def check(self) -> None:
        """Cross-field validation; override in subclasses."""

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_dict(cls: type[T], data: Mapping[str, Any] | None) -> T:
        """Build from a mapping; unknown keys and nested sections are validated."""
        prefix = cls.section or cls.__name__
        if data is not None and not isinstance(data, Mapping):
            raise ConfigError(f"{prefix} = {data!r} is not allowed: must be a mapping of {prefix} settings")
        data = dict(data or {})
        hints = typing.get_type_hints(cls)
        known = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ConfigError(
                f"{prefix}: unknown key {unknown[0]!r}; allowed keys are {', '.join(sorted(known))}"
            )
        kwargs = {}
        for key, value in data.items():
            hint = hints.get(key)
            if isinstance(hint, type) and issubclass(hint, Config) and not isinstance(value, hint):
                if not isinstance(value, Mapping):
                    raise ConfigError(f"{prefix}.{key} = {value!r} is not allowed: must be a mapping of "
                                      f"{key} settings")
                value = hint.from_dict(value)
            kwargs[key] = value
        return cls(**kwargs)

    @classmethod
    def from_yaml(cls: type[T], path: str | Path, key: str | None = None) -> T:
        """Load from a YAML file, optionally from one top-level ``key`` of it."""
        data = load_yaml(path)
        if key is not None:
            data = data.get(key, {}) or {}
        return cls.from_dict(data)

    def replace(self: T, **changes: Any) -> T:
        """A validated copy with some fields changed; an unknown field is a ConfigError naming
        the allowed ones (it was a TypeError)."""
        known = [f.name for f in dataclasses.fields(self)]  # type: ignore[arg-type]
        unknown = [k for k in changes if k not in known]
        if unknown:
            prefix = self.section or type(self).__name__
            raise ConfigError(f"{prefix}: unknown key {unknown[0]!r}; allowed keys are {', '.join(known)}")
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            out[f.name] = value.to_dict() if isinstance(value, Config) else (
                list(value) if isinstance(value, tuple) else value
            )
        return out

    @classmethod
    def describe(cls) -> list[dict[str, Any]]:
        """Field name, default, unit, range and doc: for docs and ROS parameter descriptors."""
        rows = []
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            default = f.default if f.default is not dataclasses.MISSING else None
            rows.append({"name": f.name, "default": default, **dict(f.metadata)})
        return rows


#: numbers as YAML 1.2 and ROS parameter files agree on them: decimal and 0x hex integers;
#: floats with a dot or an exponent (``1e5``), ``.inf``, ``.nan``. An integer with a leading
#: zero is refused: YAML 1.1 and rcl's parameter parser (strtol, base 0) read ``010`` as the
#: octal 8, YAML 1.2 as 10.
_YAML12_INT = r"^[-+]?[0-9]+$|^0x[0-9a-fA-F]+$"
_YAML12_FLOAT = (r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?$"
                 r"|^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$")


def _run_file_loader():
    """PyYAML's safe loader with the numbers YAML 1.2 and ROS parameter files read alike. YAML
    1.1 read ``1e5`` and ``1e-7`` as strings (it wants a dot) and ``1:30`` as the sexagesimal
    90: now a number, and a string (which a numeric field refuses). ``010`` is refused (octal
    8 to YAML 1.1 and ROS, 10 to YAML 1.2); ``1_000`` and ``0o17`` are strings, as ROS reads
    them."""
    import re

    import yaml

    class Loader(yaml.SafeLoader):
        pass

    def construct_int(loader, node):
        text = loader.construct_scalar(node)
        if text.startswith("0x"):
            return int(text[2:], 16)
        digits = text.lstrip("+-")
        if len(digits) > 1 and digits.startswith("0") and int(text, 8) != int(text, 10):  # (00 is 0 to both)
            raise yaml.constructor.ConstructorError(
                None, None, f"{text!r} is ambiguous: YAML 1.1 and ROS parameter files read it as the octal "
                            f"{int(text, 8)}, YAML 1.2 as {int(text, 10)}; write it without the leading zero",
                node.start_mark)
        return int(text, 10)

    Loader.yaml_implicit_resolvers = {
        first: [(tag, regexp) for tag, regexp in resolvers
                if tag not in ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float")]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
    Loader.add_implicit_resolver("tag:yaml.org,2002:int", re.compile(_YAML12_INT), list("-+0123456789"))
    Loader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(_YAML12_FLOAT), list("-+.0123456789"))
    Loader.add_constructor("tag:yaml.org,2002:int", construct_int)

    def construct_mapping(loader, node, deep=False):
        # a key given twice: YAML's last one had won silently, a whole section too (a review)
        seen = {}
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"{key!r} is given twice (first at line {seen[key] + 1}): the second would replace "
                                "the first", key_node.start_mark)
            seen[key] = key_node.start_mark.line
        return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)

    Loader.add_constructor("tag:yaml.org,2002:map", construct_mapping)
    return Loader


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping; a non-mapping document is an error. Numbers as ``1e5`` are numbers."""
    import yaml

    path = Path(path)
    try:
        data = yaml.load(path.read_text(), Loader=_run_file_loader()) or {}  # noqa: S506 - a SafeLoader
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} does not exist") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file {str(path)!r} is not UTF-8 text") from None
    except OSError as exc:  # a directory, no permission, ...
        raise ConfigError(f"config file {str(path)!r} cannot be read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        where = getattr(exc, "problem_mark", None)
        at = f" (line {where.line + 1}, column {where.column + 1})" if where is not None else ""
        what = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"config file {str(path)!r} is not valid YAML{at}: {what}") from None
    if not isinstance(data, Mapping):
        raise ConfigError(f"config file {str(path)!r} must hold a mapping, not {type(data).__name__}")
    return dict(data)
