"""A node's ROS parameters, declared from its typed configuration and validated by it.

Parameters are declared from the configuration dataclasses (:mod:`hilc_core.config`)
with descriptors (description, range, read-only) and validated by the same code that
reads YAML offline (:func:`hilc_core.params.node_config`), so ``--params-file`` and an
offline script accept and reject the same values with the same messages. A parameter
the node does not have (a typo such as ``completion_timout``) is refused: the node is
created with ``automatically_declare_parameters_from_overrides``, so every parameter it
was given is declared, and any declared name outside its specification is an error.
"""

from __future__ import annotations

import difflib
import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

from hilc_core.config import ConfigError, ParamSpec, flatten, from_params, parameter_specs
from hilc_core.params import CommonParams, node_config
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node

from .spec import FrameworkParams, NodeSpec

_Number = TypeVar("_Number", int, float)

_INT64_MAX = 2**63 - 1
_DOUBLE_MAX = sys.float_info.max
#: Parameters rclpy itself declares on every node.
_ROS_OWN = ("use_sim_time", "start_type_description_service")


def all_specs(spec: NodeSpec) -> list[ParamSpec]:
    """Every parameter of a node: the ``/**`` ones, the framework's, then its own."""
    return (
        parameter_specs(CommonParams)
        + parameter_specs(FrameworkParams)
        + parameter_specs(spec.config)
    )


def descriptor(spec: ParamSpec, *, final: bool) -> ParameterDescriptor:
    """The ROS descriptor of a parameter; ``final`` adds its range and makes it read-only.

    Parameters are dynamically typed so that ``30`` is accepted where a number is meant
    (as the YAML loader does); hilc's validator converts and checks, naming the parameter
    in its error. A one-sided range gets the type's extreme on the other side.
    """
    text = spec.doc + (f" (one of: {', '.join(spec.choices)})" if spec.choices else "")
    d = ParameterDescriptor(description=text, dynamic_typing=True)
    d.additional_constraints = f"kind {spec.kind}" + (
        f", at least {spec.min_len} element(s)" if spec.min_len else ""
    )
    if not final:
        return d
    d.read_only = True
    if spec.lo is None and spec.hi is None:
        return d
    if spec.kind.startswith("int"):
        ilo, ihi = _range(spec, int, _INT64_MAX)
        d.integer_range = [IntegerRange(from_value=ilo, to_value=ihi, step=0)]
    elif spec.kind.startswith("float"):
        flo, fhi = _range(spec, float, _DOUBLE_MAX)
        d.floating_point_range = [FloatingPointRange(from_value=flo, to_value=fhi, step=0.0)]
    return d


def _range(
    spec: ParamSpec, kind: Callable[[float], _Number], extreme: _Number
) -> tuple[_Number, _Number]:
    """``spec``'s bounds in ``kind``, a missing side replaced by -``extreme`` or ``extreme``."""
    lo = kind(spec.lo) if spec.lo is not None else -extreme
    hi = kind(spec.hi) if spec.hi is not None else extreme
    return lo, hi


def _ros_default(spec: ParamSpec) -> Any:
    return list(spec.default) if isinstance(spec.default, tuple) else spec.default


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, (list, tuple)) or hasattr(value, "tolist") else value


def unknown_parameter(given: Iterable[str], specs: Iterable[ParamSpec], where: str) -> str | None:
    """The message for the first given name that is no parameter of the node, or None."""
    known = {s.name for s in specs}
    unknown = sorted(
        name
        for name in given
        if name not in known and name not in _ROS_OWN and not name.startswith("qos_overrides.")
    )
    if not unknown:
        return None
    close = difflib.get_close_matches(unknown[0], sorted(known), n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return f"{where}.{unknown[0]}: unknown parameter{hint}; this node's parameters: " + ", ".join(
        sorted(known)
    )


def framework_config(params: Mapping[str, Any], where: str) -> FrameworkParams:
    """The framework's parameters of a node (``autostart``, ``run_token``), validated.

    Raises
    ------
    ConfigError
        Naming the parameter, what was expected and what was given.
    """
    framework = from_params(FrameworkParams, params, where=where)
    if framework.run_token and not framework.run_token.isalnum():
        raise ConfigError(
            f"{where}.run_token: expected letters and digits only, got {framework.run_token!r}"
        )
    return framework


def offline_config(params: Mapping[str, Any], own: type, where: str) -> tuple[CommonParams, Any]:
    """Validate a node's merged parameters from a file, as the running node will.

    What :func:`declare_configuration` accepts from ROS, offline: the framework's
    parameters and those rclpy declares itself are checked or set aside, then the rest
    is :func:`hilc_core.params.node_config`.

    Raises
    ------
    ConfigError
        Naming the parameter, what was expected and what was given.
    """
    framework_names = {s.name for s in parameter_specs(FrameworkParams)}
    flat = flatten(params)
    framework_config({k: v for k, v in flat.items() if k in framework_names}, where)
    rest = {
        k: v
        for k, v in flat.items()
        if k not in framework_names and k not in _ROS_OWN and not k.startswith("qos_overrides.")
    }
    return node_config(rest, own, where)


def declare_configuration(node: Node, spec: NodeSpec) -> tuple[CommonParams, Any, FrameworkParams]:
    """Declare every parameter of ``spec`` on ``node`` and validate them.

    The node must have been created with ``automatically_declare_parameters_from_overrides``.

    Returns
    -------
    tuple
        The shared configuration, the node's own and the framework's.

    Raises
    ------
    ConfigError
        Naming the parameter, what was expected and what was given.
    """
    specs = all_specs(spec)
    problem = unknown_parameter(node.list_parameters([], 0).names, specs, node.get_name())
    if problem is not None:
        raise ConfigError(problem)
    for s in specs:
        if not node.has_parameter(s.name):
            node.declare_parameter(s.name, _ros_default(s), descriptor(s, final=False))
    values = {s.name: _plain(node.get_parameter(s.name).value) for s in specs}
    framework_names = {s.name for s in parameter_specs(FrameworkParams)}
    framework = framework_config(
        {k: v for k, v in values.items() if k in framework_names}, node.get_name()
    )
    own = {k: v for k, v in values.items() if k not in framework_names}
    config: Any
    common, config = node_config(own, spec.config, node.get_name())
    for s in specs:
        node.set_descriptor(s.name, descriptor(s, final=True))
    return common, config, framework


__all__ = [
    "all_specs",
    "declare_configuration",
    "descriptor",
    "framework_config",
    "offline_config",
    "unknown_parameter",
]
