"""Typed, validated configuration shared by the library, the nodes and the scripts.

Every configuration object of hilc is a frozen dataclass whose fields are declared with
:func:`param`: a default, a one-line description, and the accepted range or choices. The
same declaration

* validates a mapping read from YAML (:func:`from_params`), with errors that name the
  parameter, what was expected and what was given;
* lists the ROS 2 parameters a node declares, with their descriptors
  (:func:`parameter_specs`), so that a node and an offline script read the same file the
  same way.

YAML files use ROS's layout::

    /**:                       # parameters every node reads
      ros__parameters: {...}
    joint_sim:                 # parameters of one node
      ros__parameters: {...}

:class:`ParameterFile` reads such a file once and merges the two sections exactly as
``--params-file`` does; :func:`hilc_core.params.node_config` validates a node's merged
parameters into its typed configuration.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")

_META = "hilc_param"


class ConfigError(ValueError):
    """A configuration value or file is invalid; the message says where and why."""


@dataclass(frozen=True)
class ParamSpec:
    """Declaration of one scalar or array parameter.

    Attributes
    ----------
    name
        Dotted name (``plant.jm``), as ROS 2 nests YAML keys.
    kind
        One of ``float``, ``int``, ``bool``, ``str``, ``float[]``, ``int[]``, ``str[]``.
    default
        Default value (tuples for arrays).
    doc
        One-line description with units.
    lo, hi
        Inclusive bounds for numbers (each element for arrays), or None.
    choices
        Accepted strings, or None.
    min_len
        Minimum array length.
    """

    name: str
    kind: str
    default: Any
    doc: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    min_len: int = 0


def param(
    default: Any,
    doc: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    choices: Sequence[str] | None = None,
    min_len: int = 0,
) -> Any:
    """Declare a configuration field (use as a dataclass field default)."""
    meta = {
        _META: {
            "doc": doc,
            "lo": lo,
            "hi": hi,
            "choices": tuple(choices) if choices is not None else None,
            "min_len": min_len,
        }
    }
    if isinstance(default, list):
        default = tuple(default)
    return dataclasses.field(default=default, metadata=meta)


def _kind_of(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        inner = {float: "float", int: "int", str: "str"}.get(args[0])
        if inner is None or len(args) != 2 or args[1] is not Ellipsis:
            raise TypeError(f"unsupported array field type {tp!r}")
        return inner + "[]"
    if tp in (float, int, bool, str):
        return str(tp.__name__)
    raise TypeError(f"unsupported field type {tp!r}")


def _is_config(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _fields(cls: type) -> list[tuple[dataclasses.Field[Any], Any]]:
    hints = typing.get_type_hints(cls)
    return [(f, hints[f.name]) for f in dataclasses.fields(cls) if f.init]


def parameter_specs(cls: type, prefix: str = "") -> list[ParamSpec]:
    """Flatten a configuration dataclass into ROS-style dotted parameter specs."""
    specs: list[ParamSpec] = []
    for f, tp in _fields(cls):
        name = prefix + f.name
        if _is_config(tp):
            specs.extend(parameter_specs(tp, name + "."))
            continue
        meta = f.metadata.get(_META)
        if meta is None:
            raise TypeError(f"{cls.__name__}.{f.name} is not declared with param()")
        specs.append(
            ParamSpec(
                name=name,
                kind=_kind_of(tp),
                default=f.default,
                doc=meta["doc"],
                lo=meta["lo"],
                hi=meta["hi"],
                choices=meta["choices"],
                min_len=meta["min_len"],
            )
        )
    return specs


def _describe(value: Any) -> str:
    return f"{value!r} ({type(value).__name__})"


def _range_text(spec: ParamSpec) -> str:
    if spec.lo is not None and spec.hi is not None:
        return f" in [{spec.lo:g}, {spec.hi:g}]"
    if spec.lo is not None:
        return f" >= {spec.lo:g}"
    if spec.hi is not None:
        return f" <= {spec.hi:g}"
    return ""


def _check_scalar(kind: str, value: Any, spec: ParamSpec, where: str) -> Any:
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {_describe(value)}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {_describe(value)}")
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(f"{where}: expected one of {', '.join(spec.choices)}, got {value!r}")
        return value
    # numbers: bool is an int in Python, but never a valid number here
    if isinstance(value, str) and _looks_numeric(value):
        raise ConfigError(
            f"{where}: expected a number{_range_text(spec)}, got the string {value!r}; "
            "YAML 1.1 reads an exponent without a sign as text: write e.g. 3.1e+4"
        )
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(
            f"{where}: expected {'an integer' if kind == 'int' else 'a number'}"
            f"{_range_text(spec)}, got {_describe(value)}"
        )
    if kind == "int":
        if isinstance(value, float):
            if not value.is_integer():
                raise ConfigError(f"{where}: expected an integer, got {_describe(value)}")
            value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    if (spec.lo is not None and value < spec.lo) or (spec.hi is not None and value > spec.hi):
        raise ConfigError(
            f"{where}: expected {'an integer' if kind == 'int' else 'a number'}"
            f"{_range_text(spec)}, got {value!r}"
        )
    return value


def _looks_numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def check_value(spec: ParamSpec, value: Any, where: str | None = None) -> Any:
    """Validate and normalize one value against its spec (arrays become tuples)."""
    where = where or spec.name
    if spec.kind.endswith("[]"):
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise ConfigError(
                f"{where}: expected a list of {spec.kind[:-2]}"
                f"{_range_text(spec)}, got {_describe(value)}"
            )
        if len(value) < spec.min_len:
            raise ConfigError(
                f"{where}: expected at least {spec.min_len} element(s), got {len(value)}"
            )
        inner = spec.kind[:-2]
        return tuple(_check_scalar(inner, v, spec, f"{where}[{i}]") for i, v in enumerate(value))
    return _check_scalar(spec.kind, value, spec, where)


def flatten(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping to dotted keys (``{'a': {'b': 1}}`` -> ``{'a.b': 1}``)."""
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def from_params(
    cls: type[T],
    params: Mapping[str, Any],
    *,
    where: str = "",
    allow_unknown: bool = False,
) -> T:
    """Build and validate configuration ``cls`` from a nested or dotted mapping.

    Missing parameters take their defaults. Unknown parameters are an error (a typo must
    not silently fall back to a default) unless ``allow_unknown``.

    Raises
    ------
    ConfigError
        Naming the parameter, what was expected and what was given.
    """
    flat = flatten(params)
    prefix = f"{where}." if where else ""
    specs = {s.name: s for s in parameter_specs(cls)}
    if not allow_unknown:
        unknown = sorted(set(flat) - set(specs))
        if unknown:
            raise ConfigError(
                f"{prefix}{unknown[0]}: unknown parameter (expected one of: "
                f"{', '.join(sorted(specs))})"
            )
    values = {
        name: check_value(spec, flat[name], prefix + name) if name in flat else spec.default
        for name, spec in specs.items()
    }
    return _build(cls, values, "", prefix)


