"""Monotonic convergence of the two ILC stages in the frequency domain (Theorem 1, Fig. 6).

Theorem 1 (eq. 9): the ILC ``u_k+1 = Q (u_k + L e_k)`` of a system ``e_k = -P_eu u_k + r``
converges monotonically and exponentially if ``beta = ||Q (I - L P_eu)|| < 1``. For the
two stages of Fig. 1, with the true plant ``P`` and the nominal model ``P̂`` evaluated at
``z = exp(j w T)``, ``Sp = 1 / (1 + C Pmu)`` and ``Ŝp = 1 / (1 + C P̂mu)``:

* reference ILC (eqs. 17-20): ``P_eu,r = P̂mu^-1 Pu Sp Ŝp^-1`` (eq. 17) and
  ``L_r = P̂u^-1 P̂mu`` (eq. 19), so ``L_r P_eu,r = P̂u^-1 Pu Sp Ŝp^-1`` and::

      beta_r(w) = |Q_r (1 - P̂u^-1 Pu Sp Ŝp^-1)|                          (20)

* torque ILC (eqs. 21-27): ``P_eu,u = (P̂u C Pmu + Pu) Sp`` (eq. 25) and
  ``L_u = P̂u^-1`` (eq. 26), so ``1 - L_u P_eu,u = (1 + C Pmu - C Pmu - P̂u^-1 Pu) Sp``::

      beta_u(w) = |Q_u (1 - Pu P̂u^-1) Sp|                                (27)

* once the torque ILC makes the inner plant follow ``P̂u`` (eq. 31)::

      beta_r(w) ~ |Q_r (1 - Sp Ŝp^-1)|                                   (31)

``P̂u = P̂lu`` (and ``Pu = Plu``) for the (L) variants, ``P̂mu`` (``Pmu``) for (M). The
scalar (one joint) system is treated joint by joint, so the norm of eq. 9 is the
``H_inf`` norm: ``beta = sup_w beta(w)``, and for any signal over the infinite horizon
``||Q (1 - L P_eu) x||_2 <= beta ||x||_2`` (Parseval). The frequency responses come from
:class:`~hilc_core.models.DiscreteModel` (ZOH, the models the learner inverts) and
python-control (the discrete C(z) of :class:`~hilc_core.controller.FeedbackController`);
Q is :meth:`~hilc_core.qfilter.ZeroPhaseLowPass.frequency_response` (``|Q1|^2``).

For ``P̂u = P̂mu`` the two coincide: ``1 - Pmu Sp / (P̂mu Ŝp) = (1 - Pmu P̂mu^-1) Sp``.

The formulas hold for a stable feedback loop only (``Sp`` is then the operator the
trial applies); :func:`make_loop` therefore also computes the closed-loop poles, and
every result says whether the loop was stable. Theorem 1 bounds the infinite-horizon
operator; on finite trials the learner's start taper and end extension
(:mod:`hilc_core.ilc`) make the last samples of a trial behave differently.

Numerics: the models are evaluated in zero-pole-gain form. Polynomial (transfer
function) evaluation of models with four poles near ``z = 1`` loses most digits at low
frequency (python-control's ``feedback`` of the ``tf`` forms errs by ~1e-2 in ``Sp``
here); only C(z), of second order, is evaluated from its polynomial.

Uncertainty (Fig. 6): :func:`uncertainty_analysis` evaluates the betas for a set of
*true* plants (every corner of a +-50 % box on the dynamic parameters, plus seeded random
points inside it) while the nominal model stays at the configured one, and reports the
worst case per frequency and the sup per sample. :func:`plot_fig6` draws the analogue of
Fig. 6.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import control as ct
import numpy as np
from numpy.typing import NDArray
from scipy import linalg, optimize

from .controller import Controller, delayed, make_controller
from .ilc import ILCParams, Setting, Variant, parse_setting
from .models import JointModels, joint_models, perturbed, sign_corners, state_space
from .params import DYNAMIC_PARAMETERS, CommonParams, FeedbackParams, ModelParams
from .qfilter import ZeroPhaseLowPass, design_q
from .types import ComplexArray, FloatArray

#: Default number of frequencies of the analysis grid.
DEFAULT_N_FREQUENCIES = 1000
#: Lowest frequency of the default grid [Hz] (0.1 rad/s, the left edge of Fig. 6).
DEFAULT_F_MIN_HZ = 0.1 / (2.0 * np.pi)
#: The grid stops this fraction below the Nyquist frequency (Q1 has its zeros at z = -1).
_NYQUIST_FRACTION = 0.999


def default_frequencies(dt: float, n: int = DEFAULT_N_FREQUENCIES) -> FloatArray:
    """Log-spaced analysis frequencies from 0.1 rad/s to just below Nyquist [Hz].

    Parameters
    ----------
    dt
        Sample time T [s].
    n
        Number of frequencies.

    Returns
    -------
    ndarray
        Frequencies [Hz], shape ``(n,)``, increasing.
    """
    return np.geomspace(DEFAULT_F_MIN_HZ, _NYQUIST_FRACTION * 0.5 / dt, n)


@dataclass(frozen=True)
class LoopResponse:
    """One plant (true or nominal) in the loop of Fig. 1, at ``z = exp(j 2 pi f T)``.

    Attributes
    ----------
    freq_hz
        Frequencies [Hz], shape ``(n,)``.
    pmu, plu
        ZOH Pmu (torque -> motor angle, eq. 34) and Plu (torque -> load angle, eq. 35)
        [rad/(N m)].
    c
        Feedback controller C(z) [N m/rad].
    sensitivity
        ``Sp = 1 / (1 + C Pmu)``, the sensitivity defined with eq. 15 [-].
    max_pole_radius
        Largest ``|z|`` of the closed-loop poles (roots of ``1 + C Pmu``).
    """

    freq_hz: FloatArray
    pmu: ComplexArray
    plu: ComplexArray
    c: ComplexArray
    sensitivity: ComplexArray
    max_pole_radius: float

    @property
    def stable(self) -> bool:
        """Whether the feedback loop is asymptotically stable (every pole inside |z| = 1)."""
        return self.max_pole_radius < 1.0

    def pu(self, variant: Variant) -> ComplexArray:
        """``Pu``: Plu for the (L) variants, Pmu for (M)."""
        return self.plu if variant == "L" else self.pmu


@dataclass(frozen=True)
class Loop:
    """One plant's discrete models under the feedback C, ready for frequency responses.

    Attributes
    ----------
    models
        ZOH Pmu and Plu (:func:`hilc_core.models.joint_models`).
    controller
        C(z) (:meth:`hilc_core.controller.FeedbackController.transfer_function`).
    max_pole_radius
        Largest ``|z|`` of the closed-loop poles, the roots of ``1 + C Pmu``.
    """

    models: JointModels
    controller: ct.TransferFunction
    max_pole_radius: float

    @property
    def stable(self) -> bool:
        """Whether the feedback loop is asymptotically stable."""
        return self.max_pole_radius < 1.0

    def response(self, freq_hz: FloatArray) -> LoopResponse:
        """Pmu, Plu, C and Sp at ``freq_hz`` [Hz] (below Nyquist)."""
        freq_hz = np.asarray(freq_hz, dtype=float)
        z = np.exp(2j * np.pi * freq_hz * self.models.pmu.dt)
        c = np.asarray(self.controller(z), dtype=np.complex128).reshape(freq_hz.shape)
        pmu = self.models.pmu.frequency_response(freq_hz)
        plu = self.models.plu.frequency_response(freq_hz)
        return LoopResponse(freq_hz, pmu, plu, c, 1.0 / (1.0 + c * pmu), self.max_pole_radius)


def make_loop(
    model: ModelParams, feedback: FeedbackParams, dt: float, joint: int = 0, delay: int = 0
) -> Loop:
    """Discretize one plant (ZOH) and close the motor-side loop with C (Euler).

    Parameters
    ----------
    model
        Plant parameters (true or nominal).
    feedback
        The feedback controller's configuration.
    dt
        Sample time T [s].
    joint
        Joint index.
    delay
        Samples of the command path beyond lockstep's (``CommonParams.loop_delay``): the
        loop closes through ``C z^-delay`` (:func:`hilc_core.controller.delayed`).

    Returns
    -------
    Loop
        The models, C(z) (delayed) and the closed loop's largest pole radius.
    """
    models = joint_models(model, dt, joint)
    c_tf = delayed(make_controller(feedback, dt).transfer_function(joint), delay)
    return Loop(models, c_tf, _closed_loop_radius(c_tf, models.pmu.tf()))


def lti_loop(models: JointModels, controller: Controller, joint: int = 0) -> Loop:
    """The loop of user models (e.g. :meth:`JointModels.from_lti`) under any controller.

    The same :class:`Loop` as :func:`make_loop` builds from parameters, for
    :func:`beta_curves` with models and controllers given as LTI objects.
    """
    c_tf = controller.transfer_function(joint)
    return Loop(models, c_tf, _closed_loop_radius(c_tf, models.pmu.tf()))


def _closed_loop_radius(c_tf: ct.TransferFunction, p_tf: ct.TransferFunction) -> float:
    """Largest pole radius of the loop ``C P``: roots of ``den_C den_P + num_C num_P``.

    The characteristic polynomial of ``1 / (1 + C P)`` (what ``control.feedback`` forms),
    without building the interconnected system (this runs once per uncertainty sample).
    """

    def coeffs(tf: ct.TransferFunction, which: str) -> FloatArray:
        return np.asarray(getattr(tf, which)[0][0], dtype=float)

    char = np.polyadd(
        np.polymul(coeffs(c_tf, "den_list"), coeffs(p_tf, "den_list")),
        np.polymul(coeffs(c_tf, "num_list"), coeffs(p_tf, "num_list")),
    )
    return float(np.max(np.abs(np.roots(char))))


def loop_response(
    model: ModelParams,
    feedback: FeedbackParams,
    dt: float,
    freq_hz: FloatArray,
    joint: int = 0,
    delay: int = 0,
) -> LoopResponse:
    """Frequency responses of one plant under the motor-side feedback C.

    Shorthand for ``make_loop(model, feedback, dt, joint, delay).response(freq_hz)``.
    """
    return make_loop(model, feedback, dt, joint, delay).response(freq_hz)


@dataclass(frozen=True)
class BetaCurves:
    """``|beta_r|``, ``|beta_u|`` and eq. 31 over frequency, for one true/nominal pair.

    Attributes
    ----------
    variant
        ``"L"`` (``P̂u = P̂lu``) or ``"M"`` (``P̂u = P̂mu``).
    freq_hz
        Frequencies [Hz].
    beta_r
        ``|Q_r (1 - P̂u^-1 Pu Sp Ŝp^-1)|``, eq. 20 [-].
    beta_u
        ``|Q_u (1 - Pu P̂u^-1) Sp|``, eq. 27 [-].
    beta_r_approx
        ``|Q_r (1 - Sp Ŝp^-1)|``, eq. 31 [-].
    stable
        Whether the true plant's feedback loop is stable (else the curves mean nothing).
    """

    variant: Variant
    freq_hz: FloatArray
    beta_r: FloatArray
    beta_u: FloatArray
    beta_r_approx: FloatArray
    stable: bool


def beta_curves(
    true: LoopResponse,
    nominal: LoopResponse,
    q_r: FloatArray,
    q_u: FloatArray,
    variant: Variant,
) -> BetaCurves:
    """Eqs. 20, 27 and 31 at every frequency.

    Parameters
    ----------
    true, nominal
        The true plant's and the nominal model's responses, on the same frequencies.
    q_r, q_u
        ``Q_r(e^jwT)``, ``Q_u(e^jwT)`` (real, zero phase) at those frequencies.
    variant
        Which nominal model the learning filters invert: ``"L"`` or ``"M"``.

    Returns
    -------
    BetaCurves
        The three magnitudes per frequency.
    """
    if not np.array_equal(true.freq_hz, nominal.freq_hz):
        raise ValueError("true and nominal responses must be on the same frequencies")
    ratio_u = true.pu(variant) / nominal.pu(variant)  # P̂u^-1 Pu
    ratio_s = true.sensitivity / nominal.sensitivity  # Sp Ŝp^-1
    beta_r = np.abs(q_r * (1.0 - ratio_u * ratio_s))
    beta_u = np.abs(q_u * (1.0 - ratio_u) * true.sensitivity)
    beta_r_approx = np.abs(q_r * (1.0 - ratio_s))
    return BetaCurves(variant, true.freq_hz, beta_r, beta_u, beta_r_approx, true.stable)


def _q_filter(ilc: ILCParams, dt: float) -> ZeroPhaseLowPass:
    """The learner's Q (``Q_r = Q_u``, as :func:`hilc_core.ilc.make_learner` builds it)."""
    return ilc.q_filter(dt)


