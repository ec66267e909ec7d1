"""The motor-side feedback controller C of Fig. 1: a P position loop around a PI velocity loop.

``C(s) = (kv + ki/s)(s + kp) = kv s + (kv kp + ki) + ki kp / s``, acting on the motor
position error ``e = qmd_bar - qm``. Discretized by Euler as in the original: the
derivative ``s -> (1 - z^-1)/T`` (backward difference), the integral ``1/s -> T/(1 - z^-1)``
(backward Euler) or ``T z^-1/(1 - z^-1)`` (forward Euler), so

``C(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 - z^-1)``.

One implementation serves the 1 kHz node (:meth:`FeedbackController.step`, sample by
sample, explicit state) and offline trials (the same :meth:`step` in a loop, or
:meth:`transfer_function` for frequency-domain analysis).

Any other controller (an identified or a filtered PID, a lead-lag, ...) is a
:class:`LTIController`: any discrete (or continuous, discretized) python-control LTI
object per joint, stepped as a state-space recursion. Both satisfy :class:`Controller`,
what the node and the runner step; :func:`make_controller` builds the one a
configuration describes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import control as ct
import numpy as np
from numpy.typing import NDArray

from .config import ConfigError
from .models import require_siso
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


class Controller(Protocol):
    """What the controller node and the offline runner step: any discrete C(z) per joint.

    :class:`FeedbackController` (the paper's cascade) and :class:`LTIController` (any
    discrete LTI system) both satisfy it.
    """

    dt: float
    limit: FloatArray

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        ...

    def reset(self) -> None:
        """Zero state: the joint at rest with no error (start of a trial)."""
        ...

    def step(self, error: NDArray[np.float64]) -> FloatArray:
        """One sample: motor position error [rad] -> feedback torque [N m] (unlimited)."""
        ...

    def limit_torque(self, torque: NDArray[np.float64]) -> FloatArray:
        """Clip a total torque command to ``+-limit`` [N m]."""
        ...

    def transfer_function(self, joint: int = 0) -> ct.TransferFunction:
        """C(z) of one joint as a python-control discrete transfer function."""
        ...


def _discrete(sys: ct.LTI, dt: float, method: str, what: str) -> ct.StateSpace:
    """A SISO controller as a discrete state-space system at ``dt``."""
    require_siso(sys, what, "motor position error -> torque")
    if isinstance(sys, ct.TransferFunction):
        num = np.trim_zeros(np.asarray(sys.num_list[0][0], dtype=float), "f")
        den = np.trim_zeros(np.asarray(sys.den_list[0][0], dtype=float), "f")
        if len(num) > len(den):
            raise ConfigError(
                f"{what}: expected a proper controller (numerator degree <= denominator "
                f"degree), got degrees {len(num) - 1} and {len(den) - 1}"
            )
    if sys.isctime():
        sys = ct.c2d(sys, dt, method=method)
    elif sys.dt is not True and not math.isclose(float(sys.dt), dt, rel_tol=1e-9):
        raise ConfigError(
            f"{what}: expected a discrete controller with the sample time dt = {dt:g} s (or "
            f"a continuous one, discretized by {method}), got dt = {sys.dt!r}"
        )
    ss = ct.ss(sys)
    if not np.isfinite(np.concatenate([np.ravel(ss.A), np.ravel(ss.B), np.ravel(ss.C)])).all():
        raise ConfigError(f"{what}: expected finite state-space matrices")
    return ss


class LTIController:
    """Any discrete LTI controller C(z) per joint, stepped as a state-space recursion.

    ``x_{k+1} = A x_k + B e_k``, ``u_k = C x_k + D e_k`` with ``e = qmd_bar - q_m`` [rad]
    and ``u`` the feedback torque [N m]. The joints' realizations are stacked, padded with
    zero states to the largest order, so that one batched product steps them all; every
    buffer is allocated here, none per sample (:meth:`step` is the 1 kHz hot path of the
    controller node).

    Parameters
    ----------
    systems
        One python-control LTI object per joint (or one for every joint): discrete at
        ``dt``, or continuous and discretized by ``method``.
    dt
        Sample time [s].
    limit
        Output limit per joint (or one for all) [N m]; default none (infinite).
    method
        ``control.c2d`` method for continuous systems (default ``"tustin"``, which keeps
        a stable controller stable and its integrators at ``z = 1``).
    n_joints
        Number of joints when one system serves them all (default: ``len(systems)``).

    Raises
    ------
    ConfigError
        If a system is not SISO, not proper, discrete with another sample time, or the
        numbers of systems, limits and joints disagree.
    """

    def __init__(
        self,
        systems: ct.LTI | Sequence[ct.LTI],
        dt: float,
        limit: float | Sequence[float] | None = None,
        method: str = "tustin",
        n_joints: int | None = None,
    ) -> None:
        given = [systems] if isinstance(systems, ct.LTI) else list(systems)
        n = len(given) if n_joints is None else n_joints
        if len(given) == 1 and n > 1:
            given = given * n
        if len(given) != n or n < 1:
            raise ConfigError(
                f"controller: expected one system per joint ({n}) or one for all, got {len(given)}"
            )
        self.dt = float(dt)
        realized = [_discrete(s, dt, method, f"controller[{j}]") for j, s in enumerate(given)]
        order = max(int(r.nstates) for r in realized)
        # One matrix per joint, [x_{k+1}; u_k] = [[A, B], [C, D]] [x_k; e_k], padded with zero
        # states: a step is one batched matmul into a buffer allocated here (the 1 kHz
        # path allocates no array).
        self._m = np.zeros((n, order + 1, order + 1))
        for j, r in enumerate(realized):
            k = int(r.nstates)
            self._m[j, :k, :k] = r.A
            self._m[j, :k, order] = np.ravel(r.B)
            self._m[j, order, :k] = np.ravel(r.C)
            self._m[j, order, order] = float(np.ravel(r.D)[0])
        self._tf = [ct.tf(r) for r in realized]
        limits = np.broadcast_to(
            np.asarray(np.inf if limit is None else limit, dtype=float), (n,)
        ).copy()
        if np.any(np.isnan(limits)) or np.any(limits < 0.0):
            raise ConfigError(f"controller limit: expected values >= 0 [N m], got {limits}")
        self.limit: FloatArray = limits
        self._z = np.zeros((n, order + 1, 1))  # [x_k; e_k]
        self._w = np.zeros((n, order + 1, 1))  # [x_{k+1}; u_k]
        # views made once
        self._z_e = self._z[:, order, 0]
        self._z_x = self._z[:, :order, :]
        self._w_x = self._w[:, :order, :]
        self._u = self._w[:, order, 0]

    @classmethod
    def from_params(cls, params: FeedbackParams, dt: float, n_joints: int) -> LTIController:
        """The ``feedback`` configuration's ``num``/``den`` (form ``lti``), one C for all joints."""
        if len(params.num) == 0 or len(params.den) == 0:
            raise ConfigError(
                "feedback.num, feedback.den: expected the coefficients of C (form lti), "
                f"got num {list(params.num)} and den {list(params.den)}"
            )
        sys = ct.tf(list(params.num), list(params.den), 0 if params.continuous else dt)
        return cls(sys, dt, params.torque_limit, params.method, n_joints)

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return int(self._m.shape[0])

    @property
    def order(self) -> int:
        """States per joint (the largest joint's)."""
        return int(self._m.shape[1]) - 1

    def reset(self) -> None:
        """Zero state: the joint at rest with no error (start of a trial)."""
        self._z.fill(0.0)

    def step(self, error: NDArray[np.float64]) -> FloatArray:
        """One sample: motor position error [rad] -> feedback torque [N m] (unlimited).

        The returned array is reused by the next call: copy it to keep it.
        """
        np.copyto(self._z_e, error)
        np.matmul(self._m, self._z, out=self._w)
        np.copyto(self._z_x, self._w_x)
        return self._u

    def limit_torque(self, torque: NDArray[np.float64]) -> FloatArray:
        """Clip a total torque command to ``+-limit`` [N m]."""
        return np.clip(torque, -self.limit, self.limit)

    def transfer_function(self, joint: int = 0) -> ct.TransferFunction:
        """C(z) of one joint as a python-control discrete transfer function."""
        return self._tf[joint]


