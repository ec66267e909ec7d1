"""The driver of the trial protocol (docs/PROTOCOL.md): an rclpy node of the orchestrator.

For each trial i:

1. wait until every node is *active* (its lifecycle state, ``<node>/get_state``), the
   learner has published ``learner/next_trial`` for trial i and the controller holds
   those arrays (``controller/armed_trial``);
2. ``joint_sim/reset``, ``recorder/start``, the permit of trial i
   (``orchestrator/trial_permit``, latched), ``joint_sim/start_trial`` (a refusal of what a
   node cannot do *yet* is retried until the timeout);
3. wait for ``recorder/trial_recorded`` (the bag of trial i), then for the learner's
   ``learner/next_trial`` of trial i + 1.

Every wait checks that the node processes are alive (a node that died is reported at
once, by name, with the end of its log) and has a timeout. Nodes the orchestrator did not
start (``attached``: running on another host, :mod:`.hosts`) are driven the same way;
one that leaves the graph after it was seen is reported at once too.

Strangers (docs/SECURITY.md): each orchestrator draws a run token and gives it to its nodes
(``-p run_token:=...``); it takes only its own learner's arrays (signed with the token,
of the run's size) and only bag paths under its run directory; a stranger's message is
counted in :attr:`Orchestrator.strangers` and otherwise ignored.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hilc_ros.protocol import MessageError, configure_ros_network, labels, names, window
from hilc_ros.protocol.messages import unpack_feedforward
from hilc_ros.protocol.qos import reader_profile, topic_profile

from .processes import NodeProcess, RunError, stop_processes

#: Default longest wait for one step (a node's service, a trial's bag, an update) [s].
DEFAULT_TIMEOUT_S = 120.0
_SPIN_PERIOD_S = 0.02
#: Pause between the calls of a refused service [s].
RETRY_PERIOD_S = 0.05
#: Wait after the nodes first became active, before the first trial [s]. The graph shows
#: an endpoint before every other participant has matched it; a lockstep sample 0 sent
#: before a reader was matched is lost to it (joint_sim and the recorder also refuse to
#: start until their own endpoints are matched; this covers the writers they cannot see).
SETTLE_S = 1.0
#: What the recorder logs when a bag cannot be written (hilc_ros.recorder.node).
RECORDER_FAILED = "cannot record trial"
#: A query without an answer after this long is asked again [s].
QUERY_RETRY_S = 5.0
#: Refusals that waiting cannot cure: the call fails at once.
NOT_RETRIED = ("the disk is full",)
#: The lifecycle state a node must reach before a trial (lifecycle_msgs/State).
ACTIVE = "active"
#: Period of the graph look-up that notices an attached node leaving [s]: a look-up
#: walks every participant's endpoints, too much for every spin.
GRAPH_CHECK_PERIOD_S = 1.0


@dataclass(frozen=True)
class _RosHandles:
    """The rclpy objects of the orchestrator's own node (private context)."""

    rclpy: Any
    context: Any
    node: Any
    executor: Any
    clients: dict[str, Any]
    states: dict[str, Any]
    trigger: Any
    get_state: Any
    next_trial_type: Any
    permit: Any
    string_type: Any
    stop: Any


