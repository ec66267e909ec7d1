"""A node's command line: ``--help`` from its specification, before anything touches ROS."""

from __future__ import annotations

import argparse
import itertools
import textwrap
from collections.abc import Sequence

from hilc_core.config import ConfigError, ParameterFile

from ..protocol.names import node_topics
from .parameters import all_specs
from .spec import NodeSpec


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


def ros_arguments(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split ``argv`` into the node's own options and the ``--ros-args ... [--]`` blocks.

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
            ParameterFile.read(path)


def parse(spec: NodeSpec, argv: Sequence[str]) -> list[str]:
    """Handle ``--help`` (prints and exits 0) and unknown options; the ROS arguments.

    Raises
    ------
    ConfigError
        If a ``--params-file`` cannot be read as a parameter file.
    """
    own, ros = ros_arguments(argv)
    parser = argparse.ArgumentParser(
        prog=spec.name,
        description=help_text(spec),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="ROS arguments follow --ros-args (e.g. --params-file FILE, -p name:=value, "
        "-r __ns:=/rig1).",
    )
    parser.parse_args(own)
    check_params_files(ros)
    return ros


__all__ = ["ConfigError", "check_params_files", "help_text", "parse", "ros_arguments"]
