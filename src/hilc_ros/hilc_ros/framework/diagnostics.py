"""Diagnostics every node publishes: ``diagnostic_msgs`` levels as the message defines them.

* OK: the component works as intended;
* WARN: it works, but something it counts went wrong (invalid input, late commands);
* ERROR: it cannot do its job (a bag refused, a trial aborted, no arrays);
* STALE: the input the status describes has not been updated when it should have been.

Statuses are named ``<node's fully qualified name>: <component>`` so that two rigs on one
domain can be told apart, and published on ``/diagnostics`` periodically and on change.
Diagnostics are for people and monitoring tools; nothing in hilc steers by them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from ..protocol import names
from ..protocol.qos import topic_profile

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE
#: Seconds between periodic /diagnostics messages.
PERIOD_S = 1.0


@dataclass(frozen=True)
class Status:
    """One component's status: a level, a one-line message and its counters."""

    level: bytes
    message: str
    values: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class Counters:
    """Base of a node's counters: each field a count (or a float figure), all reported.

    Subclasses declare the fields with their zero defaults; a node increments them as plain
    attributes on its hot path (one attribute access, no call).
    """

    def reset(self) -> None:
        """Every counter back to its default."""
        for f in fields(self):
            setattr(self, f.name, f.default)

    def values(self) -> dict[str, str]:
        """Every counter as a /diagnostics value string."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = f"{value:.6f}" if isinstance(value, float) else str(value)
        return out

    def total(self, *names: str) -> int:
        """The sum of the named counters."""
        return int(sum(getattr(self, name) for name in names))


class Diagnostics:
    """Publishes the statuses of a node's components.

    Parameters
    ----------
    node
        The node (its clock stamps the messages: system time).
    hardware_id
        What the statuses are about (e.g. the joint names).
    """

    def __init__(self, node: Any, hardware_id: str = "") -> None:
        self._node = node
        self._hardware_id = hardware_id
        self._components: dict[str, Callable[[], Status]] = {}
        self._pub = node.create_publisher(
            DiagnosticArray, names.DIAGNOSTICS, topic_profile(names.DIAGNOSTICS)
        )
        self._timer = node.create_timer(PERIOD_S, self.publish)

    def add(self, component: str, report: Callable[[], Status]) -> None:
        """Report ``component``'s status with ``report()`` at every publication."""
        self._components[component] = report

    def wait_for_acknowledgement(self, timeout: Any) -> bool:
        """Wait until every subscriber acknowledged what was published (``rclpy`` Duration)."""
        return bool(self._pub.wait_for_all_acked(timeout))

    def publish(self) -> None:
        """Publish every component's status now."""
        prefix = self._node.get_fully_qualified_name()
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        for component, report in self._components.items():
            status = report()
            msg.status.append(
                DiagnosticStatus(
                    level=status.level,
                    name=f"{prefix}: {component}",
                    message=status.message,
                    hardware_id=self._hardware_id,
                    values=[KeyValue(key=k, value=str(v)) for k, v in status.values.items()],
                )
            )
        self._pub.publish(msg)


__all__ = ["ERROR", "OK", "PERIOD_S", "STALE", "WARN", "Counters", "Diagnostics", "Status"]
