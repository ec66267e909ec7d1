"""The user's trajectories, models, controllers and Q filters against theory (issue 15).

Each check compares with an independent computation: python-control's own discretization
and simulation, scipy's filters, exact polynomials, the planner's trajectory.
"""

from __future__ import annotations

import tracemalloc
import warnings
from pathlib import Path

import control as ct
import numpy as np
import pytest
from hilc_core.controller import coefficients
from hilc_core.inversion import RationalFilter, inverse_of
from scipy import signal

from hilc_core import (
    CommonParams,
    ConfigError,
    FeedbackController,
    FeedbackParams,
    ILCParams,
    JointModels,
    Learner,
    LinearPlant,
    LTIController,
    ModelParams,
    ParameterFile,
    RolloffWarning,
    SaturationWarning,
    TrajectoryWarning,
    check_rolloff,
    design_q,
    desired_load,
    from_params,
    joint_models,
    load_csv,
    make_controller,
    make_learner,
    nominal_models,
    reference_array,
    resample,
    run_setting,
    state_space,
    zero_phase,
)

DT = 0.001
COMMON = CommonParams()
ONE = (1.0,)
DOUBLE_MASS = ModelParams(gear_ratio=ONE, jm=ONE, jl=ONE, kj=(100.0,), dj=ONE, dm=ONE, dl=ONE)
DT_DM = 0.02
COMMON_DM = CommonParams(dt=DT_DM, model=DOUBLE_MASS)
FREQS = np.linspace(0.1, 499.0, 300)


def _smooth_move(t: np.ndarray, t0: float, length: float) -> np.ndarray:
    """A septic rest-to-rest polynomial from 0 to 1 (zero derivatives up to the third)."""
    x = np.clip((t - t0) / length, 0.0, 1.0)
    return np.asarray(x**4 * (35 - 84 * x + 70 * x**2 - 20 * x**3))


def _double_mass_learner(q_cutoff_hz: float = 5.0) -> Learner:
    """RefILC(L) on the double mass at 20 ms, learning a 2 s move that starts at 1 s."""
    t = np.arange(0.0, 4.0, DT_DM)
    ilc = ILCParams(setting="refilc_l", q_cutoff_hz=q_cutoff_hz, start_ramp=0.5)
    return make_learner(COMMON_DM, ilc, reference=_smooth_move(t, 1.0, 2.0))


# ------------------------------------------------------------------ models


def test_models_from_transfer_functions_equal_the_physical_ones() -> None:
    """Continuous TFs (ZOH at dt by from_lti) and discrete ones give the models of eqs. 34-35."""
    sys = state_space(DOUBLE_MASS)
    physical = joint_models(DOUBLE_MASS, DT_DM)
    from_tf = JointModels.from_lti(ct.ss2tf(sys[0, 0]), ct.ss2tf(sys[1, 0]), DT_DM)
    discrete = JointModels.from_lti(
        ct.c2d(sys[0, 0], DT_DM, "zoh"), ct.c2d(ct.ss2tf(sys[1, 0]), DT_DM, "zoh"), DT_DM
    )
    f = np.linspace(0.05, 24.0, 200)
    for m in (from_tf, discrete):
        for a, b in ((m.pmu, physical.pmu), (m.plu, physical.plu)):
            assert a.delay == b.delay == 1
            np.testing.assert_allclose(a.frequency_response(f), b.frequency_response(f), rtol=1e-7)


def test_user_models_are_refused_with_reasons() -> None:
    s = ct.tf("s")
    good = 1 / (s * (s + 1))
    with pytest.raises(ConfigError, match=r"sample time dt = 0\.02"):
        JointModels.from_lti(ct.c2d(good, 0.01), good, DT_DM)
    with pytest.raises(ConfigError, match="SISO"):
        JointModels.from_lti(state_space(DOUBLE_MASS), good, DT_DM)
    with pytest.raises(ConfigError, match="causal"):
        JointModels.from_lti(ct.tf([1, 0, 0], [1, 1], DT_DM), good, DT_DM)
    with pytest.raises(ConfigError, match="unit circle"):
        JointModels.from_lti(good, ct.tf([1, 1], [1, 0, 0], DT_DM), DT_DM)
    with pytest.raises(ConfigError, match="LTI object"):
        JointModels.from_lti("1/s", good, DT_DM)  # type: ignore[arg-type]


