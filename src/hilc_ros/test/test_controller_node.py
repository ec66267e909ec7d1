"""The ``controller`` node as a real process on loopback DDS, driven by a test node.

* Its subscriptions are exactly the motor encoder and ``learner/next_trial``: no load topic.
* Lockstep: every answered torque equals hilc_core's FeedbackController run offline on the
  same inputs, bit for bit, labeled ``sample=<k>``; arrays published mid-trial only become
  active at the next sample 0; no arrays, or a sample past their end: zero torque.
* Bad input (wrong sizes, NaN, off-grid stamps, other joint names, bytes that are no
  JointState) is rejected, counted and logged, and
  the last valid arrays stay in use; the watchdog commands zero torque once, unlabeled.
* A 5 s real-time run (in a namespace of its own) completes and reports its tick
  statistics (no timing assertions).
* ``feedback.form: lti`` (any C(z) from the YAML): the node steps the same object as
  offline, bit for bit.
* ``--help`` works; an invalid parameter exits with EXIT_CONFIG naming the parameter.
* The serialized encoder decoder (used) and the message one (fallback) agree.
"""

from __future__ import annotations

import os
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hilc_core.config import ParameterFile
from hilc_core.controller import FeedbackController, LTIController, make_controller
from hilc_core.ilc import Feedforward
from hilc_core.params import CommonParams
from hilc_experiment.orchestrate import find_executable
from hilc_ros.controller import ControllerParams
from hilc_ros.protocol import labels, names
from hilc_ros.protocol.qos import topic_profile

pytestmark = pytest.mark.ros

MOTOR = names.MOTOR_ENCODER
NEXT_TRIAL = names.NEXT_TRIAL
TORQUE = names.TORQUE_COMMAND
DIAGNOSTICS = names.DIAGNOSTICS
#: The controller's status on /diagnostics (suffix of its name).
STATUS = ": feedback controller"
#: Trial length of these tests [s]: 500 samples.
DURATION = 0.5
#: Watchdog of the lockstep tests [s]: long enough that a loaded test process does not
#: trip it between samples, short enough to test quickly.
WATCHDOG = 0.3
#: Resend an unanswered sample after this long [s], as joint_sim's ``lockstep_resend``:
#: the controller's first answers can be lost before its writer matched our reader.
RESEND = 1.0


def offline_torques(common: CommonParams, ff: Feedforward, motor: np.ndarray) -> np.ndarray:
    """hilc_core's controller over one trial, as hilc_core.runner.run_trial applies it."""
    c = FeedbackController.from_params(common.feedback, common.dt)
    c.reset()
    u = np.empty_like(motor)
    for k in range(motor.shape[1]):
        u[:, k] = c.limit_torque(c.step(ff.motor_reference[:, k] - motor[:, k]) + ff.torque[:, k])
    return u


def arrays(trial_id: int, n: int, seed: int, spikes: bool = True) -> Feedforward:
    """Trial arrays; feedforward spikes beyond the 5 N m limit exercise the limit."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / n
    reference = 0.1 * np.sin(2 * np.pi * t)[None, :] + 1e-3 * rng.standard_normal((1, n))
    torque = 0.3 * np.cos(2 * np.pi * t)[None, :] + 0.01 * rng.standard_normal((1, n))
    if spikes:
        torque[0, n // 3] = 6.5
        torque[0, 2 * n // 3] = -7.0
    return Feedforward(trial_id, reference, torque)


def positions(ff: Feedforward, seed: int) -> np.ndarray:
    """Motor angles near the reference (a plausible tracking error)."""
    rng = np.random.default_rng(seed)
    return 0.9 * ff.motor_reference + 2e-4 * rng.standard_normal(ff.motor_reference.shape)


def _test_node(support: Any, name: str, namespace: str | None = None) -> Any:
    """A test node with the support's timeouts and the diagnostics reader at hand."""
    h = support.ros.RosNode(name, namespace=namespace)
    h.STARTUP_TIMEOUT = support.ros.STARTUP_TIMEOUT
    h.ANSWER_TIMEOUT = support.ros.ANSWER_TIMEOUT
    h.diagnostics_values = support.ros.diagnostics_values
    return h


