"""trajectory_msgs/JointTrajectory -> the desired trajectory array hilc_core takes.

Cubic Hermite interpolation is exact for a cubic polynomial given with its velocities, and
a C2 spline through its positions (not-a-knot) too: both must reproduce the polynomial at
every sample, for the configuration's joints in its order, whatever the message's order.
"""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from hilc_ros.protocol import MessageError, desired_from_joint_trajectory
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

DT = 0.001
CUBICS = {"a": np.poly1d([0.4, -0.3, 0.0, 0.1]), "b": np.poly1d([-0.2, 0.5, 0.2, -0.1])}


def _message(times: list[float], velocities: bool, order: tuple[str, ...]) -> JointTrajectory:
    msg = JointTrajectory()
    msg.joint_names = [*order, "gripper"]
    for t in times:
        p = JointTrajectoryPoint()
        p.positions = [float(CUBICS[j](t)) for j in order] + [0.0]
        if velocities:
            p.velocities = [float(CUBICS[j].deriv()(t)) for j in order] + [0.0]
        p.time_from_start = Duration(sec=int(t), nanosec=round((t - int(t)) * 1e9))
        msg.points.append(p)
    return msg


@pytest.mark.parametrize("velocities", [True, False])
def test_cubic_waypoints_resample_exactly(velocities: bool) -> None:
    times = [0.0, 0.25, 0.6, 1.1, 1.5]
    msg = _message(times, velocities, ("b", "a"))
    q = desired_from_joint_trajectory(msg, ["a", "b"], DT)
    grid = np.arange(q.shape[1]) * DT
    assert q.shape == (2, 1501)
    np.testing.assert_allclose(q[0], CUBICS["a"](grid), atol=1e-9)
    np.testing.assert_allclose(q[1], CUBICS["b"](grid), atol=1e-9)


def test_a_late_first_point_is_held_from_zero() -> None:
    msg = _message([0.2, 0.7, 1.0], True, ("a",))
    q = desired_from_joint_trajectory(msg, ["a"], DT)
    assert q.shape == (1, 1001)
    assert q[0, 0] == pytest.approx(CUBICS["a"](0.2), abs=1e-15)
    assert q[0, 1000] == pytest.approx(CUBICS["a"](1.0), abs=1e-9)


def test_bad_messages_are_refused_with_reasons() -> None:
    with pytest.raises(MessageError, match="missing"):
        desired_from_joint_trajectory(_message([0.0, 1.0], True, ("a",)), ["a", "b"], DT)
    short = _message([0.0, 1.0], False, ("a",))
    short.points[1].positions = [0.0]
    with pytest.raises(MessageError, match="point 1: expected 2 positions"):
        desired_from_joint_trajectory(short, ["a"], DT)
    with pytest.raises(MessageError, match="at least 2 points"):
        desired_from_joint_trajectory(_message([0.0], True, ("a",)), ["a"], DT)
    with pytest.raises(MessageError, match="expected a trajectory_msgs"):
        desired_from_joint_trajectory([1.0, 2.0], ["a"], DT)
