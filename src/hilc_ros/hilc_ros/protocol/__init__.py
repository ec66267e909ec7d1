"""The hilc protocol: what the nodes and the tools say to each other, in one place.

Names (relative, under the graph's namespace), QoS profiles (rclpy's and a bag's),
labels, stamps and sample indices, message packing and unpacking, and the serialized
fast path of the per-sample messages with its start-up self-check. It imports neither
the simulator nor the nodes; nothing outside it spells a topic name or builds a QoS.
docs/PROTOCOL.md is its prose.

Importing it keeps DDS discovery on loopback unless the user chose otherwise
(:func:`~hilc_ros.protocol.network.configure_ros_network`): DDS reads the variable when
rclpy initializes, and every hilc node and tool imports this package first.
"""

from .network import configure_ros_network, session_domain_id

configure_ros_network()

from . import cdr, labels, names, qos, stamps  # noqa: E402
from .errors import MessageError  # noqa: E402
from .messages import (  # noqa: E402
    answered_sample,
    command_label,
    command_label_of,
    encoder_message,
    feedforward_trial_id,
    pack_feedforward,
    set_torque,
    torque_message,
    unpack_feedforward,
)
from .names import SERVICES, TOPICS, Qos, side_names, truth_names  # noqa: E402
from .stamps import dt_ns, sample_of, sample_of_ns, stamp_ns, stamp_of  # noqa: E402
from .trajectory import desired_from_joint_trajectory  # noqa: E402

__all__ = [
    "SERVICES",
    "TOPICS",
    "MessageError",
    "Qos",
    "answered_sample",
    "cdr",
    "command_label",
    "command_label_of",
    "configure_ros_network",
    "desired_from_joint_trajectory",
    "dt_ns",
    "encoder_message",
    "feedforward_trial_id",
    "labels",
    "names",
    "pack_feedforward",
    "qos",
    "sample_of",
    "sample_of_ns",
    "session_domain_id",
    "set_torque",
    "side_names",
    "stamp_ns",
    "stamp_of",
    "stamps",
    "torque_message",
    "truth_names",
    "unpack_feedforward",
]
