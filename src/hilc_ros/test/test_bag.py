"""hilc_ros.bag without a ROS graph: writing trial bags and reading them back.

The reader aligns every signal by sample index, reports duplicates, repairs the holes the
gap policy allows, takes the torque the plant applied, and refuses with a clear
:class:`BagError` a missing bag or metadata, a bag without the load topic, a truncated bag
or a trial cut short, duplicated samples with different values, another trial's bag, arrays of
the wrong length, off-grid stamps, a storage file cut short. It never modifies the bag.
"""

from __future__ import annotations

import hashlib
import re
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import hilc_ros.bag as bag
import numpy as np
import pytest
import yaml
from hilc_core.gaps import STRICT, GapPolicy
from hilc_core.ilc import Feedforward, TrialData
from hilc_ros.bag import BagError, read_trial, write_trial
from hilc_ros.protocol import cdr, dt_ns, names, qos

N = 200
DT = 0.001
NAMES = ("joint1",)
PERIOD = dt_ns(DT)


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


def _bag_with(
    path: Path,
    ff: Feedforward,
    data: TrialData | None = None,
    *,
    labeled: bool = True,
    extra: Sequence[tuple[str, int, bytes]] = (),
) -> Path:
    """A bag of trial 5 written message by message: its arrays, then (given ``data``)
    every sample's encoder readings and command, labeled ``sample=k`` or not, then the
    ``extra`` messages (topic, stamp [ns], CDR)."""
    writer = bag.TrialBagWriter(path, bag.trial_custom_data(5, DT, N, NAMES), n_samples=N)
    writer.write(names.NEXT_TRIAL, 0, bag.feedforward_cdr(ff))
    if data is not None:
        for k in range(N):
            for topic, values in (
                (names.MOTOR_ENCODER, data.motor),
                (names.LOAD_ENCODER, data.load),
            ):
                writer.write(topic, k * PERIOD, bag.encoder_cdr(k, values[:, k], NAMES, PERIOD))
            label = k if labeled else None
            writer.write(names.TORQUE_COMMAND, k * PERIOD, bag.torque_cdr(label, data.torque[:, k]))
    for topic, stamp, raw in extra:
        writer.write(topic, stamp, raw)
    writer.close()
    return path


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
        f"({N - 120} missing, first missing sample index 120): {N - 120} consecutive from "
        "sample 120, at most 3 consecutive are repaired"
    )
    # Asked for, the missing samples are NaN and reported.
    rec = read_trial(path, 1, N, DT, allow_missing=True)
    np.testing.assert_array_equal(rec.data.load[:, :120], data.load[:, :120])
    assert np.isnan(rec.data.load[:, 120:]).all()
    assert rec.alignment[names.LOAD_ENCODER].missing == tuple(range(120, N))
    assert rec.alignment.n_missing == N - 120
    assert "joint_sim/load_encoder: 80 missing (first 120)" in rec.alignment.summary()
    assert rec.quality.samples_lost == N - 120


def _smooth_trial(n: int = 1000) -> tuple[TrialData, Feedforward]:
    """Smooth signals (a few hertz at 1 kHz), as a joint's angles and torques are."""
    t = np.arange(n) * DT
    motor = np.sin(2 * np.pi * 1.5 * t)[None, :]
    load = 0.5 * np.cos(2 * np.pi * 2.0 * t)[None, :]
    torque = np.sin(2 * np.pi * 3.0 * t + 0.3)[None, :]
    return TrialData(5, motor, load, torque), Feedforward(5, motor.copy(), torque.copy())