def test_learner_with_user_models_equals_the_physical_learner() -> None:
    sys = state_space(DOUBLE_MASS)
    models = [JointModels.from_lti(sys[0, 0], sys[1, 0], DT_DM)]
    t = np.arange(0.0, 4.0, DT_DM)
    r = _smooth_move(t, 1.0, 2.0)
    ilc = ILCParams(setting="refilc_l+trqilc_l", q_cutoff_hz=5.0, start_ramp=0.5)
    a = make_learner(COMMON_DM, ilc, reference=r)
    b = make_learner(COMMON_DM, ilc, models=models, reference=r)
    np.testing.assert_allclose(a.q_md, b.q_md, rtol=0.0, atol=1e-9)
    other = [JointModels.from_lti(sys[0, 0], sys[1, 0], 0.01)]
    with pytest.raises(ConfigError, match=r"models\[0\]: expected models sampled at dt = 0\.02"):
        make_learner(COMMON_DM, ilc, models=other, reference=r)


def test_model_lti_from_yaml(tmp_path: Path) -> None:
    """model_lti's num/den (all joints alike) are the models the learner inverts."""
    sys = ct.ss2tf(state_space(DOUBLE_MASS))
    pmu, plu = sys[0, 0], sys[1, 0]
    changes = {
        "dt": DT_DM,
        "model": {name: list(getattr(DOUBLE_MASS, name)) for name in ("gear_ratio", "jm", "jl")},
        "model_lti": {
            "pmu_num": [float(v) for v in pmu.num_list[0][0]],
            "pmu_den": [float(v) for v in pmu.den_list[0][0]],
            "plu_num": [float(v) for v in plu.num_list[0][0]],
            "plu_den": [float(v) for v in plu.den_list[0][0]],
        },
    }
    path = ParameterFile.read(_config()).updated({"/**": changes}).write(tmp_path / "c.yaml")
    (m,) = nominal_models(_common(path))
    physical = joint_models(DOUBLE_MASS, DT_DM)
    f = np.linspace(0.05, 24.0, 100)
    np.testing.assert_allclose(
        m.plu.frequency_response(f), physical.plu.frequency_response(f), rtol=1e-7
    )


# ------------------------------------------------------------------ controllers


def test_lti_controller_reproduces_the_cascade() -> None:
    """The cascade's C(z) given as an LTI object steps to the cascade's torques."""
    params = FeedbackParams(kp=(30.0, 20.0), kv=(0.3, 0.5), ki=(1.0, 2.0), torque_limit=(5.0, 5.0))
    cascade = FeedbackController.from_params(params, DT)
    lti = LTIController([cascade.transfer_function(j) for j in range(2)], DT)
    e = np.random.default_rng(0).standard_normal((2, 500)) * 1e-3
    a = np.stack([cascade.step(e[:, k]).copy() for k in range(500)], axis=1)
    b = np.stack([lti.step(e[:, k]).copy() for k in range(500)], axis=1)
    np.testing.assert_allclose(b, a, rtol=0.0, atol=1e-9 * np.max(np.abs(a)))


