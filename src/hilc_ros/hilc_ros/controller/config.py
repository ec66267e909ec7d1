"""Configuration of the ``controller`` node: its own ``ros__parameters`` section.

The node also reads the shared ``/**`` section (:class:`hilc_core.params.CommonParams`),
whose ``interface`` and ``drive`` say whether it drives joint_sim or a robot's drive.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hilc_core.config import param
from hilc_core.homing import HomingParams
from hilc_core.params import RealtimeParams


@dataclass(frozen=True)
class SafetyParams:
    """What ends a trial at once (``controller.safety``): the controller then holds.

    A trial ended this way is aborted: the recorder marks its bag, nothing is learned
    from it, and the next trial runs with the last good arrays (docs/ROBOT.md).
    """

    max_motor_error: float = param(
        0.0,
        "abort when |qmd_bar[k] - q_m[k]| exceeds this at any joint [rad] (0: no bound)",
        lo=0.0,
    )
    max_load_error: float = param(
        0.0,
        "abort when |q_ld[k] - q_l[k]| exceeds this at any joint [rad] (0: no bound); the "
        "load angle is watched, never fed back",
        lo=0.0,
    )


@dataclass(frozen=True)
class ControllerParams:
    """The ``controller`` node."""

    mode: str = param(
        "lockstep",
        "lockstep: answer each encoder sample with the torque for its stamp; "
        "realtime: a 1 kHz wall-clock loop that reads the latest sample (a drive, "
        "interface drive, needs realtime: it is real time by nature)",
        choices=("lockstep", "realtime"),
    )
    watchdog_timeout: float = param(
        0.05,
        "joint_sim: command zero torque when no encoder sample arrived for this long [s] "
        "(a drive's is drive.watchdog_timeout, a property of its stream)",
        lo=1e-3,
    )
    watchdog_torque: str = param(
        "zero",
        "what a drive's watchdog commands: zero, or last (the last command again: a drive "
        "holds it anyway; for a joint that zero torque would let fall)",
        choices=("zero", "last"),
    )
    realtime_duration: float = param(
        0.0, "realtime mode: stop the loop after this long (0: run until shutdown) [s]", lo=0.0
    )
    realtime: RealtimeParams = field(default_factory=RealtimeParams)
    homing: HomingParams = field(default_factory=HomingParams)
    safety: SafetyParams = field(default_factory=SafetyParams)


__all__ = ["ControllerParams", "SafetyParams"]
