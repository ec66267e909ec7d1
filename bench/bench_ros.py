"""Benchmark: lockstep trials through ROS 2 against the raw rclpy round-trip rate.

The ``joint_sim`` and ``controller`` nodes run as real processes (``.venv/bin/joint_sim``
and ``.venv/bin/controller`` with one parameter file, ``config/hilc.yaml`` in lockstep).
This script publishes trial i's arrays on ``learner/next_trial`` (latched, packed with
:func:`hilc_ros.protocol.pack_feedforward`), waits until the controller holds them
(``controller/armed_trial``), calls ``joint_sim/reset`` and ``joint_sim/start_trial``
and times from the start call to ``joint_sim/trial_done``: 4300 samples, each one encoder
message answered by one torque command (plus ``/clock``, the load encoder and the ground
truth, which nobody subscribes to here). joint_sim's ``lockstep_max_speed`` cap, which
lets a recorder outside the handshake keep up, is lifted (no recorder runs here): this
measures how fast the two nodes can go.

The baseline is the raw round-trip rate of two minimal rclpy processes of the same
Python, executor (rclpy's EventsExecutor, which the nodes use) and QoS (RELIABLE,
KEEP_LAST 100, VOLATILE): one publishes a ``sensor_msgs/JointState``, the other answers
with a ``std_msgs/Float64MultiArray``, and the next message goes out from the answer's
callback, with no other work, 4300 times. Trials and baseline runs alternate, so that a
change of the machine's load affects both alike; the ratio is of their medians.

The joint_sim node alone against an in-process client (``bench_joint_sim.bench_node``, the
simulator benchmark of the joint_sim package), and the CPU time each node process spends
per sample, tell where the time of a lockstep sample goes.

Run alone: ``.venv/bin/python bench/bench_ros.py [--quick] [--out FILE]``. The script is
also the baseline's two processes (``--role echo`` and ``--role ping``) and the probe that
lists the nodes of a domain (``--role probe``, :func:`foreign_nodes`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from bench_simulator import config_data, scenario, summary
from hilc_core.ilc import Feedforward
from hilc_experiment.bench import bench_parser, run_alone
from hilc_experiment.orchestrate import NodeProcess, stop_processes
from hilc_ros.protocol.network import configure_ros_network
from joint_sim.params import SimParams

#: Topics of the baseline pair (outside the hilc graph's names).
PING_TOPIC = "/bench/ping"
PONG_TOPIC = "/bench/pong"
#: Round trips of a baseline run (as many as a trial has samples) and of its warm-up.
ROUND_TRIPS = 4300
WARMUP_ROUND_TRIPS = 200
#: Longest wait for discovery, a service, or the controller to take the arrays [s].
READY_TIMEOUT_S = 60.0
#: Longest wall time of one lockstep trial [s] (it takes about 1.5 s).
TRIAL_TIMEOUT_S = 120.0
_SPIN_S = 0.02
#: Pause between the calls of a refused service [s].
RETRY_S = 0.05


# ---------------------------------------------------------------------------- processes
def ros_env(log_dir: Path) -> dict[str, str]:
    """The environment of a child ROS process: DDS on loopback, the domain of this run.

    rcl's log files go to ``log_dir/ros`` (not ``~/.ros``) and Python's output is
    unbuffered, so that the log of a killed process is complete.
    """
    env = dict(configure_ros_network(env=os.environ.copy()))
    env["PYTHONUNBUFFERED"] = "1"
    env["ROS_LOG_DIR"] = str(log_dir / "ros")
    return env


class Process(NodeProcess):
    """A child process with its own command line, stopped like the graph's nodes.

    :class:`hilc_experiment.orchestrate.NodeProcess` starts a console script with a parameter
    file; this starts any command, so that :func:`hilc_experiment.orchestrate.stop_processes`
    (SIGINT, SIGTERM, SIGKILL after grace periods) stops both kinds alike.

    Parameters
    ----------
    name
        A name for messages and the log.
    argv
        The command line (``argv[0]`` must exist).
    log_path
        stdout and stderr go here.
    env
        The environment (see :func:`ros_env`).
    """

    def __init__(
        self, name: str, argv: Sequence[str], log_path: Path, env: Mapping[str, str]
    ) -> None:
        super().__init__(name, Path(os.devnull), log_path, env, executable=Path(argv[0]))
        self._argv = list(argv)

    @property
    def argv(self) -> list[str]:
        """The command line."""
        return self._argv


def node(name: str, params_file: Path, logs: Path, env: Mapping[str, str]) -> NodeProcess:
    """A node of the graph (its console script) with a parameter file."""
    return NodeProcess(name, params_file, logs / f"{name}.log", env)


def script(
    name: str, path: Path, args: Sequence[str], logs: Path, env: Mapping[str, str]
) -> Process:
    """A bench script of this directory run as a child process (``name`` names its log)."""
    return Process(name, [sys.executable, str(path), *args], logs / f"{name}.log", env)


def peak_rss_kib(pid: int) -> int | None:
    """Peak resident set size (``VmHWM``) of a running process [KiB]; None if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def cpu_seconds(pid: int) -> float:
    """User plus system CPU time of a running process [s] (from ``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@contextlib.contextmanager
def work_dir(path: Path | None, name: str) -> Iterator[Path]:
    """``path/name`` (created, kept) or, if ``path`` is None, a temporary directory."""
    if path is not None:
        target = path / name
        target.mkdir(parents=True, exist_ok=True)
        yield target
        return
    with tempfile.TemporaryDirectory(prefix=f"hilc_bench_{name}_") as tmp:
        yield Path(tmp)


def write_params(data: Mapping[str, Any], path: Path) -> Path:
    """Write a parameter mapping as a ROS 2 parameter file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(dict(data), sort_keys=False))
    return path


