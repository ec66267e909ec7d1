"""The hybrid two-stage ILC: reference ILC, torque ILC, and their iteration-varying gains.

Notation (Fig. 1). ``q_ld``: desired load trajectory; ``q_md = F1 q_ld = P̂mu P̂lu^-1 q_ld``
(eq. 5); ``qmd_bar = q_md + r_q``: the motor reference the controller tracks;
``tau_ln = F2 qmd_bar = P̂mu^-1 qmd_bar`` (eq. 6); ``tau_nl``: the torque ILC's
feedforward; the controller applies ``u = C(qmd_bar - q_m) + tau_ln + tau_nl``, and
``mu = u - tau_nl`` is the input of the inner plant.

Between trials k and k+1 (eqs. 32-33)::

    tau_nl,k+1 = Q_u (tau_nl,k + gamma_u,k L_u e_p,k),   L_u = P̂u^-1
    r_q,k+1    = Q_r (r_q,k    + gamma_r,k L_r e_k),     L_r = P̂u^-1 P̂mu

with ``e_k = q_d - q_k`` (eq. 17) and ``e_p,k = P̂u mu_k - q_k`` (eq. 21); ``P̂u = P̂lu`` for
the (L) variants and ``P̂mu`` for (M).

Numerical choices (each addresses a pitfall of SCENARIO.md):

* ``L_u e_p = mu - P̂u^-1 q`` is computed in that form: ``e_p`` itself runs the nominal
  plant (which has an integrator) open loop and drifts by orders of magnitude.
* The model-following error the gains (eqs. 32-33), the diagnostics and the report use is
  the drift-free ``e_p,cl = Ŝp e_p = P̂u Ŝp L_u e_p`` of :mod:`hilc_core.following`: the
  inner plant's deviation from ``P̂u`` as the nominal feedback loop sees it. Eq. 21's
  open-loop ``e_p`` is kept in the diagnostics (``e_p_open_loop``) as evidence only.
* The trial's end: every signal, measured or learned, is extended past the end by
  holding its last value (the joint rests after a trial) for ``extension`` samples, the
  acausal filters run over the extended horizon, and the result is cut back to the
  trial. The learner stores its updates over the trial only: an update stored beyond
  the end could not act on any measured error, and would accumulate trial after trial
  and leak back into the trial through Q (the pitfall of naive updates at the end).
* ``Q (x + L y) = Q x + L (Q y)`` (LTI operators commute): Q is applied before the
  learning filter, so the inverse never differentiates the edge of the held extension or
  the unfiltered quantization steps.
* Start taper (the trial's start): both updates are multiplied by a raised-cosine ramp
  from 0 at t = 0 to 1 at ``start_ramp`` (before the first move), so the next trial
  starts exactly at rest: no reference step and no torque step at t = 0.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from .config import ConfigError, param
from .controller import delayed, make_controller
from .following import FollowingFilters, following_errors, following_filters
from .inversion import RationalFilter, apply_rows, inverse_of
from .models import JointModels, nominal_models
from .monitor import MonitorEvent, growing
from .params import CommonParams, ModelParams
from .qfilter import ZeroPhaseLowPass, check_rolloff, design_q, zero_phase
from .trajectory import desired_trajectory, prepare_reference, reference_array
from .types import FloatArray

Variant = Literal["L", "M"]


@dataclass(frozen=True)
class Setting:
    """Which ILC stages run, and with which nominal model.

    Attributes
    ----------
    reference
        Reference ILC variant (eq. 33), or None.
    torque
        Torque ILC variant (eq. 32), or None.
    """

    reference: Variant | None
    torque: Variant | None

    @property
    def name(self) -> str:
        """The paper's name, e.g. ``RefILC(L)+TrqILC(M)``."""
        parts = []
        if self.reference:
            parts.append(f"RefILC({self.reference})")
        if self.torque:
            parts.append(f"TrqILC({self.torque})")
        return "+".join(parts) or "no learning"

    @property
    def key(self) -> str:
        """Configuration key, e.g. ``refilc_l+trqilc_m``."""
        parts = []
        if self.reference:
            parts.append(f"refilc_{self.reference.lower()}")
        if self.torque:
            parts.append(f"trqilc_{self.torque.lower()}")
        return "+".join(parts) or "none"


#: The settings of the paper's comparison, plus TrqILC(M) alone and no learning.
SETTINGS: dict[str, Setting] = {
    s.key: s
    for s in (
        Setting(None, None),
        Setting("L", None),
        Setting("M", None),
        Setting(None, "M"),
        Setting(None, "L"),
        Setting("L", "M"),
        Setting("L", "L"),
    )
}


def parse_setting(text: str) -> Setting:
    """A setting from its key (``refilc_l+trqilc_l``) or paper name (``RefILC(L)+TrqILC(L)``)."""
    wanted = text.strip().lower().replace(" ", "")
    for setting in SETTINGS.values():
        if wanted in (setting.key, setting.name.lower().replace(" ", "")):
            return setting
    raise ConfigError(
        f"setting: expected one of {', '.join(SETTINGS)} (or the paper's names such as "
        f"RefILC(L)+TrqILC(L)), got {text!r}"
    )


#: The configurable gain rules (``ilc.gain_rule``); the floored one is floored only where
#: Theorem 1 holds for the torque ILC (:func:`make_learner`).
GAIN_RULES = ("paper", "theorem1", "floored", "fixed")


