"""Filtering many joints at once gives exactly what filtering each joint alone gives.

The learner filters every joint's row of a trial together (rows sharing a filter in one
``scipy.signal`` call along the last axis); the numbers must be those of the one-joint
computation bit for bit, since the main job's results are compared to 1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest
from hilc_core.inversion import RationalFilter, apply_rows, inverse_of
from hilc_core.models import joint_models, perturbed
from hilc_core.params import ModelParams
from hilc_core.qfilter import design_q
from scipy import signal

DT = 1e-3
PARAMS = ModelParams()


def _signals(n_rows: int, n: int, seed: int) -> np.ndarray:
    """Smooth random rows that do not start or end at zero (the held edges matter)."""
    rng = np.random.default_rng(seed)
    sos = signal.butter(4, 20.0, fs=1.0 / DT, output="sos")
    return np.asarray(signal.sosfilt(sos, rng.standard_normal((n_rows, n)), axis=-1) + 0.3)


def _joint_filters() -> list[RationalFilter]:
    """P̂lu^-1 of three different joints and a copy of the first (four rows)."""
    models = [
        joint_models(PARAMS, DT),
        joint_models(perturbed(PARAMS, 0.15, {"kj": 1.0, "jl": -1.0}), DT),
        joint_models(perturbed(PARAMS, 0.3, {"jm": 1.0, "dj": -1.0}), DT),
    ]
    filters = [inverse_of(m.plu) for m in models]
    return [*filters, filters[0]]


@pytest.mark.parametrize("before", ["hold", "zero"])
def test_rows_are_filtered_exactly_as_one_at_a_time(before: str) -> None:
    filters = _joint_filters()
    x = _signals(len(filters), 1500, seed=1)
    together = apply_rows(filters, x, before)  # type: ignore[arg-type]
    for j, f in enumerate(filters):
        np.testing.assert_array_equal(together[j], f.apply(x[j], before))  # type: ignore[arg-type]
    # the copy of joint 0 shares its group, the different joints do not
    keys = [f.key() for f in filters]
    assert keys[3] == keys[0]
    assert len(set(keys)) == 3


def test_identical_rows_give_identical_results() -> None:
    f = inverse_of(joint_models(PARAMS, DT).plu)
    row = _signals(1, 800, seed=2)[0]
    out = apply_rows([f] * 6, np.tile(row, (6, 1)))
    np.testing.assert_array_equal(out, np.tile(f.apply(row), (6, 1)))


def test_apply_rows_refuses_a_filter_count_other_than_the_rows() -> None:
    f = inverse_of(joint_models(PARAMS, DT).plu)
    with pytest.raises(ValueError, match=r"expected \(2, n_samples\).*got shape \(3, 10\)"):
        apply_rows([f, f], np.zeros((3, 10)))


def test_pole_on_the_unit_circle_refuses_a_held_start_in_any_row() -> None:
    # P̂mu has the rigid-body integrator (a pole at z = 1)
    pmu = RationalFilter.of_model(joint_models(PARAMS, DT).pmu)
    x = np.zeros((3, 50))
    x[2, 0] = 0.25
    with pytest.raises(ValueError, match=r"x\[0\] = 0.25 \(row 2\)"):
        pmu.apply(x, before="hold")
    np.testing.assert_array_equal(pmu.apply(x[:2], before="hold"), np.zeros((2, 50)))


def test_q_with_its_cached_steady_state_is_sosfiltfilt_exactly() -> None:
    q = design_q(30.0, 4, DT)
    x = _signals(6, 2000, seed=3)
    padded = np.concatenate(
        [np.repeat(x[:, :1], q.pad, axis=1), x, np.repeat(x[:, -1:], q.pad, axis=1)], axis=1
    )
    reference = signal.sosfiltfilt(q.sos, padded, axis=-1, padtype=None)[:, q.pad : -q.pad]
    np.testing.assert_array_equal(q.apply(x), reference)
    np.testing.assert_array_equal(q.apply(x[4]), reference[4])


def test_following_errors_of_all_joints_are_each_joints_own() -> None:
    from hilc_core.controller import FeedbackController
    from hilc_core.following import following_errors, following_filters
    from hilc_core.params import FeedbackParams

    c_tf = FeedbackController.from_params(FeedbackParams(), DT).transfer_function()
    models = [
        joint_models(PARAMS, DT),
        joint_models(perturbed(PARAMS, 0.15, {"kj": 1.0, "jl": -1.0}), DT),
    ]
    filters = [following_filters(m, c_tf, "L") for m in models]
    filters = [filters[0], filters[1], filters[0]]
    mu = _signals(3, 1200, seed=4)
    q = _signals(3, 1200, seed=5)
    together = following_errors(filters, mu, q)
    for j, f in enumerate(filters):
        np.testing.assert_array_equal(together[j], f.error(mu[j], q[j]))
    assert not np.allclose(together[1], filters[0].error(mu[1], q[1]))  # joint 1 differs
    with pytest.raises(ValueError, match=r"expected mu and q of shape \(3, n_samples\)"):
        following_errors(filters, mu[:2], q[:2])
