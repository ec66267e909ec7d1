"""The motor-side feedback controller C of Fig. 1: a P position loop around a PI velocity loop.

``C(s) = (kv + ki/s)(s + kp) = kv s + (kv kp + ki) + ki kp / s``, acting on the motor
position error ``e = qmd_bar - qm``. Discretized by Euler as in the original: the
derivative ``s -> (1 - z^-1)/T`` (backward difference), the integral ``1/s -> T/(1 - z^-1)``
(backward Euler) or ``T z^-1/(1 - z^-1)`` (forward Euler), so

``C(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 - z^-1)``.

One implementation serves the 1 kHz node (:meth:`FeedbackController.step`, sample by
sample, explicit state) and offline trials (the same :meth:`step` in a loop, or
:meth:`transfer_function` for frequency-domain analysis).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control as ct
import numpy as np
from numpy.typing import NDArray

from .params import FeedbackParams
from .types import FloatArray


def coefficients(params: FeedbackParams, dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Numerator coefficients ``b0, b1, b2`` of C(z) per joint (denominator ``1 - z^-1``).

    Returns
    -------
    tuple of ndarray
        Each of shape ``(n_joints,)``, units N m/rad.
    """
    kp = np.asarray(params.kp, dtype=float)
    kv = np.asarray(params.kv, dtype=float)
    ki = np.asarray(params.ki, dtype=float)
    d = kv / dt  # derivative kv (1 - z^-1)/T, times the common (1 - z^-1)
    p = kv * kp + ki  # proportional
    i = ki * kp * dt  # integral gain ki kp T
    # C(z) (1 - z^-1) = d (1 - z^-1)^2 + p (1 - z^-1) + i (1 or z^-1)
    if params.integrator == "backward_euler":
        b0 = d + p + i
        b1 = -2.0 * d - p
    else:
        b0 = d + p
        b1 = -2.0 * d - p + i
    b2 = d
    return b0, b1, b2


@dataclass
class FeedbackController:
    """C(z) for n joints with explicit state, and a torque limit.

    :meth:`step` runs the linear law; :meth:`limit_torque` clips the *total* command
    (feedback plus feedforward) to the limit. The limit does not feed back into the state
    (no anti-windup): this experiment's torques stay well inside it, and the nodes count
    the samples where it acts.

    Attributes
    ----------
    b0, b1, b2
        Numerator of C(z), shape ``(n_joints,)``.
    limit
        Output limit [N m], shape ``(n_joints,)``.
    """

    b0: FloatArray
    b1: FloatArray
    b2: FloatArray
    limit: FloatArray
    dt: float
    _u1: FloatArray = field(init=False, repr=False)
    _e1: FloatArray = field(init=False, repr=False)
    _e2: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.reset()

    @classmethod
    def from_params(cls, params: FeedbackParams, dt: float) -> FeedbackController:
        """Build from the ``feedback`` configuration."""
        b0, b1, b2 = coefficients(params, dt)
        return cls(b0, b1, b2, np.asarray(params.torque_limit, dtype=float), dt)

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return int(self.b0.shape[0])

    def reset(self) -> None:
        """Zero state: the joint at rest with no error (start of a trial)."""
        n = self.b0.shape[0]
        self._u1 = np.zeros(n)
        self._e1 = np.zeros(n)
        self._e2 = np.zeros(n)

    def step(self, error: NDArray[np.float64]) -> FloatArray:
        """One sample: motor position error [rad] -> feedback torque [N m] (unlimited).

        The linear law ``u_k = u_{k-1} + b0 e_k + b1 e_{k-1} + b2 e_{k-2}``; see
        :meth:`limit_torque` for the output limit.
        """
        u = self._u1 + self.b0 * error + self.b1 * self._e1 + self.b2 * self._e2
        self._e2 = self._e1
        self._e1 = np.array(error, dtype=float)
        self._u1 = u
        return u

    def limit_torque(self, torque: NDArray[np.float64]) -> FloatArray:
        """Clip a total torque command to ``+-limit`` [N m]."""
        return np.clip(torque, -self.limit, self.limit)

    def transfer_function(self, joint: int = 0) -> ct.TransferFunction:
        """C(z) of one joint as a python-control discrete transfer function."""
        return ct.tf([self.b0[joint], self.b1[joint], self.b2[joint]], [1.0, -1.0, 0.0], self.dt)


def continuous_transfer_function(params: FeedbackParams, joint: int = 0) -> ct.TransferFunction:
    """``C(s) = (kv + ki/s)(s + kp)`` of one joint (for comparison with the discrete one)."""
    kp, kv, ki = params.kp[joint], params.kv[joint], params.ki[joint]
    return ct.tf([kv, kv * kp + ki, ki * kp], [1.0, 0.0])


__all__ = [
    "FeedbackController",
    "coefficients",
    "continuous_transfer_function",
]