@dataclass(frozen=True)
class SettingBeta:
    """The convergence rates of one setting's stages for one true plant (eq. 9).

    Attributes
    ----------
    setting
        The ILC setting.
    beta_r, beta_u
        ``sup_w |beta_r|`` (eq. 20) and ``sup_w |beta_u|`` (eq. 27) [-], or None for a
        stage the setting does not run.
    freq_r_hz, freq_u_hz
        Frequency where each sup is attained [Hz], or None.
    stable
        Whether the true plant's feedback loop is stable.
    """

    setting: Setting
    beta_r: float | None
    beta_u: float | None
    freq_r_hz: float | None
    freq_u_hz: float | None
    stable: bool


def _refined_sup(
    evaluate: Callable[[FloatArray], FloatArray], freq_hz: FloatArray
) -> tuple[float, float]:
    """``(sup, argsup)`` of a curve: grid maximum, refined between its neighbours.

    ``evaluate`` maps frequencies [Hz] to the curve's values.
    """
    curve = evaluate(freq_hz)
    i = int(np.argmax(curve))
    best_f, best = float(freq_hz[i]), float(curve[i])
    lo, hi = float(freq_hz[max(i - 1, 0)]), float(freq_hz[min(i + 1, len(freq_hz) - 1)])
    if hi > lo:
        res = optimize.minimize_scalar(
            lambda x: -float(evaluate(np.array([np.exp(x)]))[0]),
            bounds=(np.log(lo), np.log(hi)),
            method="bounded",
            options={"xatol": 1e-8},
        )
        if -float(res.fun) > best:
            best_f, best = float(np.exp(res.x)), -float(res.fun)
    return best, best_f


