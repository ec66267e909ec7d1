"""Identification of the nominal model (issue 17), offline, against theory and the simulator.

* the design: odd lines, the known lines skipped, one period repeated, a ramp at a speed
  that puts the transmission error on an odd line, a start at rest;
* the closed-loop FRF on the linear plant: exact up to the closed-loop transient (its
  error falls as ``rho^lead_in``, ``rho`` the slowest closed-loop pole), and at a bin
  where only a disturbance acts the direct ratio ``Y/U`` is ``-1/C``, not ``P``: the
  feedback correlation the indirect estimate avoids;
* the physical fit on the linear plant: its error is the Gauss-Newton step of the FRF's
  weighted error at the true parameters, and the general LTI model's response is the
  physical model's when its coefficients come from eqs. 34-35, 39-40;
* the intervals on synthetic data with known noise: they cover;
* the goals of issue 17 on the nonlinear simulator (every nonlinearity on, 20 s);
* the model section's round trip, and the refusals of data that cannot be identified.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from hilc_core.config import ConfigError, ParameterFile, from_params
from hilc_core.controller import FeedbackController
from hilc_core.convergence import loop_response, make_loop
from hilc_core.identification import (
    FITTED,
    FRF,
    ExcitationParams,
    FitParams,
    IdentificationError,
    IdentificationParams,
    IdentTrial,
    SafetyParams,
    Timeline,
    design_excitation,
    fit_physical,
    identify,
    lti_coefficients,
    lti_response,
    model_params,
    model_response,
    model_yaml,
    modes_of,
    predict_trial,
    safety_report,
    te_compatible_velocity,
)
from hilc_core.models import joint_models
from hilc_core.params import CommonParams
from hilc_core.runner import LinearPlant, TrialRecord, run_trial
from hilc_core.types import FloatArray
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator

CONFIG = Path(__file__).resolve().parents[3] / "config" / "hilc.yaml"
COMMON, SIM = ParameterFile.read(CONFIG).node_config("joint_sim", SimParams)
DT = COMMON.dt
TRUE = SIM.plant
N_GEAR = TRUE.gear_ratio[0]
TRUE_VALUES = {p: getattr(TRUE, p)[0] for p in FITTED}
#: Issue 17's goals: the largest relative error of each parameter from one 20 s run.
GOALS = {"jm": 0.05, "jl": 0.05, "kj": 0.05, "dj": 0.25, "dm": 0.25}
#: A shorter design for the linear-plant checks (the plant has nothing to average out).
SHORT = ExcitationParams(periods=3)


def linear_trial(
    params: ExcitationParams, disturbance: FloatArray | None = None
) -> tuple[TrialRecord, IdentTrial]:
    ex = design_excitation(params, DT)
    plant = LinearPlant(TRUE, DT, motor_disturbance=disturbance)
    controller = FeedbackController.from_params(COMMON.feedback, DT)
    record = run_trial(plant, controller, ex.feedforward(0, 1))
    return record, IdentTrial.of_record(ex, record, "linear plant")


def max_frf_error(frf: FRF) -> float:
    pm, pl = model_response(joint_models(TRUE, DT), frf.freq)
    return float(max(np.max(np.abs(frf.pmu / pm - 1)), np.max(np.abs(frf.plu / pl - 1))))


def slowest_pole() -> float:
    """The largest closed-loop pole radius of the true plant under C."""
    return make_loop(TRUE, COMMON.feedback, DT).max_pole_radius


# ---------------------------------------------------------------------------- design
def test_design_lines_are_odd_and_skip_the_known_lines() -> None:
    ex = design_excitation(ExcitationParams(), DT)
    tl = ex.timeline
    f0 = 1.0 / (tl.period * DT)
    v0 = abs(tl.motor_velocity)
    f_te = v0 / math.pi
    assert np.all(ex.lines % 2 == 1)
    assert np.all(tl.detection % 2 == 1)
    assert not set(ex.lines) & set(tl.detection)
    # the transmission error's line on an odd bin: its sidebands f_k +- f_te are even
    assert math.isclose(f_te / f0, round(f_te / f0))
    assert round(f_te / f0) % 2 == 1
    skipped = [1.0, f_te, 3 * f_te, f_te - 1.0, f_te + 1.0]
    used = np.concatenate([ex.lines, tl.detection]) * f0
    for f in skipped:
        assert np.min(np.abs(used - f)) > 0.5 * f0, f
    # every odd bin of the band is excited, a detection line or skipped (1 Hz is even)
    band = np.arange(1, tl.period // 2, 2)
    band = band[(band * f0 >= 0.5) & (band * f0 <= 60.0)]
    odd_skipped = [f for f in skipped if round(f / f0) % 2 == 1]
    assert len(band) == len(ex.lines) + len(tl.detection) + len(odd_skipped)
    assert ex.frequencies[0] == 0.5
    assert ex.frequencies[-1] <= 60.0


def test_design_repeats_one_period_on_a_ramp_from_rest() -> None:
    params = ExcitationParams()
    ex = design_excitation(params, DT)
    tl = ex.timeline
    m = tl.measured
    r = ex.torque[m].reshape(tl.periods, tl.period)
    assert np.array_equal(r, np.broadcast_to(r[0], r.shape))
    assert np.max(np.abs(ex.torque)) <= params.max_peak
    assert ex.n_samples * DT == pytest.approx(params.duration)
    speed = np.diff(ex.motor_reference) / DT
    assert np.allclose(speed[m], tl.motor_velocity, rtol=1e-9, atol=0.0)
    assert tl.motor_velocity == -te_compatible_velocity(params.min_motor_velocity, params.period)
    # at rest at both ends: a raised cosine of width w is at v0 (pi k dt / 2 w)^2 k samples
    # from its end, so the reference's first and last steps are below v0 (pi dt / w)^2
    v0 = abs(tl.motor_velocity)
    assert ex.torque[0] == 0.0
    assert ex.motor_reference[0] == 0.0
    assert abs(speed[0]) <= v0 * (math.pi * DT / params.accel) ** 2
    assert abs(speed[-1]) <= v0 * (math.pi * DT / params.stop) ** 2
    assert ex.torque[-1] == pytest.approx(0.0, abs=1e-12)
    # the spectrum of one period holds exactly the designed lines
    spectrum = np.abs(np.fft.rfft(r[0]))
    assert set(np.flatnonzero(spectrum > 1e-9 * spectrum.max())) == set(ex.lines)


def test_te_compatible_velocity_is_the_smallest_odd_multiple() -> None:
    for v_min in (0.5, 3.0, 10.0, 11.0, 11.1):
        v = te_compatible_velocity(v_min, 2.0)
        m = round(v * 2.0 / math.pi)
        assert m % 2 == 1
        assert v >= v_min > math.pi * (m - 2) / 2.0


def test_configuration_errors_name_the_parameter() -> None:
    cases = {
        "excitation.band": {"excitation": {"band": [5.0, 1.0]}},
        "excitation.direction": {"excitation": {"direction": 0}},
        "excitation.lead_in": {"excitation": {"lead_in": 0.2}},
        "excitation.periods": {"excitation": {"periods": 1}},
        "safety.load_max": {"safety": {"load_min": 1.0, "load_max": 0.5}},
        "fit.covariance": {"fit": {"covariance": "sandwich"}},
    }
    for name, section in cases.items():
        with pytest.raises(ConfigError, match=rf"^identification\.{name}"):
            from_params(IdentificationParams, section, where="identification")
    with pytest.raises(ConfigError, match=r"excitation\.period: expected a whole number"):
        design_excitation(ExcitationParams(period=2.0005), DT)
    with pytest.raises(ConfigError, match=r"excitation\.band: expected the highest line below"):
        design_excitation(ExcitationParams(band=(0.5, 600.0)), DT)


# ---------------------------------------------------------------------------- FRF, linear
def test_frf_of_the_linear_plant_is_exact_but_for_the_transient() -> None:
    # Without disturbance the indirect estimate is exact for the periodic steady state;
    # what is left is the closed-loop transient, which decays as rho^k from the start.
    # A second more of lead-in must divide the error by rho^-1000.
    rho = slowest_pole()
    errors = {
        lead_in: max_frf_error(linear_trial(replace(SHORT, lead_in=lead_in))[1].frf())
        for lead_in in (3.0, 4.0)
    }
    assert errors[4.0] / errors[3.0] == pytest.approx(rho**1000, rel=0.1)
    assert errors[4.0] < 1e-4  # orders of magnitude below what the goals need


def test_a_disturbed_bin_gives_minus_one_over_c_and_the_lines_stay_exact() -> None:
    # A periodic motor-side disturbance on even (unexcited) bins: there u = -C q_m, so
    # Y/U = -1/C (what a direct estimate converges to where disturbances dominate),
    # while the indirect estimate on the excited odd lines is unaffected.
    ex = design_excitation(SHORT, DT)
    tl = ex.timeline
    bins = np.arange(2, 80, 2)
    t = np.arange(ex.n_samples) * DT
    phases = np.random.default_rng(1).uniform(0.0, 2 * np.pi, len(bins))
    waves = np.cos(2 * np.pi * np.outer(bins / (tl.period * DT), t) + phases[:, None])
    _, trial = linear_trial(SHORT, 0.05 * waves.sum(axis=0)[None])
    frf = trial.frf()
    tolerance = 10 * slowest_pole() ** tl.lead_in  # the transient, as above
    assert max_frf_error(frf) < tolerance
    sp = frf.spectra
    loop = loop_response(TRUE, COMMON.feedback, DT, sp["freq"][bins])
    direct = sp["Ym"][bins] / sp["U"][bins]
    assert np.max(np.abs(direct * -loop.c - 1)) < tolerance
    assert np.min(np.abs(direct / loop.pmu - 1)) > 0.5


# ---------------------------------------------------------------------------- fit, linear
def _weighted_error(frf: FRF, values: dict[str, float]) -> FloatArray:
    """The fit's residual vector at ``values`` (what fit_physical minimizes)."""
    pm, pl = model_response(joint_models(model_params(values, N_GEAR), DT), frf.freq)
    e = np.concatenate(
        [(frf.pmu - pm) / np.sqrt(frf.var_pmu), (frf.plu - pl) / np.sqrt(frf.var_plu)]
    )
    return np.concatenate([e.real, e.imag])


