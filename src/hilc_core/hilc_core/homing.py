"""Bringing a joint that cannot be reset to the start of a trial: the planned move and the
settling test.

A simulator starts every trial at rest where the trajectory starts. A robot stays where the
last trial (or a person) left it, so before each trial the controller moves it there:

* :func:`homing_reference`: a smooth planned move of the motor reference from where the
  joint is held to the trial's start (the fourth-order profile of the trajectory planner,
  :func:`hilc_core.trajectory.plan_move`, under the homing's own bounds, given on the load
  side as the trajectory's are), tracked by the feedback C;
* :class:`SettleWindow`: the trial may start once the motor and load angles have stayed
  within a tolerance of the start state for a hold time; the RMS over that hold is what
  the start state was reached with.

Both are pure: the controller node steps a :class:`SettleWindow` once per drive sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import param
from .trajectory import Limits, compose, plan_move
from .types import FloatArray


@dataclass(frozen=True)
class HomingParams:
    """How the controller brings a robot to the start of a trial (``controller.homing``).

    The bounds are on the load side [rad, s], as the trajectory's; the motor reference
    moves ``gear_ratio`` times as far.
    """

    max_velocity: float = param(0.2, "homing move: velocity bound, load side [rad/s]", lo=1e-9)
    max_acceleration: float = param(
        2.0, "homing move: acceleration bound, load side [rad/s^2]", lo=1e-9
    )
    max_jerk: float = param(50.0, "homing move: jerk bound, load side [rad/s^3]", lo=1e-9)
    max_snap: float = param(1000.0, "homing move: snap bound, load side [rad/s^4]", lo=1e-9)
    motor_tolerance: float = param(
        1e-3,
        "settled: |motor angle - start| at most this for the whole hold [rad] (one motor "
        "encoder count or more: readings are whole counts)",
        lo=0.0,
    )
    load_tolerance: float = param(
        1e-4,
        "settled: |load angle - start| at most this for the whole hold [rad] (one load "
        "encoder count or more)",
        lo=0.0,
    )
    hold_time: float = param(0.2, "settled: for this long without a break [s]", lo=0.0)
    timeout: float = param(
        20.0,
        "from the request of a trial: the move plus settling must be done within this, else "
        "the trial fails with one line saying what was not settled [s]",
        lo=0.01,
    )

    def limits(self) -> Limits:
        """The move's bounds as the planner takes them."""
        return Limits(self.max_velocity, self.max_acceleration, self.max_jerk, self.max_snap)


def homing_reference(
    start: FloatArray,
    target: FloatArray,
    gear_ratio: FloatArray,
    limits: Limits,
    dt: float,
) -> FloatArray:
    """The motor reference of a homing move, sampled at ``dt``, ``(n_joints, n)`` [rad].

    Each joint moves from ``start`` to ``target`` along the planner's fourth-order profile
    of the load-side distance ``(target - start) / gear_ratio`` under ``limits``; a joint
    that arrives before the slowest one rests at its target. The first sample is
    ``start``, the last ``target`` exactly (at least one sample of each).

    Parameters
    ----------
    start, target
        Motor angles per joint [rad], shape ``(n_joints,)``.
    gear_ratio
        N per joint [-] (the bounds are on the load side).
    limits
        Velocity, acceleration, jerk and snap bounds, load side.
    dt
        Sample time [s].
    """
    start = np.asarray(start, dtype=float)
    target = np.asarray(target, dtype=float)
    gear = np.asarray(gear_ratio, dtype=float)
    distances = (target - start) / gear
    moves = [plan_move(float(x), limits, dt) for x in distances]
    lengths = [round(m.duration / dt) for m in moves]
    n = max(lengths) + 2  # the first sample at start, the last at rest on the target
    out = np.empty((start.size, n))
    for j, (move, length) in enumerate(zip(moves, lengths, strict=True)):
        if length == 0:
            out[j] = target[j]
            out[j, 0] = start[j]
            continue
        position = compose([move], [0], n, dt).position
        out[j] = start[j] + gear[j] * position
        out[j, -1] = target[j]  # exact: the profile's sum of segments is exact to roundoff
    return out


class SettleWindow:
    """Whether the joint has stayed at the start state for the hold time, sample by sample.

    Parameters
    ----------
    motor_target, load_target
        The start state [rad], shape ``(n_joints,)``.
    motor_tolerance, load_tolerance
        The largest deviation allowed during the hold [rad].
    hold_samples
        Consecutive samples within the tolerance that make the joint settled.

    Attributes
    ----------
    count
        Consecutive samples within the tolerance so far.
    worst_motor, worst_load
        The largest deviation seen at the last sample [rad] (for the failure message).
    """

    __slots__ = (
        "_load_sq",
        "_motor_sq",
        "count",
        "hold_samples",
        "load_target",
        "load_tolerance",
        "motor_target",
        "motor_tolerance",
        "worst_load",
        "worst_motor",
    )

    def __init__(
        self,
        motor_target: FloatArray,
        load_target: FloatArray,
        motor_tolerance: float,
        load_tolerance: float,
        hold_samples: int,
    ) -> None:
        self.motor_target = np.array(motor_target, dtype=float)
        self.load_target = np.array(load_target, dtype=float)
        self.motor_tolerance = float(motor_tolerance)
        self.load_tolerance = float(load_tolerance)
        self.hold_samples = max(1, int(hold_samples))
        self.count = 0
        self._motor_sq = 0.0
        self._load_sq = 0.0
        self.worst_motor = math.inf
        self.worst_load = math.inf

    def update(self, motor: FloatArray, load: FloatArray) -> bool:
        """Take one sample's angles [rad]; True once settled (and from then on, while
        they stay within the tolerance)."""
        dm = float(np.max(np.abs(motor - self.motor_target)))
        dl = float(np.max(np.abs(load - self.load_target)))
        self.worst_motor, self.worst_load = dm, dl
        if dm > self.motor_tolerance or dl > self.load_tolerance:
            self.count = 0
            self._motor_sq = self._load_sq = 0.0
            return False
        self.count += 1
        self._motor_sq += float(np.sum((motor - self.motor_target) ** 2)) / motor.size
        self._load_sq += float(np.sum((load - self.load_target) ** 2)) / load.size
        return self.count >= self.hold_samples

    @property
    def rms(self) -> tuple[float, float]:
        """RMS deviation of the motor and the load angle over the current hold [rad]."""
        if self.count == 0:
            return math.nan, math.nan
        return math.sqrt(self._motor_sq / self.count), math.sqrt(self._load_sq / self.count)


__all__ = ["HomingParams", "SettleWindow", "homing_reference"]
