"""Reading trial bags: every signal aligned by sample index, every gap counted or repaired.

:func:`read_trial` (the learner, the replay, the report) deserializes with rclpy and
parses layouts only through :mod:`hilc_ros.protocol`; it aligns every signal by sample
index, takes the torque the plant applied from the motor samples' efforts, repairs the
holes the gap policy allows (:mod:`hilc_core.gaps`), counts everything in a
:class:`TrialQuality`, and raises :class:`BagError` with a message that says what is
wrong. It opens the bag read-only and never changes it. The trial id comes from the
recorded ``learner/next_trial`` itself, so a bag copied without its custom data (rosbag2
version 8, other tools) still reads.

The gap policy (docs/REALTIME.md#gaps):

* encoder samples the recorder lost: interpolated within :class:`hilc_core.gaps.GapPolicy`
  (3 consecutive samples, 1 % of the trial by default), else the bag is refused;
* commands the plant never got in time: nothing to repair, the plant applied (and
  reported) another torque; counted as late (recorded, not applied) or missing (never
  recorded);
* the applied torque: motor sample k+1 reports the interval from k to k+1; the last
  interval, which no sample reports, is the command answering the last sample (what the
  plant applies when it arrives in time; exact in lockstep) or, without one, the torque
  before it (what the plant holds); an interval whose reporting sample was lost takes its
  recorded command, else it is interpolated as an encoder sample would be;
* a trial cut short (``trial_done`` below the trial's length) is refused;
* ground truth: repaired within the same policy, else left NaN (nothing learns from it).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from hilc_core.config import from_params
from hilc_core.drive import DriveMap, DriveParams, MappingError, align_stamps
from hilc_core.gaps import GapError, GapPolicy, Repair, fill_gaps
from hilc_core.ilc import Feedforward, TrialData
from hilc_core.types import BoolArray, FloatArray, IntArray
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader, ReaderError
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String, UInt32

from ..protocol import MessageError, labels, names, stamps, window
from ..protocol.messages import command_label, unpack_feedforward
from . import mcap
from .errors import BagError, GapsError
from .layout import (
    KEY_CLOSED_BY,
    KEY_DRIVE,
    KEY_DT,
    KEY_INTERFACE,
    KEY_N_SAMPLES,
    KEY_NAMESPACE,
    KEY_SHA256,
    KEY_TRIAL_ID,
    resolve,
)
from .writer import OPEN, Values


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
class TrialQuality:
    """What a trial's bag lacked, and what was done about it (counts per trial).

    Attributes
    ----------
    samples_lost
        Encoder samples (motor or load) the bag lacks: lost on the way to the recorder,
        repaired by interpolation.
    commands_missing
        Samples no torque command in the bag answers (the controller never answered them,
        or the recorder lost the answer).
    commands_late
        Samples whose recorded command the plant did not apply (it came too late; the
        plant held the torque before it).
    torque_repaired
        Applied-torque samples neither reported by the plant nor recorded as a command:
        interpolated.
    truth_lost
        Ground-truth samples the bag lacks (repaired where the policy allows, else NaN).
    duplicated
        Samples recorded twice with the same values (harmless).
    stale_commands
        Commands labelled with another trial (``trial=<id>``), not aligned.
    applied_from_efforts
        Whether the applied torque came from the plant's reports (False: a bag of the
        first protocol version, whose torque is the commands').
    repairs
        What was interpolated, per signal.
    """

    samples_lost: int = 0
    commands_missing: int = 0
    commands_late: int = 0
    torque_repaired: int = 0
    truth_lost: int = 0
    duplicated: int = 0
    stale_commands: int = 0
    applied_from_efforts: bool = True
    repairs: tuple[Repair, ...] = ()

    def counts(self) -> dict[str, int]:
        """The counts, for the learner's metrics and results.json."""
        return {
            "samples_lost": self.samples_lost,
            "commands_missing": self.commands_missing,
            "commands_late": self.commands_late,
            "torque_repaired": self.torque_repaired,
            "truth_lost": self.truth_lost,
            "duplicated_samples": self.duplicated,
        }

    def summary(self) -> str:
        """The non-zero counts on one line ('' if the trial lacked nothing)."""
        return ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in self.counts().items() if v)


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
        Measured motor and load angles [rad] and the torque the plant applied [N m],
        each ``(n_joints, n_samples)``, column k = sample k (repaired per the gap policy).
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
    commands
        The recorded torque commands [N m] ``(n_joints, n_samples)``, column k answering
        sample k (NaN where none does).
    quality
        What the bag lacked and what was repaired.
    """

    path: Path
    trial_id: int
    data: TrialData
    feedforward: Feedforward
    true_motor: FloatArray | None
    true_load: FloatArray | None
    alignment: AlignmentReport
    trial_done: int | None = None
    custom_data: Mapping[str, str] = field(default_factory=dict)
    commands: FloatArray | None = None
    quality: TrialQuality = field(default_factory=TrialQuality)


class _Signal:
    """One per-sample signal being aligned: values by sample index, duplicates checked."""

    def __init__(self, path: Path, topic: str, rows: int, n_samples: int) -> None:
        self.path, self.topic = path, topic
        self.values = np.full((rows, n_samples), np.nan)
        self.seen = np.zeros(n_samples, dtype=bool)
        self.duplicated: set[int] = set()
        self.messages = 0
        self.unlabeled = 0

    def put(self, k: int, values: Values, strict: bool = True) -> None:
        """Sample k's values; a second message of k must repeat them (``strict``; else the
        first is kept and the second counted as duplicated: a drive's stamps, not the
        protocol's, give the index)."""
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
            if strict and column.tobytes() != self.values[:, k].tobytes():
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
    if KEY_DT in custom:
        try:
            recorded = float(custom[KEY_DT])
        except ValueError:
            raise BagError(f"{path}: custom data {KEY_DT} is not a number") from None
        if not math.isclose(recorded, dt, rel_tol=1e-12, abs_tol=0.0):
            raise BagError(f"{path}: recorded with sample time {recorded} s, expected {dt} s")
    if KEY_N_SAMPLES in custom and custom[KEY_N_SAMPLES] != str(n_samples):
        raise BagError(
            f"{path}: recorded a trial of {custom[KEY_N_SAMPLES]} samples, expected "
            f"{n_samples} (arrays of the wrong length)"
        )