def delayed(c_tf: ct.TransferFunction, delay: int) -> ct.TransferFunction:
    """``C(z) z^-delay``: the controller as the plant's input sees it through a command path
    of ``delay`` samples (a ros2_control drive applies the command answering sample k from
    sample k + 1: ``delay = 1``).

    The loop of Fig. 1 then closes through ``C z^-d Pmu``; the sensitivity the learner's
    model-following error and Theorem 1 use is ``1 / (1 + C z^-d Pmu)`` (the feedforward
    is advanced by ``d`` samples so that it reaches the plant at its own sample, see
    :func:`hilc_core.runner.run_trial`).
    """
    if delay < 0:
        raise ValueError(f"delay: expected samples >= 0, got {delay}")
    if delay == 0:
        return c_tf
    return c_tf * ct.tf([1.0], [1.0] + [0.0] * delay, c_tf.dt)


def make_controller(params: FeedbackParams, dt: float, n_joints: int | None = None) -> Controller:
    """The controller the ``feedback`` configuration describes, for the node and offline.

    ``form: cascade`` (the default): the paper's ``(kv + ki/s)(s + kp)`` by Euler
    (:class:`FeedbackController`); ``form: lti``: the transfer function ``num/den``
    (:class:`LTIController`), the same for every joint.
    """
    n = len(params.torque_limit) if n_joints is None else n_joints
    if params.form == "lti":
        return LTIController.from_params(params, dt, n)
    return FeedbackController.from_params(params, dt)


__all__ = [
    "Controller",
    "FeedbackController",
    "LTIController",
    "coefficients",
    "continuous_transfer_function",
    "delayed",
    "make_controller",
]