def test_fit_of_the_linear_plant_is_the_gauss_newton_step_of_its_frf_error() -> None:
    # Near the truth the weighted least-squares estimate is theta_true + dtheta with
    # dtheta = -(J^T J)^-1 J^T e0 (e0: the weighted FRF error at the truth, J its
    # Jacobian in log parameters): the fit must land there, and inside the
    # Cauchy-Schwarz bound sqrt([(J^T J)^-1]_ii) |e0| of each parameter.
    frf = linear_trial(SHORT)[1].frf()
    fit = fit_physical(frf, N_GEAR)
    e0 = _weighted_error(frf, TRUE_VALUES)
    h = 1e-6
    jac = np.stack(
        [
            (
                _weighted_error(frf, {**TRUE_VALUES, p: TRUE_VALUES[p] * math.exp(h)})
                - _weighted_error(frf, {**TRUE_VALUES, p: TRUE_VALUES[p] * math.exp(-h)})
            )
            / (2 * h)
            for p in FITTED
        ],
        axis=1,
    )
    step = -np.linalg.lstsq(jac, e0, rcond=None)[0]
    bound = np.sqrt(np.diag(np.linalg.inv(jac.T @ jac))) * np.linalg.norm(e0)
    error = np.array([math.log(fit.values[p] / TRUE_VALUES[p]) for p in FITTED])
    assert np.allclose(error, step, rtol=0.01, atol=1e-10)
    assert np.all(np.abs(error) <= bound)
    assert fit.converged
    assert fit.values["dl"] == 0.0


