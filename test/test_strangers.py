"""Strangers on the run's DDS domain and namespace: nothing they send is acted on.

A stranger is any process on the same domain that is not the run's: another run, the
nodes of a killed orchestrator, a script. The run token (docs/SECURITY.md) closes the
command path to it. Here a stranger node, in this process, does during a short lockstep
run everything the issue saw go wrong: it answers every encoder sample with 5 N m
labelled with that sample and with the next one (ahead of the controller), with a forged
token; after each of the learner's arrays it publishes well-formed arrays of its own
(for the same and the next trial), a copy under a forged token and malformed ones; it
publishes trial permits and bag paths outside the run; and it calls every service ten
times a second.

The run must be identical to the clean shared run (same configuration and seed): its
metrics and every recorded sample, bit for bit. The nodes' counters (/diagnostics) show
the strangers' commands were seen and refused; ``recorder/stop`` never succeeded.
"""

from __future__ import annotations

import threading
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hilc_core.config import ParameterFile
from hilc_core.ilc import Feedforward
from hilc_ros.protocol import (
    MessageError,
    labels,
    names,
    pack_feedforward,
    sample_of_ns,
    set_torque,
    torque_message,
)
from hilc_ros.protocol.qos import topic_profile
from hilc_ros.protocol.stamps import dt_ns

#: The stranger run's learning iterations: trials 0 and 1, compared with the shared run's.
ITERATIONS = 1
FORGED = labels.RunToken("rforged0123456789")


class Stranger:
    """A node that sends the run everything a stranger can (see the module docstring)."""

    def __init__(self, support: Any, n_joints: int, n_samples: int, dt: float) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String
        from std_srvs.srv import Trigger

        self.ros = support.ros.RosNode("stranger", events=False)
        node = self.ros.node
        self.n_joints, self.n_samples, self.period_ns = n_joints, n_samples, dt_ns(dt)
        self._string = String
        self._trigger = Trigger
        self._torque = node.create_publisher(
            Float64MultiArray,
            names.TORQUE_COMMAND,
            topic_profile(names.TORQUE_COMMAND, n_samples),
        )
        self._arrays = node.create_publisher(
            Float64MultiArray, names.NEXT_TRIAL, topic_profile(names.NEXT_TRIAL)
        )
        self._permit = node.create_publisher(
            String, names.TRIAL_PERMIT, topic_profile(names.TRIAL_PERMIT)
        )
        self._recorded = node.create_publisher(
            String, names.TRIAL_RECORDED, topic_profile(names.TRIAL_RECORDED)
        )
        node.create_subscription(
            JointState,
            names.MOTOR_ENCODER,
            self._on_sample,
            topic_profile(names.MOTOR_ENCODER, n_samples),
        )
        node.create_subscription(
            Float64MultiArray, names.NEXT_TRIAL, self._on_arrays, topic_profile(names.NEXT_TRIAL)
        )
        node.create_subscription(
            DiagnosticArray,
            names.DIAGNOSTICS,
            self._on_diagnostics,
            topic_profile(names.DIAGNOSTICS),
        )
        self._clients = {
            s: node.create_client(Trigger, s)
            for s in (names.RESET, names.START_TRIAL, names.RECORD_START, names.RECORD_STOP)
        }
        self._pending: dict[str, Any] = {}
        node.create_timer(0.1, self._call_services)
        self._command = torque_message(n_joints)
        self.commands_sent = 0
        self.arrays_sent: set[int] = set()
        #: service -> the (success, message) of every answer
        self.answers: dict[str, list[tuple[bool, str]]] = defaultdict(list)
        #: (node, counter) -> the largest value seen on /diagnostics
        self.counters: dict[tuple[str, str], int] = defaultdict(int)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)

    # -- the stranger's doings
    def _send(self, label: str) -> None:
        set_torque(self._command, np.full(self.n_joints, 5.0), label)
        self._torque.publish(self._command)
        self.commands_sent += 1

    def _on_sample(self, msg: Any) -> None:
        stamp = msg.header.stamp
        try:
            k = sample_of_ns(stamp.sec * 1_000_000_000 + stamp.nanosec, self.period_ns)
        except MessageError:
            return
        self._send(labels.label(labels.SAMPLE, k))  # the sample just published
        self._send(labels.label(labels.SAMPLE, k + 1))  # the next, ahead of the controller
        self._send(FORGED.sign(labels.label(labels.SAMPLE, k, trial="0")))
        self._send("")  # unlabelled

    def _on_arrays(self, msg: Any) -> None:
        text = msg.layout.dim[0].label if msg.layout.dim else ""
        if f" {labels.RUN}=" not in text or FORGED.accepts(text):
            return  # the stranger's own
        trial = labels.value(text, labels.TRIAL)
        if trial is None or trial in self.arrays_sent:
            return
        self.arrays_sent.add(trial)
        shape = (self.n_joints, self.n_samples)
        for i in (trial, trial + 1):
            own = Feedforward(i, np.full(shape, 0.5), np.full(shape, 2.0))
            self._arrays.publish(pack_feedforward(own))
        forged = pack_feedforward(Feedforward(trial, np.full(shape, 0.5), np.zeros(shape)))
        forged.layout.dim[0].label = FORGED.sign(labels.label(labels.TRIAL, trial))
        self._arrays.publish(forged)
        short = pack_feedforward(Feedforward(trial + 1, np.zeros(shape), np.zeros(shape)))
        short.data = short.data[:-1]
        self._arrays.publish(short)
        for permit in (labels.label(labels.TRIAL, trial), FORGED.sign(f"trial={trial}")):
            self._permit.publish(self._string(data=permit))
        for path in ("/etc", "../../../etc", "/tmp"):
            self._recorded.publish(self._string(data=path))

    def _call_services(self) -> None:
        for service, client in self._clients.items():
            future = self._pending.get(service)
            if future is not None and not future.done():
                continue
            if future is not None and future.result() is not None:
                result = future.result()
                self.answers[service].append((bool(result.success), str(result.message)))
            if client.service_is_ready():
                self._pending[service] = client.call_async(self._trigger.Request())

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            for kv in status.values:
                if kv.key == "stranger_commands":
                    node = status.name.split(":")[0].rsplit("/", 1)[-1]
                    key = (node, kv.key)
                    self.counters[key] = max(self.counters[key], int(kv.value))

    # -- running
    def _spin(self) -> None:
        while not self._stop.is_set():
            self.ros.executor.spin_once(timeout_sec=0.01)

    def __enter__(self) -> Stranger:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)
        self.ros.close()


