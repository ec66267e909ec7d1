"""Identification of the joint's nominal model (eqs. 34-40) from one closed-loop trial.

The paper's first case uses "the nominal model with accurately identified system dynamic
parameters". This module gets that model from an ordinary trial of the node graph, the
feedback loop closed and every nonlinearity of the plant present:

1. :func:`design_excitation`: a periodic, crest-optimized, odd random-phase multisine
   torque ``r``, the whole feedforward torque of the trial (``tau_ff = r``), while the
   motor reference is a constant-velocity ramp (the motor never reverses, so Coulomb
   friction is a constant offset), with a lead-in, whole measured periods and a stop;
   :func:`predict_trial` and :func:`safety_report` check it against the limits;
2. :func:`frf_closed_loop`: nonparametric frequency responses of ``P_mu`` and ``P_lu`` by
   the indirect (joint input-output) method, the known ``r`` as instrument, averaged over
   the periods; their uncertainty from unexcited "detection" lines;
3. :func:`fit_physical`: ``Jm, Jl, kj, dj, dm`` of eqs. 34-40 (known gear ratio,
   ``dl = 0``) by weighted nonlinear least squares on both complex responses of the ZOH
   model (:func:`hilc_core.models.joint_models`), with 95 % confidence intervals;
4. :func:`fit_lti` (optional): a general fourth-order LTI model with the rigid-body
   integrator, eight coefficients against five parameters: a check of the structure;
5. :func:`model_yaml`: the ``/**`` ``model:`` section for ``config/``;
6. :func:`identify`: all of it for recorded trials (:class:`IdentTrial`), one
   :class:`IdentificationResult`.

Conventions: ``motor[k]``, ``load[k]`` are the encoder readings at ``t_k`` taken *before*
``torque[k]`` is applied over ``[t_k, t_k+1)`` (ZOH), as :func:`hilc_core.runner.run_trial`
and the trial bags hold them; the discrete model is then the ZOH model of eqs. 34-40.
Arrays are ``(n_joints, n_samples)``: joints on the first axis, time on the last.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import control as ct
import numpy as np
import scipy.optimize
import scipy.stats
from numpy.typing import NDArray

from .config import ConfigError, param
from .controller import FeedbackController
from .ilc import Feedforward
from .models import JointModels, joint_models
from .params import FeedbackParams, ModelParams
from .runner import LinearPlant, TrialRecord, run_trial
from .types import BoolArray, ComplexArray, FloatArray, IntArray

#: The parameters :func:`fit_physical` estimates, in this order (``dl`` only on request).
FITTED: tuple[str, ...] = ("jm", "jl", "kj", "dj", "dm")
#: Units of the model parameters (reports, YAML comments).
UNITS: dict[str, str] = {
    "gear_ratio": "-",
    "jm": "kg m^2",
    "jl": "kg m^2",
    "kj": "N m/rad",
    "dj": "N m s/rad",
    "dm": "N m s/rad",
    "dl": "N m s/rad",
}
#: Schema of :meth:`Timeline.to_dict` (what a trial's metadata file records).
TIMELINE_SCHEMA = "hilc.identification/1"


class IdentificationError(ValueError):
    """Data that cannot be identified from: the message says which and why."""


# ============================================================================ configuration
@dataclass(frozen=True)
class ExcitationParams:
    """The identification trial's design (``identification.excitation``).

    See :func:`design_excitation` for what each choice does and why the defaults are
    what they are (the joint's resonances, the loop's sensitivity, friction, the
    transmission error's line).
    """

    period: float = param(
        2.0,
        "excitation period T_p [s]; a whole number of seconds keeps a 1 Hz disturbance on a bin",
        lo=0.01,
        hi=100.0,
    )
    periods: int = param(7, "measured periods (averaged)", lo=2, hi=10000)
    lead_in: float = param(
        4.0,
        "start-up before the first measured period [s]: ramp acceleration, fade-in, "
        "transients (and joint_sim's d_fm onset at 3 s)",
        lo=0.0,
        hi=3600.0,
    )
    stop: float = param(
        2.0, "stop phase after the last measured period [s] (fade-out, deceleration)", lo=0.0
    )
    band: tuple[float, ...] = param(
        [0.5, 60.0], "lowest and highest excited frequency [Hz]", lo=0.0, min_len=2
    )
    rms_torque: float = param(
        0.35, "RMS of the flat part of the spectrum over the band [N m]", lo=0.0, hi=1e3
    )
    boost_corner: float = param(
        6.0, "amplitudes raised as corner/f below this frequency [Hz] (0: no boost)", lo=0.0
    )
    rolloff_corner: float = param(
        40.0, "amplitudes rolled off as 1/sqrt(1 + (f/corner)^2) [Hz] (0: no roll-off)", lo=0.0
    )
    detection_every: int = param(
        4, "one unexcited detection line per this many candidate lines (0 or 1: none)", lo=0
    )
    min_motor_velocity: float = param(
        10.0,
        "lower bound of the ramp speed |v0| [rad/s], rounded up so that the transmission "
        "error is an odd line; 0: at rest (friction then dominates: comparison only)",
        lo=0.0,
        hi=1e4,
    )
    direction: int = param(-1, "sign of the ramp: -1 or +1 (-1: away from the spring rig)")
    disturbance_lines: tuple[float, ...] = param(
        [1.0], "known disturbance lines, neither excited nor detection [Hz] (d_fm)", lo=0.0
    )
    fade: float = param(0.5, "raised-cosine fade-in and fade-out of r [s]", lo=0.0)
    accel: float = param(1.0, "raised-cosine acceleration of the ramp [s]", lo=0.0)
    max_peak: float = param(
        4.0, "bound on one period's peak |r| [N m] (r alone inside the torque limit)", lo=0.0
    )
    crest_iterations: int = param(
        200, "iterations of the crest-factor optimization (0: random phases)", lo=0, hi=100000
    )
    seed: int = param(0, "seed of the random phases", lo=0)

    def __post_init__(self) -> None:
        if len(self.band) != 2 or not 0.0 < self.band[0] < self.band[1]:
            raise ConfigError(
                f"band: expected [low, high] with 0 < low < high [Hz], got {list(self.band)}"
            )
        if self.direction not in (-1, 1):
            raise ConfigError(f"direction: expected -1 or +1, got {self.direction}")
        if self.lead_in < max(self.fade, self.accel):
            raise ConfigError(
                f"lead_in: expected at least the fade ({self.fade} s) and the acceleration "
                f"({self.accel} s), got {self.lead_in} s"
            )
        if self.stop < self.fade:
            raise ConfigError(
                f"stop: expected at least the fade ({self.fade} s), got {self.stop} s"
            )

    @property
    def duration(self) -> float:
        """The whole trial [s]: lead-in, measured periods, stop."""
        return self.lead_in + self.periods * self.period + self.stop


@dataclass(frozen=True)
class SafetyParams:
    """Limits an identification trial must respect (``identification.safety``)."""

    load_min: float = param(-4.0, "lowest load angle allowed during the trial [rad]")
    load_max: float = param(
        0.5, "highest load angle allowed [rad] (joint_sim's spring rig engages at 0.5557)"
    )
    prior_friction: float = param(
        0.1, "Coulomb torque assumed when predicting the trial with the prior model [N m]", lo=0.0
    )

    def __post_init__(self) -> None:
        if not self.load_min < self.load_max:
            raise ConfigError(
                f"load_max: expected more than load_min ({self.load_min}), got {self.load_max}"
            )


@dataclass(frozen=True)
class FitParams:
    """How the model is fitted (``identification.fit``)."""

    covariance: str = param(
        "scaled",
        "parameter covariance: scaled ((J^T J)^-1 max(1, chi2_red)) or hc3 (sandwich)",
        choices=("scaled", "hc3"),
    )
    fit_dl: bool = param(False, "also fit dl (nearly collinear with dj and dm; 0 otherwise)")
    general: bool = param(True, "also fit the general LTI model (a check of the structure)")
    smoothing: int = param(
        3,
        "half-width of the average over detection lines' powers [lines]: 3 calibrates the "
        "intervals for broadband torque noise too (1 under-covers it)",
        lo=0,
        hi=100,
    )


@dataclass(frozen=True)
class IdentificationParams:
    """The ``identification`` section of the parameter file (tools only, not a node's)."""

    excitation: ExcitationParams = field(default_factory=ExcitationParams)
    safety: SafetyParams = field(default_factory=SafetyParams)
    fit: FitParams = field(default_factory=FitParams)


# ============================================================================ excitation
@dataclass(frozen=True)
class Timeline:
    """What the identifier needs to know about a trial besides its arrays.

    Attributes
    ----------
    dt
        Sample time T [s].
    period
        Samples per excitation period (the DFT length).
    lead_in
        Samples before the first measured period.
    periods
        Measured periods.
    detection
        Odd bins of one period inside the band left unexcited on purpose: the outputs
        there hold only the disturbance and distortion that also reach the excited lines.
        They must be recorded: an unexcited bin does not say whether it was meant for
        detection or skipped.
    motor_velocity
        Ramp speed of the motor reference [rad/s] (signed; 0 at rest).
    """

    dt: float
    period: int
    lead_in: int
    periods: int
    detection: IntArray
    motor_velocity: float

    @property
    def measured(self) -> slice:
        """The samples of the measured periods."""
        return slice(self.lead_in, self.lead_in + self.periods * self.period)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (:meth:`from_dict` reads it back)."""
        return {
            "schema": TIMELINE_SCHEMA,
            "dt": self.dt,
            "period": self.period,
            "lead_in": self.lead_in,
            "periods": self.periods,
            "detection": [int(k) for k in self.detection],
            "motor_velocity": self.motor_velocity,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "timeline") -> Timeline:
        """The timeline :meth:`to_dict` wrote.

        Raises
        ------
        IdentificationError
            If a key is missing or has the wrong type, or the schema is another.
        """
        if data.get("schema") != TIMELINE_SCHEMA:
            raise IdentificationError(
                f"{where}: expected schema {TIMELINE_SCHEMA!r}, got {data.get('schema')!r}"
            )
        try:
            timeline = cls(
                dt=float(data["dt"]),
                period=int(data["period"]),
                lead_in=int(data["lead_in"]),
                periods=int(data["periods"]),
                detection=np.asarray([int(k) for k in data["detection"]], dtype=np.int64),
                motor_velocity=float(data["motor_velocity"]),
            )
        except KeyError as exc:
            raise IdentificationError(f"{where}: no {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise IdentificationError(f"{where}: invalid value ({exc})") from None
        if timeline.period < 4 or timeline.periods < 2 or timeline.lead_in < 0:
            raise IdentificationError(
                f"{where}: expected period >= 4 samples, periods >= 2, lead_in >= 0, got "
                f"{timeline.period}, {timeline.periods}, {timeline.lead_in}"
            )
        return timeline


@dataclass(frozen=True)
class Excitation:
    """An identification trial's input: excitation torque, motor reference, timeline.

    Attributes
    ----------
    params
        The design's parameters.
    timeline
        Period, lead-in, measured periods, detection lines, ramp speed.
    lines
        Excited DFT bins of one period (frequency ``lines / (period dt)``).
    amplitudes, phases
        Cosine amplitude [N m] and phase [rad] of each excited line.
    torque
        The excitation ``r`` over the whole trial [N m], ``(n,)``: ``tau_ff = r``.
    motor_reference
        The motor reference ``qmd_bar`` over the whole trial [rad], ``(n,)``.
    skipped
        Frequencies [Hz] neither excited nor used for detection (known disturbance lines
        and their intermodulation), by reason.
    """

    params: ExcitationParams
    timeline: Timeline
    lines: IntArray
    amplitudes: FloatArray
    phases: FloatArray
    torque: FloatArray
    motor_reference: FloatArray
    skipped: Mapping[str, tuple[float, ...]]

    @property
    def n_samples(self) -> int:
        """Samples of the whole trial."""
        return int(self.torque.shape[0])

    @property
    def frequencies(self) -> FloatArray:
        """Excited frequencies [Hz]."""
        t = self.timeline
        return np.asarray(self.lines / (t.period * t.dt), dtype=float)

    def feedforward(self, trial_id: int, n_joints: int) -> Feedforward:
        """The trial's arrays: the same ramp and ``r`` for every joint (the joints of this
        model are decoupled, so each joint's responses are its own)."""
        shape = (n_joints, self.n_samples)
        return Feedforward(
            trial_id,
            np.array(np.broadcast_to(self.motor_reference, shape)),
            np.array(np.broadcast_to(self.torque, shape)),
        )

    def summary(self) -> dict[str, Any]:
        """The design in plain JSON types (for reports and the trial's metadata)."""
        f = self.frequencies
        return {
            "duration": self.n_samples * self.timeline.dt,
            "lines": [int(k) for k in self.lines],
            "band": [float(f[0]), float(f[-1])],
            "skipped": {k: list(v) for k, v in self.skipped.items()},
            "peak_torque": float(np.max(np.abs(self.torque))),
            "rms_torque": float(np.std(self.torque[self.timeline.measured])),
        }


def te_compatible_velocity(v_min: float, period: float) -> float:
    """Smallest motor speed >= ``v_min`` whose transmission-error line is an odd bin.

    The harmonic drive's error ``theta_t = A sin(2 theta_m + phi)`` at a constant motor
    speed ``v0`` is a line at ``f_te = v0 / pi`` [Hz] (``kj A`` = 2.2 N m at the load
    here), and the joint's response to the excitation modulates it: sidebands at
    ``f_k +- f_te`` of about 1 % of the response (``2 kj A`` against ``kj / N``). With
    ``f_te`` on an odd bin and the excitation on odd bins only, every first-order sideband
    falls on an even, unexcited bin, and the line itself is periodic (no leakage).

    Parameters
    ----------
    v_min
        Lower bound of the motor speed [rad/s], > 0.
    period
        Excitation period [s].

    Returns
    -------
    float
        ``pi m / period`` [rad/s], ``m`` the smallest odd integer reaching ``v_min``.
    """
    if not v_min > 0.0:
        raise ConfigError(f"min_motor_velocity: expected a speed > 0 rad/s, got {v_min!r}")
    m = math.ceil(v_min * period / math.pi - 1e-12)
    if m % 2 == 0:
        m += 1
    return math.pi * m / period


def _raised_cosine(t: FloatArray, t0: float, width: float) -> FloatArray:
    """0 before ``t0``, 1 after ``t0 + width``, a raised-cosine step in between."""
    if width <= 0.0:
        return np.asarray(t >= t0, dtype=float)
    x = np.clip((t - t0) / width, 0.0, 1.0)
    return np.asarray(0.5 - 0.5 * np.cos(np.pi * x), dtype=float)


def _multisine(
    amplitudes: FloatArray, phases: FloatArray, lines: IntArray, period: int
) -> FloatArray:
    """One period of ``sum_k a_k cos(2 pi lines_k t / period + phi_k)``."""
    spec = np.zeros(period // 2 + 1, dtype=complex)
    spec[lines] = 0.5 * period * amplitudes * np.exp(1j * phases)
    return np.asarray(np.fft.irfft(spec, period))


def _crest_optimize(
    amplitudes: FloatArray, phases: FloatArray, lines: IntArray, period: int, iterations: int
) -> FloatArray:
    """Lower a multisine's crest factor by iterated clipping (Van der Ouderaa et al., 1988).

    Each iteration clips one period at 90 % of its peak and keeps the phases of the clipped
    signal's spectrum on the excited lines; the amplitudes stay as designed.
    """
    best, best_peak = phases, math.inf
    for _ in range(iterations + 1):
        x = _multisine(amplitudes, phases, lines, period)
        peak = float(np.max(np.abs(x)))
        if peak < best_peak:
            best, best_peak = phases.copy(), peak
        phases = np.angle(np.fft.rfft(np.clip(x, -0.9 * peak, 0.9 * peak))[lines])
    return best


def design_excitation(params: ExcitationParams, dt: float) -> Excitation:
    """Design the identification trial: an odd random-phase multisine on a speed ramp.

    **Lines.** The odd bins ``k`` of the period ``T_p`` inside ``band``, minus known lines:
    the disturbances ``disturbance_lines`` (the 1 Hz fictitious torque ``d_fm``), the
    transmission-error line ``f_te = |v0| / pi`` and its third harmonic, and their
    intermodulation ``f_te +- f_d`` (the motor's response to ``d_fm`` modulates the
    transmission error onto odd bins). Every ``detection_every``-th remaining bin (from the
    third) is left unexcited as a detection line. Odd bins only: even-order distortions,
    the transmission error's sidebands above all, fall between the excited lines.

    **Amplitudes.** Flat at ``rms_torque`` (RMS over the band), raised as
    ``boost_corner / f`` below ``boost_corner`` and rolled off as
    ``1/sqrt(1 + (f/rolloff_corner)^2)``. The boost: the feedback loop is type 2 (its
    integrator and the plant's), so ``|S| ~ 1e-3`` at 0.5 Hz and the plant receives only
    ``S r`` there; low lines cost almost no applied torque and no speed while they carry
    the total inertia and ``dm`` (the pole at ``dm / (Jm + Jl/N^2)``, 0.11 Hz). The
    roll-off: the lines above the resonance (18.6 Hz) set most of the motor's speed swing
    (``|w P_mu S|`` about 3.4 rad/s per N m there) while ``Jm`` needs little of them.
    Phases: random (``seed``), then crest-optimized; the whole is scaled down if one
    period's peak exceeds ``max_peak`` (``r`` alone then stays inside the torque limit
    even if the loop were open).

    **Motor reference.** A ramp at ``v0 = direction * te_compatible_velocity(...)``,
    reached by a raised-cosine acceleration over ``accel`` and left by a raised-cosine
    deceleration over the stop phase. At a constant speed well above the Stribeck speed
    (3.95 rad/s), with the excitation's speed swing below ``|v0|``, the motor never
    reverses: LuGre friction is the constant ``Fc sgn(v0)`` (bristle perturbations decay
    at ``sigma0 |v| / g(v)``, about 4e3 1/s), the loop's integrator absorbs it, and the
    Stribeck slope ``dF/dv`` is the only friction left in the linearization (it adds to
    ``dm``: -0.7 % of it at 11 rad/s, -15 % at 7.9 rad/s). At rest the motor would
    reverse every cycle and friction (stiction, the presliding stiffness) would dominate
    everything below the resonance. The ramp also sweeps both encoders across their
    counts. ``direction = -1`` moves the load away from joint_sim's spring rig.

    **Timeline.** ``r`` fades in over ``fade`` from t = 0 (no torque step), the measured
    periods start after ``lead_in``, ``r`` fades out after them while the ramp stops over
    ``stop``.

    Parameters
    ----------
    params
        The design.
    dt
        Sample time T [s].

    Returns
    -------
    Excitation

    Raises
    ------
    ConfigError
        If the period is not a whole number of samples, the band holds no line or reaches
        past Nyquist.
    """
    p = params
    period = round(p.period / dt)
    if period < 4 or not math.isclose(period * dt, p.period, rel_tol=1e-9):
        raise ConfigError(
            f"excitation.period: expected a whole number (>= 4) of samples of {dt} s, "
            f"got {p.period} s"
        )
    if p.band[1] >= 0.5 / dt:
        raise ConfigError(
            f"excitation.band: expected the highest line below Nyquist ({0.5 / dt:g} Hz), "
            f"got {p.band[1]} Hz"
        )
    lead_in, n_stop = round(p.lead_in / dt), round(p.stop / dt)
    n = lead_in + p.periods * period + n_stop
    f0 = 1.0 / (period * dt)
    skipped: dict[str, tuple[float, ...]] = {"disturbance": tuple(p.disturbance_lines)}
    v0 = 0.0
    if p.min_motor_velocity > 0.0:
        v0 = te_compatible_velocity(p.min_motor_velocity, period * dt)
        f_te = v0 / math.pi
        skipped["transmission_error"] = (f_te, 3.0 * f_te)
        skipped["intermodulation"] = tuple(
            f for fd in p.disturbance_lines for f in (f_te - fd, f_te + fd) if f > 0.0
        )
    k = np.arange(1, period // 2)
    f = k * f0
    keep = (k % 2 == 1) & (f >= p.band[0] - 1e-9) & (f <= p.band[1] + 1e-9)
    for fs in (x for group in skipped.values() for x in group):
        keep &= np.abs(f - fs) > 0.5 * f0
    candidates = k[keep]
    every = p.detection_every
    detection = candidates[2 % every :: every] if every > 1 else candidates[:0]
    lines = np.setdiff1d(candidates, detection)
    if len(lines) == 0:
        raise ConfigError(
            f"excitation.band: no odd line of the {p.period} s period in {list(p.band)} Hz "
            "outside the skipped lines"
        )
    flines = lines * f0
    amplitudes = np.full(len(lines), p.rms_torque * math.sqrt(2.0 / len(lines)))
    if p.boost_corner > 0.0:
        amplitudes *= np.maximum(1.0, p.boost_corner / flines)
    if p.rolloff_corner > 0.0:
        amplitudes /= np.sqrt(1.0 + (flines / p.rolloff_corner) ** 2)
    phases = np.random.default_rng(p.seed).uniform(0.0, 2.0 * np.pi, len(lines))
    if p.crest_iterations > 0:
        phases = _crest_optimize(amplitudes, phases, lines, period, p.crest_iterations)
    one = _multisine(amplitudes, phases, lines, period)
    peak = float(np.max(np.abs(one)))
    if peak > p.max_peak:
        one, amplitudes = one * (p.max_peak / peak), amplitudes * (p.max_peak / peak)
    t: FloatArray = np.asarray(np.arange(n) * dt, dtype=np.float64)
    t_stop = (lead_in + p.periods * period) * dt
    envelope = _raised_cosine(t, 0.0, p.fade) * (1.0 - _raised_cosine(t, t_stop, p.fade))
    torque = envelope * np.resize(one, n)
    speed = p.direction * v0 * (_raised_cosine(t, 0.0, p.accel) - _raised_cosine(t, t_stop, p.stop))
    reference = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1])) * dt])
    timeline = Timeline(
        dt=float(dt),
        period=period,
        lead_in=lead_in,
        periods=p.periods,
        detection=detection.astype(np.int64),
        motor_velocity=float(p.direction * v0),
    )
    return Excitation(
        params=p,
        timeline=timeline,
        lines=lines.astype(np.int64),
        amplitudes=amplitudes,
        phases=phases,
        torque=np.asarray(torque, dtype=float),
        motor_reference=np.asarray(reference, dtype=float),
        skipped=skipped,
    )


