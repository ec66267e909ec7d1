"""hilc on a robot's drive, with real processes: the emulated ros2_control robot in
joint_sim's place, run_trials --mode drive, the safety rules, bad input.

The emulated robot (``emulated_robot``) publishes ``/joint_states`` with wall-clock
stamps and takes ``/effort_controller/commands`` as ros2_control does; the controller
homes the joint, makes each trial on that stream, and nothing else in the graph knows a
trial but from the controller's window events. No timing is asserted (the latencies are
measured in bench/bench_drive.py).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hilc_core.params import CommonParams
from hilc_experiment.orchestrate import RunError, run_trials
from hilc_ros.bag import read_metadata, read_trial, window_events
from hilc_ros.learner.state import read_metrics
from hilc_ros.protocol import cdr, window

pytestmark = pytest.mark.ros

MOTOR_COUNT = 2 * np.pi / 20000
LOAD_COUNT = 2 * np.pi / 144000
SETTING = "refilc_l+trqilc_l"
#: The learner's gap policy in these runs. The drive loses what its host makes it miss:
#: on this suite's 2-core VM a SCHED_FIFO sleep loop alone wakes more than a period late
#: on about 0.1 % of its 1 ms deadlines, and with the graph's five processes on the
#: same cores up to 1.3 % of a 600-sample trial went missing, in runs of up to 3 (the
#: default policy, 1 % and 3, then refuses the trial, rightly). These runs are about
#: learning and safety on a drive, not about the host: 5 % and runs of 5 (h = 6
#: intervals: at most 3.6e-3 rad of interpolation error at the motor's peak
#: acceleration, docs/REALTIME.md#gaps, and Q filters a spike that short).
HOST_GAPS = {"learner": {"gaps": {"max_run": 5, "max_fraction": 0.05}}}


def _common(run_dir: Path) -> CommonParams:
    from hilc_experiment.config import HilcConfig

    return HilcConfig.load(run_dir / "params.yaml").common


@pytest.fixture(scope="module")
def drive_run(tmp_path_factory: pytest.TempPathFactory, support: Any) -> Any:
    """Three trials on the emulated robot, which starts 0.02 rad (load side) from the
    trajectory's start, with +-0.2 ms of stamp jitter and 0.1 % of its samples dropped."""
    tmp = tmp_path_factory.mktemp("drive")
    config = support.configs.short_config(
        tmp,
        {
            "emulated_robot": {
                "initial_load": [0.02],
                "stamp_jitter": 2e-4,
                "drop_rate": 0.001,
                "seed": 4,
            },
            "controller": {"homing": {"timeout": 30.0}},
            **HOST_GAPS,
        },
    )
    started = time.time()
    summary = run_trials(config, SETTING, 2, tmp / "run", mode="drive", timeout_s=120.0)
    return summary, started


def test_every_trial_on_the_drive_is_learned_from_and_the_error_falls(drive_run: Any) -> None:
    summary, _ = drive_run
    metrics = summary.metrics
    assert [m.trial_id for m in metrics] == [0, 1, 2]
    assert all(m.finite and not m.aborted for m in metrics)
    assert metrics[2].load_rms[0] < 0.7 * metrics[0].load_rms[0]
    assert all(t.homing_s is not None and t.homing_s > 0 for t in summary.trials)
    assert summary.exit_codes == {"controller": 0, "recorder": 0, "learner": 0, "emulated_robot": 0}


def test_homing_starts_each_trial_within_a_count_of_its_start(drive_run: Any) -> None:
    """Trial 0 starts 0.02 rad away: the controller homes; each start event reports the
    RMS over the hold, within one count of each encoder (the configured tolerances)."""
    summary, _ = drive_run
    for bag in summary.bags:
        start = window_events(bag)[0]
        assert start.event == window.START
        assert start.value("motor_rms") <= MOTOR_COUNT
        assert start.value("load_rms") <= LOAD_COUNT
    # trial 0 had to move 0.02 rad first: at least the planned move's duration
    from hilc_core.homing import HomingParams
    from hilc_core.trajectory import plan_move

    move = plan_move(0.02, HomingParams().limits(), 0.001)
    assert summary.trials[0].homing_s >= move.duration


