"""Trial bags: one rosbag2 directory per trial, MCAP storage, metadata version 9.

Writing (the recorder, and :func:`write_trial` for tests and tools) stores every message
as the CDR bytes that arrived, timestamped with the *simulation* time of the sample it
belongs to, so a bag sorts by sample and ``ros2 bag play`` replays the trial in order:

* encoders and ground truth: their ``header.stamp`` (t_k = k T);
* torque commands: the stamp of the sample they answer (the ``sample=<k>`` label); a
  command without a label (the controller's watchdog, real-time mode) gets the stamp of
  the latest motor sample the recorder had seen;
* ``/hilc/next_trial``: t = 0 (the trial start); ``/joint_sim/trial_done``: the last
  sample, ``(n - 1) T``.

The trial id, the sample time, the trial length and the joint names are also stored in
the bag's ``custom_data`` (``metadata.yaml``, keys ``hilc.*``), but the reader takes the
trial id from the recorded ``/hilc/next_trial`` itself, so a bag copied without its custom
data (rosbag2 version 8, other tools) still reads.

Reading (:func:`read_trial`, used by the learner and the replay) deserializes with rclpy
and parses layouts only through :mod:`hilc_ros.messages`; it aligns every signal by sample
index, reports missing and duplicated samples per topic, and raises :class:`BagError`
with a message that says what is wrong. It opens the bag read-only and never changes it.
"""

from __future__ import annotations

import json
import math
import struct
from collections import Counter
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from hilc_core.ilc import Feedforward, TrialData
from numpy.typing import NDArray
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt32

from . import messages

MOTOR_TOPIC = "/joint_sim/motor_encoder"
LOAD_TOPIC = "/joint_sim/load_encoder"
TORQUE_TOPIC = "/hilc/torque_command"
TRIAL_DONE_TOPIC = "/joint_sim/trial_done"
NEXT_TRIAL_TOPIC = "/hilc/next_trial"
GROUND_TRUTH_TOPIC = "/joint_sim/ground_truth"

#: ROS 2 message type of every topic a trial bag holds.
MSGTYPES: dict[str, str] = {
    MOTOR_TOPIC: "sensor_msgs/msg/JointState",
    LOAD_TOPIC: "sensor_msgs/msg/JointState",
    TORQUE_TOPIC: "std_msgs/msg/Float64MultiArray",
    TRIAL_DONE_TOPIC: "std_msgs/msg/UInt32",
    NEXT_TRIAL_TOPIC: "std_msgs/msg/Float64MultiArray",
    GROUND_TRUTH_TOPIC: "sensor_msgs/msg/JointState",
}
#: Topics every trial bag records (ground truth is optional).
RECORDED_TOPICS: tuple[str, ...] = (
    MOTOR_TOPIC,
    LOAD_TOPIC,
    TORQUE_TOPIC,
    TRIAL_DONE_TOPIC,
    NEXT_TRIAL_TOPIC,
)
#: The per-sample signals a trial needs, each with one message per sample.
SAMPLE_TOPICS: tuple[str, ...] = (MOTOR_TOPIC, LOAD_TOPIC, TORQUE_TOPIC)

#: Keys of the bag's custom data (all values are strings, as rosbag2 requires).
KEY_TRIAL_ID = "hilc.trial_id"
KEY_SAMPLE_TIME = "hilc.dt"
KEY_N_SAMPLES = "hilc.n_samples"
KEY_JOINT_NAMES = "hilc.joint_names"
KEY_CLOSED_BY = "hilc.closed_by"
KEY_MISSING = "hilc.missing"

#: rmw's "infinite" duration (2^63 - 1 ns) as rosbag2 writes it in metadata.yaml.
INFINITE = QosTime(9_223_372_036, 854_775_807)
#: Depth of the protocol's publishers (docs/PROTOCOL.md).
PROTOCOL_DEPTH = 100

_NS = 1_000_000_000

#: Per-joint values: a sequence or a 1-D array.
Values = Sequence[float] | NDArray[np.float64]


class BagError(ValueError):
    """A bag cannot be written or read as a trial; the message says which bag and why."""


