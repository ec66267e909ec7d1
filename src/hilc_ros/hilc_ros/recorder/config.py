"""Configuration of the ``recorder`` node: its own ``ros__parameters`` section.

The node also reads the shared ``/**`` section (:class:`hilc_core.params.CommonParams`).
"""

from __future__ import annotations

from dataclasses import dataclass

from hilc_core.config import param

#: The start of the error line logged when a bag cannot be written (the orchestrator
#: watches for it: hilc_experiment.orchestrate.driver.RECORDER_FAILED).
RECORD_FAILED = "cannot record trial"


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


__all__ = ["RECORD_FAILED", "RecorderParams"]
