"""Tests of hilc_core.trajectory: fourth-order moves after Lambrechts et al. (2005)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest
from hilc_core.config import ConfigError
from hilc_core.params import TrajectoryParams
from hilc_core.trajectory import (
    SNAP_PATTERN,
    Limits,
    MoveTiming,
    Trajectory,
    compose,
    desired_load,
    plan,
    plan_move,
)

T = 0.001
DEFAULT = Limits(velocity=0.5, acceleration=5.0, jerk=100.0, snap=2000.0)
# Limits with distinct regimes: t_d = j/d = 0.1 s for long moves, t_j > 0, t_a > 0.
REGIMES = Limits(velocity=1.0, acceleration=2.0, jerk=10.0, snap=100.0)
REL = 1e-12  # roundoff allowance, relative


def _single(move: MoveTiming, dt: float, pad: int = 7) -> tuple[Trajectory, int]:
    """One move starting at sample ``pad``, then ``pad + 1`` samples at rest."""
    n_move = round(move.duration / dt)
    return compose([move], [pad], pad + n_move + 1 + pad, dt), n_move


def _random_cases(seed: int, n: int) -> list[tuple[float, Limits, float]]:
    """Random signed distances, limits and sample times, moves of at most ~15 s."""
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(n):
        limits = Limits(
            velocity=10 ** rng.uniform(-0.7, 0.7),
            acceleration=10 ** rng.uniform(-0.3, 1.5),
            jerk=10 ** rng.uniform(0.0, 3.0),
            snap=10 ** rng.uniform(1.5, 4.5),
        )
        distance = float(rng.choice([-1.0, 1.0]) * 10 ** rng.uniform(-5.0, 0.7))
        dt = float(rng.choice([0.001, 0.0025, 0.004]))
        cases.append((distance, limits, dt))
    return cases


# Short moves that reach no bound but the snap, only jerk, up to acceleration, all four.
REGIME_DISTANCES = (1e-4, 0.2, 0.5, 3.0)
CASES = [
    *[(x, REGIMES, T) for x in REGIME_DISTANCES],
    *[(-x, REGIMES, 0.004) for x in REGIME_DISTANCES],
    (1e-6, DEFAULT, T),
    (0.8, DEFAULT, T),
    *_random_cases(seed=20050201, n=30),
]


def test_default_scenario_move_timing() -> None:
    """0.8 rad at the published bounds: t_d = 50 ms, t_v = 1.4 s, 1.8 s per move."""
    move = plan_move(0.8, DEFAULT, T)
    assert move.t_snap == pytest.approx(0.05, abs=1e-15)
    assert move.t_jerk == 0.0
    assert move.t_acc == 0.0
    assert move.t_vel == pytest.approx(1.4, abs=1e-12)
    assert move.duration == pytest.approx(1.8, abs=1e-12)
    # Every bound is reached (the four limits are in balance: j/d = sqrt(a/d) = ...).
    assert move.snap == pytest.approx(2000.0, rel=REL)
    assert move.peak_jerk == pytest.approx(100.0, rel=REL)
    assert move.peak_acceleration == pytest.approx(5.0, rel=REL)
    assert move.peak_velocity == pytest.approx(0.5, rel=REL)

    traj = plan(TrajectoryParams(), T)
    assert traj.n_samples == 4300
    assert traj.move_starts == pytest.approx((0.30, 2.40), abs=1e-12)
    assert traj.move_ends == pytest.approx((2.10, 4.20), abs=1e-12)
    moving = np.flatnonzero(traj.velocity != 0.0)
    # At rest at 0.300 s and 2.100 s exactly, moving on every sample in between.
    first, second = moving[moving < 2300], moving[moving > 2300]
    assert (first[0], first[-1], first.size) == (301, 2099, 1799)
    assert (second[0], second[-1], second.size) == (2401, 4199, 1799)
    np.testing.assert_array_equal(traj.position[:301], 0.0)
    np.testing.assert_allclose(traj.position[2100:2401], 0.8, rtol=0, atol=1e-15)
    np.testing.assert_allclose(traj.position[4200:], 0.0, rtol=0, atol=1e-15)


def test_continuous_time_is_the_unrounded_profile() -> None:
    move = plan_move(0.8, DEFAULT, 0.0)
    assert move.snap == 2000.0
    assert move.times == pytest.approx((0.05, 0.0, 0.0, 1.4), abs=1e-12)
    # Continuous time: each parameter positive only if its bound is reached.
    for x in np.geomspace(1e-5, 20.0, 60):
        m = plan_move(float(x), REGIMES, 0.0)
        assert m.snap == REGIMES.snap
        assert m.t_snap > 0.0
        assert m.snap * m.t_snap <= REGIMES.jerk * (1 + REL)
        if m.t_jerk > 0:
            assert m.peak_jerk == pytest.approx(REGIMES.jerk, rel=1e-9)
        if m.t_acc > 0:
            assert m.peak_acceleration == pytest.approx(REGIMES.acceleration, rel=1e-9)
        if m.t_vel > 0:
            assert m.peak_velocity == pytest.approx(REGIMES.velocity, rel=1e-9)
        assert m.peak_velocity * (4 * m.t_snap + 2 * m.t_jerk + m.t_acc + m.t_vel) == (
            pytest.approx(x, rel=1e-9)
        )


def test_the_cases_cover_every_regime() -> None:
    """The regime distances reach, in turn, none/jerk/acceleration/velocity bounds."""
    reached = []
    for x in REGIME_DISTANCES:
        m = plan_move(x, REGIMES, 0.0)
        reached.append(
            (
                m.peak_jerk >= REGIMES.jerk * (1 - 1e-9),
                m.peak_acceleration >= REGIMES.acceleration * (1 - 1e-9),
                m.peak_velocity >= REGIMES.velocity * (1 - 1e-9),
            )
        )
    assert reached == [
        (False, False, False),
        (True, False, False),
        (True, True, False),
        (True, True, True),
    ]
    assert plan_move(0.5, REGIMES, 0.0).t_acc > 0.0  # acceleration held, v not reached


@pytest.mark.parametrize(("distance", "limits", "dt"), CASES)
def test_bounds_hold_and_distance_is_exact(distance: float, limits: Limits, dt: float) -> None:
    move = plan_move(distance, limits, dt)
    traj, n_move = _single(move, dt)
    slack = 1 + REL
    assert 0.0 < move.snap <= limits.snap * slack
    assert np.max(np.abs(traj.snap)) <= limits.snap * slack
    assert np.max(np.abs(traj.jerk)) <= limits.jerk * slack
    assert np.max(np.abs(traj.acceleration)) <= limits.acceleration * slack
    assert np.max(np.abs(traj.velocity)) <= limits.velocity * slack
    assert move.peak_jerk <= limits.jerk * slack
    assert move.peak_acceleration <= limits.acceleration * slack
    assert move.peak_velocity <= limits.velocity * slack
    # The distance is reached exactly: by the timing, and by the sampled profile
    # integrated over its last sample interval.
    x = abs(distance)
    peak_v = move.peak_velocity
    assert peak_v * (4 * move.t_snap + 2 * move.t_jerk + move.t_acc + move.t_vel) == (
        pytest.approx(x, rel=REL)
    )
    k = 7 + n_move - 1
    p, v, a, j, s = traj.derivatives()[:, k]
    h = dt
    landed = p + v * h + a * h**2 / 2 + j * h**3 / 6 + s * h**4 / 24
    assert landed == pytest.approx(distance, rel=REL, abs=1e-15)
    assert traj.position[-1] == distance
    # Monotone: a point-to-point move never reverses.
    assert np.all(np.diff(traj.position) * math.copysign(1.0, distance) >= -1e-15 * x)


@pytest.mark.parametrize(("distance", "limits", "dt"), CASES)
def test_snap_levels_and_switching_instants(distance: float, limits: Limits, dt: float) -> None:
    move = plan_move(distance, limits, dt)
    counts = np.array(move.times) / dt
    np.testing.assert_allclose(counts, np.rint(counts), rtol=0, atol=1e-9)
    traj, _ = _single(move, dt)
    d = math.copysign(move.snap, distance)
    assert set(np.unique(traj.snap).tolist()) <= {d, 0.0, -d}
    # Run-length of the sampled snap = the fifteen segments, zero-length ones dropped.
    durations, snaps = move.segments()
    np.testing.assert_array_equal(snaps, d * np.array(SNAP_PATTERN, dtype=float))
    expected = [
        (value, round(n / dt))
        for value, n in zip(snaps, durations, strict=True)
        if round(n / dt) > 0
    ]
    change = np.flatnonzero(np.diff(traj.snap)) + 1
    edges = np.concatenate([[0], change, [traj.n_samples]])
    runs = [(traj.snap[a], b - a) for a, b in itertools.pairwise(edges)]
    runs = [(v, n) for v, n in runs[1:-1]]  # drop the rest before and after
    merged: list[tuple[float, int]] = []
    for value, n in expected:  # adjacent zero-snap segments merge in the samples
        if merged and merged[-1][0] == value:
            merged[-1] = (value, merged[-1][1] + n)
        else:
            merged.append((value, n))
    assert runs == merged


@pytest.mark.parametrize(("distance", "limits", "dt"), CASES[::3])
def test_samples_are_the_exact_integral_of_the_snap(
    distance: float, limits: Limits, dt: float
) -> None:
    """Zero-order-hold snap integrated exactly over one sample gives the next sample."""
    move = plan_move(distance, limits, dt)
    traj, _ = _single(move, dt)
    h = dt
    p, v, a, j, s = (x[:-1] for x in traj.derivatives())
    scale = np.max(np.abs(traj.derivatives()), axis=1)
    step = [
        p + v * h + a * h**2 / 2 + j * h**3 / 6 + s * h**4 / 24,
        v + a * h + j * h**2 / 2 + s * h**3 / 6,
        a + j * h + s * h**2 / 2,
        j + s * h,
    ]
    for i, predicted in enumerate(step):
        err = np.max(np.abs(traj.derivatives()[i, 1:] - predicted))
        assert err <= 1e-12 * scale[i] + 1e-15, f"derivative {i}: {err}"


@pytest.mark.parametrize(("distance", "limits", "dt"), CASES[::2])
def test_finite_differences_match_derivatives(distance: float, limits: Limits, dt: float) -> None:
    """(x[k+1] - x[k]) / T - x'[k] = x'' T/2 + x''' T^2/6 + ... (Taylor), bounded by peaks."""
    move = plan_move(distance, limits, dt)
    traj, _ = _single(move, dt)
    h = dt
    sig = traj.derivatives()
    peak = [move.peak_velocity, move.peak_acceleration, move.peak_jerk, move.snap]
    for i in range(3):
        fd = np.diff(sig[i]) / h
        bound = h * peak[i + 1] / 2 + h**2 * peak[min(i + 2, 3)] / 6 + h**3 * move.snap / 24
        roundoff = 1e-12 * np.max(np.abs(sig[i])) / h + 1e-15
        assert np.max(np.abs(fd - sig[i + 1][:-1])) <= bound * (1 + 1e-9) + roundoff


@pytest.mark.parametrize(("distance", "limits", "dt"), CASES[::2])
def test_starts_and_ends_at_rest(distance: float, limits: Limits, dt: float) -> None:
    move = plan_move(distance, limits, dt)
    traj, n_move = _single(move, dt, pad=3)
    for sig in (traj.velocity, traj.acceleration, traj.jerk):
        np.testing.assert_array_equal(sig[:4], 0.0)  # sample 3 is the start: at rest
        assert sig[3 + n_move - 1] != 0.0  # still moving on the last sample of the move
        np.testing.assert_array_equal(sig[3 + n_move :], 0.0)
    np.testing.assert_array_equal(traj.position[:4], 0.0)
    np.testing.assert_array_equal(traj.position[3 + n_move :], distance)
    assert traj.snap[3] == math.copysign(move.snap, distance)  # snap steps at the start


def test_negative_distance_mirrors_positive() -> None:
    up, _ = _single(plan_move(0.37, REGIMES, T), T)
    down, _ = _single(plan_move(-0.37, REGIMES, T), T)
    np.testing.assert_array_equal(down.derivatives(), -up.derivatives())


def test_discrete_timing_approaches_continuous() -> None:
    """Rounding adds at most a sample per segment, the snap level tends to the bound."""
    for x in (0.01, 0.2, 0.5, 3.0):
        cont = plan_move(x, REGIMES, 0.0)
        for h in (1e-3, 1e-4):
            disc = plan_move(x, REGIMES, h)
            assert abs(disc.duration - cont.duration) <= 15 * h
            assert disc.snap == pytest.approx(REGIMES.snap, rel=30 * h / cont.t_snap)


def test_zero_distance_is_an_empty_move() -> None:
    move = plan_move(0.0, DEFAULT, T)
    assert move.duration == 0.0
    traj = compose([move], [0], 10, T)
    np.testing.assert_array_equal(traj.derivatives(), 0.0)


def test_moves_compose_with_dwells_and_back_to_back() -> None:
    a, b = plan_move(0.3, REGIMES, T), plan_move(0.2, REGIMES, T)
    n_a, n_b = round(a.duration / T), round(b.duration / T)
    traj = compose([a, b], [0, n_a], n_a + n_b + 1, T)  # b starts as a ends
    assert traj.position[n_a] == pytest.approx(0.3, rel=REL)
    assert traj.velocity[n_a] == pytest.approx(0.0, abs=1e-15)
    assert traj.position[-1] == pytest.approx(0.5, rel=REL)
    alone, _ = _single(b, T, pad=0)
    np.testing.assert_allclose(traj.velocity[n_a:], alone.velocity[: n_b + 1], rtol=0, atol=1e-15)


def test_desired_load_broadcasts_to_joints() -> None:
    params = TrajectoryParams()
    q = desired_load(params, T, 3)
    assert q.shape == (3, 4300)
    position = plan(params, T).position
    for row in q:
        np.testing.assert_array_equal(row, position)


def test_trajectory_arrays_are_read_only() -> None:
    traj = plan(TrajectoryParams(), T)
    with pytest.raises(ValueError, match="read-only"):
        traj.position[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        traj.dt = 0.002  # type: ignore[misc]


def test_overlapping_moves_are_rejected() -> None:
    params = TrajectoryParams(move_starts=(0.30, 1.00))
    with pytest.raises(ConfigError, match=r"overlap.*at or after 2\.1 s.*got 1 s"):
        plan(params, T)


def test_move_past_the_trial_end_is_rejected() -> None:
    with pytest.raises(ConfigError, match=r"ends at 4\.2 s; expected it to end by.*4\.199 s"):
        plan(TrajectoryParams(duration=4.2), T)
    # Ending exactly on the last sample is fine.
    traj = plan(TrajectoryParams(duration=4.201), T)
    assert traj.position[-1] == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: Limits(0.5, -5.0, 100.0, 2000.0), r"limits\.acceleration.*> 0.*-5"),
        (lambda: Limits(0.5, 5.0, math.inf, 2000.0), r"limits\.jerk.*finite"),
        (lambda: plan_move(math.nan, DEFAULT, T), r"distance: expected a finite"),
        (lambda: plan_move(0.8, DEFAULT, -T), r"dt.*>= 0"),
        (lambda: plan(TrajectoryParams(), 0.0), r"dt.*> 0"),
        (lambda: desired_load(TrajectoryParams(), T, 0), r"n_joints.*at least 1"),
        (lambda: compose([plan_move(0.8, DEFAULT, T)], [-1], 3000, T), r"at or after 0 s"),
        (lambda: compose([plan_move(0.8, DEFAULT, T)], [0, 1], 3000, T), r"one per move"),
        (
            lambda: compose([plan_move(0.123, REGIMES, 0.0)], [0], 3000, T),
            r"multiples of the sample time",
        ),
    ],
)
def test_bad_input_is_rejected(call: Callable[[], object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        call()