# ----------------------------------------------------------------------------- QoS
def make_qos(
    *,
    depth: int = PROTOCOL_DEPTH,
    transient_local: bool = False,
    history: QosHistory = QosHistory.KEEP_LAST,
    reliability: QosReliability = QosReliability.RELIABLE,
    deadline: QosTime = INFINITE,
    lifespan: QosTime = INFINITE,
    liveliness: QosLiveliness = QosLiveliness.AUTOMATIC,
    liveliness_lease_duration: QosTime = INFINITE,
) -> Qos:
    """A rosbags QoS profile (what ``offered_qos_profiles`` lists for a publisher)."""
    return Qos(
        history,
        depth,
        reliability,
        QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        deadline,
        lifespan,
        liveliness,
        liveliness_lease_duration,
        False,
    )


def protocol_qos(topic: str) -> Qos:
    """The QoS the protocol's publisher of ``topic`` offers (docs/PROTOCOL.md).

    RELIABLE, KEEP_LAST 100, VOLATILE; ``/hilc/next_trial`` is TRANSIENT_LOCAL, depth 1.
    """
    if topic == NEXT_TRIAL_TOPIC:
        return make_qos(depth=1, transient_local=True)
    return make_qos()


def duration_to_qos_time(nanoseconds: int) -> QosTime:
    """A duration [ns] as metadata's ``{sec, nsec}`` (2^63 - 1 ns is rmw's infinity)."""
    sec, nsec = divmod(int(nanoseconds), _NS)
    return QosTime(sec, nsec)


# ----------------------------------------------------------------------------- CDR
def stamp_ns(sec: int, nanosec: int) -> int:
    """A ``builtin_interfaces/Time`` in integer nanoseconds."""
    return sec * _NS + nanosec


def joint_state_stamp_ns(raw: bytes | memoryview) -> int:
    """``header.stamp`` [ns] of a serialized ``sensor_msgs/JointState``, without decoding it.

    The header is the message's first field, so the stamp (int32 sec, uint32 nanosec) sits
    right after the 4-byte CDR encapsulation header; reading 8 bytes costs far less than
    deserializing the message, which matters at several thousand messages per second.
    Unknown encapsulations are deserialized instead.
    """
    if len(raw) >= 12 and raw[0] == 0 and raw[1] in (0, 1):
        sec, nanosec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
        return stamp_ns(sec, nanosec)
    msg = deserialize_message(bytes(raw), JointState)
    return stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)


def torque_sample(raw: bytes | memoryview) -> int | None:
    """The sample a serialized ``/hilc/torque_command`` answers, or None if unlabeled."""
    return messages.answered_sample(deserialize_message(bytes(raw), Float64MultiArray))


def encoder_cdr(k: int, positions: Values, names: Sequence[str], period_ns: int) -> bytes:
    """A serialized encoder message (``sensor_msgs/JointState``) of sample ``k``."""
    msg = JointState()
    msg.header.stamp = messages.stamp_of(k, period_ns)
    msg.name = list(names)
    msg.position = [float(x) for x in positions]
    return bytes(serialize_message(msg))


def ground_truth_cdr(
    k: int,
    motor: Values,
    load: Values,
    joint_names: Sequence[str],
    period_ns: int,
) -> bytes:
    """A serialized ``/joint_sim/ground_truth`` message: names ``<joint>/motor``, ``/load``."""
    msg = JointState()
    msg.header.stamp = messages.stamp_of(k, period_ns)
    msg.name = [f"{j}/{side}" for j in joint_names for side in ("motor", "load")]
    msg.position = [float(x) for m, q in zip(motor, load, strict=True) for x in (m, q)]
    return bytes(serialize_message(msg))


def torque_cdr(k: int | None, torque: Values) -> bytes:
    """A serialized ``/hilc/torque_command`` answering sample ``k`` (None: unlabeled)."""
    arr = np.asarray(torque, dtype=float)
    msg = messages.torque_message(arr.size)
    messages.set_torque(msg, arr, k)
    return bytes(serialize_message(msg))


def feedforward_cdr(ff: Feedforward) -> bytes:
    """A serialized ``/hilc/next_trial`` message of a trial's arrays."""
    return bytes(serialize_message(messages.pack_feedforward(ff)))


def trial_done_cdr(n: int) -> bytes:
    """A serialized ``/joint_sim/trial_done`` (the number of samples published)."""
    return bytes(serialize_message(UInt32(data=int(n))))


def trial_done_stamp_ns(n: int, period_ns: int) -> int:
    """Bag timestamp of ``trial_done`` after ``n`` samples: the last sample's stamp."""
    return max(n - 1, 0) * period_ns