class Rig:
    """The test node's side of the controller's topics."""

    def __init__(self, h: Any, common: CommonParams, node_name: str = "/controller") -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from hilc_ros.protocol import answered_sample, dt_ns
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, UInt32

        self.h = h
        self.common = common
        self.period_ns = dt_ns(common.dt)
        self.motor_names = names.side_names(common.joint_names, names.MOTOR_SIDE)
        node = h.node
        self.motor_pub = node.create_publisher(JointState, MOTOR, topic_profile(MOTOR, 1000))
        self.next_pub = node.create_publisher(
            Float64MultiArray, NEXT_TRIAL, topic_profile(NEXT_TRIAL)
        )
        self.armed: list[int] = []
        self.answers: dict[int, np.ndarray] = {}
        self.labels: list[str] = []
        self.unlabeled: list[tuple[float, list[float]]] = []
        self.diags: list[dict[str, str]] = []
        #: The answers to the first samples, before any arrays arrived (see the fixture).
        self.initial: list[np.ndarray] = []
        #: Samples published again because no answer came within RESEND.
        self.resent = 0

        def on_torque(msg: Any) -> None:
            self.labels.append(msg.layout.dim[0].label)
            k = answered_sample(msg)
            if k is None:
                self.unlabeled.append((time.monotonic(), list(msg.data)))
            else:
                self.answers[k] = np.array(msg.data)

        def on_diag(msg: Any) -> None:
            values = h.diagnostics_values(msg, node_name + STATUS)
            if values is not None:
                self.diags.append(values)

        self.torque_sub = node.create_subscription(
            Float64MultiArray, TORQUE, on_torque, topic_profile(TORQUE, 1000)
        )
        self.diag_sub = node.create_subscription(
            DiagnosticArray, DIAGNOSTICS, on_diag, topic_profile(DIAGNOSTICS)
        )
        self.armed_sub = node.create_subscription(
            UInt32,
            names.ARMED_TRIAL,
            lambda m: self.armed.append(m.data),
            topic_profile(names.ARMED_TRIAL),
        )
        self._msg = JointState()
        self._msg.name = list(self.motor_names)

    def wait_ready(self) -> bool:
        """Until the controller's endpoints are matched with ours."""
        return bool(
            self.h.spin_until(
                lambda: (
                    self.motor_pub.get_subscription_count() > 0
                    and self.next_pub.get_subscription_count() > 0
                    and self.torque_sub.get_publisher_count() > 0
                    and self.diag_sub.get_publisher_count() > 0
                ),
                self.h.STARTUP_TIMEOUT,
            )
        )

    def diag(self, key: str) -> str | None:
        return self.diags[-1].get(key) if self.diags else None

    def counter(self, key: str) -> int:
        value = self.diag(key)
        return int(value) if value is not None else 0

    def send_arrays(self, ff: Feedforward) -> None:
        """Publish a trial's arrays and wait until the controller holds them pending
        (it says so on ``controller/armed_trial``)."""
        from hilc_ros.protocol import pack_feedforward

        self.armed.clear()
        self.next_pub.publish(pack_feedforward(ff))
        assert self.h.spin_until(lambda: ff.trial_id in self.armed)
        assert self.h.spin_until(lambda: self.diag("pending_trial") == str(ff.trial_id))

    def arm(self, trial_id: int, seed: int, **kwargs: Any) -> tuple[Feedforward, np.ndarray]:
        """Send a trial's random arrays (:func:`arrays`, ``seed``); them, and the encoder
        positions of a trial run with them (:func:`positions`, ``seed + 1``)."""
        ff = arrays(trial_id, self.common.n_samples, seed=seed, **kwargs)
        self.send_arrays(ff)
        return ff, positions(ff, seed=seed + 1)

    def send_bad_arrays(self, msg: Any) -> None:
        """Publish an invalid next_trial and wait until the controller counted it."""
        before = self.counter("rejected_next_trial")
        self.next_pub.publish(msg)
        assert self.h.spin_until(lambda: self.counter("rejected_next_trial") == before + 1)

    def publish_sample(
        self, k: int, q: Any, nanosec_offset: int = 0, joints: list[str] | None = None
    ) -> None:
        from hilc_ros.protocol import stamp_of

        stamp = stamp_of(k, self.period_ns)
        stamp.nanosec += nanosec_offset
        self._msg.header.stamp = stamp
        self._msg.position = [float(x) for x in q]
        self._msg.name = list(self.motor_names) if joints is None else joints
        self.motor_pub.publish(self._msg)

    def answer(self, k: int, q: Any) -> np.ndarray:
        """Publish encoder sample k and wait for the torque labeled ``sample=k``."""
        self.answers.pop(k, None)
        self.publish_sample(k, q)
        deadline = time.monotonic() + self.h.ANSWER_TIMEOUT
        while not self.h.spin_until(lambda: k in self.answers, RESEND):
            assert time.monotonic() < deadline, f"no answer to sample {k}"
            self.resent += 1
            self.publish_sample(k, q)
        return self.answers[k]

    def run_trial(self, motor: np.ndarray, at: dict[int, Any] | None = None) -> np.ndarray:
        """Feed a whole trial in lockstep; ``at[k]()`` runs before sample k is sent."""
        u = np.empty_like(motor)
        for k in range(motor.shape[1]):
            if at and k in at:
                at[k]()
            u[:, k] = self.answer(k, motor[:, k])
        return u


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory, support: Any) -> Iterator[tuple[Rig, Any]]:
    """A lockstep controller process and the test node talking to it."""
    d = tmp_path_factory.mktemp("controller")
    params = support.configs.short_config(
        d,
        {"controller": {"mode": "lockstep", "watchdog_timeout": WATCHDOG}},
        duration=DURATION,
    )
    common, _ = ParameterFile.read(params).node_config(names.CONTROLLER, ControllerParams)
    proc = support.ros.NodeProcess(
        "controller", ["--ros-args", "--params-file", str(params)], d / "log"
    )
    h = _test_node(support, "controller_test")
    try:
        r = Rig(h, common)
        assert r.wait_ready(), f"controller did not come up:\n{proc.log()}"
        # Before any arrays arrived: the first samples get zero torque (kept for a test).
        r.initial = [r.answer(k, [0.01 * (k + 1)]).copy() for k in range(3)]
        yield r, proc
    finally:
        h.close()
        proc.stop()