def test_gap_policy_repairs_short_holes_by_interpolation(tmp_path: Path) -> None:
    """Up to 3 consecutive lost samples, at most 1 % of the trial, are interpolated; the
    error of linear interpolation over a gap of h samples is at most h^2 dt^2 max|x''| / 8
    (3 lost samples: a gap of 4 intervals)."""
    n = 1000
    data, ff = _smooth_trial(n)
    lost_motor = [100, 101, 102, 500, 998]  # a run of 3, single ones
    lost_load = [0, 700, 701]  # the first sample: held from its neighbour
    keep = {
        names.MOTOR_ENCODER: [k for k in range(n) if k not in lost_motor],
        names.LOAD_ENCODER: [k for k in range(n) if k not in lost_load],
    }
    path = write_trial(tmp_path / "b", data, ff, DT, NAMES, samples=keep)
    rec = read_trial(path, 1, n, DT)
    curvature = (2 * np.pi * 1.5) ** 2  # max |q''| of the motor signal [rad/s^2]
    bound = 4**2 * DT**2 * curvature / 8
    np.testing.assert_allclose(rec.data.motor, data.motor, rtol=0, atol=bound)
    assert abs(rec.data.load[0, 0] - data.load[0, 1]) == 0.0  # edge: nearest value
    assert rec.quality.samples_lost == len(lost_motor) + len(lost_load)
    # A lost motor sample k+1 also lost its report of the torque over interval k; the
    # recorded command k (applied, in this bag) stands in for it exactly.
    np.testing.assert_array_equal(rec.data.torque, data.torque)
    assert rec.quality.torque_repaired == 0
    repaired = {r.name: r.repaired for r in rec.quality.repairs}
    assert repaired[names.MOTOR_ENCODER] == tuple(lost_motor)
    assert repaired[names.LOAD_ENCODER] == tuple(lost_load)


def test_gap_policy_refuses_long_or_many_holes(tmp_path: Path) -> None:
    n = 1000
    data, ff = _smooth_trial(n)
    four = [k for k in range(n) if k not in (300, 301, 302, 303)]
    path = write_trial(tmp_path / "run", data, ff, DT, NAMES, samples={names.LOAD_ENCODER: four})
    with pytest.raises(BagError, match=r"4 consecutive from sample 300, at most 3 consecutive"):
        read_trial(path, 1, n, DT)
    # eleven single holes are more than 1 % of 1000 samples
    many = [k for k in range(n) if k % 50 != 7 or k > 7 + 50 * 10]
    assert n - len(many) == 11
    path = write_trial(tmp_path / "many", data, ff, DT, NAMES, samples={names.MOTOR_ENCODER: many})
    with pytest.raises(BagError, match=r"1\.10 % of the samples, at most 1 % are repaired"):
        read_trial(path, 1, n, DT)
    # A stricter or looser policy is the caller's choice.
    with pytest.raises(BagError, match="at most 0 consecutive"):
        read_trial(path, 1, n, DT, gaps=STRICT)
    rec = read_trial(path, 1, n, DT, gaps=GapPolicy(max_run=3, max_fraction=0.02))
    assert rec.quality.samples_lost == 11


def test_commands_the_plant_did_not_apply_are_counted_the_applied_torque_is_learned(
    tmp_path: Path,
) -> None:
    """A real-time trial: the plant applied the previous torque where a command came late
    (recorded, not applied) or never (not recorded); the bag's efforts say what it did."""
    n = 1000
    data, ff = _smooth_trial(n)
    commands = data.torque.copy()
    applied = data.torque.copy()
    late, missing = [10, 11, 400], [600, 601, 602, 603, 604, 605]
    for k in late + missing:
        applied[:, k] = applied[:, k - 1]  # the plant holds
    keep = {names.TORQUE_COMMAND: [k for k in range(n) if k not in missing]}
    ran = TrialData(5, data.motor, data.load, applied)
    path = write_trial(tmp_path / "b", ran, ff, DT, NAMES, commands=commands, samples=keep)
    rec = read_trial(path, 1, n, DT)
    np.testing.assert_array_equal(rec.data.torque, applied)  # what the plant applied
    assert rec.quality.commands_late == len(late)
    assert rec.quality.commands_missing == len(missing)
    assert rec.quality.torque_repaired == 0  # six missing commands: nothing to repair
    assert np.isnan(rec.commands[:, missing]).all()
    np.testing.assert_array_equal(rec.commands[:, late], commands[:, late])


def test_the_last_interval_is_the_last_command_or_held(tmp_path: Path) -> None:
    n = 100
    data, ff = _smooth_trial(n)
    path = write_trial(tmp_path / "b", data, ff, DT, NAMES)
    np.testing.assert_array_equal(read_trial(path, 1, n, DT).data.torque, data.torque)
    keep = {names.TORQUE_COMMAND: range(n - 1)}
    path = write_trial(tmp_path / "held", data, ff, DT, NAMES, samples=keep)
    rec = read_trial(path, 1, n, DT)
    np.testing.assert_array_equal(rec.data.torque[:, :-1], data.torque[:, :-1])
    assert rec.data.torque[0, -1] == data.torque[0, -2]


