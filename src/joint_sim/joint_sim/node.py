# rclpy ships py.typed but leaves much of its API unannotated.
# mypy: disable-error-code="no-untyped-call"
"""The ``joint_sim`` ROS 2 node: the simulated plant on the hilc node graph.

Topics and services are those of ``docs/PROTOCOL.md`` (all QoS RELIABLE, KEEP_LAST 100,
VOLATILE):

* publishes ``/joint_sim/motor_encoder`` and ``/joint_sim/load_encoder``
  (sensor_msgs/JointState, whole encoder counts in rad, stamped with the simulation time
  t_k = k T), ``/joint_sim/ground_truth`` (SIMULATION ONLY: true angles and velocities,
  names ``<joint>/motor`` and ``<joint>/load``), ``/clock`` (rosgraph_msgs/Clock, t_k),
  ``/joint_sim/trial_done`` (std_msgs/UInt32, the number of samples published) and
  ``/diagnostics`` (diagnostic_msgs/DiagnosticArray: command counters);
* subscribes ``/hilc/torque_command`` (std_msgs/Float64MultiArray, one torque per joint
  [N m]; in lockstep ``layout.dim[0].label == "sample=<k>"`` names the sample it answers);
* serves ``/joint_sim/reset`` and ``/joint_sim/start_trial`` (std_srvs/Trigger;
  in lockstep, ``start_trial`` is refused until a controller is matched on both the motor
  encoder and the torque topic, since a sample 0 published before would be lost).

Modes
-----
lockstep (default)
    ``start_trial`` publishes sample 0; each torque command labelled ``sample=<k>`` for the
    awaited k is integrated at once, in the subscription callback, and sample k+1 is
    published. Commands for any other sample are counted and ignored. After the torque of
    sample ``n_samples - 1`` the trial ends with ``trial_done``. ``lockstep_max_speed``
    (times real time, 0 = unlimited) holds sample k back until ``k T / max_speed`` after
    the start: subscribers outside the handshake (a recorder) see every sample only if
    they keep up, as the QoS is KEEP_LAST 100. If no answer comes within
    ``lockstep_timeout`` seconds of wall time the trial is aborted (``trial_done`` carries
    the number of samples published).
realtime
    A wall-clock 1 kHz loop in its own thread (the executor spins in the main thread)
    publishes sample k at ``t_start + k T``, integrates it at ``t_start + (k+1) T`` with the
    latest torque, and counts commands that are late (answer an earlier sample) or missing
    (none since the previous sample; the last torque is held), and loop overruns.

Speed: the lockstep handshake runs in the subscription callback of a single-threaded
executor (``executor`` parameter: rclpy's EventsExecutor by default), and the hot-loop
messages are built and parsed in serialized form (:mod:`joint_sim.node_cdr`, checked
against rclpy at start-up, with a fallback to ordinary messages).

In both modes an invalid command (NaN, inf, wrong length) is logged (throttled), counted,
and replaced by the last valid torque or zero (``invalid_torque_policy``); bytes that do
not parse as a Float64MultiArray are counted as invalid and dropped. A trial started
without a reset continues from the current state and simulation time.
"""

from __future__ import annotations

import argparse
import array
import math
import sys
import textwrap
import threading
import time
from collections.abc import Sequence
from typing import Any

from hilc_core.config import ConfigError, ParamSpec, parameter_specs
from hilc_core.params import CommonParams, node_config
from hilc_core.ros_env import configure_ros_network

from . import node_cdr
from .node_cdr import ClockTemplate, JointStateTemplate, parse_float64_multiarray
from .params import NODE_NAME, SimParams
from .plant import JointSimulator, Reading

# DDS reads its discovery settings when the rmw context starts: isolate before any import.
configure_ros_network()

