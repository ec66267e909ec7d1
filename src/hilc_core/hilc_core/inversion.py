"""Exact stable inversion of discrete models over finite trials.

Choice: *exact stable inversion* rather than ZPETC. ZPETC replaces each unstable zero by
its reflection and so has a gain error: for the ZOH sampling zero of P̂lu at z ~ -4.3
(relative degree 3) it is about 0.6 % at 30 Hz, far from the 1e-6 the learning filters
need. Exact stable inversion reproduces the model's inverse exactly, at the cost of an
acausal (backward-in-time) part, which is free here: every inverse is applied offline to
a whole recorded trial.

A filter ``H(z) = gain * z^shift * prod(1 - a_i z^-1) / prod(1 - b_j z^-1)`` is applied as

1. the FIR numerator, causal;
2. the denominator factors with ``|b_j| > 1`` as a stable *anticausal* recursion, run
   backward in time (``1/(1 - b z^-1) = -z/b * 1/(1 - z/b)``);
3. the factors with ``|b_j| <= 1`` as a causal recursion;
4. the time shift (an advance for inverses, whose excess of zeros over poles is the
   model's delay).

Finite trials. Before the trial the signal is taken as constant at its first value
(``before="hold"``: the joint rests before a trial) or as zero (``before="zero"``: a
forward model fed with an input that starts at the trial); after the trial it is taken as
constant at its last value (the joint rests after the trial). Each recursion starts from
its exact steady state for that constant (``scipy.signal.lfilter_zi``), and the signal is
padded only as long as the anticausal part needs to forget its start, so nothing is
truncated at either end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from .models import DiscreteModel, zpk_response
from .types import ComplexArray, FloatArray

Before = Literal["hold", "zero"]

#: Roots closer than this to the unit circle are treated as on it (causal, no steady state).
UNIT_CIRCLE_TOL = 1e-9
#: Residual of a decaying transient that counts as gone, relative.
_FORGET = 1e-17


def _real_poly(roots: ComplexArray) -> FloatArray:
    """Coefficients of ``prod(1 - r z^-1)`` in powers of ``z^-1`` (real for conjugate roots)."""
    if len(roots) == 0:
        return np.ones(1)
    coeffs = np.poly(roots)
    if np.max(np.abs(np.imag(coeffs))) > 1e-9 * max(1.0, float(np.max(np.abs(coeffs)))):
        raise ValueError(f"roots {roots} are not closed under conjugation")
    return np.asarray(np.real(coeffs), dtype=float)


def _cancel(
    num: ComplexArray, den: ComplexArray, tol: float = 1e-9
) -> tuple[ComplexArray, ComplexArray]:
    """Remove numerator/denominator root pairs that coincide (to ``tol`` relative)."""
    num_left = list(num)
    den_left: list[complex] = []
    for root in den:
        match = next(
            (i for i, r in enumerate(num_left) if abs(r - root) <= tol * max(1.0, abs(root))),
            None,
        )
        if match is None:
            den_left.append(root)
        else:
            num_left.pop(match)
    return (
        np.asarray(num_left, dtype=np.complex128),
        np.asarray(den_left, dtype=np.complex128),
    )


@dataclass(frozen=True)
class RationalFilter:
    """``H(z) = gain * z^shift * prod(1 - num_roots z^-1) / prod(1 - den_roots z^-1)``.

    Applied acausally over whole trials by :meth:`apply`. ``shift > 0`` is an advance.
    """

    num_roots: ComplexArray
    den_roots: ComplexArray
    gain: float
    shift: int
    dt: float

    @staticmethod
    def of_model(model: DiscreteModel) -> RationalFilter:
        """The model itself as a filter (``shift = -delay``)."""
        return RationalFilter(model.zeros, model.poles, model.gain, -model.delay, model.dt)

    def inverse(self) -> RationalFilter:
        """``1 / H``: zeros and poles swap, the delay becomes an advance."""
        return RationalFilter(self.den_roots, self.num_roots, 1.0 / self.gain, -self.shift, self.dt)

    def __mul__(self, other: RationalFilter) -> RationalFilter:
        """Series connection, with coinciding pole/zero pairs cancelled exactly."""
        num, den = _cancel(
            np.concatenate([self.num_roots, other.num_roots]),
            np.concatenate([self.den_roots, other.den_roots]),
        )
        return RationalFilter(num, den, self.gain * other.gain, self.shift + other.shift, self.dt)

    def frequency_response(self, freq_hz: FloatArray) -> ComplexArray:
        """``H(exp(j 2 pi f dt))`` at the given frequencies [Hz]."""
        return zpk_response(self.num_roots, self.den_roots, self.gain, self.shift, self.dt, freq_hz)

    def _split(self) -> tuple[FloatArray, FloatArray, FloatArray, float, int]:
        radius = np.abs(self.den_roots)
        outside = self.den_roots[radius > 1.0 + UNIT_CIRCLE_TOL]
        inside = self.den_roots[radius <= 1.0 + UNIT_CIRCLE_TOL]
        # 1/prod(1 - b z^-1) = z^m / (prod(-b) prod(1 - z/b)): gain and advance change.
        gain = self.gain / float(np.real(np.prod(-outside))) if len(outside) else self.gain
        return (
            _real_poly(self.num_roots),
            _real_poly(inside),
            _real_poly(1.0 / outside),
            gain,
            self.shift + len(outside),
        )

    def pad_length(self) -> int:
        """Samples the anticausal part needs to forget the trial's start."""
        radius = np.abs(self.den_roots)
        outside = radius[radius > 1.0 + UNIT_CIRCLE_TOL]
        if len(outside) == 0:
            return 0
        slowest = float(np.max(1.0 / outside))
        return math.ceil(math.log(_FORGET) / math.log(slowest)) + len(outside)

    def apply(self, x: NDArray[np.float64], before: Before = "hold") -> FloatArray:
        """Filter ``x`` along its last axis over the finite trial.

        Parameters
        ----------
        x
            Signal(s), time along the last axis.
        before
            ``"hold"``: the signal was constant at ``x[..., 0]`` before the trial;
            ``"zero"``: it was zero. After the trial it stays at ``x[..., -1]``.

        Returns
        -------
        ndarray
            ``H x`` over the same samples.

        Raises
        ------
        ValueError
            If ``before="hold"`` but the causal part has a pole on the unit circle and the
            signal does not start at zero (a constant input would grow without bound).
        """
        x = np.asarray(x, dtype=float)
        if x.ndim > 1:
            return np.stack(
                [self.apply(row, before) for row in x.reshape(-1, x.shape[-1])]
            ).reshape(x.shape)
        fir, a_in, a_out, gain, shift = self._split()
        n = x.shape[-1]
        pre = self.pad_length() + len(fir) + max(0, -shift)
        post = len(fir) + max(0, shift) + 1
        x0 = x[0] if before == "hold" else 0.0
        padded = np.concatenate([np.full(pre, x0), x, np.full(post, x[-1])])

        # Steady state of the FIR's transposed direct form for a constant input x0.
        fir_zi = x0 * np.cumsum(fir[::-1])[::-1][1:]
        v = signal.lfilter(fir, [1.0], padded, zi=fir_zi)[0] if len(fir) > 1 else fir[0] * padded
        if len(a_out) > 1:
            rev = v[::-1]
            zi_end = signal.lfilter_zi([1.0], a_out) * rev[0]
            v = signal.lfilter([1.0], a_out, rev, zi=zi_end)[0][::-1]
        if len(a_in) > 1:
            on_circle = np.any(np.abs(np.abs(self.den_roots) - 1.0) <= UNIT_CIRCLE_TOL)
            if on_circle:
                if before == "hold" and x[0] != 0.0:
                    raise ValueError(
                        "a filter with a pole on the unit circle needs a signal that is zero "
                        f"before the trial (before='zero' or x[0] == 0); got x[0] = {x[0]!r}"
                    )
                zi = np.zeros(len(a_in) - 1)
            else:
                zi = signal.lfilter_zi([1.0], a_in) * v[0]
            v = signal.lfilter([1.0], a_in, v, zi=zi)[0]
        start = pre + shift
        return np.asarray(gain * v[start : start + n], dtype=float)


def inverse_of(model: DiscreteModel) -> RationalFilter:
    """Stable (acausal) inverse ``P^-1`` of a discrete model."""
    return RationalFilter.of_model(model).inverse()


__all__ = [
    "UNIT_CIRCLE_TOL",
    "Before",
    "RationalFilter",
    "inverse_of",
]