def test_lti_controller_of_mixed_orders_matches_python_control() -> None:
    s = ct.tf("s")
    pid = (10 + 10 / s) * (s + 1) / (0.02 * s + 1)
    lead = ct.tf([2.0, -1.8], [1.0, -0.5], DT_DM)
    c = LTIController([pid, lead], DT_DM, limit=[np.inf, 3.0])
    assert c.order == 2
    e = np.random.default_rng(1).standard_normal((2, 300))
    u = np.stack([c.step(e[:, k]).copy() for k in range(300)], axis=1)
    pid_d = ct.c2d(pid, DT_DM, "tustin")
    for j, sys in enumerate((pid_d, lead)):
        t = np.arange(300) * DT_DM
        ref = ct.forced_response(sys, t, e[j]).outputs
        np.testing.assert_allclose(u[j], ref, rtol=1e-9, atol=1e-12)
    assert c.limit_torque(np.array([10.0, 10.0])).tolist() == [10.0, 3.0]


def test_lti_controller_step_allocates_no_array() -> None:
    """The 1 kHz path allocates no array per sample: tracemalloc's peak over 1000 steps
    stays below one state array (200 joints of order 8: 12.8 kB), where an allocating
    product (``A @ x``) would reach it."""
    n_joints, order = 200, 8
    rng = np.random.default_rng(2)
    den = np.poly(rng.uniform(-0.9, 0.9, order))
    c = LTIController(ct.tf(rng.standard_normal(order + 1), den, DT), DT, n_joints=n_joints)
    e = np.full(n_joints, 1e-3)
    for _ in range(10):
        c.step(e)
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        start = tracemalloc.get_traced_memory()[0]
        for _ in range(1000):
            c.step(e)
        peak = tracemalloc.get_traced_memory()[1] - start
    finally:
        tracemalloc.stop()
    assert peak < n_joints * order * 8 / 4


def test_make_controller_from_the_feedback_section() -> None:
    cascade = make_controller(FeedbackParams(), DT)
    assert isinstance(cascade, FeedbackController)
    b0, b1, b2 = coefficients(FeedbackParams(), DT)
    lti = make_controller(
        FeedbackParams(form="lti", num=(b0[0], b1[0], b2[0]), den=(1.0, -1.0, 0.0)), DT, 1
    )
    assert isinstance(lti, LTIController)
    e = np.sin(np.arange(200) * 0.05) * 1e-3
    for k in range(200):
        a = cascade.step(np.array([e[k]]))
        b = lti.step(np.array([e[k]]))
        assert b[0] == pytest.approx(a[0], rel=1e-9, abs=1e-12)
    with pytest.raises(ConfigError, match=r"feedback\.num"):
        make_controller(FeedbackParams(form="lti"), DT, 1)


# ------------------------------------------------------------------ Q filters


def test_user_sos_design_is_zero_phase_with_its_own_magnitude() -> None:
    sos = signal.cheby2(6, 60.0, 40.0, output="sos", fs=1.0 / DT)
    q = zero_phase(sos, DT)
    _, h = signal.sosfreqz(sos, worN=FREQS, fs=1.0 / DT)
    np.testing.assert_allclose(q.frequency_response(FREQS), np.abs(h) ** 2, rtol=1e-12)
    # the -3 dB point of Q1 is where it measures the roll-off from
    _, hc = signal.sosfreqz(sos, worN=[q.cutoff_hz], fs=1.0 / DT)
    assert abs(hc[0]) == pytest.approx(1.0 / np.sqrt(2.0), rel=1e-3)
    assert q.order == 6
    # zero phase: an impulse in the middle comes out symmetric
    x = np.zeros(4001)
    x[2000] = 1.0
    y = q.apply(x)
    np.testing.assert_allclose(y, y[::-1], atol=1e-12)
    assert int(np.argmax(y)) == 2000


def test_user_sos_designs_are_refused_with_reasons() -> None:
    with pytest.raises(ConfigError, match="stable"):
        zero_phase(np.array([[1.0, 0.0, 0.0, 1.0, -2.5, 1.0]]), DT)
    with pytest.raises(ConfigError, match="amplify a constant"):
        zero_phase(np.array([[2.0, 0.0, 0.0, 1.0, 0.0, 0.0]]), DT)
    with pytest.raises(ConfigError, match="low-pass"):
        zero_phase(signal.butter(2, 50.0, "high", output="sos", fs=1.0 / DT), DT)
    with pytest.raises(ConfigError, match=r"\(n_sections, 6\)"):
        zero_phase(np.ones((2, 5)), DT)