class Orchestrator:
    """The node processes and the rclpy node that drives them (a context manager).

    :func:`hilc_experiment.orchestrate.run_trials` is the usual way to use it; tests and
    tools that need to act between trials (restart a node, inspect the state) get it in
    ``after_trial``.

    Parameters
    ----------
    run_dir
        The run directory (must exist, with ``params.yaml`` in it).
    timeout_s
        Longest wait for any one step [s].
    nodes
        The nodes of the graph.
    n_samples
        Samples of a trial; if given, a trial the simulator ends early is an error at once.
    namespace
        The graph's namespace (``/`` or e.g. ``/rig1``): the nodes are started in it and the
        driver talks to them there.
    attached
        The nodes of ``nodes`` that are not started here: they already run (on another
        host, or started by hand) in ``namespace`` with the run's parameter file.
    token
        The run's token (``run_token``; default: a new one). Attached nodes were started
        with it in the run's parameter file (:func:`hilc_experiment.orchestrate.write_params`).
    robot
        With a drive (no ``joint_sim`` among ``nodes``): the emulated robot's process, started
        first and stopped last (None: a real robot's drive, already running).
    """

    def __init__(
        self,
        run_dir: Path,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        nodes: Sequence[str] = names.NODES,
        n_samples: int | None = None,
        namespace: str = "/",
        attached: Sequence[str] = (),
        token: str | None = None,
        robot: NodeProcess | None = None,
    ) -> None:
        unknown = sorted(set(attached) - set(nodes))
        if unknown:
            raise RunError(
                f"attached nodes: expected some of {', '.join(nodes)}, got {', '.join(unknown)}"
            )
        self.run_dir = run_dir
        self.params_file = run_dir / "params.yaml"
        self.logs = run_dir / "logs"
        self.timeout_s = timeout_s
        self.namespace = namespace
        env = configure_ros_network(env=dict(os.environ))
        # Logs must be complete when a node is killed, and rcl's own log files belong to
        # the run, not to ~/.ros.
        env["PYTHONUNBUFFERED"] = "1"
        env["ROS_LOG_DIR"] = str(self.logs / "ros")
        self.env = env
        #: The run's token: every node of this orchestrator gets it, and acts only on what
        #: carries it.
        self.token = labels.RunToken.new() if token is None else labels.RunToken(token)
        self._ros_args = [] if namespace in ("", "/") else ["-r", f"__ns:={namespace}"]
        self._ros_args += ["-p", f"run_token:={self.token.token}"]
        #: Every node of the graph, started here or attached.
        self.nodes = tuple(nodes)
        #: The nodes this orchestrator did not start.
        self.attached = tuple(n for n in nodes if n in attached)
        self.processes = {
            name: NodeProcess(
                name, self.params_file, self.logs / f"{name}.log", env, self._ros_args
            )
            for name in nodes
            if name not in attached
        }
        #: A drive's trials: the controller makes them (no joint_sim in the graph).
        self.drive = names.JOINT_SIM not in self.nodes
        self.robot = robot
        #: The controller's window events of this run, in order.
        self.windows: list[window.WindowEvent] = []
        #: The controller's verdict on the drive: (ok, line), or None before it.
        self.drive_status: tuple[bool, str] | None = None
        #: Attached nodes seen in the graph; the time of the last look-up [monotonic s].
        self._seen: set[str] = set()
        self._graph_checked = 0.0
        #: Processes replaced by :meth:`restart`, with the exit code they were stopped with.
        self.replaced: list[tuple[NodeProcess, int]] = []
        self.next_trial_id: int | None = None
        self.recorded: list[str] = []
        #: The trial whose arrays the controller holds for its next trial start.
        self.armed_trial: int | None = None
        self.n_samples = n_samples
        #: The sample counts of every joint_sim/trial_done received.
        self.trial_done: list[int] = []
        #: What strangers sent that this orchestrator refused: one line each.
        self.strangers: list[str] = []
        self._settled = False
        #: When the last trial was started (the nodes ready, before the reset) [monotonic s].
        self.trial_started = time.monotonic()
        self._handles: _RosHandles | None = None

    # -- life cycle
    def __enter__(self) -> Orchestrator:
        try:
            self._open_ros()
            if self.robot is not None:
                self.robot.start()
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
        from lifecycle_msgs.srv import GetState
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64MultiArray, String, UInt32
        from std_srvs.srv import Trigger

        context = Context()
        # No rclpy signal handlers: Ctrl-C must raise KeyboardInterrupt here, so that the
        # nodes are stopped in order (and an embedding process keeps its own handlers).
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(
            f"run_trials_{os.getpid()}",
            context=context,
            namespace=self.namespace if self.namespace not in ("", "/") else None,
        )
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        node.create_subscription(
            Float64MultiArray, names.NEXT_TRIAL, self._on_next, reader_profile(names.NEXT_TRIAL)
        )
        # VOLATILE readers match latched writers too; this node exists before the first
        # bag, so it misses none.
        events = topic_profile(names.TRIAL_DONE)
        node.create_subscription(String, names.TRIAL_RECORDED, self._on_recorded, events)
        node.create_subscription(
            UInt32, names.ARMED_TRIAL, self._on_armed, reader_profile(names.ARMED_TRIAL)
        )
        node.create_subscription(UInt32, names.TRIAL_DONE, self._on_trial_done, events)
        node.create_subscription(String, names.TRIAL_WINDOW, self._on_window, events)
        node.create_subscription(
            String, names.DRIVE_STATUS, self._on_drive_status, reader_profile(names.DRIVE_STATUS)
        )
        stop = node.create_publisher(String, names.STOP, topic_profile(names.STOP))
        clients = {
            s: node.create_client(Trigger, s)
            for s in (names.RESET, names.START_TRIAL, names.RECORD_START)
        }
        states = {n: node.create_client(GetState, f"{n}/get_state") for n in self.nodes}
        permit = node.create_publisher(
            String, names.TRIAL_PERMIT, topic_profile(names.TRIAL_PERMIT)
        )
        self._handles = _RosHandles(
            rclpy,
            context,
            node,
            executor,
            clients,
            states,
            Trigger,
            GetState,
            Float64MultiArray,
            permit,
            String,
            stop,
        )

    def close(self) -> dict[str, tuple[int, str]]:
        """Stop the nodes and the rclpy node (idempotent); name -> (code, how).

        The emulated robot stops last: the controller's last command (zero) reaches it."""
        result = stop_processes(list(self.processes.values()))
        if self.robot is not None:
            result.update(stop_processes([self.robot]))
        if self._handles is not None:
            ros, self._handles = self._handles, None
            ros.executor.shutdown(timeout_sec=1.0)
            ros.node.destroy_node()
            ros.rclpy.try_shutdown(context=ros.context)
        return result

    def process(self, name: str) -> NodeProcess:
        """The process of node ``name``, or the emulated robot's (KeyError: neither)."""
        if name in self.processes:
            return self.processes[name]
        if self.robot is not None and self.robot.name == name:
            return self.robot
        raise KeyError(name)

    @property
    def ros(self) -> _RosHandles:
        """The rclpy objects of the driver node (RunError outside the ``with`` block)."""
        if self._handles is None:
            raise RunError("the orchestrator is not running (use it in a with block)")
        return self._handles

    # -- callbacks
    def next_trial_of(self, msg: Any) -> int | None:
        """The trial of a ``learner/next_trial`` message of this run's learner, or None.

        Its layout, sizes (the run's samples per trial), values and token are checked as
        the controller checks them: a stranger's or a malformed message is recorded in
        :attr:`strangers` and never taken for the learner's.
        """
        try:
            return unpack_feedforward(msg, None, self.n_samples, self.token).trial_id
        except MessageError as exc:
            self.strangers.append(f"{names.NEXT_TRIAL}: {exc}")
            return None

    def _on_next(self, msg: Any) -> None:
        trial = self.next_trial_of(msg)
        if trial is not None:
            self.next_trial_id = trial

    def _on_recorded(self, msg: Any) -> None:
        text = str(msg.data)
        try:
            inside = Path(text).resolve().is_relative_to(self.run_dir.resolve())
        except (OSError, ValueError):
            inside = False
        if not inside:
            self.strangers.append(
                f"{names.TRIAL_RECORDED}: expected a bag under {self.run_dir}, got {text[:200]!r}"
            )
            return
        self.recorded.append(text)

    def _on_trial_done(self, msg: Any) -> None:
        self.trial_done.append(int(msg.data))

    def _on_armed(self, msg: Any) -> None:
        self.armed_trial = int(msg.data)

    def _on_window(self, msg: Any) -> None:
        try:
            self.windows.append(window.parse_window(str(msg.data), self.token))
        except MessageError as exc:
            self.strangers.append(f"{names.TRIAL_WINDOW}: {exc}")

    def _on_drive_status(self, msg: Any) -> None:
        try:
            self.drive_status = window.parse_drive_status(str(msg.data), self.token)
        except MessageError as exc:
            self.strangers.append(f"{names.DRIVE_STATUS}: {exc}")

    # -- waiting
    def check_nodes(self, doing: str) -> None:
        """Raise RunError if a node process has exited or an attached node left the graph."""
        for p in [*self.processes.values(), *([self.robot] if self.robot else [])]:
            code = p.poll()
            if code is not None:
                raise RunError(f"while {doing}: {p.describe_exit(code)}")
        now = time.monotonic()
        if not self.attached or now - self._graph_checked < GRAPH_CHECK_PERIOD_S:
            return
        self._graph_checked = now
        ns = self.namespace if self.namespace not in ("", "/") else "/"
        present = {n for n, space in self.ros.node.get_node_names_and_namespaces() if space == ns}
        gone = sorted(self._seen - present)
        if gone:
            raise RunError(
                f"while {doing}: {', '.join(gone)} (not started by this run) left the graph "
                f"in namespace {ns}: see the logs of the host that runs it"
            )
        self._seen |= present & set(self.attached)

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
        limit = self.timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + limit
        while not done():
            self.check_nodes(doing)
            if time.monotonic() > deadline:
                hint = ""
                if log in self.processes:
                    p = self.processes[log]
                    tail = p.log_tail().replace("\n", "\n    ")
                    hint = f"; see {p.log_path}:\n    {tail}"
                raise RunError(f"timed out after {limit:g} s while {doing}{hint}")
            executor.spin_once(timeout_sec=_SPIN_PERIOD_S)

    def spin_for(self, seconds: float, doing: str) -> None:
        """Spin (and watch the nodes) for ``seconds``."""
        end = time.monotonic() + seconds
        self.spin_until(lambda: time.monotonic() >= end, doing)

    def _result(self, client: Any, request: Any, doing: str, log: str) -> Any:
        self.spin_until(client.service_is_ready, f"waiting for {doing}", log=log)
        future = client.call_async(request)
        self.spin_until(future.done, doing, log=log)
        return future.result()

    def request(self, client: Any, request: Any, doing: str, log: str = "") -> Any:
        """Call a service once (waiting for it, watching the nodes); its response."""
        return self._result(client, request, doing, log)

    def call(self, service: str) -> str:
        """Call a std_srvs/Trigger service of the graph until it accepts; its message.

        A refusal is retried (every :data:`RETRY_PERIOD_S`) until the timeout: the nodes
        refuse what they cannot do *yet* (the recorder before the latched arrays reached
        it, the simulator while a trial is still closing), and a call has no effect when
        refused. RunError with the last refusal if it never accepts.
        """
        client = self.ros.clients[service]
        owner = service.split("/")[0]
        deadline = time.monotonic() + self.timeout_s
        while True:
            response = self._result(client, self.ros.trigger.Request(), f"calling {service}", owner)
            if response is not None and response.success:
                return str(response.message)
            why = "no response" if response is None else response.message
            if any(cause in why for cause in NOT_RETRIED):
                raise RunError(f"{service} refused: {why}")
            if time.monotonic() > deadline:
                raise RunError(f"{service} refused for {self.timeout_s:g} s; last: {why}")
            self.spin_for(RETRY_PERIOD_S, f"retrying {service} ({why})")

    def lifecycle_state(self, node: str) -> str:
        """The lifecycle state of ``node`` (``unconfigured``, ``inactive``, ``active``...).

        The query is asked again every :data:`QUERY_RETRY_S` without an answer: a
        response can be lost (seen at a loaded start: the node logs "failed to send
        response (timeout)" and the client waits forever), and asking twice is harmless.
        """
        client = self.ros.states[node]
        doing = f"{node}/get_state"
        self.spin_until(client.service_is_ready, f"waiting for {doing}", log=node)
        deadline = time.monotonic() + self.timeout_s
        while True:
            future = client.call_async(self.ros.get_state.Request())
            until = min(time.monotonic() + QUERY_RETRY_S, deadline)

            def answered_or_due(future: Any = future, until: float = until) -> bool:
                return bool(future.done()) or time.monotonic() > until

            self.spin_until(answered_or_due, doing, log=node)
            if future.done():
                return str(future.result().current_state.label)
            if time.monotonic() > deadline:
                raise RunError(f"timed out after {self.timeout_s:g} s while {doing}")

    def wait_active(self) -> None:
        """Wait until every node reports the lifecycle state ``active``."""
        for name in self.nodes:

            def active(name: str = name) -> bool:
                return self.lifecycle_state(name) == ACTIVE

            self.spin_until(active, f"waiting for {name} to be active", log=name)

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
        seen: list[int] = []

        def on_message(msg: Any) -> None:
            trial = self.next_trial_of(msg)
            if trial is not None:
                seen.append(trial)

        node = self.ros.node
        sub = node.create_subscription(
            self.ros.next_trial_type, names.NEXT_TRIAL, on_message, reader_profile(names.NEXT_TRIAL)
        )
        try:
            self.spin_until(lambda: trial_id in seen, doing, log="learner")
        finally:
            node.destroy_subscription(sub)

    def wait_until_ready(self, trial_id: int) -> None:
        """Wait until trial ``trial_id`` can start.

        Every node is active, the learner has published its arrays and the controller
        holds them (``controller/armed_trial``).
        """
        if not self._settled:
            self.wait_active()
        self.wait_for_next_trial(trial_id)
        if names.CONTROLLER in self.nodes:
            self.spin_until(
                lambda: self.armed_trial == trial_id,
                f"waiting for the controller to hold the arrays of trial {trial_id} "
                f"(it holds those of trial {self.armed_trial})",
                log="controller",
            )
        if not self._settled:
            self.spin_for(SETTLE_S, "letting the nodes' topics match")
            self._settled = True

    def run_trial(self, trial_id: int, await_next: bool = True) -> str:
        """Run trial ``trial_id`` (its arrays published) to the learner's next arrays.

        ``await_next=False`` without a learner process: return once the bag is recorded
        (a trial nothing learns from, such as an identification trial).

        Returns
        -------
        str
            The trial's bag.
        """
        self.wait_until_ready(trial_id)
        self.trial_started = time.monotonic()
        if self.drive:
            return self._run_drive_trial(trial_id, await_next)
        before = len(self.recorded)
        done_before = len(self.trial_done)
        learner = self.processes.get(names.LEARNER)
        offset = 0 if learner is None else learner.log_size()
        recorder = self.processes.get(names.RECORDER)
        recorder_offset = 0 if recorder is None else recorder.log_size()
        self.call(names.RESET)
        recording = self.call(names.RECORD_START)
        # The recorder names the trial it records (that of the arrays it holds): another
        # trial here would be a bag under the wrong id.
        if f"recording trial {trial_id} " not in f"{recording} ":
            raise RunError(
                f"{names.RECORD_START}: expected to record trial {trial_id}: {recording}"
            )
        # Permitted only now, with the plant at rest and the bag open: a start_trial that
        # came from elsewhere between here and the call below starts this same trial.
        self.permit(trial_id)
        self.call(names.START_TRIAL)

        def recorded() -> bool:
            ended = self.trial_done[done_before:]
            if self.n_samples is not None and ended and ended[0] < self.n_samples:
                sim = self.processes.get(names.JOINT_SIM)
                where = "its host's log (attached)"
                if sim is not None:
                    tail = sim.log_tail(4).replace("\n", "\n    ")
                    where = f"{sim.log_path}:\n    {tail}"
                raise RunError(
                    f"joint_sim ended trial {trial_id} after {ended[0]} of {self.n_samples} "
                    f"samples; see {where}"
                )
            return len(self.recorded) > before

        def recorded_or_failed() -> bool:
            if recorder is not None:
                # hilc_ros.recorder.node logs this when the bag cannot be written.
                line = recorder.find_in_log(RECORDER_FAILED, recorder_offset)
                if line is not None:
                    raise RunError(f"the recorder could not record trial {trial_id}: {line}")
            return recorded()

        self.spin_until(
            recorded_or_failed, f"waiting for the bag of trial {trial_id}", log="recorder"
        )
        bag = self.recorded[-1]
        self._await_update(trial_id, bag, await_next, offset)
        return bag

    def _await_update(self, trial_id: int, bag: str, await_next: bool, offset: int) -> None:
        """Wait for the learner's arrays of the trial after ``trial_id`` (learned from
        ``bag``; its log from byte ``offset`` on); without a learner process, only if
        ``await_next``."""
        learner = self.processes.get(names.LEARNER)
        if learner is None:
            if await_next:
                self.wait_for_next_trial(trial_id + 1)
            return
        # A bag the learner refuses never yields the next arrays: its log line (written by
        # hilc_ros.learner.node) ends the wait at once with the reason, not at the timeout.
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

    def wait_for_drive(self) -> str:
        """Wait for the controller's check of the drive; its line, or RunError with the
        line that says what is wrong (no trial starts, nothing is written)."""
        self.spin_until(
            lambda: self.drive_status is not None,
            "waiting for the controller's check of the drive (its stream, rate and command "
            "controller)",
            log="controller",
        )
        assert self.drive_status is not None
        ok, line = self.drive_status
        if not ok:
            raise RunError(f"the drive is not what the configuration says: {line}")
        return line

    def _run_drive_trial(self, trial_id: int, await_next: bool) -> str:
        """A trial on a robot's drive: the controller homes the joint and makes the trial.

        The drive is checked first (:meth:`wait_for_drive`); then the recorder is armed,
        the trial permitted, and the controller's window followed: a failed homing is an
        error with the controller's line; an aborted trial's bag is announced like any,
        and the learner, which learns nothing from it, answers with the next arrays.
        """
        self.wait_for_drive()
        before = len(self.recorded)
        seen = len(self.windows)
        learner = self.processes.get(names.LEARNER)
        offset = 0 if learner is None else learner.log_size()
        recording = self.call(names.RECORD_START)
        if f"recording trial {trial_id} " not in f"{recording} ":
            raise RunError(
                f"{names.RECORD_START}: expected to record trial {trial_id}: {recording}"
            )
        self.permit(trial_id)

        def recorded() -> bool:
            for event in self.windows[seen:]:
                if event.trial_id == trial_id and event.event == window.FAILED:
                    raise RunError(event.line())
            return len(self.recorded) > before

        self.spin_until(recorded, f"waiting for the bag of trial {trial_id}", log="controller")
        bag = self.recorded[-1]
        self._await_update(trial_id, bag, await_next, offset)
        return bag

    def homing_time(self, trial_id: int) -> float | None:
        """How long the homing before trial ``trial_id`` took [s] (its start event), or None
        (joint_sim's trials, or a trial that did not start)."""
        for event in reversed(self.windows):
            if event.trial_id == trial_id and event.event == window.START:
                return event.value("homing_s")
        return None

    def stop_trial(self) -> None:
        """Ask the controller to end the running trial at once and hold (signed)."""
        self.ros.stop.publish(self.ros.string_type(data=self.token.sign("stop")))

    def permit(self, trial_id: int) -> None:
        """Permit trial ``trial_id``: joint_sim (a drive: the controller) may start it, once
        (``orchestrator/trial_permit``, latched, signed with the run's token)."""
        text = self.token.sign(labels.label(labels.TRIAL, trial_id))
        self.ros.permit.publish(self.ros.string_type(data=text))

    def restart(self, name: str, sig: int = signal.SIGKILL) -> int:
        """Stop node ``name`` with ``sig`` and start it again; its old exit code.

        Only a node this orchestrator started can be restarted (RunError otherwise).

        After restarting the learner, waits until the new process has published the
        arrays of the awaited trial (it loaded the persisted state).
        """
        if name not in self.processes:
            raise RunError(f"cannot restart {name}: this run did not start it (attached)")
        old = self.processes[name]
        old.send(sig)
        code = old.wait(self.timeout_s)
        if code is None:
            code = old.kill()
        self.replaced.append((old, code))
        self._settled = False
        new = NodeProcess(name, self.params_file, old.log_path, self.env, self._ros_args)
        self.processes[name] = new
        new.start()
        if name == names.LEARNER and self.next_trial_id is not None:
            self.wait_for_next_trial(self.next_trial_id, fresh=True)
        return code


def write_summary(path: Path, data: Mapping[str, Any]) -> None:
    """Write a JSON summary atomically (a reader never sees half a file).

    Raises
    ------
    RunError
        If it cannot be written (a full disk): the old file stays, no temporary file is
        left.
    """
    import errno
    import json

    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with tmp.open("w") as f:
            f.write(json.dumps(data, indent=2) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        why = "the disk is full" if exc.errno == errno.ENOSPC else exc.strerror or str(exc)
        raise RunError(f"cannot write {path}: {why}") from None


__all__ = [
    "DEFAULT_TIMEOUT_S",
    "GRAPH_CHECK_PERIOD_S",
    "RETRY_PERIOD_S",
    "SETTLE_S",
    "Orchestrator",
    "write_summary",
]
