"""Test-session setup and the fixtures every test directory of the workspace shares.

Before anything can start DDS, keep discovery on loopback and give this session a ROS
domain of its own, so that parallel sessions on one machine do not cross-talk.

The test support code (``test/support``) is reached only through these fixtures:

* ``short_config``: a parameter file with a short trial (factory);
* ``ros_node``: an rclpy node of the test process in a private context (factory,
  closed at teardown); ``ros_context``: a private rclpy context for a module;
* ``node_process``: a node executable as a process (factory, stopped at teardown);
* ``diagnostics_values``: the counters of a /diagnostics status;
* ``shared_run``: the one uninterrupted lockstep run of the session;
  ``graph_config``, ``learner_config``: its parameter files; ``probe``: a node that talks
  to a learner (factory); ``metrics_values``: the numbers of metrics records;
* ``bag_tools``: faulty bags made on purpose and directory snapshots;
* ``sim_tools``: simulator configurations and a closed-loop scenario.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from hilc_ros.protocol.network import configure_ros_network, session_domain_id

configure_ros_network(domain_id=int(os.environ.get("HILC_TEST_DOMAIN_ID", session_domain_id())))

from support import bags, configs, graph, ros, sim  # noqa: E402  (pytest's pythonpath: test/)


@pytest.fixture
def short_config(tmp_path: Path) -> Callable[..., Path]:
    """``short_config(directory=None, sections=None, duration=0.6)``: a parameter file."""

    def make(directory: Path | None = None, sections: Any = None, **kwargs: Any) -> Path:
        return configs.short_config(directory or tmp_path, sections, **kwargs)

    return make


@pytest.fixture(scope="module")
def ros_context() -> Iterator[Any]:
    """A private rclpy context for the module's test nodes."""
    with ros.private_context() as ctx:
        yield ctx


@pytest.fixture
def ros_node() -> Iterator[Callable[..., ros.RosNode]]:
    """``ros_node(name, events=True, namespace=None)``: a spun-on-demand test node."""
    made: list[ros.RosNode] = []

    def make(name: str, **kwargs: Any) -> ros.RosNode:
        node = ros.RosNode(name, **kwargs)
        made.append(node)
        return node

    yield make
    for node in made:
        node.close()


@pytest.fixture
def node_process() -> Iterator[Callable[..., ros.NodeProcess]]:
    """``node_process(exe, args, log)``: a node executable run as a process."""
    made: list[ros.NodeProcess] = []

    def start(exe: str, args: list[str], log: Path) -> ros.NodeProcess:
        proc = ros.NodeProcess(exe, args, log)
        made.append(proc)
        return proc

    yield start
    for proc in made:
        proc.stop()


@pytest.fixture(scope="session")
def ros_tools() -> SimpleNamespace:
    """Module-scoped tests' access to the ROS support: ``RosNode``, ``NodeProcess``,
    ``running_node``, ``diagnostics_values``, ``private_context``, ``short_config``,
    ``STARTUP_TIMEOUT``, ``ANSWER_TIMEOUT``."""
    return SimpleNamespace(
        RosNode=ros.RosNode,
        NodeProcess=ros.NodeProcess,
        running_node=ros.running_node,
        diagnostics_values=ros.diagnostics_values,
        private_context=ros.private_context,
        short_config=configs.short_config,
        STARTUP_TIMEOUT=ros.STARTUP_TIMEOUT,
        ANSWER_TIMEOUT=ros.ANSWER_TIMEOUT,
    )


@pytest.fixture(scope="session")
def shared_run(tmp_path_factory: pytest.TempPathFactory) -> graph.SharedRun:
    """The uninterrupted lockstep run every graph test compares against (made once)."""
    return graph.make_shared_run(tmp_path_factory.mktemp("shared_run"))


@pytest.fixture(scope="session")
def graph_tools() -> SimpleNamespace:
    """``graph_config``, ``learner_config``, ``Probe``, ``metrics_values``, ``STEP_TIMEOUT_S``."""
    return SimpleNamespace(
        graph_config=graph.graph_config,
        learner_config=graph.learner_config,
        Probe=graph.Probe,
        metrics_values=graph.metrics_values,
        STEP_TIMEOUT_S=graph.STEP_TIMEOUT_S,
    )


@pytest.fixture(scope="session")
def bag_tools() -> SimpleNamespace:
    """``rewrite_bag``, ``cut_storage_file``, ``copy_bag``, ``dir_snapshot``."""
    return SimpleNamespace(
        rewrite_bag=bags.rewrite_bag,
        cut_storage_file=bags.cut_storage_file,
        copy_bag=bags.copy_bag,
        dir_snapshot=bags.dir_snapshot,
    )


@pytest.fixture(scope="session")
def sim_tools() -> SimpleNamespace:
    """``quiet``, ``move``, ``scenario_reference``, ``closed_loop``, ``N``,
    ``MOTOR_COUNT``, ``LOAD_COUNT``."""
    return SimpleNamespace(
        quiet=sim.quiet,
        move=sim.move,
        scenario_reference=sim.scenario_reference,
        closed_loop=sim.closed_loop,
        N=sim.N,
        MOTOR_COUNT=sim.MOTOR_COUNT,
        LOAD_COUNT=sim.LOAD_COUNT,
    )
