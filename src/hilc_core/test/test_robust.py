"""Robust learning under model error (issue 13): the drift-free model-following error, the
gain rules, the robust Q design and the divergence monitor, against theory."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hilc_core.controller import FeedbackController
from hilc_core.convergence import (
    _fast_response,
    default_frequencies,
    loop_response,
    make_loop,
    robust_q,
    uncertainty_analysis,
)
from hilc_core.following import following_filters
from hilc_core.ilc import (
    ILCParams,
    feedforward,
    fixed_gains,
    floored_gains,
    initial_state,
    make_learner,
    update,
)
from hilc_core.models import joint_models, perturbed, sign_corners
from hilc_core.monitor import MonitorEvent, growing
from hilc_core.params import CommonParams
from hilc_core.runner import LinearPlant, run_trial

COMMON = CommonParams()
DT = COMMON.dt
N = COMMON.n_samples
T = np.arange(N) * DT
#: The experiment's 15 % direction (nominal resonances below the plant's).
LOWER = {"jm": 1.0, "jl": 1.0, "kj": -1.0, "dj": -1.0, "dm": 1.0, "dl": 1.0}


@pytest.mark.parametrize("variant", ["L", "M"])
def test_following_filters_are_pu_times_the_nominal_sensitivity(variant: str) -> None:
    """P̂u Ŝp and Ŝp (eq. 15) against the zero-pole evaluation of convergence: the
    filters' poles are the characteristic polynomial's roots, shared modes cancelled,
    gains matched at one frequency, so agreement from 0.01 Hz to Nyquist checks roots,
    cancellation, gain and delay together. 1e-7: the polynomial's root at the slow
    closed-loop pole (0.9967) carries ~1e-8 (measured 1.8e-8 below 1 Hz, 1e-15 above 50)."""
    f = np.geomspace(0.01, 499.0, 400)
    c_tf = FeedbackController.from_params(COMMON.feedback, DT).transfer_function()
    ff = following_filters(joint_models(COMMON.model, DT), c_tf, variant)
    lr = loop_response(COMMON.model, COMMON.feedback, DT, f)
    pu = lr.plu if variant == "L" else lr.pmu
    np.testing.assert_allclose(ff.plant.frequency_response(f), pu * lr.sensitivity, rtol=1e-7)
    np.testing.assert_allclose(ff.sensitivity.frequency_response(f), lr.sensitivity, rtol=1e-7)
    # and the time-domain filter is that response: its impulse response's DFT
    impulse = np.zeros(1 << 15)
    impulse[0] = 1.0
    h = np.fft.rfft(ff.plant.apply(impulse))
    fr = np.fft.rfftfreq(len(impulse), DT)[1:-1]
    np.testing.assert_allclose(h[1:-1], ff.plant.frequency_response(fr), rtol=1e-8, atol=1e-14)


def _trial_with_offset(offset: float) -> tuple[np.ndarray, np.ndarray]:
    """RefILC(L)+TrqILC(L)'s first update on the nominal linear plant with a constant
    motor-side torque ``offset`` [N m] from 0.1 s on (a friction-like load the feedback
    must supply): e_p of the learner (drift-free) and eq. 21's open-loop e_p."""
    d = np.where(T >= 0.1, offset, 0.0)[None]
    learner = make_learner(COMMON, ILCParams(setting="refilc_l+trqilc_l"))
    controller = FeedbackController.from_params(COMMON.feedback, DT)
    state = initial_state(learner)
    record = run_trial(
        LinearPlant(COMMON.model, DT, motor_disturbance=d), controller, feedforward(learner, state)
    )
    _, _, diag = update(record.data, state, learner)
    assert diag.e_p_open_loop is not None
    return diag.e_p[0], diag.e_p_open_loop[0]


def test_model_following_error_does_not_drift() -> None:
    """A constant torque offset d: eq. 21's e_p integrates it through the rigid-body mode
    ``1 / (s (J s + dm))`` (J referred to the motor) open loop, to
    ``d / dm (t - tau (1 - exp(-t / tau)))``, ``tau = J / dm``, over the t = 4.2 s after
    the step (motor side; / N on the load side); e_p as the loop sees it (Ŝp has a
    triple zero at s = 0 through C's integrator) returns to zero once the loop has
    settled: at the end (the slowest closed-loop pole, 0.9967, has decayed to 1e-6)
    below 1e-4 of its peak."""
    offset = 0.1
    e_p, open_loop = _trial_with_offset(offset)
    m = COMMON.model
    j = m.jm[0] + m.jl[0] / m.gear_ratio[0] ** 2
    tau, t = j / m.dm[0], T[-1] - 0.1
    drift = offset / m.dm[0] * (t - tau * (1.0 - np.exp(-t / tau))) / m.gear_ratio[0]
    # the loop takes ~0.1 s to supply the offset, and the flexible mode rings: 2 %
    assert abs(open_loop[-1]) == pytest.approx(drift, rel=0.02)
    assert np.max(np.abs(e_p)) > 0.0
    assert np.max(np.abs(e_p[-100:])) < 1e-4 * np.max(np.abs(e_p))
    assert np.max(np.abs(e_p)) < 1e-3 * abs(open_loop[-1])


def test_model_following_error_is_zero_for_the_nominal_plant() -> None:
    """No disturbance, accurate model: the inner plant is P̂u, e_p = 0 to rounding (eq.
    21's open-loop form integrates the rounding too: 3e-8 rad measured)."""
    e_p, open_loop = _trial_with_offset(0.0)
    assert np.max(np.abs(e_p)) < 1e-12
    assert np.max(np.abs(open_loop)) < 1e-6


