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
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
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

    @cached_property
    def _plan(self) -> _Plan:
        """The factors :meth:`apply` runs, computed once per filter (the roots never change)."""
        radius = np.abs(self.den_roots)
        outside = self.den_roots[radius > 1.0 + UNIT_CIRCLE_TOL]
        inside = self.den_roots[radius <= 1.0 + UNIT_CIRCLE_TOL]
        # 1/prod(1 - b z^-1) = z^m / (prod(-b) prod(1 - z/b)): gain and advance change.
        gain = self.gain / float(np.real(np.prod(-outside))) if len(outside) else self.gain
        fir = _real_poly(self.num_roots)
        a_in = _real_poly(inside)
        a_out = _real_poly(1.0 / outside)
        shift = self.shift + len(outside)
        on_circle = bool(np.any(np.abs(radius - 1.0) <= UNIT_CIRCLE_TOL))
        # a pole on the unit circle has no steady state: such a recursion starts at rest
        has_zi = len(a_in) > 1 and not on_circle
        return _Plan(
            fir=fir,
            fir_zi=np.cumsum(fir[::-1])[::-1][1:],
            a_in=a_in,
            a_in_zi=signal.lfilter_zi([1.0], a_in) if has_zi else np.zeros(0),
            a_out=a_out,
            a_out_zi=signal.lfilter_zi([1.0], a_out) if len(a_out) > 1 else np.zeros(0),
            gain=gain,
            shift=shift,
            pre=self.pad_length() + len(fir) + max(0, -shift),
            post=len(fir) + max(0, shift) + 1,
            on_circle=on_circle,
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

        Every row (any leading shape) is filtered by the same recursions in one call
        each (``scipy.signal.lfilter`` along the last axis), each row from its own
        steady state.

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
        rows = x.reshape(-1, x.shape[-1])
        return self._plan.run(rows, before).reshape(x.shape)

    def key(self) -> bytes:
        """Bytes equal for filters that compute the same (rows sharing it go in one call)."""
        p = self._plan
        head = np.array([p.gain, p.shift, len(p.fir), len(p.a_in), len(p.a_out)], dtype=float)
        return b"".join(a.tobytes() for a in (head, p.fir, p.a_in, p.a_out))


@dataclass(frozen=True)
class _Plan:
    """A :class:`RationalFilter` as the recursions :meth:`RationalFilter.apply` runs.

    ``fir`` (causal numerator), ``a_out`` (the poles outside the unit circle, run backward
    in time), ``a_in`` (the others, forward), each with its unit steady state (``*_zi``,
    the state for a constant input of 1), then ``gain`` and an advance of ``shift``
    samples; ``pre`` and ``post`` held samples pad the trial.
    """

    fir: FloatArray
    fir_zi: FloatArray
    a_in: FloatArray
    a_in_zi: FloatArray
    a_out: FloatArray
    a_out_zi: FloatArray
    gain: float
    shift: int
    pre: int
    post: int
    on_circle: bool

    def run(self, x: FloatArray, before: Before) -> FloatArray:
        """Filter the rows of ``x`` (n_rows, n_samples); see :meth:`RationalFilter.apply`."""
        n = x.shape[-1]
        x0 = x[:, :1] if before == "hold" else np.zeros((x.shape[0], 1))
        padded = np.concatenate(
            [np.repeat(x0, self.pre, axis=1), x, np.repeat(x[:, -1:], self.post, axis=1)], axis=1
        )
        fir = self.fir
        if len(fir) > 1:
            v = signal.lfilter(fir, [1.0], padded, axis=-1, zi=x0 * self.fir_zi)[0]
        else:
            v = fir[0] * padded
        if len(self.a_out) > 1:
            rev = v[:, ::-1]
            v = signal.lfilter([1.0], self.a_out, rev, axis=-1, zi=self.a_out_zi * rev[:, :1])[0]
            v = v[:, ::-1]
        if len(self.a_in) > 1:
            if self.on_circle:
                if before == "hold" and np.any(x[:, 0] != 0.0):
                    row = int(np.flatnonzero(x[:, 0] != 0.0)[0])
                    raise ValueError(
                        "a filter with a pole on the unit circle needs a signal that is zero "
                        f"before the trial (before='zero' or x[0] == 0); got x[0] = "
                        f"{float(x[row, 0])!r} (row {row})"
                    )
                zi = np.zeros((x.shape[0], len(self.a_in) - 1))
            else:
                zi = self.a_in_zi * v[:, :1]
            v = signal.lfilter([1.0], self.a_in, v, axis=-1, zi=zi)[0]
        start = self.pre + self.shift
        return np.asarray(self.gain * v[:, start : start + n], dtype=float)


def apply_rows(
    filters: Sequence[RationalFilter], x: NDArray[np.float64], before: Before = "hold"
) -> FloatArray:
    """Filter row ``j`` of ``x`` (n_rows, n_samples) by ``filters[j]``.

    Rows whose filters compute the same (equal :meth:`RationalFilter.key`: identical
    joints) are filtered together, one call per recursion, so identical joints cost about
    what one joint does; each row gives exactly what ``filters[j].apply(x[j])`` gives.

    Raises
    ------
    ValueError
        If there is not one filter per row.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[0] != len(filters):
        raise ValueError(
            f"apply_rows: expected ({len(filters)}, n_samples), one row per filter, "
            f"got shape {x.shape}"
        )
    groups: dict[bytes, list[int]] = {}
    for j, f in enumerate(filters):
        groups.setdefault(f.key(), []).append(j)
    if len(groups) == 1:
        return filters[0].apply(x, before)
    out = np.empty_like(x)
    for members in groups.values():
        out[members] = filters[members[0]].apply(x[members], before)
    return out


def inverse_of(model: DiscreteModel) -> RationalFilter:
    """Stable (acausal) inverse ``P^-1`` of a discrete model."""
    return RationalFilter.of_model(model).inverse()


__all__ = [
    "UNIT_CIRCLE_TOL",
    "Before",
    "RationalFilter",
    "apply_rows",
    "inverse_of",
]