@dataclass(frozen=True)
class ILCParams:
    """The learner's configuration (the ``learner`` node's ``ilc`` parameters)."""

    setting: str = param(
        "refilc_l+trqilc_l",
        "ILC setting: " + ", ".join(SETTINGS),
        choices=tuple(SETTINGS),
    )
    q_cutoff_hz: float = param(30.0, "cutoff of Q1 for Q_r = Q_u = Q1(z^-1) Q1(z) [Hz] [P]", lo=0.0)
    q_order: int = param(
        4, "Butterworth order of Q1; must roll off faster than P̂u^-1 grows", lo=1, hi=12
    )
    start_ramp: float = param(
        0.2, "raised-cosine ramp of the updates from t = 0 [s] (before the first move)", lo=0.0
    )
    extension: int = param(
        600, "held samples past the trial's end over which the filters run", lo=0, hi=100000
    )
    gain_scope: str = param(
        "trial",
        "hybrid gains from the norm over all joints (trial, as eq. 32's sum over outputs: "
        "the joints couple, each joint's gains depend on every joint's error) or per joint "
        "(joint: each joint learns as it would alone)",
        choices=("trial", "joint"),
    )
    gain_rule: str = param(
        "theorem1",
        "hybrid gain rule: paper (eqs. 32-33's example on the drift-free e_p), theorem1 (the "
        "same with gamma_u floored where Theorem 1's beta_u < 1 holds over the declared "
        "uncertainty, at 2 (1 - gamma_r*), gamma_r* the reference gain minimizing eq. 20's "
        "sup over it), floored (the floor is gain_floor), fixed (gamma_u = gain_floor)",
        choices=GAIN_RULES,
    )
    gain_floor: float = param(
        0.5,
        "floor of gamma_u of the floored rule, and gamma_u of the fixed rule [-]",
        lo=0.0,
        hi=1.0,
    )
    uncertainty: float = param(
        0.15,
        "declared relative uncertainty of the nominal model's dynamic parameters (a box "
        "1 +- u on jm jl kj dj dm dl): Theorem 1 is checked over it [-]",
        lo=0.0,
        hi=0.9,
    )
    q_design: str = param(
        "fixed",
        "Q_r, Q_u cutoffs: fixed (q_cutoff_hz) or robust (the highest cutoff up to "
        "q_cutoff_hz for which Theorem 1 holds over the declared uncertainty)",
        choices=("fixed", "robust"),
    )
    monitor: str = param(
        "freeze",
        "divergence monitor: fallback (back to the best trial's arrays, Q_r narrowed to the "
        "robust cutoff), freeze (keep the best trial's arrays), off",
        choices=("fallback", "freeze", "off"),
    )
    monitor_window: int = param(
        3, "trials over which the monitor looks for growth of the load error", lo=2, hi=50
    )
    monitor_growth: float = param(
        1.3,
        "the monitor acts when the load RMS has risen in every trial of the window and is "
        "this many times the best so far [-]",
        lo=1.0,
    )
    q_sos: tuple[float, ...] = param(
        [],
        "a Q1 of your own instead of the Butterworth: second-order sections at dt, six "
        "numbers [b0, b1, b2, a0, a1, a2] per section (e.g. scipy.signal.cheby2(..., "
        "output='sos'))",
    )
    max_reference_change: float = param(
        0.0,
        "bound on how much the motor reference qmd_bar may change from one trial to the "
        "next, at any sample [rad] (0: none); where an update exceeds it, that joint's "
        "update is scaled down (its shape kept) and the scale is reported",
        lo=0.0,
    )
    max_torque_change: float = param(
        0.0,
        "bound on how much the feedforward torque tau_ff may change from one trial to the "
        "next, at any sample [N m] (0: none); scaled down as the reference's",
        lo=0.0,
    )
    rolloff: str = param(
        "error",
        "a Q that does not roll off faster than P̂lu^-1, P̂mu^-1 grow (|Q L| above 2 x "
        "cutoff not below its cutoff value): error or warn",
        choices=("error", "warn"),
    )

    def __post_init__(self) -> None:
        parse_setting(self.setting)
        if len(self.q_sos) % 6:
            raise ConfigError(
                f"q_sos: expected six numbers per second-order section, got {len(self.q_sos)}"
            )

    def q_filter(self, dt: float) -> ZeroPhaseLowPass:
        """The configured Q: the user's ``q_sos`` if given, else the Butterworth Q1 of
        ``q_order`` at ``q_cutoff_hz`` (:mod:`hilc_core.qfilter`)."""
        if self.q_sos:
            return zero_phase(np.reshape(np.asarray(self.q_sos, dtype=float), (-1, 6)), dt)
        return design_q(self.q_cutoff_hz, self.q_order, dt)


#: A gain rule maps (sum_j ||e_p,k(j)||^2, sum_j ||e_p,1(j)||^2) -> (gamma_u, gamma_r).
GainRule = Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray]]


