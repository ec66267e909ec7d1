# rclpy ships py.typed but leaves much of its API unannotated.
# mypy: disable-error-code="no-untyped-call"
"""The protocol's QoS profiles, in rclpy form and in the form a bag records them.

Every topic is RELIABLE. Three kinds (:class:`hilc_ros.protocol.names.Qos`):

* per-sample topics keep a whole trial of history (``n_samples + 100``): a RELIABLE
  KEEP_LAST writer drops the samples its readers have not acknowledged beyond its depth,
  and a recorder that stalls for 100 samples (70 ms at lockstep speed on a loaded
  machine) must lose none;
* events and status: KEEP_LAST 100, VOLATILE;
* latched values (the next trial's arrays, the last bag): TRANSIENT_LOCAL, depth 1, so
  that a node that starts later still gets the latest one; their readers keep 100
  (:func:`reader_profile`).
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos as BagQos
from rosbags.interfaces import (
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from .names import TOPICS, Qos

#: History of the event topics, and the margin of the per-sample topics over a trial.
DEPTH = 100
#: rmw's "infinite" duration (2^63 - 1 ns) as rosbag2 writes it in metadata.yaml.
INFINITE = QosTime(9_223_372_036, 854_775_807)


def depth(kind: Qos, n_samples: int) -> int:
    """The history depth of a QoS kind for trials of ``n_samples`` samples."""
    if kind is Qos.LATCHED:
        return 1
    if kind is Qos.SAMPLE:
        return n_samples + DEPTH
    return DEPTH


def profile(kind: Qos, n_samples: int = 0) -> QoSProfile:
    """The rclpy QoS profile of a kind (``n_samples``: the trial length, per-sample kind)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth(kind, n_samples),
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL
        if kind is Qos.LATCHED
        else DurabilityPolicy.VOLATILE,
    )


def topic_profile(topic: str, n_samples: int = 0) -> QoSProfile:
    """The rclpy QoS profile of a protocol topic."""
    return profile(TOPICS[topic].qos, n_samples)


def reader_profile(topic: str, n_samples: int = 0) -> QoSProfile:
    """The QoS profile of a subscription to a protocol topic.

    A latched topic's readers keep :data:`DEPTH` messages, not one: a writer stores one
    for late joiners, but a reader of depth 1 loses a message it has not taken yet to the
    next one, and anyone on the domain can publish there (a burst of strangers' arrays
    right after the learner's would evict the learner's before the node checked any).
    Compatible with every writer of the topic (depth is no part of QoS matching).
    """
    qos = topic_profile(topic, n_samples)
    if TOPICS[topic].qos is Qos.LATCHED:
        qos.depth = DEPTH
    return qos


def drive_profile(reliable: bool, n_samples: int = 0) -> QoSProfile:
    """The QoS of hilc's readers of a drive's topics and of its command writer.

    VOLATILE and KEEP_LAST with a trial of history, as the per-sample topics; RELIABLE
    (it matches ros2_control's SystemDefaultsQoS writers and lets the DDS repair a lost
    sample) unless the drive publishes best effort, which a reliable reader would not
    match (``drive.reliable: false``).
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth(Qos.SAMPLE, n_samples),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def bag_profile(topic: str, n_samples: int) -> BagQos:
    """What a bag's metadata records as the offered QoS of a protocol topic's publisher.

    DDS discovery does not carry a writer's history and depth (rmw reports UNKNOWN, 0), so
    a recorder states the protocol's, which ``ros2 bag play`` then offers again.
    """
    kind = TOPICS[topic].qos if topic in TOPICS else Qos.SAMPLE  # a drive's: per sample
    return BagQos(
        QosHistory.KEEP_LAST,
        depth(kind, n_samples),
        QosReliability.RELIABLE,
        QosDurability.TRANSIENT_LOCAL if kind is Qos.LATCHED else QosDurability.VOLATILE,
        INFINITE,
        INFINITE,
        QosLiveliness.AUTOMATIC,
        INFINITE,
        False,
    )


def duration_to_qos_time(nanoseconds: int) -> QosTime:
    """A duration [ns] as metadata's ``{sec, nsec}`` (2^63 - 1 ns is rmw's infinity)."""
    sec, nsec = divmod(int(nanoseconds), 1_000_000_000)
    return QosTime(sec, nsec)


def offered_profile(observed: QoSProfile, topic: str, n_samples: int) -> BagQos:
    """A discovered publisher's QoS (from the graph) as a bag records it.

    The observed reliability, durability, deadline, lifespan and liveliness are kept;
    history and depth, which discovery does not carry, come from the protocol.
    """
    protocol = bag_profile(topic, n_samples)
    history = QosHistory.__members__.get(observed.history.name, QosHistory.UNKNOWN)
    depth_ = int(observed.depth)
    if history in (QosHistory.UNKNOWN, QosHistory.SYSTEM_DEFAULT) or depth_ == 0:
        history, depth_ = protocol.history, protocol.depth
    return BagQos(
        history,
        depth_,
        QosReliability.__members__.get(observed.reliability.name, QosReliability.UNKNOWN),
        QosDurability.__members__.get(observed.durability.name, QosDurability.UNKNOWN),
        duration_to_qos_time(observed.deadline.nanoseconds),
        duration_to_qos_time(observed.lifespan.nanoseconds),
        QosLiveliness.__members__.get(observed.liveliness.name, QosLiveliness.UNKNOWN),
        duration_to_qos_time(observed.liveliness_lease_duration.nanoseconds),
        bool(observed.avoid_ros_namespace_conventions),
    )


__all__ = [
    "DEPTH",
    "INFINITE",
    "bag_profile",
    "depth",
    "drive_profile",
    "duration_to_qos_time",
    "offered_profile",
    "profile",
    "topic_profile",
]
