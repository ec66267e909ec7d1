"""Convergence analysis (Theorem 1: eqs. 9, 20, 27, 31; Fig. 6) against theory.

Three kinds of checks:

* algebra: the betas computed from the learner's own filters in the literal form of
  eqs. 17-19 and 25-26 (an independent path: python-control's ZOH state space, as
  :class:`~hilc_core.runner.LinearPlant` uses) agree with eqs. 20 and 27; an exact model
  gives beta = 0; identities and limits that follow from the formulas;
* the uncertainty grid of Fig. 6 (+-50 % on the dynamic parameters), measured and stated
  as it is;
* the time domain: on the linear plant the update differences of RefILC(L), TrqILC(L)
  and TrqILC(M) contract at most by Theorem 1's beta.
"""

from __future__ import annotations

import functools
import itertools

import control as ct
import numpy as np
import pytest
from hilc_core.controller import FeedbackController
from hilc_core.convergence import (
    UncertaintyResult,
    beta_curves,
    default_frequencies,
    loop_response,
    make_loop,
    setting_beta,
    uncertainty_analysis,
    uncertainty_directions,
)
from hilc_core.ilc import ILCParams, Variant, feedforward, initial_state, make_learner, update
from hilc_core.models import perturbed, sign_corners, state_space
from hilc_core.params import DYNAMIC_PARAMETERS, CommonParams, ModelParams
from hilc_core.qfilter import design_q
from hilc_core.runner import LinearPlant, run_trial
from hilc_core.types import FloatArray

COMMON = CommonParams()
DT = COMMON.dt
N = COMMON.n_samples
NOMINAL = COMMON.model
FREQS = default_frequencies(DT, 400)
Q = design_q(30.0, 4, DT).frequency_response(FREQS)
#: 15 % off the nominal model in a direction that moves the (anti-)resonances up
#: (``sqrt(kj/jl)`` by +16 %); scaling every parameter alike would move none.
DIRECTION_15 = {"kj": 1.0, "jl": -1.0}
TRUE_15 = perturbed(NOMINAL, 0.15, DIRECTION_15)
SINGLE_STAGE = ("refilc_l", "trqilc_l", "trqilc_m")
VARIANTS: tuple[Variant, ...] = ("L", "M")


@pytest.fixture(scope="module")
def grid50() -> dict[Variant, UncertaintyResult]:
    """The default grid of Fig. 6: 64 corners + 64 random plants, +-50 %, 1000 frequencies."""
    return uncertainty_analysis(COMMON)


# --- algebra -------------------------------------------------------------------------


@pytest.mark.parametrize("variant", ["L", "M"])
def test_exact_model_gives_zero_beta(variant: Variant) -> None:
    """True plant = nominal model: ``1 - P̂u^-1 Pu Sp Ŝp^-1 = 0`` and ``1 - Pu P̂u^-1 = 0``.

    Both betas are Q times exactly zero; the only error is rounding in two separately
    built (identical) models, so 1e-9 is a bound with many orders to spare.
    """
    true = loop_response(ModelParams(), COMMON.feedback, DT, FREQS)
    nominal = loop_response(NOMINAL, COMMON.feedback, DT, FREQS)
    b = beta_curves(true, nominal, Q, Q, variant)
    assert np.max(b.beta_r) < 1e-9
    assert np.max(b.beta_u) < 1e-9
    assert np.max(b.beta_r_approx) < 1e-9
    for key in ("refilc_l+trqilc_l", "refilc_m", "trqilc_m"):
        s = setting_beta(key, perturbed(NOMINAL, 0.0, DIRECTION_15), COMMON)
        assert s.stable
        for beta in (s.beta_r, s.beta_u):
            assert beta is None or beta < 1e-9


