"""hilc_core's offline runner on joint_sim's nonlinear, quantized plant (no ROS).

Theorem 1 decides what to expect: with the accurate model every beta is 0, and with the
15 % error that moves the nominal resonances *up* (nominal lighter and stiffer than the
plant) beta_r(L) and beta_u(L) are below 1, so 30 iterations must stay bounded. With the
error in the opposite direction beta_r(L) = 1.2 and the reference ILC must diverge, slowly
and no faster than beta_r predicts; that is the experiment's 15 % case (docs/RESULTS.md).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from hilc_core.config import ParameterFile
from hilc_core.convergence import setting_beta
from hilc_core.ilc import ILCParams, make_learner
from hilc_core.metrics import TrialMetrics
from hilc_core.models import perturbed
from hilc_core.params import ModelParams
from hilc_core.runner import run_setting
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator

CONFIG = Path(__file__).resolve().parents[1] / "config" / "hilc.yaml"
COMMON, SIM = ParameterFile.read(CONFIG).node_config("joint_sim", SimParams)
HIGHER = {"jm": -1.0, "jl": -1.0, "kj": 1.0, "dj": 1.0, "dm": -1.0, "dl": -1.0}
LOWER = {name: -sign for name, sign in HIGHER.items()}
SETTINGS = ["none", "refilc_l", "trqilc_m", "refilc_l+trqilc_m", "refilc_l+trqilc_l"]
NOMINALS = {
    "accurate": SIM.plant,
    "15% error, resonances up": perturbed(SIM.plant, 0.15, HIGHER),
}
DIVERGENT = {"15% error, resonances down": perturbed(SIM.plant, 0.15, LOWER)}


@functools.cache
def _run(
    case: str, setting: str, iterations: int, monitor: str = "freeze"
) -> tuple[TrialMetrics, ...]:
    nominal = {**NOMINALS, **DIVERGENT}[case]
    learner = make_learner(COMMON, ILCParams(setting=setting, monitor=monitor), model=nominal)
    plant = JointSimulator(COMMON, SIM)
    return run_setting(plant, learner, COMMON.feedback, iterations, seed=SIM.seed).metrics


def _beta_r(nominal: ModelParams) -> float:
    beta = setting_beta("refilc_l", SIM.plant, COMMON, nominal_model=nominal).beta_r
    assert beta is not None
    return beta


@pytest.mark.slow
@pytest.mark.parametrize("case", list(NOMINALS))
@pytest.mark.parametrize("setting", SETTINGS)
def test_30_iterations_stay_bounded(case: str, setting: str) -> None:
    """No trial is worse than the initial run, and the last ten show no growth."""
    if case != "accurate":
        assert _beta_r(NOMINALS[case]) < 1.0  # the premise: Theorem 1 predicts convergence
    metrics = _run(case, setting, 30)
    rms = np.array([m.load_rms[0] for m in metrics])
    peak = np.array([m.load_max[0] for m in metrics])
    # quantization and friction make the initial run's error itself vary by a few %
    assert np.all(rms <= 1.1 * rms[0]), rms
    assert np.all(peak <= 1.1 * peak[0]), peak
    assert rms[-1] <= 1.5 * np.min(rms[-10:]), rms[-10:]
    if setting.startswith("refilc"):
        # learning settings reach the encoder's resolution: one count / sqrt(12) x 1.5
        floor = 2 * np.pi / SIM.encoders.load_counts_per_rev[0] / np.sqrt(12.0)
        assert rms[-1] < 1.5 * floor


@pytest.mark.slow
def test_reference_ilc_diverges_as_theorem1_predicts_when_beta_exceeds_1() -> None:
    """Resonances down 15 %: beta_r(L) > 1, and RefILC(L)'s error grows from iteration 5 on,
    by at most beta_r per iteration (the growing 10-12 Hz part is only part of the RMS)."""
    beta = _beta_r(DIVERGENT["15% error, resonances down"])
    assert beta > 1.0
    # the raw law: no divergence monitor stepping in
    runs = _run("15% error, resonances down", "refilc_l", 10, "off")
    rms = np.array([m.load_rms[0] for m in runs])
    growth = rms[6:] / rms[5:-1]
    assert np.all(growth > 1.0), growth
    assert np.all(growth <= beta), (growth, beta)


def test_divergence_monitor_freezes_at_the_best_trial() -> None:
    """The same divergent case with the monitor (freeze): it acts once the RMS has risen
    for ``monitor_window`` trials to ``monitor_growth`` x the best, and from then on every
    trial runs the best trial's arrays: the simulator is deterministic, so each repeats the
    best trial's error exactly, where the raw law keeps growing."""
    params = ILCParams(setting="refilc_l")
    raw = np.array(
        [m.load_rms[0] for m in _run("15% error, resonances down", "refilc_l", 14, "off")]
    )
    metrics = _run("15% error, resonances down", "refilc_l", 14, "freeze")
    rms = np.array([m.load_rms[0] for m in metrics])
    acted = [m.trial_id for m in metrics if m.monitor]
    assert len(acted) == 1, acted
    k = acted[0]
    assert [m.monitor for m in metrics if m.monitor] == ["freeze"]
    best = int(np.argmin(rms[: k + 1]))
    window = rms[k - params.monitor_window : k + 1]
    assert np.all(np.diff(window) > 0.0)
    assert rms[k] >= params.monitor_growth * rms[best]
    np.testing.assert_array_equal(rms[: k + 1], raw[: k + 1])  # the same law until then
    np.testing.assert_allclose(rms[k + 1 :], rms[best], rtol=1e-12)
    assert raw[-1] > 1.5 * rms[best]  # what it prevented
