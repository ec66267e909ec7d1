"""The nodes of a run as child processes: found through the ament index, started, stopped.

A node's executable is where ``ros2 run`` finds it: ``<prefix>/lib/<package>/<name>`` for
the package's prefix in the ament index (``AMENT_PREFIX_PATH``: a colcon workspace). Where
there is no index (a development virtual environment, whose pip-installed console scripts
live in its ``bin/``), the console script next to the running interpreter is used.

A node must not outlive its orchestrator (a node left running would meet the next run on
the same domain, and a learner would go on learning): the orchestrator names itself in
the child's ``HILC_PARENT_PID``; the node asks the kernel for SIGKILL when its parent dies
(``PR_SET_PDEATHSIG``) and checks that its parent is still that process
(:mod:`hilc_ros.framework.executor`). Not between fork and exec (``preexec_fn``): Python
code in the child of a multithreaded parent (rclpy's threads) can deadlock there, and a
node that never starts is worse.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from hilc_core.realtime import PARENT_ENV
from hilc_ros.protocol import names

#: The package of each node's executable.
PACKAGES = {
    names.JOINT_SIM: "joint_sim",
    names.CONTROLLER: "hilc_ros",
    names.RECORDER: "hilc_ros",
    names.LEARNER: "hilc_ros",
    "emulated_robot": "joint_sim",
}
#: Grace periods of the shutdown: after SIGINT, then after SIGTERM [s].
STOP_GRACE_S = (10.0, 3.0)
_LOG_TAIL_LINES = 15


class RunError(RuntimeError):
    """A run failed: a node died or exited non-zero, a step timed out, a call was refused."""


def find_executable(name: str, package: str | None = None) -> Path:
    """Where ``ros2 run <package> <name>`` would find the node's executable.

    Raises
    ------
    RunError
        If neither the ament index nor the interpreter's directory has it.
    """
    package = package or PACKAGES.get(name, name)
    if os.environ.get("AMENT_PREFIX_PATH"):
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix

        try:
            path = Path(get_package_prefix(package)) / "lib" / package / name
        except PackageNotFoundError:
            path = None
        if path is not None and path.exists():
            return path
    path = Path(sys.executable).parent / name
    if path.exists():
        return path
    raise RunError(
        f"no executable {name} of package {package}: neither in the ament index "
        f"(AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH', '')!r}: source the "
        f"workspace's install/setup.bash) nor next to {sys.executable} (run "
        "scripts/ensure_venv.sh)"
    )


class NodeProcess:
    """One node of the graph as a child process, its output in ``logs/<name>.log``.

    Parameters
    ----------
    name
        The node (and console script) name.
    params_file
        The parameter file it is started with.
    log_path
        Its log file (appended to: a restarted node's output follows the first's).
    env
        Its environment.
    ros_args
        More ROS arguments after the parameter file (e.g. ``-r __ns:=/rig1``).
    executable
        The program to run (default: the node's executable, :func:`find_executable`).
    """

    def __init__(
        self,
        name: str,
        params_file: Path,
        log_path: Path,
        env: Mapping[str, str],
        ros_args: Sequence[str] = (),
        executable: Path | None = None,
    ):
        self.name = name
        self.executable = find_executable(name) if executable is None else executable
        self.ros_args = list(ros_args)
        self.params_file = params_file
        self.log_path = log_path
        self.env = dict(env)
        self.popen: subprocess.Popen[bytes] | None = None

    @property
    def argv(self) -> list[str]:
        """The command line."""
        return [
            str(self.executable),
            "--ros-args",
            "--params-file",
            str(self.params_file),
            *self.ros_args,
        ]

    def start(self) -> None:
        """Start the process (its own session: Ctrl-C reaches the orchestrator only, which
        then stops the nodes in order)."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        parent = os.getpid()
        env = {**self.env, PARENT_ENV: str(parent)}
        with self.log_path.open("ab") as log:
            stamp = time.strftime("%Y-%m-%d %H:%M:%S")
            log.write(f"--- {stamp} run_trials: {' '.join(self.argv)}\n".encode())
            log.flush()
            self.popen = subprocess.Popen(
                self.argv,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )

    @property
    def pid(self) -> int | None:
        """The process id, or None before :meth:`start`."""
        return None if self.popen is None else self.popen.pid

    def poll(self) -> int | None:
        """The exit code, or None while it runs."""
        return None if self.popen is None else self.popen.poll()

    def send(self, sig: int) -> None:
        """Send a signal to the process (if it runs)."""
        if self.popen is not None and self.popen.poll() is None:
            self.popen.send_signal(sig)

    def wait(self, timeout_s: float) -> int | None:
        """Wait up to ``timeout_s`` for the exit; the code, or None if it still runs."""
        if self.popen is None:
            return None
        try:
            return self.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def kill(self) -> int:
        """SIGKILL and reap; the exit code."""
        self.send(signal.SIGKILL)
        code = self.wait(30.0)
        return -signal.SIGKILL if code is None else code

    def log_size(self) -> int:
        """The log's current size [bytes] (0 if it does not exist yet)."""
        try:
            return self.log_path.stat().st_size
        except OSError:
            return 0

    def find_in_log(self, text: str, offset: int = 0) -> str | None:
        """The first log line after byte ``offset`` that contains ``text``, or None."""
        try:
            with self.log_path.open("rb") as f:
                f.seek(offset)
                data = f.read().decode(errors="replace")
        except OSError:
            return None
        return next((line for line in data.splitlines() if text in line), None)

    def log_tail(self, lines: int = _LOG_TAIL_LINES) -> str:
        """The last lines of the log."""
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def describe_exit(self, code: int) -> str:
        """``name exited with ...`` and where to look."""
        how = f"was killed by signal {-code}" if code < 0 else f"exited with code {code}"
        tail = self.log_tail()
        return f"{self.name} {how}; see {self.log_path}" + (
            ":\n    " + tail.replace("\n", "\n    ") if tail else ""
        )


def stop_processes(
    processes: Sequence[NodeProcess], grace_s: tuple[float, float] = STOP_GRACE_S
) -> dict[str, tuple[int, str]]:
    """Stop every process: SIGINT, then SIGTERM, then SIGKILL, each after a grace period.

    Returns
    -------
    dict
        Name -> (exit code, how it stopped: ``exited``, ``SIGINT``, ``SIGTERM``,
        ``SIGKILL``). ``exited`` means it had already exited before being asked to stop.
    """
    result: dict[str, tuple[int, str]] = {}
    running = []
    for p in processes:
        code = p.poll()
        if code is not None:
            result[p.name] = (code, "exited")
        elif p.popen is not None:
            running.append(p)
    for sig, grace in ((signal.SIGINT, grace_s[0]), (signal.SIGTERM, grace_s[1])):
        for p in running:
            p.send(sig)
        deadline = time.monotonic() + grace
        for p in running:
            code = p.wait(max(0.0, deadline - time.monotonic()))
            if code is not None:
                result[p.name] = (code, signal.Signals(sig).name)
        running = [p for p in running if p.name not in result]
    for p in running:
        result[p.name] = (p.kill(), "SIGKILL")
    return result


__all__ = [
    "PACKAGES",
    "STOP_GRACE_S",
    "NodeProcess",
    "RunError",
    "find_executable",
    "stop_processes",
]