@pytest.mark.slow  # some 70 s under load: four node processes, two trials, the stranger
def test_a_stranger_changes_nothing_in_a_lockstep_run(
    shared_run: Any, support: Any, tmp_path: Path
) -> None:
    from hilc_experiment.orchestrate import run_trials
    from hilc_ros.bag import read_trial
    from joint_sim.params import SimParams

    common, _ = ParameterFile.read(shared_run.config).node_config(names.JOINT_SIM, SimParams)
    refused: list[str] = []
    tokens: list[str] = []

    def after_trial(_trial: int, orchestrator: Any) -> None:
        refused.extend(orchestrator.strangers)
        tokens.append(orchestrator.token.token)

    with Stranger(support, common.n_joints, common.n_samples, common.dt) as stranger:
        summary = run_trials(
            shared_run.config,
            shared_run.setting,
            ITERATIONS,
            tmp_path / "run",
            timeout_s=support.graph.STEP_TIMEOUT_S,
            after_trial=after_trial,
        )
    clean = shared_run.summary
    # the stranger did send: commands for every sample, arrays after each update
    assert stranger.commands_sent >= 400, stranger.commands_sent
    assert stranger.arrays_sent >= {0, 1}
    # identical to the clean run: every recorded sample, then every metric
    for k in range(ITERATIONS + 1):
        got = read_trial(summary.bags[k], common.n_joints, common.n_samples, common.dt)
        want = read_trial(clean.bags[k], common.n_joints, common.n_samples, common.dt)
        for name in ("motor", "load", "torque"):
            a, b = getattr(got.data, name), getattr(want.data, name)
            np.testing.assert_array_equal(a, b, err_msg=f"trial {k} {name}")
        np.testing.assert_array_equal(got.feedforward.torque, want.feedforward.torque)
        g, w = summary.metrics[k], clean.metrics[k]
        for field in ("load_rms", "load_max", "true_load_rms", "ep_rms", "gamma_u", "gamma_r"):
            assert getattr(g, field) == getattr(w, field), (k, field)
        # nothing lost or repaired; a sample joint_sim resent (lockstep_resend: an answer
        # lost at start-up) is an identical copy, which the reader counts and accepts
        assert sum(v for c, v in g.counts.items() if c != "duplicated_samples") == 0, g.counts
    # ... because every stranger's message was refused, and said so
    assert stranger.counters[("joint_sim", "stranger_commands")] > 0, dict(stranger.counters)
    assert stranger.counters[("recorder", "stranger_commands")] > 0, dict(stranger.counters)
    assert any("not this run's learner" in line for line in refused), refused
    assert any(names.TRIAL_RECORDED in line for line in refused), refused
    assert stranger.answers[names.RECORD_STOP], "the stranger's calls were never answered"
    assert not any(ok for ok, _ in stranger.answers[names.RECORD_STOP])
    # a start that succeeded names the trial that runs already (the orchestrator's own)
    for ok, message in stranger.answers[names.START_TRIAL]:
        assert not ok or message.endswith(" is running"), message
    learner_log = (tmp_path / "run" / "logs" / "learner.log").read_text()
    assert "expected a bag directory under bag_dir" in learner_log
    # the controller refused the stranger's arrays (its log names why)
    controller_log = (tmp_path / "run" / "logs" / "controller.log").read_text()
    assert "not this run's learner" in controller_log
    assert len(set(tokens)) == 1
    assert tokens[0].isalnum()


