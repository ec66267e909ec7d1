"""Run trials through the node graph: ``run_trials`` (the script) and its Python API.

:func:`run_trials` starts the four nodes (``joint_sim``, ``controller``, ``recorder``,
``learner``) as processes with one effective parameter file, then drives the trial
protocol of ``docs/PROTOCOL.md`` from a small rclpy node of its own, trial after trial:

1. wait until the learner has published ``/hilc/next_trial`` for trial i;
2. ``/joint_sim/reset``, ``/recorder/start``, ``/joint_sim/start_trial``;
3. wait for ``/hilc/trial_recorded`` (the bag of trial i), then for the learner's
   ``/hilc/next_trial`` of trial i + 1 (it has learned from the bag and persisted).

Every wait checks that the nodes are alive (a node that died is reported at once, by
name, with the end of its log) and has a timeout. On the end, an error, a timeout or
Ctrl-C the nodes are stopped (SIGINT, then SIGTERM, then SIGKILL after grace periods) and
their exit codes checked: a node that did not exit cleanly is an error naming its log.

A run directory holds::

    params.yaml      the effective parameter file every node was started with
    bags/            one bag per trial (the recorder's output_dir)
    learner/         the learner's persisted state and metrics.jsonl (its state_dir)
    logs/            <node>.log: stdout and stderr of each node; ros/: rcl's log files
    metrics.json     the per-trial metrics as a list, plus setting, config, wall time
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from hilc_core.config import ConfigError, ParameterFile
from hilc_core.ilc import parse_setting
from hilc_core.metrics import TrialMetrics
from hilc_core.ros_env import configure_ros_network

from .learner_node import split_params
from .learner_state import DEFAULT_METRICS_FILE, read_metrics

#: The nodes of the graph, in the order they are started.
NODES = ("joint_sim", "controller", "recorder", "learner")
MODES = ("lockstep", "realtime")
RESET_SERVICE = "/joint_sim/reset"
START_SERVICE = "/joint_sim/start_trial"
RECORD_SERVICE = "/recorder/start"
NEXT_TRIAL_TOPIC = "/hilc/next_trial"
TRIAL_RECORDED_TOPIC = "/hilc/trial_recorded"
TRIAL_DONE_TOPIC = "/joint_sim/trial_done"
MOTOR_TOPIC = "/joint_sim/motor_encoder"
TORQUE_TOPIC = "/hilc/torque_command"
DIAGNOSTICS_TOPIC = "/diagnostics"
#: Who must be connected to what before a trial starts (lockstep loses nothing, but a
#: sample published before the controller's subscription matched is never answered).
ENDPOINTS = (
    ("publisher", MOTOR_TOPIC, "joint_sim"),
    ("subscription", MOTOR_TOPIC, "controller"),
    ("subscription", MOTOR_TOPIC, "recorder"),
    ("publisher", TORQUE_TOPIC, "controller"),
    ("subscription", TORQUE_TOPIC, "joint_sim"),
    ("subscription", TORQUE_TOPIC, "recorder"),
)

#: Default longest wait for one step (a node's service, a trial's bag, an update) [s].
DEFAULT_TIMEOUT_S = 120.0
#: Grace periods of the shutdown: after SIGINT, then after SIGTERM [s].
STOP_GRACE_S = (10.0, 3.0)
_SPIN_PERIOD_S = 0.02
#: Pause between the calls of a refused service [s].
RETRY_PERIOD_S = 0.05
#: Wait after the nodes' endpoints first appear in the graph, before the first trial [s].
#: The graph (ros_discovery_info) shows an endpoint before every other participant has
#: matched it; a lockstep sample 0 sent before the simulator's writer matched the
#: controller's reader is lost, and the trial stalls.
SETTLE_S = 1.0
_LOG_TAIL_LINES = 15


class RunError(RuntimeError):
    """A run failed: a node died or exited non-zero, a step timed out, a call was refused."""


# ---------------------------------------------------------------------------- parameters
def _nested(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """Dotted keys to nested mappings (``{'ilc.setting': x}`` -> ``{'ilc': {'setting': x}}``)."""
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        *parents, leaf = str(key).split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = _nested(value) if isinstance(value, Mapping) else value
    return out


def _plain(value: Any) -> Any:
    """YAML-safe copies: mappings to dicts, tuples to lists."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _merge(into: dict[str, Any], update: Mapping[str, Any]) -> None:
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = _plain(value)