def paper_gains(ep_norm_sq: FloatArray, ep1_norm_sq: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The hybrid gains suggested with eqs. 32-33.

    ``gamma_u,k = min(4 sum_j ||e_p,k(j)||^2 / sum_j ||e_p,1(j)||^2, 1)``,
    ``gamma_r,k = 1 - gamma_u,k / 2``.
    """
    ratio = np.divide(ep_norm_sq, ep1_norm_sq, out=np.zeros_like(ep_norm_sq), where=ep1_norm_sq > 0)
    gamma_u = np.minimum(4.0 * ratio, 1.0)
    return gamma_u, 1.0 - 0.5 * gamma_u


def floored_gains(floor: float | FloatArray, rule: GainRule = paper_gains) -> GainRule:
    """``rule`` with ``gamma_u >= floor`` (and ``gamma_r = 1 - gamma_u / 2``, eq. 33's pairing).

    Theorem 1 (eq. 9) with ``beta_u < 1`` (eq. 27) says that the torque ILC converges with
    any gain in (0, 1]: ``||Q_u (1 - gamma L_u P_eu,u)|| <= (1 - gamma) + gamma beta_u < 1``
    for ``|Q_u| <= 1``. Where it holds over the declared uncertainty there is no reason to
    switch the torque ILC off as ``e_p`` falls, and every reason not to: the reference
    ILC's condition is the relaxed eq. 31 only while the torque ILC keeps the inner plant
    following ``P̂u``.
    """

    def gains(ep_norm_sq: FloatArray, ep1_norm_sq: FloatArray) -> tuple[FloatArray, FloatArray]:
        gamma_u, _ = rule(ep_norm_sq, ep1_norm_sq)
        gamma_u = np.maximum(gamma_u, floor)
        return gamma_u, 1.0 - 0.5 * gamma_u

    return gains


def fixed_gains(gamma_u: float) -> GainRule:
    """Constant ``gamma_u`` and ``gamma_r = 1 - gamma_u / 2`` (the comparison rule)."""

    def gains(ep_norm_sq: FloatArray, ep1_norm_sq: FloatArray) -> tuple[FloatArray, FloatArray]:
        g = np.full_like(ep_norm_sq, gamma_u, dtype=float)
        return g, 1.0 - 0.5 * g

    return gains


@dataclass(frozen=True)
class RobustDesign:
    """Theorem 1 over the declared uncertainty, as :func:`make_learner` used it.

    Attributes
    ----------
    uncertainty
        The declared relative uncertainty (``ILCParams.uncertainty``).
    beta_r_sup, beta_u_sup
        ``sup`` of eqs. 20 and 27 over the set with the configured Q [-], or None for a
        stage that does not run.
    q_r_robust_hz, q_u_robust_hz
        The highest cutoffs for which they stay below 1 [Hz], or None.
    q_r_hz, q_u_hz
        The cutoffs the learner uses from the start [Hz].
    floor_active
        Whether the floored gain rules' floor applies (Theorem 1 holds for the torque ILC).
    gamma_r_best
        The reference gain minimizing eq. 20's sup over the set (None without reference
        ILC), and ``beta_r_at_gamma`` that minimum.
    """

    uncertainty: float
    beta_r_sup: float | None
    beta_u_sup: float | None
    q_r_robust_hz: float | None
    q_u_robust_hz: float | None
    q_r_hz: float
    q_u_hz: float
    floor_active: bool
    gamma_r_best: float | None = None
    beta_r_at_gamma: float | None = None


@dataclass(frozen=True)
class Learner:
    """Everything the between-trial update needs, precomputed from the configuration.

    Signals are ``(n_joints, n)`` arrays; ``n_ext = n_samples + extension``.

    Attributes
    ----------
    setting
        The ILC setting.
    dt
        Sample time [s].
    n_samples
        Samples of a trial.
    q_ld, q_md
        Desired load and motor trajectories over the extended horizon [rad] (eq. 5).
    pmu_inv
        P̂mu^-1 per joint (F2, eq. 6).
    lr
        L_r per joint (eq. 19), or None without reference ILC.
    pu, pu_inv
        P̂u and P̂u^-1 per joint for the torque ILC (eqs. 21, 26), or None.
    qr, qu
        The Q filters.
    window
        Start taper over the extended horizon.
    gain_rule
        An explicit hybrid gain rule, or None for the configured one (:attr:`rule`).
    gain_scope
        ``"trial"`` (one gain from all joints) or ``"joint"``.
    lead_in
        Samples at rest prepended to the user's trajectory (the user's ``t = 0`` is this
        sample of the trial; :func:`hilc_core.trajectory.prepare_reference`).
    following
        The filters of the drift-free model-following error per joint
        (:mod:`hilc_core.following`), or None without torque ILC.
    monitor, monitor_window, monitor_growth
        The divergence monitor's configuration (:class:`ILCParams`).
    design_inputs
        What :attr:`design` is computed from (the declared uncertainty is a box on the
        physical parameters), or None (a nominal model given as transfer functions).
    gain_mode, gain_floor
        ``ILCParams.gain_rule`` and ``gain_floor`` (:attr:`rule`).
    max_reference_change, max_torque_change
        The bounds on the change of the arrays from one trial to the next [rad, N m]
        (0: none; :func:`bounded_change`).
    """

    setting: Setting
    dt: float
    n_samples: int
    q_ld: FloatArray
    q_md: FloatArray
    pmu_inv: tuple[RationalFilter, ...]
    lr: tuple[RationalFilter, ...] | None
    pu: tuple[RationalFilter, ...] | None
    pu_inv: tuple[RationalFilter, ...] | None
    qr: ZeroPhaseLowPass
    qu: ZeroPhaseLowPass
    window: FloatArray
    gain_rule: GainRule | None = None
    gain_scope: str = "trial"
    following: tuple[FollowingFilters, ...] | None = None
    monitor: str = "off"
    monitor_window: int = 3
    monitor_growth: float = 1.3
    design_inputs: tuple[CommonParams, ILCParams, ModelParams] | None = None
    gain_mode: str = "paper"
    gain_floor: float = 0.5
    lead_in: int = 0
    max_reference_change: float = 0.0
    max_torque_change: float = 0.0

    @property
    def designs(self) -> tuple[RobustDesign | None, ...]:
        """Theorem 1 over the declared uncertainty per joint (None where nothing needs it).

        Evaluated on first use (``robust_q`` caches it), so that a learner node starts
        without the ~64 discretizations per joint the set costs.
        """
        if self.design_inputs is None:
            return (None,) * self.n_joints
        return tuple(_robust_design(*self.design_inputs, j) for j in range(self.n_joints))

    @property
    def design(self) -> RobustDesign | None:
        """Joint 0's :attr:`designs` entry."""
        return self.designs[0]

    @property
    def rule(self) -> GainRule:
        """The hybrid gain rule in force: the explicit one, else the configured one.

        The floored rules floor each joint's ``gamma_u`` by that joint's Theorem 1 (0 where
        eq. 27 fails over the declared set: the paper's rule there).
        """
        if self.gain_rule is not None:
            return self.gain_rule
        if self.gain_mode == "fixed":
            return fixed_gains(self.gain_floor)
        if self.gain_mode == "paper":
            return paper_gains
        floors = np.zeros(self.n_joints)
        for j, d in enumerate(self.designs):
            if d is None or not d.floor_active:
                continue
            if self.gain_mode == "floored":
                floors[j] = self.gain_floor
            elif d.gamma_r_best is not None:
                floors[j] = min(1.0, 2.0 * (1.0 - d.gamma_r_best))
        return floored_gains(floors) if np.any(floors > 0.0) else paper_gains

    @property
    def qr_narrow(self) -> ZeroPhaseLowPass | None:
        """The Q_r the divergence monitor narrows to (the lowest joint's robust cutoff over
        the declared uncertainty; Q is shared by the joints), or None if it cannot narrow
        (no reference ILC, or no cutoff holds for some joint)."""
        cutoffs = [
            None if d is None or d.q_r_robust_hz is None else min(d.q_r_robust_hz, d.q_r_hz)
            for d in self.designs
        ]
        if any(c is None for c in cutoffs):
            return None
        return design_q(min(c for c in cutoffs if c is not None), self.qr.order, self.dt)

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return int(self.q_ld.shape[0])

    @property
    def n_ext(self) -> int:
        """Samples of the extended horizon."""
        return int(self.q_ld.shape[1])


