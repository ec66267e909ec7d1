# rclpy ships py.typed but leaves much of its API unannotated.
# mypy: disable-error-code="no-untyped-call"
"""The controller's link to a robot's drive: the node side of :mod:`.sequencer`.

With ``interface: drive`` the controller speaks the drive's language (docs/ROBOT.md):

* it takes ``sensor_msgs/JointState`` from ``drive.state_topic`` (and ``drive.load_topic``)
  in its real-time loop, without an executor, stepping on every sample the drive sends
  (the loop blocks in ``rcl_wait`` on the subscription: no clock of its own);
* it numbers the samples itself from their stamps (:class:`hilc_core.drive.SampleGrid`),
  maps the readings (:class:`hilc_core.drive.DriveMap`), and publishes one
  ``std_msgs/Float64MultiArray`` per sample on ``drive.command_topic``, in the effort
  controller's joint order and units. The layout's label, which a forward controller
  ignores, says what the command answers (``sample=<k> trial=<id> stamp=<ns>`` within a
  trial, ``joint`` outside one), signed as every command of a run;
* it makes the trials: the orchestrator's permit (``orchestrator/trial_permit``) asks for
  trial N; the :class:`~.sequencer.DriveSequencer` homes the joint, plays the trial,
  holds; each event goes out on ``controller/trial_window``;
* it checks the drive before any trial and says so on ``controller/drive_status``
  (latched): every mapped name in the stream, the stream's rate (from its stamps, gaps left out)
  equal to 1/dt, and the command controller's ``joints`` parameter (read through its
  parameter service) equal to ``drive.command_joints``. A trial is refused until it is ok;
* the watchdog: no drive sample for ``watchdog_timeout`` commands ``watchdog_torque``
  once (counted, logged once) and aborts a running trial; ``controller/stop`` (signed)
  aborts one at once; both hold afterwards.
"""

from __future__ import annotations

import contextlib
import gc
import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from hilc_core.drive import DriveMap, MappingError, SampleGrid, stream_rate
from hilc_core.trajectory import trial_reference
from rcl_interfaces.srv import GetParameters
from rclpy.duration import Duration
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from ..framework.realtime import RealtimeLoop, SampleWaiter, gc_paused, hot_path_node
from ..protocol import cdr, labels, names, window
from ..protocol.qos import drive_profile, reader_profile, topic_profile
from .sequencer import DriveSequencer, Phase

if TYPE_CHECKING:
    from .node import ControllerNode

#: Stamps over which the drive's rate is measured before the first trial.
RATE_SAMPLES = 200
#: How often the drive's status is checked until it is known [s].
CHECK_PERIOD_S = 0.25
#: How long the command controller's parameter service and the command topic's subscriber
#: may take to appear before the status is an error [s].
COMMAND_CHECK_TIMEOUT_S = 10.0
#: The loop's longest wait without a sample while nothing is engaged [s].
IDLE_POLL_S = 0.01
#: The executor is served every this many samples (arrays, permits, the status check).
SERVE_EVERY = 250
#: Tick times kept (the last minute at 1 kHz).
TICK_RING = 60_000
#: Samples stepped after a stall at most (the newest ones; older ones only counted).
CATCH_UP = 50