# ----------------------------------------------------------------------------- writing
def bag_path(output_dir: str | Path, trial_id: int) -> Path:
    """The bag directory of a trial: ``<output_dir>/trial_<id:03d>``."""
    return Path(output_dir) / f"trial_{trial_id:03d}"


def trial_custom_data(
    trial_id: int, dt: float, n_samples: int, joint_names: Sequence[str]
) -> dict[str, str]:
    """The ``hilc.*`` custom data of a trial bag."""
    return {
        KEY_TRIAL_ID: str(trial_id),
        KEY_SAMPLE_TIME: repr(float(dt)),
        KEY_N_SAMPLES: str(n_samples),
        KEY_JOINT_NAMES: json.dumps(list(joint_names)),
    }


@cache
def _typestore() -> Any:
    # Only for the connections' message definitions and type hashes (the data is the
    # CDR that rclpy serialized); Jazzy's, to match what a Jazzy ros2 bag would write.
    return get_typestore(Stores.ROS2_JAZZY)


class TrialBagWriter:
    """Write one trial bag (rosbag2 directory, MCAP storage, metadata version 9).

    Parameters
    ----------
    path
        The bag directory; it must not exist.
    custom_data
        ``metadata.yaml`` custom data (see :func:`trial_custom_data`).
    topics
        The topics to record; each gets a connection even if no message comes.
    qos
        Offered QoS profiles per topic; topics not listed get :func:`protocol_qos`.

    Raises
    ------
    BagError
        If the directory exists or cannot be created.
    """

    def __init__(
        self,
        path: str | Path,
        custom_data: Mapping[str, str],
        topics: Iterable[str] = RECORDED_TOPICS,
        qos: Mapping[str, Sequence[Qos]] | None = None,
    ) -> None:
        self.path = Path(path)
        qos = qos or {}
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
            for key, value in custom_data.items():
                self._writer.set_custom_data(key, value)
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise BagError(f"{self.path}: cannot create the bag ({exc})") from None
        self._connections: dict[str, Any] = {}
        for topic in topics:
            profiles = list(qos.get(topic) or [protocol_qos(topic)])
            self._connections[topic] = self._writer.add_connection(
                topic, MSGTYPES[topic], typestore=_typestore(), offered_qos_profiles=profiles
            )
        self.counts: dict[str, int] = dict.fromkeys(self._connections, 0)
        self.closed = False

    @property
    def topics(self) -> tuple[str, ...]:
        """The recorded topics."""
        return tuple(self._connections)

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message of ``topic`` at bag time ``timestamp_ns``."""
        self._writer.write(self._connections[topic], timestamp_ns, data)
        self.counts[topic] += 1

    def close(self, custom_data: Mapping[str, str] | None = None) -> None:
        """Write the summary and ``metadata.yaml`` (adding ``custom_data``) and close."""
        if self.closed:
            return
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, value)
        self._writer.close()
        self.closed = True


def write_trial(
    path: str | Path,
    data: TrialData,
    feedforward: Feedforward,
    dt: float,
    joint_names: Sequence[str],
    *,
    true_motor: NDArray[np.float64] | None = None,
    true_load: NDArray[np.float64] | None = None,
    samples: Mapping[str, Iterable[int]] | None = None,
    topics: Collection[str] | None = None,
    trial_done: int | None = None,
    custom_data: Mapping[str, str] | None = None,
) -> Path:
    """Write a trial's arrays as the recorder would have recorded them.

    Parameters
    ----------
    path
        The bag directory to create.
    data
        Motor, load and torque arrays ``(n_joints, n_samples)``; ``data.trial_id`` is the
        id written to the custom data.
    feedforward
        The arrays in use (written once as ``/hilc/next_trial`` at t = 0).
    dt
        T [s].
    joint_names
        One name per joint.
    true_motor, true_load
        Ground truth; ``/joint_sim/ground_truth`` is written if both are given.
    samples
        Per topic, the sample indices to write, each as often as listed (default: every
        sample once): leave some out for a truncated bag, repeat some for duplicates.
    topics
        The topics to write (default: all, ground truth if given); leave one out for a
        bag without it (not even a connection).
    trial_done
        The ``trial_done`` count (default n_samples).
    custom_data
        Replaces :func:`trial_custom_data` (e.g. to fake another trial's metadata).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    BagError
        If the arrays do not have one row per joint and the same length.
    """
    motor, load, torque = (np.asarray(a, dtype=float) for a in (data.motor, data.load, data.torque))
    n_joints = len(joint_names)
    shapes = {a.shape for a in (motor, load, torque)}
    if len(shapes) != 1 or motor.ndim != 2 or motor.shape[0] != n_joints:
        raise BagError(
            f"{path}: expected motor, load and torque of shape (n_joints={n_joints}, n), got "
            f"{motor.shape}, {load.shape}, {torque.shape}"
        )
    n = motor.shape[1]
    period_ns = messages.sample_period_ns(dt)
    build: dict[str, Callable[[int], bytes]] = {
        MOTOR_TOPIC: lambda k: encoder_cdr(k, motor[:, k], joint_names, period_ns),
        LOAD_TOPIC: lambda k: encoder_cdr(k, load[:, k], joint_names, period_ns),
    }
    if true_motor is not None and true_load is not None:
        tm, tl = np.asarray(true_motor, dtype=float), np.asarray(true_load, dtype=float)
        build[GROUND_TRUTH_TOPIC] = lambda k: ground_truth_cdr(
            k, tm[:, k], tl[:, k], joint_names, period_ns
        )
    build[TORQUE_TOPIC] = lambda k: torque_cdr(k, torque[:, k])
    wanted = list(topics) if topics is not None else [*RECORDED_TOPICS, *build]
    wanted = list(dict.fromkeys(wanted))
    if GROUND_TRUTH_TOPIC in wanted and GROUND_TRUTH_TOPIC not in build:
        raise BagError(f"{path}: {GROUND_TRUTH_TOPIC} requested without true_motor/true_load")
    repeats = {topic: Counter(ks) for topic, ks in (samples or {}).items()}
    writer = TrialBagWriter(
        path,
        custom_data
        if custom_data is not None
        else trial_custom_data(data.trial_id, dt, n, joint_names),
        wanted,
    )
    try:
        if NEXT_TRIAL_TOPIC in wanted:
            writer.write(NEXT_TRIAL_TOPIC, 0, feedforward_cdr(feedforward))
        # Interleaved by sample, in the order the recorder receives them in lockstep.
        for k in range(n):
            for topic, message in build.items():
                if topic in wanted:
                    for _ in range(repeats[topic][k] if topic in repeats else 1):
                        writer.write(topic, k * period_ns, message(k))
        if TRIAL_DONE_TOPIC in wanted:
            done = n if trial_done is None else trial_done
            writer.write(
                TRIAL_DONE_TOPIC, trial_done_stamp_ns(done, period_ns), trial_done_cdr(done)
            )
    finally:
        writer.close()
    return Path(path)


# ----------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class TopicAlignment:
    """How one topic's messages mapped onto the trial's samples.

    Attributes
    ----------
    topic
        The topic.
    messages
        Messages read.
    missing
        Sample indices without a message.
    duplicated
        Sample indices with more than one (identical) message.
    unlabeled
        Torque commands without a ``sample=<k>`` label (watchdog zeros), not aligned.
    """

    topic: str
    messages: int
    missing: tuple[int, ...] = ()
    duplicated: tuple[int, ...] = ()
    unlabeled: int = 0


@dataclass(frozen=True)
class AlignmentReport:
    """Missing and duplicated samples of every per-sample topic of a bag."""

    topics: tuple[TopicAlignment, ...]

    def __getitem__(self, topic: str) -> TopicAlignment:
        for t in self.topics:
            if t.topic == topic:
                return t
        raise KeyError(topic)

    @property
    def n_missing(self) -> int:
        """Missing samples over all topics."""
        return sum(len(t.missing) for t in self.topics)

    @property
    def n_duplicated(self) -> int:
        """Duplicated samples over all topics."""
        return sum(len(t.duplicated) for t in self.topics)

    def summary(self) -> str:
        """One line per topic with something to report ('' if none)."""
        lines = []
        for t in self.topics:
            parts = []
            if t.missing:
                parts.append(f"{len(t.missing)} missing (first {t.missing[0]})")
            if t.duplicated:
                parts.append(f"{len(t.duplicated)} duplicated (first {t.duplicated[0]})")
            if t.unlabeled:
                parts.append(f"{t.unlabeled} unlabeled")
            if parts:
                lines.append(f"{t.topic}: {', '.join(parts)}")
        return "\n".join(lines)


@dataclass(frozen=True)
class RecordedTrial:
    """One trial as read from its bag.

    Attributes
    ----------
    path
        The bag directory.
    trial_id
        The trial's id (from the recorded ``/hilc/next_trial``).
    data
        Measured motor and load angles [rad] and commanded torque [N m], each
        ``(n_joints, n_samples)``, column k = sample k.
    feedforward
        The arrays the trial ran with.
    true_motor, true_load
        Ground truth angles [rad] ``(n_joints, n_samples)`` (NaN where a sample is
        missing), or None if the bag has none.
    alignment
        Missing and duplicated samples per topic.
    trial_done
        The ``trial_done`` count, or None if the bag has none.
    custom_data
        The bag's custom metadata.
    """

    path: Path
    trial_id: int
    data: TrialData
    feedforward: Feedforward
    true_motor: NDArray[np.float64] | None
    true_load: NDArray[np.float64] | None
    alignment: AlignmentReport
    trial_done: int | None = None
    custom_data: Mapping[str, str] = field(default_factory=dict)


class _Signal:
    """One per-sample signal being aligned: values by sample index, duplicates checked."""

    def __init__(self, path: Path, topic: str, rows: int, n_samples: int) -> None:
        self.path, self.topic = path, topic
        self.values = np.full((rows, n_samples), np.nan)
        self.seen = np.zeros(n_samples, dtype=bool)
        self.duplicated: set[int] = set()
        self.messages = 0
        self.unlabeled = 0

    def put(self, k: int, values: Values) -> None:
        self.messages += 1
        n = self.seen.size
        if not 0 <= k < n:
            raise BagError(
                f"{self.path}: {self.topic} has sample {k}, outside the trial's 0..{n - 1}: "
                f"the bag holds a trial of another length (n_samples = {n} expected; "
                "check trajectory.duration and dt)"
            )
        column = np.asarray(values, dtype=float)
        if column.size != self.values.shape[0]:
            raise BagError(
                f"{self.path}: {self.topic} sample {k}: expected {self.values.shape[0]} "
                f"value(s), got {column.size}"
            )
        if self.seen[k]:
            # Compare bit patterns so that a repeated NaN counts as the same value.
            if column.tobytes() != self.values[:, k].tobytes():
                raise BagError(
                    f"{self.path}: {self.topic} sample {k} is recorded twice with different "
                    f"values ({self.values[:, k].tolist()} and {column.tolist()})"
                )
            self.duplicated.add(k)
            return
        self.values[:, k] = column
        self.seen[k] = True

    def count_unlabeled(self) -> None:
        self.messages += 1
        self.unlabeled += 1

    def missing(self) -> tuple[int, ...]:
        return tuple(int(k) for k in np.flatnonzero(~self.seen))

    def alignment(self) -> TopicAlignment:
        return TopicAlignment(
            self.topic,
            self.messages,
            self.missing(),
            tuple(sorted(self.duplicated)),
            self.unlabeled,
        )


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` of a bag's ``metadata.yaml``.

    Raises
    ------
    BagError
        If the directory or its metadata is missing or unreadable.
    """
    path = Path(path)
    meta = path / "metadata.yaml"
    if not path.is_dir():
        raise BagError(f"{path}: no such bag directory")
    try:
        doc = yaml.safe_load(meta.read_text())
    except FileNotFoundError:
        raise BagError(f"{path}: not a rosbag2 bag (no metadata.yaml)") from None
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"{path}: cannot read metadata.yaml ({exc})") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{path}: metadata.yaml has no rosbag2_bagfile_information")
    return info