def _rows(filters: tuple[RationalFilter, ...], x: FloatArray, before: str = "hold") -> FloatArray:
    return apply_rows(filters, x, "hold" if before == "hold" else "zero")


def make_learner(
    common: CommonParams,
    ilc: ILCParams,
    model: ModelParams | None = None,
    gain_rule: GainRule | None = None,
    *,
    models: Sequence[JointModels] | None = None,
    reference: ArrayLike | None = None,
    q: ZeroPhaseLowPass | None = None,
    pre_actuation: str | None = None,
    rolloff: str | None = None,
) -> Learner:
    """Precompute the learner for a configuration.

    Parameters
    ----------
    common
        The shared configuration (trajectory, sampling, nominal model).
    ilc
        The learner's configuration.
    model
        Nominal model to use instead of ``common.model`` (e.g. one 15 % off).
    gain_rule
        A hybrid gain rule to use instead of ``ilc.gain_rule``'s.
    models
        The discrete nominal P̂mu, P̂lu per joint, e.g. from transfer functions
        (:meth:`~hilc_core.models.JointModels.from_lti`), instead of the physical ones.
    reference
        The desired load trajectory [rad] at the sample times, ``(n_joints, n)`` or
        ``(n,)``, instead of the configured one (the planner, or ``trajectory.csv_path``);
        its length sets the trial's.
    q
        The Q filter (:func:`~hilc_core.qfilter.zero_phase` or
        :func:`~hilc_core.qfilter.design_q`) instead of the configured one
        (:meth:`ILCParams.q_filter`).
    pre_actuation
        ``"refuse"`` or ``"lead_in"`` for a trajectory that does not start at rest
        (:func:`~hilc_core.trajectory.prepare_reference`); default
        ``common.trajectory.pre_actuation``.
    rolloff
        What a Q that does not roll off faster than the inverses grow does
        (:func:`~hilc_core.qfilter.check_rolloff`): ``"error"``, ``"warn"`` or ``"off"``;
        default ``ilc.rolloff``.

    Raises
    ------
    ConfigError
        If the Q filter does not roll off faster than the inverted models grow (with
        ``rolloff="error"``), or the trajectory is invalid or needs pre-actuation that is
        refused.
    """
    setting = parse_setting(ilc.setting)
    dt = common.dt
    given_models = models is not None
    if models is None:
        models = nominal_models(common, model)
    if len(models) != common.n_joints:
        raise ConfigError(f"models: expected {common.n_joints} (one per joint), got {len(models)}")
    for j, m in enumerate(models):
        if not (np.isclose(m.pmu.dt, dt, rtol=1e-9) and np.isclose(m.plu.dt, dt, rtol=1e-9)):
            raise ConfigError(
                f"models[{j}]: expected models sampled at dt = {dt:g} s, got "
                f"{m.pmu.dt:g} s (P̂mu) and {m.plu.dt:g} s (P̂lu)"
            )
    if q is None:
        q = ilc.q_filter(dt)
    qr, qu = q, q
    design_model = _physical_model(common, model, given_models)
    if ilc.q_design == "robust" and design_model is not None:
        designs = [_robust_design(common, ilc, design_model, j) for j in range(common.n_joints)]
        if all(d is not None for d in designs):
            # one Q for all joints: the lowest joint's cutoff
            qr = design_q(min(d.q_r_hz for d in designs if d), ilc.q_order, dt)
            qu = design_q(min(d.q_u_hz for d in designs if d), ilc.q_order, dt)
    freqs = np.linspace(0.5, 0.5 / dt, 2000)
    for m in models:
        for inverted, what in ((m.plu, "P̂lu^-1"), (m.pmu, "P̂mu^-1")):
            g = 1.0 / np.abs(inverted.frequency_response(freqs))
            check_rolloff(q, g, freqs, what, ilc.rolloff if rolloff is None else rolloff)

    f1 = tuple(RationalFilter.of_model(m.pmu) * inverse_of(m.plu) for m in models)
    raw = desired_trajectory(common) if reference is None else reference
    prepared = prepare_reference(
        reference_array(raw, common.n_joints),
        f1,
        q,
        common.trajectory.pre_actuation if pre_actuation is None else pre_actuation,
    )
    n = prepared.q_ld.shape[1]
    n_ext = n + ilc.extension
    q_ld = _extend(prepared.q_ld, n_ext)
    q_md = _rows(f1, q_ld)

    pmu_inv = tuple(inverse_of(m.pmu) for m in models)

    lr = None
    if setting.reference == "L":
        lr = f1
    elif setting.reference == "M":
        lr = tuple(
            RationalFilter(np.zeros(0, complex), np.zeros(0, complex), 1.0, 0, dt) for _ in models
        )
    pu = pu_inv = following = None
    if setting.torque is not None:
        chosen = [m.plu if setting.torque == "L" else m.pmu for m in models]
        pu = tuple(RationalFilter.of_model(c) for c in chosen)
        pu_inv = tuple(inverse_of(c) for c in chosen)
        controller = make_controller(common.feedback, dt, common.n_joints)
        # through a drive the loop closes with the command path's delay (the feedforward
        # is advanced past it: the inner plant's input is still mu at its own sample)
        following = tuple(
            following_filters(
                m, delayed(controller.transfer_function(j), common.loop_delay), setting.torque
            )
            for j, m in enumerate(models)
        )

    k_ramp = round(ilc.start_ramp / dt)
    window = np.ones(n_ext)
    if k_ramp > 0:
        ramp = np.arange(min(k_ramp, n_ext))
        window[: len(ramp)] = 0.5 - 0.5 * np.cos(np.pi * ramp / k_ramp)
    return Learner(
        setting=setting,
        dt=dt,
        n_samples=n,
        q_ld=q_ld,
        q_md=q_md,
        pmu_inv=pmu_inv,
        lr=lr,
        pu=pu,
        pu_inv=pu_inv,
        qr=qr,
        qu=qu,
        window=window,
        gain_rule=gain_rule,
        gain_scope=ilc.gain_scope,
        lead_in=prepared.lead_in,
        following=following,
        monitor=ilc.monitor,
        monitor_window=ilc.monitor_window,
        monitor_growth=ilc.monitor_growth,
        design_inputs=None if design_model is None else (common, ilc, design_model),
        gain_mode=ilc.gain_rule,
        gain_floor=ilc.gain_floor,
        max_reference_change=ilc.max_reference_change,
        max_torque_change=ilc.max_torque_change,
    )