def test_the_orchestrator_takes_only_its_learners_arrays(tmp_path: Path) -> None:
    """``learner/next_trial`` parsed with size checks: malformed and strangers' refused.

    Nine malformed kinds (those the issue sent), a stranger's well-formed arrays without
    the token, under a forged token and labelled with the next trial; only the run's own
    (signed, of the run's size) is taken. No ROS: the parsing is the orchestrator's.
    """
    from hilc_experiment.orchestrate import Orchestrator
    from std_msgs.msg import MultiArrayDimension

    n = 50
    orchestrator = Orchestrator(tmp_path, nodes=(), n_samples=n)
    token = orchestrator.token

    def arrays(trial: int = 3, joints: int = 1, samples: int = n) -> Any:
        shape = (joints, samples)
        return pack_feedforward(Feedforward(trial, np.zeros(shape), np.ones(shape)), token)

    def with_(change: Any) -> Any:
        msg = arrays()
        change(msg)
        return msg

    def set_label(msg: Any, text: str) -> None:
        msg.layout.dim[0].label = text

    malformed = {
        "no dims": with_(lambda m: setattr(m.layout, "dim", [])),
        "two dims": with_(lambda m: setattr(m.layout, "dim", m.layout.dim[:2])),
        "dims relabelled": with_(lambda m: setattr(m.layout.dim[1], "label", "axis")),
        "no trial id": with_(lambda m: set_label(m, token.sign("trial=x"))),
        "three signals": with_(lambda m: setattr(m.layout.dim[0], "size", 3)),
        "another trial length": arrays(samples=n - 1),
        "data cut short": with_(lambda m: setattr(m, "data", m.data[:-1])),
        "data offset": with_(lambda m: setattr(m.layout, "data_offset", 1)),
        "NaN": with_(lambda m: m.data.__setitem__(0, float("nan"))),
        "unsigned": pack_feedforward(Feedforward(3, np.zeros((1, n)), np.zeros((1, n)))),
        "forged token": with_(lambda m: set_label(m, FORGED.sign("trial=3"))),
        "the next trial, unsigned": pack_feedforward(
            Feedforward(4, np.zeros((1, n)), np.zeros((1, n)))
        ),
        "token not last": with_(lambda m: set_label(m, f"trial=3 run={token.token} x=1")),
        "huge sizes": with_(
            lambda m: setattr(
                m.layout,
                "dim",
                [
                    MultiArrayDimension(label=m.layout.dim[0].label, size=2),
                    MultiArrayDimension(label="joint", size=10**9),
                    MultiArrayDimension(label="sample", size=n),
                ],
            )
        ),
    }
    for what, msg in malformed.items():
        before = len(orchestrator.strangers)
        assert orchestrator.next_trial_of(msg) is None, what
        assert len(orchestrator.strangers) == before + 1, what
    assert orchestrator.next_trial_of(arrays()) == 3
    assert orchestrator.next_trial_of(arrays(trial=4, joints=2)) == 4


def test_run_tokens_sign_and_check_labels() -> None:
    """The open graph accepts everything; a run's token only its own labels, token last."""
    open_graph = labels.RunToken()
    assert open_graph.open
    assert open_graph.sign("sample=3") == "sample=3"
    assert open_graph.accepts("sample=3")
    assert open_graph.accepts("")
    token = labels.RunToken.new()
    assert token.token != labels.RunToken.new().token
    signed = token.sign(labels.label(labels.SAMPLE, 3, trial="1"))
    assert signed == f"sample=3 trial=1 run={token.token}"
    assert labels.value(signed, labels.SAMPLE) == 3
    assert token.accepts(signed)
    for stranger in (
        "sample=3",
        "",
        f"sample=3 run={token.token}x",
        f"sample=3 run=x{token.token}",
    ):
        assert not token.accepts(stranger), stranger
    assert token.permitted(token.sign("trial=5")) == 5
    assert token.permitted("trial=5") is None
    # rcl reads -p values as YAML: a token must stay a string there
    assert not token.token[0].isdigit()