def _build(cls: type[T], values: Mapping[str, Any], prefix: str, where: str) -> T:
    kwargs: dict[str, Any] = {}
    for f, tp in _fields(cls):
        name = prefix + f.name
        kwargs[f.name] = _build(tp, values, name + ".", where) if _is_config(tp) else values[name]
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{where}{prefix}{exc}") from None


def to_params(config: Any) -> dict[str, Any]:
    """Configuration dataclass to a nested mapping of plain YAML types."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = to_params(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


class ParameterFile:
    """A ROS 2 parameter file, read once: node name -> its ``ros__parameters``.

    ROS's layout: a ``/**`` section applies to every node, then each node's own section
    (a section may also be named ``/<node>``). :meth:`node` merges them exactly as
    ``--params-file`` does; :meth:`updated` gives a copy with some parameters changed (how
    an orchestrator writes the file its nodes start with); :meth:`dump` writes it back.

    Parameters
    ----------
    data
        The file's content: section name -> ``{"ros__parameters": {...}}``.
    source
        Where it came from (for messages).

    Raises
    ------
    ConfigError
        If ``data`` is not a mapping of sections each holding ``ros__parameters``.
    """

    def __init__(self, data: Mapping[str, Any], source: str = "parameters") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}: expected a mapping of node names, got {_describe(data)}")
        sections: dict[str, dict[str, Any]] = {}
        for key, section in data.items():
            if not isinstance(section, Mapping) or "ros__parameters" not in section:
                raise ConfigError(f"{source}: section {key!r} must contain 'ros__parameters'")
            params = section["ros__parameters"] or {}
            if not isinstance(params, Mapping):
                raise ConfigError(
                    f"{source}: {key}.ros__parameters: expected a mapping of parameters, "
                    f"got {_describe(params)}"
                )
            sections[str(key)] = _nested(params)
        self._sections = sections
        self.source = source

    @classmethod
    def read(cls, path: str | Path) -> ParameterFile:
        """Read a parameter file, failing with a message that names it.

        Raises
        ------
        ConfigError
            If the file is missing, unreadable, not YAML, empty or not in ROS's layout.
        """
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read parameter file ({exc.strerror})") from None
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML: {yaml_problem(exc)}") from None
        if data is None:
            raise ConfigError(f"{path}: the parameter file is empty")
        return cls(data, str(path))

    @property
    def sections(self) -> tuple[str, ...]:
        """The section names, in file order."""
        return tuple(self._sections)

    def section(self, name: str) -> dict[str, Any]:
        """A copy of one section's own parameters (nested; empty if absent)."""
        return copy.deepcopy(self._sections.get(name, {}))

    def node(self, name: str) -> dict[str, Any]:
        """The ``ros__parameters`` a node named ``name`` receives (``/**`` first, as rcl).

        A section may name the node in every namespace (``/**/<name>``, rcl's wildcard:
        the form a file for nodes started in a namespace needs, since rcl matches a plain
        ``<name>`` only to the node in the root namespace).
        """
        merged: dict[str, Any] = {}
        for key in ("/**", "/**/" + name, name, "/" + name):
            if key in self._sections:
                _merge(merged, self._sections[key])
        return merged

    def node_config(self, name: str, own: type[T]) -> tuple[Any, T]:
        """The typed configuration of node ``name``: ``(CommonParams, own)``.

        Shorthand for :func:`hilc_core.params.node_config` on :meth:`node`.

        Raises
        ------
        ConfigError
            Naming the parameter, what was expected and what was given.
        """
        from .params import node_config  # params builds on this module

        return node_config(self.node(name), own, name)

    def updated(self, changes: Mapping[str, Mapping[str, Any]]) -> ParameterFile:
        """A copy with ``changes`` (section -> nested or dotted parameters) merged in."""
        data = {key: {"ros__parameters": copy.deepcopy(v)} for key, v in self._sections.items()}
        for key, values in changes.items():
            target = data.setdefault(key, {"ros__parameters": {}})["ros__parameters"]
            _merge(target, _nested(values))
        return ParameterFile(data, self.source)

    def to_mapping(self) -> dict[str, Any]:
        """The file's content in ROS's layout, plain YAML types."""
        return {key: {"ros__parameters": _plain(v)} for key, v in self._sections.items()}

    def dump(self, header: str = "") -> str:
        """The file as YAML text (``header`` lines become comments at the top)."""
        comment = "".join(f"# {line}\n" for line in header.splitlines())
        return comment + yaml.safe_dump(self.to_mapping(), sort_keys=False)

    def write(self, path: str | Path, header: str = "") -> Path:
        """Write the file (see :meth:`dump`); returns ``path``."""
        path = Path(path)
        path.write_text(self.dump(header))
        return path