def effective_params(
    config: Path,
    setting: str,
    run_dir: Path,
    mode: str = "lockstep",
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """The parameter file of a run: ``config``, then ``overrides``, then the run's own.

    Parameters
    ----------
    config
        The hilc parameter file.
    setting
        The ILC setting (key or paper name).
    run_dir
        The run directory (bags, state and metrics go under it).
    mode
        ``lockstep`` or ``realtime`` (joint_sim's and the controller's ``mode``).
    overrides
        Section name (``/**``, ``joint_sim``, ``controller``, ``recorder``, ``learner``)
        -> its ``ros__parameters`` to change, nested or dotted
        (``{"learner": {"ilc.q_cutoff_hz": 20.0}}``).

    Returns
    -------
    dict
        The file's content. The run's own values win over ``overrides``: the learner's
        ``ilc.setting``, state_dir and metrics_file, the recorder's output_dir, the mode.

    Raises
    ------
    ConfigError
        If the file cannot be read, the setting or mode is unknown, or the learner's
        parameters are invalid (checked here so that nothing starts with a bad file).
    """
    if mode not in MODES:
        raise ConfigError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    key = parse_setting(setting).key
    data = ParameterFile.read(config).to_mapping()
    for section, values in (overrides or {}).items():
        target = data.setdefault(section, {}).setdefault("ros__parameters", {})
        if target is None:
            target = data[section]["ros__parameters"] = {}
        _merge(target, _nested(values))
    own = {
        # the controller and the recorder must both be matched before sample 0
        "joint_sim": {"mode": mode, "lockstep_subscribers": 2},
        "controller": {"mode": mode},
        "recorder": {"output_dir": str(run_dir / "bags")},
        "learner": {
            "state_dir": str(run_dir / "learner"),
            "metrics_file": str(run_dir / "learner" / DEFAULT_METRICS_FILE),
            "ilc": {"setting": key},
        },
    }
    for section, values in own.items():
        section_data = data.setdefault(section, {})
        if section_data.get("ros__parameters") is None:
            section_data["ros__parameters"] = {}
        _merge(section_data["ros__parameters"], values)
    split_params(ParameterFile(data, str(config)).node("learner"))
    return data


# ---------------------------------------------------------------------------- processes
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
    """

    def __init__(self, name: str, params_file: Path, log_path: Path, env: Mapping[str, str]):
        self.name = name
        self.executable = Path(sys.executable).parent / name
        self.params_file = params_file
        self.log_path = log_path
        self.env = dict(env)
        self.popen: subprocess.Popen[bytes] | None = None

    @property
    def argv(self) -> list[str]:
        """The command line."""
        return [str(self.executable), "--ros-args", "--params-file", str(self.params_file)]

    def start(self) -> None:
        """Start the process (its own session: Ctrl-C reaches the orchestrator only, which
        then stops the nodes in order)."""
        if not self.executable.exists():
            raise RunError(f"{self.executable}: no such console script; run scripts/ensure_venv.sh")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with self.log_path.open("ab") as log:
            stamp = time.strftime("%Y-%m-%d %H:%M:%S")
            log.write(f"--- {stamp} run_trials: {' '.join(self.argv)}\n".encode())
            log.flush()
            self.popen = subprocess.Popen(
                self.argv,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=self.env,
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


# ---------------------------------------------------------------------------- the driver
@dataclass(frozen=True)
class TrialReport:
    """One finished trial, as the progress callback receives it (``str()``: one line).

    Attributes
    ----------
    trial_id
        The trial.
    metrics
        The learner's metrics of the trial and its update.
    elapsed_s
        Wall time from the trial's start (the nodes ready, the plant reset) to the
        learner's next arrays [s].
    bag
        The trial's bag.
    """

    trial_id: int
    metrics: TrialMetrics
    elapsed_s: float
    bag: str

    def __str__(self) -> str:
        m = self.metrics
        rms = "/".join(f"{v:.3e}" for v in m.load_rms)
        peak = "/".join(f"{v:.3e}" for v in m.load_max)
        return f"trial {self.trial_id}: load RMS {rms} rad, max {peak} rad ({self.elapsed_s:.1f} s)"


@dataclass(frozen=True)
class RunSummary:
    """What :func:`run_trials` did.

    Attributes
    ----------
    run_dir
        The run directory.
    config
        The parameter file the run started from.
    params_file
        The effective parameter file (``run_dir/params.yaml``).
    setting
        The ILC setting's key (``refilc_l+trqilc_l``).
    mode
        ``lockstep`` or ``realtime``.
    iterations
        Learning iterations (trials 0 .. iterations were run).
    trials
        One report per trial, in order.
    bags
        The trials' bags, in order.
    state_dir
        The learner's state directory.
    metrics_file
        ``run_dir/metrics.json``.
    wall_time_s
        Wall time of the whole run, start of the nodes to their exit [s].
    exit_codes
        Exit code of each node process at the end (0: clean).
    """

    run_dir: Path
    config: Path
    params_file: Path
    setting: str
    mode: str
    iterations: int
    trials: tuple[TrialReport, ...]
    bags: tuple[Path, ...]
    state_dir: Path
    metrics_file: Path
    wall_time_s: float
    exit_codes: dict[str, int] = field(default_factory=dict)

    @property
    def metrics(self) -> tuple[TrialMetrics, ...]:
        """The learner's metrics of each trial, in order."""
        return tuple(t.metrics for t in self.trials)


@dataclass(frozen=True)
class _RosHandles:
    """The rclpy objects of the orchestrator's own node (private context)."""

    rclpy: Any
    context: Any
    node: Any
    executor: Any
    clients: dict[str, Any]
    trigger: Any
    next_trial_type: Any


class Orchestrator:
    """The node processes and the rclpy node that drives them (a context manager).

    :func:`run_trials` is the usual way to use it; tests and tools that need to act
    between trials (restart a node, inspect the state) get it in ``after_trial``.

    Parameters
    ----------
    run_dir
        The run directory (must exist, with ``params.yaml`` in it).
    timeout_s
        Longest wait for any one step [s].
    nodes
        The nodes to start.
    n_samples
        Samples of a trial; if given, a trial the simulator ends early is an error at once.
    """

    def __init__(
        self,
        run_dir: Path,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        nodes: Sequence[str] = NODES,
        n_samples: int | None = None,
    ) -> None:
        self.run_dir = run_dir
        self.params_file = run_dir / "params.yaml"
        self.logs = run_dir / "logs"
        self.timeout_s = timeout_s
        env = configure_ros_network(env=dict(os.environ))
        # Logs must be complete when a node is killed, and rcl's own log files belong to
        # the run, not to ~/.ros.
        env["PYTHONUNBUFFERED"] = "1"
        env["ROS_LOG_DIR"] = str(self.logs / "ros")
        self.env = env
        self.processes = {
            name: NodeProcess(name, self.params_file, self.logs / f"{name}.log", env)
            for name in nodes
        }
        #: Processes replaced by :meth:`restart`, with the exit code they were stopped with.
        self.replaced: list[tuple[NodeProcess, int]] = []
        self.next_trial_id: int | None = None
        self.recorded: list[str] = []
        #: The trial whose arrays the controller holds for its next trial start (from its
        #: /diagnostics ``pending_trial``), as a string; None before it reported.
        self.controller_pending: str | None = None
        self.n_samples = n_samples
        #: The sample counts of every /joint_sim/trial_done received.
        self.trial_done: list[int] = []
        self._settled = False
        #: When the last trial was started (the nodes ready, before the reset) [monotonic s].
        self.trial_started = time.monotonic()
        self._handles: _RosHandles | None = None

    # -- life cycle
    def __enter__(self) -> Orchestrator:
        try:
            self._open_ros()
            for p in self.processes.values():
                p.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open_ros(self) -> None:
        # DDS reads these variables when its context starts, so before rclpy.init.
        configure_ros_network()
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64MultiArray, String, UInt32
        from std_srvs.srv import Trigger

        from .learner_node import latched_qos

        context = Context()
        # No rclpy signal handlers: Ctrl-C must raise KeyboardInterrupt here, so that the
        # nodes are stopped in order (and an embedding process keeps its own handlers).
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(f"run_trials_{os.getpid()}", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        # VOLATILE matches the recorder whether it latches or not; this node exists before
        # the first bag, so it misses nothing.
        volatile = QoSProfile(
            depth=10,
            history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        node.create_subscription(Float64MultiArray, NEXT_TRIAL_TOPIC, self._on_next, latched_qos())
        node.create_subscription(String, TRIAL_RECORDED_TOPIC, self._on_recorded, volatile)
        node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, volatile)
        node.create_subscription(
            UInt32, TRIAL_DONE_TOPIC, lambda msg: self.trial_done.append(int(msg.data)), volatile
        )
        clients = {
            s: node.create_client(Trigger, s)
            for s in (RESET_SERVICE, START_SERVICE, RECORD_SERVICE)
        }
        self._handles = _RosHandles(
            rclpy, context, node, executor, clients, Trigger, Float64MultiArray
        )

    def close(self) -> dict[str, tuple[int, str]]:
        """Stop the nodes and the rclpy node (idempotent); name -> (code, how)."""
        result = stop_processes(list(self.processes.values()))
        if self._handles is not None:
            ros, self._handles = self._handles, None
            ros.executor.shutdown(timeout_sec=1.0)
            ros.node.destroy_node()
            ros.rclpy.try_shutdown(context=ros.context)
        return result

    @property
    def ros(self) -> _RosHandles:
        """The rclpy objects of the driver node (RunError outside the ``with`` block)."""
        if self._handles is None:
            raise RunError("the orchestrator is not running (use it in a with block)")
        return self._handles

    # -- callbacks
    def _on_next(self, msg: Any) -> None:
        from .messages import MessageError, unpack_feedforward

        with contextlib.suppress(MessageError):
            self.next_trial_id = unpack_feedforward(msg).trial_id

    def _on_recorded(self, msg: Any) -> None:
        self.recorded.append(msg.data)

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if status.name.split(":")[0] == "controller":
                values = {kv.key: kv.value for kv in status.values}
                self.controller_pending = values.get("pending_trial", self.controller_pending)

    # -- waiting
    def check_nodes(self, doing: str) -> None:
        """Raise RunError if a node process has exited."""
        for p in self.processes.values():
            code = p.poll()
            if code is not None:
                raise RunError(f"while {doing}: {p.describe_exit(code)}")

    def spin_until(
        self, done: Callable[[], bool], doing: str, timeout_s: float | None = None, log: str = ""
    ) -> None:
        """Spin until ``done()``; RunError on a timeout or a node's death.

        Parameters
        ----------
        done
            The condition.
        doing
            What is awaited (for the messages).
        timeout_s
            Longest wait (default: the orchestrator's).
        log
            A node whose log tail the timeout message shows.
        """
        executor = self.ros.executor
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while not done():
            self.check_nodes(doing)
            if time.monotonic() > deadline:
                hint = ""
                if log in self.processes:
                    p = self.processes[log]
                    tail = p.log_tail().replace("\n", "\n    ")
                    hint = f"; see {p.log_path}:\n    {tail}"
                raise RunError(
                    f"timed out after {self.timeout_s if timeout_s is None else timeout_s:g} s "
                    f"while {doing}{hint}"
                )
            executor.spin_once(timeout_sec=_SPIN_PERIOD_S)

    def spin_for(self, seconds: float, doing: str) -> None:
        """Spin (and watch the nodes) for ``seconds``."""
        end = time.monotonic() + seconds
        self.spin_until(lambda: time.monotonic() >= end, doing)

    def call(self, service: str) -> str:
        """Call a std_srvs/Trigger service of the graph until it accepts; its message.

        A refusal is retried (every :data:`RETRY_PERIOD_S`) until the timeout: the nodes
        refuse what they cannot do *yet* (the recorder before the latched arrays reached
        it, the simulator while a trial is still closing), and a call has no effect when
        refused. RunError with the last refusal if it never accepts.
        """
        clients, trigger = self.ros.clients, self.ros.trigger
        client = clients[service]
        owner = service.split("/")[1]
        self.spin_until(client.service_is_ready, f"waiting for {service}", log=owner)
        deadline = time.monotonic() + self.timeout_s
        while True:
            future = client.call_async(trigger.Request())
            self.spin_until(future.done, f"calling {service}", log=owner)
            response = future.result()
            if response is not None and response.success:
                return str(response.message)
            why = "no response" if response is None else response.message
            if time.monotonic() > deadline:
                raise RunError(f"{service} refused for {self.timeout_s:g} s; last: {why}")
            self.spin_for(RETRY_PERIOD_S, f"retrying {service} ({why})")

    def wait_for_next_trial(self, trial_id: int, fresh: bool = False) -> None:
        """Wait until the learner has published the arrays of ``trial_id``.

        Parameters
        ----------
        trial_id
            The awaited trial.
        fresh
            Listen with a new subscription (after the learner was restarted: the latched
            message of the old process must not count as the new one's).
        """
        doing = f"waiting for the learner's arrays of trial {trial_id}"
        if not fresh:
            self.spin_until(lambda: self.next_trial_id == trial_id, doing, log="learner")
            return
        from .learner_node import latched_qos
        from .messages import MessageError, unpack_feedforward

        node, msg_type = self.ros.node, self.ros.next_trial_type
        seen: list[int] = []

        def on_message(msg: Any) -> None:
            with contextlib.suppress(MessageError):
                seen.append(unpack_feedforward(msg).trial_id)

        sub = node.create_subscription(msg_type, NEXT_TRIAL_TOPIC, on_message, latched_qos())
        try:
            self.spin_until(lambda: trial_id in seen, doing, log="learner")
        finally:
            node.destroy_subscription(sub)

    def _connected(self) -> bool:
        node = self.ros.node
        for kind, topic, owner in ENDPOINTS:
            infos = (
                node.get_publishers_info_by_topic(topic)
                if kind == "publisher"
                else node.get_subscriptions_info_by_topic(topic)
            )
            if owner not in {info.node_name for info in infos}:
                return False
        return True

    def wait_until_ready(self, trial_id: int) -> None:
        """Wait until trial ``trial_id`` can start.

        The learner has published its arrays, the controller holds them (it reports its
        pending trial on /diagnostics as soon as it receives arrays), and the nodes'
        sample and torque endpoints are in the graph.
        """
        self.wait_for_next_trial(trial_id)
        self.spin_until(
            lambda: self.controller_pending == str(trial_id),
            f"waiting for the controller to hold the arrays of trial {trial_id} "
            f"(its /diagnostics pending_trial, last {self.controller_pending})",
            log="controller",
        )
        self.spin_until(self._connected, "waiting for the nodes' topics to connect")
        if not self._settled:
            self.spin_for(SETTLE_S, "letting the nodes' topics match")
            self._settled = True

    def run_trial(self, trial_id: int) -> str:
        """Run trial ``trial_id`` (its arrays published) to the learner's next arrays.

        Returns
        -------
        str
            The trial's bag.
        """
        self.wait_until_ready(trial_id)
        self.trial_started = time.monotonic()
        before = len(self.recorded)
        done_before = len(self.trial_done)
        learner = self.processes.get("learner")
        offset = 0 if learner is None else learner.log_size()
        self.call(RESET_SERVICE)
        recording = self.call(RECORD_SERVICE)
        # The recorder names the trial it records (that of the arrays it holds): another
        # trial here would be a bag under the wrong id.
        if f"recording trial {trial_id} " not in f"{recording} ":
            raise RunError(f"{RECORD_SERVICE}: expected to record trial {trial_id}: {recording}")
        self.call(START_SERVICE)

        def recorded() -> bool:
            ended = self.trial_done[done_before:]
            if self.n_samples is not None and ended and ended[0] < self.n_samples:
                sim = self.processes["joint_sim"]
                tail = sim.log_tail(4).replace("\n", "\n    ")
                raise RunError(
                    f"joint_sim ended trial {trial_id} after {ended[0]} of {self.n_samples} "
                    f"samples; see {sim.log_path}:\n    {tail}"
                )
            return len(self.recorded) > before

        self.spin_until(recorded, f"waiting for the bag of trial {trial_id}", log="recorder")
        bag = self.recorded[-1]
        if learner is None:
            self.wait_for_next_trial(trial_id + 1)
            return bag
        # A bag the learner refuses never yields the next arrays: its log line (written by
        # hilc_ros.learner_node) ends the wait at once with the reason, not at the timeout.
        refused = f"cannot learn from {bag}"

        def done() -> bool:
            if self.next_trial_id == trial_id + 1:
                return True
            line = learner.find_in_log(refused, offset)
            if line is not None:
                raise RunError(f"the learner refused the bag of trial {trial_id}: {line}")
            return False

        self.spin_until(
            done, f"waiting for the learner's arrays of trial {trial_id + 1}", log="learner"
        )
        return bag

    def restart(self, name: str, sig: int = signal.SIGKILL) -> int:
        """Stop node ``name`` with ``sig`` and start it again; its old exit code.

        After restarting the learner, waits until the new process has published the
        arrays of the awaited trial (it loaded the persisted state).
        """
        old = self.processes[name]
        old.send(sig)
        code = old.wait(self.timeout_s)
        if code is None:
            code = old.kill()
        self.replaced.append((old, code))
        self._settled = False
        new = NodeProcess(name, self.params_file, old.log_path, self.env)
        self.processes[name] = new
        new.start()
        if name == "learner" and self.next_trial_id is not None:
            self.wait_for_next_trial(self.next_trial_id, fresh=True)
        return code


# ---------------------------------------------------------------------------- the run
def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


def _summary_json(
    config: Path,
    setting: str,
    mode: str,
    iterations: int,
    trials: Sequence[TrialReport],
    wall_time_s: float,
    error: str | None,
) -> dict[str, Any]:
    return {
        "setting": setting,
        "setting_name": parse_setting(setting).name,
        "config": str(config),
        "mode": mode,
        "iterations": iterations,
        "complete": error is None and len(trials) == iterations + 1,
        "error": error,
        "wall_time_s": wall_time_s,
        "trials": [{**t.metrics.to_dict(), "elapsed_s": t.elapsed_s, "bag": t.bag} for t in trials],
    }


def _prepare_run_dir(run_dir: Path) -> None:
    for sub, what in (("learner/state.json", "a learner state"), ("bags", "bags")):
        path = run_dir / sub
        if path.exists() and (path.is_file() or any(path.iterdir())):
            raise ConfigError(
                f"{run_dir}: already holds {what} ({path}); choose a new run directory"
            )
    for sub in ("bags", "learner", "logs"):
        (run_dir / sub).mkdir(parents=True, exist_ok=True)


def run_trials(
    config: Path,
    setting: str,
    iterations: int,
    run_dir: Path,
    mode: str = "lockstep",
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    progress: Callable[[TrialReport], None] | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    after_trial: Callable[[int, Orchestrator], None] | None = None,
) -> RunSummary:
    """Run trial 0 and ``iterations`` learning iterations through the node graph.

    Parameters
    ----------
    config
        The hilc parameter file.
    setting
        The ILC setting (``refilc_l+trqilc_l`` or ``RefILC(L)+TrqILC(L)``).
    iterations
        Learning iterations; trials 0 .. ``iterations`` are run.
    run_dir
        The run directory (created; must not hold a previous run's bags or state).
    mode
        ``lockstep`` (deterministic) or ``realtime``.
    overrides
        Section -> parameters to change (see :func:`effective_params`).
    progress
        Called after each trial with its :class:`TrialReport` (``str()`` is one line).
    timeout_s
        Longest wait for any one step [s].
    after_trial
        Called after each trial's update with the trial id and the orchestrator (e.g. to
        restart a node between trials).

    Returns
    -------
    RunSummary
        What ran, the metrics of each trial, where everything is.

    Raises
    ------
    ConfigError
        If the configuration, setting or mode is invalid, or ``run_dir`` holds a run.
    RunError
        If a node died or exited non-zero, a call was refused or a step timed out. The
        nodes are stopped first and ``run_dir/metrics.json`` records the trials done.
    """
    config = Path(config).resolve()
    run_dir = Path(run_dir).resolve()
    if iterations < 0:
        raise ConfigError(f"iterations: expected an integer >= 0, got {iterations}")
    key = parse_setting(setting).key
    _prepare_run_dir(run_dir)
    params = effective_params(config, key, run_dir, mode, overrides)
    params_file = run_dir / "params.yaml"
    params_file.write_text(
        f"# effective parameters of this run (from {config})\n"
        + yaml.safe_dump(params, sort_keys=False)
    )
    metrics_jsonl = run_dir / "learner" / DEFAULT_METRICS_FILE
    summary_path = run_dir / "metrics.json"
    trials: list[TrialReport] = []
    started = time.monotonic()
    error: str | None = None
    exit_codes: dict[str, int] = {}
    common, _learner = split_params(ParameterFile(params, str(params_file)).node("learner"))
    orchestrator = Orchestrator(run_dir, timeout_s, n_samples=common.n_samples)
    try:
        with orchestrator:
            for i in range(iterations + 1):
                bag = orchestrator.run_trial(i)
                found = [m for m in read_metrics(metrics_jsonl) if m.trial_id == i]
                if not found:
                    raise RunError(f"the learner published trial {i + 1} but no metrics of {i}")
                report = TrialReport(
                    i, found[-1], time.monotonic() - orchestrator.trial_started, bag
                )
                trials.append(report)
                if progress is not None:
                    progress(report)
                _write_json(
                    summary_path,
                    _summary_json(
                        config, key, mode, iterations, trials, time.monotonic() - started, None
                    ),
                )
                if after_trial is not None:
                    after_trial(i, orchestrator)
            stopped = orchestrator.close()
        exit_codes = {name: code for name, (code, _how) in stopped.items()}
        problems = [
            orchestrator.processes[name].describe_exit(code)
            + ("" if how in ("SIGINT", "exited") else f" (did not stop on SIGINT; sent {how})")
            for name, (code, how) in stopped.items()
            if code != 0 or how not in ("SIGINT", "exited")
        ]
        if problems:
            raise RunError("a node did not exit cleanly:\n" + "\n".join(problems))
    except BaseException as exc:
        error = "interrupted" if isinstance(exc, KeyboardInterrupt) else str(exc)
        raise
    finally:
        _write_json(
            summary_path,
            _summary_json(config, key, mode, iterations, trials, time.monotonic() - started, error),
        )
    return RunSummary(
        run_dir=run_dir,
        config=config,
        params_file=params_file,
        setting=key,
        mode=mode,
        iterations=iterations,
        trials=tuple(trials),
        bags=tuple(Path(t.bag) for t in trials),
        state_dir=run_dir / "learner",
        metrics_file=summary_path,
        wall_time_s=time.monotonic() - started,
        exit_codes=exit_codes,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """The ``run_trials`` CLI; returns the exit code (2: bad configuration, 1: run failed)."""
    parser = argparse.ArgumentParser(
        prog="run_trials",
        description=(
            "Run an initial trial and N learning iterations of one ILC setting through the "
            "hilc node graph (joint_sim, controller, recorder, learner as processes)."
        ),
        epilog=(
            "The run directory receives params.yaml, bags/, learner/ (state, metrics.jsonl),\n"
            "logs/<node>.log and metrics.json.\n\n"
            "example:\n  run_trials --config config/hilc.yaml --setting refilc_l+trqilc_l "
            "--iterations 10 --run-dir runs/demo"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--config", type=Path, default=Path("config/hilc.yaml"))
    parser.add_argument("--setting", default="refilc_l+trqilc_l", help="ILC setting")
    parser.add_argument("--iterations", type=int, default=10, help="learning iterations")
    parser.add_argument("--run-dir", type=Path, required=True, help="a new run directory")
    parser.add_argument("--mode", choices=MODES, default="lockstep")
    parser.add_argument(
        "--timeout", type=float, default=DEFAULT_TIMEOUT_S, help="longest wait for a step [s]"
    )
    args = parser.parse_args(argv)
    configure_ros_network()
    try:
        summary = run_trials(
            args.config,
            args.setting,
            args.iterations,
            args.run_dir,
            mode=args.mode,
            progress=lambda report: print(report, flush=True),
            timeout_s=args.timeout,
        )
    except ConfigError as exc:
        print(f"run_trials: invalid configuration: {exc}", file=sys.stderr)
        return 2
    except RunError as exc:
        print(f"run_trials: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("run_trials: interrupted; nodes stopped", file=sys.stderr)
        return 130
    print(
        f"{summary.setting}: {len(summary.trials)} trials in {summary.wall_time_s:.1f} s; "
        f"results in {summary.run_dir}"
    )
    return 0
