"""The hybrid two-stage ILC update (eqs. 17, 21, 32, 33) on linear plants."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hilc_core.config import ConfigError, from_params
from hilc_core.controller import FeedbackController
from hilc_core.ilc import (
    ILCParams,
    TrialData,
    feedforward,
    initial_state,
    make_learner,
    paper_gains,
    parse_setting,
    update,
)
from hilc_core.params import CommonParams
from hilc_core.runner import LinearPlant, run_setting, run_trial

COMMON = CommonParams()
N = COMMON.n_samples
T = np.arange(N) * COMMON.dt
# A smooth, repeatable motor-side torque disturbance [N m]: the error a linear plant equal
# to the nominal model would otherwise not have (F1, F2 invert it exactly).
MOTOR_DISTURBANCE = (0.2 * np.sin(2 * np.pi * (T - 3.0)) * np.exp(-(((T - 3.3) / 0.3) ** 2)))[None]
LOAD_DISTURBANCE = (5.0 * np.exp(-(((T - 1.8) / 0.1) ** 2)))[None]


def _plant(common: CommonParams = COMMON) -> LinearPlant:
    return LinearPlant(common.model, common.dt, MOTOR_DISTURBANCE, LOAD_DISTURBANCE)


def test_feedforward_alone_is_exact_on_the_nominal_linear_plant() -> None:
    """Without disturbances, F1 and F2 (eqs. 5-6) leave only rounding error."""
    learner = make_learner(COMMON, ILCParams(setting="none"))
    result = run_setting(LinearPlant(COMMON.model, COMMON.dt), learner, COMMON.feedback, 0)
    assert result.metrics[0].load_max[0] < 1e-9  # 0.8 rad moves tracked to 1e-9 rad


def test_refilc_l_reduces_load_error_1e3_within_3_iterations() -> None:
    """Accurate model: beta_r = 0 (eq. 20), so the error left is (1 - Q) of the initial one."""
    learner = make_learner(COMMON, ILCParams(setting="refilc_l"))
    result = run_setting(_plant(), learner, COMMON.feedback, 3)
    rms = [m.load_rms[0] for m in result.metrics]
    assert rms[0] > 1e-5  # the disturbance makes a real error
    assert min(rms[1:4]) < 1e-3 * rms[0]


def test_hybrid_gains_follow_eqs_32_33() -> None:
    learner = make_learner(COMMON, ILCParams(setting="refilc_l+trqilc_l", gain_rule="paper"))
    controller_plant = _plant()
    controller = FeedbackController.from_params(COMMON.feedback, COMMON.dt)
    state = initial_state(learner)
    ff = feedforward(learner, state)
    norms, gammas = [], []
    for _ in range(4):
        record = run_trial(controller_plant, controller, ff)
        ff, state, diag = update(record.data, state, learner)
        norms.append(float(diag.ep_norm_sq[0]))
        gammas.append((float(diag.gamma_u[0]), float(diag.gamma_r[0])))
    for k, (gamma_u, gamma_r) in enumerate(gammas):
        expected_u = min(4.0 * norms[k] / norms[0], 1.0)
        assert gamma_u == expected_u
        assert gamma_r == 1.0 - 0.5 * expected_u
    assert gammas[0] == (1.0, 0.5)  # the first update: the ratio is 1, capped at 1


def test_paper_gain_rule_values() -> None:
    gu, gr = paper_gains(np.array([1.0, 0.1, 0.0, 2.0]), np.array([1.0, 1.0, 1.0, 1.0]))
    np.testing.assert_array_equal(gu, [1.0, 0.4, 0.0, 1.0])
    np.testing.assert_array_equal(gr, [0.5, 0.8, 1.0, 0.5])


def test_single_stage_settings_use_fixed_gains() -> None:
    for key, expected in (("refilc_l", (0.0, 1.0)), ("trqilc_m", (1.0, 0.0)), ("none", (0.0, 0.0))):
        learner = make_learner(COMMON, ILCParams(setting=key))
        result = run_setting(_plant(), learner, COMMON.feedback, 1)
        for m in result.metrics:
            assert (m.gamma_u[0], m.gamma_r[0]) == expected


def test_next_trial_starts_at_rest() -> None:
    """The start taper: no reference or torque step at t = 0 (SCENARIO.md pitfall)."""
    learner = make_learner(COMMON, ILCParams(setting="refilc_l+trqilc_l"))
    result = run_setting(_plant(), learner, COMMON.feedback, 2)
    state = result.final_state
    assert state.r_q[0, 0] == 0.0
    assert state.tau_nl[0, 0] == 0.0
    ff = feedforward(learner, state)
    assert ff.motor_reference[0, 0] == pytest.approx(learner.q_md[0, 0], abs=1e-15)
    assert abs(ff.torque[0, 0]) < 1e-9


def _two_joint_common() -> CommonParams:
    params = {
        "joint_names": ["shoulder", "elbow"],
        "model": {
            "gear_ratio": [80.0, 100.0],
            "jm": [5.313e-4, 3.0e-4],
            "jl": [6.8, 2.5],
            "kj": [3.1e4, 1.5e4],
            "dj": [47.0, 30.0],
            "dm": [1.114e-3, 8.0e-4],
            "dl": [0.0, 0.1],
        },
        "feedback": {
            "kp": [30.0, 35.0],
            "kv": [0.3, 0.2],
            "ki": [1.0, 0.8],
            "torque_limit": [5.0, 4.0],
        },
    }
    return from_params(CommonParams, params)


def _single(common: CommonParams, j: int) -> CommonParams:
    def pick(cfg: object) -> object:
        return dataclasses.replace(
            cfg,  # type: ignore[type-var]
            **{
                f.name: (getattr(cfg, f.name)[j],)
                for f in dataclasses.fields(cfg)  # type: ignore[arg-type]
                if isinstance(getattr(cfg, f.name), tuple) and getattr(cfg, f.name)
            },
        )

    return dataclasses.replace(
        common,
        joint_names=(common.joint_names[j],),
        model=pick(common.model),  # type: ignore[arg-type]
        feedback=pick(common.feedback),  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("setting", ["refilc_l", "refilc_l+trqilc_l"])
def test_mimo_equals_single_joint_runs(setting: str) -> None:
    """Decoupled joints (diagonal Pmu, Plu): two joints learn as two one-joint runs.

    The hybrid gains of eq. 32 sum over all outputs, which couples the joints; with
    ``gain_scope='joint'`` each joint has its own gain and the equivalence is exact.
    """
    common = _two_joint_common()
    ilc = ILCParams(setting=setting, gain_scope="joint")
    d_m = np.vstack([MOTOR_DISTURBANCE, 0.5 * MOTOR_DISTURBANCE])
    d_l = np.vstack([LOAD_DISTURBANCE, -0.3 * LOAD_DISTURBANCE])
    both = run_setting(
        LinearPlant(common.model, common.dt, d_m, d_l),
        make_learner(common, ilc),
        common.feedback,
        3,
    )
    for j in range(2):
        one = _single(common, j)
        alone = run_setting(
            LinearPlant(one.model, one.dt, d_m[j : j + 1], d_l[j : j + 1]),
            make_learner(one, ilc),
            one.feedback,
            3,
        )
        for m2, m1 in zip(both.metrics, alone.metrics, strict=True):
            assert m2.load_rms[j] == pytest.approx(m1.load_rms[0], rel=1e-9, abs=1e-15)
            assert m2.gamma_u[j] == pytest.approx(m1.gamma_u[0], rel=1e-9)
        np.testing.assert_allclose(
            both.final_state.r_q[j], alone.final_state.r_q[0], rtol=1e-9, atol=1e-15
        )


def _trial(learner_n: int, n: int = N, trial_id: int = 0) -> TrialData:
    z = np.zeros((learner_n, n))
    return TrialData(trial_id, z, z.copy(), z.copy())


@pytest.mark.parametrize(
    ("trial", "message"),
    [
        (_trial(1, N - 1), r"expected shape \(1, 4300\) \(joints, samples\), got \(1, 4299\)"),
        (_trial(1, 3000), r"got \(1, 3000\)"),
        (_trial(2), r"expected shape \(1, 4300\)"),
        (_trial(1, trial_id=5), "trial id: expected 0"),
    ],
)
def test_bad_trial_is_rejected_and_state_unchanged(trial: TrialData, message: str) -> None:
    learner = make_learner(COMMON, ILCParams(setting="refilc_l+trqilc_l"))
    state = initial_state(learner)
    before = (state.r_q.copy(), state.tau_nl.copy(), state.next_trial_id)
    with pytest.raises(ValueError, match=message):
        update(trial, state, learner)
    np.testing.assert_array_equal(state.r_q, before[0])
    np.testing.assert_array_equal(state.tau_nl, before[1])
    assert state.next_trial_id == before[2]


def test_nan_in_trial_is_rejected() -> None:
    learner = make_learner(COMMON, ILCParams(setting="refilc_l"))
    state = initial_state(learner)
    trial = _trial(1)
    trial.load[0, 1234] = np.nan
    with pytest.raises(ValueError, match=r"load: expected finite values.*first at sample 1234"):
        update(trial, state, learner)


def test_setting_names_and_bad_setting() -> None:
    assert parse_setting("RefILC(L)+TrqILC(M)").key == "refilc_l+trqilc_m"
    assert parse_setting("refilc_l+trqilc_l").name == "RefILC(L)+TrqILC(L)"
    with pytest.raises(ConfigError, match="setting: expected one of"):
        ILCParams(setting="refilc_x")
