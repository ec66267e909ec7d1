"""Nominal models of the elastic joint (eqs. 34-40) and their ZOH discretization.

The continuous models are built from the physical state ``x = [theta_m, omega_m, theta_l,
omega_l]`` rather than from the transfer-function coefficients of eqs. 34-37, whose
dynamic range (``Jm Jl ~ 4e-3`` beside ``kj ~ 3e4``) makes polynomial arithmetic
ill-conditioned. Discretization is by python-control's ZOH ``c2d``; the discrete model is
kept in zero-pole-gain form because stable inversion (:mod:`hilc_core.inversion`) needs
the zeros, which ZOH sampling adds near and beyond ``z = -1``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Literal

import control as ct
import numpy as np

from .config import ConfigError
from .params import DYNAMIC_PARAMETERS, ModelParams
from .types import ComplexArray, FloatArray

Output = Literal["motor", "load"]
Input = Literal["torque", "load_torque"]


def state_space(params: ModelParams, joint: int = 0) -> ct.StateSpace:
    """Continuous-time model of one joint, eqs. 34-40.

    Parameters
    ----------
    params
        Model parameters; ``joint`` selects the entry.
    joint
        Joint index.

    Returns
    -------
    control.StateSpace
        States ``[theta_m, omega_m, theta_l, omega_l]`` [rad, rad/s]; inputs ``[u, d2]``
        (motor torque, load-side disturbance torque) [N m]; outputs ``[theta_m,
        theta_l]`` [rad]. Its transfer functions are Pmu, Pmd2 (first row) and Plu, Pld2
        (second row) of eqs. 34-37.
    """
    n = params.gear_ratio[joint]
    jm, jl = params.jm[joint], params.jl[joint]
    kj, dj = params.kj[joint], params.dj[joint]
    dm, dl = params.dm[joint], params.dl[joint]
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-kj / (n * n * jm), -(dm + dj / (n * n)) / jm, kj / (n * jm), dj / (n * jm)],
            [0.0, 0.0, 0.0, 1.0],
            [kj / (n * jl), dj / (n * jl), -kj / jl, -(dj + dl) / jl],
        ]
    )
    b = np.array([[0.0, 0.0], [1.0 / jm, 0.0], [0.0, 0.0], [0.0, 1.0 / jl]])
    c = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    return ct.ss(a, b, c, np.zeros((2, 2)))


def transfer_function(
    params: ModelParams, output: Output, input: Input = "torque", joint: int = 0
) -> ct.TransferFunction:
    """One continuous transfer function of eqs. 34-37, from its coefficients.

    ``Pmu``: (motor, torque), eq. 34; ``Plu``: (load, torque), eq. 35; ``Pmd2``: (motor,
    load_torque), eq. 36; ``Pld2``: (load, load_torque), eq. 37. Written directly from the
    paper's formulas so that tests can compare them with :func:`state_space`.
    """
    n = params.gear_ratio[joint]
    jm, jl = params.jm[joint], params.jl[joint]
    kj, dj = params.kj[joint], params.dj[joint]
    dm, dl = params.dm[joint], params.dl[joint]
    jd = jm * (dj + dl) + jl * (dj / n**2 + dm)  # eq. 39
    jk = jm * kj + jl * kj / n**2 + (dj + dl) * dm + dj * dl / n**2  # eq. 40
    den = [jm * jl, jd, jk, kj * (dm + dl / n**2), 0.0]
    numerators = {
        ("motor", "torque"): [jl, dj + dl, kj],  # eq. 34
        ("load", "torque"): [dj / n, kj / n],  # eq. 35
        ("motor", "load_torque"): [dj / n, kj / n],  # eq. 36
        ("load", "load_torque"): [jm, dj / n**2 + dm, kj / n**2],  # eq. 37
    }
    num = numerators[(output, input)]
    return ct.tf(num, den)


def zpk_response(
    zeros: ComplexArray,
    poles: ComplexArray,
    gain: float,
    shift: int,
    dt: float,
    freq_hz: FloatArray,
) -> ComplexArray:
    """``gain z^shift prod(1 - zeros z^-1) / prod(1 - poles z^-1)`` at ``z = exp(j 2 pi f dt)``.

    Evaluated factor by factor: the polynomial form of models with four poles near
    ``z = 1`` loses most digits at low frequency.
    """
    zi = 1.0 / np.exp(2j * np.pi * np.asarray(freq_hz, dtype=float) * dt)
    num = np.prod(1.0 - np.multiply.outer(zi, zeros), axis=-1)
    den = np.prod(1.0 - np.multiply.outer(zi, poles), axis=-1)
    return np.asarray(gain * zi ** (-shift) * num / den, dtype=np.complex128)


@dataclass(frozen=True)
class DiscreteModel:
    """A SISO discrete transfer function in zero-pole-gain form.

    ``P(z) = gain * z^-delay * prod(1 - zeros z^-1) / prod(1 - poles z^-1)``

    Attributes
    ----------
    zeros, poles
        Finite zeros and poles (complex, conjugate pairs).
    gain
        High-frequency gain ``k`` of the ``k prod(z - zeros) / prod(z - poles)`` form.
    delay
        Pole excess (relative degree in z), samples.
    dt
        Sample time [s].
    """

    zeros: ComplexArray
    poles: ComplexArray
    gain: float
    delay: int
    dt: float

    def frequency_response(self, freq_hz: FloatArray) -> ComplexArray:
        """``P(exp(j 2 pi f dt))`` at the given frequencies [Hz]."""
        return zpk_response(self.zeros, self.poles, self.gain, -self.delay, self.dt, freq_hz)

    def tf(self) -> ct.TransferFunction:
        """The same model as a python-control discrete transfer function."""
        num = self.gain * np.real(np.poly(self.zeros)) if len(self.zeros) else [self.gain]
        den = np.real(np.poly(self.poles))
        return ct.tf(num, den, self.dt)


def discretize(sys: ct.StateSpace, dt: float) -> DiscreteModel:
    """ZOH discretization of a SISO continuous system into zero-pole-gain form.

    The gain is matched at one frequency away from every pole and zero, so it is exact up
    to rounding.
    """
    sysd = ct.c2d(sys, dt, method="zoh")
    poles = np.asarray(ct.poles(sysd), dtype=np.complex128)
    zeros = np.asarray(ct.zeros(sysd), dtype=np.complex128)
    # Zeros at infinity are reported as huge values by some solvers: drop them.
    zeros = zeros[np.isfinite(zeros) & (np.abs(zeros) < 1e8)]
    delay = len(poles) - len(zeros)
    unit = DiscreteModel(zeros, poles, 1.0, delay, dt)
    f0 = 0.237 / dt  # any frequency clear of poles and zeros
    value = complex(sysd(np.exp(2j * np.pi * f0 * dt)))
    gain = value / complex(unit.frequency_response(np.array([f0]))[0])
    return DiscreteModel(zeros, poles, float(gain.real), delay, dt)


@dataclass(frozen=True)
class JointModels:
    """The discrete nominal models of one joint.

    Attributes
    ----------
    pmu, plu
        ZOH models of Pmu (torque -> motor angle) and Plu (torque -> load angle).
    """

    pmu: DiscreteModel
    plu: DiscreteModel


def joint_models(params: ModelParams, dt: float, joint: int = 0) -> JointModels:
    """ZOH-discretized Pmu and Plu (eqs. 34-35) of one joint."""
    sys = state_space(params, joint)
    return JointModels(
        pmu=discretize(sys[0, 0], dt),
        plu=discretize(sys[1, 0], dt),
    )


def perturbed(params: ModelParams, magnitude: float, direction: dict[str, float]) -> ModelParams:
    """A model ``magnitude`` off the given one in ``direction``, parameter by parameter.

    Parameters
    ----------
    params
        The reference (true) parameters.
    magnitude
        Relative error, e.g. 0.15 for 15 %.
    direction
        Parameter name -> sign or weight in [-1, 1]; each named parameter is multiplied by
        ``1 + weight * magnitude``. Unnamed parameters are unchanged.

    Raises
    ------
    ConfigError
        For an unknown parameter name, a weight outside [-1, 1], or a factor <= 0.
    """
    factors = {}
    for name, weight in direction.items():
        if name not in DYNAMIC_PARAMETERS:
            raise ConfigError(
                f"model error direction: expected parameters among "
                f"{', '.join(DYNAMIC_PARAMETERS)}, got {name!r}"
            )
        if not -1.0 <= weight <= 1.0:
            raise ConfigError(
                f"model error direction.{name}: expected a weight in [-1, 1], got {weight!r}"
            )
        factor = 1.0 + weight * magnitude
        if factor <= 0.0:
            raise ConfigError(
                f"model error {name}: factor 1 + {weight} * {magnitude} = {factor} must be > 0"
            )
        factors[name] = factor
    return params.scaled(factors)


def sign_corners(names: tuple[str, ...] = DYNAMIC_PARAMETERS) -> list[dict[str, float]]:
    """Every sign combination over ``names`` (the corners of the uncertainty box)."""
    return [
        dict(zip(names, signs, strict=True))
        for signs in itertools.product((-1.0, 1.0), repeat=len(names))
    ]


def resonances(params: ModelParams, joint: int = 0) -> tuple[float, float]:
    """Anti-resonance and resonance frequencies [Hz] of Pmu (undamped approximation)."""
    n = params.gear_ratio[joint]
    jm, jl, kj = params.jm[joint], params.jl[joint], params.kj[joint]
    anti = np.sqrt(kj / jl) / (2 * np.pi)
    res = np.sqrt(kj * (1.0 / jl + 1.0 / (n * n * jm))) / (2 * np.pi)
    return float(anti), float(res)


__all__ = [
    "DiscreteModel",
    "Input",
    "JointModels",
    "Output",
    "discretize",
    "joint_models",
    "perturbed",
    "resonances",
    "sign_corners",
    "state_space",
    "transfer_function",
    "zpk_response",
]
