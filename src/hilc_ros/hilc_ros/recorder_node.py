"""The ``recorder`` node: one bag per trial, announced when it holds every sample.

``/recorder/start`` (std_srvs/Trigger) opens ``<output_dir>/trial_<id:03d>`` for the trial
of the latest valid ``/hilc/next_trial`` (latched, validated as the controller does) and
writes that message once, at t = 0. Then it records, as the CDR bytes that arrive
(subscriptions with ``raw=True``: exact, and no decoding cost):

* ``/joint_sim/motor_encoder``, ``/joint_sim/load_encoder``, ``/hilc/torque_command``,
  ``/joint_sim/trial_done``, and ``/joint_sim/ground_truth`` if ``record_ground_truth``.

The bag closes when ``trial_done`` has arrived and every sample is in (motor, load and
torque, one per sample), or ``completion_timeout`` after ``trial_done`` (the log says what
is missing); its absolute path is then published on ``/hilc/trial_recorded``
(RELIABLE, TRANSIENT_LOCAL, depth 1, so a late learner still sees the last one).
``/recorder/stop`` closes a bag early without announcing it. Bag layout, timestamps and
custom data: :mod:`hilc_ros.bag`.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hilc_core.ilc import Feedforward
from hilc_core.params import CommonParams
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String, UInt32
from std_srvs.srv import Trigger

from . import bag
from .messages import MessageError, sample_period_ns, unpack_feedforward
from .node_support import declare_common, declare_config, run_node, spin_events
from .params import RecorderParams

NODE_NAME = "recorder"
START_SERVICE = "/recorder/start"
STOP_SERVICE = "/recorder/stop"
RECORDED_TOPIC = "/hilc/trial_recorded"
#: Topics with one message per sample (the bag is complete when each has them all).
SAMPLE_TOPICS = bag.SAMPLE_TOPICS
#: How often the completion deadline is checked [s].
TIMEOUT_CHECK_PERIOD = 0.05

DESCRIPTION = """\
hilc recorder: one rosbag2 bag (MCAP, metadata version 9) per trial.

/recorder/start opens <output_dir>/trial_<id:03d> for the trial of the latest
/hilc/next_trial; the bag closes once /joint_sim/trial_done has arrived and every sample
is in (or completion_timeout after trial_done), and its path is published on
/hilc/trial_recorded. /recorder/stop closes a bag early (not announced).

Topics
  subscribes /joint_sim/motor_encoder, /joint_sim/load_encoder, /joint_sim/ground_truth
             (sensor_msgs/JointState), /hilc/torque_command (std_msgs/Float64MultiArray),
             /joint_sim/trial_done (std_msgs/UInt32): RELIABLE, VOLATILE
             /hilc/next_trial (std_msgs/Float64MultiArray): RELIABLE, TRANSIENT_LOCAL, 1
  publishes  /hilc/trial_recorded (std_msgs/String): RELIABLE, TRANSIENT_LOCAL, depth 1
  services   /recorder/start, /recorder/stop (std_srvs/Trigger)