def _namespace(custom: Mapping[str, str], topics: list[str]) -> str:
    """The graph's namespace: the custom data's, else inferred from the motor encoder."""
    if KEY_NAMESPACE in custom:
        return custom[KEY_NAMESPACE]
    suffix = "/" + names.MOTOR_ENCODER
    for topic in topics:
        if topic.endswith(suffix):
            return topic[: -len(suffix)] or "/"
    return "/"


def storage_file(path: Path, info: Mapping[str, Any]) -> Path:
    """The bag's one storage file (``relative_file_paths``); BagError if there is none."""
    files = info.get("relative_file_paths") or []
    if not isinstance(files, list) or len(files) != 1:
        raise BagError(f"{path}: expected one storage file in metadata.yaml, found {files!r}")
    return path / str(files[0])


def verify_digest(path: Path, info: Mapping[str, Any], custom: Mapping[str, str]) -> None:
    """Refuse a bag whose storage file differs from the SHA-256 its metadata records.

    Bags without ``hilc.sha256`` (other tools', or not closed) are not checked here; the
    chunks' CRCs still are.
    """
    expected = custom.get(KEY_SHA256)
    if expected is None:
        return
    storage = storage_file(path, info)
    digest = hashlib.sha256()
    try:
        with storage.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    except OSError as exc:
        raise BagError(f"{path}: cannot read {storage.name} ({exc.strerror or exc})") from None
    if digest.hexdigest() != expected:
        raise BagError(
            f"{path}: {storage.name} is corrupt: its SHA-256 is {digest.hexdigest()[:16]}..., "
            f"the metadata records {expected[:16]}... (the file changed after the recorder "
            "closed it)"
        )


def is_open(custom: Mapping[str, str]) -> bool:
    """Whether a bag was never closed (its recorder stopped while writing it)."""
    return custom.get(KEY_CLOSED_BY) == OPEN


