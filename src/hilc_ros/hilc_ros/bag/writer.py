"""Writing trial bags: the recorder's writer, and :func:`write_trial` for tests and tools.

Every message is stored as the exact CDR that arrived (without the bytes rclpy may
append, :func:`hilc_ros.protocol.cdr.exact`), timestamped with the trial time
of the sample it belongs to (:mod:`hilc_ros.protocol.stamps`), so a bag sorts by sample
and ``ros2 bag play`` replays the trial in order:

* encoders and ground truth: their ``header.stamp`` (``k dt``);
* torque commands: the stamp of the sample they answer (the ``sample=<k>`` label); a
  command that answers no sample (the controller's watchdog) gets the stamp of the latest
  motor sample the recorder had seen;
* ``learner/next_trial``: t = 0 (the trial start); ``joint_sim/trial_done``: the last
  sample, ``(n - 1) dt``.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections import Counter
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from hilc_core.ilc import Feedforward, TrialData
from hilc_core.types import FloatArray
from rclpy.serialization import serialize_message
from rosbags.interfaces import Qos
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt32

from ..protocol import cdr, names, stamps
from ..protocol.messages import (
    command_label_of,
    encoder_message,
    pack_feedforward,
    set_torque,
    torque_message,
)
from ..protocol.qos import bag_profile
from .errors import BagError
from .layout import KEY_CLOSED_BY, KEY_SHA256, RECORDED_TOPICS, resolve, trial_custom_data
from .mcap import McapStream

#: Per-joint values: a sequence or a 1-D array.
Values = Sequence[float] | FloatArray


@cache
def _typestore() -> Any:
    # Only for the message definitions and type hashes; Jazzy's, as a Jazzy ros2 bag has.
    return get_typestore(Stores.ROS2_JAZZY)


class TrialBagWriter:
    """Write one trial bag (rosbag2 directory, MCAP storage, metadata version 9).

    Crash-safe: ``metadata.yaml`` is written first, marked open (custom data
    ``hilc.closed_by: open``), and the MCAP file is written in small flushed chunks
    (:mod:`.mcap`), so that a recorder killed mid-trial leaves a bag that
    :func:`hilc_ros.bag.read_trial` recognizes as incomplete and can still read. On
    :meth:`close` the metadata is rewritten as rosbag2 writes it (``ros_distro: jazzy``,
    message counts, offered QoS, type hashes) with the storage file's SHA-256
    (``hilc.sha256``), which the reader verifies. Messages are stored as exact CDR
    (:func:`hilc_ros.protocol.cdr.exact`).

    Parameters
    ----------
    path
        The bag directory; it must not exist.
    custom_data
        ``metadata.yaml`` custom data (:func:`hilc_ros.bag.layout.trial_custom_data`).
    topics
        The protocol topics to record (relative names); each gets a connection even if no
        message comes.
    n_samples
        Samples per trial (the per-sample topics' history depth in the offered QoS).
    namespace
        The graph's namespace: topics are recorded under their resolved names.
    qos
        Offered QoS profiles per topic; topics not listed get the protocol's.
    msgtypes
        The message type of each topic outside the protocol (a drive's, under its own
        absolute name), e.g. ``{"/joint_states": "sensor_msgs/msg/JointState"}``.

    Raises
    ------
    BagError
        If the directory exists or cannot be created (a full disk: nothing is left).
    """

    def __init__(
        self,
        path: str | Path,
        custom_data: Mapping[str, str],
        topics: Iterable[str] = RECORDED_TOPICS,
        *,
        n_samples: int,
        namespace: str = "/",
        qos: Mapping[str, Sequence[Qos]] | None = None,
        msgtypes: Mapping[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        qos = qos or {}
        self.custom_data = dict(custom_data)
        self._storage = self.path / f"{self.path.name}.mcap"
        self._topics: dict[str, tuple[str, str, str, list[Qos]]] = {}
        for topic in topics:
            msgtype = names.TOPICS[topic].msgtype if topic in names.TOPICS else ""
            msgtype = (msgtypes or {}).get(topic, msgtype)
            if not msgtype:
                raise BagError(f"{topic}: not a protocol topic, and no message type given")
            profiles = list(qos.get(topic) or [bag_profile(topic, n_samples)])
            self._topics[topic] = (resolve(namespace, topic), msgtype, _rihs01(msgtype), profiles)
        self._channels: dict[str, int] = {}
        self.closed = False
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.mkdir()
        except OSError as exc:
            raise BagError(f"{self.path}: cannot create the bag ({exc})") from None
        try:
            self._stream = McapStream(self._storage, f"hilc {_LIBRARY}")
            schemas: dict[str, int] = {}
            for topic, (resolved, msgtype, rihs01, profiles) in self._topics.items():
                if msgtype not in schemas:
                    schemas[msgtype] = self._stream.add_schema(msgtype, "ros2msg", _msgdef(msgtype))
                self._channels[topic] = self._stream.add_channel(
                    resolved,
                    schemas[msgtype],
                    "cdr",
                    {
                        "offered_qos_profiles": yaml.safe_dump(
                            _qos_dicts(profiles), default_flow_style=False, sort_keys=False
                        ).strip(),
                        "topic_type_hash": rihs01,
                    },
                )
            self._write_metadata({**self.custom_data, KEY_CLOSED_BY: OPEN}, atomic=False)
        except OSError as exc:
            self._abort_creation()
            raise BagError(f"{self.path}: cannot create the bag ({_os_error(exc)})") from None
        self.counts: dict[str, int] = dict.fromkeys(self._channels, 0)

    def _abort_creation(self) -> None:
        # A bag that could not even be started holds nothing: leave no trace of it.
        with contextlib.suppress(AttributeError):
            self._stream.abort()
        for f in (self._storage, self.path / "metadata.yaml"):
            with contextlib.suppress(OSError):
                f.unlink()
        with contextlib.suppress(OSError):
            self.path.rmdir()

    @property
    def topics(self) -> tuple[str, ...]:
        """The recorded protocol topics."""
        return tuple(self._channels)

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message of ``topic`` at bag time ``timestamp_ns``.

        Raises
        ------
        BagError
            If the storage cannot be written (a full disk): the bag is then closed as it
            is, marked open (incomplete), and takes no more messages.
        """
        if self.closed:
            raise BagError(f"{self.path}: the bag is closed")
        try:
            self._stream.write(
                self._channels[topic], timestamp_ns, cdr.exact(data, self._topics[topic][1])
            )
        except OSError as exc:
            self._stream.abort()
            self.closed = True
            raise BagError(
                f"{self.path}: cannot write the bag ({_os_error(exc)}); it is left as it "
                "is, marked incomplete"
            ) from None
        self.counts[topic] += 1

    def close(self, custom_data: Mapping[str, str] | None = None) -> None:
        """Write the summary and ``metadata.yaml`` (adding ``custom_data``) and close.

        Raises
        ------
        BagError
            If the storage or the metadata cannot be written (a full disk): the bag stays
            marked open (incomplete) and no temporary file is left.
        """
        if self.closed:
            return
        self.closed = True
        self.custom_data.update(custom_data or {})
        try:
            start, end = self._stream.time_range
            info = self._info(start, end)
            digest = self._stream.close(
                {"serialized_metadata": yaml.safe_dump(info, sort_keys=False)}
            )
            self.custom_data[KEY_SHA256] = digest
            self._write_metadata(self.custom_data, atomic=True, start=start, end=end)
        except OSError as exc:
            self._stream.abort()
            raise BagError(
                f"{self.path}: cannot finish the bag ({_os_error(exc)}); it is left as it "
                "is, marked incomplete"
            ) from None

    def _info(
        self, start: int, end: int, custom: Mapping[str, str] | None = None
    ) -> dict[str, Any]:
        """``rosbag2_bagfile_information`` as rosbag2 (Jazzy, version 9) writes it."""
        counts = self._stream.counts
        total = sum(counts.values())
        duration = end - start
        return {
            "version": 9,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": resolved,
                        "type": msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": _qos_dicts(profiles),
                        "type_description_hash": rihs01,
                    },
                    "message_count": counts.get(self._channels.get(topic, -1), 0),
                }
                for topic, (resolved, msgtype, rihs01, profiles) in self._topics.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self._storage.name],
            "files": [
                {
                    "path": self._storage.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": total,
                }
            ],
            "custom_data": dict(self.custom_data if custom is None else custom),
            "ros_distro": ROS_DISTRO,
        }

    def _write_metadata(
        self, custom: Mapping[str, str], *, atomic: bool, start: int = 0, end: int = 0
    ) -> None:
        text = yaml.safe_dump(
            {"rosbag2_bagfile_information": self._info(start, end, custom)}, sort_keys=False
        )
        meta = self.path / "metadata.yaml"
        if not atomic:
            meta.write_text(text)
            return
        tmp = self.path / ".metadata.yaml.tmp"
        try:
            with tmp.open("w") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, meta)
        except OSError:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise


