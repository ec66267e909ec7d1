"""Real rclpy nodes and node processes for tests (private contexts, no mocks)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hilc_experiment.orchestrate import find_executable
from hilc_ros.protocol import configure_ros_network

#: Generous waits for a loaded machine (far below pytest's timeout) [s].
STARTUP_TIMEOUT = 30.0
ANSWER_TIMEOUT = 10.0


@contextmanager
def private_context() -> Iterator[Any]:
    """An rclpy context of its own (other tests may use other contexts)."""
    configure_ros_network()
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


class RosNode:
    """An rclpy node of the test process, in a private context, spun on demand.

    Parameters
    ----------
    name
        Node name (the process id is appended: parallel sessions never clash).
    events
        Spin rclpy's EventsExecutor (as the hot-path nodes do, for short lockstep round
        trips); else the SingleThreadedExecutor.
    namespace
        The node's namespace (relative names resolve in it).
    """

    def __init__(self, name: str, *, events: bool = True, namespace: str | None = None) -> None:
        configure_ros_network()
        import rclpy
        from hilc_ros.framework import make_executor
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(
            f"{name}_{os.getpid()}", context=self.context, namespace=namespace
        )
        self.executor = make_executor(events, self.context)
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

    def call(self, client: Any, request: Any, timeout: float = ANSWER_TIMEOUT) -> Any:
        """Call a service and spin until its answer (None on timeout)."""
        if not self.spin_until(client.service_is_ready, timeout):
            return None
        future = client.call_async(request)
        self.spin_until(future.done, timeout)
        return future.result() if future.done() else None

    def close(self) -> None:
        """Destroy the node and its context."""
        self.executor.remove_node(self.node)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def may_use_fifo(priority: int) -> bool:
    """Whether this process may ask for SCHED_FIFO ``priority`` (root, or RLIMIT_RTPRIO)."""
    import resource

    soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return os.geteuid() == 0 or soft == resource.RLIM_INFINITY or soft >= priority


class NodeProcess:
    """A node's executable run as a process (found as ``run_trials`` finds it), its output in
    a log file.

    Parameters
    ----------
    exe
        Executable name (``joint_sim``, ``controller``, ``recorder``, ``learner``).
    args
        Its arguments (``--ros-args ...``).
    log
        File that receives stdout and stderr.
    """

    def __init__(self, exe: str, args: Sequence[str], log: Path) -> None:
        self.log_path = log
        self._log = log.open("wb")
        self.proc = subprocess.Popen(
            [str(find_executable(exe)), *args],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=dict(os.environ),
            start_new_session=True,
        )

    @property
    def pid(self) -> int:
        """The process id."""
        return self.proc.pid

    def log(self) -> str:
        """What the process wrote so far."""
        return self.log_path.read_text(errors="replace")

    def wait(self, timeout: float) -> int:
        """Wait for the process to exit by itself; its exit code."""
        return self.proc.wait(timeout=timeout)

    def stop(self, sig: int = signal.SIGINT) -> int:
        """``sig`` (SIGINT: a clean stop), then SIGKILL if it does not exit; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10.0)
        self._log.close()
        return self.proc.returncode


def diagnostics_values(msg: Any, suffix: str) -> dict[str, str] | None:
    """The key-values of the status of the component named ``... suffix``, or None.

    Status names are ``<node's fully qualified name>: <component>``.
    """
    for status in msg.status:
        if status.name.endswith(suffix):
            return {kv.key: kv.value for kv in status.values}
    return None


@contextmanager
def running_node(
    exe: str, config: Path, log: Path, stop: int = signal.SIGINT, args: Sequence[str] = ()
) -> Iterator[NodeProcess]:
    """Run a node with a parameter file; on exit stop it with ``stop`` and check that it
    exits cleanly (code 0)."""
    proc = NodeProcess(exe, ["--ros-args", "--params-file", str(config), *args], log)
    try:
        yield proc
    finally:
        code = proc.stop(stop)
        assert code == 0, f"{exe} exited with code {code} on signal {stop}:\n{proc.log()}"