def _physical_model(
    common: CommonParams, model: ModelParams | None, given_models: bool
) -> ModelParams | None:
    """The learner's nominal model as physical parameters, or None if it is given otherwise
    (transfer functions): the declared uncertainty is a box on the physical parameters."""
    if given_models:
        return None
    if model is not None:
        return model
    return None if common.model_lti.given else common.model


def _robust_design(
    common: CommonParams, ilc: ILCParams, model: ModelParams, joint: int = 0
) -> RobustDesign | None:
    """Theorem 1 over the declared uncertainty for one joint, where the configuration
    needs it."""
    setting = parse_setting(ilc.setting)
    needed = (
        ilc.q_design == "robust"
        or (ilc.gain_rule in ("floored", "theorem1") and setting.torque is not None)
        or (ilc.monitor == "fallback" and setting.reference is not None)
    )
    if (
        not needed
        or ilc.uncertainty <= 0.0
        or (setting.reference is None and setting.torque is None)
    ):
        return None
    # convergence imports this module (Setting, ILCParams): imported here, not at the top.
    from .convergence import robust_q

    r = robust_q(common, ilc, ilc.uncertainty, nominal_model=model, joint=joint)
    q_r = r.q_r_cutoff_hz if r.q_r_cutoff_hz is not None else ilc.q_cutoff_hz
    q_u = r.q_u_cutoff_hz if r.q_u_cutoff_hz is not None else ilc.q_cutoff_hz
    return RobustDesign(
        uncertainty=ilc.uncertainty,
        beta_r_sup=r.beta_r_sup,
        beta_u_sup=r.beta_u_sup,
        q_r_robust_hz=r.q_r_cutoff_hz,
        q_u_robust_hz=r.q_u_cutoff_hz,
        q_r_hz=q_r if ilc.q_design == "robust" else ilc.q_cutoff_hz,
        q_u_hz=q_u if ilc.q_design == "robust" else ilc.q_cutoff_hz,
        floor_active=r.holds_u,
        gamma_r_best=r.gamma_r_best,
        beta_r_at_gamma=r.beta_r_at_gamma,
    )


def _extend(x: FloatArray, n_ext: int) -> FloatArray:
    """Hold the last sample until ``n_ext`` samples (the joint rests after the trial)."""
    extra = n_ext - x.shape[-1]
    return np.concatenate([x, np.repeat(x[..., -1:], extra, axis=-1)], axis=-1)


@dataclass(frozen=True)
class LearnerState:
    """What the learner carries from one trial to the next.

    Attributes
    ----------
    next_trial_id
        Id of the trial the current arrays are for (0: the initial run).
    r_q
        Reference update r_q [rad], ``(n_joints, n_samples)``.
    tau_nl
        Torque update tau_nl [N m], ``(n_joints, n_samples)``.
    ep1_norm_sq
        ``sum_j ||e_p,1(j)||^2`` of the first learning trial per joint [rad^2], or None
        before it (the denominator of the gain rule).
    history
        Load RMS (worst joint, load encoder) of every trial since the first learned from
        [rad]; NaN for a trial the controller aborted (nothing learned from it).
    since
        Index in ``history`` from which the monitor looks for growth (after its last
        action).
    best_trial
        The trial with the lowest load RMS so far (-1 before the first).
    best_r_q, best_tau_nl
        The arrays that trial ran with, or None before the first.
    narrowed
        Whether the monitor has narrowed Q_r to the robust cutoff.
    frozen
        Whether the monitor has stopped learning (the arrays stay the best trial's).
    events
        What the monitor did, oldest first.
    """

    next_trial_id: int
    r_q: FloatArray
    tau_nl: FloatArray
    ep1_norm_sq: FloatArray | None = None
    history: tuple[float, ...] = ()
    since: int = 0
    best_trial: int = -1
    best_r_q: FloatArray | None = None
    best_tau_nl: FloatArray | None = None
    narrowed: bool = False
    frozen: bool = False
    events: tuple[MonitorEvent, ...] = ()

    @property
    def best_rms(self) -> float | None:
        """The best trial's load RMS [rad], or None before the first trial."""
        return None if self.best_trial < 0 else self.history[self.best_trial_index]

    @property
    def best_trial_index(self) -> int:
        """Index of the best trial in ``history`` (trials are learned from in order)."""
        return self.best_trial - (self.next_trial_id - len(self.history))