#: The ROS distribution a bag's metadata names (that of the message definitions).
ROS_DISTRO = "jazzy"
#: Custom data value of ``hilc.closed_by`` while a bag is being written.
OPEN = "open"
_LIBRARY = "hilc_ros"


def _os_error(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return "the disk is full"
    return exc.strerror or str(exc)


def warm_up() -> None:
    """Load the message definitions and type hashes once (about a second): a recorder does
    it at configure, not while the first trial's samples come in."""
    for msgtype in ("sensor_msgs/msg/JointState", "std_msgs/msg/Float64MultiArray"):
        _msgdef(msgtype)
        _rihs01(msgtype)


def _msgdef(msgtype: str) -> str:
    text, _md5 = _typestore().generate_msgdef(msgtype, ros_version=2)
    return str(text)


def _rihs01(msgtype: str) -> str:
    return str(_typestore().hash_rihs01(msgtype))


def _qos_dicts(profiles: Sequence[Qos]) -> list[dict[str, Any]]:
    """Offered QoS profiles as rosbag2's metadata version 9 writes them."""

    def time(t: Any) -> dict[str, int]:
        return {"sec": int(t.sec), "nsec": int(t.nsec)}

    return [
        {
            "history": q.history.name.lower(),
            "depth": int(q.depth),
            "reliability": q.reliability.name.lower(),
            "durability": q.durability.name.lower(),
            "deadline": time(q.deadline),
            "lifespan": time(q.lifespan),
            "liveliness": q.liveliness.name.lower(),
            "liveliness_lease_duration": time(q.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions),
        }
        for q in profiles
    ]


# ----------------------------------------------------------------------------- messages
def encoder_cdr(
    k: int,
    positions: Values,
    names_: Sequence[str],
    period_ns: int,
    efforts: Values | None = None,
) -> bytes:
    """A serialized encoder message (``sensor_msgs/JointState``) of sample ``k``.

    ``efforts``: the torque applied over the interval that ends at sample k (motor side).
    """
    return bytes(serialize_message(encoder_message(k, positions, names_, period_ns, efforts)))


def ground_truth_cdr(
    k: int, motor: Values, load: Values, joint_names: Sequence[str], period_ns: int
) -> bytes:
    """A serialized ``joint_sim/ground_truth`` message: names ``<joint>/motor``, ``/load``."""
    msg = JointState()
    msg.header.stamp = stamps.stamp_of(k, period_ns)
    msg.name = names.truth_names(joint_names)
    msg.position = [float(x) for m, q in zip(motor, load, strict=True) for x in (m, q)]
    return bytes(serialize_message(msg))


def torque_cdr(k: int | None, torque: Values, trial_id: int | None = None) -> bytes:
    """A serialized ``controller/torque_command`` answering sample ``k`` (None: plain),
    computed with the arrays of ``trial_id`` (None: no trial field)."""
    arr = np.asarray(torque, dtype=float)
    msg = torque_message(arr.size)
    set_torque(msg, arr, command_label_of(k, trial_id))
    return bytes(serialize_message(msg))


def feedforward_cdr(ff: Feedforward) -> bytes:
    """A serialized ``learner/next_trial`` message of a trial's arrays."""
    return bytes(serialize_message(pack_feedforward(ff)))


def trial_done_cdr(n: int) -> bytes:
    """A serialized ``joint_sim/trial_done`` (the number of samples published)."""
    return bytes(serialize_message(UInt32(data=int(n))))


def trial_done_stamp_ns(n: int, period_ns: int) -> int:
    """Bag timestamp of ``trial_done`` after ``n`` samples: the last sample's stamp."""
    return max(n - 1, 0) * period_ns


def write_trial(
    path: str | Path,
    data: TrialData,
    feedforward: Feedforward,
    dt: float,
    joint_names: Sequence[str],
    *,
    true_motor: FloatArray | None = None,
    true_load: FloatArray | None = None,
    samples: Mapping[str, Iterable[int]] | None = None,
    topics: Collection[str] | None = None,
    trial_done: int | None = None,
    custom_data: Mapping[str, str] | None = None,
    commands: FloatArray | None = None,
    efforts: bool = True,
) -> Path:
    """Write a trial's arrays as the recorder would have recorded them.

    Parameters
    ----------
    path
        The bag directory to create.
    data
        Motor, load and applied torque arrays ``(n_joints, n_samples)``; ``data.trial_id``
        is the id written to the custom data.
    feedforward
        The arrays in use (written once as ``learner/next_trial`` at t = 0).
    dt
        Sample period [s].
    joint_names
        One name per joint.
    true_motor, true_load
        Ground truth; ``joint_sim/ground_truth`` is written if both are given.
    samples
        Per topic, the sample indices to write, each as often as listed (default: every
        sample once): leave some out for a truncated bag, repeat some for duplicates.
    topics
        The topics to write (default: all, ground truth if given); leave one out for a
        bag without it (not even a connection).
    trial_done
        The ``trial_done`` count (default n_samples).
    custom_data
        Replaces :func:`hilc_ros.bag.layout.trial_custom_data` (e.g. to fake another
        trial's metadata).
    commands
        The torque commands ``(n_joints, n_samples)``, column k answering sample k
        (default: ``data.torque``, every command applied as in lockstep).
    efforts
        Motor samples carry the applied torque (sample k: ``data.torque[:, k - 1]``, zero
        at sample 0), as joint_sim publishes them; False writes a bag of the first
        protocol version, whose learner took the commands.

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
    command = torque if commands is None else np.asarray(commands, dtype=float)
    n_joints = len(joint_names)
    shapes = {a.shape for a in (motor, load, torque, command)}
    if len(shapes) != 1 or motor.ndim != 2 or motor.shape[0] != n_joints:
        raise BagError(
            f"{path}: expected motor, load, torque and commands of shape "
            f"(n_joints={n_joints}, n), got {motor.shape}, {load.shape}, {torque.shape}, "
            f"{command.shape}"
        )
    n = motor.shape[1]
    period_ns = stamps.dt_ns(dt)
    motor_names = names.side_names(joint_names, names.MOTOR_SIDE)
    load_names = names.side_names(joint_names, names.LOAD_SIDE)
    # Sample k reports the torque applied over the interval that ends at it.
    applied = np.concatenate((np.zeros((n_joints, 1)), torque[:, :-1]), axis=1)
    build: dict[str, Callable[[int], bytes]] = {
        names.MOTOR_ENCODER: lambda k: encoder_cdr(
            k, motor[:, k], motor_names, period_ns, applied[:, k] if efforts else None
        ),
        names.LOAD_ENCODER: lambda k: encoder_cdr(k, load[:, k], load_names, period_ns),
    }
    if true_motor is not None and true_load is not None:
        tm, tl = np.asarray(true_motor, dtype=float), np.asarray(true_load, dtype=float)
        build[names.GROUND_TRUTH] = lambda k: ground_truth_cdr(
            k, tm[:, k], tl[:, k], joint_names, period_ns
        )
    build[names.TORQUE_COMMAND] = lambda k: torque_cdr(k, command[:, k], feedforward.trial_id)
    wanted = list(topics) if topics is not None else [*RECORDED_TOPICS, *build]
    wanted = list(dict.fromkeys(wanted))
    if names.GROUND_TRUTH in wanted and names.GROUND_TRUTH not in build:
        raise BagError(f"{path}: {names.GROUND_TRUTH} requested without true_motor/true_load")
    repeats = {topic: Counter(ks) for topic, ks in (samples or {}).items()}
    writer = TrialBagWriter(
        path,
        custom_data
        if custom_data is not None
        else trial_custom_data(data.trial_id, dt, n, joint_names),
        wanted,
        n_samples=n,
    )
    try:
        if names.NEXT_TRIAL in wanted:
            writer.write(names.NEXT_TRIAL, 0, feedforward_cdr(feedforward))
        # Interleaved by sample, in the order the recorder receives them in lockstep.
        for k in range(n):
            for topic, message in build.items():
                if topic in wanted:
                    for _ in range(repeats[topic][k] if topic in repeats else 1):
                        writer.write(topic, k * period_ns, message(k))
        if names.TRIAL_DONE in wanted:
            done = n if trial_done is None else trial_done
            writer.write(
                names.TRIAL_DONE, trial_done_stamp_ns(done, period_ns), trial_done_cdr(done)
            )
    finally:
        writer.close()
    return Path(path)


__all__ = [
    "OPEN",
    "ROS_DISTRO",
    "TrialBagWriter",
    "encoder_cdr",
    "feedforward_cdr",
    "ground_truth_cdr",
    "torque_cdr",
    "trial_done_cdr",
    "trial_done_stamp_ns",
    "warm_up",
    "write_trial",
]