def setting_beta(
    setting: Setting | str,
    true_model: ModelParams,
    common: CommonParams,
    ilc: ILCParams | None = None,
    nominal_model: ModelParams | None = None,
    freq_hz: FloatArray | None = None,
    joint: int = 0,
) -> SettingBeta:
    """``beta = sup_w |.|`` of eq. 20 and/or eq. 27 for a setting's update law (eq. 9).

    The sup is taken on ``freq_hz`` and refined by a bounded scalar search between the
    neighbours of the grid maximum.

    Parameters
    ----------
    setting
        The setting (or its key, e.g. ``"refilc_l"``): its reference variant selects
        ``P̂u`` of eq. 20, its torque variant that of eq. 27.
    true_model
        The true plant's parameters.
    common
        Sample time, feedback and (unless ``nominal_model`` is given) the nominal model.
    ilc
        Q filter configuration (default :class:`~hilc_core.ilc.ILCParams`).
    nominal_model
        The nominal model the learner inverts (default ``common.model``).
    freq_hz
        Frequencies [Hz] (default :func:`default_frequencies`).
    joint
        Joint index.

    Returns
    -------
    SettingBeta
        The rates of the stages the setting runs.
    """
    setting = parse_setting(setting) if isinstance(setting, str) else setting
    ilc = ILCParams() if ilc is None else ilc
    nominal_model = common.model if nominal_model is None else nominal_model
    dt = common.dt
    freq_hz = default_frequencies(dt) if freq_hz is None else np.asarray(freq_hz, dtype=float)
    q = _q_filter(ilc, dt)
    true = make_loop(true_model, common.feedback, dt, joint, common.loop_delay)
    nominal = make_loop(nominal_model, common.feedback, dt, joint, common.loop_delay)

    def curves(f: FloatArray, variant: Variant) -> BetaCurves:
        qf = q.frequency_response(f)
        return beta_curves(true.response(f), nominal.response(f), qf, qf, variant)

    beta_r = beta_u = freq_r = freq_u = None
    ref, trq = setting.reference, setting.torque
    if ref is not None:
        beta_r, freq_r = _refined_sup(lambda f: curves(f, ref).beta_r, freq_hz)
    if trq is not None:
        beta_u, freq_u = _refined_sup(lambda f: curves(f, trq).beta_u, freq_hz)
    return SettingBeta(setting, beta_r, beta_u, freq_r, freq_u, true.stable)