def set_params(data: dict[str, Any], section: str, **values: Any) -> None:
    """Set ``ros__parameters`` of ``section`` in a parameter mapping (created if missing)."""
    target = data.setdefault(section, {})
    if target.get("ros__parameters") is None:
        target["ros__parameters"] = {}
    target["ros__parameters"].update(values)


# ---------------------------------------------------------------------------- the driver
class Driver:
    """This script's rclpy node: publishes arrays, calls the services, reads diagnostics.

    It runs in a private context without signal handlers (Ctrl-C raises
    KeyboardInterrupt here, and the ``finally`` blocks stop the children).

    Parameters
    ----------
    name
        Node name.
    processes
        Child processes that must stay alive while waiting (a death raises at once).
    """

    def __init__(self, name: str, processes: Sequence[NodeProcess]) -> None:
        configure_ros_network()  # before the rmw context starts
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from hilc_ros.protocol import names
        from hilc_ros.protocol.qos import topic_profile
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64MultiArray, UInt32
        from std_srvs.srv import Trigger

        self.processes = list(processes)
        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._trigger = Trigger
        self._next_trial = self.node.create_publisher(
            Float64MultiArray, names.NEXT_TRIAL, topic_profile(names.NEXT_TRIAL)
        )
        #: (wall time [s], sample count) of every /joint_sim/trial_done received.
        self.done: list[tuple[float, int]] = []
        #: The last /diagnostics key-values per reporter (``joint_sim``, ``controller``).
        self.status: dict[str, dict[str, str]] = {}
        #: The trials the controller said it holds the arrays of.
        self.armed: list[int] = []
        events = topic_profile(names.TRIAL_DONE)
        self.node.create_subscription(UInt32, names.TRIAL_DONE, self._on_done, events)
        self.node.create_subscription(
            UInt32,
            names.ARMED_TRIAL,
            lambda msg: self.armed.append(int(msg.data)),
            topic_profile(names.ARMED_TRIAL),
        )
        self.node.create_subscription(
            DiagnosticArray, names.DIAGNOSTICS, self._on_diagnostics, events
        )
        self.clients = {
            "reset": self.node.create_client(Trigger, names.RESET),
            "start": self.node.create_client(Trigger, names.START_TRIAL),
        }

    def _on_done(self, msg: Any) -> None:
        self.done.append((time.perf_counter(), int(msg.data)))

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            reporter = status.name.split(":")[0].rsplit("/", 1)[-1]
            self.status[reporter] = {kv.key: kv.value for kv in status.values}

    def spin_until(self, done: Callable[[], bool], doing: str, timeout_s: float) -> None:
        """Spin until ``done()``; RuntimeError on a timeout or a child's death."""
        deadline = time.monotonic() + timeout_s
        while not done():
            for p in self.processes:
                code = p.poll()
                if code is not None:
                    raise RuntimeError(f"while {doing}: {p.describe_exit(code)}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"timed out after {timeout_s:g} s while {doing}")
            self.executor.spin_once(timeout_sec=_SPIN_S)

    def connected(self, endpoints: Sequence[tuple[str, str, str]]) -> bool:
        """Whether every (``publisher``/``subscription``, topic, node) is in the graph."""
        for kind, topic, owner in endpoints:
            infos = (
                self.node.get_publishers_info_by_topic(topic)
                if kind == "publisher"
                else self.node.get_subscriptions_info_by_topic(topic)
            )
            if owner not in {info.node_name for info in infos}:
                return False
        return True

    def wait_for_services(self) -> None:
        """Wait until joint_sim's reset and start_trial services are available."""
        self.spin_until(
            lambda: all(c.service_is_ready() for c in self.clients.values()),
            "waiting for the joint_sim services",
            READY_TIMEOUT_S,
        )

    def publish_arrays(self, ff: Feedforward) -> None:
        """Publish a trial's arrays on /hilc/next_trial (latched)."""
        from hilc_ros.protocol import pack_feedforward

        self._next_trial.publish(pack_feedforward(ff))

    def wait_controller_holds(self, trial_id: int) -> None:
        """Wait until the controller says it holds the arrays of ``trial_id``."""
        self.spin_until(
            lambda: trial_id in self.armed,
            f"waiting for the controller to hold the arrays of trial {trial_id}",
            READY_TIMEOUT_S,
        )

    def call_async(self, which: str) -> Any:
        """Call ``reset`` or ``start`` (std_srvs/Trigger) without waiting; the future."""
        return self.clients[which].call_async(self._trigger.Request())

    def call(self, which: str) -> tuple[float, str]:
        """Call ``reset`` or ``start`` until it accepts; when the accepted call was sent.

        A refusal is retried every :data:`RETRY_S` until :data:`READY_TIMEOUT_S`: joint_sim
        refuses a lockstep start until it has matched a controller on both topics (a
        sample 0 sent earlier would be lost), and a refused call has no effect.

        Returns
        -------
        tuple[float, str]
            ``time.perf_counter()`` just before the accepted call, and its message.
        """
        deadline = time.monotonic() + READY_TIMEOUT_S
        while True:
            sent = time.perf_counter()
            future = self.call_async(which)
            self.spin_until(future.done, f"calling {which}", READY_TIMEOUT_S)
            response = future.result()
            if response is not None and response.success:
                return sent, str(response.message)
            why = "no answer" if response is None else response.message
            if time.monotonic() > deadline:
                raise RuntimeError(f"{which} refused for {READY_TIMEOUT_S:g} s; last: {why}")
            end = time.monotonic() + RETRY_S
            self.spin_until(lambda end=end: time.monotonic() >= end, f"retrying {which}", 1.0)

    def close(self) -> None:
        """Destroy the node and shut the private context down (idempotent)."""
        if self.context.ok():
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
            self._rclpy.try_shutdown(context=self.context)


# ---------------------------------------------------------------------------- the baseline
def _qos() -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=100,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def _minimal_node(name: str) -> tuple[Any, Any, Any]:
    """rclpy, a node of the name in a fresh context, and its EventsExecutor."""
    configure_ros_network()
    import rclpy
    from rclpy.experimental.events_executor import EventsExecutor
    from rclpy.parameter import Parameter

    rclpy.init()
    # Without the type-description service, as the joint_sim node: one entity less per
    # executor iteration.
    node = rclpy.create_node(
        name, parameter_overrides=[Parameter("start_type_description_service", value=False)]
    )
    executor = EventsExecutor()
    executor.add_node(node)
    return rclpy, node, executor


def echo_role() -> int:
    """The baseline's answering process: every JointState is answered at once."""
    rclpy, node, executor = _minimal_node("bench_echo")
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    answer = Float64MultiArray()
    dim = MultiArrayDimension(label="sample=0", size=1, stride=1)
    answer.layout.dim = [dim]
    answer.data = [0.0]
    pub = node.create_publisher(Float64MultiArray, PONG_TOPIC, _qos())

    def on_ping(msg: Any) -> None:
        dim.label = f"sample={msg.header.stamp.nanosec}"
        pub.publish(answer)

    node.create_subscription(JointState, PING_TOPIC, on_ping, _qos())
    from rclpy.executors import ExternalShutdownException

    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # SIGINT from the benchmark: a normal stop
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def ping_role(rounds: int, warmup: int) -> int:
    """The baseline's driving process: ``warmup`` + ``rounds`` round trips, then JSON.

    A round trip is answered by sequence number (in the stamp); if no answer comes within
    :data:`RESEND_S` the message is sent again (a subscription can match one side before
    the other), which is counted as a stall.
    """
    rclpy, node, executor = _minimal_node("bench_ping")
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    msg = JointState(name=["joint1"], position=[0.0])
    pub = node.create_publisher(JointState, PING_TOPIC, _qos())
    state = {"seq": 0, "sent": time.perf_counter(), "start": 0.0, "stalls": 0}
    total = warmup + rounds

    def send() -> None:
        msg.header.stamp.nanosec = state["seq"]
        state["sent"] = time.perf_counter()
        pub.publish(msg)

    def on_pong(answer: Any) -> None:
        if answer.layout.dim[0].label != f"sample={state['seq']}":
            return  # the answer to a resent message
        state["seq"] += 1
        if state["seq"] == warmup:
            state["start"] = time.perf_counter()
        if state["seq"] < total:
            send()

    sub = node.create_subscription(Float64MultiArray, PONG_TOPIC, on_pong, _qos())
    result: dict[str, Any] = {}
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while pub.get_subscription_count() == 0 or sub.get_publisher_count() == 0:
            if time.monotonic() > deadline:
                raise RuntimeError("the echo process was not discovered")
            executor.spin_once(timeout_sec=0.05)
        send()
        deadline = time.monotonic() + TRIAL_TIMEOUT_S
        while state["seq"] < total:
            executor.spin_once(timeout_sec=RESEND_S)
            if time.perf_counter() - state["sent"] > RESEND_S and state["seq"] < total:
                state["stalls"] += 1 if state["seq"] >= warmup else 0
                send()
            if time.monotonic() > deadline:
                raise RuntimeError(f"only {state['seq']} of {total} round trips")
        wall = time.perf_counter() - state["start"]
        result = {"round_trips": rounds, "wall_s": wall, "rate_hz": rounds / wall}
        result["stalls"] = state["stalls"]
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps(result), flush=True)
    return 0


