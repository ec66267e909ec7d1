"""The real ``joint_sim`` node (a subprocess) against the library, driven by a real rclpy client."""

from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hilc_core.config import ParameterFile
from hilc_experiment.orchestrate import find_executable
from joint_sim.client import LockstepClient
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator
from rclpy.context import Context

pytestmark = pytest.mark.ros

N_SAMPLES = 300  # 0.3 s trials: enough to move, short enough for the test budget

LOCKSTEP_YAML = """\
/**:
  ros__parameters:
    trajectory:
      duration: 0.3
joint_sim:
  ros__parameters:
    mode: lockstep
    seed: 5
    lockstep_timeout: 20.0
    noise:
      enabled: true
"""


@pytest.fixture(scope="module")
def lockstep(
    tmp_path_factory: pytest.TempPathFactory, ros_context: Context, support: Any
) -> Iterator[tuple[LockstepClient, Path]]:
    tmp = tmp_path_factory.mktemp("lockstep")
    config = tmp / "sim.yaml"
    config.write_text(LOCKSTEP_YAML)
    with support.ros.running_node("joint_sim", config, tmp / "node.log") as node:
        client = LockstepClient(1, 0.001, context=ros_context, name="test_lockstep_client")
        try:
            assert client.wait_for_sim(60.0), f"node not discovered:\n{node.log()}"
            yield client, config
        finally:
            client.destroy_node()


def _torques(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = np.arange(N_SAMPLES)
    return (0.3 * np.sin(2 * np.pi * 3.0 * k * 1e-3) + 0.05 * rng.standard_normal(N_SAMPLES))[
        None, :
    ]


def test_lockstep_node_gives_the_library_samples_bit_for_bit(
    lockstep: tuple[LockstepClient, Path],
) -> None:
    client, config = lockstep
    common, sim = ParameterFile.read(config).node_config("joint_sim", SimParams)
    assert common.n_samples == N_SAMPLES
    library = JointSimulator(common, sim)
    for trial in range(2):  # a second trial after a reset: fresh but identical noise
        u = _torques(trial)
        got = client.run_trial(u, timeout=60.0)
        want = library.simulate(u)
        assert got.done == N_SAMPLES
        assert np.array_equal(got.stamps_ns, np.arange(N_SAMPLES) * 1_000_000)
        assert np.array_equal(got.torque, u)
        for name in (
            "motor",
            "load",
            "true_motor",
            "true_load",
            "true_motor_velocity",
            "true_load_velocity",
        ):
            assert np.array_equal(getattr(got, name), getattr(want, name)), (trial, name)
        assert np.ptp(want.motor_counts) > 50  # the joint moved over many counts


def test_bad_commands_are_rejected_counted_and_the_last_valid_torque_held(
    lockstep: tuple[LockstepClient, Path],
) -> None:
    client, config = lockstep
    u = _torques(7)
    bad = {5: [math.nan], 6: [math.inf], 7: [0.1, 0.2]}

    def law(i: int, motor: list[float]) -> list[float]:
        if i == 10:  # a command for a sample nobody waits for: counted and ignored
            client.publish_raw([4.0], "sample=999")
        if i == 12:  # bytes that are no Float64MultiArray: counted invalid, dropped
            client.publish_serialized(b"\x00\x01\x00\x00\x01\x00\x00\x00\xff\xff")
        return bad.get(i, [float(u[0, i])])

    got = client.run_trial(law, timeout=60.0)
    assert got.done == N_SAMPLES
    held = u.copy()
    held[0, 5:8] = u[0, 4]  # invalid_torque_policy: hold
    common, sim = ParameterFile.read(config).node_config("joint_sim", SimParams)
    want = JointSimulator(common, sim).simulate(held)
    # the noise generator of the node has run other trials: compare the physics
    for name in ("true_motor", "true_load", "true_motor_velocity", "true_load_velocity"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name
    end = time.monotonic() + 10.0
    while client.diagnostics.get("samples") != str(N_SAMPLES) and time.monotonic() < end:
        client.spin_for(0.05)
    assert client.diagnostics["invalid_commands"] == "4"
    assert client.diagnostics["ignored_commands"] == "1"
    assert client.diagnostics["commands"] == str(N_SAMPLES)


def test_start_is_refused_while_a_trial_runs(lockstep: tuple[LockstepClient, Path]) -> None:
    client, _ = lockstep
    calls = []

    def law(i: int, motor: list[float]) -> list[float]:
        calls.append(i)
        return [0.0]

    client.begin_trial(law)
    answer = client.call("start")
    assert not answer.success
    assert "running" in answer.message
    assert not client.call("reset").success
    got = client.finish_trial(timeout=60.0)
    assert got.done == N_SAMPLES
    assert calls == list(range(N_SAMPLES))
    assert client.call("reset").success  # refused only while running


def test_invalid_config_exits_non_zero_naming_the_parameter(tmp_path: Path) -> None:
    config = tmp_path / "bad.yaml"
    config.write_text("joint_sim:\n  ros__parameters:\n    spring_rig:\n      stiffness: [-5.0]\n")
    proc = subprocess.run(
        [str(find_executable("joint_sim")), "--ros-args", "--params-file", str(config)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2  # EXIT_CONFIG, as every hilc node
    expected = "joint_sim.spring_rig.stiffness[0]: expected a number in [0, 1e+07], got -5.0"
    assert expected in proc.stdout + proc.stderr
    with pytest.raises(ValueError, match=r"spring_rig\.stiffness\[0\]: expected a number"):
        ParameterFile.read(config).node_config("joint_sim", SimParams)


def test_help_names_topics_services_and_parameters() -> None:
    proc = subprocess.run(
        [str(find_executable("joint_sim")), "--help"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0
    for needle in (
        "joint_sim/motor_encoder",
        "controller/torque_command",
        "joint_sim/start_trial",
        "spring_rig.stiffness",
        "ros2 run joint_sim joint_sim --ros-args --params-file",
    ):
        assert needle in proc.stdout
