"""The controller on a robot's drive, without ROS: trials made on a continuous stream.

A drive (ros2_control) sends samples continuously and cannot be reset. The controller
numbers the samples itself (:class:`hilc_core.drive.SampleGrid`) and, for each trial it is
asked for, goes through:

``IDLE`` (nothing commanded yet: starting the node moves nothing) -> ``HOMING`` (a planned
move from where the joint is held to the trial's start, :func:`hilc_core.homing.
homing_reference`, tracked by C) -> ``SETTLING`` (holding the start until the motor and load
angles have stayed within the tolerances for the hold time, :class:`hilc_core.homing.
SettleWindow`) -> ``TRIAL`` (sample 0 is the first drive sample after that; the law of the
trial, ``u_k = limit(C(qmd_bar[k] - q_m) + tau_ff[k + d])``, with the feedforward ``d =
drive.command_delay`` samples ahead so that it reaches the plant at its own sample) ->
``HOLD`` (C holding the trial's last reference, or the reference frozen where an abort
left it, no feedforward; until the next trial is asked for).

The safety rules of ``controller.safety`` end a trial at once (abort): the motor error
``qmd_bar[k] - q_m`` or the load error ``q_ld[k] - q_l`` beyond its bound (checked before
the sample's command is computed: that command is already the hold), a stop, or the
watchdog (no drive sample for ``watchdog_timeout``). The load angle only ever enters
these checks and the settling test: it is never fed back.

:class:`DriveSequencer` is stepped once per drive sample by the controller node's real-time
loop (and by the tests, around a simulated drive, in-process): nothing in :meth:`step`
allocates on the ordinary path; what happened is left in :attr:`DriveSequencer.events`
for the node to publish.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from hilc_core.controller import Controller
from hilc_core.homing import SettleWindow, homing_reference
from hilc_core.ilc import Feedforward
from hilc_core.params import CommonParams
from hilc_core.types import FloatArray

from ..protocol import window
from .config import ControllerParams


class Phase(Enum):
    """Where the sequencer is."""

    IDLE = "idle"
    HOMING = "homing"
    SETTLING = "settling"
    TRIAL = "trial"
    HOLD = "hold"


@dataclass
class TrialTimes:
    """How one trial's start went (reported with its start event).

    Attributes
    ----------
    requested
        When the trial was asked for [s, the caller's clock].
    homing_s
        From the request to sample 0 [s].
    motor_rms, load_rms
        RMS deviation from the start state over the hold that ended the homing [rad].
    """

    requested: float = 0.0
    homing_s: float = math.nan
    motor_rms: float = math.nan
    load_rms: float = math.nan


@dataclass
class Counts:
    """What the sequencer did (the node publishes them on /diagnostics)."""

    trials_started: int = 0
    trials_ended: int = 0
    trials_aborted: int = 0
    homing_failed: int = 0
    stops: int = 0
    watchdog_trips: int = 0
    torque_limited: int = 0
    refused_requests: int = 0
    trial_samples_missed: int = 0
    homing_interrupted: int = 0


@dataclass
class DriveSequencer:
    """Homing, trial, hold on a drive's stream (see the module docstring).

    Parameters
    ----------
    common
        The shared configuration (``drive``, the model's gear ratio for the homing bounds).
    params
        The controller's configuration (homing, safety, watchdog).
    controller
        The feedback C (stepped here; reset at each trial's sample 0, as offline).
    q_ld
        The desired load trajectory of a trial [rad], ``(n_joints, n_samples)``
        (:func:`hilc_core.trajectory.trial_reference`).
    """

    common: CommonParams
    params: ControllerParams
    controller: Controller
    q_ld: FloatArray
    phase: Phase = Phase.IDLE
    events: list[window.WindowEvent] = field(default_factory=list)
    counts: Counts = field(default_factory=Counts)
    times: TrialTimes = field(default_factory=TrialTimes)

    def __post_init__(self) -> None:
        n = self.common.n_joints
        self.n_samples = int(self.q_ld.shape[1])
        self.delay = self.common.loop_delay
        self.limit = np.asarray(self.controller.limit, dtype=float)
        self._neg_limit = -self.limit
        self.gear = np.asarray(self.common.model.gear_ratio, dtype=float)
        self.dt = self.common.dt
        self.hold_ref = np.zeros(n)
        self._error = np.zeros(n)
        self._total = np.zeros(n)
        self._u = np.zeros(n)
        self._zero = np.zeros(n)
        self._clipped = np.zeros(n, dtype=bool)
        self._reference = np.zeros((0, n))
        self._feedforward = np.zeros((0, n))
        self._home = np.zeros((0, n))
        self._n_home = 0
        self._n0 = 0
        self._settle: SettleWindow | None = None
        self._deadline = math.inf
        self._stop = False
        self._rehome = False
        self.trial_id: int | None = None
        #: The trial sample the last command answered (None outside a trial).
        self.sample: int | None = None
        self._last_n = -1
        self._in_trial = False
        self._k_prev = -1
        self._period_ns = round(self.dt * 1e9)
        safety = self.params.safety
        self._bound_m = safety.max_motor_error if safety.max_motor_error > 0 else math.inf
        self._bound_l = safety.max_load_error if safety.max_load_error > 0 else math.inf

    # ------------------------------------------------------------------ requests
    def request(self, ff: Feedforward, now: float) -> str | None:
        """Trial ``ff.trial_id`` is asked for: plan the homing from where the joint is held.

        Returns
        -------
        str or None
            Why it is refused (a trial or homing is running, no sample seen yet), or None.
        """
        if self.phase in (Phase.HOMING, Phase.SETTLING, Phase.TRIAL):
            self.counts.refused_requests += 1
            running = "a trial" if self.phase is Phase.TRIAL else "homing"
            return f"refused: {running} is in progress (trial {self.trial_id})"
        if self._last_n < 0:
            self.counts.refused_requests += 1
            return "refused: no drive sample has arrived yet"
        h = self.params.homing
        self._reference = np.ascontiguousarray(ff.motor_reference.T)
        self._feedforward = np.ascontiguousarray(ff.torque.T)
        self.trial_id = ff.trial_id
        self._deadline = now + h.timeout
        self.times = TrialTimes(requested=now)
        self._stop = False
        self._rehome = False
        self._plan_homing(self.hold_ref, self._last_n + 1)
        return None

    def _plan_homing(self, start: FloatArray, n_first: int) -> None:
        """The homing move from ``start`` to the trial's start, its first sample ``n_first``."""
        h = self.params.homing
        target = self._reference[0]
        self._home = np.ascontiguousarray(
            homing_reference(start, target, self.gear, h.limits(), self.dt).T
        )
        self._settle = SettleWindow(
            target,
            self.q_ld[:, 0],
            h.motor_tolerance,
            h.load_tolerance,
            round(h.hold_time / self.dt),
        )
        self._n_home = n_first
        self.phase = Phase.HOMING

    def stop(self) -> None:
        """End a running trial at once and hold (the next :meth:`step`); stops homing too."""
        self._stop = True

    # ------------------------------------------------------------------ per sample
    def step(
        self, n: int, stamp_ns: int, qm: FloatArray, ql: FloatArray, now: float
    ) -> FloatArray | None:
        """One drive sample (stream index ``n``): the command to send, or None (idle).

        Parameters
        ----------
        n
            The sample's stream index (:meth:`hilc_core.drive.SampleGrid.index`, >= 0).
        stamp_ns
            Its drive stamp [ns] (for the events).
        qm, ql
            Motor and load angles [rad], ``(n_joints,)``.
        now
            The caller's clock [s] (the homing timeout).
        """
        first = self._last_n < 0
        self._last_n = n
        phase = self.phase
        self.sample = None
        if phase is Phase.IDLE:
            np.copyto(self.hold_ref, qm)  # where homing will start from
            if first:
                self.controller.reset()
            return None
        if self._stop and phase is not Phase.HOLD:
            self._stop = False
            self.counts.stops += 1
            if phase is Phase.TRIAL:
                return self._abort(n, stamp_ns, qm, "stop", "a stop was requested")
            self._fail("stop", "a stop was requested during homing", qm)
            return self._feedback(self.hold_ref, qm)
        if phase is Phase.TRIAL:
            return self._trial(n, stamp_ns, qm, ql)
        if self._rehome and phase in (Phase.HOMING, Phase.SETTLING):
            self._rehome = False
            self._plan_homing(qm, n)
            phase = self.phase
        if phase is Phase.HOMING:
            i = n - self._n_home
            last = self._home.shape[0] - 1
            ref = self._home[min(i, last)]
            if i >= last:
                self.phase = Phase.SETTLING
            if now > self._deadline:
                return self._homing_timeout(qm)
            np.copyto(self.hold_ref, ref)
            return self._feedback(ref, qm)
        if phase is Phase.SETTLING:
            assert self._settle is not None
            if self._settle.update(qm, ql):
                self.phase = Phase.TRIAL
                self._n0 = n + 1
                self.times.motor_rms, self.times.load_rms = self._settle.rms
                self.times.homing_s = now - self.times.requested
            elif now > self._deadline:
                return self._homing_timeout(qm)
            return self._feedback(self.hold_ref, qm)
        return self._feedback(self.hold_ref, qm)  # HOLD

    def _feedback(self, ref: FloatArray, qm: FloatArray) -> FloatArray:
        np.subtract(ref, qm, out=self._error)
        return np.clip(self.controller.step(self._error), self._neg_limit, self.limit, out=self._u)

    def _trial(self, n: int, stamp_ns: int, qm: FloatArray, ql: FloatArray) -> FloatArray:
        k = n - self._n0
        if k < 0:  # cannot happen: n0 is the sample after the settled one
            return self._feedback(self.hold_ref, qm)
        last = self.n_samples - 1
        if not self._in_trial:
            self._begin(n, k, stamp_ns)
        elif k > self._k_prev + 1:
            self.counts.trial_samples_missed += k - self._k_prev - 1
        k = min(k, last)
        self._k_prev = k
        reference = self._reference[k]
        np.subtract(reference, qm, out=self._error)
        if np.max(np.abs(self._error)) > self._bound_m:
            worst = float(np.max(np.abs(self._error)))
            return self._abort(
                n,
                stamp_ns,
                qm,
                "motor_error",
                f"motor error {worst:.4g} rad > max_motor_error {self._bound_m:g} rad",
                k,
            )
        load_error = float(np.max(np.abs(self.q_ld[:, k] - ql)))
        if load_error > self._bound_l:
            return self._abort(
                n,
                stamp_ns,
                qm,
                "load_error",
                f"load error {load_error:.4g} rad > max_load_error {self._bound_l:g} rad",
                k,
            )
        self.sample = k
        ff = self._feedforward[min(k + self.delay, last)]
        total = np.add(self.controller.step(self._error), ff, out=self._total)
        u = np.clip(total, self._neg_limit, self.limit, out=self._u)
        if np.not_equal(u, total, out=self._clipped).any():
            self.counts.torque_limited += 1
        if k >= last:
            np.copyto(self.hold_ref, reference)
            self._in_trial = False
            self.phase = Phase.HOLD
            self.counts.trials_ended += 1
            assert self.trial_id is not None
            self.events.append(
                window.WindowEvent(self.trial_id, window.END, stamp_ns, self.n_samples)
            )
        return u

    def _begin(self, n: int, k: int, stamp_ns: int) -> None:
        """Sample 0 (or the first after it the drive sent): C starts from rest, as offline."""
        self.controller.reset()
        self._in_trial = True
        self._k_prev = k - 1
        if k > 0:
            self.counts.trial_samples_missed += k
        self.counts.trials_started += 1
        assert self.trial_id is not None
        t = self.times
        self.events.append(
            window.WindowEvent(
                self.trial_id,
                window.START,
                stamp_ns - k * self._period_ns,
                None,
                "",
                f"homing {t.homing_s:.3f} s, settled RMS motor {t.motor_rms:.3g} rad, "
                f"load {t.load_rms:.3g} rad",
                (("homing_s", t.homing_s), ("motor_rms", t.motor_rms), ("load_rms", t.load_rms)),
            )
        )

    def _abort(
        self,
        n: int,
        stamp_ns: int,
        qm: FloatArray,
        reason: str,
        text: str,
        k: int | None = None,
    ) -> FloatArray:
        """End the trial at once and hold (see :meth:`_end_here`); the sample's command."""
        self._end_here(n, stamp_ns, reason, text, k)
        return self._feedback(self.hold_ref, qm)

    def _end_here(self, n: int, stamp_ns: int, reason: str, text: str, k: int | None) -> None:
        """The trial ends at sample ``k`` (default: stream index ``n``'s): the reference
        held where it was, no feedforward, the abort event."""
        if k is None:
            k = min(max(n - self._n0, 0), self.n_samples - 1)
        if self._reference.shape[0]:
            np.copyto(self.hold_ref, self._reference[k])
        self._in_trial = False
        self.phase = Phase.HOLD
        self.counts.trials_aborted += 1
        assert self.trial_id is not None
        self.events.append(
            window.WindowEvent(self.trial_id, window.ABORT, stamp_ns, k, reason, text)
        )

    def _fail(self, reason: str, text: str, qm: FloatArray) -> None:
        self.phase = Phase.HOLD
        self.counts.homing_failed += 1
        assert self.trial_id is not None
        self.events.append(
            window.WindowEvent(self.trial_id, window.FAILED, None, None, reason, text)
        )

    def _homing_timeout(self, qm: FloatArray) -> FloatArray:
        h = self.params.homing
        s = self._settle
        worst = (
            ""
            if s is None
            else (
                f"; at the last sample |motor - start| {s.worst_motor:.3g} rad (tolerance "
                f"{h.motor_tolerance:g}), |load - start| {s.worst_load:.3g} rad (tolerance "
                f"{h.load_tolerance:g})"
            )
        )
        phase = "the move was not done" if self.phase is Phase.HOMING else "not settled"
        self._fail(
            "homing",
            f"homing to the start of trial {self.trial_id} failed: {phase} within "
            f"homing.timeout {h.timeout:g} s{worst}",
            qm,
        )
        return self._feedback(self.hold_ref, qm)

    # ------------------------------------------------------------------ the watchdog
    def silent(self, stamp_ns: int) -> None:
        """The drive has been silent for the watchdog's time (the node has commanded the
        watchdog torque): a trial running is aborted; homing goes on when the drive comes
        back, planned again from where the joint is then."""
        self.counts.watchdog_trips += 1
        if self.phase is Phase.TRIAL:
            timeout = self.common.drive.watchdog_timeout
            text = f"no drive sample for drive.watchdog_timeout {timeout:g} s"
            self._end_here(self._last_n, stamp_ns, "watchdog", text, None)
        elif self.phase in (Phase.HOMING, Phase.SETTLING):
            # A drive that comes back goes on homing: planned again from where the joint
            # is then (the watchdog's torque may have let it move), within the timeout.
            self._rehome = True
            self.counts.homing_interrupted += 1

    @property
    def engaged(self) -> bool:
        """Whether the sequencer commands torque (it has been asked for a trial)."""
        return self.phase is not Phase.IDLE


__all__ = ["Counts", "DriveSequencer", "Phase", "TrialTimes"]
