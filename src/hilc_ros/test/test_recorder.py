"""The ``recorder`` node as a real process, fed a short fake trial by a test node.

* ``recorder/start`` refuses without a ``learner/next_trial``, while a bag is open, and when
  the bag directory exists; a complete trial closes the bag and announces its path.
* The bag, read back with an independent reader (``mcap`` + ``mcap_ros2``), holds exactly
  what was published, with simulation-time timestamps, and equals what
  :func:`hilc_ros.bag.read_trial` returns; ``metadata.yaml`` says version 9, storage mcap,
  has offered QoS profiles per topic and the trial's custom data.
* A trial with missing samples closes on ``completion_timeout`` (the log says what is
  missing; the reader repairs or refuses it); samples no command answered do not hold a
  bag back; ``recorder/stop`` closes a bag early, unannounced.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hilc_core.config import ParameterFile
from hilc_core.ilc import Feedforward
from hilc_core.params import CommonParams
from hilc_ros.protocol import names
from hilc_ros.protocol.qos import topic_profile
from hilc_ros.recorder import RecorderParams

pytestmark = pytest.mark.ros

MOTOR = names.MOTOR_ENCODER
LOAD = names.LOAD_ENCODER
TRUTH = names.GROUND_TRUTH
TORQUE = names.TORQUE_COMMAND
DONE = names.TRIAL_DONE
NEXT_TRIAL = names.NEXT_TRIAL
RECORDED = names.TRIAL_RECORDED
COMPLETION_TIMEOUT = 1.0
#: Trial length of these tests [s]: 500 samples.
DURATION = 0.5


class Fake:
    """The test node standing in for joint_sim, controller and learner."""

    def __init__(self, h: Any, common: CommonParams, startup_timeout: float) -> None:
        from hilc_ros.protocol import dt_ns
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String, UInt32
        from std_srvs.srv import Trigger

        self.h, self.common = h, common
        self.startup_timeout = startup_timeout
        self.period_ns = dt_ns(common.dt)
        node = h.node
        # Deep publisher histories: the test publishes a whole trial at once, faster than
        # lockstep would, and a reliable KEEP_LAST writer drops what is not yet acked.
        deep = topic_profile(MOTOR, 5000)
        self.pubs = {
            MOTOR: node.create_publisher(JointState, MOTOR, deep),
            LOAD: node.create_publisher(JointState, LOAD, deep),
            TRUTH: node.create_publisher(JointState, TRUTH, deep),
            TORQUE: node.create_publisher(Float64MultiArray, TORQUE, deep),
            DONE: node.create_publisher(UInt32, DONE, topic_profile(DONE)),
        }
        self.next_pub = node.create_publisher(
            Float64MultiArray, NEXT_TRIAL, topic_profile(NEXT_TRIAL)
        )
        self.recorded: list[str] = []
        self.recorded_sub = node.create_subscription(
            String, RECORDED, lambda m: self.recorded.append(m.data), topic_profile(RECORDED)
        )
        self.start_client = node.create_client(Trigger, names.RECORD_START)
        self.stop_client = node.create_client(Trigger, names.RECORD_STOP)
        from diagnostic_msgs.msg import DiagnosticArray

        #: The recorder's last status on /diagnostics: (level, message).
        self.status: tuple[int, str] | None = None

        def on_diagnostics(msg: Any) -> None:
            for status in msg.status:
                if status.name.endswith("/recorder: recording"):
                    self.status = (ord(status.level), status.message)

        node.create_subscription(
            DiagnosticArray, names.DIAGNOSTICS, on_diagnostics, topic_profile(names.DIAGNOSTICS)
        )
        self._trigger = Trigger
        self._uint32 = UInt32
        #: The response to a start request before any arrays were published.
        self.first_start: Any = None

    def wait_ready(self) -> bool:
        return bool(
            self.h.spin_until(
                lambda: (
                    self.start_client.service_is_ready()
                    and self.stop_client.service_is_ready()
                    and all(p.get_subscription_count() > 0 for p in self.pubs.values())
                    and self.next_pub.get_subscription_count() > 0
                    and self.recorded_sub.get_publisher_count() > 0
                ),
                self.startup_timeout,
            )
        )

    def call(self, client: Any) -> Any:
        future = client.call_async(self._trigger.Request())
        assert self.h.spin_until(future.done), "no service response"
        return future.result()

    def start(self) -> Any:
        return self.call(self.start_client)

    def start_when_arrays_arrived(self) -> Any:
        """Call start until the recorder has the latched arrays (or refuses otherwise)."""
        for _ in range(100):
            response = self.start()
            if response.success or "no valid" not in response.message:
                return response
            self.h.spin_for(0.1)
        return response

    def publish_trial(
        self, trial: dict[str, np.ndarray], skip: dict[str, set[int]] | None = None
    ) -> None:
        """Publish every sample of every topic (but ``skip``), then ``trial_done``."""
        from hilc_ros.bag import encoder_cdr, ground_truth_cdr, torque_cdr
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        joints = list(self.common.joint_names)
        motor_names = names.side_names(joints, names.MOTOR_SIDE)
        load_names = names.side_names(joints, names.LOAD_SIDE)
        n = trial["motor"].shape[1]
        skip = skip or {}
        for k in range(n):
            # Built as the bag module's helpers build them (same bytes as a bag holds).
            out = {
                MOTOR: deserialize_message(
                    encoder_cdr(k, trial["motor"][:, k], motor_names, self.period_ns), JointState
                ),
                LOAD: deserialize_message(
                    encoder_cdr(k, trial["load"][:, k], load_names, self.period_ns), JointState
                ),
                TRUTH: deserialize_message(
                    ground_truth_cdr(
                        k,
                        trial["true_motor"][:, k],
                        trial["true_load"][:, k],
                        joints,
                        self.period_ns,
                    ),
                    JointState,
                ),
                TORQUE: deserialize_message(
                    torque_cdr(k, trial["torque"][:, k]), Float64MultiArray
                ),
            }
            for topic, msg in out.items():
                if k not in skip.get(topic, set()):
                    self.pubs[topic].publish(msg)
            if k % 50 == 49:
                self.h.spin_for(0.002)
        self.pubs[DONE].publish(self._uint32(data=n))


def make_trial(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        name: rng.standard_normal((1, n))
        for name in ("motor", "load", "torque", "true_motor", "true_load")
    }


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory, support: Any) -> Iterator[tuple[Fake, Any, Path]]:
    """A recorder process (bags under <tmp>/bags) and the fake graph, for the module.

    Its first start request, before any arrays were published, is kept in
    ``fake.first_start`` (a fresh recorder must refuse it).
    """
    tmp_path = tmp_path_factory.mktemp("recorder")
    bags = tmp_path / "bags"
    params = support.configs.short_config(
        tmp_path,
        {
            "recorder": {
                "output_dir": str(bags),
                "completion_timeout": COMPLETION_TIMEOUT,
                "record_ground_truth": True,
            }
        },
        duration=DURATION,
    )
    common, _ = ParameterFile.read(params).node_config(names.RECORDER, RecorderParams)
    proc = support.ros.NodeProcess(
        "recorder", ["--ros-args", "--params-file", str(params)], tmp_path / "log"
    )
    h = support.ros.RosNode("recorder_test")
    try:
        fake = Fake(h, common, support.ros.STARTUP_TIMEOUT)
        assert fake.wait_ready(), f"recorder did not come up:\n{proc.log()}"
        fake.first_start = fake.start()
        yield fake, proc, bags
    finally:
        h.close()
        proc.stop()


def _independent_read(bag_dir: Path) -> dict[str, list[tuple[int, Any]]]:
    """Every message of the bag's MCAP file by topic: (log time, decoded message)."""
    from mcap_ros2.reader import read_ros2_messages

    (mcap_file,) = bag_dir.glob("*.mcap")
    out: dict[str, list[tuple[int, Any]]] = {}
    for m in read_ros2_messages(str(mcap_file)):
        out.setdefault(m.channel.topic, []).append((m.log_time_ns, m.ros_msg))
    return out


