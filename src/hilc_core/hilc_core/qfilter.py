"""Zero-phase Q filters ``Q(z) = Q1(z^-1) Q1(z)`` (eqs. 18, 22, 32-33).

Q1 is a Butterworth low-pass (``scipy.signal.butter``, second-order sections) with the
paper's 30 Hz cutoff; Q is applied forward and backward (``scipy.signal.sosfiltfilt``), so
its frequency response is ``|Q1|^2``: real, zero phase.

Order. The learning filters invert the nominal model, whose gain grows like ``f^r`` above
its resonances (``r`` = the continuous relative degree: 3 for P̂lu, 2 for P̂mu). ``|Q|``
falls like ``f^(-2 n)`` for a Butterworth Q1 of order ``n``. ``2 n > r`` is necessary
for ``|Q L|`` to fall at all; the default ``n = 4`` makes ``|Q P̂lu^-1|`` fall like
``f^-5`` past the cutoff, so load-encoder quantization noise (white, one count) amplified
by P̂lu^-1 is attenuated instead of fed back into the torque ILC (the pitfall of a
slow roll-off). :func:`rolloff_margin` checks the condition numerically on the discrete
models and :func:`check_rolloff` turns a violation into a configuration error.

Edges. Signals are extended by holding their first and last values (the joint rests
before and after a trial) and both passes start from their steady state, so Q maps a
constant to itself at the edges.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from .config import ConfigError
from .types import FloatArray

#: Samples of held signal added at each edge before filtering (the slowest Butterworth
#: mode at 30 Hz decays by ~0.93 per sample at 1 kHz: 600 samples leave 1e-19).
DEFAULT_PAD = 600


@dataclass(frozen=True)
class ZeroPhaseLowPass:
    """``Q = Q1(z^-1) Q1(z)`` with Q1 a Butterworth low-pass.

    Attributes
    ----------
    cutoff_hz
        -3 dB frequency of Q1 [Hz] (Q is -6 dB there).
    order
        Order of Q1 (Q has twice its roll-off).
    dt
        Sample time [s].
    sos
        Q1 as second-order sections.
    pad
        Held samples added at each edge.
    """

    cutoff_hz: float
    order: int
    dt: float
    sos: FloatArray
    pad: int = DEFAULT_PAD

    def apply(self, x: NDArray[np.float64]) -> FloatArray:
        """Filter along the last axis with zero phase; any leading shape."""
        x = np.asarray(x, dtype=float)
        padded = np.concatenate(
            [
                np.repeat(x[..., :1], self.pad, axis=-1),
                x,
                np.repeat(x[..., -1:], self.pad, axis=-1),
            ],
            axis=-1,
        )
        # sosfiltfilt(padtype=None) step by step, with the steady state computed once
        zi = self._unit_state.reshape((self.sos.shape[0],) + (1,) * (padded.ndim - 1) + (2,))
        y, _ = signal.sosfilt(self.sos, padded, axis=-1, zi=zi * padded[..., :1])
        y, _ = signal.sosfilt(self.sos, y[..., ::-1], axis=-1, zi=zi * y[..., -1:])
        return np.asarray(y[..., ::-1][..., self.pad : self.pad + x.shape[-1]], dtype=float)

    @cached_property
    def _unit_state(self) -> FloatArray:
        """Q1's state (n_sections, 2) in steady state for a constant input of 1."""
        return np.asarray(signal.sosfilt_zi(self.sos), dtype=float)

    def frequency_response(self, freq_hz: FloatArray) -> FloatArray:
        """``Q(exp(j 2 pi f dt)) = |Q1|^2`` (real) at the given frequencies [Hz]."""
        _, h = signal.sosfreqz(self.sos, worN=np.asarray(freq_hz, dtype=float), fs=1.0 / self.dt)
        return np.asarray(np.abs(h) ** 2, dtype=float)


def design_q(cutoff_hz: float, order: int, dt: float, pad: int = DEFAULT_PAD) -> ZeroPhaseLowPass:
    """Design the zero-phase Q filter (Butterworth Q1 of ``order`` at ``cutoff_hz``).

    Raises
    ------
    ConfigError
        If the cutoff is not below the Nyquist frequency or the order is not positive.
    """
    nyquist = 0.5 / dt
    if not 0.0 < cutoff_hz < nyquist:
        raise ConfigError(
            f"q_cutoff_hz: expected a frequency in (0, {nyquist:g}) Hz, got {cutoff_hz!r}"
        )
    if order < 1:
        raise ConfigError(f"q_order: expected an integer >= 1, got {order!r}")
    sos = signal.butter(order, cutoff_hz, btype="low", output="sos", fs=1.0 / dt)
    return ZeroPhaseLowPass(cutoff_hz, order, dt, np.asarray(sos, dtype=float), pad)


def rolloff_margin(q: ZeroPhaseLowPass, inverse_gain: FloatArray, freq_hz: FloatArray) -> float:
    """Largest ratio ``|Q L|(f) / |Q L|(f_c)`` over ``f >= 2 f_c``.

    ``inverse_gain`` is ``|L(exp(j 2 pi f dt))|`` at ``freq_hz``. A value below 1 means
    the learning filter ``Q L`` passes less above twice the cutoff than at the cutoff: Q
    rolls off faster than the inverted model grows.
    """
    freq_hz = np.asarray(freq_hz, dtype=float)
    product = q.frequency_response(freq_hz) * np.asarray(inverse_gain, dtype=float)
    at_cutoff = float(np.interp(q.cutoff_hz, freq_hz, product))
    beyond = product[freq_hz >= 2.0 * q.cutoff_hz]
    return float(np.max(beyond) / at_cutoff)


def check_rolloff(
    q: ZeroPhaseLowPass, inverse_gain: FloatArray, freq_hz: FloatArray, what: str
) -> None:
    """Raise :class:`ConfigError` unless Q rolls off faster than ``what`` grows."""
    margin = rolloff_margin(q, inverse_gain, freq_hz)
    if margin >= 1.0:
        raise ConfigError(
            f"q_order: expected an order whose roll-off beats the growth of {what} "
            f"(|Q L| above 2 x cutoff below its value at the cutoff), got order {q.order}: "
            f"|Q L| reaches {margin:.3g} x its cutoff value"
        )


__all__ = [
    "DEFAULT_PAD",
    "ZeroPhaseLowPass",
    "check_rolloff",
    "design_q",
    "rolloff_margin",
]