def test_subscribes_to_motor_encoder_next_trial_and_stop_only(rig: tuple[Rig, Any]) -> None:
    """The load encoder is never fed back: without a load-error bound the controller does
    not even subscribe to it."""
    r, _proc = rig
    node = r.h.node

    def graph() -> tuple[set[str], set[str]]:
        try:
            subs = node.get_subscriber_names_and_types_by_node("controller", "/")
            pubs = node.get_publisher_names_and_types_by_node("controller", "/")
        except Exception:  # the node may not be in this process's graph cache yet
            return set(), set()
        return {t for t, _ in subs}, {t for t, _ in pubs}

    assert r.h.spin_until(lambda: bool(graph()[0]), r.h.STARTUP_TIMEOUT)
    subs, pubs = graph()
    assert subs - {"/parameter_events"} == {"/" + MOTOR, "/" + NEXT_TRIAL, "/" + names.STOP}
    assert not [t for t in subs if "load" in t]
    assert {"/" + TORQUE, "/" + names.ARMED_TRIAL, DIAGNOSTICS} <= pubs


def test_zero_torque_without_arrays_and_past_their_end(rig: tuple[Rig, Any]) -> None:
    r, _proc = rig
    assert [u.tolist() for u in r.initial] == [[0.0]] * 3
    n = r.common.n_samples
    r.send_arrays(arrays(1, n, seed=1))
    r.answer(0, [0.0])  # trial start: the arrays become active
    before = r.counter("zero_no_arrays")
    assert r.answer(n + 5, [0.0]).tolist() == [0.0]  # a sample past the arrays' end
    r.h.spin_until(lambda: r.counter("zero_no_arrays") > before, 3.0)
    assert r.counter("zero_no_arrays") == before + 1


