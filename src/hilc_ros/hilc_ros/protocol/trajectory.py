"""A desired trajectory from a trajectory_msgs/JointTrajectory, as hilc_core takes it.

hilc_core takes arrays at the sample times; a robot's planners (MoveIt, a teach pendant's
bridge) send waypoints. :func:`desired_from_joint_trajectory` turns the message into the
array :func:`hilc_core.ilc.make_learner` accepts as ``reference``, resampled by
:func:`hilc_core.trajectory.resample`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from hilc_core.trajectory import resample
from hilc_core.types import FloatArray
from trajectory_msgs.msg import JointTrajectory

from .errors import MessageError


def _seconds(duration: Any) -> float:
    return float(duration.sec) + 1e-9 * float(duration.nanosec)


def desired_from_joint_trajectory(msg: Any, joint_names: Sequence[str], dt: float) -> FloatArray:
    """The desired load angles of ``joint_names`` [rad], ``(n_joints, n)`` at ``t_k = k dt``.

    Waypoint times are the points' ``time_from_start``; the trial's ``t = 0`` is
    ``time_from_start = 0``, and a first point later than that is held from 0 (the joint
    rests at it until then). The positions are interpolated by a cubic Hermite spline
    through the points' velocities when every point has them, else by a C2 cubic spline;
    the trajectory ends at the last point. The message's joints may come in any order
    and include others.

    Parameters
    ----------
    msg
        A ``trajectory_msgs/msg/JointTrajectory``.
    joint_names
        The joints of the hilc configuration, in its order.
    dt
        Sample time [s].

    Raises
    ------
    MessageError
        If the message is no JointTrajectory, a joint is missing from it, a point has the
        wrong number of positions, or there are fewer than two points.
    """
    if not isinstance(msg, JointTrajectory):
        raise MessageError(
            f"JointTrajectory: expected a trajectory_msgs/msg/JointTrajectory, got "
            f"{type(msg).__name__}"
        )
    names = list(msg.joint_names)
    missing = [j for j in joint_names if j not in names]
    if missing:
        raise MessageError(
            f"JointTrajectory: expected the joints {list(joint_names)}, got {names} "
            f"(missing {missing})"
        )
    points = list(msg.points)
    if len(points) < 2:
        raise MessageError(f"JointTrajectory: expected at least 2 points, got {len(points)}")
    for i, p in enumerate(points):
        if len(p.positions) != len(names):
            raise MessageError(
                f"JointTrajectory point {i}: expected {len(names)} positions, one per joint "
                f"name, got {len(p.positions)}"
            )
    index = [names.index(j) for j in joint_names]
    times = np.array([_seconds(p.time_from_start) for p in points])
    positions = np.array([[p.positions[i] for i in index] for p in points]).T
    with_velocities = all(len(p.velocities) == len(names) for p in points)
    velocities = (
        np.array([[p.velocities[i] for i in index] for p in points]).T if with_velocities else None
    )
    if times[0] > 0.0:
        times = np.concatenate([[0.0], times])
        positions = np.concatenate([positions[:, :1], positions], axis=1)
        if velocities is not None:
            velocities = np.concatenate([np.zeros((len(index), 1)), velocities], axis=1)
    return resample(times, positions, dt, velocities)


__all__ = ["desired_from_joint_trajectory"]