def initial_state(learner: Learner) -> LearnerState:
    """No learning yet: the initial run uses F1 and F2 only."""
    zeros = np.zeros((learner.n_joints, learner.n_samples))
    return LearnerState(0, zeros, zeros.copy(), None)


@dataclass(frozen=True)
class TrialData:
    """One recorded trial, as the learner sees it (no ground truth).

    Attributes
    ----------
    trial_id
        Trial number.
    motor, load
        Measured (quantized) motor and load angles [rad], ``(n_joints, n_samples)``.
    torque
        Commanded torque u [N m], ``(n_joints, n_samples)``.
    """

    trial_id: int
    motor: FloatArray
    load: FloatArray
    torque: FloatArray


@dataclass(frozen=True)
class Feedforward:
    """The arrays a trial runs with.

    Attributes
    ----------
    trial_id
        The trial they are for.
    motor_reference
        qmd_bar = q_md + r_q [rad], ``(n_joints, n_samples)``.
    torque
        tau_ff = F2 qmd_bar + tau_nl [N m], ``(n_joints, n_samples)``.
    """

    trial_id: int
    motor_reference: FloatArray
    torque: FloatArray


@dataclass(frozen=True)
class Diagnostics:
    """What one update measured (all per joint unless noted).

    Attributes
    ----------
    trial_id
        The trial these errors are of.
    e
        Tracking error of the reference ILC's output, q_d - q (eq. 17) [rad].
    load_error
        q_ld - q_l measured by the load encoder [rad].
    e_p
        Model-following error as the feedback loop sees it, ``Ŝp (P̂u mu - q)``
        (eq. 21 weighted by eq. 15's nominal sensitivity, :mod:`hilc_core.following`)
        [rad]; zeros without torque ILC.
    e_p_open_loop
        Eq. 21 literally, ``P̂u mu - q`` with the nominal model run open loop [rad]: it
        drifts (kept as evidence, used for nothing); zeros without torque ILC.
    l_u_e_p
        L_u e_p = mu - P̂u^-1 q [N m]; zeros without torque ILC.
    gamma_u, gamma_r
        The gains used for this update (eqs. 32-33), shape ``(n_joints,)``.
    ep_norm_sq
        sum_j ||e_p,k(j)||^2 [rad^2], shape ``(n_joints,)``.
    monitor
        What the divergence monitor did after this trial, or None.
    q_r_cutoff_hz
        The cutoff of the Q_r this update used [Hz].
    change_scale
        Per joint, the factor the change bounds scaled this update by (1: not bound), or
        None if no bound bound (:func:`bounded_change`).
    """

    trial_id: int
    e: FloatArray
    load_error: FloatArray
    e_p: FloatArray
    l_u_e_p: FloatArray
    gamma_u: FloatArray
    gamma_r: FloatArray
    ep_norm_sq: FloatArray
    e_p_open_loop: FloatArray | None = None
    monitor: MonitorEvent | None = None
    q_r_cutoff_hz: float | None = None
    change_scale: FloatArray | None = None

    @property
    def load_rms(self) -> FloatArray:
        """RMS of the load error per joint [rad]."""
        return np.asarray(np.sqrt(np.mean(self.load_error**2, axis=-1)))

    @property
    def load_max(self) -> FloatArray:
        """Max absolute load error per joint [rad]."""
        return np.asarray(np.max(np.abs(self.load_error), axis=-1))

    @property
    def ep_rms(self) -> FloatArray:
        """RMS of the model-following error per joint [rad]."""
        return np.asarray(np.sqrt(np.mean(self.e_p**2, axis=-1)))


def feedforward(learner: Learner, state: LearnerState) -> Feedforward:
    """The arrays of trial ``state.next_trial_id``: eqs. 5-6 plus the learned updates."""
    q_ref = learner.q_md + _extend(state.r_q, learner.n_ext)
    tau = _rows(learner.pmu_inv, q_ref)
    n = learner.n_samples
    return Feedforward(state.next_trial_id, q_ref[:, :n].copy(), tau[:, :n] + state.tau_nl)


