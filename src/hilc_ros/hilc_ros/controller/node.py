"""The ``controller`` node: the motor-side feedback controller C of Fig. 1 on the node graph.

A thin adapter around the :class:`hilc_core.controller.Controller` that ``feedback``
describes (:func:`hilc_core.controller.make_controller`: the paper's cascade or any
discrete LTI C): for every motor encoder sample k it commands
``u_k = limit(C(qmd_bar[k] - q_m[k]) + tau_ff[k])`` with the arrays of the trial in use,
exactly as :func:`hilc_core.runner.run_trial` does offline.

It subscribes to ``joint_sim/motor_encoder`` and ``learner/next_trial`` only: the load
encoder is for the learner, never for real-time feedback. Arrays never change mid-trial:
a new ``learner/next_trial`` is held pending (and announced on ``controller/armed_trial``)
and becomes active at the next trial start (sample 0), which also resets C's state.
Without active arrays for the running trial (or past their end) the command is zero.

Modes (``mode``):

lockstep
    Each encoder sample is answered in its subscription callback with the torque for the
    same stamp, labeled ``sample=<k>``; the simulator waits for it before integrating.
    The same sample again (same stamp, same positions, no arrays pending: the simulator
    resends a sample whose answer it has not received) gets the command already sent,
    and C does not step twice (counted as ``repeated_samples``).
realtime
    One thread, no executor on the hot path: the loop blocks in ``rcl_wait`` on the
    encoder subscription (of the executor-less companion node ``controller_rt``; see
    :class:`hilc_ros.framework.realtime.SampleWaiter`), takes the newest sample, answers
    it at once with the same law and label, and records the tick. Samples it never saw
    because a newer one had arrived are counted (``samples_skipped``). When no sample
    comes for :data:`IDLE_POLL_S`, and every :data:`SERVE_EVERY` samples right after a
    command, the executor serves arrays, services and timers. ``realtime.*``: SCHED_FIFO
    priority, CPU affinity, memory locking (the whole process), no garbage collection
    during a trial (sample 0 to the last sample).

It is a lifecycle node: inactive, it answers no sample; deactivating it commands zero
torque once (label ``joint``, never taken for an answer), as a deactivated ros2_control
effort controller would. The per-sample topics are taken and published in serialized
form (:mod:`hilc_ros.protocol.cdr`, checked against rclpy at start, ordinary messages
otherwise): rclpy's conversion of a message costs more than the control law. A watchdog
commands zero torque once when no encoder sample has arrived for ``watchdog_timeout``.

Strangers (docs/SECURITY.md): with a ``run_token`` it takes arrays only from its run's
learner (their label ends with ``run=<token>``; others are counted as rejected and never
held) and signs every command with the token, which joint_sim and the recorder check.
"""

from __future__ import annotations

import contextlib
import gc
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from hilc_core.config import ConfigError
from hilc_core.controller import Controller, make_controller
from hilc_core.ilc import Feedforward
from hilc_core.trajectory import trial_reference
from hilc_core.types import FloatArray
from rclpy.duration import Duration
from rclpy.executors import Executor
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String, UInt32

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
from ..framework.realtime import RealtimeLoop, SampleWaiter, gc_paused, hot_path_node
from ..protocol import MessageError, cdr, names, sample_of_ns, unpack_feedforward, window
from ..protocol.messages import command_label_of, set_torque, torque_message
from ..protocol.qos import reader_profile, topic_profile
from ..protocol.stamps import dt_ns
from .config import ControllerParams
from .drive import DriveLink