"""

EPILOG = """\
Parameters (the /** section and the recorder section of the parameter file):
  output_dir           directory that receives one bag per trial
  record_ground_truth  also record /joint_sim/ground_truth (simulation only)
  completion_timeout   seconds to wait for missing samples after trial_done

Example:
  ros2 run hilc_ros recorder --ros-args --params-file config/hilc.yaml \\
      -p output_dir:=runs/latest/bags
"""


def offered_qos(profile: Any, topic: str) -> Qos:
    """A discovered publisher's QoS (rclpy ``QoSProfile``) as a rosbags profile.

    DDS discovery does not carry a writer's history and depth (rmw reports UNKNOWN, 0);
    those are filled in from the protocol so that ``ros2 bag play`` gets a usable profile.
    """
    protocol = bag.protocol_qos(topic)
    history = QosHistory.__members__.get(profile.history.name, QosHistory.UNKNOWN)
    depth = int(profile.depth)
    if history in (QosHistory.UNKNOWN, QosHistory.SYSTEM_DEFAULT):
        history, depth = protocol.history, protocol.depth
    return Qos(
        history,
        depth,
        QosReliability.__members__.get(profile.reliability.name, QosReliability.UNKNOWN),
        QosDurability.__members__.get(profile.durability.name, QosDurability.UNKNOWN),
        bag.duration_to_qos_time(profile.deadline.nanoseconds),
        bag.duration_to_qos_time(profile.lifespan.nanoseconds),
        QosLiveliness.__members__.get(profile.liveliness.name, QosLiveliness.UNKNOWN),
        bag.duration_to_qos_time(profile.liveliness_lease_duration.nanoseconds),
        bool(profile.avoid_ros_namespace_conventions),
    )


class _OpenBag:
    """The bag being recorded and which samples it holds."""

    def __init__(self, writer: bag.TrialBagWriter, trial_id: int, n_samples: int) -> None:
        self.writer = writer
        self.trial_id = trial_id
        self.n_samples = n_samples
        self.seen = {topic: bytearray(n_samples) for topic in SAMPLE_TOPICS}
        self.count = dict.fromkeys(SAMPLE_TOPICS, 0)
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

    def complete(self) -> bool:
        if self.done is None:
            return False
        n = self.expected
        return all(self.seen[t].count(1, 0, n) == n for t in SAMPLE_TOPICS)

    def missing(self) -> dict[str, dict[str, int]]:
        """Per topic: how many samples are missing and the first missing index."""
        out = {}
        for topic in SAMPLE_TOPICS:
            n_missing = self.n_samples - self.count[topic]
            if n_missing:
                out[topic] = {"missing": n_missing, "first": self.seen[topic].index(0)}
        return out


class RecorderNode(Node):
    """The ``recorder`` node.

    Raises
    ------
    hilc_core.config.ConfigError
        If a parameter is invalid (the message names it).
    """

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.common: CommonParams = declare_common(self)
        self.params: RecorderParams = declare_config(self, RecorderParams, prefix="")
        c = self.common
        self.n_samples = c.n_samples
        self.period_ns = sample_period_ns(c.dt)
        self.output_dir = Path(self.params.output_dir).resolve()
        self.log = self.get_logger()
        self._bag: _OpenBag | None = None
        self._next: tuple[Feedforward, bytes] | None = None
        self.dropped = 0
        self.rejected_next_trial = 0

        latched = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        # A reliable writer with KEEP_LAST 100 overwrites what a slow reader has not
        # acknowledged yet; DDS acknowledges on arrival in the reader's history, so a
        # history as deep as a whole trial lets the recorder fall behind without loss.
        deep = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.n_samples + 100,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        self.topics = list(bag.RECORDED_TOPICS)
        if self.params.record_ground_truth:
            self.topics.append(bag.GROUND_TRUTH_TOPIC)
        self.create_subscription(
            Float64MultiArray, bag.NEXT_TRIAL_TOPIC, self._on_next_trial, latched, raw=True
        )
        for topic in (bag.MOTOR_TOPIC, bag.LOAD_TOPIC, bag.GROUND_TRUTH_TOPIC):
            if topic in self.topics:
                self.create_subscription(
                    JointState, topic, self._joint_state_callback(topic), deep, raw=True
                )
        self.create_subscription(
            Float64MultiArray, bag.TORQUE_TOPIC, self._on_torque, deep, raw=True
        )
        self.create_subscription(UInt32, bag.TRIAL_DONE_TOPIC, self._on_trial_done, deep, raw=True)
        self._recorded_pub = self.create_publisher(String, RECORDED_TOPIC, latched)
        self.create_service(Trigger, START_SERVICE, self._on_start)
        self.create_service(Trigger, STOP_SERVICE, self._on_stop)
        # One steady timer checks the completion deadline (no timer created per trial).
        self.create_timer(TIMEOUT_CHECK_PERIOD, self._on_timer)
        self.log.info(
            f"recorder ready: bags in {self.output_dir}, topics {', '.join(self.topics)}, "
            f"{self.n_samples} samples per trial, completion timeout "
            f"{self.params.completion_timeout} s"
        )

    # ------------------------------------------------------------------ services
    def _on_start(self, _request: Any, response: Any) -> Any:
        ok, text = self.start()
        response.success, response.message = ok, text
        return response

    def _on_stop(self, _request: Any, response: Any) -> Any:
        if self._bag is None:
            response.success, response.message = False, "no bag is open"
            return response
        path = self._close("stop", announce=False)
        response.success, response.message = True, f"closed {path} early (not announced)"
        return response

    def start(self) -> tuple[bool, str]:
        """Open the bag of the latest trial; (False, why) if it cannot be."""
        if self._next is None:
            return False, (
                f"refused: no valid {bag.NEXT_TRIAL_TOPIC} has arrived, so which trial to "
                "record is unknown"
            )
        if self._bag is not None:
            return False, (
                f"refused: the bag of trial {self._bag.trial_id} ({self._bag.writer.path}) "
                "is still open; call /recorder/stop first"
            )
        ff, raw = self._next
        path = bag.bag_path(self.output_dir, ff.trial_id)
        if path.exists():
            return False, f"refused: {path} exists already (a bag is never overwritten)"
        qos = {topic: self._offered(topic) for topic in self.topics}
        custom = bag.trial_custom_data(
            ff.trial_id, self.common.dt, self.n_samples, self.common.joint_names
        )
        try:
            writer = bag.TrialBagWriter(path, custom, self.topics, qos)
        except bag.BagError as exc:
            return False, f"refused: {exc}"
        writer.write(bag.NEXT_TRIAL_TOPIC, 0, raw)
        self._bag = _OpenBag(writer, ff.trial_id, self.n_samples)
        self.log.info(f"recording trial {ff.trial_id} to {path}")
        return True, f"recording trial {ff.trial_id} to {path}"

    def _offered(self, topic: str) -> list[Qos]:
        """The QoS of the topic's current publishers (the protocol's if there is none)."""
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:
            return [bag.protocol_qos(topic)]
        return [offered_qos(info.qos_profile, topic) for info in infos]

    # ------------------------------------------------------------------ inputs
    def _on_next_trial(self, raw: bytes) -> None:
        """Keep the latest valid trial arrays (and their exact bytes, for the bag)."""
        try:
            ff = unpack_feedforward(
                deserialize_message(raw, Float64MultiArray), self.common.n_joints, self.n_samples
            )
        except MessageError as exc:
            self.rejected_next_trial += 1
            self.log.error(f"rejected {bag.NEXT_TRIAL_TOPIC}: {exc}; keeping the last valid one")
            return
        self._next = (ff, bytes(raw))
        self.log.info(f"trial {ff.trial_id} arrays received")

    def _joint_state_callback(self, topic: str) -> Callable[[bytes], None]:
        def on_message(raw: bytes) -> None:
            b = self._bag
            if b is None:
                self.dropped += 1
                return
            stamp = bag.joint_state_stamp_ns(raw)
            b.writer.write(topic, stamp, raw)
            if topic == bag.MOTOR_TOPIC:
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
        k = bag.torque_sample(raw)
        # An unlabeled command (watchdog, real-time mode) answers no particular sample:
        # it gets the time of the latest motor sample, when it was commanded.
        b.writer.write(bag.TORQUE_TOPIC, b.last_motor_ns if k is None else k * self.period_ns, raw)
        if k is not None:
            b.mark(bag.TORQUE_TOPIC, k)
            self._check(b)

    def _on_trial_done(self, raw: bytes) -> None:
        b = self._bag
        if b is None:
            self.dropped += 1
            return
        n = int(deserialize_message(raw, UInt32).data)
        b.writer.write(bag.TRIAL_DONE_TOPIC, bag.trial_done_stamp_ns(n, self.period_ns), raw)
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
            self._close("timeout")

    # ------------------------------------------------------------------ closing
    def _close(self, reason: str, announce: bool = True) -> Path:
        """Close the open bag (metadata says why and what is missing); announce it."""
        b = self._bag
        assert b is not None
        self._bag = None
        missing = b.missing()
        b.writer.close({bag.KEY_CLOSED_BY: reason, bag.KEY_MISSING: json.dumps(missing)})
        path = b.writer.path
        counts = ", ".join(f"{t} {n}" for t, n in b.writer.counts.items())
        if missing:
            what = "; ".join(
                f"{t}: {m['missing']} missing, first at sample {m['first']}"
                for t, m in missing.items()
            )
            trial_done = "no trial_done" if b.done is None else f"trial_done {b.done}"
            self.log.warning(
                f"trial {b.trial_id}: bag {path} closed ({reason}, {trial_done}) with samples "
                f"missing: {what}"
            )
        else:
            self.log.info(f"trial {b.trial_id}: bag {path} complete ({counts})")
        if announce:
            self._recorded_pub.publish(String(data=str(path)))
        return path

    def close(self) -> None:
        """On shutdown: close an open bag so that what was recorded is kept."""
        if self._bag is not None:
            self._close("shutdown", announce=False)


def make_node(_args: argparse.Namespace | None = None) -> RecorderNode:
    """Build the node (after ``rclpy.init``)."""
    return RecorderNode()


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``recorder``."""
    return run_node(argv, NODE_NAME, DESCRIPTION, EPILOG, make_node, spin_events)


if __name__ == "__main__":
    raise SystemExit(main())
