"""Zero-phase Q filters ``Q(z) = Q1(z^-1) Q1(z)`` (eqs. 18, 22, 32-33).

Q1 is a Butterworth low-pass of any order (:func:`design_q`, ``scipy.signal.butter``,
second-order sections) with the paper's 30 Hz cutoff by default, or any stable low-pass
the user designs as second-order sections (:func:`zero_phase`); Q is applied forward and
backward (``scipy.signal.sosfiltfilt``), so its frequency response is ``|Q1|^2``: real,
zero phase.

Order. The learning filters invert the nominal model, whose gain grows like ``f^r`` above
its resonances (``r`` = the continuous relative degree: 3 for P̂lu, 2 for P̂mu). ``|Q|``
falls like ``f^(-2 n)`` for a Butterworth Q1 of order ``n``. ``2 n > r`` is necessary
for ``|Q L|`` to fall at all; the default ``n = 4`` makes ``|Q P̂lu^-1|`` fall like
``f^-5`` past the cutoff, so load-encoder quantization noise (white, one count) amplified
by P̂lu^-1 is attenuated instead of fed back into the torque ILC (the pitfall of a
slow roll-off). :func:`rolloff_margin` checks the condition numerically on the discrete
models and :func:`check_rolloff` turns a violation into a configuration error or a
:class:`RolloffWarning`, as the caller chooses.

Edges. Signals are extended by holding their first and last values (the joint rests
before and after a trial) and both passes start from their steady state, so Q maps a
constant to itself at the edges.
"""

from __future__ import annotations

import math
import warnings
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
#: Residual of a decaying filter transient that counts as gone, relative.
_FORGET = 1e-17