def _messages(
    path: Path, info: Mapping[str, Any], custom: Mapping[str, str]
) -> Iterator[tuple[str, int, bytes]]:
    """(topic, timestamp, raw) of every message; storage errors as BagError.

    A protocol topic is named by its relative name (:data:`hilc_ros.protocol.names.TOPICS`),
    any other (a drive's, another namespace's) by its recorded name. A bag never closed
    is read front to back (:func:`hilc_ros.bag.mcap.scan`): what was flushed before the
    recorder stopped.
    """
    if is_open(custom):
        scanned, messages = mcap.scan(storage_file(path, info))
        types = {topic: msgtype for topic, _enc, msgtype in scanned.channels.values()}
        relative = _relative(path, custom, types)
        for cid, timestamp, raw in messages:
            topic = scanned.channels[cid][0]
            yield relative.get(topic, topic), timestamp, raw
        return
    verify_digest(path, info, custom)
    try:
        with Reader(path) as reader:
            relative = _relative(path, custom, {c.topic: c.msgtype for c in reader.connections})
            for connection, timestamp, raw in reader.messages():
                yield relative.get(connection.topic, connection.topic), timestamp, raw
    except BagError:
        raise
    # A storage file cut short (a crash mid-write) surfaces from the MCAP reader as any
    # of these; the caller must get one error type with the bag's name.
    except (ReaderError, OSError, EOFError, KeyError, IndexError, ValueError, struct.error) as exc:
        raise BagError(
            f"{path}: cannot read the bag's storage ({type(exc).__name__}: {exc})"
        ) from None


def _relative(path: Path, custom: Mapping[str, str], types: Mapping[str, str]) -> dict[str, str]:
    """Resolved topic -> protocol topic, each recorded topic's type checked."""
    namespace = _namespace(custom, list(types))
    relative = {resolve(namespace, t): t for t in names.TOPICS}
    for topic, msgtype in types.items():
        ours = relative.get(topic)
        if ours is not None and msgtype != names.TOPICS[ours].msgtype:
            raise BagError(
                f"{path}: {topic} has type {msgtype}, expected {names.TOPICS[ours].msgtype}"
            )
    return relative


