"""The ``recorder`` node: one bag per trial, announced when it holds every sample.

``recorder/start`` (std_srvs/Trigger) opens ``<output_dir>/trial_<id:03d>`` for the trial
of the latest valid ``learner/next_trial`` (latched, validated as the controller does)
and writes that message once, at t = 0. Then it records the per-sample topics, the
commands and ``joint_sim/trial_done`` as the CDR bytes that arrive (subscriptions with
``raw=True``: no conversion into Python messages, which is where rclpy's "Unable to
convert" failures happen, and no decoding cost; stamps and labels are read from the
bytes by :mod:`hilc_ros.protocol.cdr`, and the bag stores exact CDR).

A bag that cannot be written (a full disk) is left as it is, marked incomplete, and not
announced; the error line (``cannot record trial <id>: ...``) names the cause, and the
node goes on. A failing callback does not end the node, and costs only its message: every
callback is :func:`hilc_ros.framework.executor.guarded` (under the EventsExecutor a
callback that raises would leave the messages queued behind it untaken).

The bag closes when ``trial_done`` has arrived and every sample of the plant's
per-sample topics is in (the encoders and, when recorded, the ground truth) and the
commands are: all of them, or the answer to the last sample (each topic has one writer
and RELIABLE delivery is in order, so nothing sent before it is still on its way: a
sample lost on the way is repaired by the DDS, possibly seconds later). Otherwise it
closes ``completion_timeout`` after ``trial_done``: complete if the plant's samples are
all in (a real-time controller may leave samples unanswered; they are listed), else
incomplete (the log and the bag's metadata say what is missing; the learner's gap policy
decides whether the bag is usable). Commands labelled with another trial (``trial=<id>``,
a late repair of the previous trial's) are never recorded in this trial's bag. Its
absolute path is then published on
``recorder/trial_recorded`` (latched, so a late learner still sees the last one).
``recorder/stop`` closes a bag early without announcing it. Bag layout, timestamps and
custom data: :mod:`hilc_ros.bag`.

Strangers (docs/SECURITY.md): with a ``run_token`` it holds only its run's arrays, records
only commands signed with the token (others are counted as ``stranger_commands``), and
refuses ``recorder/stop``: in a run nothing may close a bag but the trial's end. A repeated
``recorder/start`` while the bag of the latest arrays' trial is open answers success with
that bag (a stranger's call that came first cannot make the orchestrator's fail).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hilc_core.ilc import Feedforward
from rosbags.interfaces import Qos
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String, UInt32
from std_srvs.srv import Trigger

from .. import bag
from ..framework import ERROR, OK, WARN, HilcNode, NodeSpec, Status, guarded
from ..framework import main as run_node
from ..protocol import MessageError, cdr, labels, names, unpack_feedforward, window
from ..protocol.qos import bag_profile, offered_profile, reader_profile, topic_profile
from ..protocol.stamps import dt_ns
from .config import RECORD_FAILED, RecorderParams
from .drive import DriveRecorder

#: How often the completion deadline is checked [s].
TIMEOUT_CHECK_PERIOD = 0.05

SPEC = NodeSpec(
    name=names.RECORDER,
    config=RecorderParams,
    summary=(
        "hilc recorder: one rosbag2 bag (MCAP, metadata version 9) per trial. recorder/start "
        "opens <output_dir>/trial_<id:03d> for the trial of the latest learner/next_trial; "
        "the bag closes once joint_sim/trial_done has arrived and every sample is in (or "
        "completion_timeout after trial_done), and its path is published on "
        "recorder/trial_recorded. recorder/stop closes a bag early (not announced)."
    ),
    examples=(
        "ros2 run hilc_ros recorder --ros-args --params-file config/hilc.yaml "
        "-p output_dir:=runs/latest/bags",
    ),
    hot_path=True,
)


class _OpenBag:
    """The bag being recorded and which samples it holds, on every per-sample topic."""

    def __init__(
        self,
        writer: bag.TrialBagWriter,
        trial_id: int,
        n_samples: int,
        sample_topics: Sequence[str],
    ) -> None:
        self.writer = writer
        self.trial_id = trial_id
        self.n_samples = n_samples
        self.sample_topics = tuple(sample_topics)
        self.seen = {topic: bytearray(n_samples) for topic in self.sample_topics}
        self.count = dict.fromkeys(self.sample_topics, 0)
        self.done: int | None = None
        self.deadline: float | None = None
        self.last_motor_ns = 0

    def mark(self, topic: str, k: int) -> None:
        if 0 <= k < self.n_samples and not self.seen[topic][k]:
            self.seen[topic][k] = 1
            self.count[topic] += 1

    @property
    def expected(self) -> int:
        """Samples the trial has: ``trial_done``'s count (a trial aborted early has fewer)."""
        return self.n_samples if self.done is None else min(self.done, self.n_samples)

    def plant_complete(self) -> bool:
        """Every sample of the plant's topics (all but the commands) is in."""
        if self.done is None:
            return False
        n = self.expected
        return all(
            self.seen[t].count(1, 0, n) == n
            for t in self.sample_topics
            if t != names.TORQUE_COMMAND
        )

    def complete(self) -> bool:
        """The plant's samples, and every command or the answer to the last sample."""
        if not self.plant_complete():
            return False
        n = self.expected
        commands = self.seen.get(names.TORQUE_COMMAND)
        return commands is None or n == 0 or bool(commands[n - 1]) or commands.count(1, 0, n) == n

    def missing(self) -> dict[str, dict[str, int]]:
        """Per topic: how many samples are missing and the first missing index."""
        out = {}
        for topic in self.sample_topics:
            n_missing = self.n_samples - self.count[topic]
            if n_missing:
                out[topic] = {"missing": n_missing, "first": self.seen[topic].index(0)}
        return out


