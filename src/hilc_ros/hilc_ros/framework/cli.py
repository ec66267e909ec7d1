"""A command line of hilc: ``--help`` from a node's specification, before anything touches
ROS, and the one way every hilc executable fails on bad input.

Every executable (the nodes here, the tools through :mod:`hilc_experiment.cli`) ends a
bad configuration or argument the same way: exit code 2 (:data:`EXIT_CONFIG`) and one
line on stderr naming the cause, what was expected and what was received; no traceback.
The ROS arguments are checked here before rcl sees them: rcl refuses what it cannot
parse (a malformed ``-p`` value, a list of mixed types, a relative namespace) with an
``RCLError`` traceback and log lines of its own.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import textwrap
from collections.abc import Sequence
from typing import Any, NoReturn

from hilc_core.config import ConfigError, ParameterFile, check_ros_value, flatten

from hilc_core import rosargs

from ..protocol.names import node_topics
from .parameters import all_specs
from .spec import NodeSpec

#: Exit codes: a clean stop, a run that failed, an invalid configuration or argument.
EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2


def one_line(text: object) -> str:
    """``text`` on one line (a YAML or rcl message may span several)."""
    return " ".join(str(text).split())


def fail(prog: str, what: str, cause: object, code: int = EXIT_CONFIG) -> int:
    """Print ``<prog>: <what>: <cause>`` as one line on stderr; return ``code``."""
    print(f"{prog}: {what}: {one_line(cause)}", file=sys.stderr, flush=True)
    return code


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit code 2 (no usage block)."""

    def error(self, message: str) -> NoReturn:
        fail(self.prog, "invalid argument", f"{message} (see {self.prog} --help)")
        raise SystemExit(EXIT_CONFIG)


def check_ros_arguments(ros: Sequence[str]) -> None:
    """Check the ``--ros-args`` blocks rcl would refuse with a traceback of its own.

    ``--params-file`` files are read and checked (:meth:`ParameterFile.read`,
    :func:`hilc_core.rosargs.check_params_file`), ``-p``/``--param`` rules parsed as rcl
    parses them (YAML), ``-r``/``--remap`` rules checked for their form and the namespace
    and node name for their characters. What is left to rcl (log options, enclaves) is
    rare.

    Raises
    ------
    ConfigError
        Naming the argument, what was expected and what was given.
    """
    for flag, rule in rosargs.rules(ros):
        if rule is None:
            continue
        if flag == "--params-file":
            rosargs.check_params_file(ParameterFile.read(rule))
        elif flag in ("-p", "--param"):
            rosargs.param_rule(rule)
        else:
            rosargs.remap_rule(rule)


def help_text(spec: NodeSpec) -> str:
    """The node's description: what it does, its topics and services, its parameters."""
    published, subscribed, served = node_topics(spec.name)
    lines = [textwrap.fill(spec.summary, 88), ""]
    for title, topics in (("Publishes", published), ("Subscribes", subscribed)):
        if topics:
            lines.append(f"{title}:")
            lines += [f"  {t.name} ({t.msgtype}, {t.qos.value}): {t.meaning}" for t in topics]
    if served:
        lines.append("Services:")
        lines += [f"  {s.name} ({s.srvtype}): {s.meaning}" for s in served]
    lines += [
        "Names are relative to the node's namespace (--ros-args -r __ns:=/rig1); protocol: "
        "docs/PROTOCOL.md.",
        "",
        "Parameters (the /** section, then the section of this node, of the parameter file):",
    ]
    for s in all_specs(spec):
        default = list(s.default) if isinstance(s.default, tuple) else s.default
        lines.append(f"  {s.name} ({s.kind}, default {default!r}): {s.doc}")
    if spec.examples:
        lines += ["", "Examples:", *(f"  {e}" for e in spec.examples)]
    return "\n".join(lines)


def check_params_files(ros: Sequence[str]) -> None:
    """Read every ``--params-file`` given, so that a bad file is one clear line.

    rcl itself would refuse it too, with a traceback of its own (an ``RCLError``).

    Raises
    ------
    ConfigError
        Naming the file and what is wrong with it.
    """
    for flag, path in itertools.pairwise(ros):
        if flag == "--params-file":
            rosargs.check_params_file(ParameterFile.read(path))


def parse(spec: NodeSpec, argv: Sequence[str]) -> list[str]:
    """Handle ``--help`` (prints and exits 0) and unknown options; the ROS arguments.

    Raises
    ------
    ConfigError
        If a ``--params-file`` cannot be read as a parameter file.
    """
    own, ros = rosargs.split(argv)
    parser = OneLineParser(
        prog=spec.name,
        description=help_text(spec),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="ROS arguments follow --ros-args (e.g. --params-file FILE, -p name:=value, "
        "-r __ns:=/rig1).",
    )
    parser.parse_args(own)
    check_ros_arguments(ros)
    check_node_section(spec, ros)
    return ros


def check_node_section(spec: NodeSpec, ros: Sequence[str]) -> None:
    """Validate the node's parameters from its ``--params-file`` files before ROS starts.

    The node validates them again once declared (``-p`` overrides included: rcl reads
    those as YAML 1.2, which this process cannot reproduce exactly); this check makes a
    bad file as quick to refuse as ``--help``, in the same words.

    Raises
    ------
    ConfigError
        Naming the parameter, what was expected and what was given.
    """
    from .parameters import offline_config

    args = [a for a in ros if a not in ("--ros-args", "--")]
    name = spec.name
    for flag, rule in itertools.pairwise(args):
        if flag in ("-r", "--remap") and rule.startswith(("__node:=", "__name:=")):
            name = rule.partition(":=")[2]
    merged: dict[str, Any] = {}
    files = [rule for flag, rule in itertools.pairwise(args) if flag == "--params-file"]
    for path in files:
        merged.update(flatten(ParameterFile.read(path).node(name)))
    if files:
        offline_config(merged, spec.config, name)


__all__ = [
    "EXIT_CONFIG",
    "EXIT_FAILURE",
    "EXIT_OK",
    "ConfigError",
    "OneLineParser",
    "check_node_section",
    "check_params_files",
    "check_ros_arguments",
    "check_ros_value",
    "fail",
    "help_text",
    "one_line",
    "parse",
]