# ============================================================================ safety
@dataclass(frozen=True)
class SafetyReport:
    """Extremes of an identification trial of one joint (measured, or predicted).

    Attributes
    ----------
    peak_torque
        max |u| [N m].
    motor_speed_range
        (min, max) of the motor speed over the measured periods [rad/s], the encoder
        differenced over 5 samples.
    load_range
        (min, max) of the load angle over the trial [rad].
    reverses
        Whether the motor speed changes sign (or is zero) during the measured periods.
    saturated
        Whether the torque reached the limit.
    problems
        What is wrong, one phrase each (empty: the trial is usable).
    """

    peak_torque: float
    motor_speed_range: tuple[float, float]
    load_range: tuple[float, float]
    reverses: bool
    saturated: bool
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        """No problem."""
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return {
            "peak_torque": self.peak_torque,
            "motor_speed_range": list(self.motor_speed_range),
            "load_range": list(self.load_range),
            "reverses": self.reverses,
            "saturated": self.saturated,
            "problems": list(self.problems),
        }


def safety_report(
    timeline: Timeline,
    torque: FloatArray,
    motor: FloatArray,
    load: FloatArray,
    limits: SafetyParams,
    torque_limit: float,
) -> SafetyReport:
    """Check one joint's trial (measured or predicted) against the limits.

    Parameters
    ----------
    timeline
        The trial's timeline.
    torque, motor, load
        Applied torque [N m], motor and load angles [rad], ``(n,)``.
    limits
        The allowed load range.
    torque_limit
        The controller's |u| bound [N m].
    """
    lag = 5
    m = timeline.measured
    speed = (motor[m.start + lag : m.stop] - motor[m.start : m.stop - lag]) / (lag * timeline.dt)
    sign = math.copysign(1.0, timeline.motor_velocity)
    reverses = bool(timeline.motor_velocity == 0.0 or np.any(np.sign(speed) != sign))
    peak = float(np.max(np.abs(torque)))
    saturated = peak >= torque_limit * (1.0 - 1e-9)
    lo, hi = float(np.min(load)), float(np.max(load))
    problems = []
    if reverses:
        problems.append(
            "the motor reversed (or stood still) during the measured periods: friction "
            "then dominates; raise excitation.min_motor_velocity or lower the amplitudes"
        )
    if saturated:
        problems.append(
            f"the torque reached the limit ({torque_limit:g} N m): lower excitation.rms_torque"
        )
    if lo < limits.load_min or hi > limits.load_max:
        problems.append(
            f"the load left [{limits.load_min:g}, {limits.load_max:g}] rad "
            f"(range {lo:.3f} to {hi:.3f} rad): shorten the trial or lower the ramp speed"
        )
    return SafetyReport(
        peak_torque=peak,
        motor_speed_range=(float(speed.min()), float(speed.max())),
        load_range=(lo, hi),
        reverses=reverses,
        saturated=bool(saturated),
        problems=tuple(problems),
    )


