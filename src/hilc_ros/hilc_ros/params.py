"""Configuration of the hilc_ros nodes (their own ``ros__parameters`` sections).

Every node also reads the shared ``/**`` section (:class:`hilc_core.params.CommonParams`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hilc_core.config import param
from hilc_core.ilc import ILCParams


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


@dataclass(frozen=True)
class RecorderParams:
    """The ``recorder`` node."""

    output_dir: str = param("runs/latest/bags", "directory that receives one bag per trial")
    record_ground_truth: bool = param(
        True, "also record /joint_sim/ground_truth (simulation only, for the report)"
    )
    completion_timeout: float = param(
        10.0, "seconds to wait for missing samples after /joint_sim/trial_done", lo=0.0
    )


@dataclass(frozen=True)
class LearnerParams:
    """The ``learner`` node."""

    state_dir: str = param("runs/latest/learner", "where the learner persists its state")
    metrics_file: str = param(
        "", "JSON-lines file that receives each update's metrics ('' = <state_dir>/metrics.jsonl)"
    )
    ilc: ILCParams = field(default_factory=ILCParams)