def read_trial(
    path: str | Path,
    n_joints: int,
    n_samples: int,
    dt: float,
    *,
    expected_trial_id: int | None = None,
    gaps: GapPolicy | None = None,
    allow_missing: bool = False,
) -> RecordedTrial:
    """Read a trial bag, align its signals by sample index, repair what the policy allows.

    Parameters
    ----------
    path
        The bag directory.
    n_joints, n_samples, dt
        What the trial must have (``CommonParams``).
    expected_trial_id
        If given, a bag of another trial is an error.
    gaps
        Which holes are repaired (default :class:`hilc_core.gaps.GapPolicy`;
        :data:`hilc_core.gaps.STRICT` refuses every hole).
    allow_missing
        Repair nothing and refuse nothing for holes: missing samples are left NaN (and
        listed in the alignment report), a trial cut short or aborted is read as it is
        (for diagnosis; nothing should learn from it).

    Returns
    -------
    RecordedTrial
        The aligned trial.

    Raises
    ------
    BagError
        If the bag or its metadata is missing or unreadable; a required topic
        (motor, load encoder, torque command, next_trial) has no message; samples are
        missing beyond the gap policy (unless ``allow_missing``) or duplicated with
        different values; the trial was cut short; a message has the wrong number of
        values or an off-grid stamp; the arrays have the wrong length; or it holds another
        trial than ``expected_trial_id``.
    """
    path = Path(path)
    policy = GapPolicy() if gaps is None else gaps
    info = read_metadata(path)
    custom = _custom_data(path, info)
    _check_custom(path, custom, n_samples, dt)
    if custom.get(KEY_CLOSED_BY) == ABORTED and not allow_missing:
        raise TrialAbortedError(path, *_abort_of(path, info, custom))
    if custom.get(KEY_INTERFACE) == "drive":
        return _read_drive_trial(
            path, info, custom, n_joints, n_samples, dt, expected_trial_id, policy, allow_missing
        )
    if is_open(custom) and not allow_missing:
        raise BagError(
            f"{path}: incomplete: the recorder stopped before closing it (killed, or the "
            "disk was full); what it had recorded is kept, but a trial is learned only from "
            "a closed bag: set it aside and run the trial again (run_trials --resume does)"
        )
    period_ns = stamps.dt_ns(dt)
    signals = {
        names.MOTOR_ENCODER: _Signal(path, names.MOTOR_ENCODER, n_joints, n_samples),
        names.LOAD_ENCODER: _Signal(path, names.LOAD_ENCODER, n_joints, n_samples),
        names.TORQUE_COMMAND: _Signal(path, names.TORQUE_COMMAND, n_joints, n_samples),
    }
    # The torque applied over the interval that ends at sample k, from motor sample k.
    efforts = _Signal(path, names.MOTOR_ENCODER + " effort", n_joints, n_samples)
    # Ground truth rows: the joints' motor angles, then their load angles.
    truth = _Signal(path, names.GROUND_TRUTH, 2 * n_joints, n_samples)
    feedforwards: list[Feedforward] = []
    trial_done: int | None = None
    # (label, torques): aligned once the bag's trial is known
    commands_read: list[tuple[str, Any]] = []

    for topic, _timestamp, raw in _messages(path, info, custom):
        try:
            if topic in (names.MOTOR_ENCODER, names.LOAD_ENCODER):
                msg = deserialize_message(raw, JointState)
                k = _sample_of(path, topic, msg.header.stamp, period_ns)
                signals[topic].put(k, msg.position)
                if topic == names.MOTOR_ENCODER and len(msg.effort):
                    efforts.put(k, msg.effort)
            elif topic == names.TORQUE_COMMAND:
                cmd = deserialize_message(raw, Float64MultiArray)
                commands_read.append((command_label(cmd), cmd.data))
            elif topic == names.NEXT_TRIAL:
                msg = deserialize_message(raw, Float64MultiArray)
                feedforwards.append(unpack_feedforward(msg, n_joints, n_samples))
            elif topic == names.TRIAL_DONE:
                trial_done = int(deserialize_message(raw, UInt32).data)
            elif topic == names.GROUND_TRUTH:
                msg = deserialize_message(raw, JointState)
                k = _sample_of(path, topic, msg.header.stamp, period_ns)
                truth.put(k, _truth_column(path, k, list(msg.name), list(msg.position)))
        except MessageError as exc:
            raise BagError(f"{path}: {topic}: {exc}") from None
        except (RuntimeError, TypeError) as exc:  # rclpy's errors for undecodable CDR
            raise BagError(f"{path}: {topic}: cannot decode a message ({exc})") from None

    feedforward = _the_feedforward(path, feedforwards)
    trial_id = feedforward.trial_id
    stale = 0
    for label, values in commands_read:
        if labels.parse(label).get(labels.TRIAL, str(trial_id)) != str(trial_id):
            stale += 1  # computed with another trial's arrays: not this trial's command
            continue
        answered = labels.value(label, labels.SAMPLE)
        if answered is None:
            signals[names.TORQUE_COMMAND].count_unlabeled()
        else:
            signals[names.TORQUE_COMMAND].put(answered, values)
    if KEY_TRIAL_ID in custom and custom[KEY_TRIAL_ID] != str(trial_id):
        raise BagError(
            f"{path}: metadata says trial {custom[KEY_TRIAL_ID]} but the recorded "
            f"{names.NEXT_TRIAL} is trial {trial_id}"
        )
    if expected_trial_id is not None and trial_id != expected_trial_id:
        raise BagError(f"{path}: holds trial {trial_id}, expected trial {expected_trial_id}")

    for topic, signal in signals.items():
        if signal.messages == 0:
            raise BagError(f"{path}: no {topic} messages (the bag lacks the topic)")
    if trial_done is not None and trial_done < n_samples and not allow_missing:
        raise BagError(
            f"{path}: trial cut short: {names.TRIAL_DONE} says {trial_done} of {n_samples} "
            "samples (the plant stopped the trial; nothing to learn from)"
        )

    return _assemble(
        path,
        custom,
        signals,
        efforts,
        truth,
        feedforward,
        trial_done,
        stale,
        policy,
        allow_missing,
    )


