"""hilc_ros.bag without a ROS graph: writing trial bags and reading them back.

The reader aligns every signal by sample index, reports duplicates, and refuses with a
clear :class:`BagError` a missing bag or metadata, a bag without the load topic, a
truncated bag, duplicated samples with different values, another trial's bag, arrays of
the wrong length, off-grid stamps, a storage file cut short. It never modifies the bag.
"""

from __future__ import annotations

import hashlib
import re
import shutil
from pathlib import Path
from typing import Any

import hilc_ros.bag as bag
import numpy as np
import pytest
import yaml
from hilc_core.ilc import Feedforward, TrialData
from hilc_ros.bag import BagError, read_trial, write_trial
from hilc_ros.protocol import cdr, dt_ns, names, qos

N = 200
DT = 0.001
NAMES = ("joint1",)


def _trial(
    trial_id: int = 5, n: int = N, n_joints: int = 1, seed: int = 0
) -> tuple[TrialData, Feedforward, tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    data = TrialData(
        trial_id,
        rng.standard_normal((n_joints, n)),
        rng.standard_normal((n_joints, n)),
        rng.standard_normal((n_joints, n)),
    )
    ff = Feedforward(
        trial_id, rng.standard_normal((n_joints, n)), rng.standard_normal((n_joints, n))
    )
    truth = (rng.standard_normal((n_joints, n)), rng.standard_normal((n_joints, n)))
    return data, ff, truth


def _write(path: Path, **kwargs: Any) -> tuple[Path, TrialData, Feedforward]:
    data, ff, (tm, tl) = _trial()
    write_trial(path, data, ff, DT, NAMES, true_motor=tm, true_load=tl, **kwargs)
    return path, data, ff


def _digest(directory: Path) -> dict[str, tuple[str, int]]:
    return {
        p.name: (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
        for p in sorted(directory.iterdir())
    }


def test_round_trip_aligns_every_signal_and_leaves_the_bag_unchanged(tmp_path: Path) -> None:
    data, ff, (tm, tl) = _trial()
    path = write_trial(tmp_path / "b", data, ff, DT, NAMES, true_motor=tm, true_load=tl)
    before = _digest(path)
    rec = read_trial(path, 1, N, DT, expected_trial_id=5)
    assert _digest(path) == before  # never modified
    assert rec.trial_id == 5
    for name in ("motor", "load", "torque"):
        np.testing.assert_array_equal(getattr(rec.data, name), getattr(data, name))
    np.testing.assert_array_equal(rec.feedforward.motor_reference, ff.motor_reference)
    np.testing.assert_array_equal(rec.feedforward.torque, ff.torque)
    np.testing.assert_array_equal(rec.true_motor, tm)
    np.testing.assert_array_equal(rec.true_load, tl)
    assert rec.trial_done == N
    assert rec.alignment.n_missing == 0
    assert rec.alignment.n_duplicated == 0
    assert rec.alignment.summary() == ""
    assert rec.custom_data[bag.KEY_TRIAL_ID] == "5"
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    assert all(
        t["topic_metadata"]["offered_qos_profiles"] for t in meta["topics_with_message_count"]
    )


def test_two_joints_and_no_ground_truth(tmp_path: Path) -> None:
    data, ff, _truth = _trial(n_joints=2)
    path = write_trial(tmp_path / "b", data, ff, DT, ("a", "b"))
    rec = read_trial(path, 2, N, DT)
    np.testing.assert_array_equal(rec.data.torque, data.torque)
    assert rec.true_motor is None
    assert rec.true_load is None


def test_missing_bag_or_metadata(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="no such bag directory"):
        read_trial(tmp_path / "nothing", 1, N, DT)
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match=r"no metadata\.yaml"):
        read_trial(tmp_path / "empty", 1, N, DT)


def test_bag_without_the_load_topic(tmp_path: Path) -> None:
    topics = [t for t in bag.RECORDED_TOPICS if t != names.LOAD_ENCODER]
    path, _data, _ff = _write(tmp_path / "b", topics=topics)
    with pytest.raises(BagError, match=r"no joint_sim/load_encoder messages"):
        read_trial(path, 1, N, DT)


def test_truncated_bag_names_topic_count_and_first_missing_index(tmp_path: Path) -> None:
    path, data, _ff = _write(tmp_path / "b", samples={names.LOAD_ENCODER: range(120)})
    with pytest.raises(BagError) as err:
        read_trial(path, 1, N, DT)
    assert str(err.value) == (
        f"{path}: truncated bag: joint_sim/load_encoder has 120 of {N} samples "
        f"({N - 120} missing, first missing sample index 120)"
    )
    # Asked for, the missing samples are NaN and reported.
    rec = read_trial(path, 1, N, DT, allow_missing=True)
    np.testing.assert_array_equal(rec.data.load[:, :120], data.load[:, :120])
    assert np.isnan(rec.data.load[:, 120:]).all()
    assert rec.alignment[names.LOAD_ENCODER].missing == tuple(range(120, N))
    assert rec.alignment.n_missing == N - 120
    assert "joint_sim/load_encoder: 80 missing (first 120)" in rec.alignment.summary()


def test_missing_ground_truth_samples_are_nan_not_an_error(tmp_path: Path) -> None:
    path, _data, _ff = _write(tmp_path / "b", samples={names.GROUND_TRUTH: range(10, N)})
    rec = read_trial(path, 1, N, DT)
    assert rec.true_motor is not None
    assert np.isnan(rec.true_motor[:, :10]).all()
    assert rec.alignment[names.GROUND_TRUTH].missing == tuple(range(10))


def test_duplicates_equal_are_reported_different_are_refused(tmp_path: Path) -> None:
    twice = [*range(N), 7, 7, 9]
    path, data, _ff = _write(tmp_path / "b", samples={names.TORQUE_COMMAND: twice})
    rec = read_trial(path, 1, N, DT)
    np.testing.assert_array_equal(rec.data.torque, data.torque)
    assert rec.alignment[names.TORQUE_COMMAND].duplicated == (7, 9)
    assert rec.alignment.n_duplicated == 2

    # The same sample twice with different values: which one is right is unknown.
    other = tmp_path / "other"
    data, ff, _truth = _trial()
    custom = bag.trial_custom_data(5, DT, N, NAMES)
    writer = bag.TrialBagWriter(other, custom, n_samples=N)
    period = dt_ns(DT)
    writer.write(names.NEXT_TRIAL, 0, bag.feedforward_cdr(ff))
    for k in range(N):
        for topic, values in ((names.MOTOR_ENCODER, data.motor), (names.LOAD_ENCODER, data.load)):
            writer.write(topic, k * period, bag.encoder_cdr(k, values[:, k], NAMES, period))
        writer.write(names.TORQUE_COMMAND, k * period, bag.torque_cdr(k, data.torque[:, k]))
    writer.write(names.MOTOR_ENCODER, 3 * period, bag.encoder_cdr(3, [99.0], NAMES, period))
    writer.close()
    with pytest.raises(BagError, match=r"motor_encoder sample 3 is recorded twice with different"):
        read_trial(other, 1, N, DT)


def test_bag_of_another_trial(tmp_path: Path) -> None:
    path, _data, _ff = _write(tmp_path / "b")
    with pytest.raises(BagError, match=r"holds trial 5, expected trial 6"):
        read_trial(path, 1, N, DT, expected_trial_id=6)
    # Metadata that contradicts the recorded arrays is refused too.
    data, ff, _truth = _trial()
    fake = bag.trial_custom_data(9, DT, N, NAMES)
    write_trial(tmp_path / "c", data, ff, DT, NAMES, custom_data=fake)
    with pytest.raises(
        BagError, match=r"metadata says trial 9 but the recorded learner/next_trial"
    ):
        read_trial(tmp_path / "c", 1, N, DT)


def test_arrays_of_the_wrong_length(tmp_path: Path) -> None:
    path, _data, _ff = _write(tmp_path / "b")
    # A reader configured for another trial length or joint count.
    with pytest.raises(BagError, match=rf"recorded a trial of {N} samples, expected {N + 1}"):
        read_trial(path, 1, N + 1, DT)
    with pytest.raises(BagError, match=r"expected 2 joint\(s\), got 1"):
        read_trial(path, 2, N, DT)
    # Without the custom data (e.g. a bag rewritten by another tool), the arrays say it.
    data, ff, _truth = _trial()
    write_trial(tmp_path / "c", data, ff, DT, NAMES, custom_data={})
    with pytest.raises(BagError, match=rf"expected {N + 1} samples per trial, got {N}"):
        read_trial(tmp_path / "c", 1, N + 1, DT)
    # An encoder message with two positions in a one-joint trial.
    other = tmp_path / "d"
    writer = bag.TrialBagWriter(other, bag.trial_custom_data(5, DT, N, NAMES), n_samples=N)
    period = dt_ns(DT)
    writer.write(names.NEXT_TRIAL, 0, bag.feedforward_cdr(ff))
    writer.write(names.MOTOR_ENCODER, 0, bag.encoder_cdr(0, [1.0, 2.0], ("a", "b"), period))
    writer.close()
    with pytest.raises(BagError, match=r"motor_encoder sample 0: expected 1 value\(s\), got 2"):
        read_trial(other, 1, N, DT)


def test_sample_time_mismatch_and_off_grid_stamps(tmp_path: Path) -> None:
    path, _data, _ff = _write(tmp_path / "b")
    with pytest.raises(BagError, match=r"recorded with sample time 0.001 s, expected 0.002 s"):
        read_trial(path, 1, N, 0.002)
    _data, ff, _truth = _trial()
    writer = bag.TrialBagWriter(tmp_path / "c", {}, n_samples=N)
    writer.write(names.NEXT_TRIAL, 0, bag.feedforward_cdr(ff))
    # Sample 1 of a 1.000001 ms grid: stamped 1 ns after sample 1 of the 1 ms grid.
    writer.write(names.MOTOR_ENCODER, 1_000_001, bag.encoder_cdr(1, [0.0], NAMES, 1_000_001))
    writer.close()
    with pytest.raises(BagError, match=r"motor_encoder: off the sample grid"):
        read_trial(tmp_path / "c", 1, N, DT)


def test_storage_file_cut_short_is_a_bag_error(tmp_path: Path) -> None:
    path, _data, _ff = _write(tmp_path / "b")
    cut = tmp_path / "cut"
    shutil.copytree(path, cut)
    (mcap,) = cut.glob("*.mcap")
    size = mcap.stat().st_size
    with mcap.open("r+b") as f:
        f.truncate(size // 2)
    with pytest.raises(BagError, match=re.escape(str(cut))):
        read_trial(cut, 1, N, DT)


def test_unlabeled_torque_commands_are_counted_not_aligned(tmp_path: Path) -> None:
    data, ff, _truth = _trial()
    path = tmp_path / "b"
    writer = bag.TrialBagWriter(path, bag.trial_custom_data(5, DT, N, NAMES), n_samples=N)
    period = dt_ns(DT)
    writer.write(names.NEXT_TRIAL, 0, bag.feedforward_cdr(ff))
    for k in range(N):
        for topic, values in ((names.MOTOR_ENCODER, data.motor), (names.LOAD_ENCODER, data.load)):
            writer.write(topic, k * period, bag.encoder_cdr(k, values[:, k], NAMES, period))
        writer.write(names.TORQUE_COMMAND, k * period, bag.torque_cdr(k, data.torque[:, k]))
    writer.write(names.TORQUE_COMMAND, (N - 1) * period, bag.torque_cdr(None, [0.0]))  # watchdog
    writer.close()
    rec = read_trial(path, 1, N, DT)
    np.testing.assert_array_equal(rec.data.torque, data.torque)
    assert rec.alignment[names.TORQUE_COMMAND].unlabeled == 1
    # Only unlabeled commands (a real-time bag): they cannot be aligned.
    only = tmp_path / "rt"
    writer = bag.TrialBagWriter(only, bag.trial_custom_data(5, DT, N, NAMES), n_samples=N)
    writer.write(names.NEXT_TRIAL, 0, bag.feedforward_cdr(ff))
    for k in range(N):
        for topic, values in ((names.MOTOR_ENCODER, data.motor), (names.LOAD_ENCODER, data.load)):
            writer.write(topic, k * period, bag.encoder_cdr(k, values[:, k], NAMES, period))
        writer.write(names.TORQUE_COMMAND, k * period, bag.torque_cdr(None, data.torque[:, k]))
    writer.close()
    with pytest.raises(BagError, match=r"carries a 'sample=<k>' label"):
        read_trial(only, 1, N, DT)


def test_writer_refuses_an_existing_directory(tmp_path: Path) -> None:
    (tmp_path / "b").mkdir()
    with pytest.raises(BagError, match="cannot create the bag"):
        bag.TrialBagWriter(tmp_path / "b", {}, n_samples=N)


@pytest.mark.parametrize(("sec", "nanosec"), [(0, 0), (4, 299_000_000), (2**31 - 1, 999_999_999)])
def test_stamp_fast_path_matches_rclpy(sec: int, nanosec: int) -> None:
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.name = ["joint1"]
    msg.position = [0.25]
    assert cdr.joint_state_stamp_ns(serialize_message(msg)) == sec * 10**9 + nanosec
    assert cdr.parse_float64_multiarray(bag.torque_cdr(17, [1.0])) == ("sample=17", [1.0])
    assert cdr.parse_float64_multiarray(bag.torque_cdr(None, [1.0])) == ("joint", [1.0])


def test_protocol_qos_as_a_bag_records_it_and_bag_path() -> None:
    assert bag.bag_path("out", 7) == Path("out/trial_007")
    latched = qos.bag_profile(names.NEXT_TRIAL, N)
    assert (latched.depth, latched.durability.name) == (1, "TRANSIENT_LOCAL")
    # the per-sample writers keep a whole trial of history, and the bag says so
    sample = qos.bag_profile(names.MOTOR_ENCODER, N)
    assert (sample.depth, sample.durability.name, sample.reliability.name) == (
        N + qos.DEPTH,
        "VOLATILE",
        "RELIABLE",
    )
    event = qos.bag_profile(names.TRIAL_DONE, N)
    assert event.depth == qos.DEPTH
    assert qos.duration_to_qos_time(2**63 - 1) == qos.INFINITE
    # the rclpy profile and the recorded one agree
    assert qos.topic_profile(names.MOTOR_ENCODER, N).depth == sample.depth
