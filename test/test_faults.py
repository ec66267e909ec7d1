"""Faults injected as a user would meet them, with real processes (docs/FAULTS.md).

One uninterrupted lockstep run is the reference. Then one run is interrupted again and
again: every node, and ``run_trials`` itself, SIGKILLed in the middle of a trial (the
trial's bag open and holding data; the recorder alone, then joint_sim, the controller and
the learner at once, then run_trials), each time continued with ``run_trials --resume``;
the finished run must be bit-identical to the reference (every trial's metrics, every
bag's signals, the learner's arrays). A full disk while a bag is written, and a live
bag read by every reader, use the same reference.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

# Every test here runs real processes or rclpy nodes.
pytestmark = pytest.mark.ros

ITERATIONS = 1
#: Longest wait for one step of the tests' own polling [s] (a loaded 2-core machine).
WAIT_S = 90.0
RUN_TRIALS = Path(sys.executable).parent / "run_trials"
NODES = ("joint_sim", "controller", "recorder", "learner")


def _run(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("ab") as out:
        return subprocess.Popen(
            [str(RUN_TRIALS), *args, "--timeout", "60"],
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # a SIGKILL of it must not reach this process group
        )


def _wait(done: Callable[[], bool], what: str, timeout: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


def _children(pid: int) -> dict[str, int]:
    """The node processes run_trials ``pid`` started: name -> pid."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid != pid:
            continue
        for arg in cmdline[:2]:
            name = Path(arg.decode(errors="replace")).name
            if name in NODES:
                found[name] = int(entry.name)
    return found


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _recording(bag: Path) -> bool:
    """The bag is open (its recorder has not closed it) and holds flushed data."""
    from hilc_ros.bag import is_open, read_metadata
    from hilc_ros.bag.mcap import scan

    try:
        custom = read_metadata(bag)["custom_data"]
        if not is_open(custom):
            return False
        _scanned, messages = scan(bag / f"{bag.name}.mcap")
    except (OSError, ValueError):
        return False
    return len(messages) > 50


def _comparable(run_dir: Path) -> dict[str, Any]:
    """What must be bit-identical between two runs: metrics, signals, learner arrays."""
    from hilc_ros.bag import read_trial

    config = yaml.safe_load((run_dir / "params.yaml").read_text())
    common = config["/**"]["ros__parameters"]
    n = round(common["trajectory"]["duration"] / common["dt"])
    meta = json.loads((run_dir / "metrics.json").read_text())
    trials = [
        {k: v for k, v in t.items() if k not in ("elapsed_s", "bag", "source")}
        for t in meta["trials"]
    ]
    bags = {}
    for bag in sorted((run_dir / "bags").iterdir()):
        rec = read_trial(bag, 1, n, common["dt"])
        bags[bag.name] = [a.tobytes() for a in (rec.data.motor, rec.data.load, rec.data.torque)]
    state = json.loads((run_dir / "learner" / "state.json").read_text())
    with np.load(run_dir / "learner" / state["arrays"]) as arrays:
        learned = {k: arrays[k].tobytes() for k in ("r_q", "tau_nl")}
    return {"trials": trials, "bags": bags, "learned": learned, "next": state["next_trial_id"]}


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory, support: Any) -> Path:
    """The uninterrupted run (a 0.6 s trial, no encoder noise: a restarted joint_sim would
    start its noise sequence again)."""
    base = tmp_path_factory.mktemp("faults")
    config = support.configs.short_config(base / "config")
    run_dir = base / "reference"
    proc = _run(["--config", str(config), "--iterations", str(ITERATIONS), "--run-dir",
                 str(run_dir)], base / "reference.log")  # fmt: skip
    assert proc.wait(300) == 0, (base / "reference.log").read_text()
    return run_dir