@pytest.mark.parametrize(
    "true_model",
    [NOMINAL, TRUE_15, perturbed(NOMINAL, 0.5, {"jm": -1.0, "jl": -1.0, "kj": 1.0, "dj": -1.0})],
    ids=["exact", "15%", "50%-corner"],
)
@pytest.mark.parametrize("variant", ["L", "M"])
def test_beta_matches_literal_form_with_learner_filters(
    true_model: ModelParams, variant: Variant
) -> None:
    """Eqs. 20 and 27 equal the literal ``|Q (1 - L P_eu)|`` of eqs. 17-19 and 25-26.

    Independent path: the true plant from python-control's ZOH state space (as
    :class:`LinearPlant` simulates it), ``Sp = 1/(1 + C Pmu)`` from it, and the filters
    the learner really applies: ``L_r`` (eq. 19), ``P̂mu^-1`` (F2), ``L_u = P̂u^-1`` and
    ``P̂u``. ``P_eu,r = P̂mu^-1 Pu Sp Ŝp^-1`` (eq. 17), ``P_eu,u = (P̂u C Pmu + Pu) Sp``
    (eq. 25). The two discretizations agree to ~1e-10 relative, so the betas (O(1)
    differences of O(1) terms) must agree to 1e-9 absolute.
    """
    z = np.exp(2j * np.pi * FREQS * DT)
    p = ct.c2d(state_space(true_model), DT, method="zoh")(z)
    pmu, plu = p[0, 0], p[1, 0]
    c = FeedbackController.from_params(COMMON.feedback, DT).transfer_function()(z)
    sp = 1.0 / (1.0 + c * pmu)
    ref_key, trq_key = ("refilc_l", "trqilc_l") if variant == "L" else ("refilc_m", "trqilc_m")
    ref, trq = (make_learner(COMMON, ILCParams(setting=k)) for k in (ref_key, trq_key))
    assert ref.lr is not None
    assert trq.pu is not None
    assert trq.pu_inv is not None
    l_r = ref.lr[0].frequency_response(FREQS)
    pmu_hat_inv = ref.pmu_inv[0].frequency_response(FREQS)
    l_u = trq.pu_inv[0].frequency_response(FREQS)
    pu_hat = trq.pu[0].frequency_response(FREQS)
    pu = plu if variant == "L" else pmu
    sp_hat_inv = 1.0 + c / pmu_hat_inv
    beta_r = np.abs(Q * (1.0 - l_r * pmu_hat_inv * pu * sp * sp_hat_inv))
    beta_u = np.abs(Q * (1.0 - l_u * (pu_hat * c * pmu + pu) * sp))

    b = beta_curves(
        loop_response(true_model, COMMON.feedback, DT, FREQS),
        loop_response(NOMINAL, COMMON.feedback, DT, FREQS),
        Q,
        Q,
        variant,
    )
    np.testing.assert_allclose(b.beta_r, beta_r, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(b.beta_u, beta_u, rtol=1e-6, atol=1e-9)
    # eq. 31 is eq. 20 with the inner plant following the model (Pu -> P̂u):
    np.testing.assert_allclose(
        b.beta_r_approx, np.abs(Q * (1.0 - sp * sp_hat_inv)), rtol=1e-6, atol=1e-9
    )


def test_motor_side_reference_and_torque_rates_coincide() -> None:
    """With ``P̂u = P̂mu``: ``1 - Pmu Sp/(P̂mu Ŝp) = (P̂mu - Pmu)/(P̂mu (1 + C Pmu))``.

    That is ``(1 - Pmu P̂mu^-1) Sp``: eq. 20 (M) and eq. 27 (M) are the same function.
    """
    for true_model in (TRUE_15, perturbed(NOMINAL, 0.4, {"jm": 1.0, "dj": -1.0})):
        b = beta_curves(
            loop_response(true_model, COMMON.feedback, DT, FREQS),
            loop_response(NOMINAL, COMMON.feedback, DT, FREQS),
            Q,
            Q,
            "M",
        )
        np.testing.assert_allclose(b.beta_r, b.beta_u, rtol=1e-9, atol=1e-14)


def test_betas_vanish_at_low_frequency(grid50: dict[Variant, UncertaintyResult]) -> None:
    """C's integral action and the rigid-body integrator make ``Sp = O(w^2)`` as w -> 0.

    So beta_u = |Q (1 - Pu/P̂u) Sp| -> 0 at least like w^2 for every plant; beta_r =
    |Q (1 - T/T̂)| with ``T = Pu Sp Ŝp^-1 ...`` -> 1 - (1 - Sp)/(1 - Ŝp) ~ Sp - Ŝp -> 0 too.
    Over the lowest decade of the grid both worst cases fall at least 20 dB (a factor 10;
    w^2 would give 100).
    """
    for res in grid50.values():
        f = res.freq_hz
        lo = np.searchsorted(f, 10.0 * f[0])
        for worst in (res.beta_r, res.beta_u):
            assert worst[0] < 1e-3
            assert worst[0] <= 0.1 * worst[lo]


def test_closed_loop_radius_matches_state_space() -> None:
    """The stability flag: the loop's poles from the characteristic polynomial equal the
    eigenvalues of python-control's state-space feedback interconnection."""
    loop = make_loop(TRUE_15, COMMON.feedback, DT)
    plant = ct.c2d(state_space(TRUE_15), DT, method="zoh")[0, 0]
    closed = ct.feedback(ct.series(ct.ss(loop.controller), plant), 1)
    radius = float(np.max(np.abs(np.linalg.eigvals(closed.A))))
    assert loop.max_pole_radius == pytest.approx(radius, abs=1e-8)
    assert loop.stable


# --- the uncertainty grid (Fig. 6) ----------------------------------------------------


def test_grid_samples_are_corners_then_seeded_random() -> None:
    w = uncertainty_directions(n_random=5, seed=3)
    corners = sign_corners(DYNAMIC_PARAMETERS)
    assert w.shape == (len(corners) + 5, len(DYNAMIC_PARAMETERS))
    np.testing.assert_array_equal(
        w[: len(corners)], [[c[p] for p in DYNAMIC_PARAMETERS] for c in corners]
    )
    assert np.all(np.abs(w[len(corners) :]) <= 1.0)
    np.testing.assert_array_equal(w, uncertainty_directions(n_random=5, seed=3))
    assert not np.array_equal(w, uncertainty_directions(n_random=5, seed=4))


def test_grid_flags_are_consistent(grid50: dict[Variant, UncertaintyResult]) -> None:
    """``holds == (sup < 1)`` per sample; envelopes and sups describe the same curves."""
    assert set(grid50) == {"L", "M"}
    for res in grid50.values():
        assert res.n_samples == 64 + 64
        assert res.freq_hz.shape == (1000,)
        np.testing.assert_array_equal(res.holds_r, res.sup_beta_r < 1.0)
        np.testing.assert_array_equal(res.holds_u, res.sup_beta_u < 1.0)
        assert res.holds == bool(np.all((res.sup_beta_r < 1) & (res.sup_beta_u < 1) & res.stable))
        # the sup of the worst-case envelope is the largest per-sample sup
        assert np.max(res.beta_r) == np.max(res.sup_beta_r)
        assert np.max(res.beta_u) == np.max(res.sup_beta_u)
        assert np.max(res.beta_r_approx) == np.max(res.sup_beta_r_approx)
        assert np.all(res.best_beta_r <= res.beta_r)
        assert np.all(res.best_beta_u <= res.beta_u)
        assert np.all(res.stable)  # C stabilizes every plant of the box


def test_grid_sample_is_the_perturbed_true_plant(grid50: dict[Variant, UncertaintyResult]) -> None:
    """Sample i is ``perturbed(nominal, 0.5, direction(i))``; the refined sup of
    :func:`setting_beta` is >= the grid's and within 2 % of it (the grid's relative spacing
    is 1.1 %; the sharpest peaks come from modes with damping ratios >= ~0.05, whose
    peak value changes by < 1 % within half a spacing)."""
    res = grid50["L"]
    for i in (int(np.argmax(res.sup_beta_r)), 70):
        s = setting_beta("refilc_l+trqilc_l", perturbed(NOMINAL, 0.5, res.direction(i)), COMMON)
        assert s.beta_r is not None
        assert s.beta_u is not None
        assert res.sup_beta_r[i] <= s.beta_r <= 1.02 * res.sup_beta_r[i]
        assert res.sup_beta_u[i] <= s.beta_u <= 1.02 * res.sup_beta_u[i]


def test_torque_ilc_l_condition_holds_on_the_50_percent_grid(
    grid50: dict[Variant, UncertaintyResult],
) -> None:
    """The paper's claim (Fig. 6, eq. 27) holds for TrqILC(L): sup |beta_u| < 1 for every
    plant of the +-50 % box (measured: 0.85 at the worst corner, jm-, jl-, kj+, dj-)."""
    assert np.all(grid50["L"].holds_u)


def test_paper_claim_fails_for_reference_ilc_and_motor_side_model(
    grid50: dict[Variant, UncertaintyResult],
) -> None:
    """Measured fact, against the paper's Fig. 6: with this model and C, +-50 % breaks eq. 20
    for RefILC(L) and eqs. 20/27 for the motor-side (M) variants on part of the box.

    Measured on the default grid: sup |beta_r| (L) = 7.75 (eq. 31: 14.0), sup |beta_u| (M)
    = sup |beta_r| (M) = 2.40; about half of the plants satisfy eq. 20 (L) and about a
    third eq. 27 (M). The cause is the mismatch of lightly damped dynamics that the
    learning filters invert: for (L) the closed loop's pair near 10 Hz (eq. 20 compares
    the closed loops ``Plu Sp`` and ``P̂lu Ŝp``), for (M) the anti-resonance of Pmu near
    10.7 Hz (damping ratio ~0.05), which ``P̂mu^-1`` amplifies ~10 times. The assertions
    state what holds without pinning the measured fractions: the condition holds for some
    plants and fails for others.
    """
    for holds in (grid50["L"].holds_r, grid50["M"].holds_r, grid50["M"].holds_u):
        assert 0 < np.count_nonzero(holds) < len(holds)
    assert not grid50["L"].holds
    assert not grid50["M"].holds
    np.testing.assert_array_equal(grid50["M"].holds_r, grid50["M"].holds_u)


def test_conditions_hold_for_small_uncertainty() -> None:
    """beta is 0 for the exact model and continuous in the parameters, so the conditions
    hold near it: on a +-5 % box every plant satisfies eqs. 20 and 27, both variants
    (measured sups: 0.37 / 0.04 for (L), 0.75 for (M))."""
    res = uncertainty_analysis(COMMON, magnitude=0.05, n_random=8, freq_hz=FREQS)
    for r in res.values():
        assert r.holds


# --- the time domain: contraction of the update differences ---------------------------

#: Samples excluded at the trial's end. The learner extends the measured signals past the
#: end by holding them (the joint at rest), which the plant is not exactly: the last
#: samples of an update do not reach the output within the trial and do not contract
#: (SCENARIO.md, "The end of a trial"). The acausal filters carry that edge backwards:
#: Q's slowest mode decays by ~0.93 per sample (0.93^300 ~ 4e-10) and the unstable
#: zero of P̂lu by 1/4.3 per sample, so 300 samples (0.3 s) leave the interior free of it.
EDGE = 300
#: Relative tolerance on ``ratio <= beta``: Theorem 1 bounds the infinite-horizon
#: operator; on the finite interior the start taper (a multiplication by values in
#: [0, 1]: it can only shrink) and the residue of the end edge differ from it slightly.
TOL = 0.05
#: A difference counts only if it exceeds the floating-point floor (measured as the
#: second difference with an exact model, where it must vanish) by this factor; the floor
#: can then change a ratio by at most ~1/30 (3 %).
FLOOR_FACTOR = 30.0


def _motor_disturbance() -> FloatArray:
    """A repeatable smooth motor-side torque: 0.05 N m at 1 Hz under a sin^2 window that
    is zero outside 0.5-3.5 s (smooth, and the plant rests at the trial's end)."""
    t = np.arange(N) * DT
    s = np.clip((t - 0.5) / 3.0, 0.0, 1.0)
    return np.asarray((0.05 * np.sin(2 * np.pi * t) * np.sin(np.pi * s) ** 2)[None, :])


@functools.cache
def _update_differences(true_model: ModelParams, key: str, n_updates: int) -> FloatArray:
    """``||x_k+1 - x_k||`` over the trial's interior, k = 0 .. n_updates-1.

    ``x`` is the learner state's r_q (reference ILC) or tau_nl (torque ILC); x_0 = 0.
    """
    plant = LinearPlant(true_model, DT, motor_disturbance=_motor_disturbance())
    # Theorem 1's raw law: no divergence monitor acting on the growth it measures
    learner = make_learner(COMMON, ILCParams(setting=key, monitor="off"))
    controller = FeedbackController.from_params(COMMON.feedback, DT)
    state = initial_state(learner)
    ff = feedforward(learner, state)
    field = "r_q" if key.startswith("refilc") else "tau_nl"
    xs = [getattr(state, field)[0]]
    for _ in range(n_updates):
        record = run_trial(plant, controller, ff)
        ff, state, _ = update(record.data, state, learner)
        xs.append(getattr(state, field)[0])
    norms = [np.linalg.norm((b - a)[: N - EDGE]) for a, b in itertools.pairwise(xs)]
    return np.asarray(norms, dtype=float)


def _floor(key: str) -> float:
    return float(_update_differences(NOMINAL, key, 2)[1])


@pytest.mark.parametrize("key", SINGLE_STAGE)
def test_exact_model_learns_in_one_iteration(key: str) -> None:
    """beta = 0 for the exact model (eqs. 20, 27 with ``L = P̂^-1``: dead-beat, eq. 26).

    The second update difference must vanish: 1e-5 of the first is four orders below the
    smallest rate met here (0.08) and above the floating-point floor of 4300-sample
    simulations and exact inversions.
    """
    d = _update_differences(NOMINAL, key, 2)
    assert d[0] > 0.0
    assert d[1] < 1e-5 * d[0]


def _checked_ratios(true_model: ModelParams, key: str, n_updates: int) -> FloatArray:
    d = _update_differences(true_model, key, n_updates)
    valid = d >= FLOOR_FACTOR * _floor(key)
    n_valid = int(np.argmin(valid)) if not np.all(valid) else len(d)
    assert n_valid >= 4, f"differences reach the floor too early: {d}"
    return np.asarray(d[1:n_valid] / d[: n_valid - 1], dtype=float)


def _beta(true_model: ModelParams, key: str) -> float:
    s = setting_beta(key, true_model, COMMON)
    beta = s.beta_r if key.startswith("refilc") else s.beta_u
    assert beta is not None
    assert s.stable
    return beta


def _assert_contraction_obeys_theorem1(ratios: FloatArray, beta: float) -> None:
    """The measured ratios against beta = sup_w |Q (1 - L P_eu)|.

    * bound (Theorem 1, eq. 13): every ``||x_k+1 - x_k|| / ||x_k - x_k-1|| <= beta``;
    * since ``x_k+1 - x_k = A (x_k - x_k-1)`` with A (nearly) normal (LTI on a long
      trial), the ratios are non-decreasing (log-convexity of ``||A^k x||``) and, from a
      broadband start, approach beta like a power iteration: after 6 updates they reach
      at least half of it (the bound is not vacuous).
    """
    assert np.all(ratios <= beta * (1.0 + TOL)), (ratios, beta)
    assert np.all(np.diff(ratios) >= -0.02 * ratios[1:]), ratios
    assert ratios[-1] >= 0.5 * beta, (ratios, beta)


@pytest.mark.parametrize("key", SINGLE_STAGE)
def test_contraction_at_15_percent_obeys_theorem1(key: str) -> None:
    """RefILC(L), TrqILC(L), TrqILC(M) alone on the linear plant 15 % off the model.

    Measured (interior, 6 updates): RefILC(L) ratios rise to 1.12 with beta_r = 1.17;
    TrqILC(L) to 0.066 (then the floor) with beta_u = 0.080; TrqILC(M) to 1.79 with
    beta_u = 1.91.
    """
    _assert_contraction_obeys_theorem1(_checked_ratios(TRUE_15, key, 7), _beta(TRUE_15, key))


@pytest.mark.parametrize("key", ["refilc_l", "trqilc_m"])
def test_violated_condition_means_growth(key: str) -> None:
    """beta > 1 for RefILC(L) and TrqILC(M) at this 15 % error, and it is not a loose
    bound: the update differences grow (the 10-12 Hz component the peak of beta
    multiplies comes to dominate), i.e. these two laws diverge slowly on this plant."""
    assert _beta(TRUE_15, key) > 1.0
    assert _checked_ratios(TRUE_15, key, 7)[-1] > 1.0


def test_torque_ilc_l_contraction_at_worst_corner(grid50: dict[Variant, UncertaintyResult]) -> None:
    """TrqILC(L) at the +-50 % corner with the largest beta_u (0.85): contraction close to 1
    stays above the floor for all 6 updates and obeys the bound (measured up to 0.71)."""
    res = grid50["L"]
    true_model = perturbed(NOMINAL, 0.5, res.direction(int(np.argmax(res.sup_beta_u))))
    beta = _beta(true_model, "trqilc_l")
    assert 0.5 < beta < 1.0
    _assert_contraction_obeys_theorem1(_checked_ratios(true_model, "trqilc_l", 7), beta)
