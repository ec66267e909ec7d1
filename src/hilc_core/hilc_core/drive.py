"""A robot's drive as hilc sees it: which readings are which, and the numbering of samples.

A real robot's drive knows nothing of hilc. On ROS 2 it is usually ros2_control: a
joint_state_broadcaster publishes ``sensor_msgs/JointState`` continuously, stamped with the
controller manager's (wall) clock, a joint with motor and load encoders showing up as two
names; an effort forward controller takes ``std_msgs/Float64MultiArray`` commands, one
torque per configured joint, in its own order. There are no trials, no sample indices on
the wire, no reset.

This module is the numerics of that interface, without ROS:

* :class:`DriveParams`: the mapping (``/**: drive:`` of the parameter file): the topics,
  which JointState name and field is each joint's motor angle (fed back) and load angle
  (recorded, never fed back), scales and signs, where the applied effort comes from, the
  command's joint order, the command path's delay;
* :class:`DriveMap`: the mapping resolved against the names a stream carries, and the
  conversion of one message's arrays into hilc's (joints first, rad, N m) and back;
* :class:`SampleGrid`: the stream's sample numbering from its stamps alone, as the
  controller numbers a trial (gaps, duplicated stamps and stamps off the grid counted);
* :func:`align_stamps`: the same numbering of a recorded stream, anchored on the stamps
  the controller answered (the bag reader).

Conventions: a hilc angle is ``scale * value - offset`` of the drive's value [rad]; a
hilc torque is ``effort_scale * effort`` [N m]; the drive receives ``command_scale * u``.
A sign convention is a negative scale.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .config import ConfigError, param
from .types import FloatArray, IntArray

#: Consecutive stamps off the grid after which the grid takes their phase (the drive's
#: clock stepped).
REANCHOR_AFTER = 8
#: The JointState fields a reading may come from.
FIELDS = ("position", "velocity", "effort")


@dataclass(frozen=True)
class DriveParams:
    """How a robot's drive speaks: the ``drive`` part of the ``/**`` section.

    Used when ``interface: drive``; per-joint lists have one entry per joint name of the
    ``/**`` section (a single scale or offset is broadcast).
    """

    state_topic: str = param(
        "/joint_states", "the drive's sensor_msgs/JointState topic (joint_state_broadcaster)"
    )
    load_topic: str = param(
        "",
        "the topic of the load angles if another broadcaster publishes them ('': the state topic)",
    )
    motor_names: tuple[str, ...] = param(
        ["joint1_motor"],
        "per joint: the JointState name whose reading is the motor angle (fed back)",
        min_len=1,
    )
    load_names: tuple[str, ...] = param(
        ["joint1"],
        "per joint: the JointState name whose reading is the load angle (recorded, never fed back)",
        min_len=1,
    )
    motor_field: str = param("position", "the JointState field of the motor angles", choices=FIELDS)
    load_field: str = param("position", "the JointState field of the load angles", choices=FIELDS)
    motor_scale: tuple[float, ...] = param(
        [1.0],
        "per joint: motor angle [rad] per unit of the drive's reading (negative: the "
        "opposite sign)",
        min_len=1,
    )
    load_scale: tuple[float, ...] = param(
        [1.0], "per joint: load angle [rad] per unit of the drive's reading", min_len=1
    )
    motor_offset: tuple[float, ...] = param(
        [0.0],
        "per joint: the scaled motor reading where hilc's motor angle is 0 [rad] (the "
        "trajectory starts at 0)",
        min_len=1,
    )
    load_offset: tuple[float, ...] = param(
        [0.0], "per joint: the scaled load reading where hilc's load angle is 0 [rad]", min_len=1
    )
    effort_source: str = param(
        "reported",
        "the torque the drive applied, which the learner learns from: reported (the effort "
        "field of the motor name at sample k: the torque applied from sample k-1 to k) or "
        "commanded (the commands hilc sent, command_delay samples later: a drive that "
        "reports no effort)",
        choices=("reported", "commanded"),
    )
    effort_scale: tuple[float, ...] = param(
        [1.0], "per joint: torque [N m] per unit of the drive's effort field", min_len=1
    )
    command_topic: str = param(
        "/effort_controller/commands",
        "the effort forward controller's std_msgs/Float64MultiArray command topic",
    )
    command_joints: tuple[str, ...] = param(
        ["joint1_motor"],
        "the effort controller's joints, in its order: each a name of motor_names (the "
        "controller's 'joints' parameter)",
        min_len=1,
    )
    command_scale: tuple[float, ...] = param(
        [1.0], "per joint: drive units per N m of hilc's torque command", min_len=1
    )
    command_controller: str = param(
        "effort_controller",
        "the effort controller's node, whose 'joints' parameter is checked against "
        "command_joints before any trial ('': not checked)",
    )
    command_delay: int = param(
        1,
        "samples from the encoder sample a command answers to the first interval the drive "
        "applies it over: ros2_control reads, publishes, then writes the newest command that "
        "arrived before the cycle began, so a command answering sample k acts from k+1 (1); "
        "the learner's nominal loop and the feedforward's timing account for it",
        lo=0,
        hi=50,
    )
    reliable: bool = param(
        True,
        "subscribe to the drive's topics RELIABLE (ros2_control's SystemDefaultsQoS; lost "
        "samples are repaired) or best effort (a drive that publishes best effort, which a "
        "reliable reader would not match)",
    )
    watchdog_timeout: float = param(
        0.0025,
        "no drive sample for this long trips the controller's watchdog (watchdog_torque, a "
        "running trial aborted) [s]: above the drive's longest normal gap (at 1 kHz a "
        "dropped sample and 0.2 ms of jitter make 2.4 ms)",
        lo=1e-4,
        hi=10.0,
    )
    rate_tolerance: float = param(
        0.01,
        "the drive's sample rate (its stamps' differences, gaps left out) may differ from "
        "1/dt by this "
        "fraction [-]",
        lo=1e-6,
        hi=0.5,
    )
    truth_topic: str = param(
        "",
        "SIMULATION ONLY: a JointState topic with the true angles (same names and stamps), "
        "recorded for the report ('': none)",
    )

    def check(self, n_joints: int) -> DriveParams:
        """A copy with the per-joint lists checked against ``n_joints`` (scales broadcast).

        Raises
        ------
        ConfigError
            Naming the list, what was expected and what was given.
        """
        for name in ("motor_names", "load_names"):
            value = getattr(self, name)
            if len(value) != n_joints:
                raise ConfigError(
                    f"drive.{name}: expected {n_joints} name(s), one per joint name, got "
                    f"{len(value)} ({list(value)})"
                )
        groups = (
            [[*self.motor_names, *self.load_names]]
            if self.load_stream == self.state_topic
            else [list(self.motor_names), list(self.load_names)]
        )
        for names in groups:
            same = sorted({n for n in names if names.count(n) > 1})
            if same:
                raise ConfigError(
                    f"drive: expected distinct names on one topic, got {same} more than once "
                    "(a motor angle is N times the load angle: the two readings of a joint "
                    "never share a name on one topic)"
                )
        if sorted(self.command_joints) != sorted(self.motor_names):
            raise ConfigError(
                f"drive.command_joints: expected the motor names {list(self.motor_names)} in "
                f"the effort controller's order, got {list(self.command_joints)} (the effort "
                "controller must command exactly hilc's joints: put other joints in another "
                "controller)"
            )
        changes = {}
        for name in (
            "motor_scale",
            "load_scale",
            "motor_offset",
            "load_offset",
            "effort_scale",
            "command_scale",
        ):
            values = getattr(self, name)
            if len(values) == 1 and n_joints > 1:
                values = values * n_joints
            if len(values) != n_joints:
                raise ConfigError(
                    f"drive.{name}: expected {n_joints} value(s), one per joint, got {len(values)}"
                )
            if "scale" in name and any(v == 0.0 or not math.isfinite(v) for v in values):
                raise ConfigError(f"drive.{name}: expected non-zero scales, got {list(values)}")
            changes[name] = values
        return dataclasses.replace(self, **changes)

    @property
    def load_stream(self) -> str:
        """The topic of the load angles."""
        return self.load_topic or self.state_topic

    @property
    def state_topics(self) -> tuple[str, ...]:
        """Every JointState topic the drive's readings come on (the truth excluded)."""
        if self.load_stream == self.state_topic:
            return (self.state_topic,)
        return (self.state_topic, self.load_stream)


class MappingError(ConfigError):
    """A stream does not carry what the mapping names (the message says what is missing)."""


class DriveMap:
    """The mapping resolved against the names of a stream: index arrays and conversions.

    Built once per distinct list of names a topic carries (a drive sends the same list in
    every message); the per-sample methods then allocate nothing but their results.

    Parameters
    ----------
    drive
        The checked mapping (:meth:`DriveParams.check`).
    motor_stream, load_stream
        The names of the messages on the state topic and on the load topic (the same list
        when the load angles come with the motor angles).

    Raises
    ------
    MappingError
        If a mapped name is missing, naming it, the topic and the names the stream has.
    """

    def __init__(
        self, drive: DriveParams, motor_stream: Sequence[str], load_stream: Sequence[str]
    ) -> None:
        self.drive = drive
        self.motor_index = _indices(drive.motor_names, motor_stream, drive.state_topic, "motor")
        self.load_index = _indices(drive.load_names, load_stream, drive.load_stream, "load")
        n = len(drive.motor_names)
        self.n_joints = n
        self.motor_scale = np.asarray(drive.motor_scale, dtype=float)
        self.load_scale = np.asarray(drive.load_scale, dtype=float)
        self.motor_offset = np.asarray(drive.motor_offset, dtype=float)
        self.load_offset = np.asarray(drive.load_offset, dtype=float)
        self.effort_scale = np.asarray(drive.effort_scale, dtype=float)
        self.command_scale = np.asarray(drive.command_scale, dtype=float)
        #: command slot i of the drive's array holds hilc joint command_order[i]
        self.command_order = np.array(
            [list(drive.motor_names).index(name) for name in drive.command_joints], dtype=np.intp
        )

    def motor(self, values: Sequence[float], out: FloatArray) -> FloatArray:
        """The motor angles [rad] of one message's ``motor_field`` array, into ``out``."""
        np.take(np.asarray(values, dtype=float), self.motor_index, out=out)
        np.multiply(out, self.motor_scale, out=out)
        np.subtract(out, self.motor_offset, out=out)
        return out

    def load(self, values: Sequence[float], out: FloatArray) -> FloatArray:
        """The load angles [rad] of one message's ``load_field`` array, into ``out``."""
        np.take(np.asarray(values, dtype=float), self.load_index, out=out)
        np.multiply(out, self.load_scale, out=out)
        np.subtract(out, self.load_offset, out=out)
        return out

    def effort(self, values: Sequence[float]) -> FloatArray:
        """The applied torque [N m] per joint from one message's effort array."""
        out: FloatArray = np.asarray(values, dtype=float)[self.motor_index] * self.effort_scale
        return out

    def command(self, torque: FloatArray, out: FloatArray) -> FloatArray:
        """hilc's torque per joint [N m] as the drive's command array, into ``out``."""
        np.take(torque, self.command_order, out=out)
        np.multiply(out, self.command_scale[self.command_order], out=out)
        return out

    def torque_of_command(self, data: Sequence[float]) -> FloatArray:
        """Inverse of :meth:`command`: hilc's torque per joint of a recorded command."""
        values = np.asarray(data, dtype=float)
        if values.size != self.n_joints:
            raise MappingError(
                f"{self.drive.command_topic}: expected {self.n_joints} value(s) (one per "
                f"command joint), got {values.size}"
            )
        torque = np.empty(self.n_joints)
        torque[self.command_order] = values / self.command_scale[self.command_order]
        return torque


def _indices(wanted: Sequence[str], names: Sequence[str], topic: str, side: str) -> IntArray:
    where = {name: i for i, name in enumerate(names)}
    missing = [name for name in wanted if name not in where]
    if missing:
        raise MappingError(
            f"{topic}: the mapping's {side} name(s) {missing} are not in the stream: its "
            f"messages name {list(names)} (expected drive.{side}_names to be among them)"
        )
    return np.array([where[name] for name in wanted], dtype=np.intp)


class SampleGrid:
    """Numbers a drive's samples from their stamps alone: the stream's sample index.

    A drive samples on a grid of period ``dt`` (ros2_control's manager sleeps to absolute
    deadlines) and stamps each sample with its clock; the stamps scatter around the grid
    (wake-up jitter) and the clock may run slightly fast or slow. A JointState carries no
    sequence number, so the stamp is all there is. Each stamp is put on its nearest grid
    point; the grid's phase follows the stamps slowly (a first-order average of the
    residuals, time constant ``1 / track`` samples), so a drift of the drive's rate is
    followed and one late stamp moves it by little:

    * a stamp equal to the previous one is a duplicate (counted; index -1);
    * a stamp before the previous one goes backwards (counted; index -1);
    * a stamp more than ``ambiguous`` periods from its nearest grid point (half-way
      between two) is taken as the next sample in sequence and counted ``off_grid``
      (after :data:`REANCHOR_AFTER` of them in a row the grid takes the stamps' phase: the
      drive's clock stepped);
    * a stamp whose grid point skips indices tells how many samples the drive did not
      send, or the receiver lost (counted in ``missed``).

    Each method works on preallocated state: the controller calls :meth:`index` on its
    1 kHz path.

    Parameters
    ----------
    period_ns
        The sample period [ns].
    track
        The weight of one residual in the phase estimate [-].
    ambiguous
        Residual beyond which a stamp's grid point is not trusted [periods].
    """

    __slots__ = (
        "_last",
        "_origin",
        "_period",
        "_strays",
        "ambiguous",
        "backwards",
        "duplicates",
        "index_now",
        "missed",
        "off_grid",
        "period_ns",
        "samples",
        "track",
    )

    def __init__(self, period_ns: int, track: float = 1.0 / 64.0, ambiguous: float = 0.3) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns: expected a positive period, got {period_ns}")
        self.period_ns = int(period_ns)
        self._period = float(period_ns)
        self.track = float(track)
        self.ambiguous = float(ambiguous)
        self.reset()

    def reset(self) -> None:
        """Forget the grid and the counts (the next stamp is index 0)."""
        self._origin = 0.0
        self._last: int | None = None
        self._strays = 0
        self.index_now = -1
        self.samples = 0
        self.duplicates = 0
        self.backwards = 0
        self.off_grid = 0
        self.missed = 0

    def index(self, stamp_ns: int) -> int:
        """The stream index of a sample stamped ``stamp_ns`` [ns]; -1 for a duplicate or a
        stamp that goes backwards (neither is a new sample)."""
        last = self._last
        if last is None:
            self._origin = float(stamp_ns)
            self._last = stamp_ns
            self.index_now = 0
            self.samples = 1
            return 0
        if stamp_ns == last:
            self.duplicates += 1
            return -1
        if stamp_ns < last:
            self.backwards += 1
            return -1
        x = (stamp_ns - self._origin) / self._period
        m = math.floor(x + 0.5)
        residual = x - m
        n = self.index_now
        if abs(residual) > self.ambiguous or m <= n:
            m = n + 1
            self.off_grid += 1
            self._strays += 1
            if self._strays >= REANCHOR_AFTER:
                # the drive's clock stepped: a grid that no stamp fits any more is not
                # the drive's; take this one's as the new phase
                self._origin = stamp_ns - m * self._period
                self._strays = 0
        else:
            self._strays = 0
            # the mean of the residuals at first (the first stamp's own jitter leaves the
            # phase), then an exponential average
            weight = max(self.track, 1.0 / (self.samples + 1))
            self._origin += weight * residual * self._period
            if m > n + 1:
                self.missed += m - n - 1
        self.index_now = m
        self._last = stamp_ns
        self.samples += 1
        return m

    def grid_time(self, index: int) -> int:
        """The grid's time of stream index ``index`` [ns] (its current phase)."""
        return round(self._origin + index * self._period)


def align_stamps(
    stamps_ns: IntArray, anchor_stamps: IntArray, anchor_index: IntArray, period_ns: int
) -> IntArray:
    """Sample indices of recorded stamps, from the stamps whose index is known.

    The bag reader's numbering: a trial's commands say which drive stamp each answered
    (the controller's own numbering, :class:`SampleGrid`); every recorded stamp takes the
    index of its nearest anchor plus the whole periods between the two. Where the
    controller answered the sample, this is its index exactly; elsewhere (a sample the
    controller skipped, or whose command the recorder lost) it is the drive's grid near a
    known point, which no drift in between can shift.

    Parameters
    ----------
    stamps_ns
        Stamps to number [ns], shape ``(m,)``.
    anchor_stamps, anchor_index
        Stamps with a known index and those indices, shape ``(a,)`` each, ``a >= 1``.
    period_ns
        The sample period [ns].

    Returns
    -------
    ndarray
        int64 indices, shape ``(m,)``.
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    anchors = np.asarray(anchor_stamps, dtype=np.int64)
    index = np.asarray(anchor_index, dtype=np.int64)
    if anchors.size == 0:
        raise ValueError("align_stamps: expected at least one anchor")
    order = np.argsort(anchors, kind="stable")
    anchors, index = anchors[order], index[order]
    right = np.clip(np.searchsorted(anchors, stamps), 0, anchors.size - 1)
    left = np.clip(right - 1, 0, anchors.size - 1)
    nearer_left = np.abs(stamps - anchors[left]) <= np.abs(anchors[right] - stamps)
    nearest = np.where(nearer_left, left, right)
    delta = stamps - anchors[nearest]
    periods = np.floor_divide(delta + period_ns // 2, period_ns)
    return np.asarray(index[nearest] + periods, dtype=np.int64)


def stream_rate(stamps_ns: Sequence[int] | IntArray) -> float:
    """The sample rate of a stream [Hz]: its messages over the time they span, gaps left out.

    A gap (a difference over 1.5 times the median difference: samples the drive did not
    send, a stall of its host) splits the stamps into runs; the rate is the runs'
    intervals over their spans. Jitter then enters only through each run's ends (0.4 ms
    over 200 samples at 1 kHz: 0.2 %), and no number of missing samples biases it.
    Equal stamps (duplicates) are counted once.
    """
    stamps = np.unique(np.asarray(stamps_ns, dtype=np.int64))
    if stamps.size < 2:
        return math.nan
    diffs = np.diff(stamps)
    kept = diffs[diffs <= 1.5 * float(np.median(diffs))]
    return kept.size * 1e9 / float(kept.sum())


__all__ = [
    "FIELDS",
    "REANCHOR_AFTER",
    "DriveMap",
    "DriveParams",
    "MappingError",
    "SampleGrid",
    "align_stamps",
    "stream_rate",
]
