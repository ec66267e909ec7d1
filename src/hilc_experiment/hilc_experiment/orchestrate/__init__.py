"""Run trials through the node graph: ``run_trials`` and its Python API.

* :mod:`.processes`: the nodes as child processes (found through the ament index);
* :mod:`.driver`: :class:`Orchestrator`, the rclpy node that drives the trial protocol;
* :mod:`.run`: :func:`run_trials`, :func:`resume_run` and the ``run_trials`` command line;
* :mod:`.hosts`: runs across hosts (nodes this run did not start, attached by namespace).
"""

from .driver import DEFAULT_TIMEOUT_S, Orchestrator, write_summary
from .hosts import ROBOT_NODES, WORKSTATION_NODES, check_attached, node_command
from .processes import NodeProcess, RunError, find_executable, stop_processes
from .run import (
    DRIVE_NODES,
    MODES,
    ROBOTS,
    RunSummary,
    TrialReport,
    effective_config,
    main,
    resume_run,
    run_trials,
    set_aside,
    write_params,
)

__all__ = [
    "DEFAULT_TIMEOUT_S",
    "DRIVE_NODES",
    "MODES",
    "ROBOTS",
    "ROBOT_NODES",
    "WORKSTATION_NODES",
    "NodeProcess",
    "Orchestrator",
    "RunError",
    "RunSummary",
    "TrialReport",
    "check_attached",
    "effective_config",
    "find_executable",
    "main",
    "node_command",
    "resume_run",
    "run_trials",
    "set_aside",
    "stop_processes",
    "write_params",
    "write_summary",
]