def test_user_sos_and_rolloff_from_the_configuration() -> None:
    """``ilc.q_sos`` is the learner's Q and the convergence analysis'; ``ilc.rolloff``
    turns the roll-off error into a warning."""
    from hilc_core.convergence import setting_beta
    from hilc_core.models import perturbed

    sos = signal.cheby2(6, 60.0, 40.0, output="sos", fs=1.0 / DT)
    ilc = from_params(ILCParams, {"q_sos": [float(v) for v in sos.ravel()], "setting": "refilc_l"})
    learner = make_learner(COMMON, ilc)
    np.testing.assert_allclose(
        learner.qr.frequency_response(FREQS), zero_phase(sos, DT).frequency_response(FREQS)
    )
    # a 20 Hz Butterworth given as SOS: Theorem 1's beta_r as for q_cutoff_hz = 20, not 30
    off = perturbed(COMMON.model, 0.15, {"jl": 1.0, "kj": -1.0})
    butter = signal.butter(4, 20.0, output="sos", fs=1.0 / DT)
    given = from_params(ILCParams, {"q_sos": [float(v) for v in butter.ravel()]})
    b_sos, b20, b30 = (
        setting_beta("refilc_l", off, COMMON, p).beta_r
        for p in (given, ILCParams(q_cutoff_hz=20.0), ILCParams())
    )
    assert b_sos == pytest.approx(b20, rel=1e-6)
    assert abs(b_sos - b30) > 1e-3 * b30
    with pytest.raises(ConfigError, match="six numbers per second-order section"):
        from_params(ILCParams, {"q_sos": [1.0, 0.0, 0.0, 1.0, 0.0]})
    slow = from_params(ILCParams, {"q_order": 1, "rolloff": "warn"})
    with pytest.warns(RolloffWarning):
        make_learner(COMMON, slow)


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 8])
def test_butterworth_of_any_order(order: int) -> None:
    q = design_q(30.0, order, DT)
    expected = 1.0 / (1.0 + (np.tan(np.pi * FREQS * DT) / np.tan(np.pi * 30.0 * DT)) ** (2 * order))
    np.testing.assert_allclose(q.frequency_response(FREQS), expected, rtol=1e-6, atol=1e-300)


def test_cutoff_at_or_above_nyquist_is_a_clear_error() -> None:
    for cutoff in (25.0, 30.0):
        with pytest.raises(ConfigError, match=r"below the Nyquist frequency 1/\(2 dt\)"):
            make_learner(COMMON_DM, ILCParams(setting="refilc_l", q_cutoff_hz=cutoff))


def test_cutoff_above_half_nyquist_is_checked_at_nyquist() -> None:
    """The issue's crash (12.6 Hz at 20 ms): now a learner, judged at Nyquist."""
    learner = _double_mass_learner(q_cutoff_hz=12.6)
    assert learner.qr.cutoff_hz == 12.6


def test_rolloff_rule_warns_or_raises_as_asked() -> None:
    m = joint_models(COMMON.model, DT)
    inv = 1.0 / np.abs(m.plu.frequency_response(FREQS))
    slow = design_q(30.0, 1, DT)  # |Q| ~ f^-2 cannot beat |P̂lu^-1| ~ f^3
    with pytest.raises(ConfigError, match="roll-off"):
        check_rolloff(slow, inv, FREQS, "P̂lu^-1")
    with pytest.warns(RolloffWarning, match="roll-off"):
        margin = check_rolloff(slow, inv, FREQS, "P̂lu^-1", "warn")
    assert margin >= 1.0
    assert check_rolloff(design_q(30.0, 4, DT), inv, FREQS, "P̂lu^-1") < 1.0
    with pytest.warns(RolloffWarning):
        make_learner(COMMON, ILCParams(q_order=1), rolloff="warn")