def _interrupt(
    args: list[str], run_dir: Path, log: Path, victims: tuple[str, ...], trial: int
) -> tuple[int, dict[str, int]]:
    """Start run_trials, SIGKILL ``victims`` at once while trial ``trial`` is being
    recorded; the exit code of run_trials and the nodes it had started."""
    proc = _run(args, log)
    bag = run_dir / "bags" / f"trial_{trial:03d}"
    try:
        # A resumed run sets the old bag aside before it starts the nodes.
        _wait(lambda: len(_children(proc.pid)) == 4 or proc.poll() is not None, "the nodes")
        nodes = _children(proc.pid)
        _wait(lambda: _recording(bag) or proc.poll() is not None, f"{bag} being recorded")
        assert proc.poll() is None, log.read_text()
        assert set(nodes) == set(NODES), nodes
        for victim in victims:
            os.kill(proc.pid if victim == "run_trials" else nodes[victim], signal.SIGKILL)
        code = proc.wait(WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return code, nodes


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sigkill_of_each_node_and_of_run_trials_then_resume_is_bit_identical(
    reference: Path, support: Any, tmp_path: Path
) -> None:
    config = support.configs.short_config(tmp_path / "config")
    run_dir = tmp_path / "run"
    log = tmp_path / "run_trials.log"
    first = ["--config", str(config), "--iterations", str(ITERATIONS), "--run-dir", str(run_dir)]
    resume = ["--resume", str(run_dir)]
    # The recorder alone (its bag must stay open), the three others at once (one run fewer
    # each: the resume must cope with all three), then run_trials itself.
    faults = (("recorder",), ("joint_sim", "controller", "learner"), ("run_trials",))
    for i, victims in enumerate(faults):
        code, nodes = _interrupt(first if i == 0 else resume, run_dir, log, victims, ITERATIONS)
        text = log.read_text()
        if victims == ("run_trials",):
            assert code == -signal.SIGKILL
            # Every node ends with its orchestrator (PR_SET_PDEATHSIG, and its own check).
            pids = list(nodes.values())
            _wait(lambda pids=pids: not any(map(_alive, pids)), "the orphaned nodes to end")
        else:
            assert code == 1, text
            assert any(f"{v} was killed by signal 9" in text for v in victims), text
            assert f"run_trials --resume {run_dir}" in text
            assert "Traceback" not in text
        metrics = json.loads((run_dir / "metrics.json").read_text())
        assert metrics["status"] in ("failed", "running")  # running: run_trials was killed
        assert [t["trial_id"] for t in metrics["trials"]] == list(range(ITERATIONS))
    proc = _run(resume, log)
    assert proc.wait(300) == 0, log.read_text()
    # Every interrupted trial's bag was set aside (moved, never deleted) and rerun; the
    # recorder's was left open (it never closed it) and still holds what it had flushed.
    aside = sorted(p.name for p in (run_dir / "set_aside").iterdir())
    assert aside == [f"trial_{ITERATIONS:03d}.{n}" for n in range(len(faults))]
    from hilc_ros.bag import is_open, read_metadata

    assert is_open(read_metadata(run_dir / "set_aside" / aside[0])["custom_data"])
    assert _comparable(run_dir) == _comparable(reference)
    summary = json.loads((run_dir / "metrics.json").read_text())
    assert summary["status"] == "complete"
    assert summary["complete"] is True
    assert len(summary["resumed_at"]) == 1


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_full_disk_while_a_bag_is_written_then_resume(
    reference: Path, support: Any, tmp_path: Path
) -> None:
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    config = support.configs.short_config(tmp_path / "config")
    run_dir = tmp_path / "run"
    bags = run_dir / "bags"
    bags.mkdir(parents=True)
    # Room for trial 0's bag (about 320 kB) but not for trial 1's.
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=480k", "tmpfs", str(bags)], check=True)
    try:
        log = tmp_path / "full.log"
        args = ["--config", str(config), "--iterations", str(ITERATIONS), "--run-dir"]
        proc = _run([*args, str(run_dir)], log)
        assert proc.wait(300) == 1
        text = log.read_text()
        assert "the disk is full" in text
        assert "Traceback" not in text
        assert not [p for p in run_dir.rglob("*") if p.name.endswith(".tmp")]
        metrics = json.loads((run_dir / "metrics.json").read_text())
        assert metrics["status"] == "failed"
        assert "the disk is full" in metrics["error"]
        recorder_log = (run_dir / "logs" / "recorder.log").read_text()
        assert "cannot record trial 1" in recorder_log
        assert "Traceback" not in recorder_log
        # The user makes room and continues.
        subprocess.run(["mount", "-o", "remount,size=4m", str(bags)], check=True)
        proc = _run(["--resume", str(run_dir)], log)
        assert proc.wait(300) == 0, log.read_text()
        assert _comparable(run_dir) == _comparable(reference)
    finally:
        subprocess.run(["umount", "-l", str(bags)], check=False)


@pytest.mark.slow
def test_every_message_of_a_live_bag_decodes_in_every_reader(reference: Path) -> None:
    """rosbags' typestore, rclpy and (if installed) mcap_ros2; metadata as rosbag2 writes it."""
    from hilc_ros.bag import read_metadata
    from hilc_ros.bag.mcap import scan
    from hilc_ros.protocol import names
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for bag in sorted((reference / "bags").iterdir()):
        info = read_metadata(bag)
        assert info["ros_distro"] == "jazzy"
        assert info["version"] == 9
        n_samples = int(info["custom_data"]["hilc.n_samples"])
        for topic in info["topics_with_message_count"]:
            meta = topic["topic_metadata"]
            assert meta["type_description_hash"] == store.hash_rihs01(meta["type"])
            relative = meta["name"].lstrip("/")
            kind = names.TOPICS[relative].qos
            depths = {q["depth"] for q in meta["offered_qos_profiles"]}
            assert depths == {n_samples + 100 if kind is names.Qos.SAMPLE else
                              1 if kind is names.Qos.LATCHED else 100}, meta  # fmt: skip
        scanned, _messages = scan(bag / f"{bag.name}.mcap")
        assert scanned.complete
        for cid, metadata in scanned.channel_metadata.items():
            assert metadata["topic_type_hash"] == store.hash_rihs01(scanned.channels[cid][2])
            assert yaml.safe_load(metadata["offered_qos_profiles"])[0]["reliability"] == "reliable"
        decoded = 0
        with Reader(bag) as reader:
            for connection, _t, raw in reader.messages():
                store.deserialize_cdr(raw, connection.msgtype)
                module, _, name = connection.msgtype.partition("/msg/")
                deserialize_message(
                    raw, getattr(__import__(f"{module}.msg", fromlist=[name]), name)
                )
                decoded += 1
            assert decoded == reader.message_count >= 4 * n_samples
        try:
            from mcap_ros2.reader import read_ros2_messages  # type: ignore[import-not-found]
        except ImportError:
            continue
        assert sum(1 for _ in read_ros2_messages(str(bag / f"{bag.name}.mcap"))) == decoded


@pytest.mark.parametrize("events", [True, False], ids=["EventsExecutor", "SingleThreaded"])
def test_a_callback_that_raises_costs_its_message_only(ros_context: Any, events: bool) -> None:
    """The recorder's callbacks are guarded and spun as every hilc node is: a burst of
    messages, every other one raising, all taken, the failures counted, the node alive."""
    import rclpy
    from hilc_ros.framework import guarded, make_executor, spin
    from std_msgs.msg import UInt32

    node = rclpy.create_node(f"faulty_{os.getpid()}_{int(events)}", context=ros_context)
    received: list[int] = []

    def on_message(msg: Any) -> None:
        received.append(int(msg.data))
        if msg.data % 2:
            raise ValueError(f"odd {msg.data}")

    topic = f"faulty_{int(events)}"
    node.create_subscription(UInt32, topic, guarded(node, on_message), 100)
    pub = node.create_publisher(UInt32, topic, 100)
    for k in range(6):  # queued before the first spin: one burst
        pub.publish(UInt32(data=k))
    stop = threading.Event()
    thread = threading.Thread(target=spin, args=(node, make_executor(events, ros_context), stop))
    thread.start()
    try:
        _wait(lambda: len(received) == 6, "six messages", 20.0)
        assert received == list(range(6))
        assert thread.is_alive()
        assert node.callback_failures.count == 3
    finally:
        stop.set()
        thread.join(10.0)
        node.destroy_node()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_experiment_killed_mid_setting_keeps_what_it_measured_and_resumes(
    support: Any, tmp_path: Path
) -> None:
    config = support.configs.short_config(
        tmp_path / "config",
        {"experiment": {"iterations": ITERATIONS, "settings": ["refilc_l"], "identified": False}},
    )
    out = tmp_path / "report"
    log = tmp_path / "experiment.log"
    experiment = Path(sys.executable).parent / "experiment"
    with log.open("ab") as f:
        proc = subprocess.Popen(
            [str(experiment), "--config", str(config), "--out", str(out)],
            stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
    interrupted = out / "runs" / "model_error" / "refilc_l"
    try:
        _wait(
            lambda: _recording(interrupted / "bags" / "trial_001"),
            "the second case's trial 1",
            timeout=400.0,
        )
        nodes = _children(proc.pid)
        proc.kill()
        proc.wait(WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    pids = list(nodes.values())
    _wait(lambda: not any(map(_alive, pids)), "the experiment's nodes to end")
    # The finished setting was written as soon as it was measured.
    partial = json.loads((out / "results.json").read_text())
    assert partial["complete"] is False
    done = partial["cases"]["accurate"]["settings"]["refilc_l"]["iterations"]
    assert [m["trial_id"] for m in done] == list(range(ITERATIONS + 1))
    finished_bags = {
        p: p.read_bytes() for p in (out / "runs" / "accurate").rglob("*.mcap")
    }  # fmt: skip
    resumed = subprocess.run(
        [str(experiment), "--resume", str(out)], capture_output=True, text=True, timeout=600
    )
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "finished before; its bags are read again" in resumed.stdout
    results = json.loads((out / "results.json").read_text())
    assert results["complete"] is True
    assert results["nulls"] == {}
    assert results["cases"]["accurate"]["settings"]["refilc_l"]["iterations"] == done
    assert {p: p.read_bytes() for p in finished_bags} == finished_bags  # not run again
    assert [p.name for p in (interrupted / "set_aside").iterdir()] == ["trial_001.0"]
    assert json.loads((interrupted / "metrics.json").read_text())["resumed_at"] == [1]