def uncertainty_directions(
    n_random: int = 64,
    seed: int = 0,
    parameters: tuple[str, ...] = DYNAMIC_PARAMETERS,
) -> FloatArray:
    """Weights of the uncertainty samples: every corner of the box, then random points.

    Parameters
    ----------
    n_random
        Number of random points, uniform in ``[-1, 1]^p``.
    seed
        Seed of :func:`numpy.random.default_rng` (the same seed gives the same points).
    parameters
        The parameters the box spans (``p`` of them).

    Returns
    -------
    ndarray
        Shape ``(2**p + n_random, p)``: weights in [-1, 1]; sample ``i`` scales parameter
        ``parameters[j]`` by ``1 + weights[i, j] * magnitude``
        (:func:`hilc_core.models.perturbed`). The corners come first, in
        :func:`hilc_core.models.sign_corners` order.
    """
    corners = np.array([[c[name] for name in parameters] for c in sign_corners(parameters)])
    rng = np.random.default_rng(seed)
    random = rng.uniform(-1.0, 1.0, size=(n_random, len(parameters)))
    return np.asarray(np.vstack([corners, random]), dtype=float)


@dataclass(frozen=True)
class UncertaintyResult:
    """The betas of one variant over a set of true plants (Fig. 6).

    The nominal model is fixed; sample ``i`` is the true plant
    ``perturbed(nominal, magnitude, dict(zip(parameters, weights[i])))``.

    Attributes
    ----------
    variant
        ``"L"`` or ``"M"`` (which nominal model ``P̂u`` the learning filters invert).
    magnitude
        Relative size of the uncertainty box (0.5 for +-50 %).
    parameters
        Names of the perturbed parameters.
    weights
        Per-sample weights in [-1, 1], shape ``(n_samples, len(parameters))``.
    freq_hz
        Frequencies [Hz], shape ``(n_freq,)``.
    beta_r, beta_u, beta_r_approx
        Worst case (max over the samples) per frequency of eqs. 20, 27, 31 [-].
    best_beta_r, best_beta_u
        Best case (min over the samples) per frequency of eqs. 20 and 27 [-].
    sup_beta_r, sup_beta_u, sup_beta_r_approx
        Per sample, the max over the frequency grid [-], shape ``(n_samples,)``.
    stable
        Per sample, whether the true plant's feedback loop is stable.
    """

    variant: Variant
    magnitude: float
    parameters: tuple[str, ...]
    weights: FloatArray
    freq_hz: FloatArray
    beta_r: FloatArray
    beta_u: FloatArray
    beta_r_approx: FloatArray
    best_beta_r: FloatArray
    best_beta_u: FloatArray
    sup_beta_r: FloatArray
    sup_beta_u: FloatArray
    sup_beta_r_approx: FloatArray
    stable: NDArray[np.bool_]

    @property
    def n_samples(self) -> int:
        """Number of true plants evaluated."""
        return int(self.weights.shape[0])

    @property
    def holds_r(self) -> NDArray[np.bool_]:
        """Per sample, Theorem 1's condition for the reference ILC: ``sup |beta_r| < 1``."""
        return np.asarray(self.sup_beta_r < 1.0)

    @property
    def holds_u(self) -> NDArray[np.bool_]:
        """Per sample, Theorem 1's condition for the torque ILC: ``sup |beta_u| < 1``."""
        return np.asarray(self.sup_beta_u < 1.0)

    @property
    def holds(self) -> bool:
        """Whether eqs. 20 and 27 both hold, with a stable loop, for every sample."""
        return bool(np.all(self.holds_r & self.holds_u & self.stable))

    def direction(self, i: int) -> dict[str, float]:
        """Sample ``i``'s direction, as :func:`hilc_core.models.perturbed` takes it."""
        return {name: float(w) for name, w in zip(self.parameters, self.weights[i], strict=True)}