def test_general_model_of_the_physical_coefficients_is_the_physical_model() -> None:
    # Two independent paths to the ZOH response of eqs. 34-35: the physical state space
    # (hilc_core.models) and the companion form of the coefficients of eqs. 39-40.
    freq = np.geomspace(0.1, 400.0, 300)
    pm, pl = model_response(joint_models(TRUE, DT), freq)
    gm, gl = lti_response(lti_coefficients(TRUE_VALUES, N_GEAR), freq, DT)
    assert np.max(np.abs(gm / pm - 1)) < 1e-8
    assert np.max(np.abs(gl / pl - 1)) < 1e-8
    modes = modes_of(lti_coefficients(TRUE_VALUES, N_GEAR))
    jm, jl, kj, dj = (TRUE_VALUES[p] for p in ("jm", "jl", "kj", "dj"))
    # eq. 34's numerator Jl s^2 + dj s + kj: the anti-resonance
    assert modes["anti_resonance"][0] == pytest.approx(math.sqrt(kj / jl) / (2 * math.pi), 1e-3)
    assert modes["anti_resonance"][1] == pytest.approx(dj / (2 * math.sqrt(kj * jl)), 1e-9)
    f_res = math.sqrt(kj * (1 / jl + 1 / (N_GEAR**2 * jm))) / (2 * math.pi)
    assert modes["resonance"][0] == pytest.approx(f_res, rel=0.01)