def _custom_data(path: Path, info: Mapping[str, Any]) -> dict[str, str]:
    custom = info.get("custom_data") or {}
    if not isinstance(custom, dict):
        raise BagError(f"{path}: metadata.yaml custom_data is not a mapping")
    return {str(k): str(v) for k, v in custom.items()}


def _check_custom(path: Path, custom: Mapping[str, str], n_samples: int, dt: float) -> None:
    """Refuse a bag whose recorded sample time or length differs from the caller's."""
    if KEY_SAMPLE_TIME in custom:
        try:
            recorded = float(custom[KEY_SAMPLE_TIME])
        except ValueError:
            raise BagError(f"{path}: custom data {KEY_SAMPLE_TIME} is not a number") from None
        if not math.isclose(recorded, dt, rel_tol=1e-12, abs_tol=0.0):
            raise BagError(f"{path}: recorded with sample time {recorded} s, expected {dt} s")
    if KEY_N_SAMPLES in custom and custom[KEY_N_SAMPLES] != str(n_samples):
        raise BagError(
            f"{path}: recorded a trial of {custom[KEY_N_SAMPLES]} samples, expected "
            f"{n_samples} (arrays of the wrong length)"
        )


def _messages(path: Path) -> Iterator[tuple[str, int, bytes]]:
    """(topic, timestamp, raw) of every message, errors of the storage as BagError."""
    try:
        with Reader(path) as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
            for topic, msgtype in topics.items():
                if topic in MSGTYPES and msgtype != MSGTYPES[topic]:
                    raise BagError(
                        f"{path}: {topic} has type {msgtype}, expected {MSGTYPES[topic]}"
                    )
            for connection, timestamp, raw in reader.messages():
                yield connection.topic, timestamp, raw
    except BagError:
        raise
    # A storage file cut short (a crash mid-write) surfaces from the MCAP reader as any
    # of these; the caller must get one error type with the bag's name.
    except (ReaderError, OSError, EOFError, KeyError, IndexError, ValueError, struct.error) as exc:
        raise BagError(
            f"{path}: cannot read the bag's storage ({type(exc).__name__}: {exc})"
        ) from None


