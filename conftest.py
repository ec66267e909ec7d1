"""Test-session setup and the fixtures every test directory of the workspace shares.

Before anything can start DDS, keep discovery on loopback and give this session a ROS
domain of its own, so that parallel sessions on one machine do not cross-talk.

The test support code (``test/support``) is reached only through these fixtures:

* ``support``: the support package (real test nodes and node processes, parameter files
  with a short trial, faulty bags, simulator scenarios, a packet sniffer, hosts as
  network namespaces);
* ``short_config``: a parameter file with a short trial, in the test's directory;
* ``ros_context``: a private rclpy context for a module's test nodes;
* ``shared_run``: the one uninterrupted lockstep run of the session.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
from hilc_ros.protocol.network import configure_ros_network, session_domain_id

configure_ros_network(domain_id=int(os.environ.get("HILC_TEST_DOMAIN_ID", session_domain_id())))

import support as support_package  # noqa: E402  (pytest's pythonpath: test/)
from support import configs, graph, ros  # noqa: E402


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


@pytest.fixture(scope="session")
def support() -> ModuleType:
    """The test support package: ``support.ros`` (``RosNode``, ``NodeProcess``,
    ``running_node``, ``diagnostics_values``, timeouts), ``support.configs``
    (``short_config``), ``support.graph`` (``graph_config``, ``learner_config``, ``Probe``,
    ``metrics_values``), ``support.bags`` (faulty bags, snapshots), ``support.sim``
    (simulator configurations, a closed-loop scenario), ``support.sniff`` (``Sniffer``,
    the RTPS leak criteria), ``support.netns`` (``Lab``: hosts as network namespaces)."""
    return support_package


@pytest.fixture(scope="session")
def shared_run(tmp_path_factory: pytest.TempPathFactory) -> graph.SharedRun:
    """The uninterrupted lockstep run every graph test compares against (made once)."""
    return graph.make_shared_run(tmp_path_factory.mktemp("shared_run"))