def _assemble(
    path: Path,
    custom: Mapping[str, str],
    signals: Mapping[str, _Signal],
    efforts: _Signal,
    truth: _Signal,
    feedforward: Feedforward,
    trial_done: int | None,
    stale: int,
    policy: GapPolicy,
    allow_missing: bool,
    applying: _Signal | None = None,
) -> RecordedTrial:
    """The aligned signals of a bag as a trial: the applied torque, the counts, the
    repairs the policy allows.

    ``applying``: the commands by the interval they act over (a drive applies the command
    answering sample k from k + d on); default the commands themselves (joint_sim).
    """
    n_joints = efforts.values.shape[0]
    trial_id = feedforward.trial_id
    commands = signals[names.TORQUE_COMMAND]
    acting = commands if applying is None else applying
    from_efforts = efforts.messages > 0
    if from_efforts:
        applied, applied_known = _applied_torque(efforts, acting)
    else:  # a bag of the first protocol version: the learner took the commands
        if not commands.seen.any():
            raise BagError(
                f"{path}: none of the {commands.unlabeled} {names.TORQUE_COMMAND} messages "
                "carries a 'sample=<k>' label and the motor samples report no applied "
                "torque, so the torque of each sample is unknown"
            )
        applied, applied_known = commands.values.copy(), commands.seen.copy()
    late = 0
    if from_efforts:
        # A recorded command that differs from what the plant applied came too late.
        report = efforts.seen[1:] & acting.seen[:-1]
        differs = (efforts.values[:, 1:] != acting.values[:, :-1]).any(axis=0)
        late = int((report & differs).sum())

    has_truth = truth.messages > 0
    alignment = AlignmentReport(
        tuple(s.alignment() for s in signals.values()) + ((truth.alignment(),) if has_truth else ())
    )
    motor, load = signals[names.MOTOR_ENCODER], signals[names.LOAD_ENCODER]
    quality = TrialQuality(
        samples_lost=int((~motor.seen).sum() + (~load.seen).sum()),
        commands_missing=int((~commands.seen).sum()),
        commands_late=late,
        torque_repaired=int((~applied_known).sum()),
        truth_lost=int((~truth.seen).sum()) if has_truth else 0,
        duplicated=alignment.n_duplicated,
        stale_commands=stale,
        applied_from_efforts=from_efforts,
    )
    if allow_missing:
        motor_q, load_q, torque = (
            motor.values,
            load.values,
            np.where(applied_known, applied, np.nan),
        )
        true = truth.values
    else:
        repairs: list[Repair] = []
        try:
            motor_q = _repair(motor.values, motor.seen, policy, motor.topic, repairs)
            load_q = _repair(load.values, load.seen, policy, load.topic, repairs)
            torque = _repair(applied, applied_known, policy, "applied torque", repairs)
        except GapError as exc:
            raise GapsError(f"{path}: truncated bag: {exc}") from None
        true = truth.values
        if has_truth:
            with contextlib.suppress(GapError):  # else left NaN: nothing learns from it
                true = _repair(true, truth.seen, policy, truth.topic, repairs)
        quality = dataclasses.replace(quality, repairs=tuple(repairs))

    data = TrialData(trial_id, motor_q, load_q, torque)
    return RecordedTrial(
        path=path,
        trial_id=trial_id,
        data=data,
        feedforward=feedforward,
        true_motor=true[:n_joints] if has_truth else None,
        true_load=true[n_joints:] if has_truth else None,
        alignment=alignment,
        trial_done=trial_done,
        custom_data=custom,
        commands=commands.values,
        quality=quality,
    )


#: ``hilc.closed_by`` of a bag whose trial the controller aborted.
ABORTED = "abort"


class TrialAbortedError(BagError):
    """The bag holds a trial the controller aborted: nothing is to be learned from it.

    Attributes
    ----------
    path
        The bag.
    trial_id
        The trial.
    sample
        The sample at which it was ended (None if unknown).
    reason
        ``motor_error``, ``load_error``, ``stop``, ``watchdog`` (or "" if unknown).
    text
        The controller's line.
    """

    def __init__(
        self, path: Path, trial_id: int, sample: int | None, reason: str, text: str
    ) -> None:
        self.path, self.trial_id, self.sample = path, trial_id, sample
        self.reason, self.text = reason, text
        at = "" if sample is None else f" at sample {sample}"
        super().__init__(
            f"{path}: trial {trial_id} was aborted{at} ({reason or 'no reason recorded'}"
            f"{': ' + text if text else ''}); nothing is learned from it"
        )


