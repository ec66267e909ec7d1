"""The ``joint_sim`` node: the simulated plant on the hilc node graph.

Topics and services are the protocol's (:mod:`hilc_ros.protocol`, docs/PROTOCOL.md), all
names relative to the node's namespace:

* publishes ``joint_sim/motor_encoder`` and ``joint_sim/load_encoder`` (JointState,
  names ``<joint>/motor`` and ``<joint>/load``, whole encoder counts in rad, stamped with
  the sample's trial time ``k dt``; the motor sample's ``effort`` is the torque applied
  over the interval that ends at it [N m], as a drive reports its applied effort),
  ``joint_sim/ground_truth`` (SIMULATION ONLY: true angles and velocities),
  ``joint_sim/trial_done`` (UInt32, the number of samples published) and its status on
  ``/diagnostics``;
* subscribes ``controller/torque_command`` (Float64MultiArray, one torque per joint [N m];
  ``layout.dim[0].label == "sample=<k>"`` names the sample it answers);
* serves ``joint_sim/reset`` and ``joint_sim/start_trial`` (std_srvs/Trigger).

Strangers (docs/SECURITY.md): with a ``run_token`` (every run the orchestrator starts) it
acts only on commands whose label ends with ``run=<token>`` (others are counted as
``stranger_commands`` and never applied) and starts a trial only with a fresh trial permit
of its run (``orchestrator/trial_permit``), one trial per permit. A reset of a plant that
is at rest already (no sample integrated since the last reset) changes nothing: a
stranger's extra reset between trials cannot shift the noise sequence of the run.

It is a lifecycle node: it accepts a trial only while active.

Modes
-----
lockstep (default)
    ``start_trial`` publishes sample 0; each torque command labelled ``sample=<k>`` for the
    awaited k is integrated at once, in the subscription callback, and sample k+1 is
    published. Commands for any other sample are counted and ignored. After the torque of
    sample ``n_samples - 1`` the trial ends with ``trial_done``. ``lockstep_max_speed``
    (times real time, 0 = unlimited) holds sample k back until ``k dt / max_speed`` after
    the start. A motor sample unanswered for ``lockstep_resend`` seconds of wall time is
    published again (counted as ``resent_samples``): the controller's command can be lost
    when its writer has not matched this node's reader yet, which this node cannot see (it
    sees its own reader matched), and the controller answers a repeated sample with the
    command it sent. If no answer comes within ``lockstep_timeout`` the trial is aborted
    (``trial_done`` carries the number of samples published).

In both modes ``start_trial`` is refused until ``lockstep_subscribers`` readers of the
motor encoder (and one fewer of the load encoder) and a writer of the command are
matched: a sample 0 sent earlier would be lost to that reader (in lockstep the trial
would stall).
realtime
    A wall-clock 1 kHz loop (:class:`hilc_ros.framework.realtime.RealtimeLoop`) runs each
    trial in the main thread, outside any callback: it publishes sample k at
    ``t_start + k dt``, sleeps to the absolute deadline ``t_start + (k+1) dt``, takes the
    newest command that arrived (from a subscription of the executor-less companion node
    ``joint_sim_rt``), integrates with it and publishes sample k+1. A command that answers
    an earlier sample is late, none since the previous deadline is missing; either way
    the plant applies the newest torque it has (holds the last one), and the next motor
    sample reports what it applied. Between trials, and for a moment every 100 samples,
    the executor serves the services and timers. ``realtime.*``: SCHED_FIFO priority, CPU
    affinity, memory locking (the whole process), no garbage collection during a trial.

Speed: the lockstep handshake runs in the subscription callback of the EventsExecutor, and
the hot-loop messages are built and parsed in serialized form (:mod:`hilc_ros.protocol.cdr`,
checked against rclpy at start-up, with a fallback to ordinary messages).

In both modes an invalid command (NaN, inf, wrong length) is logged (throttled), counted,
and replaced by the last valid torque or zero (``invalid_torque_policy``); bytes that do
not parse as a Float64MultiArray are counted as invalid and dropped. A trial started
without a reset continues from the current state.
"""

from __future__ import annotations

