"""Message types of the protocol: the chosen ones against self-describing alternatives.

Per-sample command (``controller/torque_command``, 1 kHz, both ways of the lockstep round
trip): ``std_msgs/Float64MultiArray`` with the sample in its label (chosen) against
``sensor_msgs/JointState`` with the torques in ``effort`` and the answered sample as its
stamp. Next trial's arrays (``learner/next_trial``, once per trial): ``Float64MultiArray``
``[signal, joint, sample]`` (chosen) against ``trajectory_msgs/JointTrajectory`` with a
point per sample (positions = qmd_bar, effort = tau_ff, time_from_start).

For each: the serialized size, and the medians of building + serializing (what a
publisher pays) and of deserializing + reading (what a subscriber pays), through rclpy's
own (de)serialization; for the per-sample command also through hilc's serialized fast
path (:mod:`hilc_ros.protocol.cdr`) where it exists. Writes JSON (``--out``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from hilc_ros.protocol import cdr, configure_ros_network

configure_ros_network()

from builtin_interfaces.msg import Duration  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402


def median_us(fn: Callable[[], Any], repeats: int) -> float:
    """Median wall time of ``fn()`` [us] over ``repeats`` calls (after a warm-up)."""
    for _ in range(min(100, repeats)):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6


def command_figures(n_joints: int, repeats: int) -> dict[str, Any]:
    """The per-sample command, as Float64MultiArray (label) and as JointState (stamp)."""
    torque = [0.1 * (j + 1) for j in range(n_joints)]
    joints = [f"joint{j + 1}" for j in range(n_joints)]

    def array_msg() -> bytes:
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label="sample=1234", size=n_joints, stride=n_joints)]
        msg.data = torque
        return bytes(serialize_message(msg))

    def state_msg() -> bytes:
        msg = JointState(name=joints, effort=torque)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1, 234_000_000
        return bytes(serialize_message(msg))

    a, s = array_msg(), state_msg()
    return {
        "float64_multiarray": {
            "bytes": len(a),
            "publish_us": median_us(array_msg, repeats),
            "take_us": median_us(
                lambda: list(deserialize_message(a, Float64MultiArray).data), repeats
            ),
            "publish_serialized_us": median_us(
                lambda: cdr.serialize_float64_multiarray("sample=1234", torque), repeats
            ),
            "take_serialized_us": median_us(lambda: cdr.parse_float64_multiarray(a), repeats),
        },
        "joint_state_effort": {
            "bytes": len(s),
            "publish_us": median_us(state_msg, repeats),
            "take_us": median_us(lambda: list(deserialize_message(s, JointState).effort), repeats),
        },
    }


def next_trial_figures(n_joints: int, n_samples: int, repeats: int) -> dict[str, Any]:
    """The next trial's arrays, as Float64MultiArray and as JointTrajectory."""
    rng = np.random.default_rng(0)
    ref, tau = (
        rng.standard_normal((n_joints, n_samples)),
        rng.standard_normal((n_joints, n_samples)),
    )
    joints = [f"joint{j + 1}" for j in range(n_joints)]

    def array_msg() -> bytes:
        msg = Float64MultiArray()
        msg.layout.dim = [
            MultiArrayDimension(label="trial=3", size=2, stride=2 * n_joints * n_samples),
            MultiArrayDimension(label="joint", size=n_joints, stride=n_joints * n_samples),
            MultiArrayDimension(label="sample", size=n_samples, stride=n_samples),
        ]
        msg.data = np.concatenate([ref.ravel(), tau.ravel()]).tolist()
        return bytes(serialize_message(msg))

    def trajectory_msg() -> bytes:
        msg = JointTrajectory(joint_names=joints)
        points = []
        for k in range(n_samples):
            ns = k * 1_000_000
            points.append(
                JointTrajectoryPoint(
                    positions=ref[:, k].tolist(),
                    effort=tau[:, k].tolist(),
                    time_from_start=Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                )
            )
        msg.points = points
        return bytes(serialize_message(msg))

    def read_array(raw: bytes) -> Any:
        return np.asarray(deserialize_message(raw, Float64MultiArray).data).reshape(2, n_joints, -1)

    def read_trajectory(raw: bytes) -> Any:
        msg = deserialize_message(raw, JointTrajectory)
        return np.array([[p.positions, p.effort] for p in msg.points])

    a, t = array_msg(), trajectory_msg()
    return {
        "float64_multiarray": {
            "bytes": len(a),
            "publish_us": median_us(array_msg, repeats),
            "take_us": median_us(lambda: read_array(a), repeats),
        },
        "joint_trajectory": {
            "bytes": len(t),
            "publish_us": median_us(trajectory_msg, repeats),
            "take_us": median_us(lambda: read_trajectory(t), repeats),
        },
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("bench/messages.json"))
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    repeats = 2000 if args.quick else 20000
    result = {
        "command": {n: command_figures(n, repeats) for n in (1, 6)},
        "next_trial": {n: next_trial_figures(n, 4300, 5 if args.quick else 20) for n in (1, 6)},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    for what, by_joints in result.items():
        for n, types in by_joints.items():
            for name, f in types.items():
                cells = ", ".join(f"{k} {v:.1f}" for k, v in f.items())
                print(f"{what:10s} {n} joint(s) {name:20s} {cells}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