# ------------------------------------------------------------------ trajectories


def test_reference_array_validation() -> None:
    ok = reference_array(np.zeros(50), 2)
    assert ok.shape == (2, 50)
    bad = np.zeros((1, 50))
    bad[0, 17] = np.nan
    with pytest.raises(ConfigError, match="sample 17"):
        reference_array(bad, 1)
    with pytest.raises(ConfigError, match="at least 10 samples"):
        reference_array(np.zeros(5), 1)
    with pytest.raises(ConfigError, match=r"shape \(2, n_samples\)"):
        reference_array(np.zeros((3, 50)), 2)


def test_planner_as_a_user_array_gives_the_same_learner() -> None:
    """The planner stays one source: its array given by the user changes nothing."""
    ilc = ILCParams(setting="refilc_l")
    a = make_learner(COMMON, ilc)
    b = make_learner(COMMON, ilc, reference=desired_load(COMMON.trajectory, DT, 1))
    assert a.lead_in == b.lead_in == 0
    np.testing.assert_array_equal(a.q_md, b.q_md)


def test_resample_is_exact_for_cubics_and_hermite_data() -> None:
    t = np.array([0.0, 0.13, 0.4, 0.71, 1.0])
    cubic = np.poly1d([2.0, -1.0, 0.5, 0.1])
    y = resample(t, cubic(t), DT)
    grid = np.arange(y.shape[1]) * DT
    assert y.shape == (1, 1001)
    np.testing.assert_allclose(y[0], cubic(grid), atol=1e-12)
    y2 = resample(t, np.stack([cubic(t)] * 2), DT, velocities=np.stack([cubic.deriv()(t)] * 2))
    np.testing.assert_allclose(y2[1], cubic(grid), atol=1e-12)
    with pytest.raises(ConfigError, match="strictly increasing"):
        resample([0.0, 0.2, 0.2], [0.0, 1.0, 2.0], DT)


def test_csv_with_header_and_times(tmp_path: Path) -> None:
    t = np.arange(0.0, 1.0 + 1e-9, 0.01)
    a, b = 0.3 * t**3, -0.2 * t**2
    path = tmp_path / "q.csv"
    rows = "".join(
        f"{float(ti)!r},{float(bi)!r},{float(ai)!r}\n" for ti, ai, bi in zip(t, a, b, strict=True)
    )
    path.write_text("time,j2,j1\n" + rows)
    q = load_csv(path, DT, ["j1", "j2"])
    grid = np.arange(q.shape[1]) * DT
    np.testing.assert_allclose(q[0], 0.3 * grid**3, atol=1e-12)
    np.testing.assert_allclose(q[1], -0.2 * grid**2, atol=1e-12)
    plain = tmp_path / "plain.csv"
    plain.write_text("".join(f"{float(v)!r}\n" for v in a))
    np.testing.assert_array_equal(load_csv(plain, 0.01)[0], a)
    with pytest.raises(ConfigError, match="j3"):
        load_csv(path, DT, ["j1", "j3"])


def test_csv_trajectory_from_yaml_sets_the_trial_length(tmp_path: Path) -> None:
    t = np.arange(0.0, 2.0, DT)
    q = 0.1 * _smooth_move(t, 0.3, 1.0)
    csv = tmp_path / "q.csv"
    csv.write_text("".join(f"{float(v)!r}\n" for v in q))
    changes = {"trajectory": {"source": "csv", "csv_path": str(csv)}}
    path = ParameterFile.read(_config()).updated({"/**": changes}).write(tmp_path / "c.yaml")
    common = _common(path)
    assert common.n_samples == len(q)
    learner = make_learner(common, ILCParams(start_ramp=0.2))
    np.testing.assert_array_equal(learner.q_ld[0, : len(q)], q)


