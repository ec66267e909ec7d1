"""Every name of the hilc graph: nodes, topics, services, joint-name conventions.

Topic and service names are *relative*: they resolve in the namespace of the node that
uses them, so one graph runs under ``/`` and two rigs on one DDS domain run under, say,
``/rig1`` and ``/rig2`` (``--ros-args -r __ns:=/rig1``) without crosstalk. The only
absolute name is ``/diagnostics``, where ROS's diagnostic tools (the aggregator,
rqt_robot_monitor) look; each status names its node's fully qualified name.

:data:`TOPICS` and :data:`SERVICES` are the protocol's table (docs/PROTOCOL.md): the
message type, the QoS kind and the publisher (or server) of every name. Nothing outside
:mod:`hilc_ros.protocol` spells a name.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

# ---------------------------------------------------------------------------- nodes
#: Default node names (each also the name of its section of the parameter file).
JOINT_SIM = "joint_sim"
CONTROLLER = "controller"
RECORDER = "recorder"
LEARNER = "learner"
NODES: tuple[str, ...] = (JOINT_SIM, CONTROLLER, RECORDER, LEARNER)
#: Who publishes the trial permits: the tool that drives the graph (run_trials, experiment,
#: identify), not a node of its own.
ORCHESTRATOR = "orchestrator"

# ---------------------------------------------------------------------------- topics
MOTOR_ENCODER = "joint_sim/motor_encoder"
LOAD_ENCODER = "joint_sim/load_encoder"
GROUND_TRUTH = "joint_sim/ground_truth"
TRIAL_DONE = "joint_sim/trial_done"
TORQUE_COMMAND = "controller/torque_command"
ARMED_TRIAL = "controller/armed_trial"
TRIAL_WINDOW = "controller/trial_window"
DRIVE_STATUS = "controller/drive_status"
STOP = "controller/stop"
NEXT_TRIAL = "learner/next_trial"
TRIAL_RECORDED = "recorder/trial_recorded"
TRIAL_PERMIT = "orchestrator/trial_permit"
DIAGNOSTICS = "/diagnostics"

# ---------------------------------------------------------------------------- services
RESET = "joint_sim/reset"
START_TRIAL = "joint_sim/start_trial"
RECORD_START = "recorder/start"
RECORD_STOP = "recorder/stop"


class Qos(Enum):
    """The protocol's three QoS kinds (profiles: :mod:`hilc_ros.protocol.qos`)."""

    #: RELIABLE, VOLATILE, KEEP_LAST with a whole trial of history: one message per sample.
    SAMPLE = "sample"
    #: RELIABLE, VOLATILE, KEEP_LAST 100: events and status.
    EVENT = "event"
    #: RELIABLE, TRANSIENT_LOCAL, KEEP_LAST 1: the latest value reaches late joiners.
    LATCHED = "latched"


@dataclass(frozen=True)
class Topic:
    """One topic of the protocol.

    Attributes
    ----------
    name
        Relative name (absolute for ``/diagnostics``).
    msgtype
        ROS 2 message type, ``package/msg/Name``.
    qos
        Its QoS kind.
    publisher
        The node that publishes it.
    meaning
        One line: what a message says.
    """

    name: str
    msgtype: str
    qos: Qos
    publisher: str
    meaning: str


@dataclass(frozen=True)
class Service:
    """One service of the protocol (all ``std_srvs/srv/Trigger``)."""

    name: str
    server: str
    meaning: str
    srvtype: str = "std_srvs/srv/Trigger"


JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
STRING = "std_msgs/msg/String"