def yaml_problem(exc: yaml.YAMLError) -> str:
    """A YAML error on one line: where (line, column, 1-based) and what."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return where + " ".join(str(problem).split())


def _nested(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """Dotted keys to nested mappings (``{'ilc.setting': x}`` -> ``{'ilc': {'setting': x}}``)."""
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        *parents, leaf = str(key).split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        if isinstance(value, Mapping):
            _merge(node.setdefault(leaf, {}), _nested(value))
        else:
            node[leaf] = _plain(value)
    return out


def _plain(value: Any) -> Any:
    """YAML-safe copies: mappings to dicts, tuples to lists."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _merge(into: dict[str, Any], update: Mapping[str, Any]) -> None:
    """Merge ``update`` into ``into`` recursively (later values win, as in rcl)."""
    for key, value in update.items():
        if isinstance(value, Mapping):
            if not isinstance(into.get(key), dict):
                into[key] = {}
            _merge(into[key], value)
        else:
            into[key] = _plain(value)


def check_ros_value(name: str, value: Any, where: str) -> None:
    """Refuse a parameter value rcl or rclpy cannot take, naming it.

    rcl gives a parameter one type: a list must hold one type of scalar (``[1, 2.5]`` is
    refused: write ``[1.0, 2.5]``), and an empty list or mapping has none (rclpy refuses
    to declare it). Nested lists are not parameters.

    Raises
    ------
    ConfigError
        Naming the parameter, what was expected and what was given.
    """
    if isinstance(value, Mapping):
        raise ConfigError(f"{where}{name}: expected a value, got an empty mapping")
    if isinstance(value, list):
        if not value:
            raise ConfigError(
                f"{where}{name}: expected a non-empty list, got []: ROS cannot type an empty "
                "list; leave the parameter out for its default"
            )
        kinds = {type(v) for v in value}
        if len(kinds) > 1 or not kinds <= {bool, int, float, str}:
            raise ConfigError(
                f"{where}{name}: expected a list of one type (booleans, integers, numbers "
                f"written with a decimal point, or strings), got {value!r}"
            )


def per_joint(values: tuple[float, ...], n_joints: int, name: str) -> tuple[float, ...]:
    """Check a per-joint array has one entry per joint (a single entry is broadcast)."""
    if len(values) == 1 and n_joints > 1:
        return values * n_joints
    if len(values) != n_joints:
        raise ConfigError(f"{name}: expected {n_joints} value(s), one per joint, got {len(values)}")
    return values


__all__ = [
    "ConfigError",
    "ParamSpec",
    "ParameterFile",
    "check_ros_value",
    "check_value",
    "flatten",
    "from_params",
    "param",
    "parameter_specs",
    "per_joint",
    "to_params",
    "yaml_problem",
]