def test_a_bag_without_efforts_learns_from_the_commands(tmp_path: Path) -> None:
    n = 100
    data, ff = _smooth_trial(n)
    path = write_trial(tmp_path / "v1", data, ff, DT, NAMES, efforts=False)
    rec = read_trial(path, 1, n, DT)
    np.testing.assert_array_equal(rec.data.torque, data.torque)
    assert not rec.quality.applied_from_efforts


def test_a_trial_cut_short_is_refused(tmp_path: Path) -> None:
    n = 100
    data, ff = _smooth_trial(n)
    path = write_trial(tmp_path / "b", data, ff, DT, NAMES, trial_done=60)
    with pytest.raises(BagError, match=r"trial cut short: joint_sim/trial_done says 60 of 100"):
        read_trial(path, 1, n, DT)
    assert read_trial(path, 1, n, DT, allow_missing=True).trial_done == 60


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
    twice_different = (names.MOTOR_ENCODER, 3 * PERIOD, bag.encoder_cdr(3, [99.0], NAMES, PERIOD))
    _bag_with(other, ff, data, extra=[twice_different])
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
    two = (names.MOTOR_ENCODER, 0, bag.encoder_cdr(0, [1.0, 2.0], ("a", "b"), PERIOD))
    _bag_with(other, ff, extra=[two])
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
    watchdog = (names.TORQUE_COMMAND, (N - 1) * PERIOD, bag.torque_cdr(None, [0.0]))
    _bag_with(path, ff, data, extra=[watchdog])
    rec = read_trial(path, 1, N, DT)
    np.testing.assert_array_equal(rec.data.torque, data.torque)
    assert rec.alignment[names.TORQUE_COMMAND].unlabeled == 1
    # Only unlabeled commands (a real-time bag): they cannot be aligned.
    only = tmp_path / "rt"
    _bag_with(only, ff, data, labeled=False)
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


# ----------------------------------------------------------------- integrity, crash safety
def _storage(path: Path) -> Path:
    (mcap,) = path.glob("*.mcap")
    return mcap


def _copy_with(path: Path, dst: Path, edit: Any) -> Path:
    shutil.copytree(path, dst)
    data = bytearray(_storage(dst).read_bytes())
    edit(data)
    _storage(dst).write_bytes(bytes(data))
    return dst


