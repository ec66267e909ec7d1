"""The hardened 1 kHz loop's building blocks (hilc_ros.framework.realtime), and idle nodes.

* :class:`AbsoluteSleeper` never wakes before its deadline, and a past deadline returns;
* :class:`TickRecorder` keeps the first or (ring) the last ticks, oldest first;
* :func:`gc_paused` keeps the collector off inside and collects after;
* the hot paths of the controller and of joint_sim allocate nothing that survives a tick:
  the net blocks and GC-tracked objects left after 5,000 ticks are those left after 1,000
  (within a few, the interpreter's own caches; one per tick would be 4,000 more);
* :class:`SampleWaiter` blocks until a real rclpy subscription has a message, takes the
  newest and counts the older ones it dropped, and wakes on :meth:`SampleWaiter.wake`;
* nodes off the 1 kHz path (learner, recorder), and the 1 kHz nodes between trials, use
  almost no CPU when idle (CPU time from /proc, not wall time).
"""

from __future__ import annotations

import gc
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hilc_ros.framework.realtime import (
    AbsoluteSleeper,
    SampleWaiter,
    TickRecorder,
    allocation_probe,
    gc_paused,
)
from hilc_ros.protocol import cdr

#: Ticks of the allocation checks (a short and a long run), and the largest difference
#: of their net allocations allowed: an allocation kept per tick would make it 4,000.
TICKS = (1000, 5000)
ALLOCATION_NOISE = 20


def _net_allocations(tick: Any) -> dict[str, int]:
    """Net allocations of ``TICKS[1]`` ticks minus those of ``TICKS[0]`` ticks."""
    for k in range(100):  # warm the caches
        tick(k)
    runs = []
    for n in TICKS:
        result: dict[str, int] = {}
        with allocation_probe(result):
            for k in range(n):
                tick(k)
        runs.append(result)
    return {key: runs[1][key] - runs[0][key] for key in runs[0]}


def test_absolute_sleeper_never_wakes_early() -> None:
    sleeper = AbsoluteSleeper()
    for delay_ns in (0, 200_000, 1_000_000, 3_000_000):
        deadline = time.monotonic_ns() + delay_ns
        assert sleeper.sleep_until(deadline) == 0
        assert time.monotonic_ns() >= deadline
    assert sleeper.sleep_until(time.monotonic_ns() - 10**9) == 0  # in the past: at once


def test_tick_recorder_keeps_the_first_or_the_last_ticks() -> None:
    first = TickRecorder(4, 1_000_000)
    ring = TickRecorder(4, 1_000_000, ring=True)
    for i in range(10):
        first.record(i * 1_000_000, i * 1_000_000 - 5)
        ring.record(i * 1_000_000, i * 1_000_000 - 5)
    assert first.count == ring.count == 10
    np.testing.assert_array_equal(first.times_ns(), np.arange(4) * 1_000_000)
    np.testing.assert_array_equal(ring.times_ns(), np.arange(6, 10) * 1_000_000)
    np.testing.assert_array_equal(ring.lateness_ns(), [5, 5, 5, 5])
    summary = ring.summary()
    assert summary["ticks"] == 10
    assert summary["period_p50_ms"] == pytest.approx(1.0)


def test_gc_paused_keeps_the_collector_off_and_collects_after() -> None:
    assert gc.isenabled()

    class Cycle:
        def __init__(self) -> None:
            self.me = self

    with gc_paused():
        assert not gc.isenabled()
        for _ in range(1000):
            Cycle()  # cycles: only the collector frees them
        left = sum(isinstance(o, Cycle) for o in gc.get_objects())
        assert left == 1000
    assert gc.isenabled()
    assert not any(isinstance(o, Cycle) for o in gc.get_objects())


def test_the_controller_law_and_its_messages_allocate_nothing_per_tick(support: Any) -> None:
    """One controller tick: parse a serialized sample, the law, serialize the command."""
    from hilc_core.controller import FeedbackController
    from hilc_core.params import FeedbackParams

    controller = FeedbackController.from_params(FeedbackParams(), 0.001)
    template = cdr.JointStateTemplate(["joint1/motor"], efforts=True)
    n = max(TICKS)
    reference = np.linspace(0.0, 1.0, n)[:, None].copy()
    error = np.zeros(1)
    samples = [template.render(k * 1_000_000, [0.001 * k], (), [0.5]) for k in range(n)]

    def tick(k: int) -> bytes:
        _ns, _names, position = cdr.parse_joint_state_named(samples[k])
        np.subtract(reference[k], position, out=error)
        u = controller.limit_torque(controller.step(error))
        return cdr.serialize_float64_multiarray(f"sample={k}", u.tolist())

    grown = _net_allocations(tick)
    assert abs(grown["blocks"]) < ALLOCATION_NOISE, grown
    assert abs(grown["gc_tracked"]) < ALLOCATION_NOISE, grown


