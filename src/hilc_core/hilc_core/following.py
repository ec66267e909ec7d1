"""The model-following error as the motor feedback loop sees it: drift-free, physical.

Eq. 21 defines ``e_p,k = P̂u mu_k - q_k``: the nominal model run *open loop* on the inner
plant's input ``mu = tau_ln + tau_fb``. That is a thought experiment the closed loop never
performs. ``P̂u`` contains the rigid-body mode ``1 / (J s^2)``; the feedback supplies in
``mu`` whatever torque the plant's friction absorbs, so ``P̂u mu`` integrates that torque
twice and ``e_p`` drifts by radians over a 0.8 rad move (SCENARIO.md's drift pitfall),
although the plant never moved that way. Eq. 25 shows the same thing algebraically: its
disturbance term contains ``-Pd d``, the open-loop response to the disturbance.

What the inner plant's deviation from ``P̂u`` does *in the loop* is this. Let
``eps = L_u e_p = mu - P̂u^-1 q`` (eq. 26's learning filter applied to eq. 21): the torque
that the nominal model lacks to produce the measured ``q``. Put the nominal model in the
loop of Fig. 1 with that torque missing at its input; the feedback C rejects it through the
nominal sensitivity ``Ŝp = 1 / (1 + C P̂mu)`` (eq. 15), and the output deviates by::

    e_p,cl = P̂u Ŝp eps = Ŝp e_p = P̂u Ŝp mu - Ŝp q                           (*)

(scalar LTI operators commute). ``Ŝp`` is the weighting that eqs. 25-27 put on the torque
ILC's model error: ``beta_u = ||Q_u (1 - Pu P̂u^-1) Sp||`` (eq. 27). C contains an
integrator (``C(s) = (kv + ki/s)(s + kp)``), so ``C P̂mu ~ 1/s^3`` at low frequency and
``Ŝp`` has a triple zero at ``s = 0``: a torque offset produces no lasting ``e_p,cl``, a
ramp of it none either; ``P̂u Ŝp`` is stable with zero DC gain. At the frequencies where
the load error lives (above the loop's bandwidth, ~5 Hz) ``Ŝp ~ 1`` (with the lightly
damped pair near 10 Hz), so ``e_p,cl`` is on the scale of the load error, as the paper's
Fig. 8a shows it. With an accurate model and no disturbance ``e_p,cl = 0`` exactly, as
``e_p`` is.

(*) is computed in its last form, from two causal stable filters: no inversion, so the
load encoder's quantization is not amplified by ``P̂lu^-1`` and cancelled again, and no
open-loop integration. Both filters start at rest (the joint does; ``q`` is taken relative
to its initial value).

Numerics: the closed-loop poles are the roots of ``1 + C P̂mu``'s numerator (simple and
away from ``z = 1``, so the polynomial keeps most of their digits: the filters' responses
agree with the zero-pole evaluation of eq. 15 to 2e-8, tested); zeros are the models' own
and C's denominator roots, with coinciding pole-zero pairs cancelled exactly; the gain is
matched at one frequency against the zero-pole form of eq. 15; the filters run as
second-order sections. Any discrete nominal models and any LTI controller work (the
physical ones, or transfer functions).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import control as ct
import numpy as np
from scipy import signal

from .inversion import _cancel
from .models import DiscreteModel, JointModels, zpk_response
from .types import ComplexArray, FloatArray

#: A frequency clear of every pole and zero, as a fraction of the sample rate.
_MATCH_FRACTION = 0.237
#: Relative distance below which a pole of P̂u and one of P̂mu are the same mode.
_SHARED_POLE_TOL = 1e-6


@dataclass(frozen=True)
class CausalFilter:
    """A stable causal filter ``H(z) = gain z^-delay prod(1 - z_i z^-1) / prod(1 - p_i z^-1)``.

    Attributes
    ----------
    sos
        ``prod(..)`` ratio as second-order sections (``scipy.signal`` layout), gain included.
    delay
        Pure delay [samples].
    zeros, poles
        The roots, kept for the frequency response.
    gain
        The gain of the zero-pole form.
    dt
        Sample time [s].
    """

    sos: FloatArray
    delay: int
    zeros: ComplexArray
    poles: ComplexArray
    gain: float
    dt: float

    def apply(self, x: FloatArray) -> FloatArray:
        """Filter along the last axis from rest (zero state, zero input before)."""
        x = np.asarray(x, dtype=float)
        y = signal.sosfilt(self.sos, x, axis=-1)
        if self.delay:
            y = np.concatenate(
                [np.zeros((*y.shape[:-1], self.delay)), y[..., : -self.delay]], axis=-1
            )
        return np.asarray(y, dtype=float)

    def frequency_response(self, freq_hz: FloatArray) -> ComplexArray:
        """``H(exp(j 2 pi f dt))`` at the given frequencies [Hz]."""
        return zpk_response(self.zeros, self.poles, self.gain, -self.delay, self.dt, freq_hz)


def _causal(
    zeros: ComplexArray, poles: ComplexArray, value: complex, f0: float, dt: float
) -> CausalFilter:
    """The filter with these roots whose response at ``f0`` [Hz] is ``value``."""
    delay = len(poles) - len(zeros)
    unit = complex(zpk_response(zeros, poles, 1.0, -delay, dt, np.array([f0]))[0])
    gain = (value / unit).real
    # zpk2sos works in positive powers of z and pads missing zeros at z = 0, an advance
    # of `delay` samples that CausalFilter.apply undoes.
    sos = signal.zpk2sos(zeros, poles, gain)
    return CausalFilter(np.asarray(sos, dtype=float), delay, zeros, poles, float(gain), dt)


@dataclass(frozen=True)
class FollowingFilters:
    """The two filters of (*) in the module docstring, for one joint.

    Attributes
    ----------
    plant
        ``P̂u Ŝp`` [rad/(N m)]: the nominal closed loop from a torque at the plant's
        input to ``q``.
    sensitivity
        ``Ŝp = 1 / (1 + C P̂mu)`` [-] (eq. 15).
    """

    plant: CausalFilter
    sensitivity: CausalFilter

    def error(self, mu: FloatArray, q: FloatArray) -> FloatArray:
        """``e_p,cl = P̂u Ŝp mu - Ŝp (q - q_0)`` [rad] along the last axis.

        Parameters
        ----------
        mu
            Inner plant input ``mu = u - tau_nl`` [N m].
        q
            Measured output matching ``P̂u`` (load angle for (L), motor angle for (M)) [rad].
        """
        q = np.asarray(q, dtype=float)
        return self.plant.apply(mu) - self.sensitivity.apply(q - q[..., :1])


def following_errors(
    filters: Sequence[FollowingFilters], mu: FloatArray, q: FloatArray
) -> FloatArray:
    """:meth:`FollowingFilters.error` of every joint, row ``j`` with ``filters[j]``.

    Joints with the same filters (equal sections and delays: identical joints) are
    filtered together, one ``sosfilt`` call per filter along the last axis; each row is
    exactly what ``filters[j].error(mu[j], q[j])`` gives.

    Raises
    ------
    ValueError
        If ``mu`` and ``q`` are not one row per filter.
    """
    mu = np.asarray(mu, dtype=float)
    q = np.asarray(q, dtype=float)
    if mu.ndim != 2 or mu.shape[0] != len(filters) or q.shape != mu.shape:
        raise ValueError(
            f"following_errors: expected mu and q of shape ({len(filters)}, n_samples), "
            f"got {mu.shape} and {q.shape}"
        )
    groups: dict[bytes, list[int]] = {}
    for j, f in enumerate(filters):
        sizes = [f.plant.delay, f.sensitivity.delay, len(f.plant.sos), len(f.sensitivity.sos)]
        key = np.array(sizes, dtype=np.int64).tobytes()
        key += f.plant.sos.tobytes() + f.sensitivity.sos.tobytes()
        groups.setdefault(key, []).append(j)
    out = np.empty_like(mu)
    for members in groups.values():
        out[members] = filters[members[0]].error(mu[members], q[members])
    return out


def following_filters(
    models: JointModels, c_tf: ct.TransferFunction, output: str
) -> FollowingFilters:
    """Build ``P̂u Ŝp`` and ``Ŝp`` for one joint.

    Parameters
    ----------
    models
        The joint's discrete nominal models (the learner's).
    c_tf
        The discrete feedback controller C(z) of the joint.
    output
        ``"L"`` (``P̂u = P̂lu``, load angle) or ``"M"`` (``P̂u = P̂mu``, motor angle).
    """
    dt = models.pmu.dt
    pu = models.plu if output == "L" else models.pmu
    c_num = np.asarray(c_tf.num[0][0], dtype=float)
    c_den = np.asarray(c_tf.den[0][0], dtype=float)
    p_num, p_den = _polynomials(models.pmu)
    # the closed loop's poles: roots of 1 + C P̂mu's numerator, all simple and away from
    # z = 1 (the loop is stable), so the polynomial keeps most of their digits
    char = np.polyadd(np.polymul(c_den, p_den), np.polymul(c_num, p_num))
    poles = np.roots(char).astype(np.complex128)
    f0 = _MATCH_FRACTION / dt
    f = np.array([f0])
    z = np.exp(2j * np.pi * f * dt)
    c0 = complex(np.asarray(c_tf(z)).ravel()[0])
    s0 = 1.0 / (1.0 + c0 * complex(models.pmu.frequency_response(f)[0]))
    pu0 = complex(pu.frequency_response(f)[0])
    extra = len(p_den) - 1 - len(models.pmu.poles)  # poles at z = 0 of P̂mu's form
    den_pmu = np.concatenate([models.pmu.poles, np.zeros(extra, complex)])
    c_roots = np.roots(c_den).astype(np.complex128)
    s_zeros = np.concatenate([den_pmu, c_roots])
    # P̂u Ŝp = P̂u den_C den_P̂mu / char: P̂u's poles cancel against den_P̂mu's roots where
    # the two share them (the physical models do: both are the joint's modes, computed
    # separately, to ~1e-8 at the double pole z = 1), so that no pole on the unit circle
    # is left to a floating-point cancellation
    rest_num, rest_den = _cancel(den_pmu, pu.poles, tol=_SHARED_POLE_TOL)
    plant_zeros = np.concatenate([pu.zeros, c_roots, rest_num])
    plant_poles = np.concatenate([poles, rest_den])
    return FollowingFilters(
        plant=_causal(plant_zeros, plant_poles, pu0 * s0, f0, dt),
        sensitivity=_causal(s_zeros, poles, s0, f0, dt),
    )


def _polynomials(model: DiscreteModel) -> tuple[FloatArray, FloatArray]:
    """Numerator and denominator of ``model`` in positive powers of z."""
    num = model.gain * np.real(np.poly(model.zeros)) if len(model.zeros) else np.array([model.gain])
    den = np.real(np.poly(model.poles))
    extra = len(model.poles) - len(model.zeros) - model.delay  # z^extra in the numerator
    if extra > 0:
        num = np.concatenate([num, np.zeros(extra)])
    elif extra < 0:
        den = np.concatenate([den, np.zeros(-extra)])
    return np.asarray(num, dtype=float), np.asarray(den, dtype=float)


__all__ = ["CausalFilter", "FollowingFilters", "following_errors", "following_filters"]