import array
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hilc_ros.framework import ERROR, OK, STOP, WARN, Counters, HilcNode, NodeSpec, Status, spin
from hilc_ros.framework import main as run_node
from hilc_ros.framework.realtime import RealtimeLoop, hot_path_node
from hilc_ros.protocol import cdr, labels, names
from hilc_ros.protocol.qos import reader_profile, topic_profile
from hilc_ros.protocol.stamps import dt_ns
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import Executor
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String, UInt32
from std_srvs.srv import Trigger

from .params import NODE_NAME, SimParams
from .plant import JointSimulator, Reading

_LOG_THROTTLE_S = 1.0
#: Real-time trial: the executor serves the node's services and timers every this many
#: samples, right after a sample is published (where the slack before the deadline is).
SERVE_EVERY = 100
#: Publishers without the default QoS-event handlers: each handler is a waitable the
#: executor visits on every iteration, and the protocol's RELIABLE VOLATILE publishers are
#: compatible with every subscriber QoS but TRANSIENT_LOCAL.
_NO_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)

SPEC = NodeSpec(
    name=NODE_NAME,
    config=SimParams,
    summary=(
        "Simulated elastic joint(s) of the hilc test bed (eqs. 34-40 of Chen and Tomizuka): "
        "LuGre friction, harmonic-drive transmission error, motor and load disturbances, "
        "quantized motor and load encoders. Lockstep: each sample waits for the torque "
        "labelled with it; realtime: a 1 kHz wall-clock loop."
    ),
    examples=("ros2 run joint_sim joint_sim --ros-args --params-file config/hilc.yaml",),
    hot_path=True,
)


@dataclass
class TrialCounters(Counters):
    """What happened to the commands of one trial (published on /diagnostics)."""

    samples: int = 0
    commands: int = 0
    invalid_commands: int = 0
    ignored_commands: int = 0
    stranger_commands: int = 0
    late_commands: int = 0
    missing_commands: int = 0
    resent_samples: int = 0
    overruns: int = 0
    max_lateness_s: float = 0.0

    def summary(self) -> str:
        """One line: every counter."""
        return ", ".join(f"{k}={v}" for k, v in self.values().items())