def uncertainty_analysis(
    common: CommonParams,
    ilc: ILCParams | None = None,
    magnitude: float = 0.5,
    n_random: int = 64,
    seed: int = 0,
    parameters: tuple[str, ...] = DYNAMIC_PARAMETERS,
    variants: Sequence[Variant] = ("L", "M"),
    nominal_model: ModelParams | None = None,
    freq_hz: FloatArray | None = None,
    joint: int = 0,
) -> dict[Variant, UncertaintyResult]:
    """Eqs. 20, 27 and 31 over a box of parametric uncertainty of the true plant (Fig. 6).

    Every corner of the box ``1 +- magnitude`` on ``parameters`` and ``n_random`` seeded
    random points inside it are taken as the *true* plant; the nominal model (the one the
    learner inverts) stays at ``nominal_model``. Each true plant is discretized once and
    shared by the variants; frequencies are vectorized.

    Parameters
    ----------
    common
        Sample time, feedback and (unless ``nominal_model`` is given) the nominal model.
    ilc
        Q filter configuration (default :class:`~hilc_core.ilc.ILCParams`).
    magnitude
        Relative size of the box (0.5: +-50 %, as Fig. 6).
    n_random
        Random samples besides the ``2**len(parameters)`` corners.
    seed
        Seed of the random samples.
    parameters
        Parameters perturbed (default: the dynamic ones, ``jm jl kj dj dm dl``).
    variants
        Nominal models ``P̂u`` to analyse: ``"L"`` (P̂lu) and/or ``"M"`` (P̂mu).
    nominal_model
        The nominal model (default ``common.model``).
    freq_hz
        Frequencies [Hz] (default :func:`default_frequencies`).
    joint
        Joint index.

    Returns
    -------
    dict
        Variant -> :class:`UncertaintyResult`.
    """
    ilc = ILCParams() if ilc is None else ilc
    nominal_model = common.model if nominal_model is None else nominal_model
    dt = common.dt
    freq_hz = default_frequencies(dt) if freq_hz is None else np.asarray(freq_hz, dtype=float)
    q = _q_filter(ilc, dt).frequency_response(freq_hz)
    nominal = make_loop(nominal_model, common.feedback, dt, joint, common.loop_delay).response(
        freq_hz
    )
    weights = uncertainty_directions(n_random, seed, parameters)
    n_s, n_f = weights.shape[0], freq_hz.shape[0]
    curves = {v: np.empty((3, n_s, n_f)) for v in variants}
    stable = np.empty(n_s, dtype=bool)
    for i, w in enumerate(weights):
        direction = dict(zip(parameters, (float(x) for x in w), strict=True))
        true_model = perturbed(nominal_model, magnitude, direction)
        true = make_loop(true_model, common.feedback, dt, joint, common.loop_delay).response(
            freq_hz
        )
        stable[i] = true.stable
        for v in variants:
            b = beta_curves(true, nominal, q, q, v)
            curves[v][:, i] = (b.beta_r, b.beta_u, b.beta_r_approx)
    results: dict[Variant, UncertaintyResult] = {}
    for v in variants:
        r, u, a = curves[v]
        results[v] = UncertaintyResult(
            variant=v,
            magnitude=magnitude,
            parameters=tuple(parameters),
            weights=weights,
            freq_hz=freq_hz,
            beta_r=r.max(axis=0),
            beta_u=u.max(axis=0),
            beta_r_approx=a.max(axis=0),
            best_beta_r=r.min(axis=0),
            best_beta_u=u.min(axis=0),
            sup_beta_r=r.max(axis=1),
            sup_beta_u=u.max(axis=1),
            sup_beta_r_approx=a.max(axis=1),
            stable=stable.copy(),
        )
    return results


