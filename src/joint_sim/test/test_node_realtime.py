"""The ``joint_sim`` node in real-time mode, and a lockstep trial whose controller is gone."""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from joint_sim.client import LockstepClient
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

pytestmark = pytest.mark.ros


def _half_second_trials(path: Path, **joint_sim: Any) -> Path:
    """A parameter file of 0.5 s trials with ``joint_sim``'s parameters as given (the rest
    are the nodes' defaults)."""
    common = {"trajectory": {"duration": 0.5}}
    sections = {"/**": {"ros__parameters": common}, "joint_sim": {"ros__parameters": joint_sim}}
    path.write_text(yaml.safe_dump(sections))
    return path


def test_realtime_mode_paces_the_trial_and_stops_on_sigterm(
    tmp_path: Path, ros_context: Context, support: Any
) -> None:
    config = _half_second_trials(tmp_path / "rt.yaml", mode="realtime")
    with support.ros.running_node(
        "joint_sim", config, tmp_path / "node.log", stop=signal.SIGTERM
    ) as node:
        client = LockstepClient(1, 0.001, context=ros_context, record=False, name="test_rt_client")
        try:
            assert client.wait_for_sim(60.0), node.log()
            got = client.run_trial(np.full((1, 500), 0.05), timeout=60.0)
            end = time.monotonic() + 10.0
            while client.diagnostics.get("samples") != "500" and time.monotonic() < end:
                client.spin_for(0.05)
        finally:
            client.destroy_node()
    assert got.done == 500
    assert got.motor.shape == (1, 500)  # every sample was published
    assert got.wall_time >= 0.45  # paced by the wall clock, 1 ms per sample
    diag = client.diagnostics
    assert diag["samples"] == "500"
    # every tick either had a fresh command or counted one missing
    assert int(diag["missing_commands"]) <= 500
    assert int(diag["commands"]) + int(diag["ignored_commands"]) >= 1
    assert "trial done" in node.log()


def test_lockstep_start_waits_for_a_controller_and_aborts_without_answers(
    tmp_path: Path, ros_context: Context, support: Any
) -> None:
    config = _half_second_trials(
        tmp_path / "ls.yaml", lockstep_timeout=0.5, lockstep_resend=0.2, lockstep_max_speed=1.0
    )
    with support.ros.running_node("joint_sim", config, tmp_path / "node.log") as node:
        # no controller yet: the start is refused (its sample 0 would be lost)
        bare = Node("test_bare_caller", context=ros_context)
        executor = SingleThreadedExecutor(context=ros_context)
        executor.add_node(bare)
        try:
            caller = bare.create_client(Trigger, "joint_sim/start_trial")
            assert caller.wait_for_service(timeout_sec=60.0), node.log()
            future = caller.call_async(Trigger.Request())
            executor.spin_until_future_complete(future, timeout_sec=30.0)
            refused = future.result()
        finally:
            executor.shutdown()
            bare.destroy_node()
        assert refused is not None
        assert not refused.success
        assert "readers not matched" in refused.message
        client = LockstepClient(
            1, 0.001, context=ros_context, record=False, name="test_mute_client"
        )
        try:
            assert client.wait_for_sim(60.0), node.log()
            client.answering = False
            got = client.run_trial(np.zeros((1, 10)), timeout=30.0)
            end = time.monotonic() + 10.0
            while "missing_commands" not in client.diagnostics and time.monotonic() < end:
                client.spin_for(0.05)
            aborted = dict(client.diagnostics)
            resent = client.resent
            client.answering = True  # the node takes a new trial after the abort
            again = client.run_trial(np.zeros((1, 500)), timeout=60.0)
        finally:
            client.destroy_node()
    assert got.done == 1  # sample 0 was published, never answered
    assert got.motor.shape == (1, 1)  # and resent, bit for bit, every 0.2 s until 0.5 s
    assert 1 <= resent <= 2
    assert aborted["resent_samples"] == str(resent)
    assert 0.45 <= got.wall_time < 10.0
    assert aborted["missing_commands"] == "1"
    assert aborted["samples"] == "0"
    assert again.done == 500
    # lockstep_max_speed 1: sample k is not published before k ms after the start
    assert again.wall_time >= 0.499
    assert "aborting the trial" in node.log()
