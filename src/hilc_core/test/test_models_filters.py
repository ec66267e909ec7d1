"""Models, stable inversion, Q filters and the feedback controller against theory."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
from hilc_core.config import ConfigError
from hilc_core.controller import FeedbackController, continuous_transfer_function
from hilc_core.inversion import RationalFilter, inverse_of
from hilc_core.models import joint_models, perturbed, resonances, state_space, transfer_function
from hilc_core.params import FeedbackParams, ModelParams
from hilc_core.qfilter import check_rolloff, design_q, rolloff_margin
from scipy import signal

DT = 1e-3
PARAMS = ModelParams()
FREQS = np.logspace(-1, np.log10(499.0), 400)


def _band_limited_at_rest(n: int, cutoff_hz: float, seed: int) -> np.ndarray:
    """White noise low-passed below ``cutoff_hz``, zero over the first and last 10 %.

    A trial's signals start and end at rest; the inverse of a non-minimum-phase model
    needs input before a signal that is not at rest at t = 0, which no trial can give.
    """
    rng = np.random.default_rng(seed)
    sos = signal.butter(10, cutoff_hz, fs=1.0 / DT, output="sos")
    window = signal.windows.tukey(n - n // 5, alpha=0.5)
    x = np.zeros(n)
    x[n // 10 : n // 10 + len(window)] = window
    return np.asarray(signal.sosfiltfilt(sos, rng.standard_normal(n) * x) * x)


@pytest.mark.parametrize(
    ("output", "inp", "row", "col"),
    [
        ("motor", "torque", 0, 0),  # Pmu, eq. 34
        ("load", "torque", 1, 0),  # Plu, eq. 35
        ("motor", "load_torque", 0, 1),  # Pmd2, eq. 36
        ("load", "load_torque", 1, 1),  # Pld2, eq. 37
    ],
)
def test_state_space_matches_eqs_34_37(output: str, inp: str, row: int, col: int) -> None:
    """The physical-state model (the one the simulator integrates too) has the transfer
    functions written in the paper, from the torque and from the load-side disturbance."""
    ss = state_space(PARAMS)[row, col]
    tf = transfer_function(PARAMS, output, inp)  # type: ignore[arg-type]
    w = 2 * np.pi * FREQS
    a = ss.frequency_response(w).complex.ravel()
    b = tf.frequency_response(w).complex.ravel()
    np.testing.assert_allclose(a, b, rtol=1e-9)


def test_resonances_as_scenario() -> None:
    anti, res = resonances(PARAMS)
    assert anti == pytest.approx(10.7, abs=0.1)
    assert res == pytest.approx(18.6, abs=0.1)
    # they are the natural frequencies |s| of Pmu's complex zero pair (eq. 34) and pole
    # pair: the damping (zeta about 0.05 and 0.09) moves a natural frequency of this
    # two-mass system by O(zeta^2), well below 1 %
    pmu = state_space(PARAMS)[0, 0]
    zeros = [z for z in np.atleast_1d(ct.zeros(pmu)) if abs(z.imag) > 1.0]
    poles = [p for p in np.atleast_1d(ct.poles(pmu)) if abs(p.imag) > 1.0]
    assert len(zeros) == 2
    assert len(poles) == 2
    assert abs(zeros[0]) / (2 * np.pi) == pytest.approx(anti, rel=0.01)
    assert abs(poles[0]) / (2 * np.pi) == pytest.approx(res, rel=0.01)


def test_zoh_model_matches_python_control_c2d() -> None:
    m = joint_models(PARAMS, DT)
    for model, row in ((m.pmu, 0), (m.plu, 1)):
        ref = ct.c2d(state_space(PARAMS)[row, 0], DT, method="zoh")
        z = np.exp(2j * np.pi * FREQS * DT)
        np.testing.assert_allclose(model.frequency_response(FREQS), ref(z), rtol=1e-8)
        assert model.delay == 1  # one sample: ZOH of a strictly proper model


def test_plu_has_a_zero_outside_the_unit_circle() -> None:
    """Relative degree 3 -> two sampling zeros, one beyond z = -1 (SCENARIO.md)."""
    zeros = joint_models(PARAMS, DT).plu.zeros
    assert np.sum(np.abs(zeros) > 1.0) == 1
    assert np.min(zeros.real) < -1.0


@pytest.mark.parametrize("which", ["pmu", "plu"])
def test_model_after_inverse_reproduces_band_limited_signal(which: str) -> None:
    """P̂ (P̂^-1 x) = x to 1e-6 relative below the Q cutoff, edges included."""
    model = getattr(joint_models(PARAMS, DT), which)
    x = _band_limited_at_rest(4300, 30.0, seed=1)
    y = inverse_of(model).apply(x)
    back = RationalFilter.of_model(model).apply(y, before="zero")
    error = np.abs(back - x) / np.max(np.abs(x))
    assert np.max(error) < 1e-6
    # no growth at either end: the first and last samples are reproduced as well
    assert max(np.max(error[:100]), np.max(error[-100:])) < 1e-6
    # and the inverse itself stays bounded there (it may ring at the anti-resonance
    # after the signal stops, a decaying, physical response, never a growing one)
    inner = np.max(np.abs(y[500:-500]))
    assert np.max(np.abs(y[-100:])) < inner
    assert np.max(np.abs(y[:100])) < 1e-6 * inner


def test_inverse_handles_zero_outside_unit_circle_exactly() -> None:
    """(1 - b z^-1) y = x holds at every sample for the anticausal solution, |b| > 1."""
    b = -4.3
    h = RationalFilter(np.zeros(0, complex), np.array([b + 0j]), 1.0, 0, DT)
    x = np.sin(np.linspace(0.0, 3.0, 300)) ** 2
    y = h.apply(x)
    np.testing.assert_allclose(y[1:] - b * y[:-1], x[1:], atol=1e-12)
    assert np.all(np.abs(y) < 1.0)  # bounded: the stable (acausal) solution


def test_f1_dc_gain_is_gear_ratio() -> None:
    """F1 = P̂mu P̂lu^-1 maps a constant load angle to N times it (eq. 5)."""
    m = joint_models(PARAMS, DT)
    f1 = RationalFilter.of_model(m.pmu) * inverse_of(m.plu)
    assert len(f1.den_roots) == 3  # the common poles cancelled
    assert abs(f1.frequency_response(np.array([0.0]))[0]) == pytest.approx(80.0, rel=1e-9)
    np.testing.assert_allclose(f1.apply(np.full(100, 0.3)), 24.0, rtol=1e-9)


def test_q_is_zero_phase_and_has_the_designed_magnitude() -> None:
    q = design_q(30.0, 4, DT)
    x = _band_limited_at_rest(4000, 200.0, seed=2)
    y = q.apply(x)
    # zero phase: the cross-spectrum of input and output is real
    cross = np.fft.rfft(y) * np.conj(np.fft.rfft(x))
    f = np.fft.rfftfreq(len(x), DT)
    band = (f > 1) & (f < 60)
    assert np.max(np.abs(np.angle(cross[band]))) < 1e-2
    assert q.frequency_response(np.array([30.0]))[0] == pytest.approx(0.5, rel=1e-6)
    np.testing.assert_allclose(q.apply(np.full(50, 2.0)), 2.0, rtol=1e-12)


def test_q_rolloff_beats_inverse_growth_for_default_order() -> None:
    m = joint_models(PARAMS, DT)
    inv = 1.0 / np.abs(m.plu.frequency_response(FREQS))
    q = design_q(30.0, 4, DT)
    assert rolloff_margin(q, inv, FREQS) < 1.0
    # asymptotically |Q| ~ f^-8 against |P̂lu^-1| ~ f^3: from 60 to 400 Hz the product
    # falls by (400/60)^5 ~ 1e4, so it is far below its cutoff value at 400 Hz
    product = q.frequency_response(FREQS) * inv
    at_cutoff = np.interp(30.0, FREQS, product)
    assert np.interp(400.0, FREQS, product) < 1e-3 * at_cutoff
    with pytest.raises(ConfigError, match="q_order"):
        check_rolloff(design_q(30.0, 1, DT), inv, FREQS, "P̂lu^-1")


def test_controller_step_equals_its_transfer_function() -> None:
    params = FeedbackParams()
    c = FeedbackController.from_params(params, DT)
    e = np.random.default_rng(3).standard_normal(500)
    u = np.array([c.step(np.array([v]))[0] for v in e])
    tf = c.transfer_function()
    expected = signal.lfilter(np.ravel(tf.num[0][0]), np.ravel(tf.den[0][0]), e)
    np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-12)


def test_discrete_controller_approaches_continuous_at_low_frequency() -> None:
    params = FeedbackParams()
    cz = FeedbackController.from_params(params, DT).transfer_function()
    cs = continuous_transfer_function(params)
    f = np.array([0.5, 2.0, 10.0])
    dz = cz(np.exp(2j * np.pi * f * DT))
    ds = cs(2j * np.pi * f)
    # Euler's error is O(w T): 2 pi 10 Hz * 1 ms ~ 6 %
    np.testing.assert_allclose(np.abs(dz), np.abs(ds), rtol=2 * np.pi * f.max() * DT)


def test_perturbed_model_and_errors() -> None:
    p = perturbed(PARAMS, 0.15, {"kj": 1.0, "jl": -1.0})
    assert p.kj[0] == pytest.approx(3.1e4 * 1.15)
    assert p.jl[0] == pytest.approx(6.8 * 0.85)
    anti0, res0 = resonances(PARAMS)
    anti1, res1 = resonances(p)
    # this direction shifts both: anti-resonance sqrt(kj/Jl) by sqrt(1.15/0.85) = +16 %
    assert anti1 / anti0 == pytest.approx(np.sqrt(1.15 / 0.85), rel=1e-12)
    assert res1 > res0 * 1.05
    with pytest.raises(ConfigError, match="gear_ratio"):
        perturbed(PARAMS, 0.15, {"gear_ratio": 1.0})
    with pytest.raises(ConfigError, match=r"\[-1, 1\]"):
        perturbed(PARAMS, 0.15, {"kj": 2.0})