def probe_role(wait_s: float) -> int:
    """Print (JSON) the names of the nodes seen in this domain within ``wait_s`` seconds."""
    rclpy, probe, executor = _minimal_node("bench_domain_probe")
    seen: set[str] = set()
    try:
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
            seen.update(n for n in probe.get_node_names() if n != "bench_domain_probe")
    finally:
        executor.shutdown(timeout_sec=1.0)
        probe.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps(sorted(seen)), flush=True)
    return 0


def foreign_nodes(domain_id: int, wait_s: float = 3.0) -> list[str]:
    """Nodes already running in ``domain_id`` (someone else's run: pick another domain).

    The benchmark's nodes use the graph's fixed topic names, so another run in the same
    domain would cross-talk with them.
    """
    env = configure_ros_network(domain_id=domain_id, env=os.environ.copy())
    out = subprocess.run(
        [sys.executable, __file__, "--role", "probe", "--wait", str(wait_s)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env=dict(env),
        timeout=wait_s + READY_TIMEOUT_S,
        check=True,
    )
    names: list[str] = json.loads(out.stdout.decode().strip().splitlines()[-1])
    return names


#: Resend period of the baseline's ping when an answer is missing [s].
RESEND_S = 0.5


def baseline_run(env: Mapping[str, str], log: Path) -> dict[str, Any]:
    """One baseline measurement: a ping process against the running echo process."""
    with log.open("ab") as err:
        out = subprocess.run(
            [sys.executable, __file__, "--role", "ping", "--rounds", str(ROUND_TRIPS)],
            stdout=subprocess.PIPE,
            stderr=err,
            env=dict(env),
            timeout=READY_TIMEOUT_S + TRIAL_TIMEOUT_S,
            check=True,
        )
    result: dict[str, Any] = json.loads(out.stdout.decode().strip().splitlines()[-1])
    return result


# ---------------------------------------------------------------------------- the run
#: What must be connected before a trial (as hilc_ros.orchestrate.ENDPOINTS, without the
#: recorder): a sample published before the controller's subscription matched is lost.
ENDPOINTS = (
    ("publisher", "joint_sim/motor_encoder", "joint_sim"),
    ("subscription", "joint_sim/motor_encoder", "controller"),
    ("publisher", "controller/torque_command", "controller"),
    ("subscription", "controller/torque_command", "joint_sim"),
)


def _uncap_lockstep(data: dict[str, Any]) -> float | None:
    """Lift joint_sim's ``lockstep_max_speed`` cap (if it has one); the configured value.

    The cap exists for a recorder outside the handshake (KEEP_LAST 100); there is none
    here, and this benchmark measures how fast the two nodes can go. None: the simulator
    has no such parameter.
    """
    if "lockstep_max_speed" not in {f.name for f in dataclasses.fields(SimParams)}:
        return None
    section = data["joint_sim"]["ros__parameters"]
    configured = float(section.get("lockstep_max_speed", 0.0))
    section["lockstep_max_speed"] = 0.0
    return configured


def _sim_node_alone(repeats: int) -> dict[str, Any]:
    """bench_joint_sim's node lockstep figure (the sim node and an in-process client).

    An auxiliary figure: if it fails, the error is recorded in its place and the
    section's own figures stand.
    """
    import bench_joint_sim  # here: at import it sets up the network, as this script does

    try:
        result: dict[str, Any] = bench_joint_sim.bench_node(repeats, "events")
    except Exception as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    return result


def run(
    quick: bool = False, say: Callable[[str], None] = print, workdir: Path | None = None
) -> dict[str, Any]:
    """Lockstep trials through the nodes, alternating with baseline runs.

    Parameters
    ----------
    quick
        Fewer repeats.
    say
        Progress messages.
    workdir
        Where the parameter file and the logs go (kept); a temporary directory if None.

    Returns
    -------
    dict
        See the ``ros_lockstep`` section of ``bench/run_all.py``'s schema.
    """
    repeats = 3 if quick else 7
    data = config_data()
    sc = scenario(data)
    n = sc.common.n_samples
    duration = n * sc.common.dt
    with work_dir(workdir, "ros") as work:
        logs = work / "logs"
        set_params(data, "joint_sim", mode="lockstep")
        set_params(data, "controller", mode="lockstep")
        configured_cap = _uncap_lockstep(data)
        params = write_params(data, work / "params.yaml")
        env = ros_env(logs)
        sim, ctl = node("joint_sim", params, logs, env), node("controller", params, logs, env)
        echo = script("echo", Path(__file__), ["--role", "echo"], logs, env)
        children: list[NodeProcess] = [sim, ctl, echo]
        driver: Driver | None = None
        trials: list[dict[str, Any]] = []
        baseline: list[dict[str, Any]] = []
        try:
            for p in children:
                p.start()
            driver = Driver(f"bench_ros_{os.getpid()}", children)
            driver.wait_for_services()
            driver.spin_until(
                lambda: driver.connected(ENDPOINTS), "waiting for the topics", READY_TIMEOUT_S
            )
            for i in range(repeats + 1):  # trial 0 warms up (imports, first allocations)
                trial = _lockstep_trial(
                    driver, sc.feedforward, i, n, sim, ctl, retries=2 * (i == 0)
                )
                if i > 0:
                    trials.append(trial)
                    baseline.append(baseline_run(env, logs / "ping.log"))
                    say(
                        f"    trial {i}: {trial['wall_s']:.3f} s "
                        f"({duration / trial['wall_s']:.2f}x real time); raw round trips "
                        f"{baseline[-1]['rate_hz']:.0f}/s"
                    )
        finally:
            if driver is not None:
                driver.close()
            stopped = stop_processes(children)
        sim_alone = _sim_node_alone(2 if quick else 3)
    walls = [t["wall_s"] for t in trials]
    rates = [b["rate_hz"] for b in baseline]
    lockstep_rate = n / statistics.median(walls)
    return {
        "samples_per_trial": n,
        "trial_s": duration,
        "trials": trials,
        "wall_s": summary(walls),
        "rtf": duration / statistics.median(walls),
        "samples_per_s": lockstep_rate,
        "raw_round_trip": {"runs": baseline, "rate_hz": summary(rates)},
        "fraction_of_raw_rate": lockstep_rate / statistics.median(rates),
        "sim_node_alone": sim_alone,
        "lockstep_max_speed": {"configured": configured_cap, "used": 0.0},
        "exit_codes": {name: code for name, (code, _how) in stopped.items()},
        "goals": {
            "rtf_min": 2.5,
            "fraction_of_raw_rate_min": 0.70,
            "met": duration / statistics.median(walls) >= 2.5
            and lockstep_rate / statistics.median(rates) >= 0.70,
        },
    }


class TrialAbortedError(RuntimeError):
    """joint_sim ended a trial early (no torque answered a sample within its timeout)."""


def _lockstep_trial(
    driver: Driver,
    ff: Feedforward,
    trial_id: int,
    n: int,
    sim: NodeProcess,
    ctl: NodeProcess,
    retries: int = 0,
) -> dict[str, Any]:
    """One timed trial: arrays, reset, start, trial_done; the nodes' counters after it.

    ``retries`` is for the first trial: the graph view can list a subscription before the
    publisher's side has matched it, and a first sample lost that way aborts the trial
    after joint_sim's lockstep timeout; a repeat then finds the endpoints matched.
    """
    for attempt in range(retries + 1):
        try:
            return _one_trial(driver, ff, trial_id, n, sim, ctl)
        except TrialAbortedError:
            if attempt == retries:
                raise
    raise AssertionError("unreachable")


def _one_trial(
    driver: Driver, ff: Feedforward, trial_id: int, n: int, sim: NodeProcess, ctl: NodeProcess
) -> dict[str, Any]:
    driver.publish_arrays(Feedforward(trial_id, ff.motor_reference, ff.torque))
    driver.wait_controller_holds(trial_id)
    driver.call("reset")
    before = len(driver.done)
    pids = [p.pid for p in (sim, ctl) if p.pid is not None]
    cpu0 = [cpu_seconds(pid) for pid in pids]
    t0, _ = driver.call("start")
    driver.spin_until(
        lambda: len(driver.done) > before, f"waiting for trial {trial_id}", TRIAL_TIMEOUT_S
    )
    t_done, count = driver.done[-1]
    cpu1 = [cpu_seconds(pid) for pid in pids]
    if count != n:
        raise TrialAbortedError(f"trial {trial_id} ended after {count} of {n} samples")
    # joint_sim publishes its counters right after trial_done.
    driver.spin_until(
        lambda: driver.status.get("joint_sim", {}).get("samples") == str(n),
        "waiting for joint_sim's diagnostics",
        READY_TIMEOUT_S,
    )
    counters = driver.status["joint_sim"]
    return {
        "trial_id": trial_id,
        "wall_s": t_done - t0,
        "cpu_us_per_sample": {
            "joint_sim": 1e6 * (cpu1[0] - cpu0[0]) / n,
            "controller": 1e6 * (cpu1[1] - cpu0[1]) / n,
        },
        "joint_sim_counters": {
            k: counters[k]
            for k in ("commands", "invalid_commands", "ignored_commands", "missing_commands")
            if k in counters
        },
    }


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: the benchmark, or one of the baseline's processes (``--role``)."""
    parser = bench_parser(__doc__, Path("bench/ros.json"))
    parser.add_argument("--role", choices=("bench", "echo", "ping", "probe"), default="bench")
    parser.add_argument("--wait", type=float, default=3.0, help="probe: seconds to listen")
    parser.add_argument("--rounds", type=int, default=ROUND_TRIPS)
    args = parser.parse_args(argv)
    if args.role == "echo":
        return echo_role()
    if args.role == "ping":
        return ping_role(args.rounds, WARMUP_ROUND_TRIPS)
    if args.role == "probe":
        return probe_role(args.wait)
    results = run_alone(run, args.quick, args.out, args.keep_dir)
    print(
        f"lockstep {results['rtf']:.2f}x real time, {results['samples_per_s']:.0f} samples/s = "
        f"{100 * results['fraction_of_raw_rate']:.0f} % of the raw round-trip rate "
        f"({results['raw_round_trip']['rate_hz']['median']:.0f}/s)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
