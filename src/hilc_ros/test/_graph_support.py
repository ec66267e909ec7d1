"""Helpers of the learner and node-graph tests: a short trial, one shared run, a probe node.

Loaded by the test modules with :func:`load` (pytest's importlib mode does not put the
test directory on ``sys.path``), under one module name, so that the run cached here is
shared by every test module of the session.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from hilc_core.config import ParameterFile
from hilc_core.ros_env import configure_ros_network

ROOT = Path(__file__).resolve().parents[3]
CONFIG = ROOT / "config" / "hilc.yaml"
SETTING = "refilc_l+trqilc_l"
#: Learning iterations of the shared run: trials 0..3, so that a learner killed after
#: trial 2 has a trial 3 to continue with.
ITERATIONS = 3
#: Per-step timeout of the test runs [s]: generous for a loaded CI machine, far below
#: pytest's timeout.
STEP_TIMEOUT_S = 60.0


def short_config(directory: Path, learner: dict[str, Any] | None = None) -> Path:
    """A parameter file derived from config/hilc.yaml with a 0.6 s trial.

    One +0.1 rad move at 0.05 s (the planner ends it at 0.45 s, then a dwell), the start
    ramp shortened to end before the move, a shorter extension, and the encoder noise on
    so that the plant's seed matters for the comparison with the offline runner.

    Parameters
    ----------
    directory
        Where to write ``hilc.yaml``.
    learner
        Extra ``learner`` parameters (nested), e.g. ``{"ilc": {"q_order": 0}}``.
    """
    data = ParameterFile.read(CONFIG).to_mapping()
    common = data["/**"]["ros__parameters"]
    common["trajectory"].update({"duration": 0.6, "move_starts": [0.05], "move_distances": [0.1]})
    sim = data.setdefault("joint_sim", {}).setdefault("ros__parameters", {})
    sim.setdefault("noise", {})["enabled"] = True
    sim["seed"] = 7
    own = data.setdefault("learner", {}).get("ros__parameters") or {}
    ilc = own.setdefault("ilc", {})
    ilc.update({"setting": SETTING, "start_ramp": 0.04, "extension": 300})
    for key, value in (learner or {}).items():
        if isinstance(value, dict):
            own.setdefault(key, {}).update(value)
        else:
            own[key] = value
    data["learner"]["ros__parameters"] = own
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "hilc.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def params_file_for_learner(directory: Path, state_dir: Path, **learner: Any) -> Path:
    """A parameter file for a learner started alone, with its state in ``state_dir``."""
    return short_config(directory, {"state_dir": str(state_dir), "metrics_file": "", **learner})


# ---------------------------------------------------------------------------- shared run
@dataclass(frozen=True)
class SharedRun:
    """The uninterrupted lockstep run every test compares against.

    Attributes
    ----------
    config
        Its parameter file.
    summary
        What :func:`hilc_ros.orchestrate.run_trials` returned.
    """

    config: Path
    summary: Any


_RUN: dict[str, SharedRun] = {}


def shared_run(tmp_path_factory: Any) -> SharedRun:
    """The uninterrupted run (made once per session, on first use)."""
    if "run" not in _RUN:
        from hilc_ros.orchestrate import run_trials

        base = tmp_path_factory.mktemp("shared_run")
        config = short_config(base / "config")
        summary = run_trials(config, SETTING, ITERATIONS, base / "run", timeout_s=STEP_TIMEOUT_S)
        _RUN["run"] = SharedRun(config, summary)
    return _RUN["run"]


# ---------------------------------------------------------------------------- bags
def rewrite_bag(
    src: Path,
    dst: Path,
    keep: Callable[[str, int, int], bool] = lambda topic, index, count: True,
) -> Path:
    """Copy a bag message by message (raw CDR), keeping those ``keep`` accepts.

    Parameters
    ----------
    src, dst
        Source and destination bag directories.
    keep
        ``keep(topic, index, count)``: the message's topic, its index among all messages
        (in log-time order) and the total number of messages.
    """
    from rosbags.rosbag2 import Reader, Writer

    with Reader(src) as reader:
        messages = list(reader.messages())
        connections = list(reader.connections)
        plugin = _storage_plugin(src)
        with Writer(dst, version=8, storage_plugin=plugin) as writer:
            out = {}
            for c in connections:
                out[c.id] = writer.add_connection(
                    c.topic,
                    c.msgtype,
                    msgdef=c.msgdef.data,
                    rihs01=c.digest,
                    serialization_format=c.ext.serialization_format,
                    offered_qos_profiles=c.ext.offered_qos_profiles,
                )
            for index, (conn, stamp, raw) in enumerate(messages):
                if keep(conn.topic, index, len(messages)):
                    writer.write(out[conn.id], stamp, raw)
    return dst


def _storage_plugin(bag: Path) -> Any:
    from rosbags.rosbag2 import StoragePlugin

    return StoragePlugin.MCAP if any(bag.glob("*.mcap")) else StoragePlugin.SQLITE3


def cut_storage_file(src: Path, dst: Path, fraction: float = 0.5) -> Path:
    """Copy a bag with its storage file cut to ``fraction`` of its bytes (a crash mid-write)."""
    shutil.copytree(src, dst)
    for f in dst.iterdir():
        if f.suffix in (".db3", ".mcap"):
            size = f.stat().st_size
            with f.open("r+b") as handle:
                handle.truncate(int(size * fraction))
    return dst


def copy_bag(src: Path, dst: Path) -> Path:
    """A copy of a bag under another path (another identity for the learner)."""
    shutil.copytree(src, dst)
    return dst


# ---------------------------------------------------------------------------- probe node
class Probe:
    """An rclpy node of the test process (private context) to talk to a learner.

    It collects ``/hilc/next_trial`` (latched) and announces bags on
    ``/hilc/trial_recorded`` the way the recorder does.
    """

    def __init__(self, name: str = "test_probe") -> None:
        configure_ros_network()
        import rclpy
        from hilc_ros.learner_node import latched_qos
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64MultiArray, String

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f"{name}_{os.getpid()}", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.next_trials: list[Any] = []
        self.node.create_subscription(
            Float64MultiArray, "/hilc/next_trial", self._on_next, latched_qos()
        )
        self._announce = self.node.create_publisher(String, "/hilc/trial_recorded", latched_qos())
        self._string = String

    def _on_next(self, msg: Any) -> None:
        from hilc_ros.messages import unpack_feedforward

        self.next_trials.append(unpack_feedforward(msg))

    def announce(self, bag: Path | str) -> None:
        """Publish a bag path as the recorder would."""
        self._announce.publish(self._string(data=str(bag)))

    def spin_until(self, done: Callable[[], bool], timeout_s: float = 30.0) -> bool:
        """Spin until ``done()`` or the timeout; whether it came true."""
        deadline = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def spin_for(self, seconds: float) -> None:
        """Spin (deliver messages) for a while."""
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        """Destroy the node and its context."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def wait_for_log(path: Path, text: str, probe: Probe, timeout_s: float = 30.0) -> bool:
    """Spin ``probe`` until ``text`` appears in the log file at ``path``."""

    def found() -> bool:
        return path.exists() and text in path.read_text(errors="replace")

    return probe.spin_until(found, timeout_s)


def dir_snapshot(directory: Path) -> dict[str, bytes]:
    """Every file's bytes under ``directory`` except the lock (to show nothing changed)."""
    if not directory.exists():
        return {}
    return {
        str(p.relative_to(directory)): p.read_bytes()
        for p in sorted(directory.rglob("*"))
        if p.is_file() and p.name != "lock"
    }


def metrics_values(records: Iterable[Any]) -> list[dict[str, Any]]:
    """The numeric content of metrics records (``source`` dropped: paths differ by design)."""
    return [{k: v for k, v in r.to_dict().items() if k != "source"} for r in records]
