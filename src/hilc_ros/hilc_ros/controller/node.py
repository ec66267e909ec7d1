"""The ``controller`` node: the motor-side feedback controller C of Fig. 1 on the node graph.

A thin adapter around :class:`hilc_core.controller.FeedbackController`: for every motor
encoder sample k it commands ``u_k = limit(C(qmd_bar[k] - q_m[k]) + tau_ff[k])`` with the
arrays of the trial in use, exactly as :func:`hilc_core.runner.run_trial` does offline.

It subscribes to ``joint_sim/motor_encoder`` and ``learner/next_trial`` only: the load
encoder is for the learner, never for real-time feedback. Arrays never change mid-trial:
a new ``learner/next_trial`` is held pending (and announced on ``controller/armed_trial``)
and becomes active at the next trial start (sample 0), which also resets C's state.
Without active arrays for the running trial (or past their end) the command is zero.

Modes (``mode``):

lockstep
    Each encoder sample is answered in its subscription callback with the torque for the
    same stamp, labeled ``sample=<k>``; the simulator waits for it before integrating.
realtime
    A 1 kHz loop in its own thread (the executor spins in another) computes from the
    latest sample, publishes a command labeled ``sample=<k>`` with the sample it was
    computed from (so a recorded real-time trial aligns by sample), and records its tick
    periods, overruns, samples it never acted on and ticks without a new sample. When
    it ticks is ``realtime_trigger``: ``timer``, every period on the wall clock, as
    ros2_control's update loop; ``sample``, when a new sample arrives, or two periods
    after the last tick without one (phase-locked to the plant's clock).

It is a lifecycle node: inactive, it answers no sample; deactivating it commands zero
torque once (label ``joint``, never taken for an answer), as a deactivated ros2_control
effort controller would. The per-sample topics are taken and published in serialized
form (:mod:`hilc_ros.protocol.cdr`, checked against rclpy at start, ordinary messages
otherwise): rclpy's conversion of a message costs more than the control law. A watchdog
commands zero torque once when no encoder sample has arrived for ``watchdog_timeout``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from hilc_core.controller import FeedbackController
from hilc_core.ilc import Feedforward
from hilc_core.types import FloatArray
from rclpy.duration import Duration
from rclpy.executors import Executor
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt32

from ..framework import (
    ERROR,
    OK,
    STALE,
    STOP,
    WARN,
    Counters,
    HilcNode,
    NodeSpec,
    Status,
    spin,
)
from ..framework import main as run_node
from ..protocol import MessageError, cdr, labels, names, sample_of_ns, unpack_feedforward
from ..protocol.messages import set_torque, torque_message
from ..protocol.qos import topic_profile
from ..protocol.stamps import dt_ns
from .config import ControllerParams

#: Throttle of the error logs of bad encoder messages [s] (each is still counted).
LOG_THROTTLE = 1.0
#: A decoded encoder sample: (stamp [ns], joint names, positions [rad]).
Decoded = tuple[int, list[str], Sequence[float]]
#: Trigger ``sample``: periods after the last tick at which the loop ticks without a new
#: sample (one period of slack for the plant's jitter).
SAMPLE_WAIT_PERIODS = 2.0
#: Tick times kept when the real-time loop runs until shutdown (the last minute at 1 kHz).
TICK_RING = 60_000
#: No encoder sample for this long: the input is STALE (between trials, or lost) [s].
STALE_AFTER_S = 1.0

SPEC = NodeSpec(
    name=names.CONTROLLER,
    config=ControllerParams,
    summary=(
        "hilc controller: the motor-side feedback C(z) of Fig. 1 with the learner's arrays. "
        "For every motor encoder sample k it commands u_k = limit(C(qmd_bar[k] - q_m[k]) + "
        "tau_ff[k]) with the arrays (qmd_bar, tau_ff) of the trial in use. New arrays are "
        "taken at the next trial start (sample 0) only. The load encoder is never used."
    ),
    examples=(
        "ros2 run hilc_ros controller --ros-args --params-file config/hilc.yaml",
        "ros2 run hilc_ros controller --ros-args --params-file config/hilc.yaml "
        "-p mode:=realtime -p realtime_duration:=5.0",
    ),
    hot_path=True,
)


def decode_joint_state(msg: Any) -> Decoded:
    """(stamp [ns], joint names, positions [rad]) of a JointState message."""
    stamp = msg.header.stamp
    return stamp.sec * 1_000_000_000 + stamp.nanosec, msg.name, msg.position


@dataclass
class ControllerCounters(Counters):
    """What the controller did and refused (published on /diagnostics)."""

    samples: int = 0
    answered: int = 0
    ignored_inactive: int = 0
    zero_no_arrays: int = 0
    torque_limited: int = 0
    watchdog_zero: int = 0
    invalid_encoder: int = 0
    rejected_next_trial: int = 0
    trials_started: int = 0
    # the real-time loop's
    ticks: int = 0
    overruns: int = 0
    ticks_without_sample: int = 0
    samples_skipped: int = 0


class ControllerNode(HilcNode):
    """The ``controller`` node (see the module docstring)."""

    SPEC = SPEC

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.params: ControllerParams = self.config
        c = self.common
        self.n_joints = c.n_joints
        self.n_samples = c.n_samples
        self.motor_names = names.side_names(c.joint_names, names.MOTOR_SIDE)
        self.period_ns = dt_ns(c.dt)
        self.realtime = self.params.mode == "realtime"
        self.controller = FeedbackController.from_params(c.feedback, c.dt)
        self._limit = self.controller.limit

        # Arrays: the active ones as (n_samples, n_joints) rows so that sample k is one
        # contiguous row (same values as column k of the learner's arrays).
        self._active_ff: Feedforward | None = None
        self._reference = np.zeros((0, self.n_joints))
        self._feedforward = np.zeros((0, self.n_joints))
        self._pending: Feedforward | None = None
        self._pending_lock = threading.Lock()
        self._active_used = False
        self._last_k: int | None = None
        self._error = np.zeros(self.n_joints)
        self._zero = np.zeros(self.n_joints)

        # Each counter is written by one thread only (lockstep: the executor; realtime: the
        # callbacks write the input counters, the loop the output ones).
        self.counters = ControllerCounters()
        self._watchdog_in_trial = False

        self._last_sample_time = time.monotonic()
        self._watchdog_armed = False
        self._invalid_log: dict[str, tuple[float, int]] = {}

        # Real-time loop state, sized up front (the tick-time record never grows).
        self._latest: tuple[int, int, FloatArray] | None = None
        self._latest_seq = 0
        self._new_sample = threading.Event()
        self.rt_finished = False
        self._stats: dict[str, str] = {}
        self._tick_at = np.zeros(0)
        self._torque_pub: Any = None
        self._armed_pub: Any = None
        self.serialized = False
        self.diagnostics.add("feedback controller", self._status)

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        c = self.common
        self._command = torque_message(self.n_joints)
        self._torque_pub = self.create_publisher(
            Float64MultiArray,
            names.TORQUE_COMMAND,
            topic_profile(names.TORQUE_COMMAND, c.n_samples),
        )
        self._armed_pub = self.create_publisher(
            UInt32, names.ARMED_TRIAL, topic_profile(names.ARMED_TRIAL)
        )
        self.create_subscription(
            Float64MultiArray,
            names.NEXT_TRIAL,
            self._on_next_trial,
            topic_profile(names.NEXT_TRIAL),
        )
        self.serialized = cdr.usable(self.log.warning)
        on_sample = self._on_sample_realtime if self.realtime else self._on_sample_lockstep
        decode = cdr.parse_joint_state_named if self.serialized else decode_joint_state
        self.create_subscription(
            JointState,
            names.MOTOR_ENCODER,
            self._encoder_callback(decode, on_sample),
            topic_profile(names.MOTOR_ENCODER, c.n_samples),
            raw=self.serialized,
        )
        if self.realtime:
            duration = self.params.realtime_duration
            # Trigger "sample" ticks once per sample, and samples can come in bursts.
            per_period = 1 if self.params.realtime_trigger == "timer" else 2
            size = math.ceil(per_period * duration / c.dt) + 16
            self._tick_at = np.zeros(size if duration > 0 else TICK_RING)
        else:
            # The lockstep watchdog runs in the executor; a quarter of the timeout keeps
            # the detection delay within 1.25 timeouts at negligible cost.
            self.create_timer(max(self.params.watchdog_timeout / 4.0, 1e-3), self._watchdog)
        self.log.info(
            f"controller configured: mode {self.params.mode}, {self.n_joints} joint(s), "
            f"{self.n_samples} samples per trial, dt = {c.dt} s, torque limit "
            f"{self._limit.tolist()} N m, watchdog {self.params.watchdog_timeout} s"
        )

    def deactivate(self) -> None:
        # Leave the plant with zero torque, as a deactivated effort controller would.
        self._publish_torque(self._zero, None)

    # ------------------------------------------------------------------ inputs
    def _on_next_trial(self, msg: Any) -> None:
        """Validate a trial's arrays and hold them pending until the next trial start."""
        try:
            ff = unpack_feedforward(msg, self.n_joints, self.n_samples)
        except MessageError as exc:
            self.counters.rejected_next_trial += 1
            kept = "none" if self._active_ff is None else f"trial {self._active_ff.trial_id}"
            self.log.error(f"rejected {names.NEXT_TRIAL}: {exc}; keeping the last valid ({kept})")
            self.diagnostics.publish()
            return
        with self._pending_lock:
            self._pending = ff
        self._armed_pub.publish(UInt32(data=ff.trial_id))
        self.log.info(f"trial {ff.trial_id} arrays received; active from the next sample 0")
        self.diagnostics.publish()

    def _encoder_callback(
        self, decode: Callable[[Any], Decoded], on_sample: Callable[[int, Sequence[float]], None]
    ) -> Callable[[Any], None]:
        """A motor encoder callback: ``decode`` the message, check it, ``on_sample(k, q)``.

        ``decode`` is :func:`decode_joint_state` for messages, or
        :func:`hilc_ros.protocol.cdr.parse_joint_state_named` for serialized ones.
        """

        def callback(msg: Any) -> None:
            if not self._active:
                self.counters.ignored_inactive += 1
                return
            try:
                ns, joints, position = decode(msg)
            except ValueError as exc:
                self._invalid("cdr", f"motor encoder: {exc}")
                return
            k = self._sample(ns, joints, position)
            if k is not None:
                on_sample(k, position)

        return callback

    def _sample(self, ns: int, joints: list[str], position: Sequence[float]) -> int | None:
        """The sample index of a valid encoder sample, or None (logged and counted)."""
        try:
            k = sample_of_ns(ns, self.period_ns)
        except MessageError as exc:
            self._invalid("stamp", f"motor encoder: {exc}")
            return None
        if len(position) != self.n_joints:
            self._invalid(
                "size",
                f"motor encoder sample {k}: expected {self.n_joints} position(s), "
                f"got {len(position)}",
            )
            return None
        if joints and joints != self.motor_names:  # both lists: no copy on the hot path
            self._invalid(
                "names",
                f"motor encoder sample {k}: expected {self.motor_names}, got {list(joints)}",
            )
            return None
        return k

    def _invalid(self, kind: str, text: str) -> None:
        """Count a bad encoder message; log it, throttled per kind of error.

        rclpy's ``throttle_duration_sec`` throttles per call site, which would let one
        kind of error hide another; this throttle is per kind and says how many it hid.
        """
        self.counters.invalid_encoder += 1
        now = time.monotonic()
        last, hidden = self._invalid_log.get(kind, (-math.inf, 0))
        if now - last < LOG_THROTTLE:
            self._invalid_log[kind] = (last, hidden + 1)
            return
        more = f" ({hidden} more since the last report)" if hidden else ""
        self.log.error(f"{text}; ignored{more}")
        self._invalid_log[kind] = (now, 0)

    # ------------------------------------------------------------------ the law
    def _start_trial(self, k: int) -> None:
        """A trial starts: take pending arrays, reset C (no state carries over)."""
        with self._pending_lock:
            pending, self._pending = self._pending, None
        if pending is not None:
            self._active_ff = pending
            self._reference = np.ascontiguousarray(pending.motor_reference.T)
            self._feedforward = np.ascontiguousarray(pending.torque.T)
            self._active_used = False
            self.log.info(f"trial {pending.trial_id} arrays active from sample {k}")
        elif self._active_ff is not None and self._active_used:
            self.log.warning(
                f"a trial starts without new arrays: trial {self._active_ff.trial_id}'s are "
                "used again"
            )
        self.controller.reset()
        self.counters.trials_started += 1
        self._watchdog_in_trial = False

    def compute(self, k: int, position: Sequence[float] | FloatArray) -> FloatArray:
        """The torque command of one sample: ``limit(C(qmd_bar[k] - q_m) + tau_ff[k])``.

        A sample 0, or a sample index below the previous one (a new trial whose sample 0
        was not seen, real-time mode), starts a trial.

        Parameters
        ----------
        k
            Sample index within the trial.
        position
            Measured motor angles q_m [rad], one per joint.

        Returns
        -------
        ndarray
            Torque per joint [N m]; zero without active arrays or past their end. The
            array may be reused by the next call: copy it to keep it.
        """
        self.counters.samples += 1
        if k == 0 or (self._last_k is not None and k < self._last_k):
            self._start_trial(k)
        self._last_k = k
        if self._active_ff is None or k >= self.n_samples:
            self.counters.zero_no_arrays += 1
            return self._zero
        self._active_used = True
        np.subtract(self._reference[k], position, out=self._error)
        total = self.controller.step(self._error) + self._feedforward[k]
        u = self.controller.limit_torque(total)
        if (np.abs(total) > self._limit).any():
            self.counters.torque_limited += 1
        return u

    # ------------------------------------------------------------------ lockstep
    def _on_sample_lockstep(self, k: int, position: Sequence[float]) -> None:
        """Answer sample k with the torque for the same stamp (no logging: hot path)."""
        self._last_sample_time = time.monotonic()
        self._watchdog_armed = True
        self._publish_torque(self.compute(k, position), k)
        self.counters.answered += 1

    def _publish_torque(self, torque: FloatArray, sample: int | None) -> None:
        """Publish a command; ``sample`` labels the answered encoder sample."""
        if self._torque_pub is None:
            return
        if self.serialized:
            label = labels.PLAIN if sample is None else labels.label(labels.SAMPLE, sample)
            self._torque_pub.publish(cdr.serialize_float64_multiarray(label, torque.tolist()))
        else:
            set_torque(self._command, torque, sample)
            self._torque_pub.publish(self._command)

    def _watchdog(self) -> None:
        """Lockstep: zero torque once when the encoder has been silent for the timeout."""
        if not self._watchdog_armed:
            return
        silent = time.monotonic() - self._last_sample_time
        if silent > self.params.watchdog_timeout:
            self._watchdog_armed = False
            self._trip_watchdog(silent)
            # Label "joint": a lockstep simulator must never take this for an answer.
            self._publish_torque(self._zero, None)

    def _trip_watchdog(self, silent: float) -> None:
        self.counters.watchdog_zero += 1
        if self._last_k is not None and self._last_k < self.n_samples - 1:
            self._watchdog_in_trial = True
        self.log.warning(
            f"no motor encoder sample for {silent:.3f} s (> watchdog_timeout "
            f"{self.params.watchdog_timeout} s): zero torque"
        )

    # ------------------------------------------------------------------ realtime
    def _on_sample_realtime(self, k: int, position: Sequence[float]) -> None:
        """Store the latest valid sample; the loop reads it at its next tick."""
        self._last_sample_time = time.monotonic()
        self._latest_seq += 1
        # One tuple assignment: the loop thread sees either the old or the new sample.
        self._latest = (self._latest_seq, k, np.array(position, dtype=float))
        self._new_sample.set()

    def run(self, executor: Executor) -> None:
        """Lockstep: spin the executor. Realtime: executor in a thread, the loop here."""
        if not self.realtime:
            spin(self, executor, STOP)
            return
        stop = threading.Event()
        thread = threading.Thread(target=spin, args=(self, executor, stop), name="executor")
        thread.start()
        try:
            self.run_realtime(thread)
            if not self.stopping:
                self.flush_diagnostics()
        finally:
            stop.set()
            thread.join()

    def run_realtime(self, executor_thread: threading.Thread) -> None:
        """The 1 kHz loop (in the calling thread) until the duration or shutdown.

        Trigger ``timer``: deadlines are absolute (t0 + i dt), so sleep jitter does not
        accumulate. Trigger ``sample``: a tick follows each new sample at once, and the
        deadline is :data:`SAMPLE_WAIT_PERIODS` periods after the last tick. Either way a
        tick later than its deadline by more than one period is an overrun and the
        schedule restarts from now instead of bursting through the missed ticks.

        Parameters
        ----------
        executor_thread
            The thread spinning the executor (the loop stops if it dies).
        """
        period = self.common.dt
        duration = self.params.realtime_duration
        timeout = self.params.watchdog_timeout
        publish = self._publish_torque
        tick_at = self._tick_at
        on_sample = self.params.realtime_trigger == "sample"
        new_sample = self._new_sample
        wait = SAMPLE_WAIT_PERIODS * period if on_sample else period
        held = self._zero.copy()
        held_sample: int | None = None
        last_seq = 0
        tripped = False
        start = time.perf_counter()
        stop_at = start + duration if duration > 0 else math.inf
        deadline = start + wait
        self.log.info(
            f"real-time loop: period {period * 1e3:g} ms, trigger {self.params.realtime_trigger}, "
            f"{'until shutdown' if duration <= 0 else f'for {duration:g} s'}"
        )
        while not self.stopping and executor_thread.is_alive():
            now = time.perf_counter()
            if now >= stop_at:
                break
            if on_sample:
                woken = deadline > now and new_sample.wait(deadline - now)
                new_sample.clear()  # before reading the sample: a newer one sets it again
                stale = self._latest is None or self._latest[0] == last_seq
                if woken and stale:
                    continue  # set by a sample that the previous tick already took
                now = time.perf_counter()
                if now - deadline > period:
                    self.counters.overruns += 1
                deadline = now
            else:
                if deadline > now:
                    time.sleep(deadline - now)
                    now = time.perf_counter()
                if now - deadline > period:
                    self.counters.overruns += 1
                    deadline = now
            if tick_at.size:
                tick_at[self.counters.ticks % tick_at.size] = now
            self.counters.ticks += 1
            latest = self._latest
            if latest is not None and latest[0] != last_seq:
                seq, k, position = latest
                self.counters.samples_skipped += max(seq - last_seq - 1, 0) if last_seq else 0
                last_seq = seq
                held[:] = self.compute(k, position)
                held_sample = k
                self.counters.answered += 1
                tripped = False
            else:
                self.counters.ticks_without_sample += 1
                silent = time.monotonic() - self._last_sample_time
                if latest is not None and not tripped and silent > timeout:
                    tripped = True
                    self._trip_watchdog(silent)
                    held[:] = 0.0
                    held_sample = None
            # Label the command with the sample it was computed from, so that a recorded
            # real-time trial can be aligned by sample like a lockstep one.
            publish(held, held_sample)
            deadline += wait
        # Leave the plant with zero torque, as a deactivated effort controller would.
        publish(self._zero, None)
        self.rt_finished = True
        self._stats = self.tick_statistics()
        self.log.info(
            "real-time loop done: "
            + ", ".join(f"{key} {value}" for key, value in self._stats.items())
        )
        self.diagnostics.publish()

    def tick_times(self) -> FloatArray:
        """The real-time loop's tick times so far, oldest first (``time.perf_counter``, s).

        At most the last ``realtime_duration`` worth of ticks (:data:`TICK_RING` when the
        loop runs until shutdown). ``perf_counter`` is CLOCK_MONOTONIC on Linux: the times
        compare with other processes' ``perf_counter`` and ``monotonic`` readings.
        """
        size = self._tick_at.size
        if self.counters.ticks <= size:
            return self._tick_at[: self.counters.ticks].copy()
        return np.roll(self._tick_at, -(self.counters.ticks % size))

    def tick_statistics(self) -> dict[str, str]:
        """Counts and p50/p99/max tick period [ms] of the real-time loop so far."""
        data = np.diff(self.tick_times())
        if data.size:
            p50, p99 = np.percentile(data, [50.0, 99.0]) * 1e3
            peak = float(data.max()) * 1e3
        else:
            p50 = p99 = peak = float("nan")
        c = self.counters
        return {
            "ticks": str(c.ticks),
            "overruns": str(c.overruns),
            "ticks_without_sample": str(c.ticks_without_sample),
            "samples_skipped": str(c.samples_skipped),
            "tick_period_p50_ms": f"{p50:.4f}",
            "tick_period_p99_ms": f"{p99:.4f}",
            "tick_period_max_ms": f"{peak:.4f}",
        }

    # ------------------------------------------------------------------ diagnostics
    def diagnostics_values(self) -> dict[str, str]:
        """Every counter as /diagnostics key-value strings."""
        pending = self._pending
        values = {
            "mode": self.params.mode,
            "active_trial": "none" if self._active_ff is None else str(self._active_ff.trial_id),
            "pending_trial": "none" if pending is None else str(pending.trial_id),
            **self.counters.values(),
        }
        if self.realtime:
            values.update(self._stats if self.rt_finished else self.tick_statistics())
            values["finished"] = str(self.rt_finished).lower()
        return values

    def _status(self) -> Status:
        values = self.diagnostics_values()
        c = self.counters
        summary = (
            f"active trial {values['active_trial']}, {c.answered} commands, "
            f"{c.invalid_encoder} invalid samples, {c.rejected_next_trial} rejected "
            f"arrays, {c.watchdog_zero} watchdog zeros"
        )
        if self._watchdog_in_trial:
            return Status(
                ERROR, "encoder lost mid-trial (watchdog zero torque); " + summary, values
            )
        if c.total("invalid_encoder", "rejected_next_trial", "overruns", "torque_limited"):
            return Status(WARN, summary, values)
        if not self._active:
            return Status(OK, "inactive; " + summary, values)
        if time.monotonic() - self._last_sample_time > STALE_AFTER_S:
            return Status(STALE, "no encoder sample in the last second; " + summary, values)
        return Status(OK, summary, values)

    def flush_diagnostics(self, timeout: float = 2.0) -> None:
        """Publish the diagnostics and wait until they are acknowledged (before exiting)."""
        self.diagnostics.publish()
        self.diagnostics.wait_for_acknowledgement(Duration(seconds=timeout))


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``controller``."""
    return run_node(ControllerNode, argv)


__all__ = ["SPEC", "ControllerNode", "decode_joint_state", "main"]