def predict_trial(
    excitation: Excitation,
    prior: ModelParams,
    feedback: FeedbackParams,
    friction: float = 0.0,
) -> TrialRecord:
    """Predict an identification trial with a prior (e.g. datasheet) linear model.

    The same loop as the rig (:func:`hilc_core.runner.run_trial`) around
    :class:`hilc_core.runner.LinearPlant`, with a constant Coulomb torque
    ``-friction sgn(v0)`` at the motor: what :func:`safety_report` checks before the
    real trial.

    Parameters
    ----------
    excitation
        The design.
    prior
        The model believed before identifying (one entry per joint).
    feedback
        The feedback controller's configuration.
    friction
        Coulomb torque [N m].
    """
    n_joints, n = prior.n_joints, excitation.n_samples
    sign = math.copysign(1.0, excitation.timeline.motor_velocity)
    disturbance = np.full((n_joints, n), -friction * sign)
    plant = LinearPlant(prior, excitation.timeline.dt, motor_disturbance=disturbance)
    controller = FeedbackController.from_params(feedback, excitation.timeline.dt)
    return run_trial(plant, controller, excitation.feedforward(0, n_joints))


# ============================================================================ FRF
@dataclass(frozen=True)
class FRF:
    """Nonparametric frequency responses of P_mu and P_lu at the excited lines.

    Attributes
    ----------
    freq
        Frequencies [Hz].
    pmu, plu
        Estimates [rad/(N m)]: the discrete (ZOH) responses at ``exp(j 2 pi f T)``.
    var_pmu, var_plu
        Variance of each estimate [rad^2/(N m)^2]: from the detection lines (disturbance
        and nonlinear distortion) when there are at least two, else from the periods.
    var_pmu_periods, var_plu_periods
        Period-to-period variance: only what does not repeat from period to period.
    periods
        Periods averaged.
    dt
        Sample time [s].
    spectra
        Period-averaged one-sided spectra over all bins (``freq``, ``U``, ``Ym``, ``Yl``),
        their standard errors over periods (``se_*``), the bins (``lines``, ``detection``)
        and the detection lines' error powers (``detection_*``), for plots.
    """

    freq: FloatArray
    pmu: ComplexArray
    plu: ComplexArray
    var_pmu: FloatArray
    var_plu: FloatArray
    var_pmu_periods: FloatArray
    var_plu_periods: FloatArray
    periods: int
    dt: float
    spectra: Mapping[str, NDArray[Any]] = field(default_factory=dict, repr=False)