@dataclass(frozen=True)
class RobustQ:
    """A robust Q design: the highest cutoffs for which Theorem 1 holds over a set.

    For ``Q = |Q1|^2`` with Q1 a Butterworth low-pass of fixed order, ``|Q(f)|`` grows with
    the cutoff at every frequency, so ``sup_w |Q (.)|`` over a set of true plants is
    monotonic in the cutoff and bisection finds the highest one below 1.

    Attributes
    ----------
    magnitude
        The declared uncertainty: every corner of the box ``1 +- magnitude`` on the dynamic
        parameters and seeded random points inside it are the true plants.
    n_plants
        True plants evaluated.
    q_r_cutoff_hz, q_u_cutoff_hz
        The highest cutoff (at most the configured one) for which eq. 20, respectively
        eq. 27, stays below 1 for every plant [Hz]; None if not even ``f_min_hz`` does
        (or the stage does not run).
    beta_r_sup, beta_u_sup
        ``sup`` over the plants and frequencies of eqs. 20 and 27 with the *configured*
        cutoff [-], or None for a stage the setting does not run.
    all_stable
        Whether every true plant's feedback loop is stable (else nothing holds).
    gamma_r_best
        The reference gain of eq. 33 (on :data:`GAMMA_GRID`) that minimizes
        ``sup |Q_r (1 - gamma_r L_r P_eu,r)|`` over the set with the configured Q_r, or
        None without reference ILC. A gain below 1 turns ``1 - G`` into
        ``1 - gamma G``: where ``Re G > 0`` that is inside the unit circle for
        ``gamma < 2 Re G / |G|^2``, so a model error that breaks eq. 20 at gain 1 (a phase
        error of G near the loop's lightly damped pair) may not break it at gain 1/2.
    beta_r_at_gamma
        That minimum [-].
    """

    magnitude: float
    n_plants: int
    q_r_cutoff_hz: float | None
    q_u_cutoff_hz: float | None
    beta_r_sup: float | None
    beta_u_sup: float | None
    all_stable: bool
    gamma_r_best: float | None = None
    beta_r_at_gamma: float | None = None

    @property
    def holds_u(self) -> bool:
        """Whether eq. 27 < 1 holds over the set with the configured Q_u."""
        return self.all_stable and self.beta_u_sup is not None and self.beta_u_sup < 1.0

    @property
    def holds_r(self) -> bool:
        """Whether eq. 20 < 1 holds over the set with the configured Q_r."""
        return self.all_stable and self.beta_r_sup is not None and self.beta_r_sup < 1.0