def test_a_flipped_byte_anywhere_in_the_storage_is_refused(tmp_path: Path) -> None:
    path, _data, _ff = _write(tmp_path / "b")
    size = _storage(path).stat().st_size
    for i, at in enumerate(range(0, size, max(1, size // 40))):

        def flip(data: bytearray, at: int = at) -> None:
            data[at] ^= 0x01

        bad = _copy_with(path, tmp_path / f"flip{i}", flip)
        with pytest.raises(BagError, match=re.escape(str(bad))):
            read_trial(bad, 1, N, DT)


def test_a_sample_changed_in_place_is_refused_by_the_digest(tmp_path: Path) -> None:
    path, data, _ff = _write(tmp_path / "b")
    old = np.float64(data.load[0, 17]).tobytes()
    new = np.float64(data.load[0, 17] + 0.01).tobytes()

    def raise_sample(content: bytearray) -> None:
        at = bytes(content).index(old)
        content[at : at + 8] = new

    bad = _copy_with(path, tmp_path / "edited", raise_sample)
    with pytest.raises(BagError, match="is corrupt: its SHA-256"):
        read_trial(bad, 1, N, DT)
    # Without the digest (a bag copied by another tool), the chunk's CRC still refuses it.
    meta = yaml.safe_load((bad / "metadata.yaml").read_text())
    del meta["rosbag2_bagfile_information"]["custom_data"][bag.KEY_SHA256]
    (bad / "metadata.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(BagError, match=r"(?i)checksum|crc"):
        read_trial(bad, 1, N, DT)


KILLED_WRITER = """
import os, signal, sys
import numpy as np
import hilc_ros.bag as bag
from hilc_ros.protocol import names
path, n, upto = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
w = bag.TrialBagWriter(path, bag.trial_custom_data(5, 0.001, n, ["joint1"]), n_samples=n)
rng = np.random.default_rng(0)
for k in range(upto):
    w.write(names.MOTOR_ENCODER, k * 1_000_000,
            bag.encoder_cdr(k, [k * 1e-3], ["joint1/motor"], 1_000_000, [0.0]))
    w.write(names.LOAD_ENCODER, k * 1_000_000,
            bag.encoder_cdr(k, [k * 1e-4], ["joint1/load"], 1_000_000))
w._stream.flush()  # what the chunk age would flush a moment later
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_writer_killed_mid_trial_leaves_a_readable_bag_marked_incomplete(
    tmp_path: Path,
) -> None:
    import subprocess
    import sys

    path = tmp_path / "trial_005"
    done = subprocess.run(
        [sys.executable, "-c", KILLED_WRITER, str(path), str(N), "120"], check=False
    )
    assert done.returncode == -9
    custom = bag.read_metadata(path)["custom_data"]
    assert bag.is_open(custom)
    with pytest.raises(BagError, match="incomplete: the recorder stopped before closing it"):
        read_trial(path, 1, N, DT)
    scanned, messages = bag.mcap.scan(_storage(path))
    assert not scanned.complete
    assert len(messages) == 2 * 120  # every message written before the kill
    # The arrays were never recorded, so not even allow_missing can name the trial.
    with pytest.raises(BagError, match=re.escape(f"no {names.NEXT_TRIAL} message")):
        read_trial(path, 1, N, DT, allow_missing=True)


def test_messages_are_exact_cdr_for_rosbags_typestore_and_rclpy(tmp_path: Path) -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String, UInt32

    store = get_typestore(Stores.ROS2_JAZZY)
    samples = {
        "sensor_msgs/msg/JointState": JointState(name=["a/motor"], position=[1.0], effort=[2.0]),
        "std_msgs/msg/Float64MultiArray": Float64MultiArray(data=[1.0, 2.0]),
        "std_msgs/msg/UInt32": UInt32(data=7),
        "std_msgs/msg/String": String(data="/x/trial_001"),
    }
    for msgtype, msg in samples.items():
        raw = bytes(serialize_message(msg))
        exact = bytes(cdr.exact(raw, msgtype))
        assert exact == raw[: len(exact)]
        assert len(exact) == len(
            store.serialize_cdr(store.deserialize_cdr(exact, msgtype), msgtype)
        )
    path, _data, _ff = _write(tmp_path / "b")
    types = {t.name: t for t in names.TOPICS.values()}
    with Reader(path) as reader:
        count = 0
        for connection, _t, raw in reader.messages():
            store.deserialize_cdr(raw, connection.msgtype)
            module, _, name = connection.msgtype.partition("/msg/")
            py_type = getattr(__import__(f"{module}.msg", fromlist=[name]), name)
            deserialize_message(raw, py_type)
            count += 1
        assert count == reader.message_count > 0
        for c in reader.connections:
            assert c.digest == store.hash_rihs01(c.msgtype)
    info = bag.read_metadata(path)
    assert info["ros_distro"] == "jazzy"
    assert types  # the protocol's topic table is what the bag's topics come from


def test_a_full_disk_gives_one_clear_error_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    import os
    import subprocess

    mount = tmp_path / "small"
    mount.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mount)], check=True)
    try:
        writer = bag.TrialBagWriter(
            mount / "trial_005", bag.trial_custom_data(5, DT, 5000, NAMES), n_samples=5000
        )

        def fill() -> None:
            for k in range(5000):
                message = bag.encoder_cdr(k, [0.0], NAMES, dt_ns(DT), [0.0])
                writer.write(names.MOTOR_ENCODER, k, message)

        full = r"cannot write the bag \(the disk is full\); it is left as it is, marked"
        with pytest.raises(BagError, match=full):
            fill()
        writer.close()  # nothing more to do: it gave up
        leftovers = sorted(p.name for p in mount.rglob("*"))
        assert leftovers == ["metadata.yaml", "trial_005", "trial_005.mcap"]
        assert bag.is_open(bag.read_metadata(mount / "trial_005")["custom_data"])
        # A bag that cannot even be started leaves nothing behind.
        with pytest.raises(BagError, match="cannot create the bag"):
            bag.TrialBagWriter(mount / "trial_006", {}, n_samples=10)
        assert not (mount / "trial_006").exists()
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)