def test_records_a_trial_that_reads_back_as_published(rig: tuple[Fake, Any, Path]) -> None:
    from hilc_ros.bag import read_trial
    from hilc_ros.protocol import pack_feedforward

    fake, proc, bags = rig
    c = fake.common
    n = c.n_samples
    refused = fake.first_start
    assert not refused.success
    assert f"no valid {NEXT_TRIAL}" in refused.message

    rng = np.random.default_rng(1)
    ff = Feedforward(7, rng.standard_normal((1, n)), rng.standard_normal((1, n)))
    fake.next_pub.publish(pack_feedforward(ff))
    started = fake.start_when_arrays_arrived()
    assert started.success, started.message
    again = fake.start()
    assert not again.success
    assert "still open" in again.message

    trial = make_trial(n, seed=2)
    announced = len(fake.recorded)
    fake.publish_trial(trial)
    assert fake.h.spin_until(lambda: len(fake.recorded) > announced, 20.0), proc.log()
    path = Path(fake.recorded[-1])
    assert path == (bags / "trial_007").resolve()
    assert "trial 7: bag" in proc.log()
    assert "complete" in proc.log()
    exists = fake.start()  # the latched arrays are still trial 7's: its bag exists
    assert not exists.success
    assert "exists already" in exists.message

    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    window = names.TRIAL_WINDOW  # recorded for an abort; none came
    assert set(topics) == {"/" + t for t in (MOTOR, LOAD, TRUTH, TORQUE, DONE, NEXT_TRIAL, window)}
    for name, t in topics.items():
        profiles = t["topic_metadata"]["offered_qos_profiles"]
        assert profiles, name
        assert all(p["reliability"] == "reliable" for p in profiles), name
        durability = "transient_local" if name == "/" + NEXT_TRIAL else "volatile"
        assert all(p["durability"] == durability for p in profiles), name
    assert {name[1:]: t["message_count"] for name, t in topics.items()} == {
        MOTOR: n,
        LOAD: n,
        TRUTH: n,
        TORQUE: n,
        DONE: 1,
        NEXT_TRIAL: 1,
        window: 0,
    }
    # each publisher's history as the protocol offers it: a whole trial for the samples
    depth = {
        name[1:]: t["topic_metadata"]["offered_qos_profiles"][0]["depth"]
        for name, t in topics.items()
    }
    assert depth[MOTOR] == depth[TORQUE] == n + 100
    assert depth[NEXT_TRIAL] == 1
    custom = meta["custom_data"]
    assert custom["hilc.trial_id"] == "7"
    assert float(custom["hilc.dt"]) == c.dt
    assert custom["hilc.closed_by"] == "complete"

    # Independent reader: every message decodes to what was published, at sim time.
    decoded = _independent_read(path)
    dt_ns = fake.period_ns
    for topic, key in ((MOTOR, "motor"), (LOAD, "load")):
        got = sorted(
            (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, t, list(m.position))
            for t, m in decoded["/" + topic]
        )
        assert got == [(k * dt_ns, k * dt_ns, trial[key][:, k].tolist()) for k in range(n)]
    torques = sorted((t, m.layout.dim[0].label, list(m.data)) for t, m in decoded["/" + TORQUE])
    assert torques == [(k * dt_ns, f"sample={k}", trial["torque"][:, k].tolist()) for k in range(n)]
    truth = sorted((t, list(m.name), list(m.position)) for t, m in decoded["/" + TRUTH])
    assert truth[5] == (
        5 * dt_ns,
        ["joint1/motor", "joint1/load"],
        [trial["true_motor"][0, 5], trial["true_load"][0, 5]],
    )
    ((t_next, next_msg),) = decoded["/" + NEXT_TRIAL]
    assert t_next == 0
    assert next_msg.layout.dim[0].label == "trial=7"
    assert list(next_msg.data) == pack_feedforward(ff).data.tolist()
    ((t_done, done_msg),) = decoded["/" + DONE]
    assert (t_done, done_msg.data) == ((n - 1) * dt_ns, n)

    # ... and read_trial returns the same arrays.
    rec = read_trial(path, c.n_joints, n, c.dt, expected_trial_id=7)
    for name in ("motor", "load", "torque"):
        np.testing.assert_array_equal(getattr(rec.data, name), trial[name])
    np.testing.assert_array_equal(rec.true_motor, trial["true_motor"])
    np.testing.assert_array_equal(rec.true_load, trial["true_load"])
    np.testing.assert_array_equal(rec.feedforward.motor_reference, ff.motor_reference)
    np.testing.assert_array_equal(rec.feedforward.torque, ff.torque)
    assert rec.trial_id == 7
    assert rec.trial_done == n
    assert rec.alignment.n_missing == 0
    assert rec.alignment.n_duplicated == 0