def test_lockstep_equals_offline_and_arrays_switch_at_trial_start(rig: tuple[Rig, Any]) -> None:
    r, proc = rig
    n = r.common.n_samples
    a, b = arrays(11, n, seed=2), arrays(12, n, seed=3)
    q1, q2 = positions(a, seed=4), positions(b, seed=5)
    r.send_arrays(a)
    r.labels.clear()
    # Trial 11 runs with a; b arrives mid-trial and must wait for the next sample 0.
    u1 = r.run_trial(q1, at={n // 2: lambda: r.send_arrays(b)})
    assert r.diag("active_trial") == "11"
    u2 = r.run_trial(q2)
    np.testing.assert_array_equal(u1, offline_torques(r.common, a, q1))
    np.testing.assert_array_equal(u2, offline_torques(r.common, b, q2))
    assert not np.array_equal(u2, offline_torques(r.common, a, q2))  # b made a difference
    # The limit acted where the feedforward spikes beyond 5 N m.
    assert u1[0, n // 3] == 5.0
    assert u1[0, 2 * n // 3] == -5.0
    labeled = [x for x in r.labels if x != "joint"]
    # each command names its sample and the trial whose arrays computed it; a resent
    # sample's answer comes again (when the first was only slow), never another one
    expected = [f"sample={k} trial={t}" for t in (11, 12) for k in range(n)]
    assert list(dict.fromkeys(labeled)) == expected
    assert len(labeled) <= 2 * n + r.resent
    assert "trial 11 arrays active from sample 0" in proc.log()
    assert "trial 12 arrays active from sample 0" in proc.log()
    # the limit's clipping is warned about once, at the trial start after it happened
    assert proc.log().count("the torque limit [5.0] N m clipped commands") == 1


def test_a_repeated_sample_gets_the_same_command_and_c_steps_once(rig: tuple[Rig, Any]) -> None:
    """A sample sent again (joint_sim's lockstep resend) is answered with the command
    already sent; the trial's commands stay the offline ones."""
    r, _proc = rig
    n = r.common.n_samples
    ff, q = r.arm(41, seed=11)
    before, resent = r.counter("repeated_samples"), r.resent
    repeated = (0, 1, n // 2, n - 1)
    u = np.empty_like(q)
    for k in range(n):
        u[:, k] = r.answer(k, q[:, k])
        if k in repeated:
            np.testing.assert_array_equal(r.answer(k, q[:, k]), u[:, k])
    np.testing.assert_array_equal(u, offline_torques(r.common, ff, q))
    assert r.h.spin_until(lambda: r.counter("repeated_samples") >= before + len(repeated))
    # a resend of ours repeats a sample too when the controller's answer was only slow
    assert r.counter("repeated_samples") <= before + len(repeated) + (r.resent - resent)


def test_bad_input_is_rejected_and_the_last_valid_arrays_stay(rig: tuple[Rig, Any]) -> None:
    from hilc_ros.protocol import pack_feedforward

    r, proc = rig
    n = r.common.n_samples
    c, q = r.arm(21, seed=6)
    np.testing.assert_array_equal(r.run_trial(q), offline_torques(r.common, c, q))
    # Wrong joint count, wrong sample count, NaN: each rejected, c stays in use.
    two_joints = Feedforward(22, np.zeros((2, n)), np.zeros((2, n)))
    short = Feedforward(23, np.zeros((1, n - 1)), np.zeros((1, n - 1)))
    nan = Feedforward(24, np.full((1, n), np.nan), np.zeros((1, n)))
    for ff in (two_joints, short, nan):
        r.send_bad_arrays(pack_feedforward(ff))
    assert r.diag("pending_trial") == "none"
    q2 = positions(c, seed=8)
    np.testing.assert_array_equal(r.run_trial(q2), offline_torques(r.common, c, q2))
    log = proc.log()
    assert "expected 1 joint(s), got 2" in log
    assert f"expected {n} samples per trial, got {n - 1}" in log
    assert "NaN" in log
    assert "trial 21's are used again" in log

    # Encoder messages with two positions, or an off-grid stamp: logged, counted, ignored.
    before = r.counter("invalid_encoder")
    answers_before = sum(x.startswith("sample=") for x in r.labels)
    r.answers.pop(3, None)
    r.publish_sample(3, [0.0, 0.0])
    r.publish_sample(4, [0.0], nanosec_offset=1)
    r.publish_sample(5, [0.0], joints=[r.common.joint_names[0]])  # the load side's name
    r.motor_pub.publish(b"\x00\x01\x00\x00\x07")  # serialized, but not a JointState
    assert r.h.spin_until(lambda: r.counter("invalid_encoder") == before + 4, 5.0)
    r.h.spin_for(0.2)
    # No answer (the watchdog's unlabeled zero may come: the encoder went silent).
    assert sum(x.startswith("sample=") for x in r.labels) == answers_before
    log = proc.log()
    assert "expected 1 position(s), got 2" in log
    assert "expected a multiple of the sample period" in log
    assert f"expected {r.motor_names}, got {list(r.common.joint_names)}" in log
    assert "not a serialized JointState" in log


def test_watchdog_commands_zero_once_unlabeled(rig: tuple[Rig, Any]) -> None:
    r, _proc = rig
    _ff, q = r.arm(31, seed=9)
    before = r.counter("watchdog_zero")
    for k in range(20):
        assert r.answer(k, q[:, k]).tolist() != [0.0]
    last = time.monotonic()
    r.h.spin_for(4 * WATCHDOG)
    zeros = [data for t, data in r.unlabeled if t > last]
    assert zeros == [[0.0]]  # once, label "joint" (never sample=k)
    assert r.h.spin_until(lambda: r.counter("watchdog_zero") == before + 1, 3.0)


def test_lti_controller_from_yaml_is_the_offline_object(tmp_path: Path, support: Any) -> None:
    """``feedback.form: lti``: the node steps the C(z) the YAML gives, as the offline
    LTIController does (bit for bit) and as python-control simulates it (to roundoff)."""
    from scipy import signal

    # a PID with a derivative filter, which the cascade form cannot express
    feedback = {"form": "lti", "num": [0.3, 10.0, 30.0], "den": [0.002, 1.0, 0.0]}
    feedback |= {"continuous": True, "method": "tustin"}
    params = support.configs.short_config(
        tmp_path, {"/**": {"feedback": feedback}, "controller": {"mode": "lockstep"}}
    )
    common, _ = ParameterFile.read(params).node_config(names.CONTROLLER, ControllerParams)
    proc = support.ros.NodeProcess(
        "controller",
        ["--ros-args", "-r", "__ns:=/lti", "--params-file", str(params)],
        tmp_path / "log",
    )
    h = _test_node(support, "controller_lti_test", namespace="/lti")
    try:
        r = Rig(h, common, node_name="/lti/controller")
        assert r.wait_ready(), f"controller did not come up:\n{proc.log()}"
        n = common.n_samples
        ff, q = r.arm(21, seed=6, spikes=False)
        u = r.run_trial(q)
    finally:
        h.close()
        proc.stop()
    c = make_controller(common.feedback, common.dt, common.n_joints)
    assert isinstance(c, LTIController)
    expected = np.empty_like(q)
    for k in range(n):
        expected[:, k] = c.limit_torque(
            c.step(ff.motor_reference[:, k] - q[:, k]) + ff.torque[:, k]
        )
    np.testing.assert_array_equal(u, expected)
    tf = c.transfer_function()
    num, den = (np.asarray(x[0][0], dtype=float) for x in (tf.num_list, tf.den_list))
    fb = signal.lfilter(num, den, ff.motor_reference[0] - q[0])
    scale = float(np.max(np.abs(fb)))
    np.testing.assert_allclose(u[0] - ff.torque[0], fb, rtol=0.0, atol=1e-9 * scale)


def test_help_and_invalid_parameter(tmp_path: Path) -> None:
    exe = str(find_executable("controller"))
    out = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for text in (MOTOR, NEXT_TRIAL, TORQUE, "ros2 run hilc_ros controller --ros-args"):
        assert text in out.stdout
    from hilc_ros.framework import EXIT_CONFIG

    bad = subprocess.run(
        [exe, "--ros-args", "-r", "__node:=controller_bad", "-p", "watchdog_timeout:=0.0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == EXIT_CONFIG
    assert "watchdog_timeout" in bad.stderr


@pytest.mark.parametrize("priority", [0, 10])
def test_realtime_run_reports_tick_statistics(tmp_path: Path, priority: int, support: Any) -> None:
    """5 s of the 1 kHz loop against encoder samples at about 1 kHz (no timing asserts):
    every answer names its sample; with a priority, the whole process runs SCHED_FIFO
    where permitted and says so where not.

    The controller and the test node run in the namespace /rt, so that the lockstep
    controller of the other tests does not see these samples: the relative names resolve
    there.
    """
    from hilc_ros.protocol import pack_feedforward

    params = support.configs.short_config(tmp_path, duration=DURATION)
    common, _ = ParameterFile.read(params).node_config(names.CONTROLLER, ControllerParams)
    args = ["--ros-args", "--params-file", str(params), "-r", "__ns:=/rt"]
    args += ["-p", "mode:=realtime", "-p", "realtime_duration:=5.0"]
    args += ["-p", f"realtime.priority:={priority}"]
    proc = support.ros.NodeProcess("controller", args, tmp_path / "log")
    h = _test_node(support, "controller_rt_test", namespace="/rt")
    stop = threading.Event()
    feeder: threading.Thread | None = None
    try:
        r = Rig(h, common, node_name="/rt/controller")
        assert r.wait_ready(), f"controller did not come up:\n{proc.log()}"
        fifo = bool(priority) and support.ros.may_use_fifo(priority)
        wanted = {os.SCHED_FIFO if fifo else os.SCHED_OTHER}

        def policies() -> set[int]:
            tasks = os.listdir(f"/proc/{proc.pid}/task")
            return {os.sched_getscheduler(int(t)) for t in tasks}

        # every thread, DDS's included, once the loop runs (hardened after the start-up)
        assert h.spin_until(lambda: policies() == wanted, 10.0), policies()
        n = common.n_samples
        r.next_pub.publish(pack_feedforward(arrays(41, n, seed=11, spikes=False)))

        sent = [0]

        def feed() -> None:
            k = 0
            while not stop.is_set():
                r.publish_sample(k % n, [0.0])
                k += 1
                sent[0] = k
                time.sleep(0.001)

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        assert r.h.spin_until(lambda: r.diag("finished") == "true", 30.0), proc.log()
        stop.set()
        feeder.join()
        assert proc.wait(timeout=30.0) == 0, proc.log()
        stats = r.diags[-1]
        print(
            "real-time statistics:",
            {
                k: v
                for k, v in stats.items()
                if "tick" in k or k in ("overruns", "samples_skipped", "answered", "watchdog_zero")
            },
        )
        for key in ("tick_period_p50_ms", "tick_period_p99_ms", "tick_period_max_ms"):
            assert float(stats[key]) > 0.0
        ticks, answered = int(stats["ticks"]), int(stats["answered"])
        skipped = int(stats["samples_skipped"])
        assert ticks == answered  # a tick is an answered sample
        assert answered > 0
        assert answered + skipped <= sent[0]
        # each real-time command names the sample it answers ("joint" only for the final
        # zero), so a real-time trial's bag aligns by sample
        answers = [labels.parse(x) for x in r.labels if x.startswith("sample=")]
        labeled = [int(a["sample"]) for a in answers]
        assert len(labeled) == answered
        assert all(0 <= k < n for k in labeled)
        assert {a.get("trial") for a in answers} <= {"41", None}  # the arrays' trial
        assert all(x.startswith("sample=") or x == "joint" for x in r.labels)
        log = proc.log()  # complete once the process has exited
        assert "real-time loop done: ticks" in log
        if fifo:
            assert f"real-time hardening: SCHED_FIFO {priority}" in log
        elif priority:
            assert f"SCHED_FIFO {priority} not applied" in log
        else:
            assert "real-time hardening: SCHED_OTHER" in log
    finally:
        stop.set()
        if feeder is not None:
            feeder.join()
        h.close()
        proc.stop()


@pytest.mark.parametrize(
    ("names", "position", "frame_id"),
    [(["joint1"], [0.25], ""), ([], [1.0, -2.0], "base"), (["a", "bc"], [], "x" * 9)],
)
def test_both_encoder_decoders_agree(
    names: list[str], position: list[float], frame_id: str
) -> None:
    """The message path (fallback) and the serialized path see the same sample."""
    from hilc_ros.controller import decode_joint_state
    from hilc_ros.protocol.cdr import parse_joint_state_named
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    msg = JointState(name=names, position=position)
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = 4, 299_000_000
    ns, got_names, got_position = decode_joint_state(msg)
    assert (ns, list(got_names), list(got_position)) == (4_299_000_000, names, position)
    assert parse_joint_state_named(serialize_message(msg)) == (4_299_000_000, names, position)
