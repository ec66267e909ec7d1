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
import math
from dataclasses import dataclass
from typing import Literal

import control as ct
import numpy as np

from .config import ConfigError
from .params import DYNAMIC_PARAMETERS, CommonParams, ModelParams
from .types import ComplexArray, FloatArray

#: A zero this close to ``|z| = 1`` (relative) counts as on it.
_ON_CIRCLE = 1e-9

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
    return _zero_pole_gain(ct.c2d(sys, dt, method="zoh"), dt)


def _zero_pole_gain(sysd: ct.LTI, dt: float) -> DiscreteModel:
    """A discrete SISO system in zero-pole-gain form, its gain matched at one frequency."""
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


def require_siso(sys: object, what: str, maps: str) -> None:
    """Refuse anything but a SISO python-control LTI object.

    Parameters
    ----------
    sys
        What the user gave.
    what
        Its name in the message (e.g. ``"pmu"``).
    maps
        What it maps, for the message (e.g. ``"torque -> angle"``).

    Raises
    ------
    ConfigError
        Naming what was expected and what was given.
    """
    if not isinstance(sys, ct.LTI):
        raise ConfigError(
            f"{what}: expected a python-control LTI object (control.tf or control.ss), "
            f"got {type(sys).__name__}"
        )
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise ConfigError(
            f"{what}: expected a SISO system ({maps}), got {sys.ninputs} input(s) "
            f"and {sys.noutputs} output(s)"
        )


def from_lti(sys: ct.LTI, dt: float, what: str = "model") -> DiscreteModel:
    """A user's SISO model (python-control LTI object) as a discrete zero-pole-gain model.

    Parameters
    ----------
    sys
        A :class:`control.TransferFunction` or :class:`control.StateSpace`, one input (the
        motor torque [N m]) and one output (an angle [rad]). Continuous-time systems are
        discretized by ZOH at ``dt`` (as the plant is driven: the torque is held over each
        sample), discrete ones must have the sample time ``dt`` (or an unspecified one,
        ``dt=True``). For a stiff model (a wide range of inertias and stiffnesses, as the
        paper's joint), give a state-space object: transfer-function coefficients lose
        digits where the state-space form does not.
    dt
        Sample time [s].
    what
        The model's name in error messages (e.g. ``"pmu"``).

    Returns
    -------
    DiscreteModel
        Its zeros, poles, gain and delay (pole excess).

    Raises
    ------
    ConfigError
        If the system is not an LTI object, not SISO, not causal (more zeros than poles),
        identically zero, or discrete with another sample time.
    """
    require_siso(sys, what, "torque -> angle")
    if sys.isctime():
        sysd = ct.c2d(sys, dt, method="zoh")
    else:
        if sys.dt is not True and not math.isclose(float(sys.dt), dt, rel_tol=1e-9):
            raise ConfigError(
                f"{what}: expected a discrete system with the sample time dt = {dt:g} s (or a "
                f"continuous one, discretized by ZOH), got dt = {sys.dt!r}"
            )
        sysd = sys
    if isinstance(sysd, ct.TransferFunction):
        num = np.trim_zeros(np.asarray(sysd.num_list[0][0], dtype=float), "f")
        den = np.trim_zeros(np.asarray(sysd.den_list[0][0], dtype=float), "f")
        if len(num) == 0:
            raise ConfigError(f"{what}: expected a non-zero transfer function, got 0")
        if len(num) > len(den):
            raise ConfigError(
                f"{what}: expected a causal model (no more zeros than poles), got "
                f"{len(num) - 1} zero(s) and {len(den) - 1} pole(s)"
            )
    model = _zero_pole_gain(sysd, dt)
    if model.delay < 0:
        raise ConfigError(
            f"{what}: expected a causal model (no more zeros than poles), got "
            f"{len(model.zeros)} zero(s) and {len(model.poles)} pole(s)"
        )
    if not (math.isfinite(model.gain) and model.gain != 0.0):
        raise ConfigError(f"{what}: expected a finite, non-zero gain, got {model.gain!r}")
    return model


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

    @classmethod
    def from_lti(cls, pmu: ct.LTI, plu: ct.LTI, dt: float) -> JointModels:
        """P̂mu and P̂lu given as python-control LTI objects (see :func:`from_lti`).

        Instead of the physical parameters of eqs. 34-40, e.g. transfer functions
        identified from data; the learner inverts them as it inverts the physical ones.

        Raises
        ------
        ConfigError
            As :func:`from_lti`, and if either model has a zero on the unit circle (its
            inverse, which F1, F2 and the learning filters need, would not decay).
        """
        models = cls(from_lti(pmu, dt, "pmu"), from_lti(plu, dt, "plu"))
        for name, m in (("pmu", models.pmu), ("plu", models.plu)):
            on_circle = m.zeros[np.abs(np.abs(m.zeros) - 1.0) <= _ON_CIRCLE]
            if len(on_circle):
                raise ConfigError(
                    f"{name}: expected no zero on the unit circle (its inverse would not "
                    f"decay), got a zero at z = {complex(on_circle[0]):.6g}"
                )
        return models


def joint_models(params: ModelParams, dt: float, joint: int = 0) -> JointModels:
    """ZOH-discretized Pmu and Plu (eqs. 34-35) of one joint."""
    sys = state_space(params, joint)
    return JointModels(
        pmu=discretize(sys[0, 0], dt),
        plu=discretize(sys[1, 0], dt),
    )


def nominal_models(common: CommonParams, model: ModelParams | None = None) -> list[JointModels]:
    """The discrete nominal models of every joint that a configuration describes.

    ``model`` (default ``common.model``, the physical parameters of eqs. 34-40), unless
    ``common.model_lti`` gives transfer functions (then the same for every joint) and no
    ``model`` is passed.
    """
    lti = common.model_lti
    if model is None and lti.given:
        dt_tf = 0 if lti.continuous else common.dt
        pmu = ct.tf(list(lti.pmu_num), list(lti.pmu_den), dt_tf)
        plu = ct.tf(list(lti.plu_num), list(lti.plu_den), dt_tf)
        one = JointModels.from_lti(pmu, plu, common.dt)
        return [one] * common.n_joints
    params = common.model if model is None else model
    return [joint_models(params, common.dt, j) for j in range(common.n_joints)]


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
    "from_lti",
    "joint_models",
    "nominal_models",
    "perturbed",
    "resonances",
    "sign_corners",
    "state_space",
    "transfer_function",
    "zpk_response",
]