def read_trial(
    path: str | Path,
    n_joints: int,
    n_samples: int,
    dt: float,
    *,
    expected_trial_id: int | None = None,
    allow_missing: bool = False,
) -> RecordedTrial:
    """Read a trial bag and align its signals by sample index.

    Parameters
    ----------
    path
        The bag directory.
    n_joints, n_samples, dt
        What the trial must have (``CommonParams``).
    expected_trial_id
        If given, a bag of another trial is an error.
    allow_missing
        Accept missing samples (left NaN, and listed in the alignment report) instead of
        raising. Ground-truth samples may always be missing (NaN): nothing learns from them.

    Returns
    -------
    RecordedTrial
        The aligned trial.

    Raises
    ------
    BagError
        If the bag or its metadata is missing or unreadable; a required topic
        (motor, load encoder, torque command, next_trial) has no message; samples are
        missing (unless ``allow_missing``) or duplicated with different values; a message
        has the wrong number of values or an off-grid stamp; the arrays have the wrong
        length; or it holds another trial than ``expected_trial_id``.
    """
    path = Path(path)
    custom = _custom_data(path, read_metadata(path))
    _check_custom(path, custom, n_samples, dt)
    period_ns = messages.sample_period_ns(dt)
    signals = {
        MOTOR_TOPIC: _Signal(path, MOTOR_TOPIC, n_joints, n_samples),
        LOAD_TOPIC: _Signal(path, LOAD_TOPIC, n_joints, n_samples),
        TORQUE_TOPIC: _Signal(path, TORQUE_TOPIC, n_joints, n_samples),
    }
    # Ground truth rows: the joints' motor angles, then their load angles.
    truth = _Signal(path, GROUND_TRUTH_TOPIC, 2 * n_joints, n_samples)
    feedforwards: list[Feedforward] = []
    trial_done: int | None = None

    for topic, _timestamp, raw in _messages(path):
        try:
            if topic in (MOTOR_TOPIC, LOAD_TOPIC):
                msg = deserialize_message(raw, JointState)
                k = _sample_of(path, topic, msg.header.stamp, period_ns)
                signals[topic].put(k, msg.position)
            elif topic == TORQUE_TOPIC:
                cmd = deserialize_message(raw, Float64MultiArray)
                label = messages.answered_sample(cmd)
                if label is None:
                    signals[topic].count_unlabeled()
                else:
                    signals[topic].put(label, cmd.data)
            elif topic == NEXT_TRIAL_TOPIC:
                msg = deserialize_message(raw, Float64MultiArray)
                feedforwards.append(messages.unpack_feedforward(msg, n_joints, n_samples))
            elif topic == TRIAL_DONE_TOPIC:
                trial_done = int(deserialize_message(raw, UInt32).data)
            elif topic == GROUND_TRUTH_TOPIC:
                msg = deserialize_message(raw, JointState)
                k = _sample_of(path, topic, msg.header.stamp, period_ns)
                truth.put(k, _truth_column(path, k, list(msg.name), list(msg.position)))
        except messages.MessageError as exc:
            raise BagError(f"{path}: {topic}: {exc}") from None
        except (RuntimeError, TypeError) as exc:  # rclpy's errors for undecodable CDR
            raise BagError(f"{path}: {topic}: cannot decode a message ({exc})") from None

    feedforward = _the_feedforward(path, feedforwards)
    trial_id = feedforward.trial_id
    if KEY_TRIAL_ID in custom and custom[KEY_TRIAL_ID] != str(trial_id):
        raise BagError(
            f"{path}: metadata says trial {custom[KEY_TRIAL_ID]} but the recorded "
            f"{NEXT_TRIAL_TOPIC} is trial {trial_id}"
        )
    if expected_trial_id is not None and trial_id != expected_trial_id:
        raise BagError(f"{path}: holds trial {trial_id}, expected trial {expected_trial_id}")

    for topic, signal in signals.items():
        if signal.messages == 0:
            raise BagError(f"{path}: no {topic} messages (the bag lacks the topic)")
        if topic == TORQUE_TOPIC and not signal.seen.any():
            raise BagError(
                f"{path}: none of the {signal.unlabeled} {topic} messages carries a "
                "'sample=<k>' label, so torques cannot be aligned with samples (a real-time "
                "mode bag?)"
            )
    truncated = [
        f"{topic} has {int(s.seen.sum())} of {n_samples} samples ({len(m)} missing, "
        f"first missing sample index {m[0]})"
        for topic, s in signals.items()
        if (m := s.missing())
    ]
    if truncated and not allow_missing:
        raise BagError(f"{path}: truncated bag: " + "; ".join(truncated))

    has_truth = truth.messages > 0
    report = AlignmentReport(
        tuple(s.alignment() for s in signals.values()) + ((truth.alignment(),) if has_truth else ())
    )
    data = TrialData(
        trial_id,
        signals[MOTOR_TOPIC].values,
        signals[LOAD_TOPIC].values,
        signals[TORQUE_TOPIC].values,
    )
    return RecordedTrial(
        path=path,
        trial_id=trial_id,
        data=data,
        feedforward=feedforward,
        true_motor=truth.values[:n_joints] if has_truth else None,
        true_load=truth.values[n_joints:] if has_truth else None,
        alignment=report,
        trial_done=trial_done,
        custom_data=custom,
    )


