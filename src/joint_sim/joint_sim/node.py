"""The ``joint_sim`` node: the simulated plant on the hilc node graph.

Topics and services are the protocol's (:mod:`hilc_ros.protocol`, docs/PROTOCOL.md), all
names relative to the node's namespace:

* publishes ``joint_sim/motor_encoder`` and ``joint_sim/load_encoder`` (JointState,
  names ``<joint>/motor`` and ``<joint>/load``, whole encoder counts in rad, stamped with
  the sample's trial time ``k dt``), ``joint_sim/ground_truth`` (SIMULATION ONLY: true
  angles and velocities), ``joint_sim/trial_done`` (UInt32, the number of samples
  published) and its status on ``/diagnostics``;
* subscribes ``controller/torque_command`` (Float64MultiArray, one torque per joint [N m];
  ``layout.dim[0].label == "sample=<k>"`` names the sample it answers);
* serves ``joint_sim/reset`` and ``joint_sim/start_trial`` (std_srvs/Trigger).

It is a lifecycle node: it accepts a trial only while active.

Modes
-----
lockstep (default)
    ``start_trial`` publishes sample 0; each torque command labelled ``sample=<k>`` for the
    awaited k is integrated at once, in the subscription callback, and sample k+1 is
    published. Commands for any other sample are counted and ignored. After the torque of
    sample ``n_samples - 1`` the trial ends with ``trial_done``. ``lockstep_max_speed``
    (times real time, 0 = unlimited) holds sample k back until ``k dt / max_speed`` after
    the start. If no answer comes within ``lockstep_timeout`` seconds of wall time the
    trial is aborted (``trial_done`` carries the number of samples published).
    ``start_trial`` is refused until ``lockstep_subscribers`` readers of the motor encoder
    (and one fewer of the load encoder) and a writer of the command are matched: a sample
    0 sent earlier would be lost to that reader, and the trial would stall.
realtime
    A wall-clock 1 kHz loop in its own thread (the executor spins in the main thread)
    publishes sample k at ``t_start + k dt``, integrates it at ``t_start + (k+1) dt`` with
    the latest torque, and counts commands that are late (answer an earlier sample) or
    missing (none since the previous sample; the last torque is held), and loop overruns.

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
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hilc_ros.framework import ERROR, OK, WARN, Counters, HilcNode, NodeSpec, Status
from hilc_ros.framework import main as run_node
from hilc_ros.protocol import cdr, labels, names
from hilc_ros.protocol.qos import topic_profile
from hilc_ros.protocol.stamps import dt_ns
from rclpy.event_handler import PublisherEventCallbacks
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt32
from std_srvs.srv import Trigger

from .params import NODE_NAME, SimParams
from .plant import JointSimulator, Reading

_LOG_THROTTLE_S = 1.0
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
    late_commands: int = 0
    missing_commands: int = 0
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
        self._lock = threading.Lock()
        self._running = False
        self._aborted = False
        self._k = 0  # samples integrated in the running trial
        self._awaited = labels.label(labels.SAMPLE, 0)  # lockstep: the answer awaited
        self._last_publish = time.monotonic()
        self._hold = [0.0] * self.n_joints  # last valid torque
        self._latest: list[float] | None = None  # realtime: newest command since a tick
        self._zero = [0.0] * self.n_joints
        self._trial_start = time.monotonic()
        speed = self.sim.lockstep_max_speed
        self._min_period = self.dt / speed if speed > 0.0 else 0.0
        joints = self.common.joint_names
        self._motor_msg = JointState(name=names.side_names(joints, names.MOTOR_SIDE))
        self._load_msg = JointState(name=names.side_names(joints, names.LOAD_SIDE))
        self._truth_msg = JointState(name=names.truth_names(joints))
        self._templates: tuple[cdr.JointStateTemplate, ...] | None = None
        self._start_event = threading.Event()
        self._stop_event = threading.Event()
        self._loop_thread: threading.Thread | None = None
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
                cdr.JointStateTemplate(self._motor_msg.name),
                cdr.JointStateTemplate(self._load_msg.name),
                cdr.JointStateTemplate(self._truth_msg.name, velocities=True),
            )
        commands = topic_profile(names.TORQUE_COMMAND, self.n_samples)
        if self._templates is not None:
            self._torque_sub = self.create_subscription(
                Float64MultiArray, names.TORQUE_COMMAND, self._on_torque_raw, commands, raw=True
            )
        else:
            self._torque_sub = self.create_subscription(
                Float64MultiArray, names.TORQUE_COMMAND, self._on_torque, commands
            )
        self.create_service(Trigger, names.RESET, self._on_reset)
        self.create_service(Trigger, names.START_TRIAL, self._on_start)
        if self.realtime:
            self._loop_thread = threading.Thread(
                target=self._realtime_loop, name="joint_sim_1kHz", daemon=True
            )
            self._loop_thread.start()
        else:
            self.create_timer(0.1, self._on_watchdog)
        self.log.info(
            f"configured: {self.sim.mode}, {self.n_joints} joint(s) "
            f"{list(self.common.joint_names)}, {self.n_samples} samples per trial at "
            f"dt = {self.dt:g} s, {self.sim.substeps} substeps"
        )

    def deactivate(self) -> None:
        with self._lock:
            if self._running:
                self._end_trial(self._k + (0 if self.realtime else 1), "stopped (deactivated)")

    # ------------------------------------------------------------------ publishing
    def _publish_sample(self, reading: Reading) -> None:
        """Publish sample k: the motor encoder first (the controller's round trip starts
        there), then the load encoder and the ground truth, all stamped k dt."""
        ns = self.plant.sample_index * self._dt_ns
        if self._templates is not None:
            motor_t, load_t, truth_t = self._templates
            self._pub_motor.publish(motor_t.render(ns, reading.motor.tolist()))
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
                pub.publish(msg)
            g = self._truth_msg
            g.header.stamp.sec, g.header.stamp.nanosec = sec, nanosec
            pos, vel = self._truth_arrays(reading)
            g.position = array.array("d", pos)
            g.velocity = array.array("d", vel)
            self._pub_truth.publish(g)
        self._last_publish = time.monotonic()

    def _truth_arrays(self, reading: Reading) -> tuple[list[float], list[float]]:
        """Ground-truth positions and velocities, ``<joint>/motor``, ``<joint>/load`` pairs."""
        pos = [0.0] * (2 * self.n_joints)
        vel = [0.0] * (2 * self.n_joints)
        pos[0::2], pos[1::2] = reading.true_motor.tolist(), reading.true_load.tolist()
        vel[0::2] = reading.true_motor_velocity.tolist()
        vel[1::2] = reading.true_load_velocity.tolist()
        return pos, vel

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
        if self.realtime:
            self._on_command_realtime(label, values)
            return
        if not self._running or label != self._awaited:
            self.stats.ignored_commands += 1
            return
        self.stats.commands += 1
        torque = self._valid_torque(values)
        if torque is None:
            torque = self._fallback()
        else:
            self._hold = torque
        reading = self.plant.step(torque)
        self._k += 1
        self.stats.samples = self._k
        if self._k >= self.n_samples:
            self._end_trial(self._k, "done")
            return
        self._awaited = labels.label(labels.SAMPLE, self.plant.sample_index)
        if self._min_period > 0.0:  # lockstep_max_speed: hold sample k back until its time
            delay = self._trial_start + self._k * self._min_period - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)
        self._publish_sample(reading)

    def _on_command_realtime(self, label: str, values: list[float]) -> None:
        with self._lock:
            if not self._running:
                self.stats.ignored_commands += 1
                return
            k = self.plant.sample_index
            answers = labels.value(label, labels.SAMPLE)
            if answers is not None and answers > k:
                self.stats.ignored_commands += 1
                return
            self.stats.commands += 1
            if answers is not None and answers < k:
                self.stats.late_commands += 1
            torque = self._valid_torque(values)
            if torque is None:
                torque = list(self._fallback())
            else:
                self._hold = torque
            self._latest = torque

    # ------------------------------------------------------------------ services
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            if self._running:
                response.success = False
                response.message = "refused: a trial is running"
                return response
            self.plant.reset()
            self._hold = [0.0] * self.n_joints
        response.success = True
        response.message = "plant at rest, t = 0"
        return response

    def _on_start(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            if not self._active:
                response.success = False
                response.message = "refused: joint_sim is not active"
                return response
            if self._running:
                response.success = False
                response.message = "refused: a trial is running"
                return response
            wanted = self.sim.lockstep_subscribers
            motor = self._pub_motor.get_subscription_count()
            load = self._pub_load.get_subscription_count()
            if not self.realtime and not (
                motor >= wanted and load >= wanted - 1 and self._torque_sub.get_publisher_count()
            ):
                # sample 0 is VOLATILE: published before a reader is matched by this
                # writer (the graph shows endpoints earlier), it is lost to that reader;
                # the controller's loss stalls the trial, a recorder's truncates the bag.
                # The caller retries.
                response.success = False
                response.message = (
                    f"refused: readers not matched yet (subscribers of {names.MOTOR_ENCODER}: "
                    f"{motor} of {wanted}, of {names.LOAD_ENCODER}: {load} of {wanted - 1}; "
                    f"publishers of {names.TORQUE_COMMAND}: "
                    f"{self._torque_sub.get_publisher_count()})"
                )
                return response
            self.stats.reset()
            self._aborted = False
            self._k = 0
            self._awaited = labels.label(labels.SAMPLE, self.plant.sample_index)
            self._latest = None
            self._running = True
            self._trial_start = time.monotonic()
            if self.realtime:
                self._start_event.set()
            else:
                self._publish_sample(self.plant.reading)
        response.success = True
        response.message = f"trial of {self.n_samples} samples started ({self.sim.mode})"
        return response

    # ------------------------------------------------------------------ lockstep watchdog
    def _on_watchdog(self) -> None:
        if not self._running:
            return
        timeout = self.sim.lockstep_timeout
        if timeout > 0.0 and time.monotonic() - self._last_publish > timeout:
            self.stats.missing_commands += 1
            self._aborted = True
            self.log.error(
                f"no {names.TORQUE_COMMAND} answering {self._awaited} within {timeout:g} s: "
                "aborting the trial"
            )
            self._end_trial(self._k + 1, "aborted")

    # ------------------------------------------------------------------ realtime loop
    def _realtime_loop(self) -> None:
        period = self.dt
        while not self._stop_event.is_set():
            if not self._start_event.wait(timeout=0.1):
                continue
            self._start_event.clear()
            t_start = time.monotonic()
            with self._lock:
                self._publish_sample(self.plant.reading)
            for k in range(self.n_samples):
                deadline = t_start + (k + 1) * period
                delay = deadline - time.monotonic()
                if delay > 0.0:
                    time.sleep(delay)
                elif -delay > period:
                    self.stats.overruns += 1
                if self._stop_event.is_set():
                    return
                with self._lock:
                    if not self._running:
                        break
                    lateness = time.monotonic() - deadline
                    self.stats.max_lateness_s = max(self.stats.max_lateness_s, lateness)
                    if self._latest is None:
                        self.stats.missing_commands += 1
                        torque = self._hold
                    else:
                        torque = self._latest
                    self._latest = None
                    reading = self.plant.step(torque)
                    self._k = k + 1
                    self.stats.samples = k + 1
                    if k + 1 < self.n_samples:
                        self._publish_sample(reading)
            with self._lock:
                if self._running:
                    self._end_trial(self.n_samples, "done")

    def close(self) -> None:
        """Stop the real-time loop thread (if any) and wait for it."""
        self._stop_event.set()
        if self._loop_thread is not None:
            self._loop_thread.join(timeout=2.0)
            self._loop_thread = None

    def _status(self) -> Status:
        s = self.stats
        values: dict[str, str] = s.values()
        values["mode"] = self.sim.mode
        values["running"] = str(self._running).lower()
        problems = s.total("invalid_commands", "late_commands", "missing_commands", "overruns")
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