class RecorderNode(HilcNode):
    """The ``recorder`` node (see the module docstring)."""

    SPEC = SPEC

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.params: RecorderParams = self.config
        c = self.common
        self.n_samples = c.n_samples
        self.period_ns = dt_ns(c.dt)
        self.output_dir = Path(self.params.output_dir).resolve()
        self._bag: _OpenBag | None = None
        self._next: tuple[Feedforward, bytes] | None = None
        self.dropped = 0
        self.stale_commands = 0
        self.rejected_next_trial = 0
        self.stranger_commands = 0
        self.bags_complete = 0
        self.bags_incomplete = 0
        self._last_incomplete: str | None = None
        self.topics = list(bag.RECORDED_TOPICS)
        if self.params.record_ground_truth:
            self.topics.append(names.GROUND_TRUTH)
        # the controller's abort of a trial (a safety rule, a stop) is part of its record
        self.topics.append(names.TRIAL_WINDOW)
        #: Every recorded topic with one message per sample: a bag is complete when each
        #: holds them all.
        self.sample_topics = [t for t in self.topics if names.TOPICS[t].qos is names.Qos.SAMPLE]
        self._recorded_pub: Any = None
        #: The drive mode (``interface: drive``), else None.
        self.drive: DriveRecorder | None = None
        self.diagnostics.add("recording", self._status)

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        n = self.n_samples
        self.create_subscription(
            Float64MultiArray,
            names.NEXT_TRIAL,
            guarded(self, self._on_next_trial),
            reader_profile(names.NEXT_TRIAL),
            raw=True,
        )
        self._recorded_pub = self.create_publisher(
            String, names.TRIAL_RECORDED, topic_profile(names.TRIAL_RECORDED)
        )
        if self.common.interface == "drive":
            bag.warm_up()  # the message definitions, before any trial
            self.drive = DriveRecorder(self)
            self.topics = list(self.drive.topics)
            self.create_service(Trigger, names.RECORD_START, self._on_start)
            self.create_service(Trigger, names.RECORD_STOP, self._on_stop)
            self.create_timer(TIMEOUT_CHECK_PERIOD, guarded(self, self.drive.on_timer))
            self.log.info(
                f"recorder configured: interface drive, bags in {self.output_dir}, topics "
                f"{', '.join(self.topics)}, {self.n_samples} samples per trial, completion "
                f"timeout {self.params.completion_timeout} s"
            )
            return
        self._sample_subs: dict[str, Any] = {}
        for topic in (names.MOTOR_ENCODER, names.LOAD_ENCODER, names.GROUND_TRUTH):
            if topic in self.topics:
                self._sample_subs[topic] = self.create_subscription(
                    JointState,
                    topic,
                    guarded(self, self._joint_state_callback(topic)),
                    topic_profile(topic, n),
                    raw=True,
                )
        self._sample_subs[names.TORQUE_COMMAND] = self.create_subscription(
            Float64MultiArray,
            names.TORQUE_COMMAND,
            guarded(self, self._on_torque),
            topic_profile(names.TORQUE_COMMAND, n),
            raw=True,
        )
        self.create_subscription(
            UInt32,
            names.TRIAL_DONE,
            guarded(self, self._on_trial_done),
            topic_profile(names.TRIAL_DONE),
            raw=True,
        )
        self.create_subscription(
            String,
            names.TRIAL_WINDOW,
            guarded(self, self._on_window),
            topic_profile(names.TRIAL_WINDOW),
            raw=True,
        )
        self.create_service(Trigger, names.RECORD_START, self._on_start)
        self.create_service(Trigger, names.RECORD_STOP, self._on_stop)
        # One steady timer checks the completion deadline (no timer created per trial).
        self.create_timer(TIMEOUT_CHECK_PERIOD, guarded(self, self._on_timer))
        self.log.info(
            f"recorder configured: bags in {self.output_dir}, topics {', '.join(self.topics)}, "
            f"{self.n_samples} samples per trial, completion timeout "
            f"{self.params.completion_timeout} s"
        )

    # ------------------------------------------------------------------ services
    def _on_start(self, _request: Any, response: Any) -> Any:
        ok, text = self.start_bag()
        response.success, response.message = ok, text
        return response

    def _on_stop(self, _request: Any, response: Any) -> Any:
        if not self.token.open:
            response.success, response.message = (
                False,
                (
                    "refused: this recorder belongs to an orchestrated run, whose bags close "
                    "at their trial's end only"
                ),
            )
            return response
        if self._bag is None:
            response.success, response.message = False, "no bag is open"
            return response
        path = self._close("stop", announce=False)
        response.success, response.message = True, f"closed {path} early (not announced)"
        return response

    def start_bag(self) -> tuple[bool, str]:
        """Open the bag of the latest trial; (False, why) if it cannot be."""
        if not self._active:
            return False, "refused: the recorder is not active"
        if self.drive is not None:
            return self.drive.arm()
        if self._next is None:
            return False, (
                f"refused: no valid {names.NEXT_TRIAL} has arrived, so which trial to "
                "record is unknown"
            )
        b = self._bag
        if b is not None and not self.token.open and b.trial_id == self._next[0].trial_id:
            # The call was repeated, or a stranger's came first: the bag of the trial of
            # the latest arrays is the one the caller wants.
            return True, f"recording trial {b.trial_id} to {b.writer.path}"
        if self._bag is not None:
            return False, (
                f"refused: the bag of trial {self._bag.trial_id} ({self._bag.writer.path}) "
                f"is still open; call {names.RECORD_STOP} first"
            )
        unmatched = [t for t, sub in self._sample_subs.items() if sub.get_publisher_count() < 1]
        if unmatched:
            # A per-sample message is VOLATILE: one published before this reader was
            # matched is lost to the bag. The caller retries.
            return False, f"refused: no publisher matched yet on {', '.join(unmatched)}"
        ff, raw = self._next
        writer = self.create_bag(ff.trial_id)
        if isinstance(writer, str):
            return False, writer
        path = writer.path
        b = _OpenBag(writer, ff.trial_id, self.n_samples, self.sample_topics)
        self._bag = b
        if not self._write(b, names.NEXT_TRIAL, 0, raw):
            return False, f"refused: cannot write {path}"
        self.log.info(f"recording trial {ff.trial_id} to {path}")
        return True, f"recording trial {ff.trial_id} to {path}"

    def create_bag(
        self,
        trial_id: int,
        custom: Mapping[str, str] | None = None,
        msgtypes: Mapping[str, str] | None = None,
    ) -> bag.TrialBagWriter | str:
        """A new bag for ``trial_id`` under ``output_dir``, or the refusal's text.

        ``custom`` adds to the trial's metadata, ``msgtypes`` names the topics' types
        where they are not the protocol's. A failure to create it is logged
        (:data:`RECORD_FAILED`).
        """
        path = bag.bag_path(self.output_dir, trial_id)
        if path.exists():
            return f"refused: {path} exists already (a bag is never overwritten)"
        data = bag.trial_custom_data(
            trial_id, self.common.dt, self.n_samples, self.common.joint_names,
            self.get_namespace(),
        )  # fmt: skip
        data.update(custom or {})
        try:
            return bag.TrialBagWriter(
                path,
                data,
                self.topics,
                n_samples=self.n_samples,
                namespace=self.get_namespace(),
                qos={topic: self._offered(topic) for topic in self.topics},
                msgtypes=msgtypes,
            )
        except bag.BagError as exc:
            self.log.error(f"{RECORD_FAILED} {trial_id}: {exc}")
            return f"refused: {exc}"

    def _offered(self, topic: str) -> list[Qos]:
        """The QoS of the topic's current publishers (the protocol's if there is none)."""
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:
            return [bag_profile(topic, self.n_samples)]
        return [offered_profile(info.qos_profile, topic, self.n_samples) for info in infos]

    # ------------------------------------------------------------------ inputs
    def _on_next_trial(self, raw: bytes) -> None:
        """Keep the latest valid trial arrays (and their exact bytes, for the bag)."""
        try:
            ff = unpack_feedforward(
                cdr.deserialize(raw, Float64MultiArray),
                self.common.n_joints,
                self.n_samples,
                self.token,
            )
        except MessageError as exc:
            self.rejected_next_trial += 1
            self.log.error(f"rejected {names.NEXT_TRIAL}: {exc}; keeping the last valid one")
            return
        self._next = (ff, bytes(raw))
        self.log.info(f"trial {ff.trial_id} arrays received")

    def _joint_state_callback(self, topic: str) -> Callable[[bytes], None]:
        def on_message(raw: bytes) -> None:
            b = self._bag
            if b is None:
                self.dropped += 1
                return
            stamp = cdr.joint_state_stamp_ns(raw)
            if not self._write(b, topic, stamp, raw):
                return
            if topic == names.MOTOR_ENCODER:
                b.last_motor_ns = stamp
            if topic in b.seen:
                k, rest = divmod(stamp, self.period_ns)
                if not rest:
                    b.mark(topic, k)
                    self._check(b)

        return on_message

    def _on_torque(self, raw: bytes) -> None:
        b = self._bag
        if b is None:
            self.dropped += 1
            return
        try:
            label, _values = cdr.parse_float64_multiarray(raw)
        except ValueError:
            label = ""
        if not self.token.accepts(label):
            self.stranger_commands += 1  # never in the bag: the learner must not see it
            return
        trial = labels.parse(label).get(labels.TRIAL)
        if trial is not None and trial != str(b.trial_id):
            self.stale_commands += 1  # another trial's, repaired late by the DDS
            return
        k = labels.value(label, labels.SAMPLE)
        # A command that answers no sample (the watchdog's) gets the time of the latest
        # motor sample, when it was commanded.
        if not self._write(
            b, names.TORQUE_COMMAND, b.last_motor_ns if k is None else k * self.period_ns, raw
        ):
            return
        if k is not None:
            b.mark(names.TORQUE_COMMAND, k)
            self._check(b)

    def _on_window(self, raw: bytes) -> None:
        """joint_sim makes the trials; the controller may abort one (a safety rule, a
        stop): its bag closes at once, marked aborted, and is announced (the learner then
        learns nothing from it)."""
        b = self._bag
        if b is None:
            return
        try:
            event = window.parse_window(str(cdr.deserialize(raw, String).data), self.token)
        except MessageError:
            return
        if event.event != window.ABORT or event.trial_id != b.trial_id:
            return
        if self._write(b, names.TRIAL_WINDOW, (event.samples or 0) * self.period_ns, raw):
            self._close("abort")

    def _on_trial_done(self, raw: bytes) -> None:
        b = self._bag
        if b is None:
            self.dropped += 1
            return
        try:
            n = int(cdr.deserialize(raw, UInt32).data)
        except MessageError as exc:
            self.log.error(f"{names.TRIAL_DONE}: {exc}; ignored")
            return
        if not self._write(b, names.TRIAL_DONE, bag.trial_done_stamp_ns(n, self.period_ns), raw):
            return
        if b.done is not None:
            self.log.warning(f"trial {b.trial_id}: a second trial_done ({n}); recorded")
            return
        b.done = n
        if n != self.n_samples:
            self.log.warning(
                f"trial {b.trial_id}: trial_done after {n} samples, expected {self.n_samples}"
            )
        if self._check(b):
            return
        if self.params.completion_timeout <= 0:
            self._close("timeout")
        else:
            b.deadline = time.monotonic() + self.params.completion_timeout

    def _write(self, b: _OpenBag, topic: str, stamp: int, raw: bytes) -> bool:
        """Write one message to the open bag; False (the bag given up) if it cannot be."""
        try:
            b.writer.write(topic, stamp, raw)
        except bag.BagError as exc:
            self._give_up(b, exc)
            return False
        return True

    def _give_up(self, b: _OpenBag, exc: bag.BagError) -> None:
        """A bag that cannot be written (a full disk): it stays as it is, marked open
        (incomplete: the reader refuses it, a resumed run sets it aside), and is not
        announced; the node goes on and records the next trial if it can."""
        if self._bag is b:
            self._bag = None
        self.bags_incomplete += 1
        self._last_incomplete = f"trial {b.trial_id}: {exc}"
        self.log.error(f"{RECORD_FAILED} {b.trial_id}: {exc}")
        self.diagnostics.publish()

    def _check(self, b: _OpenBag) -> bool:
        """Close the bag if it is complete; True if it was."""
        if b.done is not None and b.complete():
            self._close("complete")
            return True
        return False

    def _on_timer(self) -> None:
        """Close a bag whose samples did not all come within the timeout after trial_done."""
        b = self._bag
        if b is not None and b.deadline is not None and time.monotonic() >= b.deadline:
            self._close("complete" if b.plant_complete() else "timeout")

    # ------------------------------------------------------------------ closing
    def _close(self, reason: str, announce: bool = True) -> Path:
        """Close the open bag (metadata says why and what is missing); announce it."""
        b = self._bag
        assert b is not None
        self._bag = None
        missing = b.missing()
        path = b.writer.path
        try:
            b.writer.close({bag.KEY_CLOSED_BY: reason, bag.KEY_MISSING: json.dumps(missing)})
        except bag.BagError as exc:
            self._give_up(b, exc)
            return path
        counts = ", ".join(f"{t} {n}" for t, n in b.writer.counts.items())
        lost = {t: m for t, m in missing.items() if t != names.TORQUE_COMMAND}
        if missing and not lost:
            m = missing[names.TORQUE_COMMAND]
            self.bags_complete += 1
            self._last_incomplete = None
            self.log.info(
                f"trial {b.trial_id}: bag {path} complete ({counts}); {m['missing']} "
                f"sample(s) never answered by a command (first {m['first']}: a real-time "
                "controller missed them)"
            )
        elif missing:
            what = "; ".join(
                f"{t}: {m['missing']} missing, first at sample {m['first']}"
                for t, m in missing.items()
            )
            trial_done = "no trial_done" if b.done is None else f"trial_done {b.done}"
            self.bags_incomplete += 1
            self._last_incomplete = f"trial {b.trial_id}: {what}"
            self.log.warning(
                f"trial {b.trial_id}: bag {path} closed ({reason}, {trial_done}) with samples "
                f"missing: {what}"
            )
        else:
            self.bags_complete += 1
            self._last_incomplete = None
            self.log.info(f"trial {b.trial_id}: bag {path} complete ({counts})")
        if announce and self._recorded_pub is not None:
            self._recorded_pub.publish(String(data=str(path)))
        self.diagnostics.publish()
        return path

    def close(self) -> None:
        """On shutdown: close an open bag so that what was recorded is kept."""
        if self.drive is not None:
            self.drive.close()
        if self._bag is not None:
            self._close("shutdown", announce=False)

    def _status(self) -> Status:
        b = self._bag
        recording = None if b is None else b.trial_id
        if self.drive is not None:
            recording = self.drive.recording
        values = {
            "recording": "none" if recording is None else str(recording),
            "bags_complete": self.bags_complete,
            "bags_incomplete": self.bags_incomplete,
            "dropped_outside_a_bag": self.dropped,
            "stale_commands": self.stale_commands,
            "stranger_commands": self.stranger_commands,
            "rejected_next_trial": self.rejected_next_trial,
            "output_dir": str(self.output_dir),
        }
        if b is not None:
            values.update({f"received {t}": n for t, n in b.count.items()})
        if self._last_incomplete is not None:
            return Status(ERROR, f"last incomplete bag: {self._last_incomplete}", values)
        if self.rejected_next_trial:
            return Status(WARN, f"{self.rejected_next_trial} rejected arrays", values)
        what = "idle" if b is None else f"recording trial {b.trial_id}"
        return Status(OK, what if self._active else "inactive", values)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``recorder``."""
    return run_node(RecorderNode, argv)


__all__ = ["SPEC", "RecorderNode", "main"]
