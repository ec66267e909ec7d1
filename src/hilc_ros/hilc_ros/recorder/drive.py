# rclpy ships py.typed but leaves much of its API unannotated.
# mypy: disable-error-code="no-untyped-call"
"""The recorder on a robot's drive: the trial window the controller defines, as it came.

A drive publishes continuously and its stamps are its own clock; which samples form a
trial is the controller's decision, announced on ``controller/trial_window``. So with
``interface: drive``:

* ``recorder/start`` *arms* the recorder for the trial of the latest arrays (the checks
  are today's: arrays held, every recorded topic with a matched publisher, no bag of that
  trial yet); the bag itself is created when the trial starts, so that a trial that never
  starts (homing failed) leaves nothing behind;
* the drive's messages of the last :data:`RING` samples are kept in memory, and on the
  ``start`` event every one stamped from half a period before sample 0 is written, then
  each that comes, up to half a period after the ``end`` event's last sample: the drive's
  messages exactly as they came (their stamps untouched), the commands of the trial
  (signed with the run's token, labelled with the trial), the window's events, the
  trial's arrays;
* the bag closes once the end is in and every state topic has delivered its last sample
  (or a later one: one writer per topic, delivered in order, so nothing of the trial is
  still on its way) with the command answering it, else ``completion_timeout`` after the
  end; an ``abort`` event closes it at once, marked aborted (``hilc.closed_by: abort``),
  and announces it: the learner learns nothing from it and goes on.

Log times are the receive times (as rosbag2 records them), so a bag shows where in the day
the trial ran; the drive's stamps stay in the headers.
"""

from __future__ import annotations

import contextlib
import gc
import json
import shutil
import time
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hilc_core.config import to_params
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from .. import bag
from ..framework import guarded
from ..framework.realtime import gc_paused
from ..protocol import MessageError, cdr, labels, names, window
from ..protocol.qos import drive_profile, topic_profile
from .config import RECORD_FAILED

if TYPE_CHECKING:
    from .node import RecorderNode

#: Drive messages kept per topic before a trial's start event arrives.
RING = 2000
#: Whether collection pauses while a window is recorded (see DriveRecorder._gc).
GC_OFF = True


class _Window:
    """The trial being recorded: its bag, its bounds, what has come."""

    def __init__(self, trial_id: int, path: Path) -> None:
        self.trial_id = trial_id
        self.path = path
        self.writer: bag.TrialBagWriter | None = None
        self.t0: int | None = None
        self.end: int | None = None
        self.samples: int | None = None
        self.last_stamp: dict[str, int] = {}
        self.answered_last = False
        self.deadline: float | None = None
        self.counts: dict[str, int] = {}