def _detrend_periodic(x: FloatArray, periods: int, period: int) -> FloatArray:
    """Remove the ramp from a periodic-plus-ramp signal; returns ``(periods, period)``.

    The slope is the mean increment from one period to the next, exact for a periodic
    signal on a ramp; without it the ramp's sawtooth would leak into every bin as ``1/k``.
    """
    xp = x.reshape(periods, period)
    slope = float(np.mean(xp[1:] - xp[:-1])) / period
    return np.asarray(xp - slope * np.arange(periods * period).reshape(periods, period))


def _detection_variance(
    freq: FloatArray,
    pmu: ComplexArray,
    plu: ComplexArray,
    u_lines: ComplexArray,
    fd: FloatArray,
    ud: ComplexArray,
    ymd: ComplexArray,
    yld: ComplexArray,
    smoothing: int,
) -> tuple[FloatArray, FloatArray, dict[str, FloatArray]]:
    """FRF variances at the excited lines from the detection lines.

    At detection line ``j`` the output-domain errors ``E_oj = Y_oj - P_o(f_j) U_j``
    (``P_o`` interpolated in log-log from the excited lines) are averaged as powers over
    ``2 smoothing + 1`` neighbouring detection lines, interpolated linearly in ``log f``
    (log power) to the excited lines and divided by ``|U_k|^2``. In the output domain the
    encoder quantization is flat, through the anti-resonance too, where an input-referred
    level would peak; below the lowest detection line the level follows ``|P_o|^2``
    (input-side disturbances dominate there), above the highest it is held.
    """
    logf, logd = np.log(freq), np.log(fd)

    def at_detection(g: ComplexArray) -> ComplexArray:
        mag = np.exp(np.interp(logd, logf, np.log(np.abs(g))))
        phase = np.interp(logd, logf, np.unwrap(np.angle(g)))
        return np.asarray(mag * np.exp(1j * phase))

    gm, gl = at_detection(pmu), at_detection(plu)
    em, el = ymd - gm * ud, yld - gl * ud

    def smooth(x: FloatArray) -> FloatArray:
        return np.array(
            [np.mean(x[max(0, i - smoothing) : i + smoothing + 1]) for i in range(len(x))]
        )

    def to_lines(power: FloatArray, g: ComplexArray, g_d: ComplexArray) -> FloatArray:
        out = np.exp(np.interp(logf, logd, np.log(np.maximum(power, 1e-300))))
        below = freq < fd[0]
        out[below] = power[0] * np.abs(g[below]) ** 2 / np.abs(g_d[0]) ** 2
        return np.asarray(out)

    au2 = np.abs(u_lines) ** -2
    var_m = to_lines(smooth(np.abs(em) ** 2), pmu, gm) * au2
    var_l = to_lines(smooth(np.abs(el) ** 2), plu, gl) * au2
    return var_m, var_l, {"motor": np.abs(em) ** 2, "load": np.abs(el) ** 2, "freq": fd}


