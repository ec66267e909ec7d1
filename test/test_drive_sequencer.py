"""The controller on a drive, stepped in-process against the emulated robot's cycle.

:class:`hilc_ros.controller.sequencer.DriveSequencer` (homing, trial, hold, aborts) and
:class:`joint_sim.robot.DriveCycle` (ros2_control's read, publish, write around joint_sim's
plant) meet here without DDS: the controller answers each state within half a period, so
every command acts from the next cycle, as ros2_control applies it. Deterministic, exact.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hilc_core.controller import make_controller
from hilc_core.drive import DriveMap, SampleGrid
from hilc_core.ilc import ILCParams, feedforward, initial_state, make_learner
from hilc_core.params import CommonParams
from hilc_core.runner import run_trial
from hilc_core.trajectory import trial_reference
from hilc_ros.controller.config import ControllerParams, SafetyParams
from hilc_ros.controller.sequencer import DriveSequencer, Phase
from hilc_ros.protocol import window
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator
from joint_sim.robot import DriveCycle
from joint_sim.robot_params import RobotParams

COMMON = CommonParams(interface="drive")
DT = COMMON.dt
PERIOD = round(DT * 1e9)
#: joint_sim's plant without its disturbance in trial time, which a drive cannot have
SIM = dataclasses.replace(
    SimParams(), motor_disturbance=dataclasses.replace(SimParams().motor_disturbance, enabled=False)
).for_joints(1)
MOTOR_COUNT = 2 * math.pi / 20000
LOAD_COUNT = 2 * math.pi / 144000
HOMING = {"motor_tolerance": 1.01 * MOTOR_COUNT, "load_tolerance": 1.01 * LOAD_COUNT}


class Bench:
    """The emulated drive and the controller's sequencer, one cycle at a time."""

    def __init__(self, params: ControllerParams, initial_load: float = 0.0) -> None:
        self.cycle = DriveCycle(COMMON, SIM, RobotParams(initial_load=(initial_load,)), 10**18)
        self.grid = SampleGrid(PERIOD)
        self.seq = DriveSequencer(
            COMMON, params, make_controller(COMMON.feedback, DT, 1), trial_reference(COMMON)
        )
        self.map = DriveMap(COMMON.drive, self.cycle.names, self.cycle.names)
        self.qm, self.ql = np.zeros(1), np.zeros(1)
        self.log: list[dict[str, Any]] = []
        self.now = 0.0

    def run(self, cycles: int, before: Callable[[int], None] | None = None) -> None:
        for _ in range(cycles):
            state = self.cycle.read()
            n = self.grid.index(state.stamp_ns)
            self.map.motor(state.position, self.qm)
            self.map.load(state.position, self.ql)
            if before is not None:
                before(n)
            phase = self.seq.phase
            u = self.seq.step(n, state.stamp_ns, self.qm, self.ql, self.now)
            self.log.append(
                {
                    "n": n,
                    "phase": phase,
                    "k": self.seq.sample,
                    "qm": float(self.qm[0]),
                    "ql": float(self.ql[0]),
                    "effort": state.effort[0],
                    "u": None if u is None else float(u[0]),
                }
            )
            if u is not None:  # answered within half a period: applied from the next cycle
                self.cycle.receive(list(u), state.stamp_ns + PERIOD // 2)
            self.cycle.write()
            self.now += DT

    def trial(self, ff: Any, request: bool = True) -> list[dict[str, Any]]:
        """Request the trial (unless requested) and run until it ends (or is aborted); its
        samples."""
        if request:
            assert self.seq.request(ff, self.now) is None
        start, seen = len(self.log), len(self.seq.events)
        for _ in range(60_000):
            self.run(1)
            new = self.seq.events[seen:]
            if any(e.event in (window.END, window.ABORT, window.FAILED) for e in new):
                break
        return [r for r in self.log[start:] if r["k"] is not None]


def _ff(trial_id: int = 0) -> Any:
    learner = make_learner(COMMON, ILCParams(setting="refilc_l+trqilc_l"))
    return dataclasses.replace(feedforward(learner, initial_state(learner)), trial_id=trial_id)


def test_homing_from_elsewhere_starts_the_trial_within_a_count_and_as_lockstep_does() -> None:
    """The robot rests 0.05 rad (load side) away from the trajectory's start.

    Homing moves it there under C and holds until both encoders have stayed within one
    count for the hold; the RMS over that hold, reported with the start event, is within
    one count of each. Trial 0 then runs as the offline runner predicts for this command
    path (one sample of delay, the feedforward advanced by it), whose plant starts at rest
    exactly: its load RMS within 5 % (the homed start differs only in the friction's
    bristle state and the holding torque before sample 0).
    """
    bench = Bench(
        ControllerParams(homing=dataclasses.replace(ControllerParams().homing, **HOMING)), 0.05
    )
    bench.run(10)
    assert bench.seq.phase is Phase.IDLE
    assert all(r["u"] is None for r in bench.log)  # starting the node moves nothing
    ff = _ff()
    samples = bench.trial(ff)
    start = next(e for e in bench.seq.events if e.event == window.START)
    assert start.value("motor_rms") <= MOTOR_COUNT
    assert start.value("load_rms") <= LOAD_COUNT
    homing_s = start.value("homing_s")
    assert homing_s is not None
    assert 0.5 < homing_s < 20.0  # the move of 4 rad at the motor, bounded, and the hold
    assert [r["k"] for r in samples] == list(range(COMMON.n_samples))
    q_ld = trial_reference(COMMON)[0]
    drive_rms = float(np.sqrt(np.mean((q_ld - np.array([r["ql"] for r in samples])) ** 2)))
    offline = run_trial(
        JointSimulator(COMMON, SIM), make_controller(COMMON.feedback, DT, 1), ff, command_delay=1
    )
    lockstep_rms = float(np.sqrt(np.mean((q_ld - offline.data.load[0]) ** 2)))
    assert drive_rms == pytest.approx(lockstep_rms, rel=0.05)
    end = bench.seq.events[-1]
    assert end.event == window.END
    assert end.samples == COMMON.n_samples
    assert bench.seq.phase is Phase.HOLD


def test_an_error_bound_aborts_on_the_sample_that_leaves_it() -> None:
    """The command answering the first sample whose motor error exceeds the bound is
    already the hold's: the trial ends there, nothing of the trial's feedforward follows."""
    bound = 0.004
    bench = Bench(ControllerParams(safety=SafetyParams(max_motor_error=bound)))
    ff = _ff()
    bench.run(5)
    samples = bench.trial(ff)
    event = bench.seq.events[-1]
    assert event.event == window.ABORT
    assert event.reason == "motor_error"
    # the rows of the trial's samples, and the one of the sample the hold answered
    rows = bench.log[bench.log.index(samples[0]) : bench.log.index(samples[-1]) + 2]
    error = np.array([ff.motor_reference[0, k] - r["qm"] for k, r in enumerate(rows)])
    first = len(rows) - 1
    assert abs(error[first]) > bound >= np.max(np.abs(error[:first]))
    assert event.samples == first
    assert rows[-1]["k"] is None  # sample `first` is answered by the hold
    assert rows[-1]["u"] is not None
    assert bench.seq.phase is Phase.HOLD
    np.testing.assert_array_equal(bench.seq.hold_ref, ff.motor_reference[:, first])


def test_a_load_bound_aborts_too_and_the_load_is_never_fed_back() -> None:
    """With the load's bound far away, a trial's commands do not depend on the load angle
    at all: the same trial with the load reading shifted from sample 0 on gives the same
    commands, bit for bit (the load only decides when homing has settled)."""
    ff = _ff()
    runs = []
    for shift in (0.0, 1e-3):
        bench = Bench(ControllerParams(safety=SafetyParams(max_load_error=1.0)))
        bench.run(5)
        original = bench.map.load

        def shifted(
            values: Any, out: Any, original: Any = original, shift: float = shift, b: Any = bench
        ) -> Any:
            original(values, out)
            if b.seq.phase is Phase.TRIAL:
                out += shift
            return out

        bench.map.load = shifted  # type: ignore[method-assign]
        bench.trial(ff)
        runs.append([r["u"] for r in bench.log])
    assert runs[0] == runs[1]
    bench = Bench(ControllerParams(safety=SafetyParams(max_load_error=2e-4)))
    bench.run(5)
    samples = bench.trial(ff)
    assert bench.seq.events[-1].reason == "load_error"
    assert samples[-1]["k"] < COMMON.n_samples - 1


def test_a_stop_ends_the_trial_at_the_next_sample_and_holds() -> None:
    bench = Bench(ControllerParams())
    ff = _ff()
    bench.run(5)
    assert bench.seq.request(ff, bench.now) is None
    stop_at = {}

    def maybe_stop(n: int) -> None:
        if bench.seq.sample == 1000 and not stop_at:
            stop_at["n"] = n
            bench.seq.stop()

    bench.run(2000, maybe_stop)
    aborted = [e for e in bench.seq.events if e.event == window.ABORT]
    assert len(aborted) == 1
    assert aborted[0].reason == "stop"
    assert aborted[0].samples == 1001  # the sample after the one the stop came with
    held = [r for r in bench.log if r["n"] > stop_at["n"]]
    assert all(r["k"] is None and r["u"] is not None for r in held)
    assert bench.seq.counts.stops == 1


def test_the_watchdog_aborts_a_running_trial_and_homing_goes_on() -> None:
    """Silent during a trial: aborted. Silent during homing: when the drive comes back the
    move is planned again from where the joint is, and the trial starts as ever."""
    bench = Bench(ControllerParams())
    ff = _ff()
    bench.run(5)
    bench.seq.request(ff, bench.now)
    bench.run(500)
    assert bench.seq.phase is Phase.TRIAL
    bench.seq.silent(0)
    assert bench.seq.events[-1].event == window.ABORT
    assert bench.seq.events[-1].reason == "watchdog"
    assert bench.seq.request(_ff(1), bench.now) is None
    bench.run(3)
    bench.seq.silent(0)
    assert bench.seq.counts.homing_interrupted == 1
    samples = bench.trial(_ff(1), request=False)
    assert bench.seq.events[-1].event == window.END
    assert [r["k"] for r in samples] == list(range(COMMON.n_samples))


def test_homing_that_cannot_settle_fails_with_one_line_after_its_timeout() -> None:
    homing = dataclasses.replace(
        ControllerParams().homing, motor_tolerance=0.0, load_tolerance=0.0, timeout=1.0
    )
    bench = Bench(ControllerParams(homing=homing), 0.01)
    bench.run(5)
    assert bench.seq.request(_ff(), bench.now) is None
    bench.run(1500)
    failed = [e for e in bench.seq.events if e.event == window.FAILED]
    assert len(failed) == 1
    assert failed[0].reason == "homing"
    line = failed[0].line()
    assert "\n" not in line
    assert "homing.timeout 1 s" in line
    assert "tolerance 0" in line
    assert bench.seq.request(_ff(), bench.now) is None  # held, and may be asked again


def test_a_request_during_a_trial_is_refused() -> None:
    bench = Bench(ControllerParams())
    bench.run(5)
    assert bench.seq.request(_ff(), bench.now) is None
    refusal = bench.seq.request(_ff(1), bench.now)
    assert refusal is not None
    assert "in progress" in refusal
