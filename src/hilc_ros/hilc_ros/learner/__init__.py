"""The learner: from a trial's bag to the next trial's arrays, with its state persisted.

* :mod:`.session`: :class:`LearnerSession`, the learner without ROS (also ``learner_replay``);
* :mod:`.state`: the persisted state and the metrics file;
* :mod:`.node`: the ``learner`` node.
"""

from .config import LearnerParams
from .node import SPEC, LearnerNode, main
from .session import FEEDFORWARD_TOLERANCE, LearnerSession, LearnStep, learn_step
from .state import StateError, read_metrics

__all__ = [
    "FEEDFORWARD_TOLERANCE",
    "SPEC",
    "LearnStep",
    "LearnerNode",
    "LearnerParams",
    "LearnerSession",
    "StateError",
    "learn_step",
    "main",
    "read_metrics",
]
