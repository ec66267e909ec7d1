"""Configuration of the ``controller`` node: its own ``ros__parameters`` section.

The node also reads the shared ``/**`` section (:class:`hilc_core.params.CommonParams`).
"""

from __future__ import annotations

from dataclasses import dataclass

from hilc_core.config import param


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
    realtime_trigger: str = param(
        "sample",
        "realtime mode: timer: tick every period on the wall clock and read the latest "
        "sample; sample: tick when a new encoder sample arrives (at the latest two "
        "periods after the last tick), phase-locked to the plant's clock",
        choices=("timer", "sample"),
    )


__all__ = ["ControllerParams"]