def test_intervals_cover_on_data_with_known_noise() -> None:
    # The true ZOH responses plus complex Gaussian errors of known variance (the level
    # of the simulator's detection lines): the 95 % intervals must cover about 95 % of
    # the time. 40 draws: a coverage of 0.85 or less has a probability of 0.5 % for an
    # exact 95 % interval; the scaled covariance (max(1, chi2_red)) is at least exact.
    frf = linear_trial(SHORT)[1].frf()
    pm, pl = model_response(joint_models(TRUE, DT), frf.freq)
    sigma_m, sigma_l = 2e-3 * np.abs(pm), 2e-2 * np.abs(pl) + 2e-6
    rng = np.random.default_rng(17)
    inside, z = [], []
    for _ in range(40):

        def noise(sigma: FloatArray) -> FloatArray:
            return np.asarray(
                sigma
                * (rng.normal(size=sigma.shape) + 1j * rng.normal(size=sigma.shape))
                / math.sqrt(2)
            )

        data = replace(
            frf,
            pmu=pm + noise(sigma_m),
            plu=pl + noise(sigma_l),
            var_pmu=sigma_m**2,
            var_plu=sigma_l**2,
        )
        fit = fit_physical(data, N_GEAR, initial=TRUE_VALUES)
        inside.append([fit.ci95[p][0] <= TRUE_VALUES[p] <= fit.ci95[p][1] for p in FITTED])
        z.append([math.log(fit.values[p] / TRUE_VALUES[p]) / fit.rel_se[p] for p in FITTED])
    coverage = np.mean(inside, axis=0)
    rms_z = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all(coverage > 0.85), dict(zip(FITTED, coverage, strict=True))
    # rms z of an exact interval is 1; its spread over 40 draws is about 0.11
    assert np.all((rms_z > 0.65) & (rms_z < 1.3)), dict(zip(FITTED, rms_z, strict=True))


# ---------------------------------------------------------------------------- simulator
@pytest.fixture(scope="module")
def simulator_runs() -> list[tuple[TrialRecord, IdentTrial]]:
    """The default 20 s design (three phase realizations) on the nonlinear simulator."""
    runs = []
    for seed in (0, 1, 2):
        ex = design_excitation(ExcitationParams(seed=seed), DT)
        controller = FeedbackController.from_params(COMMON.feedback, DT)
        record = run_trial(JointSimulator(COMMON, SIM), controller, ex.feedforward(0, 1))
        runs.append((record, IdentTrial.of_record(ex, record, f"joint_sim, phases {seed}")))
    return runs


def test_goals_on_the_simulator(simulator_runs: list[tuple[TrialRecord, IdentTrial]]) -> None:
    # Issue 17: from one run of at most 20 s with friction, transmission error,
    # quantization and d_fm on: Jm, Jl, kj within 5 %, dj, dm within 25 %, every true
    # value inside its 95 % interval. Three realizations of the random phases.
    for _, trial in simulator_runs:
        assert trial.torque.shape[1] * DT <= 20.0
        result = identify([trial], TRUE.gear_ratio)
        for row in result.rows(TRUE):
            assert row.error is not None
            assert abs(row.error) <= GOALS[row.name], (trial.source, row)
            assert row.inside, (trial.source, row)
        lti = result.joints[0].lti
        assert lti is not None
        assert lti.p_value > 0.01, trial.source


def test_the_recorded_trial_respects_the_limits_it_was_predicted_to(
    simulator_runs: list[tuple[TrialRecord, IdentTrial]],
) -> None:
    # The prediction with a prior model 30 % off (plus the Coulomb level) and the
    # simulator's trial: neither reverses, saturates nor reaches the spring rig.
    limits = SafetyParams()
    trial = simulator_runs[0][1]
    ex = design_excitation(ExcitationParams(seed=0), DT)
    prior = TRUE.scaled({"jm": 1.3, "jl": 0.7, "kj": 1.3, "dj": 0.7, "dm": 1.3})
    predicted = predict_trial(ex, prior, COMMON.feedback, friction=0.1).data
    limit = COMMON.feedback.torque_limit[0]
    before = safety_report(
        ex.timeline, predicted.torque[0], predicted.motor[0], predicted.load[0], limits, limit
    )
    after = trial.safety(0, limits, limit)
    assert before.ok, before
    assert after.ok, after
    # the prediction brackets what happened (a model 30 % off, friction as a constant)
    assert after.peak_torque < 2 * before.peak_torque
    assert after.load_range[0] == pytest.approx(before.load_range[0], rel=0.05)


def test_safety_report_names_what_went_wrong() -> None:
    limits = SafetyParams()
    at_rest = design_excitation(replace(SHORT, min_motor_velocity=0.0), DT)
    rec = predict_trial(at_rest, TRUE, COMMON.feedback).data
    report = safety_report(at_rest.timeline, rec.torque[0], rec.motor[0], rec.load[0], limits, 5.0)
    assert report.reverses
    assert "reversed" in report.problems[0]
    ex = design_excitation(SHORT, DT)
    rec = predict_trial(ex, TRUE, COMMON.feedback).data
    tight = replace(limits, load_min=-0.5)
    report = safety_report(ex.timeline, rec.torque[0], rec.motor[0], rec.load[0], tight, 0.1)
    assert report.saturated
    assert not report.reverses
    assert any("limit (0.1 N m)" in p for p in report.problems)
    assert any("left [-0.5, 0.5] rad" in p for p in report.problems)


