"""Offline trials without ROS: the 1 kHz loop of the controller node, run in-process.

:func:`run_trial` closes the loop ``u = C(qmd_bar - q_m) + tau_ff`` (Fig. 1) around any
:class:`Plant`, sample by sample, with the same :class:`~hilc_core.controller.
FeedbackController` the node uses. :func:`run_setting` runs an initial trial and K
learning iterations of one ILC setting and returns per-iteration metrics.

The nonlinear simulator ``joint_sim.plant.JointSimulator`` is a :class:`Plant`;
:class:`LinearPlant` is the nominal linear model itself (for tests against theory).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import control as ct
import numpy as np

from .controller import Controller, make_controller
from .ilc import (
    Feedforward,
    Learner,
    LearnerState,
    TrialData,
    feedforward,
    initial_state,
    update,
)
from .metrics import TrialMetrics, trial_metrics
from .models import state_space
from .params import FeedbackParams, ModelParams
from .types import FloatArray, IntArray


class Reading(Protocol):
    """What a plant reports at one sample (attributes, shape ``(n_joints,)``)."""

    @property
    def motor(self) -> FloatArray:
        """Measured motor angle [rad]."""
        ...

    @property
    def load(self) -> FloatArray:
        """Measured load angle [rad]."""
        ...

    @property
    def true_load(self) -> FloatArray:
        """True load angle [rad] (simulation only; never used for control)."""
        ...


class Plant(Protocol):
    """A sampled plant: ``reset`` gives the readings at t_0, ``step(u_k)`` those at t_k+1."""

    def reset(self, seed: int | None = None) -> Reading:
        """Back to the initial state; readings at t_0."""
        ...

    def step(self, torque: FloatArray) -> Reading:
        """Apply ``torque`` [N m] over one sample (ZOH); readings at the next sample."""
        ...


@dataclass(frozen=True)
class LinearReading:
    """Readings of :class:`LinearPlant` (exact, unquantized)."""

    motor: FloatArray
    load: FloatArray
    true_load: FloatArray


class LinearPlant:
    """The linear model of eqs. 34-40, exactly discretized (ZOH), for n joints.

    Optional repeatable disturbances (the d of eqs. 3-4, held over each sample) make the
    error that a linear plant equal to the nominal model would otherwise not have.

    Parameters
    ----------
    params
        Plant parameters (per joint).
    dt
        Sample time [s].
    motor_disturbance, load_disturbance
        Torques added at the motor (to u) and at the load (d2) [N m], shape
        ``(n_joints, n_samples)``; zero after their last sample.
    """

    def __init__(
        self,
        params: ModelParams,
        dt: float,
        motor_disturbance: FloatArray | None = None,
        load_disturbance: FloatArray | None = None,
    ) -> None:
        mats = []
        for j in range(params.n_joints):
            sysd = ct.c2d(state_space(params, j), dt, method="zoh")
            mats.append((np.asarray(sysd.A), np.asarray(sysd.B)))
        self._a = np.stack([m[0] for m in mats])
        self._b = np.stack([m[1] for m in mats])
        self._d = [motor_disturbance, load_disturbance]
        self._x = np.zeros((params.n_joints, 4))
        self._k = 0

    def _reading(self) -> LinearReading:
        return LinearReading(self._x[:, 0].copy(), self._x[:, 2].copy(), self._x[:, 2].copy())

    def _disturbance(self, i: int) -> FloatArray:
        d = self._d[i]
        if d is None or self._k >= d.shape[1]:
            return np.zeros(self._x.shape[0])
        return np.asarray(d[:, self._k], dtype=float)

    def reset(self, seed: int | None = None) -> LinearReading:
        """At rest at zero (``seed`` is ignored: the model has no noise)."""
        self._x = np.zeros_like(self._x)
        self._k = 0
        return self._reading()

    def step(self, torque: FloatArray) -> LinearReading:
        """One ZOH sample."""
        inputs = np.stack(
            [np.asarray(torque, dtype=float) + self._disturbance(0), self._disturbance(1)], axis=1
        )
        self._x = np.einsum("jab,jb->ja", self._a, self._x) + np.einsum(
            "jab,jb->ja", self._b, inputs
        )
        self._k += 1
        return self._reading()


class SaturationWarning(UserWarning):
    """The torque limit clipped commands (issued once per run; the counts are in the
    records and the metrics)."""


@dataclass(frozen=True)
class TrialRecord:
    """One closed-loop trial.

    Attributes
    ----------
    data
        What the learner sees (measured angles, commanded torque).
    true_load
        True load angle [rad] (simulation only), ``(n_joints, n_samples)``.
    feedforward
        The arrays the trial ran with.
    torque_limited
        Samples per joint where the limit clipped the command, shape ``(n_joints,)``.
    """

    data: TrialData
    true_load: FloatArray
    feedforward: Feedforward
    torque_limited: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


def run_trial(
    plant: Plant,
    controller: Controller,
    ff: Feedforward,
    seed: int | None = None,
    command_delay: int = 0,
) -> TrialRecord:
    """One trial: ``u_k = limit(C(qmd_bar_k - q_m,k) + tau_ff_{k+d})`` for every sample.

    With ``command_delay = 0`` the reading at t_k is used for the torque over
    ``[t_k, t_k+1)``: one sample of computation delay is not modelled, as in the lockstep
    node graph, which answers each sample with the torque for the same stamp. A drive
    (``command_delay = d``, ros2_control's 1) applies the command answering sample k from
    sample k + d on: the plant gets ``u_{k-d}`` over ``[t_k, t_k+1)`` (zero before the
    first command), and the controller takes the feedforward ``d`` samples ahead
    (``tau_ff`` past the trial's end: its last value), so that it reaches the plant at its
    own sample, as the controller node does. The record's torque is the applied one, as
    a drive reports it. ``controller`` is any :class:`~hilc_core.controller.Controller`:
    the cascade :class:`~hilc_core.controller.FeedbackController` or an
    :class:`~hilc_core.controller.LTIController`.
    """
    if command_delay < 0:
        raise ValueError(f"command_delay: expected samples >= 0, got {command_delay}")
    n_joints, n = ff.motor_reference.shape
    motor = np.empty((n_joints, n))
    load = np.empty((n_joints, n))
    true_load = np.empty((n_joints, n))
    torque = np.empty((n_joints, n))
    # the commands on their way to the plant, oldest first
    queue = [np.zeros(n_joints) for _ in range(command_delay)]
    controller.reset()
    reading = plant.reset(seed)
    for k in range(n):
        motor[:, k] = reading.motor
        load[:, k] = reading.load
        true_load[:, k] = reading.true_load
        u = controller.limit_torque(
            controller.step(ff.motor_reference[:, k] - reading.motor)
            + ff.torque[:, min(k + command_delay, n - 1)]
        )
        if command_delay:
            queue.append(u)
            u = queue.pop(0)
        torque[:, k] = u
        reading = plant.step(u)
    # clipped samples sit exactly at the limit (an unclipped one there has measure zero)
    limited = np.sum(np.abs(torque) >= controller.limit[:, None], axis=1)
    return TrialRecord(TrialData(ff.trial_id, motor, load, torque), true_load, ff, limited)


@dataclass(frozen=True)
class RunResult:
    """An initial run plus K iterations of one setting."""

    metrics: tuple[TrialMetrics, ...]
    records: tuple[TrialRecord, ...]
    final_state: LearnerState


def run_setting(
    plant: Plant,
    learner: Learner,
    feedback: FeedbackParams | Controller,
    n_iterations: int,
    seed: int | None = None,
    keep_records: bool = False,
    progress: Callable[[TrialMetrics], None] | None = None,
    command_delay: int = 0,
) -> RunResult:
    """Trial 0 (no learning) and ``n_iterations`` learning iterations.

    Parameters
    ----------
    plant
        The plant (reset before each trial with ``seed``).
    learner
        The learner of the setting.
    feedback
        The feedback controller (any :class:`~hilc_core.controller.Controller`), or its
        configuration (:func:`~hilc_core.controller.make_controller`).
    n_iterations
        Learning iterations after the initial run.
    seed
        Plant seed, the same for every trial (repeatable disturbances).
    keep_records
        Keep every trial's arrays in the result (memory: 4 arrays per trial).
    progress
        Called with each trial's metrics as soon as they are known.
    command_delay
        The command path's delay [samples] (:func:`run_trial`); the learner must be made
        for it (``CommonParams.loop_delay``).
    """
    controller = (
        make_controller(feedback, learner.dt, learner.n_joints)
        if isinstance(feedback, FeedbackParams)
        else feedback
    )
    state = initial_state(learner)
    ff = feedforward(learner, state)
    all_metrics: list[TrialMetrics] = []
    records: list[TrialRecord] = []
    warned = False
    for _ in range(n_iterations + 1):
        record = run_trial(plant, controller, ff, seed, command_delay)
        ff, state, diagnostics = update(record.data, state, learner)
        limited = int(np.sum(record.torque_limited))
        if limited and not warned:
            warned = True
            warnings.warn(
                f"trial {record.data.trial_id}: the torque limit {controller.limit.tolist()} "
                f"N m clipped {record.torque_limited.tolist()} sample(s) per joint; the "
                "learner learns from the applied (clipped) torque, but a saturated plant "
                "is not the linear one the models describe (counts in the metrics: "
                "torque_limited)",
                SaturationWarning,
                stacklevel=2,
            )
        counts = {"torque_limited": limited} if limited else None
        m = trial_metrics(diagnostics, learner, record.true_load, counts=counts)
        all_metrics.append(m)
        if keep_records:
            records.append(record)
        if progress is not None:
            progress(m)
    return RunResult(tuple(all_metrics), tuple(records), state)


__all__ = [
    "LinearPlant",
    "LinearReading",
    "Plant",
    "Reading",
    "RunResult",
    "SaturationWarning",
    "TrialRecord",
    "run_setting",
    "run_trial",
]