def test_timeout_closes_an_incomplete_bag_and_stop_closes_early(
    rig: tuple[Fake, Any, Path],
) -> None:
    from hilc_core.gaps import STRICT
    from hilc_ros.bag import BagError, read_trial
    from hilc_ros.protocol import pack_feedforward

    fake, proc, bags = rig
    c = fake.common
    n = c.n_samples
    zeros = np.zeros((1, n))
    fake.next_pub.publish(pack_feedforward(Feedforward(3, zeros, zeros)))
    assert fake.start_when_arrays_arrived().success
    trial = make_trial(n, seed=3)
    announced = len(fake.recorded)
    fake.publish_trial(trial, skip={TORQUE: {100, 101, 102}, LOAD: {n - 1}})
    assert fake.h.spin_until(lambda: len(fake.recorded) > announced, 20.0), proc.log()
    path = Path(fake.recorded[-1])
    assert path == (bags / "trial_003").resolve()
    log = proc.log()
    assert f"{TORQUE}: 3 missing, first at sample 100" in log
    assert f"{LOAD}: 1 missing, first at sample {n - 1}" in log
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["hilc.closed_by"] == "timeout"
    # an incomplete bag is an ERROR on /diagnostics (the trial lost data), with what is missing
    assert fake.h.spin_until(
        lambda: fake.status is not None and fake.status[0] == 2 and "trial 3" in fake.status[1]
    ), fake.status
    # Without repairs the bag is refused; the default policy repairs the lost load sample
    # and, this plant reporting no applied torque, interpolates the unanswered samples.
    with pytest.raises(BagError, match="truncated bag") as err:
        read_trial(path, c.n_joints, n, c.dt, gaps=STRICT)
    assert f"{LOAD} has {n - 1} of {n} samples (1 missing" in str(err.value)
    repaired = read_trial(path, c.n_joints, n, c.dt)
    assert repaired.quality.samples_lost == 1
    assert repaired.quality.commands_missing == 3
    assert repaired.quality.torque_repaired == 3
    assert not np.isnan(repaired.data.torque).any()
    partial = read_trial(path, c.n_joints, n, c.dt, allow_missing=True)
    assert np.isnan(partial.data.torque[0, 100:103]).all()
    assert partial.alignment[TORQUE].missing == (100, 101, 102)

    # Stop: closes early, not announced (the latched announcement stays trial 3's).
    assert not fake.call(fake.stop_client).success  # nothing open
    fake.next_pub.publish(pack_feedforward(Feedforward(4, zeros, zeros)))
    assert fake.h.spin_until(lambda: "trial 4 arrays received" in proc.log())
    assert fake.start().success
    stopped = fake.call(fake.stop_client)
    assert stopped.success
    assert "trial_004" in stopped.message
    fake.h.spin_for(0.5)
    assert Path(fake.recorded[-1]).name == "trial_003"
    meta = yaml.safe_load((bags / "trial_004" / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["custom_data"]["hilc.closed_by"] == "stop"


def test_unanswered_samples_do_not_hold_a_bag_back(rig: tuple[Fake, Any, Path]) -> None:
    """A real-time controller may not answer every sample: with the plant's samples in,
    the bag closes at the answer to the last sample, or the completion timeout after
    trial_done, and is complete (the missing commands are listed, no error)."""
    from hilc_ros.protocol import pack_feedforward

    fake, proc, _bags = rig
    n = fake.common.n_samples
    zeros = np.zeros((1, n))
    for trial_id, skip in ((11, {5, 6, 7}), (12, {5, n - 1})):
        fake.next_pub.publish(pack_feedforward(Feedforward(trial_id, zeros, zeros)))
        received = f"trial {trial_id} arrays received"
        assert fake.h.spin_until(lambda text=received: text in proc.log())
        assert fake.start().success
        announced = len(fake.recorded)
        begun = time.monotonic()
        fake.publish_trial(make_trial(n, seed=trial_id), skip={TORQUE: skip})
        assert fake.h.spin_until(lambda count=announced: len(fake.recorded) > count, 20.0), (
            proc.log()
        )
        took = time.monotonic() - begun
        path = Path(fake.recorded[-1])
        assert path.name == f"trial_{trial_id:03d}"
        meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["custom_data"]["hilc.closed_by"] == "complete"
        missing = json.loads(meta["custom_data"]["hilc.missing"])
        assert missing == {TORQUE: {"missing": len(skip), "first": 5}}
        assert f"{len(skip)} sample(s) never answered by a command" in proc.log()
        if n - 1 in skip:  # no answer to the last sample: the bag waited for it
            assert took >= COMPLETION_TIMEOUT
    assert fake.h.spin_until(lambda: fake.status is not None and fake.status[0] == 0)


def test_a_lost_ground_truth_sample_keeps_the_bag_incomplete(
    rig: tuple[Fake, Any, Path],
) -> None:
    """Completeness covers every recorded topic, the ground truth too (issue 14: a bag was
    announced complete with 191 ground-truth samples missing); and every message the
    recorder stored is exact CDR, which rosbags' typestore decodes."""
    from hilc_ros.protocol import pack_feedforward
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    fake, proc, _bags = rig
    n = fake.common.n_samples
    zeros = np.zeros((1, n))
    fake.next_pub.publish(pack_feedforward(Feedforward(6, zeros, zeros)))
    assert fake.h.spin_until(lambda: "trial 6 arrays received" in proc.log())
    assert fake.start().success
    announced = len(fake.recorded)
    fake.publish_trial(make_trial(n, seed=6), skip={TRUTH: {5}})
    assert fake.h.spin_until(lambda: len(fake.recorded) > announced, 20.0), proc.log()
    path = Path(fake.recorded[-1])
    assert path.name == "trial_006"
    assert f"{TRUTH}: 1 missing, first at sample 5" in proc.log()
    custom = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"][
        "custom_data"
    ]
    assert custom["hilc.closed_by"] == "timeout"
    assert json.loads(custom["hilc.missing"]) == {TRUTH: {"missing": 1, "first": 5}}
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(path) as reader:
        decoded = sum(
            1 for c, _t, raw in reader.messages() if store.deserialize_cdr(raw, c.msgtype)
        )
        assert decoded == reader.message_count == 4 * n - 1 + 2