def frf_closed_loop(
    timeline: Timeline,
    torque: FloatArray,
    motor: FloatArray,
    load: FloatArray,
    r: FloatArray,
    smoothing: int = 3,
) -> FRF:
    """Frequency responses of P_mu and P_lu from closed-loop data (indirect method).

    **Estimate.** With ``q_m = P_mu (u + d) + n`` and ``u = r + C (q_ref - q_m)`` (Fig. 1,
    eqs. 34-35), the torque ``u = S (r + C q_ref) - S C (P_mu d + n)`` is correlated with
    the disturbances ``d`` (friction, transmission error, ``d_fm``) and the encoder error
    ``n`` that the feedback returns to the input: the direct estimate ``S_yu / S_uu``
    tends to ``-1/C`` wherever they matter (at a bin where only they act,
    ``Y / U = -1/C`` exactly). The known excitation ``r`` is uncorrelated with them, so
    the joint input-output (indirect) estimate

    ``P_hat = S_yr / S_ur = (Y_bar R^*) / (U_bar R^*) = Y_bar / U_bar``

    (``R`` is the same every period; bars are averages over the measured periods) is
    consistent: numerator and denominator are the responses to ``r`` (``P S R`` and
    ``S R``) plus averages of what is not correlated with ``r``.

    **Uncertainty.** A perturbation ``(dY, dU)`` of the averaged spectra moves the estimate
    by ``dP = (dY - P dU) / U``. Two estimates of its size:

    * over periods (``var_*_periods``): the sample (co)variances of ``Y_p, U_p``,
      ``var P = (s_Y^2 + |P|^2 s_U^2 - 2 Re(P^* s_YU)) / (|U|^2 P)`` (Pintelon and
      Schoukens, *System Identification: A Frequency Domain Approach*, 2nd ed., 2012). It
      sees only what does not repeat. Whatever the nonlinearities make of the periodic
      ``r`` repeats and is invisible to it, and so is the quantization here: a speed that
      makes the transmission error periodic (:func:`te_compatible_velocity`) moves both
      encoders by whole counts per period;
    * detection lines (``var_pmu``, ``var_plu``: what the fit uses): at an unexcited odd
      bin the averaged spectra hold only disturbance, and ``Y_j - P(f_j) U_j`` is the
      ``dY - P dU`` that an excited line nearby receives, periodic distortions and
      quantization included (for a random-phase multisine they behave as noise over
      frequency: the detection-line method of the same book); see
      :func:`_detection_variance`.

    Parameters
    ----------
    timeline
        Period, lead-in, measured periods, detection lines of the trial.
    torque
        Applied torque ``u`` [N m], ``(n,)`` (as applied: after the limit).
    motor, load
        Encoder angles [rad], ``(n,)``.
    r
        The excitation (the trial's feedforward torque) [N m], ``(n,)``.
    smoothing
        Half-width, in detection lines, of the average of their powers.

    Returns
    -------
    FRF

    Raises
    ------
    IdentificationError
        If the trial is too short for the measured periods or ``r`` excites no line.
    """
    tl = timeline
    m = tl.measured
    if m.stop > len(torque):
        raise IdentificationError(
            f"the trial has {len(torque)} samples; its measured periods need {m.stop} "
            f"(lead-in {tl.lead_in} + {tl.periods} periods of {tl.period})"
        )
    n_p, period = tl.periods, tl.period

    def spectrum(x: FloatArray) -> ComplexArray:
        return np.asarray(np.fft.rfft(x, axis=1) / period)

    r_bar = spectrum(np.asarray(r, dtype=float)[m].reshape(n_p, period)).mean(0)
    power = np.abs(r_bar) ** 2
    if not power.max() > 0.0:
        raise IdentificationError("the feedforward torque excites no line (r = 0)")
    lines = np.flatnonzero(power > 1e-10 * power.max())
    lines = lines[lines > 0]
    det = np.asarray(tl.detection, dtype=np.int64)
    u_all = spectrum(np.asarray(torque, dtype=float)[m].reshape(n_p, period))
    ym_all = spectrum(_detrend_periodic(np.asarray(motor, dtype=float)[m], n_p, period))
    yl_all = spectrum(_detrend_periodic(np.asarray(load, dtype=float)[m], n_p, period))
    u, ym, yl = u_all[:, lines], ym_all[:, lines], yl_all[:, lines]
    u_bar, ym_bar, yl_bar = u.mean(0), ym.mean(0), yl.mean(0)
    pmu, plu = ym_bar / u_bar, yl_bar / u_bar

    def cov(a: ComplexArray, b: ComplexArray) -> ComplexArray:
        return np.asarray(np.sum((a - a.mean(0)) * np.conj(b - b.mean(0)), axis=0) / (n_p - 1))

    s_uu = cov(u, u).real
    au2 = np.abs(u_bar) ** -2

    def period_variance(y: ComplexArray, g: ComplexArray) -> FloatArray:
        s_yy, s_yu = cov(y, y).real, cov(y, u)
        return np.asarray(au2 * (s_yy + np.abs(g) ** 2 * s_uu - 2 * np.real(np.conj(g) * s_yu)))

    var_m_periods = period_variance(ym, pmu) / n_p
    var_l_periods = period_variance(yl, plu) / n_p
    freq = np.asarray(lines / (period * tl.dt), dtype=float)
    var_m, var_l = var_m_periods, var_l_periods
    det_power: dict[str, FloatArray] = {}
    if len(det) >= 2:
        var_m, var_l, det_power = _detection_variance(
            freq,
            pmu,
            plu,
            u_bar,
            det / (period * tl.dt),
            u_all[:, det].mean(0),
            ym_all[:, det].mean(0),
            yl_all[:, det].mean(0),
            smoothing,
        )
    root_p = math.sqrt(n_p)
    spectra: dict[str, NDArray[Any]] = {
        "freq": np.arange(period // 2 + 1) / (period * tl.dt),
        "U": u_all.mean(0),
        "Ym": ym_all.mean(0),
        "Yl": yl_all.mean(0),
        "se_U": u_all.std(0, ddof=1) / root_p,
        "se_Ym": ym_all.std(0, ddof=1) / root_p,
        "se_Yl": yl_all.std(0, ddof=1) / root_p,
        "lines": lines,
        "detection": det,
    }
    spectra.update({f"detection_{k}": v for k, v in det_power.items()})
    return FRF(
        freq=freq,
        pmu=np.asarray(pmu),
        plu=np.asarray(plu),
        var_pmu=np.asarray(np.maximum(var_m, 0.0)),
        var_plu=np.asarray(np.maximum(var_l, 0.0)),
        var_pmu_periods=np.asarray(np.maximum(var_m_periods, 0.0)),
        var_plu_periods=np.asarray(np.maximum(var_l_periods, 0.0)),
        periods=n_p,
        dt=float(tl.dt),
        spectra=spectra,
    )


def combine(frfs: Sequence[FRF]) -> FRF:
    """Several trials' FRFs as one: their lines concatenated, their errors independent.

    The spectra (for plots) are the first trial's.
    """
    if len(frfs) == 1:
        return frfs[0]
    order = np.argsort(np.concatenate([f.freq for f in frfs]), kind="stable")

    def cat(name: str) -> NDArray[Any]:
        return np.concatenate([getattr(f, name) for f in frfs])[order]

    return FRF(
        freq=cat("freq"),
        pmu=cat("pmu"),
        plu=cat("plu"),
        var_pmu=cat("var_pmu"),
        var_plu=cat("var_plu"),
        var_pmu_periods=cat("var_pmu_periods"),
        var_plu_periods=cat("var_plu_periods"),
        periods=min(f.periods for f in frfs),
        dt=frfs[0].dt,
        spectra=frfs[0].spectra,
    )


# ============================================================================ models
def model_params(values: Mapping[str, float], gear_ratio: float) -> ModelParams:
    """A one-joint :class:`~hilc_core.params.ModelParams` from parameter values (SI units;
    ``dl`` 0 unless given)."""
    return ModelParams(
        gear_ratio=(float(gear_ratio),),
        jm=(float(values["jm"]),),
        jl=(float(values["jl"]),),
        kj=(float(values["kj"]),),
        dj=(float(values["dj"]),),
        dm=(float(values["dm"]),),
        dl=(float(values.get("dl", 0.0)),),
    )


def model_response(models: JointModels, freq: FloatArray) -> tuple[ComplexArray, ComplexArray]:
    """``(P_mu, P_lu)`` of discrete models at ``freq`` [Hz]."""
    return models.pmu.frequency_response(freq), models.plu.frequency_response(freq)


# ============================================================================ fits
def initial_guess(frf: FRF, gear_ratio: float) -> dict[str, float]:
    """Starting values of the physical parameters read off the nonparametric P_mu.

    * anti-resonance ``w_a`` and resonance ``w_r``: the minimum and the maximum of
      ``|P_mu| w^2`` (the rigid-body ``1/w^2`` removed);
    * total inertia ``J = Jm + Jl/N^2`` and ``dm`` from the lines below ``w_a / 3``, where
      ``1/P_mu ~ -J w^2 + j dm w`` (the half-sample ZOH delay removed first);
    * ``Jm = J w_a^2 / w_r^2`` (from ``w_r^2 / w_a^2 = 1 + Jl / (N^2 Jm)``),
      ``Jl = N^2 (J - Jm)``, ``kj = Jl w_a^2`` (undamped eqs. 34, 39-40);
    * ``dj`` for 5 % damping of the anti-resonance, ``dj = 0.1 sqrt(kj Jl)``.
    """
    w = 2 * np.pi * frf.freq
    g = frf.pmu * np.exp(1j * w * frf.dt / 2)
    scaled = np.abs(g) * w**2
    i_r = int(np.argmax(scaled))
    i_a = int(np.argmin(scaled[: i_r + 1])) if i_r > 0 else 0
    w_a, w_r = w[i_a], w[i_r]
    if not w_r > w_a:
        w_r = 1.7 * w_a
    low = w < w_a / 3
    if np.count_nonzero(low) < 2:
        low = np.arange(len(w)) < 2
    inv = 1.0 / g[low]
    j_tot = float(np.median(-inv.real / w[low] ** 2))
    dm = float(np.median(inv.imag / w[low]))
    if not j_tot > 0.0:  # a response far from a two-mass joint's: start somewhere sane
        j_tot = float(np.median(1.0 / (np.abs(g) * w**2)))
    if not dm > 0.0:
        dm = 0.5 * j_tot
    jm = j_tot * (w_a / w_r) ** 2
    jl = gear_ratio**2 * (j_tot - jm)
    kj = jl * w_a**2
    return {"jm": jm, "jl": jl, "kj": kj, "dj": 0.1 * math.sqrt(kj * jl), "dm": dm}


def _weighted_residuals(
    frf: FRF, sel: BoolArray
) -> Callable[[ComplexArray, ComplexArray], FloatArray]:
    """``(pm, pl) -> [Re, Im]`` of ``(P_hat - P) / sigma`` for the selected lines."""
    data = (frf.pmu[sel], frf.plu[sel])
    sigma = (np.sqrt(frf.var_pmu[sel]), np.sqrt(frf.var_plu[sel]))

    def residuals(pm: ComplexArray, pl: ComplexArray) -> FloatArray:
        parts = [(d - g) / s for d, g, s in zip(data, (pm, pl), sigma, strict=True)]
        return np.concatenate([p for e in parts for p in (e.real, e.imag)])

    return residuals


def _covariance(jac: FloatArray, e: FloatArray, kind: str) -> tuple[FloatArray, float]:
    """Parameter covariance of a weighted least-squares fit and the reduced chi-square.

    ``"scaled"``: ``max(1, s^2) (J^T J)^-1`` with ``s^2 = SSR / (m - p)``. ``"hc3"``: the
    heteroscedasticity-consistent sandwich ``(J^T J)^-1 J^T diag(e_i^2 / (1 - h_i)^2) J
    (J^T J)^-1`` (MacKinnon and White, 1985), ``h_i`` the leverages.
    """
    m, p = jac.shape
    jtj_inv = np.linalg.inv(jac.T @ jac)
    s2 = float(e @ e) / (m - p)
    if kind == "hc3":
        h = np.einsum("ij,jk,ik->i", jac, jtj_inv, jac)
        meat = jac.T @ (jac * ((e / (1.0 - np.minimum(h, 0.99))) ** 2)[:, None])
        return np.asarray(jtj_inv @ meat @ jtj_inv), s2
    return max(1.0, s2) * jtj_inv, s2


def _least_squares(
    residuals: Callable[[FloatArray], FloatArray], x0: FloatArray, max_nfev: int
) -> tuple[FloatArray, FloatArray, FloatArray, bool]:
    """``(x, residuals, Jacobian, converged)`` of a nonlinear least-squares fit.

    Trust-region reflective with a central-difference Jacobian: the Jacobian at the
    solution is also the one the covariance is built from, so it must be accurate
    (forward differences would bias the intervals of the weakly determined ``dm``).
    """
    sol = scipy.optimize.least_squares(
        residuals, x0, jac="3-point", method="trf", x_scale="jac", max_nfev=max_nfev
    )
    return (
        np.asarray(sol.x),
        np.asarray(sol.fun),
        np.asarray(sol.jac),
        bool(sol.success),
    )


@dataclass(frozen=True)
class PhysicalFit:
    """The fitted physical model of one joint and its uncertainty.

    Attributes
    ----------
    gear_ratio
        N (known, not fitted).
    names
        Fitted parameter names.
    values
        Estimates by name, SI units (``dl`` included: fixed at 0 or fitted).
    log_cov
        Covariance of the natural logarithms of the fitted parameters (the relative
        standard errors are ``sqrt(diag)``); a fitted ``dl`` enters linearly, in units
        of the starting ``dj``.
    ci95
        95 % confidence interval of each fitted parameter.
    rel_se
        Relative standard error of each fitted parameter.
    chi2_red
        Reduced chi-square ``SSR / (m - p)`` of the weighted residuals: about 1 if the FRF
        variances explain the residuals; larger if unmodelled distortion or bias remains.
    covariance
        ``"scaled"`` or ``"hc3"`` (:class:`FitParams`).
    n_residuals
        Number of real residuals ``m``.
    converged
        Whether the optimizer reported convergence.
    residuals
        The weighted residuals at the solution.
    """

    gear_ratio: float
    names: tuple[str, ...]
    values: Mapping[str, float]
    log_cov: FloatArray
    ci95: Mapping[str, tuple[float, float]]
    rel_se: Mapping[str, float]
    chi2_red: float
    covariance: str
    n_residuals: int
    converged: bool
    residuals: FloatArray = field(repr=False)

    @property
    def model(self) -> ModelParams:
        """The identified model of the joint."""
        return model_params(self.values, self.gear_ratio)

    @property
    def chi2(self) -> float:
        """Sum of the squared weighted residuals."""
        return float(self.residuals @ self.residuals)


def fit_physical(
    frf: FRF,
    gear_ratio: float,
    params: FitParams | None = None,
    *,
    band: tuple[float, float] = (0.0, math.inf),
    initial: Mapping[str, float] | None = None,
) -> PhysicalFit:
    """Weighted nonlinear least squares of the physical parameters on both FRFs.

    The model is the ZOH model of eqs. 34-40 with the known gear ratio ``N``
    (:func:`hilc_core.models.joint_models`, the one the learner inverts). The residuals
    are the real and imaginary parts of

    ``e_ok = (P_hat_o(f_k) - P_o(f_k; theta)) / sigma_ok``,  ``o`` in {mu, lu},

    ``sigma_ok^2`` the FRF variance of :func:`frf_closed_loop`, ``theta`` the natural
    logarithms of ``jm, jl, kj, dj, dm`` (positive by construction; the Jacobian then
    gives relative errors). The two outputs are weighted as independent: their errors
    correlate at low frequency (the joint moves as one body there), but a correlation
    estimated from a dozen detection lines is too noisy to whiten with.

    What determines what: ``Jm + Jl/N^2`` the low lines of both responses; ``kj/Jl`` the
    anti-resonance of ``P_mu`` (eq. 34's numerator); ``Jm`` the resonance and the
    asymptote ``1/(Jm s^2)``; ``dj`` the widths of both; ``dm`` the phase of the lowest
    lines (eq. 34's ``kj (dm + dl/N^2)``), which makes it the least precise parameter and
    the one friction's slope biases.

    ``dl`` is fixed at 0 by default: at low frequency the data see only ``dm + dl/N^2``,
    above it ``dl`` competes with ``dj`` (``dj + dl``, eqs. 34, 39-40): a nearly collinear
    sixth parameter whose true value here (0) lies on its bound. ``fit_dl`` fits it
    anyway, linearly (it may come out negative where the data cannot tell it from 0),
    with a symmetric interval.

    Covariance (:attr:`FitParams.covariance`): ``scaled`` is the Gauss-Newton
    ``(J^T J)^-1`` times ``max(1, s^2)``, ``s^2 = SSR/(m - p)`` (the weights' level is
    trusted unless the residuals say it is too small); ``hc3`` the leverage-corrected
    sandwich. Intervals: ``exp(theta_i +- t_{0.975, m-p} sd_i)`` (log-normal: asymmetric,
    never reaching 0).

    Parameters
    ----------
    frf
        Nonparametric estimates (:func:`frf_closed_loop`).
    gear_ratio
        N, known.
    params
        Covariance and ``fit_dl`` (default :class:`FitParams`).
    band
        Lines used [Hz].
    initial
        Starting values (default :func:`initial_guess`).

    Returns
    -------
    PhysicalFit

    Raises
    ------
    IdentificationError
        If there are fewer residuals than parameters or the fit is singular.
    """
    params = params or FitParams()
    sel = (frf.freq >= band[0]) & (frf.freq <= band[1])
    freq = frf.freq[sel]
    weighted = _weighted_residuals(frf, sel)
    names = FITTED + (("dl",) if params.fit_dl else ())
    start = dict(initial_guess(frf, gear_ratio) if initial is None else initial)
    dl_unit = start["dj"]
    x0 = np.concatenate([np.log([start[p] for p in FITTED]), [0.0] if params.fit_dl else []])
    if 4 * len(freq) <= len(x0):
        raise IdentificationError(
            f"{4 * len(freq)} residuals cannot determine {len(x0)} parameters: too few lines"
        )

    def values_of(x: FloatArray) -> dict[str, float]:
        v = {k: float(y) for k, y in zip(FITTED, np.exp(x[: len(FITTED)]), strict=True)}
        v["dl"] = float(x[-1] * dl_unit) if params.fit_dl else 0.0
        return v

    def residuals(x: FloatArray) -> FloatArray:
        models = joint_models(model_params(values_of(x), gear_ratio), frf.dt)
        return weighted(*model_response(models, freq))

    x, e, jac, converged = _least_squares(residuals, x0, 5000)
    try:
        log_cov, s2 = _covariance(jac, e, params.covariance)
    except np.linalg.LinAlgError:
        raise IdentificationError(
            "the physical fit is singular: the data do not determine every parameter"
        ) from None
    m_res, n_par = jac.shape
    tq = float(scipy.stats.t.ppf(0.975, m_res - n_par))
    sd = np.sqrt(np.diag(log_cov))
    values = values_of(x)
    ci = {
        nm: (float(np.exp(x[i] - tq * sd[i])), float(np.exp(x[i] + tq * sd[i])))
        for i, nm in enumerate(FITTED)
    }
    rel_se = {nm: float(sd[i]) for i, nm in enumerate(FITTED)}
    if params.fit_dl:
        half = float(tq * sd[-1] * dl_unit)
        ci["dl"] = (values["dl"] - half, values["dl"] + half)
        rel_se["dl"] = float(sd[-1] * dl_unit / abs(values["dl"])) if values["dl"] else math.inf
    return PhysicalFit(
        gear_ratio=float(gear_ratio),
        names=names,
        values=values,
        log_cov=log_cov,
        ci95=ci,
        rel_se=rel_se,
        chi2_red=s2,
        covariance=params.covariance,
        n_residuals=m_res,
        converged=converged,
        residuals=e,
    )


#: Coefficient names of the general LTI model of :func:`fit_lti`.
LTI_COEFFICIENTS = ("a0", "a1", "a2", "b0", "b1", "b2", "c0", "c1")


def lti_coefficients(values: Mapping[str, float], gear_ratio: float) -> dict[str, float]:
    """The general model's coefficients of a physical model (eqs. 34-35, 39-40).

    ``P_mu = (b2 s^2 + b1 s + b0) / (s D(s))``, ``P_lu = (c1 s + c0) / (s D(s))``,
    ``D(s) = s^3 + a2 s^2 + a1 s + a0``: eqs. 34-35 divided by ``Jm Jl``.
    """
    n = gear_ratio
    jm, jl, kj, dj, dm = (values[p] for p in FITTED)
    dl = values.get("dl", 0.0)
    jj = jm * jl
    jd = jm * (dj + dl) + jl * (dj / n**2 + dm)  # eq. 39
    jk = jm * kj + jl * kj / n**2 + (dj + dl) * dm + dj * dl / n**2  # eq. 40
    return {
        "a0": kj * (dm + dl / n**2) / jj,
        "a1": jk / jj,
        "a2": jd / jj,
        "b0": kj / jj,
        "b1": (dj + dl) / jj,
        "b2": jl / jj,
        "c0": kj / (n * jj),
        "c1": dj / (n * jj),
    }


#: Diagonal similarity scaling of the general model's companion form (about one decade of
#: the joint's time scale per state): its coefficients span many decades otherwise.
_LTI_SCALE = np.array([1.0, 1e-2, 1e-4, 1e-6])


def lti_response(
    coefficients: Mapping[str, float], freq: FloatArray, dt: float
) -> tuple[ComplexArray, ComplexArray]:
    """``(P_mu, P_lu)`` of the ZOH general model of :func:`lti_coefficients` at ``freq``.

    Evaluated in state space (the scaled companion form, python-control's ZOH): its
    zero-pole form would need the ZOH's sampling zeros, which the companion form's
    tiny ``B_d`` entries make the zero solvers lose.
    """
    c = coefficients
    s = _LTI_SCALE
    a = np.zeros((4, 4))
    a[0, 1] = a[1, 2] = a[2, 3] = 1.0
    a[3, 1:] = [-c["a0"], -c["a1"], -c["a2"]]
    rows = np.array([[c["b0"], c["b1"], c["b2"], 0.0], [c["c0"], c["c1"], 0.0, 0.0]])
    sys = ct.ss(
        a * s[None, :] / s[:, None],
        np.array([[0.0], [0.0], [0.0], [1.0]]) / s[:, None],
        rows * s[None, :],
        np.zeros((2, 1)),
    )
    z = np.exp(2j * np.pi * np.asarray(freq, dtype=float) * dt)
    response = np.asarray(ct.c2d(sys, dt, method="zoh")(z), dtype=np.complex128)
    return response[0, 0], response[1, 0]


@dataclass(frozen=True)
class LTIFit:
    """The general LTI fit of one joint and its comparison with the physical fit.

    Attributes
    ----------
    coefficients
        ``a0 .. c1`` of :func:`lti_coefficients` [SI].
    chi2, chi2_physical
        Sums of squared weighted residuals of the general and the physical fit.
    dof_extra
        Extra free coefficients of the general model.
    p_value
        ``P(chi2_dof > chi2_physical - chi2)``: a small value says the physical structure
        misses something the data resolve.
    modes
        Anti-resonance and resonance of the general model: ``(f [Hz], damping ratio)`` of
        the complex zero pair of ``P_mu`` and of the complex pole pair.
    dt
        Sample time of the data [s].
    """

    coefficients: Mapping[str, float]
    chi2: float
    chi2_physical: float
    dof_extra: int
    p_value: float
    modes: Mapping[str, tuple[float, float]]
    dt: float

    def response(self, freq: FloatArray) -> tuple[ComplexArray, ComplexArray]:
        """``(P_mu, P_lu)`` at ``freq`` [Hz] (:func:`lti_response`)."""
        return lti_response(self.coefficients, freq, self.dt)


def _complex_pair(roots: ComplexArray) -> tuple[float, float]:
    """``(f [Hz], zeta)`` of the largest complex pair among ``roots``."""
    cplx = roots[np.abs(roots.imag) > 1e-9]
    if len(cplx) == 0:
        return (math.nan, math.nan)
    r = cplx[np.argmax(np.abs(cplx))]
    w = abs(r)
    return (float(w / (2 * np.pi)), float(-r.real / w))


def modes_of(coefficients: Mapping[str, float]) -> dict[str, tuple[float, float]]:
    """Anti-resonance (zeros of ``P_mu``) and resonance (poles) of a general model."""
    c = coefficients
    zeros = np.asarray(np.roots([c["b2"], c["b1"], c["b0"]]), dtype=np.complex128)
    poles = np.asarray(np.roots([1.0, c["a2"], c["a1"], c["a0"]]), dtype=np.complex128)
    return {"anti_resonance": _complex_pair(zeros), "resonance": _complex_pair(poles)}


def fit_lti(
    frf: FRF, physical: PhysicalFit, *, band: tuple[float, float] = (0.0, math.inf)
) -> LTIFit:
    """General fourth-order LTI fit of both FRFs: the check of the physical structure.

    ``P_mu = (b2 s^2 + b1 s + b0) / (s D(s))``, ``P_lu = (c1 s + c0) / (s D(s))``,
    ``D = s^3 + a2 s^2 + a1 s + a0``: any two-output model with the rigid-body integrator,
    a common fourth-order denominator and the relative degrees of eqs. 34-35 (2 and 3).
    Eight coefficients, against the physical model's five, which impose ``c0 = b0 / N``,
    ``c1 = b1 / N`` (with ``dl = 0``) and tie the denominator to the numerators (eqs.
    39-40). Same weighted residuals as :func:`fit_physical`, log-parametrized, started at
    the physical fit. If the physical structure holds, ``chi2_physical - chi2`` is about
    chi-square distributed with 3 degrees of freedom (a likelihood-ratio test, the
    weights taken as exact).
    """
    sel = (frf.freq >= band[0]) & (frf.freq <= band[1])
    freq = frf.freq[sel]
    weighted = _weighted_residuals(frf, sel)
    start = lti_coefficients(physical.values, physical.gear_ratio)
    x0 = np.log([start[k] for k in LTI_COEFFICIENTS])

    def coefficients_of(x: FloatArray) -> dict[str, float]:
        return {k: float(v) for k, v in zip(LTI_COEFFICIENTS, np.exp(x), strict=True)}

    def residuals(x: FloatArray) -> FloatArray:
        return weighted(*lti_response(coefficients_of(x), freq, frf.dt))

    e0 = residuals(x0)
    x, e, _, _ = _least_squares(residuals, x0, 20000)
    chi2, chi2_phys = float(e @ e), float(e0 @ e0)
    extra = len(LTI_COEFFICIENTS) - len(physical.names)
    coefficients = coefficients_of(x)
    return LTIFit(
        coefficients=coefficients,
        chi2=chi2,
        chi2_physical=chi2_phys,
        dof_extra=extra,
        p_value=float(scipy.stats.chi2.sf(max(chi2_phys - chi2, 0.0), extra)),
        modes=modes_of(coefficients),
        dt=frf.dt,
    )


# ============================================================================ outputs
def _yaml_float(v: float) -> str:
    """A float literal ROS 2 and YAML 1.1 both read as a double (``80.0``, ``3.1e+04``)."""
    text = f"{v:.6g}" if 1e-3 <= abs(v) < 1e5 or v == 0.0 else f"{v:.6e}"
    return text if any(c in text for c in ".en") else text + ".0"


def model_yaml(fits: Sequence[PhysicalFit], *, source: str = "") -> str:
    """The ``/**`` ``model:`` section of a hilc parameter file, one list entry per joint.

    The layout is that of ``config/hilc.yaml``: paste the ``model:`` block into its
    ``/**`` ``ros__parameters``, or pass the file as a second ``--params-file`` (rcl
    merges it over the first). Each value's comment gives its unit and 95 % interval.
    """
    lines = [
        "# Nominal model of eqs. 34-40 identified from the rig (identify)"
        + (f": {source}" if source else ""),
        "/**:",
        "  ros__parameters:",
        "    model:",
    ]
    for name in ("gear_ratio", *FITTED, "dl"):
        if name == "gear_ratio":
            values = [f.gear_ratio for f in fits]
            note = "known, not fitted"
        else:
            values = [f.values[name] for f in fits]
            if all(name in f.ci95 for f in fits):
                note = ", ".join(
                    f"95 % CI [{_yaml_float(f.ci95[name][0])}, {_yaml_float(f.ci95[name][1])}]"
                    for f in fits
                )
            else:
                note = "fixed, not fitted"
        entry = f"      {name}: [{', '.join(_yaml_float(v) for v in values)}]"
        lines.append(f"{entry:<44}# {UNITS[name]}, {note}")
    return "\n".join(lines) + "\n"


# ============================================================================ pipeline
@dataclass(frozen=True)
class IdentTrial:
    """A recorded identification trial, as the identifier needs it.

    Attributes
    ----------
    timeline
        The trial's timeline.
    torque, motor, load
        Applied torque ``u`` [N m], encoder angles [rad], ``(n_joints, n)``.
    excitation
        The excitation ``r`` (the recorded feedforward torque) [N m], ``(n_joints, n)``.
    source
        Where it came from (for reports).

    Raises
    ------
    IdentificationError
        If the arrays differ in shape, hold non-finite values in the measured periods, the
        trial is too short, or ``r`` is zero or does not repeat with the period (then it is
        not an identification trial).
    """

    timeline: Timeline
    torque: FloatArray
    motor: FloatArray
    load: FloatArray
    excitation: FloatArray
    source: str = ""

    def __post_init__(self) -> None:
        where = self.source or "identification trial"
        shapes = {a.shape for a in (self.torque, self.motor, self.load, self.excitation)}
        if len(shapes) != 1 or self.torque.ndim != 2:
            raise IdentificationError(
                f"{where}: expected torque, motor, load and excitation of one shape "
                f"(n_joints, n_samples), got {sorted(shapes)}"
            )
        tl = self.timeline
        m = tl.measured
        n = self.torque.shape[1]
        if m.stop > n:
            raise IdentificationError(
                f"{where}: too short: {n} samples, the measured periods need {m.stop} "
                f"(lead-in {tl.lead_in} + {tl.periods} periods of {tl.period} samples)"
            )
        for name in ("torque", "motor", "load", "excitation"):
            if not np.all(np.isfinite(getattr(self, name)[:, m])):
                raise IdentificationError(
                    f"{where}: {name} has missing or non-finite samples in the measured periods"
                )
        r = self.excitation[:, m].reshape(self.excitation.shape[0], tl.periods, tl.period)
        scale = float(np.max(np.abs(r)))
        if scale == 0.0:
            raise IdentificationError(
                f"{where}: not an identification trial: the feedforward torque is zero over "
                "the measured periods"
            )
        repeat = float(np.max(np.abs(r - r[:, :1])))
        if repeat > 1e-9 * scale:
            raise IdentificationError(
                f"{where}: not an identification trial: the feedforward torque does not "
                f"repeat every {tl.period} samples over the measured periods (differs by "
                f"{repeat:.3g} N m)"
            )
        bad = tl.detection[(tl.detection < 1) | (tl.detection >= tl.period // 2)]
        if len(bad):
            raise IdentificationError(
                f"{where}: detection bins {bad.tolist()} outside 1..{tl.period // 2 - 1}"
            )

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return int(self.torque.shape[0])

    @classmethod
    def of_record(
        cls, excitation: Excitation | Timeline, record: TrialRecord, source: str = ""
    ) -> IdentTrial:
        """From a trial run offline (:func:`hilc_core.runner.run_trial`); ``r`` is the
        record's feedforward torque."""
        timeline = excitation.timeline if isinstance(excitation, Excitation) else excitation
        d = record.data
        return cls(timeline, d.torque, d.motor, d.load, record.feedforward.torque, source)

    def frf(self, joint: int = 0, smoothing: int = 3) -> FRF:
        """The FRFs of one joint (:func:`frf_closed_loop`)."""
        return frf_closed_loop(
            self.timeline,
            self.torque[joint],
            self.motor[joint],
            self.load[joint],
            self.excitation[joint],
            smoothing,
        )

    def safety(self, joint: int, limits: SafetyParams, torque_limit: float) -> SafetyReport:
        """The recorded extremes of one joint (:func:`safety_report`)."""
        return safety_report(
            self.timeline,
            self.torque[joint],
            self.motor[joint],
            self.load[joint],
            limits,
            torque_limit,
        )


@dataclass(frozen=True)
class JointIdentification:
    """What :func:`identify` found for one joint."""

    frf: FRF
    physical: PhysicalFit
    lti: LTIFit | None


def _finite(x: float) -> float | None:
    """``x``, or None if it is not finite (JSON has no NaN or infinity)."""
    return float(x) if math.isfinite(x) else None


@dataclass(frozen=True)
class ParameterRow:
    """One identified parameter, and the truth beside it when it is known.

    Attributes
    ----------
    joint
        Joint name.
    name, unit
        Parameter and unit.
    value
        Estimate.
    ci95
        95 % interval.
    rel_se
        Relative standard error.
    true
        True value (simulation), or None.
    """

    joint: str
    name: str
    unit: str
    value: float
    ci95: tuple[float, float]
    rel_se: float
    true: float | None = None

    @property
    def error(self) -> float | None:
        """Relative error ``value / true - 1``, or None (no truth, or a true value of 0)."""
        return None if not self.true else self.value / self.true - 1.0

    @property
    def inside(self) -> bool | None:
        """Whether the true value is inside the 95 % interval, or None."""
        return None if self.true is None else self.ci95[0] <= self.true <= self.ci95[1]

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (a non-finite figure as None)."""
        return {
            "joint": self.joint,
            "parameter": self.name,
            "unit": self.unit,
            "value": self.value,
            "ci95": list(self.ci95),
            "rel_se": _finite(self.rel_se),
            "true": self.true,
            "error": self.error,
            "inside": self.inside,
        }


@dataclass(frozen=True)
class IdentificationResult:
    """The identified nominal model of every joint.

    Attributes
    ----------
    joints
        One :class:`JointIdentification` per joint.
    joint_names
        The joints' names.
    sources
        The trials it came from.
    """

    joints: tuple[JointIdentification, ...]
    joint_names: tuple[str, ...]
    sources: tuple[str, ...] = ()

    @property
    def model(self) -> ModelParams:
        """The identified model, every joint (what the learner takes as nominal)."""
        fits = [j.physical for j in self.joints]
        return ModelParams(
            **{
                name: tuple(f.gear_ratio if name == "gear_ratio" else f.values[name] for f in fits)
                for name in ("gear_ratio", *FITTED, "dl")
            }
        )

    def yaml(self) -> str:
        """The ``/**`` ``model:`` section (:func:`model_yaml`)."""
        return model_yaml([j.physical for j in self.joints], source=", ".join(self.sources))

    def rows(self, true: ModelParams | None = None) -> list[ParameterRow]:
        """Every fitted parameter of every joint, against ``true`` when given."""
        out = []
        for j, (name, res) in enumerate(zip(self.joint_names, self.joints, strict=True)):
            fit = res.physical
            for p in fit.names:
                out.append(
                    ParameterRow(
                        joint=name,
                        name=p,
                        unit=UNITS[p],
                        value=fit.values[p],
                        ci95=fit.ci95[p],
                        rel_se=fit.rel_se[p],
                        true=None if true is None else float(getattr(true, p)[j]),
                    )
                )
        return out

    def to_dict(self, true: ModelParams | None = None) -> dict[str, Any]:
        """Plain JSON types: parameters (against ``true``), fit figures, the LTI check."""
        joints = []
        for name, res in zip(self.joint_names, self.joints, strict=True):
            fit, lti = res.physical, res.lti
            joints.append(
                {
                    "joint": name,
                    "chi2_red": fit.chi2_red,
                    "n_residuals": fit.n_residuals,
                    "covariance": fit.covariance,
                    "converged": fit.converged,
                    "lines": len(res.frf.freq),
                    "lti": None
                    if lti is None
                    else {
                        "coefficients": dict(lti.coefficients),
                        "chi2": lti.chi2,
                        "chi2_physical": lti.chi2_physical,
                        "dof_extra": lti.dof_extra,
                        "p_value": lti.p_value,
                        "modes": {k: [_finite(x) for x in v] for k, v in lti.modes.items()},
                    },
                }
            )
        return {
            "schema": "hilc.identified/1",
            "sources": list(self.sources),
            "parameters": [r.to_dict() for r in self.rows(true)],
            "joints": joints,
        }

    def report(self, true: ModelParams | None = None) -> str:
        """A plain-text table (with the errors against ``true`` when given)."""
        lines = []
        for name, res in zip(self.joint_names, self.joints, strict=True):
            fit = res.physical
            lines.append(
                f"joint {name}: chi2_red {fit.chi2_red:.2f} over {fit.n_residuals} residuals "
                f"({len(res.frf.freq)} lines), covariance {fit.covariance}"
            )
            for row in (r for r in self.rows(true) if r.joint == name):
                text = (
                    f"  {row.name:3s} {row.value:12.6g} {row.unit:9s} 95% CI "
                    f"[{row.ci95[0]:.6g}, {row.ci95[1]:.6g}] (+-{100 * row.rel_se:.2f} %)"
                )
                if row.true is not None:
                    where = "inside" if row.inside else "OUTSIDE"
                    error = "" if row.error is None else f": {100 * row.error:+.3f} %"
                    text += f"  true {row.true:.6g}{error}, {where}"
                lines.append(text)
            if res.lti is not None:
                lti = res.lti
                modes = ", ".join(
                    f"{k} {f:.3f} Hz / zeta {z:.4f}" for k, (f, z) in lti.modes.items()
                )
                lines.append(
                    f"  general LTI fit: chi2 {lti.chi2:.1f} against {lti.chi2_physical:.1f} "
                    f"({lti.dof_extra} more coefficients, p = {lti.p_value:.2g}); {modes}"
                )
        return "\n".join(lines)


def identify(
    trials: Sequence[IdentTrial],
    gear_ratios: Sequence[float],
    params: FitParams | None = None,
    joint_names: Sequence[str] | None = None,
) -> IdentificationResult:
    """Identify each joint's nominal model from identification trials.

    Per joint: :func:`frf_closed_loop` of every trial, concatenated (:func:`combine`),
    :func:`fit_physical` with the joint's known gear ratio, and :func:`fit_lti` if
    :attr:`FitParams.general`.

    Parameters
    ----------
    trials
        One or more identification trials of the same joints.
    gear_ratios
        Known gear ratio of each joint.
    params
        The fit's options (default :class:`FitParams`).
    joint_names
        The joints' names (default ``joint<i>``).

    Raises
    ------
    IdentificationError
        If there is no trial, the trials have different joints, or a fit fails.
    """
    params = params or FitParams()
    if not trials:
        raise IdentificationError("no identification trial given")
    n_joints = trials[0].n_joints
    if any(t.n_joints != n_joints for t in trials) or len(gear_ratios) != n_joints:
        raise IdentificationError(
            f"expected every trial and the gear ratios for {n_joints} joint(s), got trials of "
            f"{sorted({t.n_joints for t in trials})} and {len(gear_ratios)} gear ratio(s)"
        )
    names = tuple(joint_names or (f"joint{j + 1}" for j in range(n_joints)))
    joints = []
    for j in range(n_joints):
        frf = combine([t.frf(j, params.smoothing) for t in trials])
        phys = fit_physical(frf, gear_ratios[j], params)
        joints.append(
            JointIdentification(frf, phys, fit_lti(frf, phys) if params.general else None)
        )
    return IdentificationResult(tuple(joints), names, tuple(t.source for t in trials))


__all__ = [
    "FITTED",
    "FRF",
    "LTI_COEFFICIENTS",
    "TIMELINE_SCHEMA",
    "UNITS",
    "Excitation",
    "ExcitationParams",
    "FitParams",
    "IdentTrial",
    "IdentificationError",
    "IdentificationParams",
    "IdentificationResult",
    "JointIdentification",
    "LTIFit",
    "ParameterRow",
    "PhysicalFit",
    "SafetyParams",
    "SafetyReport",
    "Timeline",
    "combine",
    "design_excitation",
    "fit_lti",
    "fit_physical",
    "frf_closed_loop",
    "identify",
    "initial_guess",
    "lti_coefficients",
    "lti_response",
    "model_params",
    "model_response",
    "model_yaml",
    "modes_of",
    "predict_trial",
    "safety_report",
    "te_compatible_velocity",
]
