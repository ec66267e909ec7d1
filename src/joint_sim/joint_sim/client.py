# rclpy ships py.typed but leaves much of its API unannotated.
# mypy: disable-error-code="no-untyped-call"
"""A minimal lockstep client of the ``joint_sim`` node, for tests, benchmarks and scripts.

:class:`LockstepClient` answers every ``joint_sim/motor_encoder`` sample k with a torque
labelled ``sample=<k>`` (k from the header stamp, ``k dt``) and records what the node
published. The torque comes from a :data:`TorqueLaw`: a predetermined array (open loop)
or a function of the sample and the motor reading (closed loop).
"""

from __future__ import annotations

import array
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from hilc_core.types import FloatArray
from hilc_ros.framework import make_executor
from hilc_ros.protocol import cdr, labels, names, stamps
from hilc_ros.protocol.qos import topic_profile
from numpy.typing import NDArray
from rclpy.context import Context
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, UInt32
from std_srvs.srv import Trigger

#: Period of resending an unanswered ``reset`` [s] (see :meth:`LockstepClient.call`).
RESEND_RESET_S = 1.0
# No default QoS-event handlers: fewer waitables, a cheaper executor iteration.
_NO_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
_NO_SUB_EVENTS = SubscriptionEventCallbacks(use_default_callbacks=False)
#: Closed-loop torque law: (trial sample index i, motor reading [rad]) -> torques [N m].
TorqueLaw = Callable[[int, list[float]], list[float]]


@dataclass
class ClientTrial:
    """What the client saw in one trial; arrays (n_joints, n_samples) unless noted.

    Attributes
    ----------
    stamps_ns
        Header stamps of the motor samples [ns], (n_samples,).
    motor, load
        Encoder readings [rad].
    true_motor, true_load, true_motor_velocity, true_load_velocity
        Ground truth [rad], [rad/s] (empty if not recorded).
    torque
        The torques sent [N m] (NaN for a command of the wrong length).
    done
        The ``trial_done`` count, or None if it never came.
    wall_time
        Wall time from ``start_trial`` to ``trial_done`` [s].
    """

    stamps_ns: NDArray[np.int64]
    motor: FloatArray
    load: FloatArray
    true_motor: FloatArray
    true_load: FloatArray
    true_motor_velocity: FloatArray
    true_load_velocity: FloatArray
    torque: FloatArray
    done: int | None
    wall_time: float