def _highest_cutoff(
    weight: FloatArray,
    freq_hz: FloatArray,
    order: int,
    dt: float,
    f_max: float,
    f_min: float,
    tol_hz: float,
) -> float | None:
    """Largest cutoff in ``[f_min, f_max]`` with ``max_f |Q_c(f)| weight(f) < 1``."""

    def holds(cutoff: float) -> bool:
        q = design_q(cutoff, order, dt).frequency_response(freq_hz)
        return bool(np.max(q * weight) < 1.0)

    if holds(f_max):
        return f_max
    if not holds(f_min):
        return None
    lo, hi = f_min, f_max
    while hi - lo > tol_hz:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if holds(mid) else (lo, mid)
    return lo


@functools.lru_cache(maxsize=64)
def robust_q(
    common: CommonParams,
    ilc: ILCParams,
    magnitude: float,
    nominal_model: ModelParams | None = None,
    n_random: int = 0,
    seed: int = 0,
    f_min_hz: float = 1.0,
    tol_hz: float = 0.05,
    joint: int = 0,
) -> RobustQ:
    """The robust Q design over a declared uncertainty set (Theorem 1, eqs. 20 and 27).

    Parameters
    ----------
    common
        Sample time, feedback and (unless ``nominal_model`` is given) the nominal model.
    ilc
        The setting (which stages and variants run), the configured cutoff (the upper
        bound of the search) and Q1's order.
    magnitude
        Relative size of the declared uncertainty box.
    nominal_model
        The learner's nominal model (default ``common.model``).
    n_random, seed
        Random true plants besides the corners (:func:`uncertainty_directions`).
    f_min_hz
        Lowest cutoff considered [Hz].
    tol_hz
        Bisection tolerance [Hz].
    joint
        Joint index.

    Returns
    -------
    RobustQ
        The cutoffs and the sups at the configured cutoff.

    Notes
    -----
    Cached (the arguments are frozen): a learner is built per run, the set costs ~64 ZOH
    discretizations.
    """
    setting = parse_setting(ilc.setting)
    nominal_model = common.model if nominal_model is None else nominal_model
    dt = common.dt
    freq = default_frequencies(dt)
    nominal = _fast_response(nominal_model, common.feedback, dt, freq, joint, common.loop_delay)
    weights = uncertainty_directions(n_random, seed)
    w_r = np.zeros_like(freq)
    w_u = np.zeros_like(freq)
    g_r: list[ComplexArray] = []
    stable = nominal.stable
    for w in weights:
        direction = dict(zip(DYNAMIC_PARAMETERS, (float(x) for x in w), strict=True))
        true = _fast_response(
            perturbed(nominal_model, magnitude, direction),
            common.feedback,
            dt,
            freq,
            joint,
            common.loop_delay,
        )
        stable = stable and true.stable
        if setting.reference is not None:
            v = setting.reference
            g = true.pu(v) / nominal.pu(v) * true.sensitivity / nominal.sensitivity
            g_r.append(g)
            w_r = np.maximum(w_r, np.abs(1.0 - g))  # eq. 20 without Q
        if setting.torque is not None:
            v = setting.torque
            ratio = true.pu(v) / nominal.pu(v)
            w_u = np.maximum(w_u, np.abs((1.0 - ratio) * true.sensitivity))  # eq. 27
    q = _q_filter(ilc, dt).frequency_response(freq)

    def design(active: bool, weight: FloatArray) -> tuple[float | None, float | None]:
        if not active or not stable:
            return None, float(np.max(q * weight)) if active else None
        cutoff = _highest_cutoff(weight, freq, ilc.q_order, dt, ilc.q_cutoff_hz, f_min_hz, tol_hz)
        return cutoff, float(np.max(q * weight))

    q_r, beta_r = design(setting.reference is not None, w_r)
    q_u, beta_u = design(setting.torque is not None, w_u)
    gamma_r, beta_at = None, None
    if g_r:
        # eq. 33's gain inside eq. 20: sup |Q_r (1 - gamma_r L_r P_eu,r)| over the set
        g = np.stack(g_r)
        sups = [float(np.max(q * np.abs(1.0 - gamma * g))) for gamma in GAMMA_GRID]
        best = int(np.argmin(sups))
        gamma_r, beta_at = float(GAMMA_GRID[best]), sups[best]
    return RobustQ(magnitude, len(weights), q_r, q_u, beta_r, beta_u, stable, gamma_r, beta_at)