def window_events(path: str | Path) -> list[window.WindowEvent]:
    """The trial window's events a bag recorded (``controller/trial_window``), in order:
    a drive's start (homing time, the start state's RMS) and end, an abort in any mode.

    Raises
    ------
    BagError
        If the bag cannot be read.
    """
    path = Path(path)
    info = read_metadata(path)
    return _window_events(path, info, _custom_data(path, info))


def _window_events(
    path: Path, info: Mapping[str, Any], custom: Mapping[str, str]
) -> list[window.WindowEvent]:
    events = []
    for topic, _timestamp, raw in _messages(path, info, custom):
        if topic != names.TRIAL_WINDOW:
            continue
        try:
            events.append(window.parse_window(str(deserialize_message(raw, String).data)))
        except (MessageError, RuntimeError, TypeError):
            continue  # a malformed event says nothing about the trial
    return events


def _abort_of(
    path: Path, info: Mapping[str, Any], custom: Mapping[str, str]
) -> tuple[int, int | None, str, str]:
    """(trial, sample, reason, text) of an aborted bag, from its recorded abort event."""
    for event in _window_events(path, info, custom):
        if event.event == window.ABORT:
            return event.trial_id, event.samples, event.reason, event.text
    return int(custom.get(KEY_TRIAL_ID, "-1")), None, "", ""


