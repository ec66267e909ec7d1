"""Configuration of the ``learner`` node: its own ``ros__parameters`` section.

The node also reads the shared ``/**`` section (:class:`hilc_core.params.CommonParams`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hilc_core.config import param
from hilc_core.gaps import GapPolicy
from hilc_core.ilc import ILCParams


@dataclass(frozen=True)
class LearnerParams:
    """The ``learner`` node."""

    state_dir: str = param("runs/latest/learner", "where the learner persists its state")
    metrics_file: str = param(
        "", "JSON-lines file that receives each update's metrics ('' = <state_dir>/metrics.jsonl)"
    )
    bag_dir: str = param(
        "runs/latest/bags",
        "the node learns only from bags under this directory (the recorder's output_dir); "
        "a path elsewhere on recorder/trial_recorded is refused",
    )
    ilc: ILCParams = field(default_factory=ILCParams)
    #: Which missing samples a bag may have and still be learned from. On a robot, a
    #: host that misses its drive's cycles (a kernel without PREEMPT_RT, a busy VM) loses
    #: samples the drive never sent; a trial beyond the policy is not learned from.
    gaps: GapPolicy = field(default_factory=GapPolicy)


__all__ = ["LearnerParams"]