def test_the_plant_step_and_its_messages_allocate_nothing_per_tick(support: Any) -> None:
    """One joint_sim tick: integrate a sample, render the three sample messages."""
    from hilc_core.params import CommonParams
    from joint_sim.params import SimParams
    from joint_sim.plant import JointSimulator

    plant = JointSimulator(CommonParams(), SimParams())
    motor = cdr.JointStateTemplate(["joint1/motor"], efforts=True)
    load = cdr.JointStateTemplate(["joint1/load"])
    truth = cdr.JointStateTemplate(["joint1/motor", "joint1/load"], velocities=True)
    torque = [0.1]

    def tick(k: int) -> None:
        r = plant.step(torque)
        motor.render(k, r.motor.tolist(), (), torque)
        load.render(k, r.load.tolist())
        truth.render(k, [r.true_motor[0], r.true_load[0]], [0.0, 0.0])

    grown = _net_allocations(tick)
    assert abs(grown["blocks"]) < ALLOCATION_NOISE, grown
    assert abs(grown["gc_tracked"]) < ALLOCATION_NOISE, grown


def test_sample_waiter_takes_the_newest_and_wakes(support: Any) -> None:
    from hilc_ros.protocol import names
    from hilc_ros.protocol.qos import topic_profile
    from sensor_msgs.msg import JointState

    h = support.ros.RosNode("test_waiter")
    qos = topic_profile(names.MOTOR_ENCODER, 100)
    pub = h.node.create_publisher(JointState, "waiter_test/samples", qos)
    import rclpy

    hot = h.context
    other = rclpy.create_node(f"test_waiter_hot_{os.getpid()}", context=hot)
    sub = other.create_subscription(
        JointState, "waiter_test/samples", lambda _m: None, qos, raw=True
    )
    waiter = SampleWaiter(sub, hot)
    try:
        end = time.monotonic() + 30.0
        while sub.get_publisher_count() < 1 and time.monotonic() < end:
            time.sleep(0.01)
        assert not waiter.wait(0)  # nothing yet
        template = cdr.JointStateTemplate(["joint1/motor"])
        for k in range(3):
            pub.publish(template.render(k * 1_000_000, [float(k)]))
        assert waiter.wait(10**10)
        deadline = time.monotonic() + 10.0
        newest, returned = None, 0
        while time.monotonic() < deadline and waiter.taken < 3:
            got = waiter.take_newest()
            if got is not None:
                newest, returned = got, returned + 1
            waiter.wait(10**8)
        assert newest is not None
        assert cdr.parse_joint_state(newest) == (2_000_000, [2.0])  # in order: the last
        assert waiter.taken == 3
        assert waiter.dropped == 3 - returned  # each take returns one, drops the older
        # wake() from another thread ends a wait without a message
        threading.Timer(0.05, waiter.wake).start()
        assert not waiter.wait(10**10)
    finally:
        waiter.close()
        other.destroy_node()
        h.close()


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process and all its threads [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.parametrize(
    ("exe", "args"),
    [
        ("learner", []),
        ("recorder", []),
        ("controller", ["-p", "mode:=realtime"]),
        ("joint_sim", ["-p", "mode:=realtime"]),
    ],
)
def test_idle_nodes_use_almost_no_cpu(
    tmp_path: Path, exe: str, args: list[str], support: Any
) -> None:
    """Started and idle (no trial), a node spends under 5 % of a core: its executor
    sleeps in a wait with a timeout, never spins (an EventsExecutor spun without one
    takes a whole core)."""
    config = support.configs.short_config(tmp_path)
    extra = ["-p", f"state_dir:={tmp_path / 'state'}"] if exe == "learner" else []
    extra += ["-p", f"output_dir:={tmp_path / 'bags'}"] if exe == "recorder" else []
    watcher = support.ros.RosNode(f"test_idle_{exe}")
    try:
        with support.ros.running_node(
            exe, config, tmp_path / f"{exe}.log", args=[*args, *extra]
        ) as proc:
            up = watcher.spin_until(
                lambda: exe in {n for n, _ns in watcher.node.get_node_names_and_namespaces()},
                60.0,
            )
            assert up, proc.log()
            time.sleep(2.0)  # configure and activate, then idle
            assert proc.proc.poll() is None, proc.log()
            wall0, cpu0 = time.monotonic(), _cpu_seconds(proc.pid)
            time.sleep(3.0)
            wall1, cpu1 = time.monotonic(), _cpu_seconds(proc.pid)
    finally:
        watcher.close()
    share = (cpu1 - cpu0) / (wall1 - wall0)
    assert share < 0.05, f"{exe} idle at {share:.1%} of a core"