#: The reference gains searched by :func:`robust_q` (eq. 33's gamma_r).
GAMMA_GRID = np.round(np.arange(0.05, 1.0001, 0.05), 2)


def _fast_response(
    model: ModelParams,
    feedback: FeedbackParams,
    dt: float,
    freq_hz: FloatArray,
    joint: int,
    delay: int = 0,
) -> LoopResponse:
    """Pmu, Plu, C, Sp of one plant from its ZOH state space (one matrix exponential).

    The resolvent ``C (zI - Ad)^-1 Bd`` is evaluated by linear solves, which keeps the
    digits near ``z = 1`` that polynomial evaluation loses; the closed-loop poles are the
    eigenvalues of the discrete loop's state matrix. Equal to :meth:`Loop.response` to
    rounding (tested), at a fraction of its cost (it runs once per plant of the set).
    """
    a = np.asarray(state_space(model, joint).A, dtype=float)
    b = np.asarray(state_space(model, joint).B, dtype=float)[:, :1]
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n], m[:n, n:] = a * dt, b * dt
    e = linalg.expm(m)
    ad, bd = e[:n, :n], e[:n, n:]
    z = np.exp(2j * np.pi * np.asarray(freq_hz, dtype=float) * dt)
    x = np.linalg.solve(z[:, None, None] * np.eye(n) - ad, np.broadcast_to(bd, (len(z), n, 1)))
    pmu, plu = x[:, 0, 0], x[:, 2, 0]
    c_tf = delayed(make_controller(feedback, dt).transfer_function(joint), delay)
    c = np.asarray(c_tf(z), dtype=np.complex128).reshape(z.shape)
    ctrl = ct.ss(c_tf)
    ac, bc, cc, dc = (np.asarray(v, dtype=float) for v in (ctrl.A, ctrl.B, ctrl.C, ctrl.D))
    c_m = np.zeros((1, n))
    c_m[0, 0] = 1.0
    a_cl = np.block([[ad - bd @ dc @ c_m, bd @ cc], [-bc @ c_m, ac]])
    radius = float(np.max(np.abs(np.linalg.eigvals(a_cl))))
    freq = np.asarray(freq_hz, dtype=float)
    return LoopResponse(freq, pmu, plu, c, 1.0 / (1.0 + c * pmu), radius)


__all__ = [
    "DEFAULT_F_MIN_HZ",
    "DEFAULT_N_FREQUENCIES",
    "BetaCurves",
    "Loop",
    "LoopResponse",
    "RobustQ",
    "SettingBeta",
    "UncertaintyResult",
    "beta_curves",
    "default_frequencies",
    "loop_response",
    "lti_loop",
    "make_loop",
    "robust_q",
    "setting_beta",
    "uncertainty_analysis",
    "uncertainty_directions",
]