def test_fast_loop_response_equals_the_zero_pole_one() -> None:
    f = default_frequencies(DT, 300)
    true = perturbed(COMMON.model, 0.15, LOWER)
    a = _fast_response(true, COMMON.feedback, DT, f, 0)
    b = make_loop(true, COMMON.feedback, DT).response(f)
    for x, y in ((a.pmu, b.pmu), (a.plu, b.plu), (a.sensitivity, b.sensitivity)):
        np.testing.assert_allclose(x, y, rtol=1e-9)
    assert a.max_pole_radius == pytest.approx(b.max_pole_radius, abs=1e-9)


def test_gain_rules() -> None:
    ratio = np.array([1.0, 0.01, 0.0])
    ones = np.ones(3)
    gu, gr = floored_gains(0.5)(ratio, ones)
    np.testing.assert_array_equal(gu, [1.0, 0.5, 0.5])
    np.testing.assert_array_equal(gr, [0.5, 0.75, 0.75])
    gu, gr = fixed_gains(0.8)(ratio, ones)
    np.testing.assert_array_equal(gu, [0.8] * 3)
    np.testing.assert_allclose(gr, [0.6] * 3)


ILC_LL = ILCParams(setting="refilc_l+trqilc_l")


def test_robust_cutoff_is_the_highest_meeting_theorem1() -> None:
    """robust_q's Q_r cutoff for the 15 % nominal over a +-15 % box, checked by the
    independent Fig. 6 analysis (zero-pole responses, every corner): eq. 20 holds at it,
    and fails 0.2 Hz above it; eq. 27 holds at the configured cutoff (TrqILC(L))."""
    nominal = perturbed(COMMON.model, 0.15, LOWER)
    r = robust_q(COMMON, ILC_LL, 0.15, nominal_model=nominal)
    assert r.q_r_cutoff_hz is not None
    assert 1.0 < r.q_r_cutoff_hz < ILC_LL.q_cutoff_hz
    assert r.holds_u
    assert not r.holds_r

    def sup_r(cutoff: float) -> float:
        ilc = dataclasses.replace(ILC_LL, q_cutoff_hz=cutoff)
        res = uncertainty_analysis(
            COMMON, ilc, 0.15, n_random=0, variants=("L",), nominal_model=nominal
        )["L"]
        return float(np.max(res.sup_beta_r))

    assert sup_r(r.q_r_cutoff_hz) < 1.0
    assert sup_r(r.q_r_cutoff_hz + 0.2) > 1.0


def test_reference_gain_below_one_restores_theorem1() -> None:
    """gamma_r* minimizes sup |Q_r (1 - gamma L_r P_eu,r)| over the set; for the 15 %
    nominal it is below 1 and brings the sup below 1 where gamma = 1 breaks it (checked
    corner by corner with the zero-pole responses)."""
    nominal = perturbed(COMMON.model, 0.15, LOWER)
    r = robust_q(COMMON, ILC_LL, 0.15, nominal_model=nominal)
    assert r.gamma_r_best is not None
    assert r.beta_r_at_gamma is not None
    assert r.gamma_r_best < 1.0
    assert r.beta_r_at_gamma < 1.0 < (r.beta_r_sup or 0.0)
    f = default_frequencies(DT)
    q = make_learner(COMMON, ILC_LL, model=nominal).qr.frequency_response(f)
    nom = make_loop(nominal, COMMON.feedback, DT).response(f)
    worst = 0.0
    for d in sign_corners():
        true = make_loop(perturbed(nominal, 0.15, d), COMMON.feedback, DT).response(f)
        g = true.plu / nom.plu * true.sensitivity / nom.sensitivity
        worst = max(worst, float(np.max(q * np.abs(1.0 - r.gamma_r_best * g))))
    assert worst == pytest.approx(r.beta_r_at_gamma, rel=1e-6)


def test_theorem1_rule_floors_gamma_u_at_the_pairing_of_gamma_r_star() -> None:
    nominal = perturbed(COMMON.model, 0.15, LOWER)
    learner = make_learner(COMMON, ILC_LL, model=nominal)
    design = learner.design
    assert design is not None
    assert design.gamma_r_best is not None
    floor = min(1.0, 2.0 * (1.0 - design.gamma_r_best))
    gu, gr = learner.rule(np.array([1e-6]), np.array([1.0]))
    assert gu[0] == pytest.approx(floor)
    assert gr[0] == pytest.approx(1.0 - floor / 2)
    # TrqILC(M) violates eq. 27 over the set: no floor, the paper's rule
    m = make_learner(COMMON, dataclasses.replace(ILC_LL, setting="refilc_l+trqilc_m"))
    assert m.design is not None
    assert not m.design.floor_active
    gu, _ = m.rule(np.array([0.01]), np.array([1.0]))
    assert gu[0] == pytest.approx(0.04)


def test_growing() -> None:
    assert growing([1.0, 1.1, 1.2, 1.4], 3, 1.3)
    assert not growing([1.0, 1.1, 1.2, 1.25], 3, 1.3)  # not 1.3 x the best
    assert not growing([1.0, 1.5, 1.4, 1.6], 3, 1.3)  # not rising in every trial
    assert not growing([1.0, 1.5, 1.6], 3, 1.3)  # too few trials


def test_monitor_event_round_trip() -> None:
    e = MonitorEvent(7, "freeze", 3e-5, 4, 2e-5, 30.0)
    assert MonitorEvent.from_dict(e.to_dict()) == e
    with pytest.raises(ValueError, match="action"):
        MonitorEvent.from_dict({**e.to_dict(), "action": "explode"})
