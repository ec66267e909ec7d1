"""What a hilc node is, declared once: its name, configuration, help and executor."""

from __future__ import annotations

from dataclasses import dataclass, field

from hilc_core.config import param


@dataclass(frozen=True)
class FrameworkParams:
    """Parameters every hilc node has, besides the ``/**`` ones and its own."""

    autostart: bool = param(
        True,
        "configure and activate the lifecycle node at start (false: wait for a lifecycle "
        "manager's transitions)",
    )
    run_token: str = param(
        "",
        "the run's token, given to every node by the orchestrator: the node acts only on "
        "commands, arrays and trial permits whose label ends with run=<token> and signs what "
        "it publishes with it ('' = an open graph started by hand: everything accepted; "
        "docs/SECURITY.md)",
    )


@dataclass(frozen=True)
class NodeSpec:
    """The declaration of one node.

    Attributes
    ----------
    name
        Default node name, and its section of the parameter file.
    config
        The node's own configuration dataclass (declared with
        :func:`hilc_core.config.param`); its fields become the node's ROS parameters.
    summary
        What the node does, a paragraph for ``--help``.
    examples
        Command lines for ``--help``.
    hot_path
        Whether the node handles every sample (the simulator, the controller, the
        recorder): such nodes spin rclpy's EventsExecutor, several times cheaper per
        callback; the others the SingleThreadedExecutor.
    """

    name: str
    config: type
    summary: str
    examples: tuple[str, ...] = field(default=())
    hot_path: bool = False


__all__ = ["FrameworkParams", "NodeSpec"]