def validate_trial(learner: Learner, trial: TrialData, state: LearnerState) -> None:
    """Raise ValueError unless ``trial`` fits the learner and is the awaited trial."""
    if trial.trial_id != state.next_trial_id:
        raise ValueError(
            f"trial id: expected {state.next_trial_id} (the trial the current arrays were "
            f"made for), got {trial.trial_id}"
        )
    shape = (learner.n_joints, learner.n_samples)
    for name in ("motor", "load", "torque"):
        x = np.asarray(getattr(trial, name))
        if x.shape != shape:
            raise ValueError(
                f"trial {trial.trial_id} {name}: expected shape {shape} (joints, samples), "
                f"got {x.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(x).all(axis=0))
        if len(bad):
            raise ValueError(
                f"trial {trial.trial_id} {name}: expected finite values, got non-finite "
                f"values at {len(bad)} sample(s), first at sample {int(bad[0])}"
            )


def update(
    trial: TrialData, state: LearnerState, learner: Learner
) -> tuple[Feedforward, LearnerState, Diagnostics]:
    """The whole between-trial update (eqs. 17, 21, 32, 33).

    Parameters
    ----------
    trial
        The finished trial (its id must be ``state.next_trial_id``).
    state
        The learner state the trial ran with.
    learner
        The precomputed learner.

    Returns
    -------
    tuple
        The next trial's arrays, the new state, and this update's diagnostics.

    Raises
    ------
    ValueError
        On arrays of the wrong shape, non-finite values or the wrong trial id; ``state``
        is not modified (it is immutable).
    """
    validate_trial(learner, trial, state)
    n, n_ext = learner.n_samples, learner.n_ext
    setting = learner.setting
    motor = np.asarray(trial.motor, dtype=float)
    load = np.asarray(trial.load, dtype=float)
    mu = np.asarray(trial.torque, dtype=float) - state.tau_nl
    load_error = learner.q_ld[:, :n] - load
    zeros = np.zeros_like(load)

    e_p = l_u_e_p = e_p_open = zeros
    ep_norm_sq = np.zeros(learner.n_joints)
    tau_nl = state.tau_nl
    if setting.torque is not None:
        assert learner.pu is not None
        assert learner.pu_inv is not None
        assert learner.following is not None
        q_u = load if setting.torque == "L" else motor
        # eq. 21, the nominal plant starting at rest at the measured initial angle
        e_p_open = _rows(learner.pu, mu, before="zero") - (q_u - q_u[:, :1])
        e_p = following_errors(learner.following, mu, q_u)
        ep_norm_sq = np.sum(e_p**2, axis=-1)
        l_u_e_p = mu - _rows(learner.pu_inv, q_u)
    ep1 = ep_norm_sq if state.ep1_norm_sq is None else state.ep1_norm_sq
    gamma_u, gamma_r = _gains(learner, ep_norm_sq, ep1)
    if state.frozen:
        gamma_u, gamma_r = np.zeros_like(gamma_u), np.zeros_like(gamma_r)
    qr = learner.qr_narrow if state.narrowed and learner.qr_narrow is not None else learner.qr

    if setting.torque is not None and not state.frozen:
        assert learner.pu_inv is not None
        q_u = load if setting.torque == "L" else motor
        mu_filtered = learner.qu.apply(_extend(mu, n_ext))
        q_filtered = learner.qu.apply(_extend(q_u, n_ext))
        step = mu_filtered - _rows(learner.pu_inv, q_filtered)
        held = learner.qu.apply(_extend(state.tau_nl, n_ext))
        tau_nl = (learner.window * (held + gamma_u[:, None] * step))[:, :n]

    r_q = state.r_q
    e = zeros
    if setting.reference is not None:
        assert learner.lr is not None
        e = load_error if setting.reference == "L" else learner.q_md[:, :n] - motor
        if not state.frozen:
            e_filtered = qr.apply(_extend(e, n_ext))
            held = qr.apply(_extend(state.r_q, n_ext))
            r_q = (learner.window * (held + gamma_r[:, None] * _rows(learner.lr, e_filtered)))[
                :, :n
            ]

    r_q, tau_nl, change_scale = bounded_change(learner, state, r_q, tau_nl)
    new_state = replace(
        state,
        next_trial_id=state.next_trial_id + 1,
        r_q=r_q,
        tau_nl=tau_nl,
        ep1_norm_sq=ep1 if setting.torque is not None else None,
    )
    new_state, event = _monitor(learner, state, new_state, float(np.max(_rms(load_error))))
    diagnostics = Diagnostics(
        trial_id=trial.trial_id,
        e=e,
        load_error=load_error,
        e_p=e_p,
        l_u_e_p=l_u_e_p,
        gamma_u=gamma_u,
        gamma_r=gamma_r,
        ep_norm_sq=ep_norm_sq,
        e_p_open_loop=e_p_open,
        monitor=event,
        q_r_cutoff_hz=qr.cutoff_hz if setting.reference is not None else None,
        change_scale=change_scale,
    )
    return feedforward(learner, new_state), new_state, diagnostics


def bounded_change(
    learner: Learner, state: LearnerState, r_q: FloatArray, tau_nl: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    """The update from ``state``'s arrays to ``(r_q, tau_nl)``, scaled to the change bounds.

    The arrays a trial runs with are ``qmd_bar = q_md + r_q`` and ``tau_ff = F2 qmd_bar +
    tau_nl`` (eqs. 5-6), so an update changes them by ``dr = r_q' - r_q`` and
    ``F2 dr + dtau``. Where the largest change of either, over the trial, exceeds its
    bound (``Learner.max_reference_change``, ``max_torque_change``), that joint's ``dr``
    and ``dtau`` are both multiplied by the one factor that brings it within: the update
    keeps its shape (a smooth, tapered, filtered signal; a clipped one would not be) and
    becomes a step of a smaller gain along the same direction.

    Returns
    -------
    tuple
        ``r_q``, ``tau_nl`` within the bounds, and the factor per joint, or None if no
        bound bound (nothing changed).
    """
    bound_r, bound_t = learner.max_reference_change, learner.max_torque_change
    if bound_r <= 0.0 and bound_t <= 0.0:
        return r_q, tau_nl, None
    dr = r_q - state.r_q
    dtau = tau_nl - state.tau_nl
    scale = np.ones(learner.n_joints)
    if bound_r > 0.0:
        peak = np.max(np.abs(dr), axis=-1)
        scale = np.minimum(scale, np.divide(bound_r, peak, out=np.ones_like(peak), where=peak > 0))
    if bound_t > 0.0:
        n = learner.n_samples
        dff = _rows(learner.pmu_inv, _extend(dr, learner.n_ext))[:, :n] + dtau
        peak = np.max(np.abs(dff), axis=-1)
        scale = np.minimum(scale, np.divide(bound_t, peak, out=np.ones_like(peak), where=peak > 0))
    if np.all(scale >= 1.0):
        return r_q, tau_nl, None
    scale = np.minimum(scale, 1.0)
    return state.r_q + scale[:, None] * dr, state.tau_nl + scale[:, None] * dtau, scale


def skip_trial(
    learner: Learner, state: LearnerState, cause: str, revert: bool
) -> tuple[Feedforward, LearnerState, MonitorEvent]:
    """A trial that did not complete (the controller aborted it): learn nothing from it.

    Nothing of the trial's data is used. The next trial runs with the arrays of the best
    completed trial so far (the initial run's with none) when ``revert`` (the trial's
    arrays are suspect: an error bound was left), else with the same arrays again (a stop,
    a lost drive: the arrays were not at fault). Learning goes on from there.

    Parameters
    ----------
    learner
        The learner.
    state
        The state the aborted trial ran with.
    cause
        Why it was aborted (one line, recorded in the event).
    revert
        Whether to go back to the best completed trial's arrays.

    Returns
    -------
    tuple
        The next trial's arrays, the state for it, and the event that records the skip.
    """
    trial_id = state.next_trial_id
    r_q, tau_nl, best = state.r_q, state.tau_nl, state.best_trial
    if revert:
        if state.best_r_q is not None and state.best_tau_nl is not None:
            r_q, tau_nl = state.best_r_q, state.best_tau_nl
        else:
            fresh = initial_state(learner)
            r_q, tau_nl = fresh.r_q, fresh.tau_nl
    event = MonitorEvent(
        trial_id=trial_id,
        action="revert" if revert else "repeat",
        load_rms=float("nan"),
        best_trial=best,
        best_rms=float("nan") if state.best_rms is None else state.best_rms,
        q_r_cutoff_hz=None,
        cause=cause,
    )
    # the history has an entry per trial (NaN: no figure), so that a trial's index in it
    # stays its id's; the monitor looks for growth only from the next trial on
    history = (*state.history, float("nan"))
    new = replace(
        state,
        next_trial_id=trial_id + 1,
        r_q=r_q,
        tau_nl=tau_nl,
        history=history,
        since=len(history),
        events=(*state.events, event),
    )
    return feedforward(learner, new), new, event


def _rms(x: FloatArray) -> FloatArray:
    return np.asarray(np.sqrt(np.mean(x**2, axis=-1)))


def _monitor(
    learner: Learner, ran: LearnerState, new: LearnerState, load_rms: float
) -> tuple[LearnerState, MonitorEvent | None]:
    """Record the trial's error and act on growth (:mod:`hilc_core.monitor`).

    ``ran`` is the state the trial ran with (its arrays are the trial's), ``new`` the
    update's result.
    """
    history = (*ran.history, load_rms)
    best = ran.best_rms
    if best is None or load_rms < best:
        new = replace(
            new,
            history=history,
            best_trial=new.next_trial_id - 1,
            best_r_q=ran.r_q,
            best_tau_nl=ran.tau_nl,
        )
    else:
        new = replace(new, history=history)
    if (
        learner.monitor == "off"
        or ran.frozen
        or not growing(history[new.since :], learner.monitor_window, learner.monitor_growth)
    ):
        return new, None
    assert new.best_r_q is not None
    assert new.best_tau_nl is not None
    narrow = learner.monitor == "fallback" and not ran.narrowed and learner.qr_narrow is not None
    new = replace(
        new,
        r_q=new.best_r_q,
        tau_nl=new.best_tau_nl,
        since=len(history),
        narrowed=ran.narrowed or narrow,
        frozen=not narrow,
    )
    qr = learner.qr_narrow if new.narrowed and learner.qr_narrow is not None else learner.qr
    event = MonitorEvent(
        trial_id=new.next_trial_id - 1,
        action="fallback" if narrow else "freeze",
        load_rms=load_rms,
        best_trial=new.best_trial,
        best_rms=float(history[new.best_trial_index]),
        q_r_cutoff_hz=qr.cutoff_hz if learner.setting.reference is not None else None,
    )
    return replace(new, events=(*new.events, event)), event


def _gains(
    learner: Learner, ep_norm_sq: FloatArray, ep1_norm_sq: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """gamma_u, gamma_r per joint for this update."""
    n = learner.n_joints
    ref, trq = learner.setting.reference, learner.setting.torque
    if ref is None and trq is None:
        return np.zeros(n), np.zeros(n)
    if trq is None:
        return np.zeros(n), np.ones(n)
    if ref is None:
        return np.ones(n), np.zeros(n)
    if learner.gain_scope == "trial":
        total = np.full(n, float(np.sum(ep_norm_sq)))
        total1 = np.full(n, float(np.sum(ep1_norm_sq)))
        return learner.rule(total, total1)
    return learner.rule(ep_norm_sq, ep1_norm_sq)


__all__ = [
    "GAIN_RULES",
    "SETTINGS",
    "Diagnostics",
    "Feedforward",
    "GainRule",
    "ILCParams",
    "Learner",
    "LearnerState",
    "RobustDesign",
    "Setting",
    "TrialData",
    "Variant",
    "bounded_change",
    "feedforward",
    "fixed_gains",
    "floored_gains",
    "initial_state",
    "make_learner",
    "paper_gains",
    "parse_setting",
    "skip_trial",
    "update",
    "validate_trial",
]