# ---------------------------------------------------------------------------- outputs
def test_model_section_round_trip(simulator_runs: list[tuple[TrialRecord, IdentTrial]]) -> None:
    fit = identify([simulator_runs[0][1]], TRUE.gear_ratio).joints[0].physical
    text = model_yaml([fit], source="test")
    file = ParameterFile(yaml.safe_load(text), "model section")
    merged = ParameterFile.read(CONFIG).updated({"/**": file.section("/**")})
    common = from_params(CommonParams, merged.section("/**"))
    # six significant digits: a relative rounding error of at most 5e-6
    for p in FITTED:
        assert getattr(common.model, p)[0] == pytest.approx(fit.values[p], rel=5e-6)
    assert common.model.gear_ratio == TRUE.gear_ratio
    assert common.model.dl == (0.0,)
    assert all(isinstance(v, float) for v in file.section("/**")["model"]["gear_ratio"])


def test_result_model_and_rows(simulator_runs: list[tuple[TrialRecord, IdentTrial]]) -> None:
    result = identify([t for _, t in simulator_runs[:2]], TRUE.gear_ratio, joint_names=["j"])
    model = result.model
    assert model.n_joints == 1
    rows = result.rows(TRUE)
    assert [r.name for r in rows] == list(FITTED)
    assert all(r.value == getattr(model, r.name)[0] for r in rows)
    # two trials: twice the lines, a narrower interval than one alone
    single = identify([simulator_runs[0][1]], TRUE.gear_ratio)
    assert len(result.joints[0].frf.freq) == 2 * len(single.joints[0].frf.freq)
    assert sum(r.rel_se for r in rows) < sum(r.rel_se for r in single.rows(TRUE))
    data = result.to_dict(TRUE)
    assert data["parameters"][0]["true"] == TRUE.jm[0]
    assert data["joints"][0]["lti"] is not None
    assert "OUTSIDE" not in result.report(TRUE)


# ---------------------------------------------------------------------------- refusals
def test_data_that_cannot_be_identified_is_refused() -> None:
    record, trial = linear_trial(SHORT)
    tl = trial.timeline
    d = record.data

    def make(**changes: object) -> IdentTrial:
        fields = {
            "torque": d.torque,
            "motor": d.motor,
            "load": d.load,
            "excitation": trial.excitation,
        }
        fields.update(changes)  # type: ignore[arg-type]
        return IdentTrial(tl, source="bag", **fields)  # type: ignore[arg-type]

    cut = tl.measured.stop - 1
    with pytest.raises(IdentificationError, match=r"^bag: too short: \d+ samples, the measured"):
        make(
            torque=d.torque[:, :cut],
            motor=d.motor[:, :cut],
            load=d.load[:, :cut],
            excitation=trial.excitation[:, :cut],
        )
    with pytest.raises(
        IdentificationError, match="not an identification trial: the feedforward torque is zero"
    ):
        make(excitation=np.zeros_like(trial.excitation))
    shifted = trial.excitation.copy()
    shifted[:, tl.measured.stop - 5] += 0.1
    with pytest.raises(IdentificationError, match="does not repeat every 2000 samples"):
        make(excitation=shifted)
    holes = d.load.copy()
    holes[:, tl.lead_in + 10] = np.nan
    with pytest.raises(IdentificationError, match="load has missing or non-finite samples"):
        make(load=holes)
    with pytest.raises(IdentificationError, match="no identification trial"):
        identify([], TRUE.gear_ratio)
    with pytest.raises(IdentificationError, match="expected schema"):
        Timeline.from_dict({"schema": "other"})
    with pytest.raises(IdentificationError, match="no 'detection'"):
        Timeline.from_dict({k: v for k, v in tl.to_dict().items() if k != "detection"})
    assert Timeline.from_dict(tl.to_dict()).to_dict() == tl.to_dict()
    frf = trial.frf()
    one = slice(0, 1)
    few = replace(
        frf,
        freq=frf.freq[one],
        pmu=frf.pmu[one],
        plu=frf.plu[one],
        var_pmu=frf.var_pmu[one],
        var_plu=frf.var_plu[one],
    )
    with pytest.raises(IdentificationError, match="cannot determine 6 parameters"):
        fit_physical(few, N_GEAR, FitParams(fit_dl=True))