class JointSimNode(HilcNode):
    """The simulated plant as a ROS 2 node (see the module docstring).

    Raises
    ------
    ConfigError
        From the constructor, if a parameter is invalid or unknown (the message names the
        parameter, what was expected and what was given).
    """

    SPEC = SPEC

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.sim: SimParams = self.config
        self.plant = JointSimulator(self.common, self.sim)
        self.n_joints = self.common.n_joints
        self.n_samples = self.common.n_samples
        self.dt = self.common.dt
        self._dt_ns = dt_ns(self.dt)
        self.realtime = self.sim.mode == "realtime"
        self.stats = TrialCounters()
        self._running = False
        self._start_pending = False  # realtime: start_trial accepted, the loop not begun
        self._aborted = False
        self._k = 0  # samples integrated in the running trial
        self._awaited = 0  # lockstep: the sample whose answer is awaited
        self._last_publish = time.monotonic()  # the awaited sample, published last
        self._awaited_since = time.monotonic()  # the awaited sample, published first
        self._reading: Reading | None = None  # the last sample published
        self._hold = [0.0] * self.n_joints  # last valid torque
        self._applied = [0.0] * self.n_joints  # torque over the interval just integrated
        self._zero = [0.0] * self.n_joints
        self._trial_start = time.monotonic()
        speed = self.sim.lockstep_max_speed
        self._min_period = self.dt / speed if speed > 0.0 else 0.0
        joints = self.common.joint_names
        self._motor_msg = JointState(name=names.side_names(joints, names.MOTOR_SIDE))
        self._load_msg = JointState(name=names.side_names(joints, names.LOAD_SIDE))
        self._truth_msg = JointState(name=names.truth_names(joints))
        self._templates: tuple[cdr.JointStateTemplate, ...] | None = None
        self._hot: Any = None  # realtime: the executor-less node of the command subscription
        self.loop: RealtimeLoop | None = None
        self._executor: Executor | None = None
        #: The trial of the latest permit of this run, and of the permit a trial last used.
        self._permit: int | None = None
        self._permit_used: int | None = None
        #: Reset and no sample integrated since: a further reset would change nothing
        #: but the noise sequence (the reading at rest draws encoder noise).
        self._at_rest = False
        self.diagnostics.add("commands", self._status)

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        per_sample = topic_profile(names.MOTOR_ENCODER, self.n_samples)
        self._pub_motor = self.create_publisher(
            JointState, names.MOTOR_ENCODER, per_sample, event_callbacks=_NO_EVENTS
        )
        self._pub_load = self.create_publisher(
            JointState, names.LOAD_ENCODER, per_sample, event_callbacks=_NO_EVENTS
        )
        self._pub_truth = self.create_publisher(
            JointState, names.GROUND_TRUTH, per_sample, event_callbacks=_NO_EVENTS
        )
        self._pub_done = self.create_publisher(
            UInt32, names.TRIAL_DONE, topic_profile(names.TRIAL_DONE), event_callbacks=_NO_EVENTS
        )
        if cdr.usable(self.log.warning):
            self._templates = (
                cdr.JointStateTemplate(self._motor_msg.name, efforts=True),
                cdr.JointStateTemplate(self._load_msg.name),
                cdr.JointStateTemplate(self._truth_msg.name, velocities=True),
            )
        commands = topic_profile(names.TORQUE_COMMAND, self.n_samples)
        if self.realtime:
            # The loop takes the commands itself: on a node no executor spins.
            self._hot = hot_path_node(self)
            self._torque_sub = self._hot.create_subscription(
                Float64MultiArray,
                self.resolve_topic_name(names.TORQUE_COMMAND),
                lambda _msg: None,
                commands,
                raw=True,
            )
            self.loop = RealtimeLoop(self.sim.realtime, self._dt_ns, self.n_samples + 1)
            self.log.info(f"real-time hardening: {self.loop.harden(self.log.warning)}")
        elif self._templates is not None:
            self._torque_sub = self.create_subscription(
                Float64MultiArray, names.TORQUE_COMMAND, self._on_torque_raw, commands, raw=True
            )
        else:
            self._torque_sub = self.create_subscription(
                Float64MultiArray, names.TORQUE_COMMAND, self._on_torque, commands
            )
        self.create_subscription(
            String, names.TRIAL_PERMIT, self._on_permit, reader_profile(names.TRIAL_PERMIT)
        )
        self.create_service(Trigger, names.RESET, self._on_reset)
        self.create_service(Trigger, names.START_TRIAL, self._on_start)
        if not self.realtime:
            self.create_timer(0.1, self._on_watchdog)
        self.log.info(
            f"configured: {self.sim.mode}, {self.n_joints} joint(s) "
            f"{list(self.common.joint_names)}, {self.n_samples} samples per trial at "
            f"dt = {self.dt:g} s, {self.sim.substeps} substeps"
        )

    def deactivate(self) -> None:
        self._start_pending = False
        if self._running:
            self._end_trial(self._k + (0 if self.realtime else 1), "stopped (deactivated)")

    def run(self, executor: Executor) -> None:
        """Spin the executor; in real-time mode a started trial runs here, between spins."""
        self._executor = executor
        spin(self, executor, STOP, after=self._run_pending_trial if self.realtime else None)

    # ------------------------------------------------------------------ publishing
    def _publish_sample(self, reading: Reading, motor_only: bool = False) -> None:
        """Publish sample k: the motor encoder first (the controller's round trip starts
        there), then the load encoder and the ground truth, all stamped k dt. The motor
        sample reports the torque applied over the interval that ends at it.
        ``motor_only``: the motor sample again (lockstep resend), bit for bit the same."""
        ns = self.plant.sample_index * self._dt_ns
        now = time.monotonic()
        if not motor_only:
            self._awaited_since = now
        self._last_publish = now
        self._reading = reading
        if self._templates is not None:
            motor_t, load_t, truth_t = self._templates
            self._pub_motor.publish(motor_t.render(ns, reading.motor.tolist(), (), self._applied))
            if motor_only:
                return
            self._pub_load.publish(load_t.render(ns, reading.load.tolist()))
            self._pub_truth.publish(truth_t.render(ns, *self._truth_arrays(reading)))
        else:
            sec, nanosec = divmod(ns, 1_000_000_000)
            for msg, values, pub in (
                (self._motor_msg, reading.motor, self._pub_motor),
                (self._load_msg, reading.load, self._pub_load),
            ):
                msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
                msg.position = array.array("d", values.tolist())
                if msg is self._motor_msg:
                    msg.effort = array.array("d", self._applied)
                pub.publish(msg)
                if motor_only:
                    return
            g = self._truth_msg
            g.header.stamp.sec, g.header.stamp.nanosec = sec, nanosec
            pos, vel = self._truth_arrays(reading)
            g.position = array.array("d", pos)
            g.velocity = array.array("d", vel)
            self._pub_truth.publish(g)

    def _truth_arrays(self, reading: Reading) -> tuple[list[float], list[float]]:
        """Ground-truth positions and velocities, ``<joint>/motor``, ``<joint>/load`` pairs."""
        pos = [0.0] * (2 * self.n_joints)
        vel = [0.0] * (2 * self.n_joints)
        pos[0::2], pos[1::2] = reading.true_motor.tolist(), reading.true_load.tolist()
        vel[0::2] = reading.true_motor_velocity.tolist()
        vel[1::2] = reading.true_load_velocity.tolist()
        return pos, vel

    def _step(self, torque: list[float]) -> Reading:
        """Integrate one sample interval with ``torque`` (which the next sample reports)."""
        self._applied = torque
        self._at_rest = False
        reading = self.plant.step(torque)
        self._k += 1
        self.stats.samples = self._k
        return reading

    def _end_trial(self, published: int, reason: str) -> None:
        self._running = False
        self.diagnostics.publish()  # the final counters first, then the end
        self._pub_done.publish(UInt32(data=published))
        self.log.info(f"trial {reason}: {self.stats.summary()}")

    # ------------------------------------------------------------------ commands
    def _valid_torque(self, values: list[float] | None, problem: str = "") -> list[float] | None:
        """The command's torques, or None (counted, logged) if invalid."""
        if values is not None and not problem:
            if len(values) != self.n_joints:
                problem = f"expected {self.n_joints} torque(s), one per joint, got {len(values)}"
            else:
                for j, v in enumerate(values):
                    if not math.isfinite(v):
                        problem = f"torque[{j}]: expected a finite number [N m], got {v!r}"
                        break
            if not problem:
                return values
        self.stats.invalid_commands += 1
        policy = self.sim.invalid_torque_policy
        self.log.error(
            f"invalid {names.TORQUE_COMMAND} ({problem}); "
            f"{'holding the last valid torque' if policy == 'hold' else 'applying zero'} "
            f"({self.stats.invalid_commands} invalid so far)",
            throttle_duration_sec=_LOG_THROTTLE_S,
        )
        return None

    def _fallback(self) -> list[float]:
        return self._hold if self.sim.invalid_torque_policy == "hold" else self._zero

    def _on_torque(self, msg: Float64MultiArray) -> None:
        dims = msg.layout.dim
        data = msg.data
        values = data.tolist() if isinstance(data, array.array) else list(data)
        self._on_command(dims[0].label if dims else "", values)

    def _on_torque_raw(self, data: bytes) -> None:
        try:
            label, values = cdr.parse_float64_multiarray(data)
        except ValueError as exc:  # cannot tell which sample it answers: count and drop
            self._valid_torque(None, str(exc))
            return
        self._on_command(label, values)

    def _on_command(self, label: str, values: list[float]) -> None:
        """Lockstep: integrate the awaited sample with its torque, publish the next."""
        if not self.token.accepts(label):
            self.stats.stranger_commands += 1
            return
        if not self._running or labels.value(label, labels.SAMPLE) != self._awaited:
            self.stats.ignored_commands += 1
            return
        self.stats.commands += 1
        torque = self._valid_torque(values)
        if torque is None:
            torque = self._fallback()
        else:
            self._hold = torque
        reading = self._step(torque)
        if self._k >= self.n_samples:
            self._end_trial(self._k, "done")
            return
        self._awaited = self.plant.sample_index
        if self._min_period > 0.0:  # lockstep_max_speed: hold sample k back until its time
            delay = self._trial_start + self._k * self._min_period - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)
        self._publish_sample(reading)

    # ------------------------------------------------------------------ services
    def _on_permit(self, msg: String) -> None:
        trial = self.token.permitted(msg.data)
        if trial is None:
            self.log.warning(
                f"ignored a {names.TRIAL_PERMIT} that is not this run's: {msg.data[:80]!r}",
                throttle_duration_sec=_LOG_THROTTLE_S,
            )
            return
        self._permit = trial

    def _permit_refusal(self) -> str | None:
        """Why ``start_trial`` has no permit now (None: it has one, or the graph is open)."""
        if self.token.open:
            return None
        if self._permit is None:
            return f"refused: no {names.TRIAL_PERMIT} of this run has arrived"
        if self._permit == self._permit_used:
            return (
                f"refused: the permit of trial {self._permit} was used; its orchestrator "
                "permits each trial once"
            )
        return None

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._running or self._start_pending:
            response.success = False
            response.message = "refused: a trial is running"
            return response
        if self._at_rest:
            response.success = True
            response.message = "plant at rest, t = 0 (already)"
            return response
        self.plant.reset()
        self._at_rest = True
        self._hold = [0.0] * self.n_joints
        self._applied = [0.0] * self.n_joints
        response.success = True
        response.message = "plant at rest, t = 0"
        return response

    def _on_start(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self._active:
            response.success = False
            response.message = "refused: joint_sim is not active"
            return response
        if self._running or self._start_pending:
            response.success = False
            response.message = "refused: a trial is running"
            if (
                not self.token.open
                and self._permit is not None
                and self._permit == self._permit_used
            ):
                # The permitted trial runs already (the call was repeated, or a stranger
                # started it first): the caller's trial is the one that runs.
                response.success = True
                response.message = f"trial {self._permit} is running"
            return response
        refusal = self._permit_refusal()
        if refusal is not None:
            response.success = False
            response.message = refusal
            return response
        wanted = self.sim.lockstep_subscribers
        motor = self._pub_motor.get_subscription_count()
        load = self._pub_load.get_subscription_count()
        commands = self._torque_sub.get_publisher_count()
        if not (motor >= wanted and load >= wanted - 1 and commands):
            # sample 0 is VOLATILE: published before a reader is matched by this writer
            # (the graph shows endpoints earlier), it is lost to that reader; the
            # controller's loss stalls a lockstep trial, a recorder's leaves a hole. The
            # caller retries.
            response.success = False
            response.message = (
                f"refused: readers not matched yet (subscribers of {names.MOTOR_ENCODER}: "
                f"{motor} of {wanted}, of {names.LOAD_ENCODER}: {load} of {wanted - 1}; "
                f"publishers of {names.TORQUE_COMMAND}: {commands})"
            )
            return response
        self.stats.reset()
        self._permit_used = self._permit
        self._aborted = False
        self._k = 0
        self._awaited = self.plant.sample_index
        self._trial_start = time.monotonic()
        if self.realtime:
            self._start_pending = True  # the loop starts once this reply is sent
        else:
            self._running = True
            self._publish_sample(self.plant.reading)
        response.success = True
        response.message = f"trial of {self.n_samples} samples started ({self.sim.mode})"
        return response

    # ------------------------------------------------------------------ lockstep watchdog
    def _on_watchdog(self) -> None:
        if not self._running:
            return
        timeout = self.sim.lockstep_timeout
        now = time.monotonic()
        resend = self.sim.lockstep_resend
        if timeout <= 0.0 or now - self._awaited_since <= timeout:
            if resend > 0.0 and now - self._last_publish > resend and self._reading is not None:
                self.stats.resent_samples += 1
                self._publish_sample(self._reading, motor_only=True)
                self.log.warning(
                    f"no {names.TORQUE_COMMAND} answering sample {self._awaited} within "
                    f"{resend:g} s: published it again ({self.stats.resent_samples} resent "
                    "this trial)",
                    throttle_duration_sec=_LOG_THROTTLE_S,
                )
            return
        self.stats.missing_commands += 1
        self._aborted = True
        self.log.error(
            f"no {names.TORQUE_COMMAND} answering sample {self._awaited} within {timeout:g} s: "
            "aborting the trial"
        )
        self._end_trial(self._k + 1, "aborted")

    # ------------------------------------------------------------------ realtime trial
    def _run_pending_trial(self) -> None:
        if self._start_pending:
            self._start_pending = False
            self._running = True
            self._realtime_trial()

    def _newest_command(self, k: int) -> list[float] | None:
        """Take every command that arrived; the newest valid one answering sample <= k.

        Counts commands, late ones (the newest answers an earlier sample), ignored ones
        (they answer no sample, or a later one) and invalid ones.
        """
        take = self._torque_sub.handle.take_message
        newest: list[float] | None = None
        newest_k = -1
        while True:
            got = take(Float64MultiArray, True)
            if got is None:
                break
            try:
                label, values = cdr.parse_float64_multiarray(got[0])
            except ValueError as exc:
                self._valid_torque(None, str(exc))
                continue
            if not self.token.accepts(label):
                self.stats.stranger_commands += 1
                continue
            answers = labels.value(label, labels.SAMPLE)
            if answers is None or answers > k:
                self.stats.ignored_commands += 1
                continue
            self.stats.commands += 1
            torque = self._valid_torque(values)
            if torque is None:
                torque = list(self._fallback())
            else:
                self._hold = torque
            if answers >= newest_k:
                newest, newest_k = torque, answers
        if newest is not None and newest_k < k:
            self.stats.late_commands += 1
        return newest

    def _realtime_trial(self) -> None:
        """One trial on the wall clock: sample k at t0 + k dt, integrated at t0 + (k+1) dt.

        The schedule is absolute: a late wake-up (an overrun, counted) is caught up by
        the following deadlines, so the trial lasts ``n_samples dt`` as a plant's would.
        """
        loop = self.loop
        assert loop is not None
        period = self._dt_ns
        ticks = loop.ticks
        executor = self._executor
        self._newest_command(-1)  # what came between trials answers no sample of this one
        with loop.trial():
            t0 = time.monotonic_ns()
            self._publish_sample(self.plant.reading)
            for k in range(self.n_samples):
                deadline = t0 + (k + 1) * period
                loop.sleep_until(deadline)
                now = time.monotonic_ns()
                ticks.record(now, deadline)
                if now - deadline > period:
                    self.stats.overruns += 1
                if not self._running or self.stopping:
                    break
                torque = self._newest_command(k)
                if torque is None:
                    self.stats.missing_commands += 1
                    torque = self._applied  # the plant holds the torque it applies
                reading = self._step(torque)
                if self._k < self.n_samples:
                    self._publish_sample(reading)
                    if executor is not None and self._k % SERVE_EVERY == 0:
                        loop.serve(executor)
        self.stats.max_lateness_s = float(ticks.summary().get("late_max_ms", 0.0)) * 1e-3
        if self._running:
            self._end_trial(self._k, "done")

    def close(self) -> None:
        """Release the companion node of the real-time loop."""
        if self._hot is not None:
            self._hot.destroy_node()
            self._hot = None

    def _status(self) -> Status:
        s = self.stats
        values: dict[str, str] = s.values()
        values["mode"] = self.sim.mode
        values["running"] = str(self._running).lower()
        if self.loop is not None and self.loop.report is not None:
            values["realtime"] = str(self.loop.report)
        problems = s.total(
            "invalid_commands", "late_commands", "missing_commands", "overruns", "stranger_commands"
        )
        what = "trial running" if self._running else ("idle" if self._active else "inactive")
        if self._aborted:
            return Status(ERROR, "the last trial was aborted: no command answered in time", values)
        if problems:
            return Status(WARN, f"{what}, {problems} command problem(s)", values)
        return Status(OK, what, values)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``joint_sim``: returns the exit code (2 on an invalid configuration)."""
    return run_node(JointSimNode, argv)


__all__ = ["SPEC", "JointSimNode", "main"]