def _read_drive_trial(
    path: Path,
    info: Mapping[str, Any],
    custom: Mapping[str, str],
    n_joints: int,
    n_samples: int,
    dt: float,
    expected_trial_id: int | None,
    policy: GapPolicy,
    allow_missing: bool,
) -> RecordedTrial:
    """A trial of a robot's drive: its own topics and stamps, numbered as the controller did.

    The bag holds the drive's JointState messages of the trial's window as they came, the
    commands (``sample=<k> trial=<id> stamp=<ns>``: the controller's numbering of the
    drive sample each answered), the window's events and the arrays. Every drive message
    takes the index of its stamp (:func:`hilc_core.drive.align_stamps`, anchored on the
    commands and on sample 0); the readings are mapped as the bag's ``hilc.drive`` says.
    """
    try:
        drive = from_params(DriveParams, json.loads(custom[KEY_DRIVE])).check(n_joints)
    except (KeyError, ValueError) as exc:
        raise BagError(f"{path}: a drive's bag without a valid {KEY_DRIVE} ({exc})") from None
    period_ns = stamps.dt_ns(dt)
    truth_topic = drive.truth_topic
    state: dict[str, list[tuple[int, Any]]] = {t: [] for t in drive.state_topics}
    truth_msgs: list[tuple[int, Any]] = []
    commands_read: list[tuple[str, Any]] = []
    feedforwards: list[Feedforward] = []
    events: list[window.WindowEvent] = []
    for topic, _timestamp, raw in _messages(path, info, custom):
        try:
            if topic in state or topic == truth_topic:
                msg = deserialize_message(raw, JointState)
                item = (stamps.stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec), msg)
                (truth_msgs if topic == truth_topic else state[topic]).append(item)
            elif topic == drive.command_topic:
                cmd = deserialize_message(raw, Float64MultiArray)
                commands_read.append((command_label(cmd), cmd.data))
            elif topic == names.NEXT_TRIAL:
                msg = deserialize_message(raw, Float64MultiArray)
                feedforwards.append(unpack_feedforward(msg, n_joints, n_samples))
            elif topic == names.TRIAL_WINDOW:
                events.append(window.parse_window(str(deserialize_message(raw, String).data)))
        except MessageError as exc:
            raise BagError(f"{path}: {topic}: {exc}") from None
        except (RuntimeError, TypeError) as exc:
            raise BagError(f"{path}: {topic}: cannot decode a message ({exc})") from None
    feedforward = _the_feedforward(path, feedforwards)
    trial_id = feedforward.trial_id
    if expected_trial_id is not None and trial_id != expected_trial_id:
        raise BagError(f"{path}: holds trial {trial_id}, expected trial {expected_trial_id}")
    start = next((e for e in events if e.event == window.START), None)
    if start is None or start.stamp_ns is None:
        raise BagError(f"{path}: no start event on {names.TRIAL_WINDOW}: the window is unknown")
    end = next((e for e in events if e.event == window.END), None)
    trial_done = None if end is None else end.samples
    for topic, messages in state.items():
        if not messages:
            raise BagError(f"{path}: no {topic} messages (the bag lacks the drive's stream)")

    # the controller's numbering: every command names the drive stamp it answered
    anchors: dict[int, int] = {start.stamp_ns: 0}
    commands = _Signal(path, drive.command_topic, n_joints, n_samples)
    stale = 0
    answered: list[tuple[int, Any]] = []
    for label, values in commands_read:
        fields = labels.parse(label)
        if fields.get(labels.TRIAL, str(trial_id)) != str(trial_id):
            stale += 1
            continue
        k = labels.value(label, labels.SAMPLE)
        if k is None:
            commands.count_unlabeled()
            continue
        answered_at = fields.get("stamp")
        if answered_at is not None and answered_at.isdigit():
            anchors[int(answered_at)] = k
        answered.append((k, values))
    anchor_stamps = np.array(list(anchors), dtype=np.int64)
    anchor_index = np.array(list(anchors.values()), dtype=np.int64)

    def indices(messages: list[tuple[int, Any]]) -> IntArray:
        return align_stamps(
            np.array([m[0] for m in messages], dtype=np.int64),
            anchor_stamps,
            anchor_index,
            period_ns,
        )

    first = state[drive.state_topic][0][1]
    load_first = state[drive.load_stream][0][1]
    try:
        mapping = DriveMap(drive, list(first.name), list(load_first.name))
    except MappingError as exc:
        raise BagError(f"{path}: {exc}") from None
    # named as the drive names them: a gap's message says which stream and joints lack it
    motor_name = f"{drive.state_topic} {drive.motor_field} of {', '.join(drive.motor_names)}"
    load_name = f"{drive.load_stream} {drive.load_field} of {', '.join(drive.load_names)}"
    signals = {
        names.MOTOR_ENCODER: _Signal(path, motor_name, n_joints, n_samples),
        names.LOAD_ENCODER: _Signal(path, load_name, n_joints, n_samples),
        names.TORQUE_COMMAND: commands,
    }
    efforts = _Signal(
        path, f"{drive.state_topic} effort of {', '.join(drive.motor_names)}", n_joints, n_samples
    )
    truth = _Signal(path, truth_topic or "truth", 2 * n_joints, n_samples)
    out = np.empty(n_joints)
    for k, values in answered:
        if 0 <= k < n_samples:
            try:
                commands.put(k, mapping.torque_of_command(values), strict=False)
            except MappingError as exc:
                raise BagError(f"{path}: {exc}") from None
    d = drive.command_delay
    for (_stamp, msg), k in zip(
        state[drive.state_topic], indices(state[drive.state_topic]), strict=True
    ):
        if not 0 <= k < n_samples:
            continue  # half a period either side of the window
        names_ = list(msg.name)
        m = mapping if names_ == list(first.name) else _remapped(path, drive, names_, load_first)
        signals[names.MOTOR_ENCODER].put(
            int(k), m.motor(getattr(msg, drive.motor_field), out).copy(), strict=False
        )
        if drive.effort_source == "reported" and len(msg.effort):
            efforts.put(int(k), m.effort(msg.effort), strict=False)
    for (_stamp, msg), k in zip(
        state[drive.load_stream], indices(state[drive.load_stream]), strict=True
    ):
        if 0 <= k < n_samples:
            signals[names.LOAD_ENCODER].put(
                int(k), mapping.load(getattr(msg, drive.load_field), out).copy(), strict=False
            )
    if drive.effort_source == "commanded":
        # the command answering sample j acts over [j + d, j + d + 1): sample j + d + 1's
        for j in np.flatnonzero(commands.seen):
            if j + d + 1 < n_samples:
                efforts.put(int(j + d + 1), commands.values[:, j], strict=False)
    if truth_msgs:
        for (_stamp, msg), k in zip(truth_msgs, indices(truth_msgs), strict=True):
            if 0 <= k < n_samples:
                motor = mapping.motor(msg.position, out).copy()
                load = mapping.load(msg.position, np.empty(n_joints))
                truth.put(int(k), np.concatenate([motor, load]), strict=False)
    # the command answering sample k acts over interval k + d (the applied torque's
    # fallback where the drive reported none)
    applying = _Signal(path, drive.command_topic + " applied", n_joints, n_samples)
    if d < n_samples:
        applying.values[:, d:] = commands.values[:, : n_samples - d]
        applying.seen[d:] = commands.seen[: n_samples - d]
    applying.messages = commands.messages
    return _assemble(
        path,
        custom,
        signals,
        efforts,
        truth,
        feedforward,
        trial_done,
        stale,
        policy,
        allow_missing,
        applying=applying,
    )