class LockstepClient(Node):
    """Drive the simulator in lockstep from one process.

    Parameters
    ----------
    n_joints
        Number of joints.
    dt
        T [s], to turn header stamps into sample indices.
    record
        Also record the load encoder and the ground truth.
    name
        Node name.
    executor
        ``events`` or ``single_threaded`` (:func:`hilc_ros.framework.make_executor`).
    context
        The rclpy context (default: the global one).

    Attributes
    ----------
    diagnostics
        Key-value pairs of the last ``/diagnostics`` status from the simulator.
    answering
        Answer the samples (default); False records them without answering.
    """

    def __init__(
        self,
        n_joints: int,
        dt: float,
        *,
        record: bool = True,
        name: str = "joint_sim_lockstep_client",
        executor: str = "events",
        context: Context | None = None,
    ) -> None:
        super().__init__(
            name,
            context=context,
            parameter_overrides=[Parameter("start_type_description_service", value=False)],
        )
        self.n_joints = n_joints
        self._dt_ns = stamps.dt_ns(dt)
        qos = topic_profile(names.MOTOR_ENCODER)
        events = topic_profile(names.TRIAL_DONE)
        self._law: TorqueLaw = lambda i, motor: [0.0] * n_joints
        self._torque_pub = self.create_publisher(
            Float64MultiArray, names.TORQUE_COMMAND, qos, event_callbacks=_NO_EVENTS
        )
        # serialized fast path for the hot loop, if it agrees with rclpy here
        self._raw = cdr.usable()
        self._motor_sub = self.create_subscription(
            JointState,
            names.MOTOR_ENCODER,
            self._on_motor_raw if self._raw else self._on_motor,
            qos,
            event_callbacks=_NO_SUB_EVENTS,
            raw=self._raw,
        )
        self._record = record
        self.answering = True
        if record:
            self.create_subscription(
                JointState, names.LOAD_ENCODER, self._on_load, qos, event_callbacks=_NO_SUB_EVENTS
            )
            self.create_subscription(
                JointState, names.GROUND_TRUTH, self._on_truth, qos, event_callbacks=_NO_SUB_EVENTS
            )
        self.create_subscription(
            UInt32, names.TRIAL_DONE, self._on_done, events, event_callbacks=_NO_SUB_EVENTS
        )
        self.create_subscription(
            DiagnosticArray,
            names.DIAGNOSTICS,
            self._on_diagnostics,
            events,
            event_callbacks=_NO_SUB_EVENTS,
        )
        self._reset = self.create_client(Trigger, names.RESET)
        self._start = self.create_client(Trigger, names.START_TRIAL)
        self._msg = Float64MultiArray()
        self._dim = MultiArrayDimension(
            label=labels.label(labels.SAMPLE, 0), size=n_joints, stride=n_joints
        )
        self._msg.layout.dim = [self._dim]
        self._executor = make_executor(executor == "events", context)
        self._executor.add_node(self)
        self._t0 = time.monotonic()
        self._clear()

    def _clear(self) -> None:
        self.diagnostics: dict[str, str] = {}
        self._stamps: list[int] = []
        self._motor: list[list[float]] = []
        self._load: list[list[float]] = []
        self._truth_pos: list[list[float]] = []
        self._truth_vel: list[list[float]] = []
        self._sent: list[list[float]] = []
        self._torque_sent: Sequence[float] = ()
        self._done: int | None = None
        #: Samples the simulator published again (answered again, recorded once).
        self.resent = 0

    # ------------------------------------------------------------------ callbacks
    def _on_motor(self, msg: JointState) -> None:
        stamp = msg.header.stamp
        self._answer(stamp.sec * 1_000_000_000 + stamp.nanosec, msg.position.tolist())

    def _on_motor_raw(self, data: bytes) -> None:
        ns, motor = cdr.parse_joint_state(data)
        self._answer(ns, motor)

    def _answer(self, ns: int, motor: list[float]) -> None:
        if self._stamps and ns == self._stamps[-1] and motor == self._motor[-1]:
            # the simulator resent a sample (lockstep_resend): the same command again
            self.resent += 1
            if self.answering:
                self._publish_command(ns, self._torque_sent)
            return
        i = len(self._motor)
        torque = self._law(i, motor)
        self._torque_sent = torque
        if self.answering:
            self._publish_command(ns, torque)
        self._stamps.append(ns)
        self._motor.append(motor)
        # a deliberately malformed command (wrong length) is recorded as NaN
        self._sent.append(
            list(torque) if len(torque) == self.n_joints else [math.nan] * self.n_joints
        )

    def _publish_command(self, ns: int, torque: Sequence[float]) -> None:
        label = labels.label(labels.SAMPLE, round(ns / self._dt_ns))
        if self._raw:
            self._torque_pub.publish(cdr.serialize_float64_multiarray(label, list(torque)))
        else:
            self._dim.label = label
            self._msg.data = array.array("d", torque)
            self._torque_pub.publish(self._msg)

    def _on_load(self, msg: JointState) -> None:
        self._load.append(msg.position.tolist())

    def _on_truth(self, msg: JointState) -> None:
        self._truth_pos.append(msg.position.tolist())
        self._truth_vel.append(msg.velocity.tolist())

    def _on_done(self, msg: UInt32) -> None:
        self._done = int(msg.data)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.split(": ")[0].endswith("/" + names.JOINT_SIM):
                self.diagnostics = {kv.key: kv.value for kv in status.values}

    def publish_serialized(self, data: bytes) -> None:
        """Publish bytes as a serialized torque command (to test malformed input)."""
        self._torque_pub.publish(data)

    def publish_raw(self, data: list[float], label: str) -> None:
        """Publish one torque command as given (to test how the simulator treats it)."""
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=label, size=len(data), stride=len(data))]
        msg.data = array.array("d", data)
        self._torque_pub.publish(msg)

    # ------------------------------------------------------------------ API
    def spin_for(self, seconds: float) -> None:
        """Process callbacks for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._executor.spin_once(timeout_sec=max(0.0, min(0.05, end - time.monotonic())))

    def wait_for_sim(self, timeout: float = 20.0) -> bool:
        """Wait until the node's services and topics are matched both ways."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            ready = (
                self._reset.service_is_ready()
                and self._start.service_is_ready()
                and self._torque_pub.get_subscription_count() > 0
                and self._motor_sub.get_publisher_count() > 0
            )
            if ready:
                return True
            self.spin_for(0.05)
        return False

    def call(self, which: str, timeout: float = 10.0) -> Trigger.Response:
        """Call ``"reset"`` or ``"start"``; raises TimeoutError if no answer comes.

        An unanswered ``reset`` is sent again every :data:`RESEND_RESET_S`: right after
        discovery a reply can be lost (the client sees the service once its request
        reaches the server, before the reply path is matched), and a repeated reset is
        harmless. ``start`` is sent once: a repeat would be refused if the first one had
        started the trial.
        """
        client = self._reset if which == "reset" else self._start
        futures = [client.call_async(Trigger.Request())]
        end = time.monotonic() + timeout
        resend_at = time.monotonic() + RESEND_RESET_S
        while time.monotonic() < end:
            done = next((f for f in futures if f.done()), None)
            if done is not None:
                for other in futures:
                    if other is not done:
                        client.remove_pending_request(other)
                response: Trigger.Response = done.result()
                return response
            if which == "reset" and time.monotonic() >= resend_at:
                futures.append(client.call_async(Trigger.Request()))
                resend_at += RESEND_RESET_S
            self._executor.spin_once(timeout_sec=0.05)
        for f in futures:
            client.remove_pending_request(f)
        raise TimeoutError(f"no answer from {which} within {timeout} s")

    def run_trial(
        self,
        law: TorqueLaw | FloatArray,
        *,
        reset: bool = True,
        timeout: float = 60.0,
    ) -> ClientTrial:
        """Reset (optionally), start a trial and answer every sample until ``trial_done``.

        Parameters
        ----------
        law
            (n_joints, n_samples) torques [N m], column i for the trial's sample i, or a
            :data:`TorqueLaw`.
        reset
            Call ``/joint_sim/reset`` first.
        timeout
            Wall-time limit [s].

        Raises
        ------
        TimeoutError
            If the trial does not end in time.
        RuntimeError
            If a service refuses.
        """
        self.begin_trial(law, reset=reset)
        return self.finish_trial(timeout)

    def begin_trial(self, law: TorqueLaw | FloatArray, *, reset: bool = True) -> None:
        """Set the torque law, reset (optionally) and start a trial; see :meth:`run_trial`."""
        if callable(law):
            self._law = law
        else:
            columns = np.asarray(law, dtype=float).T.tolist()
            self._law = lambda i, motor: columns[i] if i < len(columns) else columns[-1]
        self._clear()
        if reset:
            answer = self.call("reset")
            if not answer.success:
                raise RuntimeError(f"reset refused: {answer.message}")
        self._t0 = time.monotonic()
        answer = self.call("start")
        if not answer.success:
            raise RuntimeError(f"start_trial refused: {answer.message}")

    def finish_trial(self, timeout: float = 60.0) -> ClientTrial:
        """Answer samples until ``trial_done``; see :meth:`run_trial`."""
        end = self._t0 + timeout
        while self._done is None and time.monotonic() < end:
            self._executor.spin_once(timeout_sec=0.05)
        wall = time.monotonic() - self._t0
        if self._done is None:
            raise TimeoutError(f"no trial_done within {timeout} s ({len(self._motor)} samples)")
        if self._record:  # the last load/truth messages may still be in flight
            settle = time.monotonic() + 5.0
            n = len(self._motor)
            while (len(self._load) < n or len(self._truth_pos) < n) and (time.monotonic() < settle):
                self._executor.spin_once(timeout_sec=0.05)
        return self._result(wall)

    def _result(self, wall: float) -> ClientTrial:
        n = self.n_joints

        def cols(rows: list[list[float]], width: int) -> FloatArray:
            if not rows:
                return np.zeros((width, 0))
            return np.array(rows, dtype=float).T

        pos = cols(self._truth_pos, 2 * n)
        vel = cols(self._truth_vel, 2 * n)
        return ClientTrial(
            stamps_ns=np.array(self._stamps, dtype=np.int64),
            motor=cols(self._motor, n),
            load=cols(self._load, n),
            true_motor=pos[0::2],
            true_load=pos[1::2],
            true_motor_velocity=vel[0::2],
            true_load_velocity=vel[1::2],
            torque=cols(self._sent, n),
            done=self._done,
            wall_time=wall,
        )

    def destroy_node(self) -> None:
        """Destroy the node and its executor."""
        self._executor.remove_node(self)
        self._executor.shutdown(timeout_sec=1.0)
        super().destroy_node()


__all__ = ["ClientTrial", "LockstepClient", "TorqueLaw"]