#: Throttle of the error logs of bad encoder messages [s] (each is still counted).
LOG_THROTTLE = 1.0
#: A decoded encoder sample: (stamp [ns], joint names, positions [rad]).
Decoded = tuple[int, list[str], Sequence[float]]
#: Real-time loop: the longest wait for a sample before the executor is served and the
#: watchdog checked [s] (a sample wakes the loop at once whatever this is).
IDLE_POLL_S = 0.01
#: Real-time loop: the executor is also served every this many answered samples.
SERVE_EVERY = 250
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
    repeated_samples: int = 0
    trials_aborted: int = 0
    stops: int = 0
    # the real-time loop's
    ticks: int = 0
    overruns: int = 0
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
        # the cascade of the paper or any LTI C (feedback.form), the object run offline too
        self.controller: Controller = make_controller(c.feedback, c.dt, c.n_joints)
        self._limit = self.controller.limit
        self._limited_warned = False

        # Arrays: the active ones as (n_samples, n_joints) rows so that sample k is one
        # contiguous row (same values as column k of the learner's arrays).
        self._active_ff: Feedforward | None = None
        self._reference = np.zeros((0, self.n_joints))
        self._feedforward = np.zeros((0, self.n_joints))
        self._pending: Feedforward | None = None
        self._active_used = False
        self._last_k: int | None = None
        # lockstep: the last sample's positions and command, for a repeated sample
        self._last_position: Sequence[float] = ()
        self._last_command: FloatArray = np.zeros(self.n_joints)
        self._error = np.zeros(self.n_joints)
        self._zero = np.zeros(self.n_joints)
        # the sample's buffers: the hot path allocates no array
        self._total = np.zeros(self.n_joints)
        self._command_out = np.zeros(self.n_joints)
        self._neg_limit = -self._limit
        self._clipped = np.zeros(self.n_joints, dtype=bool)

        # Each counter is written by one thread only (lockstep: the executor; realtime: the
        # callbacks write the input counters, the loop the output ones).
        self.counters = ControllerCounters()
        self._watchdog_in_trial = False

        self._last_sample_time = time.monotonic()
        self._watchdog_armed = False
        self._invalid_log: dict[str, tuple[float, int]] = {}

        # Real-time loop state, sized up front (the tick-time record never grows).
        self.loop: RealtimeLoop | None = None
        self._waiter: SampleWaiter | None = None
        self._hot: Any = None
        self._on_encoder: Callable[[Any], None] | None = None
        self.rt_finished = False
        self._stats: dict[str, str] = {}
        self._torque_pub: Any = None
        self._armed_pub: Any = None
        self._window_pub: Any = None
        self.serialized = False
        #: The link to a robot's drive (``interface: drive``), else None.
        self.drive: DriveLink | None = None
        # safety (every mode): the bounds, the stop, a trial aborted and holding
        safety = self.params.safety
        self._bound_m = safety.max_motor_error if safety.max_motor_error > 0 else math.inf
        self._bound_l = safety.max_load_error if safety.max_load_error > 0 else math.inf
        self._q_ld = trial_reference(c) if self._bound_l < math.inf else np.zeros((c.n_joints, 0))
        self._stop_requested = False
        self._aborted = False
        self._hold = np.zeros(self.n_joints)
        self._load_k = -1
        self._load = np.zeros(self.n_joints)
        self._load_sub_rt: Any = None
        self._stop_sub_rt: Any = None
        self.diagnostics.add("feedback controller", self._status)

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        c = self.common
        self._command = torque_message(self.n_joints)
        self.create_subscription(
            Float64MultiArray,
            names.NEXT_TRIAL,
            self._on_next_trial,
            reader_profile(names.NEXT_TRIAL),
        )
        self._armed_pub = self.create_publisher(
            UInt32, names.ARMED_TRIAL, topic_profile(names.ARMED_TRIAL)
        )
        self.serialized = cdr.usable(self.log.warning)
        if c.interface == "drive":
            self._configure_drive()
            return
        self._torque_pub = self.create_publisher(
            Float64MultiArray,
            names.TORQUE_COMMAND,
            topic_profile(names.TORQUE_COMMAND, c.n_samples),
        )
        self._window_pub = self.create_publisher(
            String, names.TRIAL_WINDOW, topic_profile(names.TRIAL_WINDOW)
        )
        decode = cdr.parse_joint_state_named if self.serialized else decode_joint_state
        on_encoder = self._encoder_callback(decode, self._answer)
        encoder_qos = topic_profile(names.MOTOR_ENCODER, c.n_samples)
        if self.realtime:
            # The loop waits on the encoder itself: on a node no executor spins.
            self._hot = hot_path_node(self)
            sub = self._hot.create_subscription(
                JointState,
                self.resolve_topic_name(names.MOTOR_ENCODER),
                lambda _msg: None,
                encoder_qos,
                raw=self.serialized,
            )
            self._waiter = SampleWaiter(sub, self.context)
            self._on_encoder = on_encoder
            # the stop and the load bound act within a sample: taken by the loop itself
            self._stop_sub_rt = self._hot.create_subscription(
                String,
                self.resolve_topic_name(names.STOP),
                lambda _msg: None,
                topic_profile(names.STOP),
                raw=True,
            )
            if self._bound_l < math.inf:
                self._load_sub_rt = self._hot.create_subscription(
                    JointState,
                    self.resolve_topic_name(names.LOAD_ENCODER),
                    lambda _msg: None,
                    encoder_qos,
                    raw=True,
                )
            duration = self.params.realtime_duration
            size = math.ceil(duration / c.dt) + 16 if duration > 0 else TICK_RING
            self.loop = RealtimeLoop(self.params.realtime, self.period_ns, size, ring=True)
        else:
            self.create_subscription(
                JointState, names.MOTOR_ENCODER, on_encoder, encoder_qos, raw=self.serialized
            )
            self.create_subscription(String, names.STOP, self._on_stop, topic_profile(names.STOP))
            if self._bound_l < math.inf:
                self.create_subscription(
                    JointState, names.LOAD_ENCODER, self._on_load, encoder_qos, raw=True
                )
            # The lockstep watchdog runs in the executor; a quarter of the timeout keeps
            # the detection delay within 1.25 timeouts at negligible cost.
            self.create_timer(max(self.params.watchdog_timeout / 4.0, 1e-3), self._watchdog)
        self.log.info(
            f"controller configured: mode {self.params.mode}, {self.n_joints} joint(s), "
            f"{self.n_samples} samples per trial, dt = {c.dt} s, torque limit "
            f"{self._limit.tolist()} N m, watchdog {self.params.watchdog_timeout} s"
        )

    def _configure_drive(self) -> None:
        """``interface: drive``: the drive's stream, its commands, the trials made here."""
        if not self.realtime:
            raise ConfigError(
                f"{names.CONTROLLER}.mode: expected realtime with interface drive (a drive "
                "is real time by nature: the controller steps on its samples), got lockstep"
            )
        if not self.serialized:
            raise ConfigError(
                "interface drive: the serialized fast path disagrees with rclpy here, and "
                "the drive loop has no other"
            )
        self.drive = DriveLink(self)
        self.log.info(
            f"controller configured: interface drive, {self.n_joints} joint(s), "
            f"{self.n_samples} samples per trial, dt = {self.common.dt} s, torque limit "
            f"{self._limit.tolist()} N m, watchdog {self.common.drive.watchdog_timeout} s, "
            f"safety {self.params.safety}"
        )

    def deactivate(self) -> None:
        # Leave the plant with zero torque, as a deactivated effort controller would.
        if self.drive is not None:
            if self.drive.sequencer.engaged:
                self.drive._publish_command(self._zero, None)
            return
        self._publish_torque(self._zero, None)

    # ------------------------------------------------------------------ inputs
    def _on_next_trial(self, msg: Any) -> None:
        """Validate a trial's arrays and hold them pending until the next trial start."""
        try:
            ff = unpack_feedforward(msg, self.n_joints, self.n_samples, self.token)
        except MessageError as exc:
            self.counters.rejected_next_trial += 1
            kept = "none" if self._active_ff is None else f"trial {self._active_ff.trial_id}"
            self.log.error(f"rejected {names.NEXT_TRIAL}: {exc}; keeping the last valid ({kept})")
            self.diagnostics.publish()
            return
        self._pending = ff
        self._armed_pub.publish(UInt32(data=ff.trial_id))
        self.log.info(f"trial {ff.trial_id} arrays received; active from the next sample 0")
        self.diagnostics.publish()

    def _on_stop(self, msg: Any) -> None:
        """``controller/stop``: a signed stop ends the running trial at the next sample."""
        if self.token.accepts(str(msg.data)):
            self._stop_requested = True

    def _on_load(self, raw: bytes) -> None:
        """The latest load sample, for the load-error bound (never fed back)."""
        try:
            ns, position = cdr.parse_joint_state(raw)
            k = sample_of_ns(ns, self.period_ns)
        except (ValueError, MessageError):
            return
        if len(position) == self.n_joints and k >= self._load_k:
            self._load_k = k
            self._load[:] = position

    def _poll_realtime_inputs(self) -> None:
        """Real time: take the stop and the load samples that came (no executor)."""
        sub = self._stop_sub_rt
        if sub is not None:
            got = sub.handle.take_message(String, True)
            while got is not None:
                with contextlib.suppress(MessageError):
                    if self.token.accepts(str(cdr.deserialize(got[0], String).data)):
                        self._stop_requested = True
                got = sub.handle.take_message(String, True)
        sub = self._load_sub_rt
        if sub is not None:
            got = sub.handle.take_message(JointState, True)
            while got is not None:
                self._on_load(got[0])
                got = sub.handle.take_message(JointState, True)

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
        if self.counters.torque_limited and not self._limited_warned:
            # once, between trials: the hot path only counts
            self._limited_warned = True
            self.log.warning(
                f"the torque limit {self._limit.tolist()} N m clipped commands in "
                f"{self.counters.torque_limited} sample(s) so far (counted in diagnostics as "
                "torque_limited); the learner learns from the applied torque"
            )
        self.controller.reset()
        self.counters.trials_started += 1
        self._watchdog_in_trial = False
        self._aborted = False
        self._stop_requested = False

    def compute(self, k: int, position: Sequence[float] | FloatArray) -> FloatArray:
        """The torque command of one sample: ``limit(C(qmd_bar[k] - q_m) + tau_ff[k])``.

        A trial starts at sample 0 and at a sample index below the previous one; in
        real-time mode, where the loop answers the newest sample and may never see sample
        0, also at the first sample ever and at the first sample after a trial's last.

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
        last = self._last_k
        lost_start = self.realtime and (last is None or last >= self.n_samples - 1)
        if k == 0 or lost_start or (last is not None and k < last):
            self._start_trial(k)
        self._last_k = k
        if self._active_ff is None or k >= self.n_samples:
            self.counters.zero_no_arrays += 1
            return self._zero
        self._active_used = True
        if self._aborted:  # the rest of an aborted trial: hold where it was ended
            return self._hold_law(position)
        np.subtract(self._reference[k], position, out=self._error)
        if (
            self._stop_requested
            or np.max(np.abs(self._error)) > self._bound_m
            or (self._bound_l < math.inf and self._load_violated(k))
        ):
            return self._abort(k, position)
        total = np.add(self.controller.step(self._error), self._feedforward[k], out=self._total)
        u = np.clip(total, self._neg_limit, self._limit, out=self._command_out)
        if np.not_equal(u, total, out=self._clipped).any():
            self.counters.torque_limited += 1
        return u

    def _load_violated(self, k: int) -> bool:
        """Whether the newest load sample (this one or the one before) is out of bounds."""
        j = self._load_k
        if j < 0 or j > k or j < k - 1 or j >= self._q_ld.shape[1]:
            return False
        return bool(np.max(np.abs(self._q_ld[:, j] - self._load)) > self._bound_l)

    def _abort(self, k: int, position: Sequence[float] | FloatArray) -> FloatArray:
        """End the running trial at sample k: hold its reference there, no feedforward.

        joint_sim goes on to the trial's end (it makes the trials); the recorder closes the
        bag as aborted on the event, and nothing is learned from it.
        """
        if self._stop_requested:
            reason, text = "stop", "a stop was requested"
            self.counters.stops += 1
        elif np.max(np.abs(self._error)) > self._bound_m:
            worst = float(np.max(np.abs(self._error)))
            reason = "motor_error"
            text = f"motor error {worst:.4g} rad > max_motor_error {self._bound_m:g} rad"
        else:
            worst = float(np.max(np.abs(self._q_ld[:, self._load_k] - self._load)))
            reason = "load_error"
            text = f"load error {worst:.4g} rad > max_load_error {self._bound_l:g} rad"
        self._stop_requested = False
        self._aborted = True
        self.counters.trials_aborted += 1
        self._hold[:] = self._reference[k]
        ff = self._active_ff
        if ff is not None and self._window_pub is not None:
            event = window.WindowEvent(
                ff.trial_id, window.ABORT, k * self.period_ns, k, reason, text
            )
            self._window_pub.publish(String(data=event.label(self.token)))
        return self._hold_law(position)

    def _hold_law(self, position: Sequence[float] | FloatArray) -> FloatArray:
        """C holding the reference where the trial was ended, no feedforward."""
        np.subtract(self._hold, position, out=self._error)
        u: FloatArray = np.clip(
            self.controller.step(self._error), self._neg_limit, self._limit, out=self._command_out
        )
        return u

    # ------------------------------------------------------------------ answering
    def _answer(self, k: int, position: Sequence[float]) -> None:
        """Answer sample k with the torque for the same stamp (no logging: hot path)."""
        self._last_sample_time = time.monotonic()
        self._watchdog_armed = True
        if k == self._last_k and not self.realtime and self._repeats(position):
            self.counters.repeated_samples += 1
            self._publish_torque(self._last_command, k)
            return
        u = self.compute(k, position)
        self._last_position, self._last_command = position, u
        self._publish_torque(u, k)
        self.counters.answered += 1

    def _repeats(self, position: Sequence[float]) -> bool:
        """Whether sample ``_last_k`` with these positions is the last one again.

        A new trial of one sample would repeat sample 0 too: it has arrays pending.
        """
        return self._pending is None and np.array_equal(position, self._last_position)

    def _publish_torque(self, torque: FloatArray, sample: int | None) -> None:
        """Publish a command labelled with the answered encoder sample (None: plain) and
        the trial of the arrays that computed it."""
        if self._torque_pub is None:
            return
        ff = self._active_ff
        label = self.token.sign(command_label_of(sample, None if ff is None else ff.trial_id))
        if self.serialized:
            self._torque_pub.publish(cdr.serialize_float64_multiarray(label, torque.tolist()))
        else:
            set_torque(self._command, torque, label)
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
    def run(self, executor: Executor) -> None:
        """Lockstep: spin the executor. Realtime: the loop, serving the executor when idle.
        A drive: the loop on the drive's stream (:class:`.drive.DriveLink`)."""
        if not self.realtime:
            spin(self, executor, STOP)
            return
        executor.add_node(self)
        try:
            if self.drive is not None:
                self.drive.run(executor)
                if not self.stopping:
                    self.flush_diagnostics()
                return
            self.run_realtime(executor)
            if not self.stopping:
                self.flush_diagnostics()
        finally:
            executor.remove_node(self)

    def run_realtime(self, executor: Executor) -> None:
        """The real-time loop (in the calling thread) until the duration or shutdown.

        Each wake-up with a sample is a tick: the newest sample is answered at once.
        Garbage collection is off from a trial's sample 0 to its last sample (or until
        the watchdog trips). A gap of more than two periods between two ticks within a
        trial is an overrun.

        Parameters
        ----------
        executor
            The executor of this node, served between samples.
        """
        loop, waiter, on_encoder = self.loop, self._waiter, self._on_encoder
        if loop is None or waiter is None or on_encoder is None:
            raise RuntimeError("run_realtime: the node is not configured for real-time mode")
        duration = self.params.realtime_duration
        timeout = self.params.watchdog_timeout
        ticks = loop.ticks
        counters = self.counters
        last_k = self.n_samples - 1
        poll_ns = int(IDLE_POLL_S * 1e9)
        two_periods = 2 * self.period_ns
        trial = contextlib.ExitStack()
        in_trial = False
        gc.collect()  # the first trial starts with nothing to collect
        # after the start-up's work (see hilc_ros.controller.drive.DriveLink.run)
        self.log.info(f"real-time hardening: {loop.harden(self.log.warning)}")
        previous = 0
        start = time.monotonic_ns()
        stop_at = start + int(duration * 1e9) if duration > 0 else 2**63 - 1
        self.log.info(
            f"real-time loop: period {self.common.dt * 1e3:g} ms, "
            f"{'until shutdown' if duration <= 0 else f'for {duration:g} s'}"
        )
        while not self.stopping:
            now = time.monotonic_ns()
            if now >= stop_at:
                break
            if waiter.wait(min(poll_ns, stop_at - now)):
                data = waiter.take_newest()
                if data is None:
                    continue
                now = time.monotonic_ns()
                answered = counters.answered
                self._poll_realtime_inputs()
                on_encoder(data)  # decode, check, compute, publish: self._answer
                if counters.answered == answered:
                    continue  # invalid, or inactive: counted by the callback
                counters.samples_skipped = waiter.dropped
                k = self._last_k
                if k == 0 and self.params.realtime.gc_off and not in_trial:
                    # collected at the end of the last trial (or at start): not here
                    trial.enter_context(gc_paused(collect_before=False))
                    in_trial = True
                elif in_trial and previous and now - previous > two_periods:
                    counters.overruns += 1
                ticks.record(now, now)
                counters.ticks += 1
                previous = now
                if k is not None and k >= last_k:
                    trial.close()
                    in_trial = False
                if counters.answered % SERVE_EVERY == 0:
                    loop.serve(executor)
                continue
            # No sample within the poll: between trials, or the encoder is lost.
            silent = time.monotonic() - self._last_sample_time
            if self._watchdog_armed and silent > timeout:
                self._watchdog_armed = False
                self._trip_watchdog(silent)
                self._publish_torque(self._zero, None)
                trial.close()
                in_trial = False
            loop.serve(executor)
        trial.close()
        # Leave the plant with zero torque, as a deactivated effort controller would.
        self._publish_torque(self._zero, None)
        self.rt_finished = True
        self._stats = self.tick_statistics()
        self.log.info(
            "real-time loop done: "
            + ", ".join(f"{key} {value}" for key, value in self._stats.items())
        )
        self.diagnostics.publish()

    def tick_times(self) -> FloatArray:
        """The real-time loop's tick times so far, oldest first (``time.monotonic``, s).

        At most the last ``realtime_duration`` worth of ticks (:data:`TICK_RING` when the
        loop runs until shutdown). CLOCK_MONOTONIC: the times compare with other
        processes' ``time.monotonic`` and ``perf_counter`` readings on Linux.
        """
        if self.loop is None:
            return np.zeros(0)
        return self.loop.ticks.times_ns() * 1e-9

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
        if self.drive is not None:
            values.update(self.drive.values())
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

    def close(self) -> None:
        """Release the real-time loop's waiter and companion node."""
        if self.drive is not None:
            self.drive.close()
            self.drive = None
        if self._waiter is not None:
            self._waiter.close()
            self._waiter = None
        if self._hot is not None:
            self._hot.destroy_node()
            self._hot = None

    def flush_diagnostics(self, timeout: float = 2.0) -> None:
        """Publish the diagnostics and wait until they are acknowledged (before exiting)."""
        self.diagnostics.publish()
        self.diagnostics.wait_for_acknowledgement(Duration(seconds=timeout))


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``controller``."""
    return run_node(ControllerNode, argv)


__all__ = ["SPEC", "ControllerNode", "decode_joint_state", "main"]
