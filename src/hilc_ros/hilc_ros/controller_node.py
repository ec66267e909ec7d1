"""The ``controller`` node: the motor-side feedback controller C of Fig. 1 on the node graph.

A thin adapter around :class:`hilc_core.controller.FeedbackController`: for every motor
encoder sample k it commands ``u_k = limit(C(qmd_bar[k] - q_m[k]) + tau_ff[k])`` with the
arrays of the trial in use, exactly as :func:`hilc_core.runner.run_trial` does offline.

It subscribes to ``/joint_sim/motor_encoder`` and ``/hilc/next_trial`` only: the load
encoder is for the learner, never for real-time feedback. Arrays never change mid-trial:
a new ``/hilc/next_trial`` is held pending and becomes active at the next trial start
(sample 0), which also resets C's state. Without active arrays for the running trial (or
past their end) the command is zero.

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
    ros2_control's update loop (the plant's clock and this one are independent: a
    sample can be overtaken by the next before a tick reads it); ``sample``, when a new
    sample arrives, or two periods after the last tick without one (phase-locked to the
    plant's clock, as a controller triggered by its bus cycle).

The per-sample topics (encoder in, torque out) are taken and published in serialized
form (:mod:`joint_sim.node_cdr`, checked against rclpy at start, ordinary messages
otherwise): rclpy's conversion of a message costs more than the control law.

A watchdog commands zero torque once (label ``joint``, never taken for an answer) when no
encoder sample has arrived for ``watchdog_timeout``. Counters go to ``/diagnostics``.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from hilc_core.controller import FeedbackController
from hilc_core.ilc import Feedforward
from hilc_core.params import CommonParams
from numpy.typing import NDArray
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from joint_sim import node_cdr

from .messages import (
    SAMPLE_LABEL,
    MessageError,
    sample_of_ns,
    sample_period_ns,
    set_torque,
    torque_message,
    unpack_feedforward,
)
from .node_support import declare_common, declare_config, run_node, spin_events
from .params import ControllerParams

NODE_NAME = "controller"
MOTOR_TOPIC = "/joint_sim/motor_encoder"
NEXT_TRIAL_TOPIC = "/hilc/next_trial"
TORQUE_TOPIC = "/hilc/torque_command"
DIAGNOSTICS_TOPIC = "/diagnostics"
#: Depth of the protocol's RELIABLE VOLATILE topics (docs/PROTOCOL.md).
QOS_DEPTH = 100
#: Seconds between periodic /diagnostics messages (state changes publish at once too).
DIAGNOSTICS_PERIOD = 1.0
#: Throttle of the error logs of bad encoder messages [s] (each is still counted).
LOG_THROTTLE = 1.0
#: A decoded encoder sample: (stamp [ns], joint names, positions [rad]).
Decoded = tuple[int, list[str], Sequence[float]]
#: Trigger ``sample``: periods after the last tick at which the loop ticks without a new
#: sample (one period of slack for the plant's jitter).
SAMPLE_WAIT_PERIODS = 2.0
#: Tick times kept when the real-time loop runs until shutdown (the last minute at 1 kHz).
TICK_RING = 60_000

DESCRIPTION = """\
hilc controller: the motor-side feedback C(z) of Fig. 1 with the learner's arrays.

For every motor encoder sample k it commands
  u_k = limit(C(qmd_bar[k] - q_m[k]) + tau_ff[k])
with the arrays (qmd_bar, tau_ff) of the trial in use. New arrays are taken at the next
trial start (sample 0) only. The load encoder is never used.

Topics
  subscribes /joint_sim/motor_encoder  sensor_msgs/JointState (RELIABLE, depth 100)
             /hilc/next_trial          std_msgs/Float64MultiArray (RELIABLE, TRANSIENT_LOCAL, 1)
  publishes  /hilc/torque_command      std_msgs/Float64MultiArray (label sample=<k>: lockstep)
             /diagnostics              diagnostic_msgs/DiagnosticArray (counters, tick times)