def test_reference_not_at_rest_is_refused_or_pre_actuated() -> None:
    """The issue's funnysin: F1's acausal part needs motor motion before t = 0."""
    t = np.arange(0.0, 3.0, DT_DM)
    x = np.sin(t)
    r = np.sign(x) * ((np.abs(x) + 0.01) ** 0.2 - 0.01**0.2)
    ilc = ILCParams(setting="refilc_l", q_cutoff_hz=5.0, start_ramp=0.5)
    with pytest.raises(ConfigError, match=r"starts at rest.*1\.7\d rad of motor motion"):
        make_learner(COMMON_DM, ilc, reference=r)
    with pytest.warns(TrajectoryWarning) as caught:
        learner = make_learner(COMMON_DM, ilc, reference=r, pre_actuation="lead_in")
    # funnysin's cusp is far above Q's band, and it stops mid-swing at 3 s
    messages = " ".join(str(w.message) for w in caught)
    assert "above Q's cutoff" in messages
    assert "does not end at rest" in messages
    m = learner.lead_in
    assert m > 0
    assert learner.n_samples == len(r) + m
    np.testing.assert_array_equal(learner.q_ld[0, m : m + len(r)], r)
    # the trial starts at rest: F1's response before the lead-in has decayed to 1e-12
    span = float(np.ptp(learner.q_md[0, : learner.n_samples]))
    assert abs(learner.q_md[0, 0]) <= 1e-11 * span
    # and the pre-actuation is what the exact inverse asks: the same F1 over a longer run-up
    m1 = joint_models(DOUBLE_MASS, DT_DM)
    f1 = RationalFilter.of_model(m1.pmu) * inverse_of(m1.plu)
    longer = f1.apply(np.concatenate([np.zeros(200), r]))
    np.testing.assert_allclose(learner.q_md[0, :m], longer[200 - m : 200], atol=1e-11 * span)


def test_reference_not_ending_at_rest_is_warned_about() -> None:
    t = np.arange(0.0, 4.0, DT_DM)
    ilc = ILCParams(setting="refilc_l", q_cutoff_hz=5.0, start_ramp=0.5)
    with pytest.warns(TrajectoryWarning) as caught:
        make_learner(COMMON_DM, ilc, reference=_smooth_move(t, 1.0, 4.0))
    # cut mid-move at 4 s: the hold after the end is a kink, content above Q's band too
    messages = [str(w.message) for w in caught]
    assert any("does not end at rest (its last step is 0.0" in m for m in messages)
    assert any("above Q's cutoff" in m for m in messages)


def test_smooth_references_raise_no_warning() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make_learner(COMMON, ILCParams())
        _double_mass_learner()


# ------------------------------------------------------------------ saturation


def test_saturation_is_counted_and_warned_once() -> None:
    """A limit below the move's torque: counts per trial in the metrics, one warning."""
    learner = _double_mass_learner()
    s = ct.tf("s")
    controller = LTIController((10 + 10 / s) * (s + 1) / (0.02 * s + 1), DT_DM, limit=2.0)
    with pytest.warns(SaturationWarning) as record:
        result = run_setting(
            LinearPlant(DOUBLE_MASS, DT_DM), learner, controller, 2, keep_records=True
        )
    assert len([w for w in record if issubclass(w.category, SaturationWarning)]) == 1
    for m, rec in zip(result.metrics, result.records, strict=True):
        clipped = int(np.sum(np.abs(rec.data.torque) >= 2.0))
        assert clipped > 0
        assert m.counts["torque_limited"] == clipped


# ------------------------------------------------------------------ helpers


def _config() -> Path:
    return Path(__file__).resolve().parents[3] / "config" / "hilc.yaml"


def _common(path: Path) -> CommonParams:
    """The ``/**`` section of a parameter file, validated as every node validates it."""
    return from_params(CommonParams, ParameterFile.read(path).section("/**"))
