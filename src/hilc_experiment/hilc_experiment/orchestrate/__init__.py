"""Run trials through the node graph: ``run_trials`` and its Python API.

* :mod:`.processes`: the nodes as child processes (found through the ament index);
* :mod:`.driver`: :class:`Orchestrator`, the rclpy node that drives the trial protocol;
* :mod:`.run`: :func:`run_trials` and the ``run_trials`` command line.
"""

from .driver import DEFAULT_TIMEOUT_S, Orchestrator
from .processes import NodeProcess, RunError, find_executable, stop_processes
from .run import MODES, RunSummary, TrialReport, effective_config, main, run_trials

__all__ = [
    "DEFAULT_TIMEOUT_S",
    "MODES",
    "NodeProcess",
    "Orchestrator",
    "RunError",
    "RunSummary",
    "TrialReport",
    "effective_config",
    "find_executable",
    "main",
    "run_trials",
    "stop_processes",
]