class DriveLink:
    """The controller node's drive mode (see the module docstring).

    Parameters
    ----------
    node
        The controller node (its configuration, token, counters, arrays and logger).
    """

    def __init__(self, node: ControllerNode) -> None:
        self.node = node
        c = node.common
        self.drive = c.drive
        self.n_joints = c.n_joints
        self.period_ns = node.period_ns
        self.token = node.token
        self.log = node.log
        self.grid = SampleGrid(self.period_ns)
        self.sequencer = DriveSequencer(c, node.params, node.controller, trial_reference(c))
        self.map: DriveMap | None = None
        self._names: bytes | None = None
        self._load_names: bytes | None = None
        self._state_names: list[str] = []
        self._load_names_list: list[str] = []
        self._map_error: str | None = None
        self._qm = np.zeros(self.n_joints)
        self._ql = np.zeros(self.n_joints)
        self._out = np.zeros(self.n_joints)
        self._last_command = np.zeros(self.n_joints)
        self._zero = np.zeros(self.n_joints)
        self._stamps = np.zeros(RATE_SAMPLES, dtype=np.int64)
        self._n_stamps = 0
        self.rate_hz = math.nan
        self._command_check: str | None = None  # None: pending; "" ok; else the error
        self._command_asked = False
        self._command_future: Any = None
        self._check_started = time.monotonic()
        self.status: tuple[bool, str] | None = None
        self._permitted: set[int] = set()
        self.last_sample = time.monotonic()
        self._silent = False
        self._lines: list[tuple[bool, str]] = []
        self.invalid = 0
        self.separate_load = self.drive.load_stream != self.drive.state_topic

        node_ = node
        self._hot = hot_path_node(node_)
        qos = drive_profile(self.drive.reliable, c.n_samples)
        sub = self._hot.create_subscription(
            JointState, self.drive.state_topic, lambda _m: None, qos, raw=True
        )
        self.waiter = SampleWaiter(sub, node_.context)
        self._load_sub = (
            self._hot.create_subscription(
                JointState, self.drive.load_stream, lambda _m: None, qos, raw=True
            )
            if self.separate_load
            else None
        )
        self._stop_sub = self._hot.create_subscription(
            String,
            node_.resolve_topic_name(names.STOP),
            lambda _m: None,
            topic_profile(names.STOP),
            raw=True,
        )
        self.command_pub = node_.create_publisher(
            Float64MultiArray, self.drive.command_topic, drive_profile(True, c.n_samples)
        )
        self.window_pub = node_.create_publisher(
            String, names.TRIAL_WINDOW, topic_profile(names.TRIAL_WINDOW)
        )
        self.status_pub = node_.create_publisher(
            String, names.DRIVE_STATUS, topic_profile(names.DRIVE_STATUS)
        )
        node_.create_subscription(
            String, names.TRIAL_PERMIT, self._on_permit, reader_profile(names.TRIAL_PERMIT)
        )
        self._params_client = (
            node_.create_client(
                GetParameters, f"/{self.drive.command_controller.strip('/')}/get_parameters"
            )
            if self.drive.command_controller
            else None
        )
        self._check_timer = node_.create_timer(CHECK_PERIOD_S, self._check)
        duration = node.params.realtime_duration
        size = math.ceil(duration / c.dt) + 16 if duration > 0 else TICK_RING
        self.loop = RealtimeLoop(node.params.realtime, self.period_ns, size, ring=True)
        self.log.info(
            f"drive: state {self.drive.state_topic}"
            + (f", load {self.drive.load_stream}" if self.separate_load else "")
            + f", commands {self.drive.command_topic} (joints {list(self.drive.command_joints)}, "
            f"command delay {self.drive.command_delay} sample(s))"
        )

    # ------------------------------------------------------------------ the check
    def _check(self) -> None:
        """The drive's status, until it is known: names, rate, command controller."""
        if self.status is not None:
            return
        problem = self._map_error or self._rate_problem() or self._command_problem()
        if problem:
            self._set_status(False, problem)
            return
        if self.map is None or math.isnan(self.rate_hz) or self._command_check is None:
            return  # not known yet
        checked = (
            f"controller {self.drive.command_controller} commands {list(self.drive.command_joints)}"
            if self.drive.command_controller
            else "command controller not checked (drive.command_controller '')"
        )
        self._set_status(
            True,
            f"{self.drive.state_topic} at {self.rate_hz:.1f} Hz with every mapped name; {checked}",
        )

    def _rate_problem(self) -> str | None:
        if self._n_stamps < RATE_SAMPLES or not math.isnan(self.rate_hz):
            return None
        self.rate_hz = stream_rate(self._stamps)
        expected = 1.0 / self.node.common.dt
        if not abs(self.rate_hz / expected - 1.0) <= self.drive.rate_tolerance:
            return (
                f"{self.drive.state_topic}: the drive publishes at {self.rate_hz:.1f} Hz "
                f"(from the stamps of {RATE_SAMPLES} samples, gaps left out), expected "
                f"{expected:g} Hz (dt = {self.node.common.dt:g} s, drive.rate_tolerance "
                f"{self.drive.rate_tolerance:g})"
            )
        return None

    def _command_problem(self) -> str | None:
        late = time.monotonic() - self._check_started > COMMAND_CHECK_TIMEOUT_S
        topic = self.drive.command_topic
        if self.command_pub.get_subscription_count() < 1:
            if late:
                return (
                    f"{topic}: no subscriber (expected the effort controller "
                    f"{self.drive.command_controller or '(unchecked)'} to take the commands)"
                )
            return None
        client = self._params_client
        if client is None:
            self._command_check = ""
            return None
        if self._command_future is None:
            if not client.service_is_ready():
                if late:
                    return (
                        f"no parameter service {client.srv_name}: is the effort controller "
                        f"{self.drive.command_controller} loaded? (drive.command_controller '' "
                        "skips the check)"
                    )
                return None
            self._command_future = client.call_async(GetParameters.Request(names=["joints"]))
            return None
        if not self._command_future.done():
            return None
        values = self._command_future.result().values
        joints = list(values[0].string_array_value) if values else []
        expected = list(self.drive.command_joints)
        if joints != expected:
            return (
                f"{topic}: the controller {self.drive.command_controller} commands "
                f"{len(joints)} joint(s) {joints}; the mapping sends {len(expected)} "
                f"({expected}, drive.command_joints): a command of another size is ignored"
            )
        self._command_check = ""
        return None

    def _set_status(self, ok: bool, line: str) -> None:
        self.status = (ok, line)
        self.status_pub.publish(String(data=self.token.sign(window.drive_status(ok, line))))
        if ok:
            self.log.info(f"drive ok: {line}")
        else:
            self.log.error(f"drive: {line}; no trial will start")
        self._check_timer.cancel()

    # ------------------------------------------------------------------ permits
    def _on_permit(self, msg: Any) -> None:
        trial = self.token.permitted(str(msg.data))
        if trial is None or trial in self._permitted:
            return
        self._permitted.add(trial)
        node = self.node
        if self.status is None or not self.status[0]:
            why = "the drive has not been checked yet" if self.status is None else self.status[1]
            self._publish_event(window.WindowEvent(trial, window.FAILED, reason="drive", text=why))
            return
        pending = node._pending
        if pending is None or pending.trial_id != trial:
            held = "none" if pending is None else f"trial {pending.trial_id}"
            self.log.error(f"permit of trial {trial} refused: the controller holds {held}'s arrays")
            self._permitted.discard(trial)
            return
        refusal = self.sequencer.request(pending, time.monotonic())
        if refusal is not None:
            self.log.error(f"trial {trial}: {refusal}")
            self._permitted.discard(trial)
            return
        node._pending = None
        node._active_ff = pending
        self.log.info(f"trial {trial}: homing to its start")

    # ------------------------------------------------------------------ the loop
    def run(self, executor: Any) -> None:
        """The real-time loop on the drive's stream until the duration or shutdown."""
        node, loop, waiter, seq = self.node, self.loop, self.waiter, self.sequencer
        counters = node.counters
        ticks = loop.ticks
        timeout_s = self.drive.watchdog_timeout
        timeout_ns = int(timeout_s * 1e9)
        poll_ns = int(IDLE_POLL_S * 1e9)
        duration = node.params.realtime_duration
        start = time.monotonic_ns()
        stop_at = start + int(duration * 1e9) if duration > 0 else 2**63 - 1
        # A drive is held between trials too: no full collection may stall the loop at a
        # trial's end (one of a process with rclpy and numpy takes ~50-100 ms, long enough
        # to let the held joint drift); collected once before, the young generation after
        # each trial, the rest at the end.
        pending: list[Any] = []
        trial = contextlib.ExitStack()
        if node.params.realtime.gc_off:
            trial.enter_context(gc_paused(collect_before=True, collect_after=True))
        # Hardened only now, after the start-up's work and the collection: a SCHED_FIFO
        # process computing for long starves its own DDS threads (the same priority), the
        # drive's writer then waits for this reader (measured: 333 ms publishes at the
        # emulated robot), and RLIMIT_RTTIME ends a thread that runs 1 s without blocking.
        self.log.info(f"real-time hardening: {loop.harden(self.log.warning)}")
        last_ns = start
        served = 0
        wall_offset = time.time_ns() - time.monotonic_ns()
        self.log.info(
            f"drive loop: stepping on {self.drive.state_topic}, watchdog {timeout_s:g} s "
            f"({node.params.watchdog_torque} torque)"
        )
        while not node.stopping:
            now = time.monotonic_ns()
            if now >= stop_at:
                break
            wait = poll_ns
            if seq.engaged and not self._silent:
                wait = min(wait, max(0, last_ns + timeout_ns - now))
            if waiter.wait(min(wait, stop_at - now)):
                # Every sample that came steps the sequencer (C's state stays that of the
                # samples it saw: after a stall it does not take one step for many); only
                # the newest is answered, the others are late already.
                if not waiter.take_into(pending, CATCH_UP):
                    continue
                now = time.monotonic_ns()
                # the watchdog counts from when the newest sample arrived, not from when
                # this loop got to it (rmw's reception time, on the monotonic clock)
                received = waiter.received_ns
                last_ns = min(now, received - wall_offset) if received else now
                self.last_sample = now * 1e-9
                last = len(pending) - 1
                answered = False
                for i, data in enumerate(pending):
                    answered = self._sample(data, publish=i == last)
                counters.samples_skipped += last
                if answered:
                    ticks.record(now, now)
                    counters.ticks += 1
                if seq.events:
                    self._drain()
                served += 1
                if served >= SERVE_EVERY:
                    served = 0
                    self._serve(executor)
                continue
            if seq.engaged and not self._silent and time.monotonic_ns() - last_ns >= timeout_ns:
                self._trip(time.monotonic_ns() - last_ns)
                self._drain()
            self._serve(executor)
            served = 0
        trial.close()
        if seq.engaged:
            # a deactivated effort controller's zero: a drive would hold the last command
            # for ever, so it must have arrived before this process ends
            self._publish_command(self._zero, None)
            if not self.command_pub.wait_for_all_acked(Duration(seconds=1.0)):
                self.log.error(
                    f"the zero torque on {self.drive.command_topic} was not acknowledged "
                    "within 1 s: the drive may still apply the last command"
                )
        node.rt_finished = True

    def _sample(self, data: bytes, publish: bool = True) -> bool:
        """Take one drive sample: decode, map, number, step, command (``publish``: else the
        command is computed, C stepped, and not sent). True if answered."""
        node = self.node
        try:
            js = cdr.JointStateArrays(data)
        except ValueError as exc:
            self.invalid += 1
            node._invalid("cdr", f"{self.drive.state_topic}: {exc}")
            return False
        if js.names_bytes != self._names:
            self._resolve(data, js)
        if self.map is None:
            return False
        if self._silent:
            self._silent = False
        n = self.grid.index(js.stamp_ns)
        if n < 0:
            return False  # a duplicated or backward stamp: counted by the grid
        if self._n_stamps < RATE_SAMPLES:
            self._stamps[self._n_stamps] = js.stamp_ns
            self._n_stamps += 1
        assert self.map is not None
        qm = self.map.motor(js.field(self.drive.motor_field), self._qm)
        if self._load_sub is None:
            ql = self.map.load(js.field(self.drive.load_field), self._ql)
        else:
            ql = self._take_load()
        if self._stop_requested():
            self.sequencer.stop()
        node.counters.samples += 1
        u = self.sequencer.step(n, js.stamp_ns, qm, ql, time.monotonic())
        if u is None or not publish:
            return False
        self._publish_command(u, js.stamp_ns)
        node.counters.answered += 1
        return True

    def _resolve(self, data: bytes, js: cdr.JointStateArrays) -> bool:
        """The state topic's names seen for the first time (or changed): map them."""
        self._names = js.names_bytes
        self._state_names = cdr.JointStateArrays.names_of(data)
        if self._load_sub is not None and not self._load_names_list:
            self._take_load()  # its names, if its first message has come
        return self._remap()

    def _remap(self) -> bool:
        """Resolve the mapping against the names both streams carry; False if it fails."""
        load_names = self._state_names if self._load_sub is None else self._load_names_list
        if not self._state_names or not load_names:
            self.map = None
            return False
        try:
            self.map = DriveMap(self.drive, self._state_names, load_names)
        except MappingError as exc:
            if self._map_error != str(exc):
                self._map_error = str(exc)
                self.log.error(f"drive: {exc}")
            self.map = None
            return False
        self._map_error = None
        return True

    def _take_load(self) -> Any:
        """The load angles from the newest message of a separate load topic (non-blocking)."""
        sub = self._load_sub
        assert sub is not None
        newest = None
        while True:
            got = sub.handle.take_message(JointState, True)
            if got is None:
                break
            newest = got[0]
        if newest is None:
            return self._ql
        try:
            js = cdr.JointStateArrays(newest)
        except ValueError:
            self.invalid += 1
            return self._ql
        if js.names_bytes != self._load_names:
            self._load_names = js.names_bytes
            self._load_names_list = cdr.JointStateArrays.names_of(newest)
            self._remap()
        if self.map is not None:
            self.map.load(js.field(self.drive.load_field), self._ql)
        return self._ql

    def _stop_requested(self) -> bool:
        """Whether a signed stop arrived since the last sample (non-blocking)."""
        got = self._stop_sub.handle.take_message(String, True)
        requested = False
        while got is not None:
            try:
                text = str(cdr.deserialize(got[0], String).data)
            except Exception:  # a malformed stranger's message costs nothing more
                text = ""
            if self.token.accepts(text):
                requested = True
            got = self._stop_sub.handle.take_message(String, True)
        return requested

    def _publish_command(self, u: Any, stamp_ns: int | None) -> None:
        seq = self.sequencer
        assert self.map is not None or stamp_ns is None
        k, trial = seq.sample, seq.trial_id
        if k is not None and stamp_ns is not None:
            text = f"{labels.SAMPLE}={k} {labels.TRIAL}={trial} stamp={stamp_ns}"
        else:
            text = labels.PLAIN
        values = self.map.command(u, self._out) if self.map is not None else u
        np.copyto(self._last_command, values)
        self.command_pub.publish(
            cdr.serialize_float64_multiarray(self.token.sign(text), values.tolist())
        )

    def _trip(self, silent_ns: int) -> None:
        """The watchdog: the drive has been silent for watchdog_timeout."""
        self._silent = True
        node = self.node
        node.counters.watchdog_zero += 1
        stamp = self.grid.grid_time(self.grid.index_now + 1)
        self.sequencer.silent(stamp)
        if node.params.watchdog_torque == "zero":
            text = self.token.sign(labels.PLAIN)
            self.command_pub.publish(cdr.serialize_float64_multiarray(text, [0.0] * self.n_joints))
        else:
            text = self.token.sign(labels.PLAIN)
            self.command_pub.publish(
                cdr.serialize_float64_multiarray(text, self._last_command.tolist())
            )
        self._lines.append(
            (
                True,
                f"no drive sample for {silent_ns * 1e-6:.2f} ms (> watchdog_timeout "
                f"{self.drive.watchdog_timeout * 1e3:g} ms): {node.params.watchdog_torque} "
                "torque",
            )
        )

    def _drain(self) -> None:
        """Publish the sequencer's events; their log lines wait for the next serve."""
        events, self.sequencer.events = self.sequencer.events, []
        for event in events:
            if event.event in (window.END, window.ABORT) and self.node.params.realtime.gc_off:
                gc.collect(0)  # the trial's young garbage: well under a millisecond
            self._publish_event(event)

    def _publish_event(self, event: window.WindowEvent) -> None:
        self.window_pub.publish(String(data=event.label(self.token)))
        self._lines.append((event.event in (window.ABORT, window.FAILED), event.line()))

    def _serve(self, executor: Any) -> None:
        """Between two samples: the log lines of the events, then the executor."""
        lines, self._lines = self._lines, []
        for error, line in lines:
            # rclpy caches a call site's severity: one call site per severity
            if error:
                self.log.error(line)
            else:
                self.log.info(line)
        self.loop.serve(executor)

    # ------------------------------------------------------------------ reporting
    def values(self) -> dict[str, str]:
        """The drive's counters for /diagnostics."""
        g, c = self.grid, self.sequencer.counts
        out = {
            "interface": "drive",
            "phase": self.sequencer.phase.value,
            "drive_status": "unknown"
            if self.status is None
            else ("ok" if self.status[0] else "error"),
            "drive_rate_hz": f"{self.rate_hz:.3f}",
            "drive_samples": str(g.samples),
            "duplicated_stamps": str(g.duplicates),
            "backward_stamps": str(g.backwards),
            "off_grid_stamps": str(g.off_grid),
            "missed_samples": str(g.missed),
            "invalid_drive_messages": str(self.invalid),
        }
        out.update({k: str(v) for k, v in vars(c).items()})
        return out

    @property
    def in_trial(self) -> bool:
        """Whether a trial is running."""
        return self.sequencer.phase is Phase.TRIAL

    def close(self) -> None:
        """Release the waiter and the companion node."""
        self.waiter.close()
        self._hot.destroy_node()


__all__ = ["COMMAND_CHECK_TIMEOUT_S", "RATE_SAMPLES", "DriveLink"]
