"""Run trials through the node graph: ``run_trials`` and its Python API.

* :mod:`.processes`: the nodes as child processes (found through the ament index);
* :mod:`.driver`: :class:`Orchestrator`, the rclpy node that drives the trial protocol;
* :mod:`.run`: :func:`run_trials`, :func:`resume_run` and the ``run_trials`` command line.
"""

from .driver import DEFAULT_TIMEOUT_S, Orchestrator, write_summary
from .processes import NodeProcess, RunError, find_executable, stop_processes
from .run import (
    MODES,
    RunSummary,
    TrialReport,
    effective_config,
    main,
    resume_run,
    run_trials,
    set_aside,
)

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
    "resume_run",
    "run_trials",
    "set_aside",
    "stop_processes",
    "write_summary",
]
