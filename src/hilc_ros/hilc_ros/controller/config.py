"""Configuration of the ``controller`` node: its own ``ros__parameters`` section.

The node also reads the shared ``/**`` section (:class:`hilc_core.params.CommonParams`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hilc_core.config import param
from hilc_core.params import RealtimeParams


@dataclass(frozen=True)
class ControllerParams:
    """The ``controller`` node."""

    mode: str = param(
        "lockstep",
        "lockstep: answer each encoder sample with the torque for its stamp; "
        "realtime: a 1 kHz wall-clock loop that reads the latest sample",
        choices=("lockstep", "realtime"),
    )
    watchdog_timeout: float = param(
        0.05, "command zero torque when no encoder sample arrived for this long [s]", lo=1e-3
    )
    realtime_duration: float = param(
        0.0, "realtime mode: stop the loop after this long (0: run until shutdown) [s]", lo=0.0
    )
    realtime: RealtimeParams = field(default_factory=RealtimeParams)


__all__ = ["ControllerParams"]