class DriveRecorder:
    """The recorder node's drive mode (see the module docstring).

    Parameters
    ----------
    node
        The recorder node (its configuration, token, arrays, bag directory, announcer).
    """

    def __init__(self, node: RecorderNode) -> None:
        self.node = node
        c = node.common
        self.drive = c.drive
        self.period_ns = node.period_ns
        self.half = self.period_ns // 2
        self.n_samples = c.n_samples
        self.state_topics = list(self.drive.state_topics)
        if node.params.record_ground_truth and self.drive.truth_topic:
            self.state_topics.append(self.drive.truth_topic)
        self.topics = [
            *self.state_topics,
            self.drive.command_topic,
            names.NEXT_TRIAL,
            names.TRIAL_WINDOW,
        ]
        self.msgtypes = {t: names.JOINT_STATE for t in self.state_topics}
        self.msgtypes[self.drive.command_topic] = names.FLOAT64_MULTI_ARRAY
        self._ring: dict[str, deque[tuple[int, int, bytes]]] = {
            t: deque(maxlen=RING) for t in self.state_topics
        }
        self._commands: deque[tuple[int, str, bytes]] = deque(maxlen=RING)
        self.armed: tuple[int, Path, bag.TrialBagWriter] | None = None
        self.window: _Window | None = None
        self.stale_commands = 0
        #: No garbage collection while a window is recorded: a collection of a process
        #: with rclpy loaded stalls it for tens of milliseconds, longer than a drive's
        #: broadcaster keeps samples for a reader that falls behind.
        self._gc = contextlib.ExitStack()
        qos = drive_profile(self.drive.reliable, c.n_samples)
        self.subs: dict[str, Any] = {}
        for topic in self.state_topics:
            self.subs[topic] = node.create_subscription(
                JointState, topic, guarded(node, self._state_callback(topic)), qos, raw=True
            )
        self.subs[self.drive.command_topic] = node.create_subscription(
            Float64MultiArray,
            self.drive.command_topic,
            guarded(node, self._on_command),
            drive_profile(True, c.n_samples),
            raw=True,
        )
        node.create_subscription(
            String,
            names.TRIAL_WINDOW,
            guarded(node, self._on_window),
            topic_profile(names.TRIAL_WINDOW),
            raw=True,
        )

    # ------------------------------------------------------------------ arming
    def arm(self) -> tuple[bool, str]:
        """``recorder/start``: record the trial of the latest arrays when it starts."""
        node = self.node
        if node._next is None:
            return False, (
                f"refused: no valid {names.NEXT_TRIAL} has arrived, so which trial to record "
                "is unknown"
            )
        ff, _raw = node._next
        if self.window is not None:
            if self.window.trial_id == ff.trial_id and not node.token.open:
                return True, f"recording trial {ff.trial_id} to {self.window.path}"
            return False, f"refused: trial {self.window.trial_id} is being recorded"
        unmatched = [t for t, sub in self.subs.items() if sub.get_publisher_count() < 1]
        if unmatched:
            return False, f"refused: no publisher matched yet on {', '.join(unmatched)}"
        # Created now, not when the trial starts: creating a bag costs up to a second (the
        # message definitions), and a drive's broadcaster keeps 10 samples for a reader
        # that falls behind (ros2_control's SystemDefaultsQoS), so a recorder busy at the
        # start would lose the trial's first second.
        custom = {bag.KEY_INTERFACE: "drive", bag.KEY_DRIVE: json.dumps(to_params(self.drive))}
        writer = node.create_bag(ff.trial_id, custom, self.msgtypes)
        if isinstance(writer, str):
            return False, writer
        path = writer.path
        self.armed = (ff.trial_id, path, writer)
        return True, f"recording trial {ff.trial_id} to {path} (when it starts)"

    # ------------------------------------------------------------------ inputs
    def _state_callback(self, topic: str) -> Any:
        ring = self._ring[topic]

        def on_message(raw: bytes) -> None:
            received = time.time_ns()
            stamp = cdr.joint_state_stamp_ns(raw)
            w = self.window
            if w is None or w.writer is None:
                ring.append((stamp, received, bytes(raw)))
                return
            self._take_state(w, topic, stamp, received, raw)

        return on_message

    def _take_state(self, w: _Window, topic: str, stamp: int, received: int, raw: bytes) -> None:
        assert w.t0 is not None
        if stamp < w.t0 - self.half:
            return
        w.last_stamp[topic] = max(stamp, w.last_stamp.get(topic, stamp))
        if w.end is not None and stamp > w.end + self.half:
            self._check(w)
            return
        self._write(w, topic, received, raw)
        self._check(w)

    def _on_command(self, raw: bytes) -> None:
        received = time.time_ns()
        try:
            label, _values = cdr.parse_float64_multiarray(raw)
        except ValueError:
            return
        if not self.node.token.accepts(label):
            self.node.stranger_commands += 1
            return
        w = self.window
        if w is None or w.writer is None:
            self._commands.append((received, label, bytes(raw)))
            return
        self._take_command(w, received, label, raw)

    def _take_command(self, w: _Window, received: int, label: str, raw: bytes) -> None:
        fields = labels.parse(label)
        trial = fields.get(labels.TRIAL)
        if trial is None:
            # outside a trial (hold) or the watchdog's: within the window it is the trial's
            if w.end is None and w.t0 is not None:
                self._write(w, self.drive.command_topic, received, raw)
            return
        if trial != str(w.trial_id):
            self.stale_commands += 1
            return
        self._write(w, self.drive.command_topic, received, raw)
        if labels.value(label, labels.SAMPLE) == self.n_samples - 1:
            w.answered_last = True
            self._check(w)

    def _on_window(self, raw: bytes) -> None:
        node = self.node
        try:
            event = window.parse_window(str(cdr.deserialize(raw, String).data), node.token)
        except MessageError as exc:
            node.log.warning(f"{names.TRIAL_WINDOW}: {exc}; ignored")
            return
        w = self.window
        if event.event == window.START:
            armed = self.armed
            if armed is None or armed[0] != event.trial_id or w is not None:
                node.log.warning(f"{event.line()}: not armed for it; not recorded")
                return
            self._open(event, raw)
            return
        if w is None or w.trial_id != event.trial_id or w.writer is None:
            if event.event == window.FAILED and self.armed and self.armed[0] == event.trial_id:
                self._disarm()
                node.log.warning(f"{event.line()}; nothing recorded")
            return
        self._write(w, names.TRIAL_WINDOW, time.time_ns(), raw)
        if event.event == window.END:
            w.end, w.samples = event.stamp_ns, event.samples
            w.deadline = time.monotonic() + node.params.completion_timeout
            self._check(w)
        elif event.event == window.ABORT:
            self._close(w, "abort", announce=True)

    def _disarm(self) -> None:
        """The armed trial will not start: its bag, still empty, is removed."""
        if self.armed is None:
            return
        _trial, path, writer = self.armed
        self.armed = None
        with contextlib.suppress(bag.BagError):
            writer.close()
        shutil.rmtree(path, ignore_errors=True)

    def _open(self, event: window.WindowEvent, raw: bytes) -> None:
        node = self.node
        assert self.armed is not None
        trial_id, path, writer = self.armed
        assert node._next is not None
        ff, next_raw = node._next
        if ff.trial_id != trial_id:
            node.log.error(
                f"trial {trial_id} started, but the recorder holds trial {ff.trial_id}'s "
                "arrays; not recorded"
            )
            self._disarm()
            return
        self.armed = None
        w = _Window(trial_id, path)
        w.t0 = event.stamp_ns
        w.writer = writer
        self.window = w
        if GC_OFF:
            self._gc.enter_context(gc_paused(collect_before=False, collect_after=False))
        now = time.time_ns()
        self._write(w, names.NEXT_TRIAL, now, next_raw)
        self._write(w, names.TRIAL_WINDOW, now, raw)
        for topic, ring in self._ring.items():
            kept = list(ring)
            ring.clear()
            for stamp, received, data in kept:
                self._take_state(w, topic, stamp, received, data)
        kept_commands = list(self._commands)
        self._commands.clear()
        for received, label, data in kept_commands:
            self._take_command(w, received, label, data)
        node.log.info(f"recording trial {trial_id} to {path} from drive stamp {w.t0}")

    def _write(self, w: _Window, topic: str, received: int, raw: bytes) -> None:
        assert w.writer is not None
        try:
            w.writer.write(topic, received, raw)
        except bag.BagError as exc:
            self.window = None
            self.node.bags_incomplete += 1
            self.node.log.error(f"{RECORD_FAILED} {w.trial_id}: {exc}")
            return
        w.counts[topic] = w.counts.get(topic, 0) + 1

    # ------------------------------------------------------------------ closing
    def _check(self, w: _Window) -> None:
        """Close the bag once the end is in and nothing of the trial is on its way."""
        if w.end is None or self.window is not w:
            return
        if all(w.last_stamp.get(t, -1) >= w.end - self.half for t in self.state_topics) and (
            w.answered_last
        ):
            self._close(w, "complete", announce=True)

    def on_timer(self) -> None:
        """The completion timeout after the end event."""
        w = self.window
        if w is not None and w.deadline is not None and time.monotonic() >= w.deadline:
            self._close(w, "timeout", announce=True)

    def _close(self, w: _Window, reason: str, announce: bool) -> None:
        node = self.node
        self.window = None
        self._gc.close()
        gc.collect()  # with the bag closed: no trial's samples are flowing
        if w.writer is None:
            return
        lacking = [
            t for t in self.state_topics if w.last_stamp.get(t, -1) < (w.end or 0) - self.half
        ]
        try:
            w.writer.close(
                {
                    bag.KEY_CLOSED_BY: reason,
                    bag.KEY_MISSING: json.dumps({t: {"missing": 1, "first": -1} for t in lacking}),
                }
            )
        except bag.BagError as exc:
            node.bags_incomplete += 1
            node.log.error(f"{RECORD_FAILED} {w.trial_id}: {exc}")
            return
        counts = ", ".join(f"{t} {n}" for t, n in w.counts.items())
        if reason == "abort":
            node.log.warning(f"trial {w.trial_id}: bag {w.path} closed, aborted ({counts})")
        elif lacking:
            node.log.warning(
                f"trial {w.trial_id}: bag {w.path} closed ({reason}); the end of "
                f"{', '.join(lacking)} never came ({counts})"
            )
        else:
            node.log.info(f"trial {w.trial_id}: bag {w.path} complete ({counts})")
        node.bags_complete += 1
        if announce and node._recorded_pub is not None:
            node._recorded_pub.publish(String(data=str(w.path)))
        node.diagnostics.publish()

    def close(self) -> None:
        """On shutdown: close an open bag (not announced); an armed one is removed."""
        w = self.window
        if w is not None:
            self._close(w, "shutdown", announce=False)
        self._disarm()

    @property
    def recording(self) -> int | None:
        """The trial being recorded, or None."""
        return None if self.window is None else self.window.trial_id


__all__ = ["RING", "DriveRecorder"]