"""

EPILOG = """\
Parameters (the /** section and the controller section of the parameter file):
  mode                lockstep | realtime
  watchdog_timeout    zero torque when no encoder sample arrived for this long [s]
  realtime_duration   realtime mode: stop the loop after this long, 0 = forever [s]
  realtime_trigger    realtime mode: timer (every period) | sample (on each new sample)
  feedback.*          kp, kv, ki, integrator, torque_limit (shared /** section)

Example:
  ros2 run hilc_ros controller --ros-args --params-file config/hilc.yaml
  ros2 run hilc_ros controller --ros-args --params-file config/hilc.yaml \\
      -p mode:=realtime -p realtime_duration:=5.0
"""


class ControllerNode(Node):
    """The ``controller`` node.

    Raises
    ------
    hilc_core.config.ConfigError
        If a parameter is invalid (the message names it).
    """

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.common: CommonParams = declare_common(self)
        self.params: ControllerParams = declare_config(self, ControllerParams, prefix="")
        c = self.common
        self.n_joints = c.n_joints
        self.n_samples = c.n_samples
        self.joint_names = list(c.joint_names)
        self.period_ns = sample_period_ns(c.dt)
        self.controller = FeedbackController.from_params(c.feedback, c.dt)
        self.realtime = self.params.mode == "realtime"
        self.log = self.get_logger()

        # Arrays: the active ones as (n_samples, n_joints) rows so that sample k is one
        # contiguous row (same values as column k of the learner's arrays).
        self._active: Feedforward | None = None
        self._reference = np.zeros((0, self.n_joints))
        self._feedforward = np.zeros((0, self.n_joints))
        self._pending: Feedforward | None = None
        self._pending_lock = threading.Lock()
        self._active_used = False
        self._last_k: int | None = None
        self._error = np.zeros(self.n_joints)
        self._zero = np.zeros(self.n_joints)
        self._limit = self.controller.limit

        # Counters. Each is written by one thread only (lockstep: the executor; realtime:
        # the callbacks write the input counters, the loop the output ones).
        self.samples = 0
        self.answered = 0
        self.zero_no_arrays = 0
        self.torque_limited = 0
        self.watchdog_zero = 0
        self.invalid_encoder = 0
        self.rejected_next_trial = 0
        self.trials_started = 0

        self._last_sample_time = time.monotonic()
        self._watchdog_armed = False
        self._invalid_log: dict[str, tuple[float, int]] = {}

        reliable = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=QOS_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        latched = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._command = torque_message(self.n_joints)
        # A whole trial of history: a RELIABLE KEEP_LAST writer drops unacknowledged
        # samples beyond its depth, and the recorder must get every command.
        per_sample = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.n_samples + QOS_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        self._torque_pub = self.create_publisher(Float64MultiArray, TORQUE_TOPIC, per_sample)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, reliable)
        self.create_subscription(Float64MultiArray, NEXT_TRIAL_TOPIC, self._on_next_trial, latched)
        self.serialized = node_cdr.usable(self.log.warning)
        on_sample = self._on_sample_realtime if self.realtime else self._on_sample_lockstep
        decode = node_cdr.parse_joint_state_named if self.serialized else decode_joint_state
        self.create_subscription(
            JointState,
            MOTOR_TOPIC,
            self._encoder_callback(decode, on_sample),
            reliable,
            raw=self.serialized,
        )
        self.create_timer(DIAGNOSTICS_PERIOD, self.publish_diagnostics)

        # Real-time loop state, sized up front (the tick-time record never grows).
        self._latest: tuple[int, int, np.ndarray] | None = None
        self._latest_seq = 0
        self.ticks = 0
        self.overruns = 0
        self.ticks_without_sample = 0
        self.samples_skipped = 0
        self._new_sample = threading.Event()
        self.rt_finished = False
        self._stats: dict[str, str] = {}
        if self.realtime:
            duration = self.params.realtime_duration
            # Trigger "sample" ticks once per sample, and samples can come in bursts.
            per_period = 1 if self.params.realtime_trigger == "timer" else 2
            size = math.ceil(per_period * duration / c.dt) + 16
            self._tick_at = np.zeros(size if duration > 0 else TICK_RING)
        else:
            self._tick_at = np.zeros(0)
            # The lockstep watchdog runs in the executor; a quarter of the timeout keeps
            # the detection delay within 1.25 timeouts at negligible cost.
            self.create_timer(max(self.params.watchdog_timeout / 4.0, 1e-3), self._watchdog)
        self.log.info(
            f"controller ready: mode {self.params.mode}, {self.n_joints} joint(s), "
            f"{self.n_samples} samples per trial, T = {c.dt} s, torque limit "
            f"{self._limit.tolist()} N m, watchdog {self.params.watchdog_timeout} s"
        )

    # ------------------------------------------------------------------ inputs
    def _on_next_trial(self, msg: Any) -> None:
        """Validate a trial's arrays and hold them pending until the next trial start."""
        try:
            ff = unpack_feedforward(msg, self.n_joints, self.n_samples)
        except MessageError as exc:
            self.rejected_next_trial += 1
            kept = "none" if self._active is None else f"trial {self._active.trial_id}"
            self.log.error(f"rejected /hilc/next_trial: {exc}; keeping the last valid ({kept})")
            self.publish_diagnostics()
            return
        with self._pending_lock:
            self._pending = ff
        self.log.info(f"trial {ff.trial_id} arrays received; active from the next sample 0")
        self.publish_diagnostics()

    def _encoder_callback(
        self, decode: Callable[[Any], Decoded], on_sample: Callable[[int, Sequence[float]], None]
    ) -> Callable[[Any], None]:
        """A motor encoder callback: ``decode`` the message, check it, ``on_sample(k, q)``.

        ``decode`` is :func:`decode_joint_state` for messages, or
        :func:`joint_sim.node_cdr.parse_joint_state_named` for serialized ones.
        """

        def callback(msg: Any) -> None:
            try:
                ns, names, position = decode(msg)
            except ValueError as exc:
                self._invalid("cdr", f"motor encoder: {exc}")
                return
            k = self._sample(ns, names, position)
            if k is not None:
                on_sample(k, position)

        return callback

    def _sample(self, ns: int, names: list[str], position: Sequence[float]) -> int | None:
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
        if names and names != self.joint_names:  # both lists: no copy on the hot path
            self._invalid(
                "names",
                f"motor encoder sample {k}: expected joints {self.joint_names}, got {list(names)}",
            )
            return None
        return k

    def _invalid(self, kind: str, text: str) -> None:
        """Count a bad encoder message; log it, throttled per kind of error.

        rclpy's ``throttle_duration_sec`` throttles per call site, which would let one
        kind of error hide another; this throttle is per kind and says how many it hid.
        """
        self.invalid_encoder += 1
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
            self._active = pending
            self._reference = np.ascontiguousarray(pending.motor_reference.T)
            self._feedforward = np.ascontiguousarray(pending.torque.T)
            self._active_used = False
            self.log.info(f"trial {pending.trial_id} arrays active from sample {k}")
        elif self._active is not None and self._active_used:
            self.log.warning(
                f"a trial starts without new arrays: trial {self._active.trial_id}'s are used again"
            )
        self.controller.reset()
        self.trials_started += 1

    def compute(self, k: int, position: Sequence[float] | NDArray[np.float64]) -> np.ndarray:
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
        self.samples += 1
        if k == 0 or (self._last_k is not None and k < self._last_k):
            self._start_trial(k)
        self._last_k = k
        if self._active is None or k >= self.n_samples:
            self.zero_no_arrays += 1
            return self._zero
        self._active_used = True
        np.subtract(self._reference[k], position, out=self._error)
        total = self.controller.step(self._error) + self._feedforward[k]
        u = self.controller.limit_torque(total)
        if (np.abs(total) > self._limit).any():
            self.torque_limited += 1
        return u

    # ------------------------------------------------------------------ lockstep
    def _on_sample_lockstep(self, k: int, position: Sequence[float]) -> None:
        """Answer sample k with the torque for the same stamp (no logging: hot path)."""
        self._last_sample_time = time.monotonic()
        self._watchdog_armed = True
        self._publish_torque(self.compute(k, position), k)
        self.answered += 1

    def _publish_torque(self, torque: NDArray[np.float64], sample: int | None) -> None:
        """Publish a command; ``sample`` labels the answered encoder sample."""
        if self.serialized:
            label = "joint" if sample is None else f"{SAMPLE_LABEL}{sample}"
            self._torque_pub.publish(node_cdr.serialize_float64_multiarray(label, torque.tolist()))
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
        self.watchdog_zero += 1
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

    def run_realtime(self, executor_thread: threading.Thread, context: Any) -> None:
        """The 1 kHz loop (in the calling thread) until the duration or shutdown.

        Trigger ``timer``: deadlines are absolute (t0 + i T), so sleep jitter does not
        accumulate. Trigger ``sample``: a tick follows each new sample at once, and the
        deadline is :data:`SAMPLE_WAIT_PERIODS` periods after the last tick. Either way a
        tick later than its deadline by more than one period is an overrun and the
        schedule restarts from now instead of bursting through the missed ticks.

        Parameters
        ----------
        executor_thread
            The thread spinning the executor (the loop stops if it dies).
        context
            The rclpy context (the loop stops at shutdown).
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
        while context.ok() and executor_thread.is_alive():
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
                    self.overruns += 1
                deadline = now
            else:
                if deadline > now:
                    time.sleep(deadline - now)
                    now = time.perf_counter()
                if now - deadline > period:
                    self.overruns += 1
                    deadline = now
            tick_at[self.ticks % tick_at.size] = now
            self.ticks += 1
            latest = self._latest
            if latest is not None and latest[0] != last_seq:
                seq, k, position = latest
                self.samples_skipped += max(seq - last_seq - 1, 0) if last_seq else 0
                last_seq = seq
                held[:] = self.compute(k, position)
                held_sample = k
                self.answered += 1
                tripped = False
            else:
                self.ticks_without_sample += 1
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
        self.publish_diagnostics()

    def tick_times(self) -> NDArray[np.float64]:
        """The real-time loop's tick times so far, oldest first (``time.perf_counter``, s).

        At most the last ``realtime_duration`` worth of ticks (:data:`TICK_RING` when the
        loop runs until shutdown). ``perf_counter`` is CLOCK_MONOTONIC on Linux: the times
        compare with other processes' ``perf_counter`` and ``monotonic`` readings.
        """
        size = self._tick_at.size
        if self.ticks <= size:
            return self._tick_at[: self.ticks].copy()
        return np.roll(self._tick_at, -(self.ticks % size))

    def tick_statistics(self) -> dict[str, str]:
        """Counts and p50/p99/max tick period [ms] of the real-time loop so far."""
        data = np.diff(self.tick_times())
        if data.size:
            p50, p99 = np.percentile(data, [50.0, 99.0]) * 1e3
            peak = float(data.max()) * 1e3
        else:
            p50 = p99 = peak = float("nan")
        return {
            "ticks": str(self.ticks),
            "overruns": str(self.overruns),
            "ticks_without_sample": str(self.ticks_without_sample),
            "samples_skipped": str(self.samples_skipped),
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
            "active_trial": "none" if self._active is None else str(self._active.trial_id),
            "pending_trial": "none" if pending is None else str(pending.trial_id),
            "samples": str(self.samples),
            "answered": str(self.answered),
            "zero_no_arrays": str(self.zero_no_arrays),
            "torque_limited": str(self.torque_limited),
            "watchdog_zero": str(self.watchdog_zero),
            "invalid_encoder": str(self.invalid_encoder),
            "rejected_next_trial": str(self.rejected_next_trial),
            "trials_started": str(self.trials_started),
        }
        if self.realtime:
            values.update(self._stats if self.rt_finished else self.tick_statistics())
            values["finished"] = str(self.rt_finished).lower()
        return values

    def publish_diagnostics(self) -> None:
        """Publish the counters on /diagnostics (level WARN once bad input was seen)."""
        values = self.diagnostics_values()
        status = DiagnosticStatus()
        status.name = f"{self.get_name()}: feedback controller"
        status.hardware_id = ",".join(self.joint_names)
        bad = self.invalid_encoder + self.rejected_next_trial + self.watchdog_zero
        status.level = DiagnosticStatus.WARN if bad or self.overruns else DiagnosticStatus.OK
        status.message = (
            f"active trial {values['active_trial']}, {self.answered} commands, "
            f"{self.invalid_encoder} invalid samples, {self.rejected_next_trial} rejected "
            f"arrays, {self.watchdog_zero} watchdog zeros"
        )
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self._diag_pub.publish(msg)

    def flush_diagnostics(self, timeout: float = 2.0) -> None:
        """Wait until the last /diagnostics message is acknowledged (before exiting)."""
        self._diag_pub.wait_for_all_acked(Duration(seconds=timeout))


def decode_joint_state(msg: Any) -> Decoded:
    """(stamp [ns], joint names, positions [rad]) of a JointState message."""
    stamp = msg.header.stamp
    return stamp.sec * 1_000_000_000 + stamp.nanosec, msg.name, msg.position


def make_node(_args: argparse.Namespace | None = None) -> ControllerNode:
    """Build the node (after ``rclpy.init``)."""
    return ControllerNode()


def spin(node: ControllerNode) -> None:
    """Lockstep: spin the executor. Realtime: executor in a thread, the loop here."""
    if not node.realtime:
        spin_events(node)
        return
    stop = threading.Event()
    thread = threading.Thread(target=spin_events, args=(node, stop), name="executor")
    thread.start()
    try:
        node.run_realtime(thread, node.context)
        if node.context.ok():
            node.flush_diagnostics()
    finally:
        stop.set()
        thread.join()


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``controller``."""
    return run_node(argv, NODE_NAME, DESCRIPTION, EPILOG, make_node, spin)


if __name__ == "__main__":
    raise SystemExit(main())