def _remapped(path: Path, drive: DriveParams, state_names: list[str], load_msg: Any) -> DriveMap:
    try:
        return DriveMap(drive, state_names, list(load_msg.name))
    except MappingError as exc:
        raise BagError(f"{path}: {exc}") from None


def _applied_torque(efforts: _Signal, commands: _Signal) -> tuple[FloatArray, BoolArray]:
    """The torque applied over each sample's interval, and where it is known.

    Interval k is reported by motor sample k+1; the last one, and any whose report was
    lost, by the recorded command answering sample k (the last one held from the one
    before it when there is none: what the plant does with a missing command).
    """
    n = efforts.seen.size
    applied = np.full_like(efforts.values, np.nan)
    known = np.zeros(n, dtype=bool)
    applied[:, :-1] = efforts.values[:, 1:]
    known[:-1] = efforts.seen[1:]
    from_command = ~known & commands.seen
    applied[:, from_command] = commands.values[:, from_command]
    known |= from_command
    if not known[-1] and n >= 2 and known[-2]:
        applied[:, -1] = applied[:, -2]
        known[-1] = True
    return applied, known


def _repair(
    values: FloatArray, seen: BoolArray, policy: GapPolicy, name: str, repairs: list[Repair]
) -> FloatArray:
    filled, repair = fill_gaps(values, seen, policy, name)
    if repair.count:
        repairs.append(repair)
    return filled


def _sample_of(path: Path, topic: str, stamp: Any, period_ns: int) -> int:
    try:
        return stamps.sample_of(stamp, period_ns)
    except MessageError as exc:
        raise BagError(f"{path}: {topic}: off the sample grid: {exc}") from None


def _truth_column(path: Path, k: int, labels: list[str], position: list[float]) -> list[float]:
    """Motor angles then load angles of a ground-truth message, picked by name suffix."""
    if len(position) != len(labels):
        raise BagError(
            f"{path}: {names.GROUND_TRUTH} sample {k}: {len(labels)} names but "
            f"{len(position)} positions"
        )
    motor = [p for n, p in zip(labels, position, strict=True) if n.endswith("/motor")]
    load = [p for n, p in zip(labels, position, strict=True) if n.endswith("/load")]
    if len(motor) != len(load):
        raise BagError(
            f"{path}: {names.GROUND_TRUTH} sample {k}: {len(motor)} '<joint>/motor' but "
            f"{len(load)} '<joint>/load' names ({labels})"
        )
    return motor + load


def _the_feedforward(path: Path, feedforwards: list[Feedforward]) -> Feedforward:
    """The one set of arrays a bag records (a repeat of the same message is harmless)."""
    if not feedforwards:
        raise BagError(
            f"{path}: no {names.NEXT_TRIAL} message, so the trial's id and arrays are unknown"
        )
    first = feedforwards[0]
    for other in feedforwards[1:]:
        if (
            other.trial_id != first.trial_id
            or not np.array_equal(other.motor_reference, first.motor_reference)
            or not np.array_equal(other.torque, first.torque)
        ):
            raise BagError(
                f"{path}: {len(feedforwards)} different {names.NEXT_TRIAL} messages "
                f"(trials {sorted({f.trial_id for f in feedforwards})}); a bag holds one trial"
            )
    return first


__all__ = [
    "ABORTED",
    "AlignmentReport",
    "RecordedTrial",
    "TopicAlignment",
    "TrialAbortedError",
    "TrialQuality",
    "is_open",
    "read_metadata",
    "read_trial",
    "storage_file",
    "verify_digest",
    "window_events",
]
