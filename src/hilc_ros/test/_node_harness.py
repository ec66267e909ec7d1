"""Test-only helpers for the controller and recorder tests: node processes and a test node.

Loaded by file path (pytest's importlib mode does not put the test directory on
``sys.path``): ``H = _load_harness()`` in the test modules.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml
from hilc_core.config import ParameterFile
from hilc_core.ros_env import configure_ros_network

ROOT = Path(__file__).resolve().parents[3]
CONFIG = ROOT / "config" / "hilc.yaml"
VENV_BIN = Path(sys.executable).parent
#: Trial length of the tests [s]: 500 samples at 1 kHz.
DURATION = 0.5
#: Generous waits for a loaded machine (far below pytest's timeout).
STARTUP_TIMEOUT = 30.0
ANSWER_TIMEOUT = 10.0


def short_params(directory: Path, sections: dict[str, dict[str, Any]]) -> Path:
    """A parameter file: config/hilc.yaml's ``/**`` with a 0.5 s trial, plus ``sections``.

    One +0.1 rad move at 0.05 s; ``sections`` maps a node name to its ``ros__parameters``.
    """
    data = ParameterFile.read(CONFIG).to_mapping()
    common = data["/**"]["ros__parameters"]
    common["trajectory"].update(
        {"duration": DURATION, "move_starts": [0.05], "move_distances": [0.1]}
    )
    out: dict[str, Any] = {"/**": data["/**"]}
    for name, params in sections.items():
        out[name] = {"ros__parameters": params}
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "params.yaml"
    path.write_text(yaml.safe_dump(out, sort_keys=False))
    return path


class NodeProcess:
    """A node's console script run as a process, its output in a log file.

    Parameters
    ----------
    exe
        Console script name in the venv (``controller``, ``recorder``).
    args
        Its arguments (``--ros-args ...``).
    log
        File that receives stdout and stderr.
    """

    def __init__(self, exe: str, args: Sequence[str], log: Path) -> None:
        self.log_path = log
        self._log = log.open("wb")
        self.proc = subprocess.Popen(
            [str(VENV_BIN / exe), *args],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=dict(os.environ),
            start_new_session=True,
        )

    def log(self) -> str:
        """What the process wrote so far."""
        return self.log_path.read_text(errors="replace")

    def wait(self, timeout: float) -> int:
        """Wait for the process to exit by itself; its exit code."""
        return self.proc.wait(timeout=timeout)

    def stop(self) -> int:
        """SIGINT (a clean stop), then SIGKILL if it does not exit; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10.0)
        self._log.close()
        return self.proc.returncode


class TestNode:
    """An rclpy node of the test process, in a private context, spun on demand.

    Uses the EventsExecutor (as the nodes do) so that a lockstep round trip is short.
    """

    __test__ = False  # not a pytest test class

    def __init__(self, name: str) -> None:
        configure_ros_network()
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f"{name}_{os.getpid()}", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, done: Callable[[], bool], timeout: float = ANSWER_TIMEOUT) -> bool:
        """Spin until ``done()`` or the timeout; whether it came true."""
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def spin_for(self, seconds: float) -> None:
        """Deliver messages for a while."""
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        """Destroy the node and its context."""
        self.executor.remove_node(self.node)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def qos(depth: int = 100, latched: bool = False) -> Any:
    """RELIABLE KEEP_LAST ``depth``, VOLATILE or (``latched``) TRANSIENT_LOCAL."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def diagnostics_values(msg: Any, prefix: str) -> dict[str, str] | None:
    """The key-values of the status whose name starts with ``prefix``, or None."""
    for status in msg.status:
        if status.name.startswith(prefix):
            return {kv.key: kv.value for kv in status.values}
    return None
