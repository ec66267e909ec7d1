"""A robot's drive in the numerics: the sample numbering, the mapping, homing, the command
path's delay, the change bound and aborted trials (hilc_core.drive, .homing, .runner, .ilc)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hilc_core.config import ConfigError
from hilc_core.controller import FeedbackController, delayed
from hilc_core.convergence import make_loop, setting_beta
from hilc_core.drive import DriveMap, DriveParams, MappingError, SampleGrid, align_stamps
from hilc_core.homing import HomingParams, SettleWindow, homing_reference
from hilc_core.ilc import (
    Feedforward,
    ILCParams,
    feedforward,
    initial_state,
    make_learner,
    skip_trial,
    update,
)
from hilc_core.models import perturbed
from hilc_core.params import CommonParams, ModelParams
from hilc_core.runner import LinearPlant, run_trial

PERIOD = 1_000_000  # ns
COMMON = CommonParams()
DRIVE = CommonParams(interface="drive")
DT = COMMON.dt
N = COMMON.n_samples
DIRECTION_15 = {"jm": 1.0, "jl": 1.0, "kj": -1.0, "dj": -1.0, "dm": 1.0, "dl": 1.0}


def _stream(n: int, jitter_ns: int, drop: float, seed: int, drift_ppm: float = 0.0):
    """A drive's stamps: a grid at 1 kHz from an arbitrary wall time, jittered, with drops.

    Returns the stamps sent and their true indices.
    """
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    keep = rng.random(n) >= drop
    keep[0] = True
    t0 = 1_766_000_000_123_456_789
    period = PERIOD * (1.0 + drift_ppm * 1e-6)
    stamps = t0 + np.round(k * period).astype(np.int64)
    stamps += rng.integers(-jitter_ns, jitter_ns + 1, n)
    return stamps[keep], k[keep]


@pytest.mark.parametrize(
    ("jitter_us", "drop", "drift_ppm"), [(0, 0.0, 0.0), (200, 0.001, 0.0), (200, 0.02, 300.0)]
)
def test_the_grid_numbers_a_jittered_stream_with_drops_exactly(
    jitter_us: int, drop: float, drift_ppm: float
) -> None:
    """Jitter of +-0.2 periods, drops and a clock 300 ppm fast (1.3 periods over 4,300
    samples: a grid fixed at the first stamp would misnumber the end) give the true index
    of every sample, and the count of samples the drive did not send.

    The first 500 samples stand for the stream before a trial (the controller numbers it
    from its start, homing included): by the trial the grid's phase is the mean of many
    stamps, so no stamp of the trial falls off it (|jitter| <= 0.2 < 0.3 periods).
    """
    stamps, truth = _stream(4800, jitter_us * 1000, drop, seed=3, drift_ppm=drift_ppm)
    grid = SampleGrid(PERIOD)
    warm = truth < 500
    for s in stamps[warm]:
        grid.index(int(s))
    before = (grid.missed, grid.off_grid)
    got = np.array([grid.index(int(s)) for s in stamps[~warm]])
    assert np.array_equal(got, truth[~warm])
    assert grid.missed - before[0] == 4300 - int(np.sum(~warm))
    assert grid.off_grid == before[1]
    assert grid.duplicates == grid.backwards == 0


def test_duplicates_and_backward_stamps_are_counted_and_not_samples() -> None:
    grid = SampleGrid(PERIOD)
    t = 5_000_000_000
    seq = [t, t + PERIOD, t + PERIOD, t + PERIOD // 2, t + 2 * PERIOD, t + 4 * PERIOD]
    assert [grid.index(s) for s in seq] == [0, 1, -1, -1, 2, 4]
    assert (grid.duplicates, grid.backwards, grid.missed) == (1, 1, 1)


def test_a_late_stamp_is_the_next_sample_and_the_stream_stays_on_its_grid() -> None:
    """A stamp 0.6 periods late (a loaded host) sits half-way between two grid points: it
    is taken in sequence (counted off_grid), and the next sample keeps its own index."""
    grid = SampleGrid(PERIOD)
    t = 9_000_000_000
    seq = [t, t + PERIOD, t + int(2.6 * PERIOD), t + 3 * PERIOD, t + 4 * PERIOD]
    assert [grid.index(s) for s in seq] == [0, 1, 2, 3, 4]
    assert grid.off_grid == 1
    assert grid.missed == 0


def test_a_stepped_clock_is_followed_after_a_few_samples() -> None:
    """The drive's clock steps by 0.45 periods: after REANCHOR_AFTER stamps off the grid
    the grid takes the new phase, and drops are counted again."""
    grid = SampleGrid(PERIOD)
    t = 1_000_000_000
    for k in range(20):
        assert grid.index(t + k * PERIOD) == k
    shifted = t + int(0.45 * PERIOD)
    got = [grid.index(shifted + k * PERIOD) for k in range(20, 40)]
    assert got == list(range(20, 40))
    assert grid.index(shifted + 41 * PERIOD) == 41  # one dropped sample
    assert grid.missed == 1


def test_the_readers_alignment_agrees_with_the_controllers_numbering() -> None:
    """align_stamps, anchored on the stamps the controller answered (every third one lost
    by the recorder's command stream), gives the controller's indices for every stamp."""
    stamps, truth = _stream(4300, 200_000, 0.01, seed=11, drift_ppm=200.0)
    grid = SampleGrid(PERIOD)
    controller = np.array([grid.index(int(s)) for s in stamps])
    anchors = np.arange(0, len(stamps), 3)
    got = align_stamps(stamps, stamps[anchors], controller[anchors], PERIOD)
    assert np.array_equal(got, controller)
    assert np.array_equal(got, truth)


def test_the_mapping_converts_a_drives_arrays_both_ways() -> None:
    common = CommonParams(
        joint_names=("a", "b"),
        interface="drive",
        model=ModelParams(**{f: v * 2 for f, v in vars(COMMON.model).items()}),
        feedback=dataclasses.replace(
            COMMON.feedback, kp=(30.0,) * 2, kv=(0.3,) * 2, ki=(1.0,) * 2, torque_limit=(5.0,) * 2
        ),
        drive=DriveParams(
            motor_names=("a_m", "b_m"),
            load_names=("a", "b"),
            motor_scale=(-2.0, 1.0),
            motor_offset=(0.5,),
            command_joints=("b_m", "a_m"),
            command_scale=(10.0, -1.0),
        ),
    )
    drive = common.drive
    assert drive.motor_offset == (0.5, 0.5)  # broadcast
    names = ["b", "x", "a_m", "a", "b_m"]
    m = DriveMap(drive, names, names)
    values = [10.0, 99.0, 1.0, 20.0, 3.0]
    out = np.empty(2)
    assert m.motor(values, out).tolist() == [-2.0 * 1.0 - 0.5, 3.0 - 0.5]
    assert m.load(values, np.empty(2)).tolist() == [20.0, 10.0]
    u = np.array([0.25, -1.5])
    cmd = m.command(u, np.empty(2))
    assert cmd.tolist() == [-1.5 * -1.0, 0.25 * 10.0]  # in the controller's order b_m, a_m
    assert m.torque_of_command(cmd).tolist() == u.tolist()
    with pytest.raises(MappingError, match=r"motor name\(s\) \['b_m'\] are not in the stream"):
        DriveMap(drive, ["a_m", "a", "b"], ["a_m", "a", "b"])


@pytest.mark.parametrize(
    ("drive", "message"),
    [
        (DriveParams(motor_names=("m", "n")), r"drive\.motor_names: expected 1 name"),
        (DriveParams(motor_names=("j",), load_names=("j",)), r"distinct names"),
        (DriveParams(command_joints=("other",)), r"drive\.command_joints: expected the motor"),
        (DriveParams(motor_scale=(0.0,)), r"drive\.motor_scale: expected non-zero"),
        (DriveParams(effort_scale=(1.0, 2.0)), r"drive\.effort_scale: expected 1 value"),
    ],
)
def test_a_bad_mapping_is_refused_naming_the_parameter(drive: DriveParams, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        CommonParams(interface="drive", drive=drive)


def test_homing_moves_smoothly_from_where_the_joint_is_to_the_start() -> None:
    """The reference starts where the joint is held, ends on the target exactly, and its
    load-side velocity and acceleration stay within the homing bounds (discrete
    differences of the exact profile: within one sample's change of the bound)."""
    p = HomingParams()
    gear = np.array([80.0, 80.0])
    start, target = np.array([-4.0, 1.0]), np.array([0.0, 1.0])
    ref = homing_reference(start, target, gear, p.limits(), DT)
    assert ref[:, 0].tolist() == start.tolist()
    assert ref[:, -1].tolist() == target.tolist()
    assert np.all(ref[1] == 1.0)  # a joint already there does not move
    v = np.diff(ref[0] / gear[0]) / DT
    a = np.diff(v) / DT
    assert v.max() <= p.max_velocity * (1 + 1e-9)
    assert np.abs(a).max() <= p.max_acceleration + p.max_jerk * DT
    assert np.all(np.diff(ref[0]) >= 0.0)  # no overshoot of the reference


def test_the_settle_window_needs_the_whole_hold_within_tolerance() -> None:
    w = SettleWindow(np.array([0.0]), np.array([0.0]), 1e-3, 1e-4, hold_samples=3)
    inside, outside = np.array([5e-4]), np.array([2e-3])
    assert not w.update(inside, np.array([0.0]))
    assert not w.update(outside, np.array([0.0]))  # the hold starts again
    assert [w.update(inside, np.array([5e-5])) for _ in range(3)] == [False, False, True]
    motor_rms, load_rms = w.rms
    assert motor_rms == pytest.approx(5e-4)
    assert load_rms == pytest.approx(5e-5)


def _motor_disturbance() -> np.ndarray:
    t = np.arange(N) * DT
    return np.where(t >= 3.0, 0.2 * np.sin(2 * np.pi * (t - 3.0)), 0.0)[None, :]


def _run(common: CommonParams, key: str, plant_delay: int, late: bool, trials: int):
    plant = LinearPlant(COMMON.model, DT, motor_disturbance=_motor_disturbance())
    learner = make_learner(common, ILCParams(setting=key, monitor="off"))
    controller = FeedbackController.from_params(COMMON.feedback, DT)
    state = initial_state(learner)
    ff = feedforward(learner, state)
    rms = []
    for _ in range(trials):
        ran = ff
        if late:  # a controller unaware of the delay: tau_ff[k] at sample k
            shifted = np.concatenate([ff.torque[:, :1], ff.torque[:, :-1]], axis=1)
            ran = Feedforward(ff.trial_id, ff.motor_reference, shifted)
        record = run_trial(plant, controller, ran, command_delay=plant_delay)
        ff, state, diag = update(record.data, state, learner)
        rms.append(float(diag.load_rms[0]))
    return np.array(rms)


def test_the_feedforward_advanced_past_the_drives_delay_keeps_dead_beat_learning() -> None:
    """Eq. 26 with the exact model: one update cancels the repeating error (the torque
    ILC's second trial is ~1e-4 of the first). Through a drive that applies a command one
    sample later, the same holds when the controller takes tau_ff one sample ahead: the
    delay then lies inside the loop only, where L_u = P̂u^-1 does not see it. Without the
    advance the learned torque acts one sample late, and the torque ILC stalls at an
    error ~100 times higher (measured 4.05e-6 rad against 1.7e-8)."""
    aware = _run(DRIVE, "trqilc_l", 1, False, 3)
    lockstep = _run(COMMON, "trqilc_l", 0, False, 3)
    unaware = _run(COMMON, "trqilc_l", 1, True, 3)
    assert aware[1] < 1e-3 * aware[0]
    assert aware[2] < 1e-3 * aware[0]
    assert aware[1] == pytest.approx(lockstep[1], rel=0.5)
    assert unaware[2] > 30.0 * aware[2]


def test_theorem1_through_a_drive_closes_the_loop_with_the_delay() -> None:
    """The sensitivity of the delayed loop is 1 / (1 + C z^-1 Pmu) at every frequency, and
    beta_r of the 15 % case rises with the lost phase (1.007 -> 1.036 measured)."""
    f = np.linspace(0.5, 100.0, 50)
    loop = make_loop(COMMON.model, COMMON.feedback, DT, delay=1).response(f)
    c = delayed(FeedbackController.from_params(COMMON.feedback, DT).transfer_function(), 1)
    z = np.exp(2j * np.pi * f * DT)
    direct = 1.0 / (1.0 + np.asarray(c(z)).ravel() * loop.pmu)
    assert np.allclose(loop.sensitivity, direct, rtol=1e-12)
    true = perturbed(COMMON.model, 0.15, DIRECTION_15)
    b0 = setting_beta("refilc_l+trqilc_l", true, COMMON).beta_r
    b1 = setting_beta("refilc_l+trqilc_l", true, DRIVE).beta_r
    assert b0 is not None
    assert b1 is not None
    assert b1 > b0


def test_the_change_bound_scales_the_update_and_keeps_its_shape() -> None:
    plant = LinearPlant(COMMON.model, DT, motor_disturbance=_motor_disturbance())
    controller = FeedbackController.from_params(COMMON.feedback, DT)
    free = make_learner(COMMON, ILCParams(setting="refilc_l+trqilc_l", monitor="off"))
    state = initial_state(free)
    record = run_trial(plant, controller, feedforward(free, state))
    ff_free, s_free, d_free = update(record.data, state, free)
    assert d_free.change_scale is None
    ff0 = feedforward(free, state)
    peak_r = float(np.max(np.abs(ff_free.motor_reference - ff0.motor_reference)))
    bound = make_learner(
        COMMON,
        ILCParams(setting="refilc_l+trqilc_l", monitor="off", max_reference_change=peak_r / 4),
    )
    ff_b, s_b, d_b = update(record.data, state, bound)
    assert d_b.change_scale is not None
    assert d_b.change_scale[0] == pytest.approx(0.25, rel=1e-9)
    change = ff_b.motor_reference - ff0.motor_reference
    assert float(np.max(np.abs(change))) == pytest.approx(peak_r / 4, rel=1e-9)
    scale = d_b.change_scale[0]
    assert np.array_equal(s_b.r_q, scale * s_free.r_q)  # from rest: exactly the scaled step
    assert np.array_equal(s_b.tau_nl, scale * s_free.tau_nl)


def test_an_aborted_trial_teaches_nothing_and_the_next_runs_with_good_arrays() -> None:
    plant = LinearPlant(COMMON.model, DT, motor_disturbance=_motor_disturbance())
    controller = FeedbackController.from_params(COMMON.feedback, DT)
    learner = make_learner(COMMON, ILCParams(setting="refilc_l+trqilc_l", monitor="off"))
    state = initial_state(learner)
    ff0 = feedforward(learner, state)
    ff1, state1, _ = update(run_trial(plant, controller, ff0).data, state, learner)
    ff2, state2, _ = update(run_trial(plant, controller, ff1).data, state1, learner)
    # trial 2 aborted: an error bound (its arrays suspect) or a stop (they were not)
    ff3, state3, event = skip_trial(learner, state2, "motor error 0.02 rad > 0.01 rad", True)
    assert (ff3.trial_id, state3.next_trial_id, event.trial_id) == (3, 3, 2)
    best = int(np.argmin(state2.history))  # the best completed trial: 0 or 1
    ran = [ff0, ff1][best]
    assert np.array_equal(ff3.motor_reference, ran.motor_reference)
    assert np.array_equal(ff3.torque, ran.torque)
    assert state3.history[:-1] == state2.history  # nothing of trial 2 was learned
    assert math.isnan(state3.history[-1])
    assert state3.best_rms == state2.best_rms
    assert event.action == "revert"
    assert "aborted" in event.line()
    ff3r, _state3r, event_r = skip_trial(learner, state2, "stop", False)
    assert np.array_equal(ff3r.torque, ff2.torque)
    assert event_r.action == "repeat"
    assert math.isnan(event_r.load_rms)
    # trial 0 aborted: no completed trial, back to the initial run's arrays
    ff_first, _, _ = skip_trial(learner, state, "watchdog", True)
    assert np.array_equal(ff_first.torque, ff0.torque)
    # learning goes on after an abort, and the best trial is still found by its id
    _, state4, diag4 = update(run_trial(plant, controller, ff3).data, state3, learner)
    assert state4.next_trial_id == 4
    assert diag4.trial_id == 3
    assert state4.best_rms is not None
    assert state4.best_rms <= state2.best_rms