@dataclass(frozen=True)
class ZeroPhaseLowPass:
    """``Q = Q1(z^-1) Q1(z)`` with Q1 a low-pass in second-order sections.

    Attributes
    ----------
    cutoff_hz
        -3 dB frequency of Q1 [Hz] (Q is -6 dB there).
    order
        Order of Q1, its number of poles (Q has twice its roll-off).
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


class RolloffWarning(UserWarning):
    """A learning filter ``Q L`` does not fall past the cutoff (see :func:`check_rolloff`)."""


def required_pad(sos: FloatArray) -> int:
    """Held samples each edge needs for the slowest pole of Q1 to decay below 1e-17."""
    poles = np.concatenate([np.roots(section[3:]) for section in np.asarray(sos, dtype=float)])
    radius = float(np.max(np.abs(poles))) if len(poles) else 0.0
    if radius <= 0.0:
        return 0
    return math.ceil(math.log(_FORGET) / math.log(radius))


def _check_nyquist(cutoff_hz: float, dt: float, what: str) -> None:
    nyquist = 0.5 / dt
    if not (math.isfinite(cutoff_hz) and 0.0 < cutoff_hz < nyquist):
        raise ConfigError(
            f"{what}: expected a frequency in (0, {nyquist:g}) Hz, below the Nyquist "
            f"frequency 1/(2 dt) of dt = {dt:g} s, got {cutoff_hz!r}"
        )


def design_q(cutoff_hz: float, order: int, dt: float, pad: int = DEFAULT_PAD) -> ZeroPhaseLowPass:
    """Design the zero-phase Q filter (Butterworth Q1 of ``order`` at ``cutoff_hz``).

    Parameters
    ----------
    cutoff_hz
        -3 dB frequency of Q1 [Hz], below the Nyquist frequency ``1/(2 dt)``.
    order
        Butterworth order of Q1, any integer >= 1 (Q falls like ``f^(-2 order)``).
    dt
        Sample time [s].
    pad
        Held samples at each edge; raised to what the slowest pole needs
        (:func:`required_pad`) for a cutoff far below the sample rate.

    Raises
    ------
    ConfigError
        If the cutoff is not below the Nyquist frequency or the order is not positive.
    """
    _check_nyquist(cutoff_hz, dt, "q_cutoff_hz")
    if order < 1:
        raise ConfigError(f"q_order: expected an integer >= 1, got {order!r}")
    sos = np.asarray(signal.butter(order, cutoff_hz, btype="low", output="sos", fs=1.0 / dt))
    return ZeroPhaseLowPass(cutoff_hz, order, dt, sos, max(pad, required_pad(sos)))


def zero_phase(sos: NDArray[np.float64], dt: float, pad: int | None = None) -> ZeroPhaseLowPass:
    """A user's Q1 as second-order sections; Q = Q1(z^-1) Q1(z) (zero phase by construction).

    Any stable low-pass design serves, e.g. ``scipy.signal.cheby2(..., output="sos",
    fs=1/dt)`` or ``scipy.signal.ellip``; Q's magnitude is ``|Q1|^2``.

    Parameters
    ----------
    sos
        Q1 as an ``(n_sections, 6)`` array ``[b0, b1, b2, a0, a1, a2]`` per section, in
        ``z^-1`` at the sample time ``dt`` (rows are normalized by ``a0``).
    dt
        Sample time [s].
    pad
        Held samples at each edge (default: what the slowest pole needs).

    Returns
    -------
    ZeroPhaseLowPass
        With ``cutoff_hz`` the frequency where ``|Q1|`` first falls to ``1/sqrt(2)`` of its
        DC value (where :func:`check_rolloff` measures from) and ``order`` the number of
        poles of Q1.

    Raises
    ------
    ConfigError
        If the array is not ``(n, 6)`` and finite, Q1 is unstable, ``|Q(1)| > 1`` (a Q
        that amplifies a constant makes the learned arrays grow where the model is
        exact), or ``|Q1|`` never falls to ``1/sqrt(2)`` of its DC value below Nyquist.
    """
    sos = np.array(sos, dtype=float, ndmin=2)
    if sos.ndim != 2 or sos.shape[1] != 6 or sos.shape[0] < 1 or not np.isfinite(sos).all():
        raise ConfigError(
            f"q sos: expected a finite (n_sections, 6) array, got shape {sos.shape}"
            + ("" if np.isfinite(sos).all() else " with non-finite values")
        )
    if np.any(sos[:, 3] == 0.0):
        raise ConfigError("q sos: expected a0 != 0 in every section, got a0 = 0")
    sos = sos / sos[:, 3:4]
    poles = np.concatenate([np.roots(section[3:]) for section in sos])
    if len(poles) and np.max(np.abs(poles)) >= 1.0:
        raise ConfigError(
            f"q sos: expected a stable Q1 (poles inside |z| = 1), got a pole of radius "
            f"{float(np.max(np.abs(poles))):.6g}"
        )
    nyquist = 0.5 / dt
    freqs = np.linspace(0.0, nyquist, 8193)
    _, h = signal.sosfreqz(sos, worN=freqs, fs=1.0 / dt)
    gain = np.abs(h)
    if gain[0] ** 2 > 1.0 + 1e-9:
        raise ConfigError(
            f"q sos: expected |Q(1)| = |Q1(1)|^2 <= 1 (Q may not amplify a constant), got "
            f"{gain[0] ** 2:.6g}"
        )
    below = np.flatnonzero(gain <= gain[0] / math.sqrt(2.0))
    if gain[0] == 0.0 or len(below) == 0:
        raise ConfigError(
            "q sos: expected a low-pass Q1 (|Q1| falls to 1/sqrt(2) of its DC value below "
            f"the Nyquist frequency {nyquist:g} Hz), got a minimum of "
            f"{float(np.min(gain) / max(gain[0], 1e-300)):.3g} x its DC value"
        )
    i = int(below[0])
    # linear interpolation between the two grid points around the -3 dB crossing
    g0, g1, target = gain[i - 1], gain[i], gain[0] / math.sqrt(2.0)
    cutoff = float(freqs[i - 1] + (freqs[i] - freqs[i - 1]) * (g0 - target) / (g0 - g1))
    order = int(sum(np.count_nonzero(section[4:]) for section in sos))
    n_pad = required_pad(sos) if pad is None else pad
    return ZeroPhaseLowPass(cutoff, order, dt, sos, n_pad)


def rolloff_margin(q: ZeroPhaseLowPass, inverse_gain: FloatArray, freq_hz: FloatArray) -> float:
    """Largest ratio ``|Q L|(f) / |Q L|(f_c)`` over ``f >= min(2 f_c, f_max)``.

    ``inverse_gain`` is ``|L(exp(j 2 pi f dt))|`` at ``freq_hz`` (increasing, up to
    ``f_max``, normally the Nyquist frequency). A value below 1 means the learning filter
    ``Q L`` passes less above twice the cutoff than at the cutoff: Q rolls off faster than
    the inverted model grows. With a cutoff above ``f_max / 2`` there is no band above
    twice the cutoff: the ratio is then taken at ``f_max`` alone.
    """
    freq_hz = np.asarray(freq_hz, dtype=float)
    product = q.frequency_response(freq_hz) * np.asarray(inverse_gain, dtype=float)
    at_cutoff = float(np.interp(q.cutoff_hz, freq_hz, product))
    beyond = product[freq_hz >= min(2.0 * q.cutoff_hz, float(freq_hz[-1]))]
    return float(np.max(beyond) / at_cutoff)


def check_rolloff(
    q: ZeroPhaseLowPass,
    inverse_gain: FloatArray,
    freq_hz: FloatArray,
    what: str,
    action: str = "error",
) -> float:
    """Check that Q rolls off faster than ``what`` grows; returns the margin.

    The rule: :func:`rolloff_margin` must be below 1, i.e. the learning filter ``Q L``
    passes less anywhere above twice the cutoff than at the cutoff. Otherwise the
    encoder's quantization (white, one count), amplified by L where Q no longer
    attenuates it, enters the learned arrays every trial (the slow roll-off pitfall of
    SCENARIO.md). ``action`` says what a violation does: ``"error"`` raises
    :class:`ConfigError`, ``"warn"`` issues a :class:`RolloffWarning`, ``"off"`` only
    returns the margin.
    """
    margin = rolloff_margin(q, inverse_gain, freq_hz)
    if margin < 1.0 or action == "off":
        return margin
    message = (
        f"q_order: expected a Q whose roll-off beats the growth of {what} "
        f"(|Q L| above 2 x cutoff below its value at the cutoff {q.cutoff_hz:.4g} Hz), "
        f"got order {q.order}: |Q L| reaches {margin:.3g} x its cutoff value; raise the "
        "order or lower the cutoff"
    )
    if action == "error":
        raise ConfigError(message)
    if action != "warn":
        raise ConfigError(f"rolloff: expected error, warn or off, got {action!r}")
    warnings.warn(message, RolloffWarning, stacklevel=2)
    return margin


__all__ = [
    "DEFAULT_PAD",
    "RolloffWarning",
    "ZeroPhaseLowPass",
    "check_rolloff",
    "design_q",
    "required_pad",
    "rolloff_margin",
    "zero_phase",
]