def _sample_of(path: Path, topic: str, stamp: Any, period_ns: int) -> int:
    try:
        return messages.sample_of(stamp, period_ns)
    except messages.MessageError as exc:
        raise BagError(f"{path}: {topic}: off the sample grid: {exc}") from None


def _truth_column(path: Path, k: int, names: list[str], position: list[float]) -> list[float]:
    """Motor angles then load angles of a ground-truth message, picked by name suffix."""
    if len(position) != len(names):
        raise BagError(
            f"{path}: {GROUND_TRUTH_TOPIC} sample {k}: {len(names)} names but "
            f"{len(position)} positions"
        )
    motor = [p for n, p in zip(names, position, strict=True) if n.endswith("/motor")]
    load = [p for n, p in zip(names, position, strict=True) if n.endswith("/load")]
    if len(motor) != len(load):
        raise BagError(
            f"{path}: {GROUND_TRUTH_TOPIC} sample {k}: {len(motor)} '<joint>/motor' but "
            f"{len(load)} '<joint>/load' names ({names})"
        )
    return motor + load


def _the_feedforward(path: Path, feedforwards: list[Feedforward]) -> Feedforward:
    """The one set of arrays a bag records (a repeat of the same message is harmless)."""
    if not feedforwards:
        raise BagError(
            f"{path}: no {NEXT_TRIAL_TOPIC} message, so the trial's id and arrays are unknown"
        )
    first = feedforwards[0]
    for other in feedforwards[1:]:
        if (
            other.trial_id != first.trial_id
            or not np.array_equal(other.motor_reference, first.motor_reference)
            or not np.array_equal(other.torque, first.torque)
        ):
            raise BagError(
                f"{path}: {len(feedforwards)} different {NEXT_TRIAL_TOPIC} messages "
                f"(trials {sorted({f.trial_id for f in feedforwards})}); a bag holds one trial"
            )
    return first