from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import (  # type: ignore[import-untyped]  # noqa: E402
    DiagnosticArray,
    DiagnosticStatus,
    KeyValue,
)
from rcl_interfaces.msg import (  # noqa: E402
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
)
from rclpy import init  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.event_handler import PublisherEventCallbacks  # noqa: E402
from rclpy.executors import (  # noqa: E402
    Executor,
    ExternalShutdownException,
    SingleThreadedExecutor,
)
from rclpy.experimental.events_executor import EventsExecutor  # noqa: E402
from rclpy.logging import get_logger  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.utilities import ok, try_shutdown  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray, UInt32  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

MOTOR_TOPIC = "/joint_sim/motor_encoder"
LOAD_TOPIC = "/joint_sim/load_encoder"
TRUTH_TOPIC = "/joint_sim/ground_truth"
CLOCK_TOPIC = "/clock"
DONE_TOPIC = "/joint_sim/trial_done"
DIAGNOSTICS_TOPIC = "/diagnostics"
TORQUE_TOPIC = "/hilc/torque_command"
RESET_SERVICE = "/joint_sim/reset"
START_SERVICE = "/joint_sim/start_trial"

#: The protocol's QoS: RELIABLE, KEEP_LAST 100, VOLATILE.
QOS = QoSProfile(
    depth=100,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def sample_qos(n_samples: int) -> QoSProfile:
    """QoS of the per-sample topics: the protocol's, with a whole trial of history.

    A RELIABLE writer with KEEP_LAST n drops its oldest sample when a reader has not
    acknowledged the last n; a recorder that stalls for 100 samples (70 ms at lockstep
    speed on a loaded machine) would lose data. A trial's worth of history (4,300 small
    messages) means no reader that keeps up on average ever loses one.
    """
    return QoSProfile(
        depth=max(QOS.depth, n_samples + QOS.depth),
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


#: Exit code on an invalid configuration (the same as every hilc_ros node's).
EXIT_CONFIG = 2
_INT64_MAX = 2**63 - 1
_DOUBLE_MAX = sys.float_info.max
_LOG_THROTTLE_S = 1.0
#: Publishers without the default QoS-event handlers: each handler is a waitable the
#: executor visits on every iteration, and our RELIABLE VOLATILE publishers are compatible
#: with every subscriber QoS but TRANSIENT_LOCAL.
_NO_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)


def all_parameter_specs() -> list[ParamSpec]:
    """Every ROS parameter of the node: the ``/**`` ones, then the ``joint_sim`` ones."""
    return parameter_specs(CommonParams) + parameter_specs(SimParams)


def _ros_value(spec: ParamSpec) -> Any:
    return list(spec.default) if isinstance(spec.default, tuple) else spec.default


def _descriptor(spec: ParamSpec, *, final: bool) -> ParameterDescriptor:
    """A descriptor for ``spec``; ``final`` adds the ranges and makes it read-only.

    Parameters are dynamically typed so that an integer is accepted where a number is
    expected (as the YAML loader does); :func:`hilc_core.config.from_params` validates.
    """
    description = spec.doc
    if spec.choices:
        description += f" (one of: {', '.join(spec.choices)})"
    d = ParameterDescriptor(description=description, dynamic_typing=True)
    d.additional_constraints = f"kind {spec.kind}" + (
        f", at least {spec.min_len} element(s)" if spec.min_len else ""
    )
    if not final:
        return d
    d.read_only = True
    if spec.lo is not None or spec.hi is not None:
        if spec.kind.startswith("int"):
            d.integer_range = [
                IntegerRange(
                    from_value=int(spec.lo) if spec.lo is not None else -_INT64_MAX,
                    to_value=int(spec.hi) if spec.hi is not None else _INT64_MAX,
                    step=0,
                )
            ]
        elif spec.kind.startswith("float"):
            d.floating_point_range = [
                FloatingPointRange(
                    from_value=float(spec.lo) if spec.lo is not None else -_DOUBLE_MAX,
                    to_value=float(spec.hi) if spec.hi is not None else _DOUBLE_MAX,
                    step=0.0,
                )
            ]
    return d


def _plain(value: Any) -> Any:
    if isinstance(value, (list, tuple, array.array)):
        return list(value)
    return value


def _stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class _Stats:
    """Counters of one trial (published on /diagnostics)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.samples = 0
        self.commands = 0
        self.invalid = 0
        self.ignored = 0
        self.late = 0
        self.missing = 0
        self.overruns = 0
        self.max_lateness = 0.0

    def items(self) -> list[tuple[str, str]]:
        return [
            ("samples", str(self.samples)),
            ("commands", str(self.commands)),
            ("invalid_commands", str(self.invalid)),
            ("ignored_commands", str(self.ignored)),
            ("late_commands", str(self.late)),
            ("missing_commands", str(self.missing)),
            ("overruns", str(self.overruns)),
            ("max_lateness_s", f"{self.max_lateness:.6f}"),
        ]

    def summary(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.items())


class JointSimNode(Node):
    """The simulated plant as a ROS 2 node (see the module docstring).

    Raises
    ------
    ConfigError
        From the constructor, if a parameter is invalid or unknown (the message names the
        parameter, what was expected and what was given).
    """

    def __init__(self, **node_kwargs: Any) -> None:
        # The type-description service is one more entity in every executor iteration.
        overrides = list(node_kwargs.pop("parameter_overrides", []))
        overrides.append(Parameter("start_type_description_service", value=False))
        super().__init__(NODE_NAME, parameter_overrides=overrides, **node_kwargs)
        self.common, self.sim = self._load_parameters()
        self.plant = JointSimulator(self.common, self.sim)
        self.n_joints = self.common.n_joints
        self.n_samples = self.common.n_samples
        self.dt = self.common.dt
        self._sample_ns = round(self.dt * 1e9)
        self.realtime = self.sim.mode == "realtime"
        self.stats = _Stats()
        self._lock = threading.Lock()
        self._running = False
        self._k = 0  # samples integrated in the running trial
        self._awaited = "sample=0"  # lockstep: label of the answer awaited
        self._last_publish = time.monotonic()
        self._last_diagnostics = time.monotonic()
        self._hold = [0.0] * self.n_joints  # last valid torque
        self._latest: list[float] | None = None  # realtime: newest command since a tick
        self._zero = [0.0] * self.n_joints
        self._trial_start = time.monotonic()
        speed = self.sim.lockstep_max_speed
        self._min_period = self.dt / speed if speed > 0.0 else 0.0

        names = list(self.common.joint_names)
        self._motor_msg = JointState(name=names)
        self._load_msg = JointState(name=names)
        self._truth_msg = JointState(
            name=[f"{n}/{side}" for n in names for side in ("motor", "load")]
        )
        self._clock_msg = Clock()
        self._stamp = Time()
        per_sample = sample_qos(self.n_samples)
        self._pub_motor = self.create_publisher(
            JointState, MOTOR_TOPIC, per_sample, event_callbacks=_NO_EVENTS
        )
        self._pub_load = self.create_publisher(
            JointState, LOAD_TOPIC, per_sample, event_callbacks=_NO_EVENTS
        )
        self._pub_truth = self.create_publisher(
            JointState, TRUTH_TOPIC, per_sample, event_callbacks=_NO_EVENTS
        )
        self._pub_clock = self.create_publisher(Clock, CLOCK_TOPIC, QOS, event_callbacks=_NO_EVENTS)
        self._pub_done = self.create_publisher(UInt32, DONE_TOPIC, QOS, event_callbacks=_NO_EVENTS)
        self._pub_diag = self.create_publisher(
            DiagnosticArray, DIAGNOSTICS_TOPIC, QOS, event_callbacks=_NO_EVENTS
        )
        # Serialized fast paths (checked against rclpy here; ordinary messages otherwise).
        self._templates: (
            tuple[JointStateTemplate, JointStateTemplate, JointStateTemplate, ClockTemplate] | None
        ) = None
        try:
            node_cdr.self_check()
            self._templates = (
                node_cdr.JointStateTemplate(names),
                node_cdr.JointStateTemplate(names),
                node_cdr.JointStateTemplate(self._truth_msg.name, velocities=True),
                node_cdr.ClockTemplate(),
            )
        except ValueError as exc:
            self.get_logger().warning(f"serialized fast path off ({exc}); using messages")
        if self._templates is not None:
            self._torque_sub = self.create_subscription(
                Float64MultiArray, TORQUE_TOPIC, self._on_torque_raw, QOS, raw=True
            )
        else:
            self._torque_sub = self.create_subscription(
                Float64MultiArray, TORQUE_TOPIC, self._on_torque, QOS
            )
        self.create_service(Trigger, RESET_SERVICE, self._on_reset)
        self.create_service(Trigger, START_SERVICE, self._on_start)

        self._start_event = threading.Event()
        self._stop_event = threading.Event()
        self._loop_thread: threading.Thread | None = None
        if self.realtime:
            self._loop_thread = threading.Thread(
                target=self._realtime_loop, name="joint_sim_1kHz", daemon=True
            )
            self._loop_thread.start()
        else:
            self.create_timer(0.1, self._on_watchdog)
        self.get_logger().info(
            f"ready: {self.sim.mode}, {self.n_joints} joint(s) {names}, "
            f"{self.n_samples} samples per trial at T = {self.dt:g} s, "
            f"{self.sim.substeps} substeps"
        )

    # ------------------------------------------------------------------ parameters
    def _load_parameters(self) -> tuple[CommonParams, SimParams]:
        specs = all_parameter_specs()
        for spec in specs:
            self.declare_parameter(spec.name, _ros_value(spec), _descriptor(spec, final=False))
        overrides = getattr(self, "_parameter_overrides", {})
        unknown = sorted(name for name in overrides if not self.has_parameter(name))
        if unknown:
            raise ConfigError(
                f"{NODE_NAME}.{unknown[0]}: unknown parameter (expected one of: "
                f"{', '.join(s.name for s in specs)})"
            )
        values = {spec.name: _plain(self.get_parameter(spec.name).value) for spec in specs}
        common, sim = node_config(values, SimParams, "joint_sim")
        for spec in specs:
            self.set_descriptor(spec.name, _descriptor(spec, final=True))
        return common, sim

    # ------------------------------------------------------------------ publishing
    def _publish_sample(self, reading: Reading) -> None:
        """Publish sample k: the motor encoder first (the controller's round trip starts
        there), then /clock, the load encoder and the ground truth, all stamped t_k."""
        ns = self.plant.sample_index * self._sample_ns
        if self._templates is not None:
            motor_t, load_t, truth_t, clock_t = self._templates
            self._pub_motor.publish(motor_t.render(ns, reading.motor.tolist()))
            self._pub_clock.publish(clock_t.render(ns))
            self._pub_load.publish(load_t.render(ns, reading.load.tolist()))
            self._pub_truth.publish(truth_t.render(ns, *self._truth_arrays(reading)))
        else:
            stamp = self._stamp
            stamp.sec = ns // 1_000_000_000
            stamp.nanosec = ns % 1_000_000_000
            m = self._motor_msg
            m.header.stamp = stamp
            m.position = array.array("d", reading.motor.tolist())
            self._pub_motor.publish(m)
            self._clock_msg.clock = stamp
            self._pub_clock.publish(self._clock_msg)
            ld = self._load_msg
            ld.header.stamp = stamp
            ld.position = array.array("d", reading.load.tolist())
            self._pub_load.publish(ld)
            g = self._truth_msg
            g.header.stamp = stamp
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

    def _publish_diagnostics(self, final: bool) -> None:
        s = self.stats
        status = DiagnosticStatus()
        status.name = f"{NODE_NAME}: commands"
        status.hardware_id = NODE_NAME
        problems = s.invalid + s.late + s.missing + s.overruns
        status.level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
        status.message = ("trial done" if final else "trial running") + (
            f", {problems} problem(s)" if problems else ""
        )
        status.values = [KeyValue(key=k, value=v) for k, v in s.items()]
        msg = DiagnosticArray()
        msg.header.stamp = _stamp(self.plant.sample_index * self._sample_ns)
        msg.status = [status]
        self._pub_diag.publish(msg)
        self._last_diagnostics = time.monotonic()

    def _end_trial(self, published: int, reason: str) -> None:
        self._running = False
        self._publish_diagnostics(final=True)  # the final counters first, then the end
        self._pub_done.publish(UInt32(data=published))
        self.get_logger().info(f"trial {reason}: {self.stats.summary()}")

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
        self.stats.invalid += 1
        policy = self.sim.invalid_torque_policy
        self.get_logger().error(
            f"invalid {TORQUE_TOPIC} ({problem}); "
            f"{'holding the last valid torque' if policy == 'hold' else 'applying zero'} "
            f"({self.stats.invalid} invalid so far)",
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
            label, values = parse_float64_multiarray(data)
        except ValueError as exc:  # cannot tell which sample it answers: count and drop
            self._valid_torque(None, str(exc))
            return
        self._on_command(label, values)

    def _on_command(self, label: str, values: list[float]) -> None:
        if self.realtime:
            self._on_command_realtime(label, values)
            return
        if not self._running or label != self._awaited:
            self.stats.ignored += 1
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
        self._awaited = f"sample={self.plant.sample_index}"
        if self._min_period > 0.0:  # lockstep_max_speed: hold sample k back until its time
            delay = self._trial_start + self._k * self._min_period - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)
        self._publish_sample(reading)

    def _on_command_realtime(self, label: str, values: list[float]) -> None:
        with self._lock:
            if not self._running:
                self.stats.ignored += 1
                return
            k = self.plant.sample_index
            answers = _label_sample(label)
            if answers is not None and answers > k:
                self.stats.ignored += 1
                return
            self.stats.commands += 1
            if answers is not None and answers < k:
                self.stats.late += 1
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
                    f"refused: readers not matched yet (subscribers of {MOTOR_TOPIC}: "
                    f"{motor} of {wanted}, of {LOAD_TOPIC}: {load} of {wanted - 1}; "
                    f"publishers of {TORQUE_TOPIC}: {self._torque_sub.get_publisher_count()})"
                )
                return response
            self.stats.reset()
            self._k = 0
            self._awaited = f"sample={self.plant.sample_index}"
            self._latest = None
            self._running = True
            self._last_diagnostics = time.monotonic()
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
        now = time.monotonic()
        timeout = self.sim.lockstep_timeout
        if timeout > 0.0 and now - self._last_publish > timeout:
            self.stats.missing += 1
            self.get_logger().error(
                f"no {TORQUE_TOPIC} answering {self._awaited} within {timeout:g} s: "
                "aborting the trial"
            )
            self._end_trial(self._k + 1, "aborted")
        elif now - self._last_diagnostics >= self.sim.diagnostics_period:
            self._publish_diagnostics(final=False)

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
                    lateness = time.monotonic() - deadline
                    self.stats.max_lateness = max(self.stats.max_lateness, lateness)
                    if self._latest is None:
                        self.stats.missing += 1
                        torque = self._hold
                    else:
                        torque = self._latest
                    self._latest = None
                    reading = self.plant.step(torque)
                    self._k = k + 1
                    self.stats.samples = k + 1
                    if k + 1 < self.n_samples:
                        self._publish_sample(reading)
                if time.monotonic() - self._last_diagnostics >= self.sim.diagnostics_period:
                    self._publish_diagnostics(final=False)
            with self._lock:
                self._end_trial(self.n_samples, "done")

    def stop(self) -> None:
        """Stop the real-time loop thread (if any) and wait for it."""
        self._stop_event.set()
        if self._loop_thread is not None:
            self._loop_thread.join(timeout=2.0)


def make_executor(kind: str, context: Context | None = None) -> Executor:
    """A single-threaded executor: ``events`` or ``single_threaded``.

    ``events`` is ``rclpy.experimental.EventsExecutor`` (shipped with Jazzy's rclpy 7.1):
    it runs callbacks in the spinning thread like ``SingleThreadedExecutor`` but without
    rebuilding a wait set in Python on every iteration; a lockstep round trip costs about
    a fifth. Its ``spin()`` does not return on shutdown in this rclpy version, so callers
    loop on ``spin_once`` (as :func:`main` does).
    """
    if kind == "events":
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def _label_sample(label: str) -> int | None:
    if not label.startswith("sample="):
        return None
    try:
        return int(label[7:])
    except ValueError:
        return None


def _usage() -> str:
    lines = []
    for spec in all_parameter_specs():
        default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
        lines.append(f"  {spec.name} ({spec.kind}, default {default!r}): {spec.doc}")
    params = "\n".join(lines)
    return (
        textwrap.dedent(
            f"""\
        Simulated elastic joint(s) of the hilc test bed (eqs. 34-40 of Chen and Tomizuka):
        LuGre friction, harmonic-drive transmission error, motor and load disturbances,
        quantized motor and load encoders.

        Publishes: {MOTOR_TOPIC}, {LOAD_TOPIC} (sensor_msgs/JointState, rad, whole counts),
          {TRUTH_TOPIC} (JointState, SIMULATION ONLY), {CLOCK_TOPIC} (rosgraph_msgs/Clock),
          {DONE_TOPIC} (std_msgs/UInt32), {DIAGNOSTICS_TOPIC} (diagnostic_msgs/DiagnosticArray)
        Subscribes: {TORQUE_TOPIC} (std_msgs/Float64MultiArray [N m], lockstep label
          layout.dim[0].label = "sample=<k>")
        Services: {RESET_SERVICE}, {START_SERVICE} (std_srvs/Trigger)
        QoS: RELIABLE, KEEP_LAST 100, VOLATILE. Protocol: docs/PROTOCOL.md.

        Example:
          ros2 run joint_sim joint_sim --ros-args --params-file config/hilc.yaml
          ros2 service call {START_SERVICE} std_srvs/srv/Trigger

        Parameters (the /** section, then the joint_sim section of the parameter file):
        """
        )
        + params
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the node. ``argv`` excludes the program name (default ``sys.argv[1:]``).

    Returns 0 on a clean shutdown (SIGINT, SIGTERM), 1 on an invalid configuration.
    """
    configure_ros_network()
    args = list(sys.argv[1:] if argv is None else argv)
    own = args[: args.index("--ros-args")] if "--ros-args" in args else args
    parser = argparse.ArgumentParser(
        prog=NODE_NAME,
        description=_usage(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="ROS arguments follow --ros-args (e.g. --params-file FILE, -p name:=value).",
    )
    parser.parse_args(own)

    init(args=[NODE_NAME, *args])
    node: JointSimNode | None = None
    try:
        node = JointSimNode()
        executor = make_executor(node.sim.executor)
        executor.add_node(node)
        try:
            while ok():
                executor.spin_once(timeout_sec=0.2)
        finally:
            executor.shutdown(timeout_sec=1.0)
    except ConfigError as exc:
        get_logger(NODE_NAME).fatal(f"invalid configuration: {exc}")
        return EXIT_CONFIG
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.stop()
            node.destroy_node()
        try_shutdown()
    return 0


__all__ = ["JointSimNode", "all_parameter_specs", "main", "make_executor"]


if __name__ == "__main__":
    sys.exit(main())