#: The protocol's topics, by name.
TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic(
            MOTOR_ENCODER,
            JOINT_STATE,
            Qos.SAMPLE,
            JOINT_SIM,
            "motor angle per joint [rad] (names <joint>/motor), stamped with the sample",
        ),
        Topic(
            LOAD_ENCODER,
            JOINT_STATE,
            Qos.SAMPLE,
            JOINT_SIM,
            "load angle per joint [rad] (names <joint>/load); recorded, never fed back",
        ),
        Topic(
            GROUND_TRUTH,
            JOINT_STATE,
            Qos.SAMPLE,
            JOINT_SIM,
            "SIMULATION ONLY: true angles and velocities (names <joint>/motor, <joint>/load)",
        ),
        Topic(
            TRIAL_DONE,
            "std_msgs/msg/UInt32",
            Qos.EVENT,
            JOINT_SIM,
            "a trial ended; data = the number of samples published",
        ),
        Topic(
            TORQUE_COMMAND,
            FLOAT64_MULTI_ARRAY,
            Qos.SAMPLE,
            CONTROLLER,
            "motor torque per joint [N m]; label sample=<k>: the sample it answers",
        ),
        Topic(
            ARMED_TRIAL,
            "std_msgs/msg/UInt32",
            Qos.LATCHED,
            CONTROLLER,
            "the trial whose arrays the controller holds for its next trial start",
        ),
        Topic(
            TRIAL_WINDOW,
            STRING,
            Qos.EVENT,
            CONTROLLER,
            "drive: a trial's window, trial=<id> event=start|end|abort|failed with the drive "
            "stamps that bound it (the controller numbers a drive's samples itself)",
        ),
        Topic(
            DRIVE_STATUS,
            STRING,
            Qos.LATCHED,
            CONTROLLER,
            "drive: ok | <what was checked>, or error | <one line>: whether the drive's "
            "stream and command controller are what the mapping says",
        ),
        Topic(
            STOP,
            STRING,
            Qos.EVENT,
            ORCHESTRATOR,
            "stop run=<token>: end the running trial at once and hold (any mode; signed)",
        ),
        Topic(
            NEXT_TRIAL,
            FLOAT64_MULTI_ARRAY,
            Qos.LATCHED,
            LEARNER,
            "the next trial's arrays [signal, joint, sample]; label trial=<id>",
        ),
        Topic(
            TRIAL_RECORDED,
            "std_msgs/msg/String",
            Qos.LATCHED,
            RECORDER,
            "absolute path of a finished trial's bag directory",
        ),
        Topic(
            TRIAL_PERMIT,
            "std_msgs/msg/String",
            Qos.LATCHED,
            ORCHESTRATOR,
            "trial=<id> run=<token>: the one trial the run's orchestrator lets joint_sim "
            "(with a drive: the controller) start next (once)",
        ),
        Topic(
            DIAGNOSTICS,
            "diagnostic_msgs/msg/DiagnosticArray",
            Qos.EVENT,
            "every node",
            "each node's status (OK, WARN, ERROR, STALE) and counters",
        ),
    )
}

#: The protocol's services, by name.
SERVICES: dict[str, Service] = {
    s.name: s
    for s in (
        Service(RESET, JOINT_SIM, "put the plant at rest for the next trial"),
        Service(START_TRIAL, JOINT_SIM, "publish the trial's samples (refused while one runs)"),
        Service(RECORD_START, RECORDER, "open the bag of the trial of the latest arrays"),
        Service(RECORD_STOP, RECORDER, "close an open bag early (not announced)"),
    )
}

#: Suffixes of the per-joint names of the motor-side and load-side readings.
MOTOR_SIDE = "motor"
LOAD_SIDE = "load"


def side_names(joint_names: Sequence[str], side: str) -> list[str]:
    """The reading names of one side: ``<joint>/motor`` or ``<joint>/load``.

    The motor angle is N times the load angle: the two readings of a joint never share a
    name (a tool plotting ``joint1`` must not mix them).
    """
    return [f"{j}/{side}" for j in joint_names]


def truth_names(joint_names: Sequence[str]) -> list[str]:
    """Names of a ground-truth message: ``<joint>/motor``, ``<joint>/load`` per joint."""
    return [f"{j}/{side}" for j in joint_names for side in (MOTOR_SIDE, LOAD_SIDE)]


def node_topics(node: str) -> tuple[list[Topic], list[Topic], list[Service]]:
    """What ``node`` publishes, subscribes to and serves (for its ``--help``)."""
    published = [t for t in TOPICS.values() if t.publisher in (node, "every node")]
    served = [s for s in SERVICES.values() if s.server == node]
    subscribed = [TOPICS[name] for name in SUBSCRIPTIONS.get(node, ())]
    return published, subscribed, served


#: Who subscribes to what (the graph's edges; the controller never sees the load side).
SUBSCRIPTIONS: dict[str, tuple[str, ...]] = {
    JOINT_SIM: (TORQUE_COMMAND, TRIAL_PERMIT),
    CONTROLLER: (MOTOR_ENCODER, NEXT_TRIAL, TRIAL_PERMIT, STOP),
    RECORDER: (
        MOTOR_ENCODER,
        LOAD_ENCODER,
        GROUND_TRUTH,
        TORQUE_COMMAND,
        TRIAL_DONE,
        NEXT_TRIAL,
        TRIAL_WINDOW,
    ),
    LEARNER: (TRIAL_RECORDED,),
}


__all__ = [
    "ARMED_TRIAL",
    "CONTROLLER",
    "DIAGNOSTICS",
    "DRIVE_STATUS",
    "GROUND_TRUTH",
    "JOINT_SIM",
    "LEARNER",
    "LOAD_ENCODER",
    "LOAD_SIDE",
    "MOTOR_ENCODER",
    "MOTOR_SIDE",
    "NEXT_TRIAL",
    "NODES",
    "ORCHESTRATOR",
    "RECORDER",
    "RECORD_START",
    "RECORD_STOP",
    "RESET",
    "SERVICES",
    "START_TRIAL",
    "STOP",
    "STRING",
    "SUBSCRIPTIONS",
    "TOPICS",
    "TORQUE_COMMAND",
    "TRIAL_DONE",
    "TRIAL_PERMIT",
    "TRIAL_RECORDED",
    "TRIAL_WINDOW",
    "Qos",
    "Service",
    "Topic",
    "node_topics",
    "side_names",
    "truth_names",
]
