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
  plant (which has an integrator) open loop and drifts by orders of magnitude. ``e_p`` is
  still computed, exactly as eq. 21 defines it, for the gains and the diagnostics.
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
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from .config import ConfigError, param
from .inversion import RationalFilter, apply_rows, inverse_of
from .models import JointModels, nominal_models
from .params import CommonParams, ModelParams
from .qfilter import ZeroPhaseLowPass, check_rolloff, design_q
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

    def __post_init__(self) -> None:
        parse_setting(self.setting)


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
        The hybrid gain rule.
    gain_scope
        ``"trial"`` (one gain from all joints) or ``"joint"``.
    lead_in
        Samples at rest prepended to the user's trajectory (the user's ``t = 0`` is this
        sample of the trial; :func:`hilc_core.trajectory.prepare_reference`).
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
    gain_rule: GainRule = field(default=paper_gains)
    gain_scope: str = "trial"
    lead_in: int = 0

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
    gain_rule: GainRule = paper_gains,
    *,
    models: Sequence[JointModels] | None = None,
    reference: ArrayLike | None = None,
    q: ZeroPhaseLowPass | None = None,
    pre_actuation: str | None = None,
    rolloff: str = "error",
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
        The hybrid gain rule (eqs. 32-33 by default).
    models
        The discrete nominal P̂mu, P̂lu per joint, e.g. from transfer functions
        (:meth:`~hilc_core.models.JointModels.from_lti`), instead of the physical ones.
    reference
        The desired load trajectory [rad] at the sample times, ``(n_joints, n)`` or
        ``(n,)``, instead of the configured one (the planner, or ``trajectory.csv_path``);
        its length sets the trial's.
    q
        The Q filter (:func:`~hilc_core.qfilter.zero_phase` or
        :func:`~hilc_core.qfilter.design_q`) instead of ``ilc.q_cutoff_hz``/``q_order``.
    pre_actuation
        ``"refuse"`` or ``"lead_in"`` for a trajectory that does not start at rest
        (:func:`~hilc_core.trajectory.prepare_reference`); default
        ``common.trajectory.pre_actuation``.
    rolloff
        What a Q that does not roll off faster than the inverses grow does
        (:func:`~hilc_core.qfilter.check_rolloff`): ``"error"``, ``"warn"`` or ``"off"``.

    Raises
    ------
    ConfigError
        If the Q filter does not roll off faster than the inverted models grow (with
        ``rolloff="error"``), or the trajectory is invalid or needs pre-actuation that is
        refused.
    """
    setting = parse_setting(ilc.setting)
    dt = common.dt
    if models is None:
        models = nominal_models(common, model)
    if len(models) != common.n_joints:
        raise ConfigError(f"models: expected {common.n_joints} (one per joint), got {len(models)}")
    if q is None:
        q = design_q(ilc.q_cutoff_hz, ilc.q_order, dt)
    freqs = np.linspace(0.5, 0.5 / dt, 2000)
    for m in models:
        for inverted, what in ((m.plu, "P̂lu^-1"), (m.pmu, "P̂mu^-1")):
            g = 1.0 / np.abs(inverted.frequency_response(freqs))
            check_rolloff(q, g, freqs, what, rolloff)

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
    pu = pu_inv = None
    if setting.torque is not None:
        chosen = [m.plu if setting.torque == "L" else m.pmu for m in models]
        pu = tuple(RationalFilter.of_model(c) for c in chosen)
        pu_inv = tuple(inverse_of(c) for c in chosen)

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
        qr=q,
        qu=q,
        window=window,
        gain_rule=gain_rule,
        gain_scope=ilc.gain_scope,
        lead_in=prepared.lead_in,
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
    """

    next_trial_id: int
    r_q: FloatArray
    tau_nl: FloatArray
    ep1_norm_sq: FloatArray | None = None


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
        Model-following error P̂u mu - q (eq. 21) [rad]; zeros without torque ILC.
    l_u_e_p
        L_u e_p = mu - P̂u^-1 q [N m]; zeros without torque ILC.
    gamma_u, gamma_r
        The gains used for this update (eqs. 32-33), shape ``(n_joints,)``.
    ep_norm_sq
        sum_j ||e_p,k(j)||^2 [rad^2], shape ``(n_joints,)``.
    """

    trial_id: int
    e: FloatArray
    load_error: FloatArray
    e_p: FloatArray
    l_u_e_p: FloatArray
    gamma_u: FloatArray
    gamma_r: FloatArray
    ep_norm_sq: FloatArray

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

    e_p = l_u_e_p = zeros
    ep_norm_sq = np.zeros(learner.n_joints)
    tau_nl = state.tau_nl
    if setting.torque is not None:
        assert learner.pu is not None
        assert learner.pu_inv is not None
        q_u = load if setting.torque == "L" else motor
        # eq. 21, the nominal plant starting at rest at the measured initial angle
        e_p = _rows(learner.pu, mu, before="zero") - (q_u - q_u[:, :1])
        ep_norm_sq = np.sum(e_p**2, axis=-1)
        l_u_e_p = mu - _rows(learner.pu_inv, q_u)
    ep1 = ep_norm_sq if state.ep1_norm_sq is None else state.ep1_norm_sq
    gamma_u, gamma_r = _gains(learner, ep_norm_sq, ep1)

    if setting.torque is not None:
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
        e_filtered = learner.qr.apply(_extend(e, n_ext))
        held = learner.qr.apply(_extend(state.r_q, n_ext))
        r_q = (learner.window * (held + gamma_r[:, None] * _rows(learner.lr, e_filtered)))[:, :n]

    new_state = replace(
        state,
        next_trial_id=state.next_trial_id + 1,
        r_q=r_q,
        tau_nl=tau_nl,
        ep1_norm_sq=ep1 if setting.torque is not None else None,
    )
    diagnostics = Diagnostics(
        trial_id=trial.trial_id,
        e=e,
        load_error=load_error,
        e_p=e_p,
        l_u_e_p=l_u_e_p,
        gamma_u=gamma_u,
        gamma_r=gamma_r,
        ep_norm_sq=ep_norm_sq,
    )
    return feedforward(learner, new_state), new_state, diagnostics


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
        return learner.gain_rule(total, total1)
    return learner.gain_rule(ep_norm_sq, ep1_norm_sq)


__all__ = [
    "SETTINGS",
    "Diagnostics",
    "Feedforward",
    "GainRule",
    "ILCParams",
    "Learner",
    "LearnerState",
    "Setting",
    "TrialData",
    "Variant",
    "feedforward",
    "initial_state",
    "make_learner",
    "paper_gains",
    "parse_setting",
    "update",
    "validate_trial",
]
