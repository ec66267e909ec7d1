"""``emulated_robot``: the simulated plant behind a ros2_control face.

To hilc this process looks like a real robot running ros2_control: a controller manager
(node ``controller_manager``) whose loop runs at ``update_rate``, a
``joint_state_broadcaster`` and an ``effort_controllers/JointGroupEffortController``
(a forward_command_controller, node ``<command_controller>``, default
``effort_controller``) around :class:`joint_sim.plant.JointSimulator`. It knows no
trials: no reset, no start, no labels; the plant runs from start-up to shutdown and is
never reset. Names are relative to the namespace (``-r __ns:=/rig2``):

* publishes ``joint_states`` (``state_topic``; sensor_msgs/JointState) every cycle:
  for each joint its motor name (``motor_names``) and its load name (``load_names``);
  ``position`` the quantized encoder readings [rad], ``velocity`` the true velocities
  [rad/s], ``effort`` for the motor name the torque applied over the interval that ended
  at this cycle [N m] (0 before any command), for the load name the elastic joint torque
  ``kj (theta_m/N - theta_l - theta_t) + dj (theta_m'/N - theta_l' - theta_t')`` [N m]
  (the spring and its damper: what a torque sensor between gear and load reads);
  ``header.stamp`` the cycle's time (wall clock);
* publishes ``emulated_robot/ground_truth`` (SIMULATION ONLY, JointState, the same names
  and stamp, true angles and velocities) every cycle, dropped cycles included;
* subscribes ``<command_controller>/commands`` (std_msgs/Float64MultiArray): ``data``
  holds one torque per entry of the controller's ``joints`` parameter, in that order;
  layout and labels mean nothing. A message of another size (or with a value that is not
  finite) is ignored, logged (throttled, outside the loop) and counted; the last command
  is held until a new one comes.

Both use rclcpp's SystemDefaultsQoS: RELIABLE, VOLATILE, KEEP_LAST ``state_qos_depth``.
The nodes have rcl's parameter services only: ``controller_manager`` has ``update_rate``
(integer Hz) and ``<controller>.type``, the controller ``joints`` and ``interface_name``
(all read-only).

The cycle
---------
Cycle c is due at ``t_start + c / update_rate`` (absolute deadlines,
``clock_nanosleep``); each cycle, in this order (:class:`DriveCycle`):

1. take the newest command that arrived before the cycle began (and at least
   ``command_latency`` before it);
2. publish the state of the plant at this cycle (unless the cycle's state is dropped,
   ``drop_rate``), and the ground truth;
3. write: apply the command over [c, c+1] (joints the controller does not list get 0,
   clipped at ``torque_limit``), one :meth:`~joint_sim.plant.JointSimulator.step`.

A command that answers the state of cycle k therefore acts over [k+1, k+2] at the
earliest and is the motor effort of cycle k+2: one sample later than hilc's lockstep.
A cycle that begins more than half a period late is counted (``late_cycles``); whole
periods late, the cycles in between did not happen (``skipped_cycles``): the plant, which
lives in wall time, went on under the command in force, and nothing was read, taken or
published for them (to the controller, samples the drive did not send). The stamps stay
on the grid.

The loop is one thread, the main one: it takes the commands from the subscription's
handle itself (rcl's take, no executor; the subscription is in a callback group no
executor runs), so an executor in a background thread only serves the parameter
services and the throttled error log.

Imperfections (all off by default): ``stamp_jitter`` (uniform, seeded), ``stamp_source``
(``grid``: the nominal grid time; ``clock``: ``time.time_ns()`` at the cycle),
``drop_rate`` (seeded), ``command_latency``, ``update_rate``. The plant's time-based
motor disturbance is a torque in trial time and is forced off.

Nothing here imports hilc_ros: a drive's side needs rclpy, the messages, numpy,
hilc_core and joint_sim's library only.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import faulthandler
import math
import os
import random
import signal
import sys
import textwrap
import threading
import time
from array import array
from collections.abc import Sequence
from typing import Any, NoReturn

import rclpy
from hilc_core.config import ConfigError, ParameterFile, parameter_specs
from hilc_core.params import CommonParams
from hilc_core.realtime import (
    AbsoluteSleeper,
    TickRecorder,
    configure_realtime,
    die_with_parent,
    gc_paused,
    orphaned,
)
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import CallbackGroup
from rclpy.context import Context
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import NameValidationException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import try_shutdown
from rclpy.validate_topic_name import validate_topic_name
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from hilc_core import rosargs

from .params import NODE_NAME as SIM_SECTION
from .params import SimParams
from .plant import JointSimulator
from .robot_params import SECTION, RobotParams

#: The executable's name (and the prefix of its one-line errors).
PROG = "emulated_robot"
#: The node names of ros2_control.
CONTROLLER_MANAGER = "controller_manager"
JOINT_STATE_BROADCASTER = "joint_state_broadcaster"
#: The ground truth's topic, relative to the namespace.
GROUND_TRUTH_TOPIC = "emulated_robot/ground_truth"
#: What the controller manager reports as the controllers' types.
BROADCASTER_TYPE = "joint_state_broadcaster/JointStateBroadcaster"
CONTROLLER_TYPE = "effort_controllers/JointGroupEffortController"
#: Exit codes, as every hilc executable's.
EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2
#: The error log of ignored commands: at most once per this many seconds.
LOG_THROTTLE_S = 1.0
#: The loop asks whether its orchestrator is gone every this many cycles (a getppid).
ORPHAN_CHECK_CYCLES = 100
#: Cycle records kept for the summary's percentiles (the last ones).
RECORDED_CYCLES = 65536
#: The shutdown after the loop must end within this [s]; past it: tracebacks, exit 1.
TEARDOWN_DEADLINE_S = 6.0
#: A command waiting out ``command_latency``: at most this many (a flood drops the oldest).
MAX_PENDING_COMMANDS = 100000

_COMMON_KEYS = frozenset(f.name for f in dataclasses.fields(CommonParams))


# ----------------------------------------------------------------------------- the cycle
@dataclasses.dataclass
class DriveCounters:
    """What the drive did (the summary line).

    Attributes
    ----------
    cycles
        Cycles run (plant samples integrated).
    late_cycles
        Cycles that began more than half a period late.
    skipped_cycles
        Cycles the loop missed by whole periods: the plant advanced, nothing published.
    dropped_states
        Cycles whose state message was not published (``drop_rate``).
    commands_received
        Command messages received (of any size).
    commands_applied
        Cycles that applied a new command.
    commands_missing
        Cycles without a new command (the last one held; 0 N m before the first).
    commands_ignored
        Messages of the wrong size, or with a value that is not finite.
    commands_superseded
        Valid messages never applied: a newer one arrived before the same cycle.
    max_torque
        The largest applied ``|torque|`` [N m].
    """

    cycles: int = 0
    late_cycles: int = 0
    skipped_cycles: int = 0
    dropped_states: int = 0
    commands_received: int = 0
    commands_applied: int = 0
    commands_missing: int = 0
    commands_ignored: int = 0
    commands_superseded: int = 0
    max_torque: float = 0.0


class CycleState:
    """What one cycle publishes; preallocated and overwritten by every :meth:`DriveCycle.read`.

    Arrays hold two entries per joint, in the order of :attr:`DriveCycle.names` (the
    motor name, then the load name, for each joint).

    Attributes
    ----------
    index
        The cycle c.
    stamp_ns
        The stamp [ns since the epoch]: the cycle's time plus the jitter.
    publish
        False if this cycle's state message is dropped (the ground truth is not).
    position, velocity, effort
        The state message's fields [rad], [rad/s], [N m].
    true_position, true_velocity
        The ground truth's fields [rad], [rad/s].
    """

    __slots__ = (
        "effort",
        "index",
        "position",
        "publish",
        "stamp_ns",
        "true_position",
        "true_velocity",
        "velocity",
    )

    def __init__(self, n_names: int) -> None:
        self.index = -1
        self.stamp_ns = 0
        self.publish = False
        self.position = array("d", bytes(8 * n_names))
        self.velocity = array("d", bytes(8 * n_names))
        self.effort = array("d", bytes(8 * n_names))
        self.true_position = array("d", bytes(8 * n_names))
        self.true_velocity = array("d", bytes(8 * n_names))


class DriveCycle:
    """The controller manager's cycle around a :class:`JointSimulator`, without ROS.

    Deterministic for a configuration, a start time and the commands' arrival times:
    the node (:class:`EmulatedRobot`) drives it on the wall clock, a test in-process.
    Per cycle: :meth:`receive` every command that came (with its arrival time), then
    :meth:`read` (steps 1-2 of the module docstring: the command the cycle takes, the
    state it publishes), then :meth:`write` (step 3: the plant advances one sample).

    Parameters
    ----------
    common
        The ``/**`` configuration (joint names).
    sim
        The plant (the ``joint_sim`` section); its ``motor_disturbance``, a torque in
        trial time, is turned off.
    robot
        The drive (the ``emulated_robot`` section), broadcast to the joints.
    start_ns
        The wall time of cycle 0 [ns since the epoch]; see :meth:`start`.

    Raises
    ------
    ConfigError
        If a per-joint list does not match the joint count.

    Notes
    -----
    A command arriving at ``a`` is taken by cycle c (due at ``T_c``) if ``a < T_c`` and
    ``T_c - a >= command_latency``; the newest such command wins. The drive integrates
    ``1 / update_rate`` per cycle (not ``/**`` ``dt``): the plant follows the wall clock
    the drive runs on. Cycle c's state is dropped when the c-th draw of
    ``random.Random(f"{seed}:drop").random()`` is below ``drop_rate``; the jitter is the
    c-th ``random.Random(f"{seed}:jitter").uniform(-stamp_jitter, stamp_jitter)``
    (generators drawn only when their imperfection is on).
    """

    def __init__(
        self, common: CommonParams, sim: SimParams, robot: RobotParams, start_ns: int = 0
    ) -> None:
        n = common.n_joints
        robot = robot.for_joints(n)
        self.robot = robot
        self.period_ns = robot.period_ns
        sim = dataclasses.replace(
            sim, motor_disturbance=dataclasses.replace(sim.motor_disturbance, enabled=False)
        )
        self.plant = JointSimulator(dataclasses.replace(common, dt=1.0 / robot.update_rate), sim)
        self.plant.reset(load_angle=robot.initial_load)
        self.n_joints = n
        self.names: tuple[str, ...] = tuple(
            name for pair in zip(robot.motor_names, robot.load_names, strict=True) for name in pair
        )
        self.controller_joints = robot.controller_joints
        #: For each command entry, the plant joint it drives.
        self._command_joint = [robot.motor_names.index(m) for m in self.controller_joints]
        self.n_commands = len(self._command_joint)
        s = self.plant.sim
        self._limit = [float(v) for v in s.torque_limit]
        self._inv_n = [1.0 / g for g in s.plant.gear_ratio]
        self._kj = list(s.plant.kj)
        self._dj = list(s.plant.dj)
        te = s.transmission_error
        self._te_amp = [a if te.enabled else 0.0 for a in te.amplitude]
        self._te_phase = list(te.phase)
        self._latency_ns = round(robot.command_latency * 1e9)
        self._jitter = robot.stamp_jitter
        self._drop_rate = robot.drop_rate
        self._clock_stamps = robot.stamp_source == "clock"
        self._jitter_rng = random.Random(f"{robot.seed}:jitter")
        self._drop_rng = random.Random(f"{robot.seed}:drop")
        self._pending: collections.deque[tuple[int, list[float] | None]] = collections.deque(
            maxlen=MAX_PENDING_COMMANDS
        )
        self._hold = [0.0] * n  # the command in force (plant joint order, clipped)
        self._applied = [0.0] * n  # the torque over the interval that ended at this cycle
        self.last_ignored_size = -1  # the size of the last ignored command (-1: a value)
        self.counters = DriveCounters()
        self.state = CycleState(2 * n)
        self.start_ns = start_ns
        self.index = 0

    def start(self, start_ns: int) -> None:
        """Set the wall time of cycle 0 [ns since the epoch] (before the first cycle)."""
        self.start_ns = start_ns

    def cycle_time_ns(self, c: int) -> int:
        """The nominal (grid) time of cycle ``c`` [ns since the epoch]."""
        return self.start_ns + c * self.period_ns

    @property
    def applied(self) -> list[float]:
        """The torque applied over the last interval [N m] (plant joint order; a copy)."""
        return list(self._applied)

    def receive(self, data: Sequence[float], arrival_ns: int) -> bool:
        """A command message arrived at ``arrival_ns`` (the cycles' time base).

        Parameters
        ----------
        data
            The message's ``data``: one torque per entry of the controller's ``joints``.
        arrival_ns
            When it arrived [ns since the epoch]; commands must come in arrival order.

        Returns
        -------
        bool
            False if it is ignored (wrong size or a value that is not finite): counted
            and, if it is the newest when a cycle takes its command, that cycle applies
            nothing new (as the forward_command_controller, which skips its write).
        """
        c = self.counters
        c.commands_received += 1
        values: list[float] | None = None
        if len(data) != self.n_commands:
            self.last_ignored_size = len(data)
        else:
            values = list(data)
            for v in values:
                if not math.isfinite(v):
                    self.last_ignored_size = -1
                    values = None
                    break
        if values is None:
            c.commands_ignored += 1
        self._pending.append((arrival_ns, values))
        return values is not None

    def _take_command(self, cycle_ns: int) -> None:
        """Step 1: the newest command eligible at ``cycle_ns`` becomes the one in force."""
        pending = self._pending
        newest: list[float] | None = None
        taken = False
        while pending:
            arrival, values = pending[0]
            if arrival >= cycle_ns or cycle_ns - arrival < self._latency_ns:
                break
            pending.popleft()
            if taken and newest is not None:
                self.counters.commands_superseded += 1
            newest, taken = values, True
        if newest is None:
            self.counters.commands_missing += 1
            return
        self.counters.commands_applied += 1
        hold = [0.0] * self.n_joints
        limit = self._limit
        for i, j in enumerate(self._command_joint):
            u = newest[i]
            lim = limit[j]
            hold[j] = lim if u > lim else (-lim if u < -lim else u)
        self._hold = hold

    def read(self, clock_ns: int | None = None) -> CycleState:
        """Steps 1 and 2 of the cycle: take the command; the state to publish.

        Parameters
        ----------
        clock_ns
            With ``stamp_source: clock``, the system clock read at the cycle [ns]: the
            cycle's time (its stamp, and the boundary of step 1). Otherwise ignored:
            the cycle's time is its grid time.

        Returns
        -------
        CycleState
            :attr:`state`, overwritten.
        """
        c = self.index
        cycle_ns = (
            clock_ns
            if self._clock_stamps and clock_ns is not None
            else (self.start_ns + c * self.period_ns)
        )
        self._take_command(cycle_ns)
        out = self.state
        out.index = c
        stamp = cycle_ns
        if self._jitter > 0.0:
            stamp += round(self._jitter_rng.uniform(-self._jitter, self._jitter) * 1e9)
        out.stamp_ns = stamp
        out.publish = not (self._drop_rate > 0.0 and self._drop_rng.random() < self._drop_rate)
        if not out.publish:
            self.counters.dropped_states += 1
        r = self.plant.reading
        motor, load = r.motor.tolist(), r.load.tolist()
        qm, ql = r.true_motor.tolist(), r.true_load.tolist()
        wm, wl = r.true_motor_velocity.tolist(), r.true_load_velocity.tolist()
        pos, vel, eff = out.position, out.velocity, out.effort
        tpos, tvel = out.true_position, out.true_velocity
        applied = self._applied
        for j in range(self.n_joints):
            m, lo = 2 * j, 2 * j + 1
            pos[m], pos[lo] = motor[j], load[j]
            vel[m], vel[lo] = wm[j], wl[j]
            tpos[m], tpos[lo] = qm[j], ql[j]
            tvel[m], tvel[lo] = wm[j], wl[j]
            eff[m] = applied[j]
            arg = 2.0 * qm[j] + self._te_phase[j]
            amp = self._te_amp[j]
            inv_n = self._inv_n[j]
            deflection = qm[j] * inv_n - ql[j] - amp * math.sin(arg)
            rate = wm[j] * inv_n - wl[j] - 2.0 * amp * math.cos(arg) * wm[j]
            eff[lo] = self._kj[j] * deflection + self._dj[j] * rate
        return out

    def write(self) -> None:
        """Step 3: apply the command in force over [c, c+1]; the next cycle is c+1."""
        hold = self._hold
        self.plant.step(hold)
        self._applied = hold
        for u in hold:
            a = -u if u < 0.0 else u
            if a > self.counters.max_torque:
                self.counters.max_torque = a
        self.index += 1
        self.counters.cycles += 1

    def skip(self) -> None:
        """A cycle the controller manager missed (its host ran late): the plant, which
        lives in wall time, goes on under the command in force; nothing is read, taken or
        published (to hilc, a sample the drive did not send)."""
        self.plant.step(self._hold)
        self._applied = self._hold
        self.index += 1
        self.counters.cycles += 1
        self.counters.skipped_cycles += 1

    def run_cycle(self, clock_ns: int | None = None) -> CycleState:
        """:meth:`read` then :meth:`write` (the state returned is the one read)."""
        out = self.read(clock_ns)
        self.write()
        return out


# ----------------------------------------------------------------------------- configuration
@dataclasses.dataclass(frozen=True)
class DriveConfig:
    """Everything the process runs with.

    Attributes
    ----------
    common
        The ``/**`` section.
    sim
        The plant (``joint_sim``), as configured (:class:`DriveCycle` turns its motor
        disturbance off).
    robot
        The drive (``emulated_robot``), broadcast to the joints.
    rcl_args
        What rcl gets: the ROS arguments without the parameter files and ``-p`` rules
        (this process reads those itself).
    disturbance_removed
        Whether the configuration has a motor disturbance (:class:`DriveCycle` turns it
        off; the process logs it).
    """

    common: CommonParams
    sim: SimParams
    robot: RobotParams
    rcl_args: tuple[str, ...]
    disturbance_removed: bool


def _param_section(rule: str) -> tuple[str, str, Any]:
    """``[node:]name:=value`` -> (section, dotted name, value)."""
    node, bare, value = rosargs.param_rule(rule)
    if node in ("", SECTION):
        section = "/**" if not node and bare.split(".", 1)[0] in _COMMON_KEYS else SECTION
    elif node == SIM_SECTION:
        section = SIM_SECTION
    else:
        raise ConfigError(
            f"-p {rule!r}: expected a parameter of {SECTION} or {SIM_SECTION} (name, "
            f"{SECTION}:name or {SIM_SECTION}:name), got node {node!r}"
        )
    return section, bare, value


def drive_configuration(ros: Sequence[str]) -> DriveConfig:
    """Read and validate the configuration from the ROS arguments, before ROS starts.

    ``--params-file`` files are merged in order, then ``-p`` rules: ``name:=value`` sets
    a ``/**`` parameter or one of ``emulated_robot``, ``joint_sim:name:=value`` one of
    the plant. ``-r`` rules go to rcl (``__node`` is refused: the process holds several
    nodes with ros2_control's names).

    Raises
    ------
    ConfigError
        Naming the file or argument, the parameter, what was expected and what was given.
    """
    merged = ParameterFile({}, PROG)
    rcl: list[str] = ["--ros-args"]
    for flag, rule in rosargs.rules(ros):
        if rule is None:
            rcl.append(flag)
        elif flag == "--params-file":
            file = ParameterFile.read(rule)
            rosargs.check_params_file(file)
            merged = merged.updated({key: file.section(key) for key in file.sections})
        elif flag in ("-p", "--param"):
            section, name, value = _param_section(rule)
            merged = merged.updated({section: {name: value}})
        else:
            source, _ = rosargs.remap_rule(rule)
            if source in ("__node", "__name"):
                raise ConfigError(
                    f"-r {rule!r}: the nodes keep ros2_control's names (rename the "
                    f"controller with {SECTION}.command_controller)"
                )
            rcl += [flag, rule]
    common, sim = merged.node_config(SIM_SECTION, SimParams)
    _, robot = merged.node_config(SECTION, RobotParams)
    try:  # rcl's rules, checked here so that a bad name fails before ROS starts
        validate_topic_name(robot.state_topic)
    except NameValidationException as exc:
        raise ConfigError(f"{SECTION}.state_topic: {exc}") from None
    md = sim.motor_disturbance
    removed = md.enabled and any(a != 0.0 for a in md.amplitude)
    return DriveConfig(common, sim, robot, tuple(rcl), removed)


def help_text() -> str:
    """What ``emulated_robot --help`` prints above its usage line."""
    summary = textwrap.fill(
        "An emulated ros2_control robot around joint_sim's plant: a controller manager loop "
        "at update_rate, a joint_state_broadcaster and an "
        "effort_controllers/JointGroupEffortController. The robot knows no trials and is "
        "never reset (no services but rcl's parameter services).",
        88,
    )
    lines = [
        summary,
        "",
        "Publishes:",
        "  joint_states (sensor_msgs/JointState, state_topic): encoder positions, true "
        "velocities, applied motor torque and joint torque, every cycle",
        f"  {GROUND_TRUTH_TOPIC} (sensor_msgs/JointState): SIMULATION ONLY, true angles",
        "Subscribes:",
        "  <command_controller>/commands (std_msgs/Float64MultiArray): one torque per joint "
        "of the controller's 'joints' [N m]",
        "QoS: RELIABLE, VOLATILE, KEEP_LAST state_qos_depth. Names are relative to the "
        "namespace (--ros-args -r __ns:=/rig1).",
        "",
        "Parameters: the /** section (joint_names), the joint_sim section (the plant; "
        "motor_disturbance is forced off), and the emulated_robot section:",
    ]
    for s in parameter_specs(RobotParams, f"{SECTION}."):
        default = list(s.default) if isinstance(s.default, tuple) else s.default
        lines.append(f"  {s.name} ({s.kind}, default {default!r}): {s.doc}")
    lines += [
        "",
        "Example:",
        f"  {PROG} --ros-args --params-file config/hilc.yaml -r __ns:=/rig2",
    ]
    return "\n".join(lines)


class _Parser(argparse.ArgumentParser):
    """One-line errors and exit code 2, as every hilc executable."""

    def error(self, message: str) -> NoReturn:
        _fail("invalid argument", f"{message} (see {PROG} --help)")
        raise SystemExit(EXIT_CONFIG)


def _fail(what: str, cause: object, code: int = EXIT_CONFIG) -> int:
    print(f"{PROG}: {what}: {' '.join(str(cause).split())}", file=sys.stderr, flush=True)
    return code


# ----------------------------------------------------------------------------- the ROS side
class _NoExecutorGroup(CallbackGroup):
    """A callback group no executor runs: the loop takes its subscription's messages itself."""

    def can_execute(self, entity: Any) -> bool:
        """Never: an executor neither waits on nor takes from its entities."""
        return False

    def beginning_execution(self, entity: Any) -> bool:
        """Never."""
        return False

    def ending_execution(self, entity: Any) -> None:
        """Nothing began."""


def _read_only(description: str) -> ParameterDescriptor:
    return ParameterDescriptor(description=description, read_only=True)


class EmulatedRobot:
    """The ROS side of the drive: ros2_control's nodes, the loop, the executor thread.

    Parameters
    ----------
    drive
        The cycle (its configuration decides names, topics and rates).
    context
        An initialized rclpy context.
    realtime_problems
        What :func:`hilc_core.realtime.configure_realtime` could not apply (logged).
    stop
        Set (by a signal handler, another thread) to end :meth:`run` at its next cycle.
    """

    def __init__(
        self,
        drive: DriveCycle,
        context: Context,
        realtime_problems: Sequence[str] = (),
        stop: threading.Event | None = None,
    ) -> None:
        self.drive = drive
        robot = drive.robot
        self.robot = robot
        self.context = context
        self._stop = stop if stop is not None else threading.Event()
        self._closing = False
        cm = Node(CONTROLLER_MANAGER, context=context)
        jsb = Node(JOINT_STATE_BROADCASTER, context=context)
        controller = Node(robot.command_controller, context=context)
        self.nodes = (cm, jsb, controller)
        self.log = cm.get_logger()  # type: ignore[no-untyped-call]
        cm.declare_parameter(
            "update_rate",
            round(robot.update_rate),
            _read_only("controller manager loop rate [Hz]"),
        )
        cm.declare_parameter(
            f"{JOINT_STATE_BROADCASTER}.type", BROADCASTER_TYPE, _read_only("controller type")
        )
        cm.declare_parameter(
            f"{robot.command_controller}.type", CONTROLLER_TYPE, _read_only("controller type")
        )
        controller.declare_parameter(
            "joints",
            list(drive.controller_joints),
            _read_only("the joints of the commands' data, in order"),
        )
        controller.declare_parameter(
            "interface_name", "effort", _read_only("the command interface")
        )
        qos = QoSProfile(  # type: ignore[no-untyped-call]
            history=HistoryPolicy.KEEP_LAST,
            depth=robot.state_qos_depth,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        self._pub_state = jsb.create_publisher(JointState, robot.state_topic, qos)
        self._pub_truth = cm.create_publisher(JointState, GROUND_TRUTH_TOPIC, qos)
        self._sub = controller.create_subscription(
            Float64MultiArray,
            "~/commands",
            lambda _msg: None,
            qos,
            callback_group=_NoExecutorGroup(),
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False),
        )
        self._controller_log = controller.get_logger()  # type: ignore[no-untyped-call]
        self._ignored_logged = 0
        controller.create_timer(LOG_THROTTLE_S, self._log_ignored)
        names = list(drive.names)
        self._state_msg = JointState(name=names)
        self._truth_msg = JointState(name=names)
        self.ticks = TickRecorder(RECORDED_CYCLES, drive.period_ns, ring=True)
        self._costs = array("q", bytes(8 * RECORDED_CYCLES))
        self.executor = SingleThreadedExecutor(context=context)
        for node in self.nodes:
            self.executor.add_node(node)
        self._thread = threading.Thread(
            target=self._spin, name="emulated_robot_executor", daemon=True
        )
        for problem in realtime_problems:
            self.log.warning(f"real time: {problem}")

    @property
    def state_topic(self) -> str:
        """The resolved name of the state topic."""
        return str(self._pub_state.topic_name)

    @property
    def command_topic(self) -> str:
        """The resolved name of the command topic."""
        return str(self._sub.topic_name)

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # the context shut down under it: the process is ending
            if not self._closing:
                raise

    def _log_ignored(self) -> None:
        """The forward_command_controller's throttled error, from the executor's thread."""
        c = self.drive.counters
        new = c.commands_ignored - self._ignored_logged
        if new <= 0:
            return
        self._ignored_logged = c.commands_ignored
        size = self.drive.last_ignored_size
        got = f"{size} value(s)" if size >= 0 else "a value that is not finite"
        self._controller_log.error(
            f"ignored {new} command(s) on {self.command_topic}: expected "
            f"{self.drive.n_commands} finite value(s), one per joint of "
            f"{list(self.drive.controller_joints)}, the last got {got} "
            f"({c.commands_ignored} ignored so far)"
        )

    def stop(self) -> None:
        """End the loop at its next cycle (safe from a signal handler or another thread)."""
        self._stop.set()

    def run(self) -> None:
        """The controller manager's loop, in the calling thread, until :meth:`stop`,
        ``duration``, or the orchestrator that started the process is gone.

        The executor's thread (parameter services, the throttled error log) starts here.
        """
        drive = self.drive
        robot = self.robot
        period = drive.period_ns
        n_cycles = round(robot.duration * robot.update_rate) if robot.duration > 0.0 else -1
        clock = robot.stamp_source == "clock"
        sleeper = AbsoluteSleeper()
        take = self._sub.handle.take_message
        msg_type = Float64MultiArray
        receive = drive.receive
        publish_state = self._pub_state.publish
        publish_truth = self._pub_truth.publish
        state_msg, truth_msg = self._state_msg, self._truth_msg
        state_stamp, truth_stamp = state_msg.header.stamp, truth_msg.header.stamp
        ticks = self.ticks
        costs = self._costs
        counters = drive.counters
        wall_now, mono_now = time.time_ns, time.monotonic_ns
        stopping = self._stop.is_set
        self._thread.start()
        self.log.info(self.describe())
        c = 0
        with gc_paused() if robot.realtime.gc_off else contextlib.nullcontext():
            # Cycle 0 one period from now (after gc_paused's collection); its wall time is
            # read against the same instant.
            mono0 = mono_now() + period
            drive.start(wall_now() + (mono0 - mono_now()))
            # grid: arrivals (system clock) move to the cycles' time base with the clocks'
            # offset of the cycle (the two clocks drift apart over a long run)
            to_grid = drive.start_ns - mono0
            while c != n_cycles and not stopping():
                deadline = mono0 + c * period
                sleeper.sleep_until(deadline)
                woke = mono_now()
                behind = (woke - deadline) // period
                if behind > 0:
                    # Late by whole periods: those cycles did not happen, the plant did not
                    # wait (ros2_control's loop, catching up, would publish them back to
                    # back, stamps in the past; a real plant has moved on). Never more than
                    # the run has left.
                    if n_cycles >= 0:
                        behind = min(behind, n_cycles - c - 1)
                    for _ in range(behind):
                        drive.skip()
                    c += behind
                    deadline += behind * period
                ticks.record(woke, deadline)
                if woke - deadline > period // 2:
                    counters.late_cycles += 1
                clock_ns = wall_now() if clock else None
                cycle_ns = clock_ns if clock_ns is not None else drive.cycle_time_ns(c)
                got = take(msg_type, False)
                if got is not None:
                    shift = 0 if clock else mono_now() - wall_now() + to_grid
                    while got is not None:
                        # rmw's reception time (system clock); without one: just before now
                        received = got[1].get("received_timestamp")
                        receive(got[0].data, received + shift if received else cycle_ns - 1)
                        got = take(msg_type, False)
                state = drive.read(clock_ns)
                sec, nanosec = divmod(state.stamp_ns, 1_000_000_000)
                if state.publish:
                    state_stamp.sec, state_stamp.nanosec = sec, nanosec
                    state_msg.position = state.position
                    state_msg.velocity = state.velocity
                    state_msg.effort = state.effort
                    publish_state(state_msg)
                truth_stamp.sec, truth_stamp.nanosec = sec, nanosec
                truth_msg.position = state.true_position
                truth_msg.velocity = state.true_velocity
                publish_truth(truth_msg)
                drive.write()
                costs[c % RECORDED_CYCLES] = mono_now() - woke
                c += 1
                if c % ORPHAN_CHECK_CYCLES == 0 and orphaned():
                    self.log.warning("the process that started this one is gone: stopping")
                    break

    def describe(self) -> str:
        """One line: what runs, where, with which imperfections."""
        d, r = self.drive, self.robot
        imperfections = [
            f"{name} {value:g}"
            for name, value in (
                ("stamp_jitter", r.stamp_jitter),
                ("drop_rate", r.drop_rate),
                ("command_latency", r.command_latency),
            )
            if value > 0.0
        ]
        return (
            f"emulated ros2_control robot: {d.n_joints} joint(s) {list(d.names)}, update_rate "
            f"{r.update_rate:g} Hz, state on {self.state_topic}, commands on "
            f"{self.command_topic} for {list(d.controller_joints)}, stamps {r.stamp_source}, "
            f"imperfections: {', '.join(imperfections) or 'none'}"
        )

    def cycle_costs_us(self) -> list[float]:
        """The recorded cycles' cost (wake-up to the end of the write) [us], oldest first."""
        n = min(self.drive.counters.cycles, RECORDED_CYCLES)
        start = self.drive.counters.cycles % RECORDED_CYCLES if n == RECORDED_CYCLES else 0
        data = self._costs[start:n] + self._costs[:start] if start else self._costs[:n]
        return [v * 1e-3 for v in data]

    def summary(self) -> str:
        """The end-of-run line: cycles, late ones, drops, commands, torque, costs."""
        c = self.drive.counters
        costs = sorted(self.cycle_costs_us())
        ticks = self.ticks.summary()
        cost = (
            f"cycle cost p50 {costs[len(costs) // 2]:.0f} us, max {costs[-1]:.0f} us"
            if costs
            else "no cycle"
        )
        return (
            f"{c.cycles} cycles, {c.late_cycles} late, {c.skipped_cycles} skipped (lateness p99 "
            f"{float(ticks.get('late_p99_ms', 0.0)):.3f} ms, max "
            f"{float(ticks.get('late_max_ms', 0.0)):.3f} ms), {c.dropped_states} states dropped; "
            f"commands: {c.commands_received} received, {c.commands_applied} applied, "
            f"{c.commands_missing} missing, {c.commands_ignored} ignored, "
            f"{c.commands_superseded} superseded; max |torque| {c.max_torque:.4g} N m; {cost}"
        )

    def close(self) -> None:
        """Stop the executor thread and destroy the nodes."""
        self._closing = True
        self.executor.shutdown(timeout_sec=2.0)
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for node in self.nodes:
            node.destroy_node()  # type: ignore[no-untyped-call]


# ----------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``emulated_robot``; returns the exit code (2: a bad configuration).

    As a console script (``argv`` None) the process ends here with ``os._exit`` once
    everything is released, as hilc's nodes do: the interpreter's exit-time teardown of
    rclpy once kept a node alive after SIGINT.
    """
    code = _life(list(sys.argv[1:] if argv is None else argv), own_process=argv is None)
    if argv is None:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _life(argv: list[str], own_process: bool) -> int:
    own, ros = rosargs.split(argv)
    parser = _Parser(
        prog=PROG,
        description=help_text(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="ROS arguments follow --ros-args (--params-file FILE, -p name:=value, "
        "-r __ns:=/rig1).",
    )
    parser.parse_args(own)
    stop = threading.Event()
    # A signal only asks the loop to end: the nodes are released after it, never in the
    # middle of a publish (a KeyboardInterrupt can land anywhere, in rclpy's conversions).
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        return _run(ros, stop, own_process)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run(ros: list[str], stop: threading.Event, own_process: bool) -> int:
    try:
        config = drive_configuration(ros)
        drive = DriveCycle(config.common, config.sim, config.robot)
    except ConfigError as exc:
        return _fail("invalid configuration", exc)
    die_with_parent()
    # DDS discovery multicasts on every interface by default; keep it on loopback unless
    # the user chose otherwise (hilc_ros.protocol.network does this for hilc's nodes,
    # and a drive's side may not import it).
    if not os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    rt = config.robot.realtime
    problems: list[str] = []
    # Before rclpy.init: the DDS threads rcl starts inherit the policy and the affinity.
    report = configure_realtime(
        rt.priority or None,
        set(rt.cpus) or None,
        rt.lock_memory,
        scope="process",
        warn=problems.append,
    )
    context = Context()
    try:
        rclpy.init(
            args=[PROG, *config.rcl_args],
            context=context,
            signal_handler_options=SignalHandlerOptions.NO,
        )
    except Exception as exc:  # rcl's RCLError: what drive_configuration does not foresee
        return _fail("invalid ROS arguments", str(exc).split(", at /", 1)[0])
    robot: EmulatedRobot | None = None
    code = EXIT_OK
    try:
        robot = EmulatedRobot(drive, context, problems, stop)
        if config.disturbance_removed:
            robot.log.info(
                "joint_sim.motor_disturbance forced off: it is a torque in trial time and a "
                "drive knows no trials"
            )
        if abs(drive.period_ns * 1e-9 - config.common.dt) > 1e-12:
            robot.log.warning(
                f"update_rate {config.robot.update_rate:g} Hz is not 1/dt (/** dt = "
                f"{config.common.dt:g} s): a controller sampling at dt will refuse this robot"
            )
        robot.log.info(f"real time: {report}")
        robot.run()
        robot.log.info(f"stopped: {robot.summary()}")
    except ConfigError as exc:
        code = _fail("invalid configuration", exc)
    finally:
        if own_process:  # a hang below must not outlive the deadline
            faulthandler.dump_traceback_later(TEARDOWN_DEADLINE_S, exit=True)
        if robot is not None:
            robot.close()
        try_shutdown(context=context)
        if own_process:
            faulthandler.cancel_dump_traceback_later()
    return code


__all__ = [
    "CONTROLLER_MANAGER",
    "GROUND_TRUTH_TOPIC",
    "JOINT_STATE_BROADCASTER",
    "PROG",
    "CycleState",
    "DriveConfig",
    "DriveCounters",
    "DriveCycle",
    "EmulatedRobot",
    "drive_configuration",
    "help_text",
    "main",
]
