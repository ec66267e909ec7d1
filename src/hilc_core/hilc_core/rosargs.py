"""The ROS command line (``--ros-args ... [--]``) read as rcl reads it, before rcl does.

rcl refuses what it cannot parse (a malformed ``-p`` value, a list of mixed types, a
relative namespace) with an ``RCLError`` traceback and log lines of its own; every hilc
executable, and the emulated robot that stands for a drive knowing nothing of hilc,
checks its arguments here first and fails with one line naming the argument, what was
expected and what was given. Text only: nothing here imports rclpy.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any, NamedTuple

import yaml

from .config import ConfigError, ParameterFile, check_ros_value, flatten, yaml_problem

#: rcl's rules for a node's name, a namespace and a (dotted) parameter name.
NODE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
NAMESPACE = re.compile(r"/|(/[A-Za-z_][A-Za-z0-9_]*)+")
PARAM_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")

#: The flags that take a value, the ones checked here.
VALUE_FLAGS = ("--params-file", "-p", "--param", "-r", "--remap")


class ParamRule(NamedTuple):
    """A ``-p [node:]name:=value`` rule: ``node`` is ``''`` when the rule names none."""

    node: str
    name: str
    value: Any


def split(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split ``argv`` into the process's own options and its ``--ros-args ... [--]`` blocks.

    What ``rclpy.utilities.remove_ros_args`` does, without importing rclpy first.
    """
    own: list[str] = []
    ros: list[str] = []
    inside = False
    for arg in argv:
        if arg == "--ros-args":
            inside = True
            ros.append(arg)
        elif inside and arg == "--":
            inside = False
            ros.append(arg)
        elif inside:
            ros.append(arg)
        else:
            own.append(arg)
    return own, ros


def rules(ros: Sequence[str]) -> list[tuple[str, str | None]]:
    """The ROS arguments as ``(flag, value)`` pairs, the block markers left out.

    A flag of :data:`VALUE_FLAGS` comes with its value; any other argument (rcl's own
    options, the values they take) comes alone, with ``None``.

    Raises
    ------
    ConfigError
        If a flag of :data:`VALUE_FLAGS` has no value after it.
    """
    args = [a for a in ros if a not in ("--ros-args", "--")]
    out: list[tuple[str, str | None]] = []
    i = 0
    while i < len(args):
        flag = args[i]
        if flag in VALUE_FLAGS:
            if i + 1 >= len(args) or args[i + 1].startswith("-"):
                raise ConfigError(f"{flag}: expected a value after it, got none")
            out.append((flag, args[i + 1]))
            i += 2
        else:
            out.append((flag, None))
            i += 1
    return out


def param_rule(rule: str) -> ParamRule:
    """Parse ``[node:]name:=value`` as rcl does (the value is YAML).

    Raises
    ------
    ConfigError
        If the rule has another form, no value, a value that is not YAML or one rcl
        cannot type (:func:`hilc_core.config.check_ros_value`).
    """
    name, sep, text = rule.partition(":=")
    node, colon, bare = name.rpartition(":")
    if not colon:
        node, bare = "", name
    if not sep or not PARAM_NAME.fullmatch(bare):
        raise ConfigError(f"-p {rule!r}: expected [node:]name:=value (e.g. -p dt:=0.001)")
    if not text:
        raise ConfigError(f"-p {rule!r}: expected a value after ':='")
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(
            f"-p {rule!r}: the value is not valid YAML: {yaml_problem(exc)}"
        ) from None
    check_ros_value(name, value, "-p ")
    return ParamRule(node, bare, value)


def remap_rule(rule: str) -> tuple[str, str]:
    """Parse ``from:=to``; a new namespace or node name must be one rcl takes.

    Raises
    ------
    ConfigError
        If the rule has another form, or the namespace or node name another spelling.
    """
    source, sep, target = rule.partition(":=")
    if not sep or not source or not target:
        raise ConfigError(f"-r {rule!r}: expected from:=to (e.g. -r __ns:=/rig1)")
    if source == "__ns" and not NAMESPACE.fullmatch(target):
        raise ConfigError(
            f"-r {rule!r}: expected an absolute namespace of letters, digits and _ "
            f"(e.g. /rig1), got {target!r}"
        )
    if source in ("__node", "__name") and not NODE_NAME.fullmatch(target):
        raise ConfigError(
            f"-r {rule!r}: expected a node name of letters, digits and _, got {target!r}"
        )
    return source, target


def check_params_file(file: ParameterFile) -> None:
    """Check that rcl can read every parameter of ``file`` (:func:`check_ros_value`).

    Raises
    ------
    ConfigError
        Naming the file, the section and the parameter.
    """
    for section in file.sections:
        for name, value in flatten(file.section(section)).items():
            check_ros_value(name, value, f"{file.source}: {section}.")


__all__ = [
    "NAMESPACE",
    "NODE_NAME",
    "PARAM_NAME",
    "VALUE_FLAGS",
    "ParamRule",
    "check_params_file",
    "param_rule",
    "remap_rule",
    "rules",
    "split",
]