def test_a_drives_bag_holds_its_stamps_and_the_controllers_numbering(drive_run: Any) -> None:
    """The bag keeps the drive's JointState messages as they came: wall-clock stamps (and
    log times), the mapped names; every command says which drive stamp it answered, and
    the reader puts the motor angle of exactly that message at the command's sample. The
    dropped samples are counted and repaired by the gap policy."""
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader
    from sensor_msgs.msg import JointState

    summary, started = drive_run
    common = _common(summary.run_dir)
    for bag in summary.bags:
        meta = read_metadata(bag)
        assert meta["custom_data"]["hilc.interface"] == "drive"
        start_ns = meta["starting_time"]["nanoseconds_since_epoch"]
        assert started - 5 < start_ns * 1e-9 < time.time()  # real time, not 1970
        trial = read_trial(bag, 1, common.n_samples, common.dt)
        by_stamp: dict[int, float] = {}
        answered: dict[int, int] = {}
        with Reader(bag) as reader:
            for c, t, raw in reader.messages():
                assert started - 5 < t * 1e-9 < time.time()
                if c.topic == "/joint_states":
                    msg = deserialize_message(raw, JointState)
                    assert list(msg.name) == ["joint1_motor", "joint1"]
                    by_stamp[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = (
                        msg.position[0]
                    )
                elif c.topic == "/effort_controller/commands":
                    label, _ = cdr.parse_float64_multiarray(raw)
                    fields = dict(f.split("=", 1) for f in label.split() if "=" in f)
                    if "stamp" in fields:
                        answered[int(fields["sample"])] = int(fields["stamp"])
        assert len(answered) > 0.9 * common.n_samples
        for k, stamp in answered.items():
            if stamp in by_stamp:
                assert trial.data.motor[0, k] == by_stamp[stamp]
        assert trial.trial_done == common.n_samples
        # what the drive did not send (0.1 % dropped, and the cycles this host made it
        # miss) is counted, motor and load each: the trial's samples not in the bag
        assert trial.quality.samples_lost == 2 * (common.n_samples - len(by_stamp))


def test_safety_on_the_drive_stop_and_watchdog_and_nothing_learned(
    tmp_path: Path, short_config: Callable[..., Path], support: Any
) -> None:
    """Four trials, real processes: trial 1 is stopped mid-trial (signed, on
    controller/stop), during trial 2 the drive goes silent (SIGSTOP, 0.5 s). Each is
    aborted, the watchdog commands zero torque once, and nothing of them reaches the
    learner: trials 2 and 3 run with trial 1's arrays, bit for bit; trial 3 learns."""
    config = short_config(
        tmp_path,
        {
            "controller": {"homing": {"timeout": 30.0}},
            "/**": {"drive": {"watchdog_timeout": 0.1}},
            **HOST_GAPS,
        },
    )
    commands: list[tuple[str, list[float]]] = []
    probe = support.ros.RosNode("drive_probe")
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    def on_command(raw: bytes) -> None:
        commands.append(cdr.parse_float64_multiarray(raw))

    probe.node.create_subscription(
        Float64MultiArray,
        "/effort_controller/commands",
        on_command,
        QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE),
        raw=True,
    )
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:
        while spinning.is_set():
            probe.spin_for(0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    actions: list[str] = []

    def when_started(orchestrator: Any, trial: int, act: Callable[[], None]) -> None:
        def watch() -> None:
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                if any(
                    e.trial_id == trial and e.event == window.START for e in orchestrator.windows
                ):
                    time.sleep(0.2)
                    act()
                    return
                time.sleep(0.01)

        threading.Thread(target=watch, daemon=True).start()

    def after_trial(i: int, orchestrator: Any) -> None:
        if i == 0:
            when_started(
                orchestrator, 1, lambda: (actions.append("stop"), orchestrator.stop_trial())
            )
        elif i == 1:
            pid = orchestrator.robot.pid

            def silence() -> None:
                actions.append("sigstop")
                os.kill(pid, signal.SIGSTOP)
                time.sleep(0.5)
                os.kill(pid, signal.SIGCONT)

            when_started(orchestrator, 2, silence)

    try:
        summary = run_trials(
            config, SETTING, 3, tmp_path / "run", mode="drive", after_trial=after_trial,
            timeout_s=120.0,
        )  # fmt: skip
    finally:
        spinning.clear()
        spinner.join(5.0)
        probe.close()
    assert actions == ["stop", "sigstop"]
    m = summary.metrics
    assert [bool(x.aborted) for x in m] == [False, True, True, False]
    assert m[1].aborted.startswith("stop")
    assert m[2].aborted.startswith("watchdog")
    assert m[1].monitor == m[2].monitor == "repeat"
    arrays = [_arrays(bag) for bag in summary.bags]
    for later in (2, 3):  # nothing of trials 1 and 2 reached the learner
        np.testing.assert_array_equal(arrays[later][0], arrays[1][0])
        np.testing.assert_array_equal(arrays[later][1], arrays[1][1])
    assert m[3].finite
    for bag, reason in ((summary.bags[1], "stop"), (summary.bags[2], "watchdog")):
        assert read_metadata(bag)["custom_data"]["hilc.closed_by"] == "abort"
        assert window_events(bag)[-1].reason == reason
    # the watchdog's zero: a plain command right after trial 2's last answered sample
    last = max(
        i for i, (label, _) in enumerate(commands) if "trial=2" in label and "sample=" in label
    )
    after = commands[last + 1]
    assert after[0].startswith("joint")
    assert after[1] == [0.0]


def _arrays(bag: Path) -> tuple[np.ndarray, np.ndarray]:
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader
    from std_msgs.msg import Float64MultiArray

    with Reader(bag) as reader:
        for c, _t, raw in reader.messages():
            if c.topic == "/learner/next_trial":
                data = np.asarray(deserialize_message(raw, Float64MultiArray).data)
                half = data.size // 2
                return data[:half], data[half:]
    raise AssertionError(f"{bag}: no arrays")


def test_an_error_bound_aborts_a_lockstep_trial_and_the_next_reverts(
    tmp_path: Path, short_config: Callable[..., Path]
) -> None:
    """The safety rules serve joint_sim's trials too: in lockstep, a motor-error bound the
    first trial leaves ends it (the controller holds; joint_sim runs on to its end), its
    bag is aborted, nothing is learned, and trial 1 runs with the initial arrays again."""
    config = short_config(tmp_path, {"controller": {"safety": {"max_motor_error": 1e-3}}})
    summary = run_trials(config, SETTING, 1, tmp_path / "run", mode="lockstep")
    m = summary.metrics
    assert [bool(x.aborted) for x in m] == [True, True]
    assert m[0].aborted.startswith("motor_error at sample ")
    assert m[0].monitor == "revert"
    a0, a1 = _arrays(summary.bags[0]), _arrays(summary.bags[1])
    np.testing.assert_array_equal(a0[0], a1[0])
    np.testing.assert_array_equal(a0[1], a1[1])
    # deterministic: the same sample both times (the same arrays, the same plant)
    assert m[0].aborted.split(":")[0] == m[1].aborted.split(":")[0]


@pytest.mark.parametrize(
    ("sections", "words"),
    [
        (
            {
                "/**": {
                    "drive": {"motor_names": ["joint9_motor"], "command_joints": ["joint9_motor"]}
                }
            },
            ["motor name(s) ['joint9_motor'] are not in the stream", "['joint1_motor', 'joint1']"],
        ),
        ({"emulated_robot": {"update_rate": 500.0}}, ["publishes at 500.0 Hz", "expected 1000 Hz"]),
    ],
    ids=["a joint the stream lacks", "another rate"],
)
def test_a_drive_that_is_not_what_the_mapping_says_starts_no_trial(
    tmp_path: Path, short_config: Callable[..., Path], sections: Any, words: list[str]
) -> None:
    config = short_config(tmp_path, sections)
    with pytest.raises(RunError) as caught:
        run_trials(config, SETTING, 0, tmp_path / "run", mode="drive", timeout_s=60.0)
    line = str(caught.value).split("; continue with")[0]
    assert "\n" not in line
    assert "the drive is not what the configuration says" in line
    for w in words:
        assert w in line
    assert not list((tmp_path / "run" / "bags").iterdir())  # nothing written


def test_an_effort_controller_with_another_joint_count_starts_no_trial(
    tmp_path: Path, short_config: Callable[..., Path], support: Any
) -> None:
    """A two-joint robot whose effort controller takes two torques, and a mapping that
    sends one: refused with the controller's joints named (its parameter service read),
    before any trial. The robot runs on its own here (``robot="external"``)."""
    robot_file = short_config(
        tmp_path / "robot",
        {
            "/**": {
                "joint_names": ["joint1", "joint2"],
                "model": {k: [v, v] for k, v in _model().items()},
                "feedback": {
                    "kp": [30.0] * 2,
                    "kv": [0.3] * 2,
                    "ki": [1.0] * 2,
                    "torque_limit": [5.0] * 2,
                },
            },
            "emulated_robot": {
                "motor_names": ["joint1_motor", "joint2_motor"],
                "load_names": ["joint1", "joint2"],
            },
        },
    )
    config = short_config(tmp_path)
    with (
        support.ros.running_node("emulated_robot", robot_file, tmp_path / "robot.log"),
        pytest.raises(RunError) as caught,
    ):
        run_trials(
            config, SETTING, 0, tmp_path / "run", mode="drive", robot="external", timeout_s=60.0
        )
    line = str(caught.value).split("; continue with")[0]
    assert "commands 2 joint(s) ['joint1_motor', 'joint2_motor']" in line
    assert "the mapping sends 1 (['joint1_motor']" in line
    assert not list((tmp_path / "run" / "bags").iterdir())


def _model() -> dict[str, float]:
    m = CommonParams().model
    return {f: getattr(m, f)[0] for f in ("gear_ratio", "jm", "jl", "kj", "dj", "dm", "dl")}


def test_the_effective_parameters_of_a_drive_run_name_the_drive(drive_run: Any) -> None:
    summary, _ = drive_run
    params = yaml.safe_load(summary.params_file.read_text())
    shared = params["/**"]["ros__parameters"]
    assert shared["interface"] == "drive"
    assert shared["drive"]["truth_topic"] == "/emulated_robot/ground_truth"
    saved = json.loads((summary.run_dir / "metrics.json").read_text())
    assert saved["mode"] == "drive"
    assert saved["robot"] == "emulated"
    assert [t["trial_id"] for t in saved["trials"]] == [0, 1, 2]
    assert read_metrics(summary.run_dir / "learner" / "metrics.jsonl")
