"""The gap policy of recorded trials (hilc_core.gaps) against interpolation theory."""

from __future__ import annotations

import numpy as np
import pytest
from hilc_core.gaps import STRICT, GapError, GapPolicy, fill_gaps, runs


def test_runs_finds_every_run_with_its_length() -> None:
    mask = np.array([1, 1, 0, 1, 0, 0, 0, 1], dtype=bool)
    assert runs(mask) == [(0, 2), (3, 1), (7, 1)]
    assert runs(np.zeros(5, dtype=bool)) == []


def test_linear_signals_are_repaired_exactly_and_rows_independently() -> None:
    n = 400
    t = np.arange(n, dtype=float)
    x = np.vstack((2.0 * t - 3.0, -0.5 * t))
    known = np.ones(n, dtype=bool)
    known[[10, 11, 12, 200]] = False
    holed = np.where(known, x, np.nan)
    filled, repair = fill_gaps(holed, known, GapPolicy(max_run=3, max_fraction=0.01))
    np.testing.assert_allclose(filled, x, rtol=0, atol=1e-12)
    assert repair.repaired == (10, 11, 12, 200)
    assert repair.longest_run == 3
    assert np.isnan(holed[:, 10]).all()  # the input is not modified


def test_smooth_signal_error_is_within_the_interpolation_bound() -> None:
    """Linear interpolation over h intervals errs by at most h^2 max|x''| / 8."""
    n, dt, f = 2000, 1e-3, 4.0
    t = np.arange(n) * dt
    x = np.sin(2 * np.pi * f * t)[None, :]
    known = np.ones(n, dtype=bool)
    known[500:503] = False  # h = 4 intervals
    filled, _ = fill_gaps(x, known, GapPolicy())
    bound = (4 * dt) ** 2 * (2 * np.pi * f) ** 2 / 8
    err = np.abs(filled - x).max()
    assert 0 < err <= bound


def test_policy_limits_refuse_with_the_place_and_the_limit() -> None:
    known = np.ones(1000, dtype=bool)
    known[300:304] = False
    with pytest.raises(GapError, match=r"4 consecutive from sample 300, at most 3"):
        fill_gaps(np.zeros((1, 1000)), known, GapPolicy(), "load")
    known = np.ones(1000, dtype=bool)
    known[::90] = False  # 12 single holes: 1.2 %
    with pytest.raises(GapError, match=r"1\.20 % of the samples, at most 1 %"):
        fill_gaps(np.zeros((1, 1000)), known, GapPolicy(), "load")
    with pytest.raises(GapError, match="none of its 3 samples"):
        fill_gaps(np.zeros((1, 3)), np.zeros(3, dtype=bool), GapPolicy(max_fraction=1.0))
    one = np.ones(10, dtype=bool)
    one[4] = False
    with pytest.raises(GapError, match="at most 0 consecutive"):
        fill_gaps(np.zeros((1, 10)), one, STRICT)
