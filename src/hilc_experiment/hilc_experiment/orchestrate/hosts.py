"""Runs across hosts: driving nodes this run did not start (docs/DEPLOYMENT.md).

A robot's computer runs ``joint_sim`` (or the drives) and the ``controller``; a
workstation runs the ``recorder``, the ``learner`` and the orchestrator. The orchestrator
*attaches* to the nodes already running in the rig's namespace
(``run_trials --attach /rig1 --start recorder,learner``) and drives them with the same
trial protocol and timeouts as the nodes it starts. Each host's nodes start with the run's
parameter file (``run_trials --write-params`` writes it and prints their command lines);
before the first trial the orchestrator reads every attached node's parameters over ROS
and refuses to run if they are not the run's, because a run's results depend on every
node's configuration and nothing else would notice a node started with another file. The
file carries the run's token (``run_token``, docs/SECURITY.md), which the attached run
takes from it: the nodes act only on commands, arrays and permits signed with it.

The recorder and the learner write the bags and the learner's state and metrics where the
parameter file says; the orchestrator reads the metrics there, so they run on its host.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hilc_core.config import ConfigError, flatten, parameter_specs, to_params
from hilc_core.params import CommonParams, node_config
from hilc_ros.protocol import names

from ..config import HilcConfig
from .driver import Orchestrator
from .processes import PACKAGES, RunError

#: The nodes of a robot's computer, and those of the workstation beside the orchestrator.
ROBOT_NODES: tuple[str, ...] = (names.JOINT_SIM, names.CONTROLLER)
WORKSTATION_NODES: tuple[str, ...] = (names.RECORDER, names.LEARNER)
#: ``/**`` parameters an attached node may hold differently: the nominal model is the
#: learner's (the plant's dynamics are joint_sim's own section), so one robot serves every
#: case of an experiment.
LEARNER_ONLY_COMMON = ("model",)
#: The framework parameter that carries the run's token (docs/SECURITY.md).
RUN_TOKEN = "run_token"


def parse_nodes(text: str) -> tuple[str, ...]:
    """Comma-separated node names (``recorder,learner``; empty: none), in graph order.

    Raises
    ------
    ConfigError
        If a name is not a node of the graph.
    """
    given = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in given if n not in names.NODES]
    if unknown:
        raise ConfigError(
            f"--start: expected node names among {', '.join(names.NODES)}, got {unknown[0]!r}"
        )
    return tuple(n for n in names.NODES if n in given)


def node_command(name: str, params_file: Path, namespace: str = "/") -> list[str]:
    """The ``ros2 run`` command line that starts node ``name`` for a run."""
    ns = [] if namespace in ("", "/") else ["-r", f"__ns:={namespace}"]
    return [
        "ros2",
        "run",
        PACKAGES[name],
        name,
        "--ros-args",
        "--params-file",
        str(params_file),
        *ns,
    ]


def _expected(config: HilcConfig, name: str) -> tuple[CommonParams, Any, type]:
    own = {
        names.JOINT_SIM: config.sim,
        names.CONTROLLER: config.controller,
        names.RECORDER: config.recorder,
        names.LEARNER: config.learner,
    }[name]
    return config.common, own, type(own)


def _values(config: Any) -> dict[str, Any]:
    return flatten(to_params(config))


def _python(value: Any) -> Any:
    from rclpy.parameter import parameter_value_to_python

    plain = parameter_value_to_python(value)
    return (
        list(plain) if not isinstance(plain, (str, bytes)) and hasattr(plain, "__len__") else plain
    )


def node_parameters(orchestrator: Orchestrator, name: str, specs: Sequence[str]) -> dict[str, Any]:
    """The values of parameters ``specs`` of the running node ``name`` (dotted names).

    Parameters not set on the node are left out (their defaults apply).
    """
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import GetParameters

    node = orchestrator.ros.node
    client = node.create_client(GetParameters, f"{name}/get_parameters")
    try:
        response = orchestrator.request(
            client, GetParameters.Request(names=list(specs)), f"{name}/get_parameters", name
        )
    finally:
        node.destroy_client(client)
    if response is None or len(response.values) != len(specs):
        got = 0 if response is None else len(response.values)
        raise RunError(f"{name}/get_parameters: expected {len(specs)} values, got {got}")
    return {
        spec: _python(value)
        for spec, value in zip(specs, response.values, strict=True)
        if value.type != ParameterType.PARAMETER_NOT_SET
    }


def parameter_differences(config: HilcConfig, name: str, running: dict[str, Any]) -> list[str]:
    """How node ``name``'s running parameters differ from the run's configuration.

    Returns
    -------
    list of str
        ``parameter = running value, expected value`` for each difference (empty: the
        node runs the run's configuration), the ``/**`` nominal model excepted for the
        nodes of the robot's computer (:data:`LEARNER_ONLY_COMMON`).

    Raises
    ------
    ConfigError
        If the running parameters are not a valid configuration of the node.
    """
    common, own, cls = _expected(config, name)
    got_own: Any
    got_common, got_own = node_config(running, cls, name)
    skip = LEARNER_ONLY_COMMON if name in ROBOT_NODES else ()
    if skip:
        keep = {
            f.name: getattr(common, f.name) for f in dataclasses.fields(common) if f.name in skip
        }
        got_common = dataclasses.replace(got_common, **keep)
    want = {**_values(common), **{f"{name}.{k}": v for k, v in _values(own).items()}}
    got = {**_values(got_common), **{f"{name}.{k}": v for k, v in _values(got_own).items()}}
    return [f"{k} = {got.get(k)!r}, expected {v!r}" for k, v in want.items() if got.get(k) != v]


def check_attached(orchestrator: Orchestrator, config: HilcConfig) -> None:
    """Refuse to run unless every attached node runs with the run's parameters.

    Raises
    ------
    RunError
        Naming the node, the parameters that differ, their values and the expected ones.
    """
    problems = []
    for name in orchestrator.attached:
        _, _, cls = _expected(config, name)
        specs = [s.name for s in parameter_specs(CommonParams) + parameter_specs(cls)]
        running = node_parameters(orchestrator, name, [*specs, RUN_TOKEN])
        token = running.pop(RUN_TOKEN, "")
        diff = []
        if token != orchestrator.token.token:
            # It would ignore this run's arrays and permits: the run could not start.
            diff.append(f"{RUN_TOKEN} = {token!r}, expected this run's (from its params.yaml)")
        try:
            diff += parameter_differences(config, name, running)
        except ConfigError as exc:
            diff.append(f"invalid: {exc}")
        if diff:
            shown = "; ".join(diff[:6]) + (f"; and {len(diff) - 6} more" if len(diff) > 6 else "")
            problems.append(f"{name}: {shown}")
    if problems:
        raise RunError(
            f"attached nodes in {orchestrator.namespace} run with other parameters than this "
            f"run's {orchestrator.params_file} (start them with it):\n  " + "\n  ".join(problems)
        )


def written_token(run_dir: Path) -> str:
    """The run token of ``run_dir/params.yaml``, as ``run_trials --write-params`` wrote it.

    Raises
    ------
    ConfigError
        If there is no such file, or it has no token.
    """
    path = run_dir / "params.yaml"
    token = ""
    if path.is_file():
        token = str(HilcConfig.load(path).file.section("/**").get("run_token", ""))
    if not token:
        raise ConfigError(
            f"--attach: expected {path} with a run_token, as run_trials --write-params writes "
            "it (the attached nodes must be started with that file); got "
            + ("none" if not path.is_file() else "a file without one")
        )
    return token


__all__ = [
    "LEARNER_ONLY_COMMON",
    "ROBOT_NODES",
    "RUN_TOKEN",
    "WORKSTATION_NODES",
    "check_attached",
    "node_command",
    "node_parameters",
    "parameter_differences",
    "parse_nodes",
    "written_token",
]
