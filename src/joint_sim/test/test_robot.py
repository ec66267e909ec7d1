"""The emulated ros2_control robot: its cycle in-process, then one real process.

The cycle (:class:`joint_sim.robot.DriveCycle`) is deterministic given the commands'
arrival times, so its timing is checked exactly against a :class:`JointSimulator`
stepped by hand; the process is checked for what a loaded machine cannot blur: names,
the stamps' rate, the order in which an answer comes back, the parameter services, and
that nothing else is served.
"""

from __future__ import annotations

import ast
import math
import random
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hilc_core.params import CommonParams
from hilc_experiment.orchestrate import find_executable
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator
from joint_sim.robot import DriveCycle, main
from joint_sim.robot_params import RobotParams

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[3]
COMMON = CommonParams()
SIM = SimParams()
PERIOD = 1_000_000  # ns at the default 1 kHz
#: A wall time of cycle 0 [ns]: the cycle's time base is the epoch, as the stamps'.
T0 = 1_750_000_000 * 1_000_000_000


def _drive(sim: SimParams = SIM, **robot: Any) -> DriveCycle:
    return DriveCycle(COMMON, sim, RobotParams(**robot), start_ns=T0)


def _reference(initial_load: float = 0.0) -> JointSimulator:
    """The plant as the drive runs it: the motor disturbance (trial time) off."""
    sim = replace(SIM, motor_disturbance=replace(SIM.motor_disturbance, enabled=False))
    plant = JointSimulator(COMMON, sim)
    plant.reset(load_angle=[initial_load])
    return plant


def _t(c: int) -> int:
    return T0 + c * PERIOD


# ----------------------------------------------------------------------------- in-process


def test_an_answer_to_cycle_k_acts_over_k1_k2_and_is_the_effort_of_cycle_k2() -> None:
    drive = _drive()
    plant = _reference()
    k = 50
    # what should act over [c, c+1]: nothing up to k, the answer from k+1, the second
    # command (arriving exactly as cycle k+4 begins, so not before it) from k+5
    want = [0.0] * (k + 1) + [0.25] * 4 + [0.5] * 2
    efforts = []
    for c in range(k + 7):
        state = drive.read()
        assert state.index == c
        assert state.stamp_ns == _t(c)
        efforts.append(state.effort[0])
        # the plant the drive integrated so far is the reference under ``want``, bit for bit
        assert state.true_position[0] == plant.reading.true_motor[0]
        assert state.true_position[1] == plant.reading.true_load[0]
        if c == k:  # the answer to cycle k's state, sent after it was published
            drive.receive([0.25], _t(k) + 1)
        if c == k + 2:
            drive.receive([0.5], _t(k + 4))
        drive.write()
        assert drive.applied == [want[c]]
        plant.step([want[c]])
    # the effort of cycle c is what acted over [c-1, c]: the answer first at k+2
    assert efforts == [0.0, *want[:-1]]
    assert efforts.index(0.25) == k + 2
    c = drive.counters
    assert (c.cycles, c.commands_received, c.commands_applied) == (k + 7, 2, 2)
    assert c.commands_missing == k + 5


def test_command_latency_delays_a_command_by_at_least_that_long() -> None:
    latency = 3.5e-3
    drive = _drive(command_latency=latency)
    arrivals = {}
    applied_at: dict[int, int] = {}
    for c in range(40):
        state = drive.read()
        if c >= 1:
            applied_at.setdefault(round(state.effort[0] * 1e3), c - 1)  # acted from c-1
        if c < 20:  # one command per cycle, each half a period after the cycle
            value = (c + 1) * 1e-3
            arrivals[c + 1] = _t(c) + PERIOD // 2
            drive.receive([value], arrivals[c + 1])
        drive.write()
    for i, arrival in arrivals.items():
        latency_ns = round(latency * 1e9)
        first = -((T0 - arrival - latency_ns) // PERIOD)  # the first T_c >= a + L
        assert applied_at[i] == first, i
        assert _t(applied_at[i]) - arrival >= latency_ns


def test_a_wrong_size_command_is_ignored_and_the_last_one_held() -> None:
    drive = _drive()
    drive.receive([0.2], _t(0) - 1)
    drive.run_cycle()
    drive.receive([0.1, 0.3], _t(1) - 1)  # two values for one joint
    drive.run_cycle()
    drive.receive([math.nan], _t(2) - 1)
    drive.run_cycle()
    # the newest message is what the controller sees: a valid one before it is overridden
    drive.receive([0.4], _t(3) - 2)
    drive.receive([], _t(3) - 1)
    drive.run_cycle()
    efforts = [drive.run_cycle().effort[0] for _ in range(2)]
    assert efforts == [0.2, 0.2]
    c = drive.counters
    assert (c.commands_applied, c.commands_ignored, c.commands_missing) == (1, 3, 5)
    assert drive.last_ignored_size == 0


def test_commands_map_the_controller_joints_to_the_plant_and_are_clipped() -> None:
    m, f = COMMON.model, COMMON.feedback
    three = replace(
        COMMON,
        joint_names=("a", "b", "c"),
        model=replace(m, **{x.name: getattr(m, x.name) * 3 for x in fields(m)}),
        feedback=replace(f, kp=f.kp * 3, kv=f.kv * 3, ki=f.ki * 3, torque_limit=(5.0,) * 3),
    )
    robot = RobotParams(
        motor_names=("a_m", "b_m", "c_m"),
        load_names=("a", "b", "c"),
        command_joints=("c_m", "a_m"),
    )
    drive = DriveCycle(three, SIM, robot, start_ns=T0)
    assert drive.names == ("a_m", "a", "b_m", "b", "c_m", "c")
    drive.receive([7.0, -0.5], _t(0) - 1)  # c over its 5 N m limit
    drive.run_cycle()
    assert drive.applied == [-0.5, 0.0, 5.0]
    assert list(drive.read().effort[0::2]) == [-0.5, 0.0, 5.0]
    assert drive.counters.max_torque == 5.0


def test_the_plant_is_never_reset_between_trials() -> None:
    drive = _drive()
    assert not hasattr(drive, "reset")
    rng = np.random.default_rng(3)
    torques: list[float] = []
    for _trial in range(3):  # a trial, then a pause at zero torque, as hilc runs them
        for u in [*(0.2 + 0.05 * rng.standard_normal(200)).tolist(), *[0.0] * 50]:
            drive.receive([u], drive.cycle_time_ns(drive.index) - 1)
            drive.run_cycle()
            torques.append(u)
    want = _reference().simulate(np.array([torques]), reset=False)
    final = drive.read()
    assert drive.plant.sample_index == len(torques)
    assert final.true_position[0] == want.final.true_motor[0]  # one continuous run
    assert final.true_position[1] == want.final.true_load[0]
    # each trial began where the one before left the joint: far from rest
    assert abs(want.true_motor[0, 250] - want.true_motor[0, 0]) > 100 * 2 * math.pi / 20000


def test_stamp_jitter_stays_within_its_bound_and_is_seeded() -> None:
    jitter = 50e-6
    n = 4000

    def offsets(seed: int) -> np.ndarray:
        drive = _drive(stamp_jitter=jitter, seed=seed)
        return np.array([drive.run_cycle().stamp_ns - _t(c) for c in range(n)], dtype=float)

    e = offsets(7)
    assert np.all(np.abs(e) <= jitter * 1e9)
    assert np.count_nonzero(e) > n - 5
    # uniform on [-j, j]: std j/sqrt(3); the mean within 5 standard errors of 0
    assert abs(e.mean()) < 5 * jitter * 1e9 / math.sqrt(3 * n)
    assert e.std() == pytest.approx(jitter * 1e9 / math.sqrt(3), rel=0.05)
    assert np.array_equal(e, offsets(7))
    assert not np.array_equal(e, offsets(8))


def test_drops_are_the_seeded_generators_and_near_the_drop_rate() -> None:
    rate, n, seed = 0.1, 5000, 3
    drive = _drive(drop_rate=rate, seed=seed)
    published = [drive.run_cycle().publish for _ in range(n)]
    gen = random.Random(f"{seed}:drop")
    assert published == [gen.random() >= rate for _ in range(n)]
    dropped = published.count(False)
    assert drive.counters.dropped_states == dropped
    assert abs(dropped - n * rate) < 4 * math.sqrt(n * rate * (1 - rate))  # binomial, 4 sigma
    assert drive.counters.cycles == n  # the plant ran through every dropped cycle


def test_another_update_rate_sets_the_period_and_the_plants_step() -> None:
    drive = _drive(update_rate=500.0)
    assert drive.period_ns == 2 * PERIOD
    assert drive.plant.dt == 0.002  # the plant follows the wall clock the drive runs on
    stamps = [drive.run_cycle().stamp_ns for _ in range(3)]
    assert stamps == [T0, T0 + 2 * PERIOD, T0 + 4 * PERIOD]
    assert drive.plant.t == pytest.approx(0.006)


def test_reset_at_a_load_angle_starts_at_rest_with_a_relaxed_spring() -> None:
    sim = replace(SIM, transmission_error=replace(SIM.transmission_error, phase=(0.4,)))
    plant = JointSimulator(COMMON, sim)
    load = 0.3
    plant.reset(load_angle=[load])
    s = plant.state
    n, kj, a = SIM.plant.gear_ratio[0], SIM.plant.kj[0], 7e-5
    assert s.theta_m[0] == n * load
    theta_t = a * math.sin(2 * s.theta_m[0] + 0.4)
    assert (s.omega_m[0], s.omega_l[0], s.z[0], s.t) == (0.0, 0.0, 0.0, 0.0)
    # the spring torque is zero to the rounding of the angles (a few ulp of 0.3 rad)
    assert abs(kj * (s.theta_m[0] / n - s.theta_l[0] - theta_t)) < kj * 4 * math.ulp(load)
    rest = plant.simulate(np.zeros((1, 1000)), reset=False)
    assert np.ptp(rest.true_load) < 1e-9  # at rest, far below a load count (4.4e-5 rad)
    # the drive's first state: the encoders there (whole counts), no joint torque
    drive = _drive(initial_load=[load])
    first = drive.read()
    qm = n * load
    ql = qm / n - a * math.sin(2 * qm)
    for got, angle, counts in ((first.position[0], qm, 20000), (first.position[1], ql, 144000)):
        assert got == round(angle * counts / (2 * math.pi)) * (2 * math.pi / counts)
    assert abs(first.effort[1]) < kj * 4 * math.ulp(load)


def test_reset_without_a_load_angle_is_unchanged() -> None:
    for phase in (0.0, 0.4):
        sim = replace(SIM, transmission_error=replace(SIM.transmission_error, phase=(phase,)))
        plant = JointSimulator(COMMON, sim)
        u = np.sin(np.linspace(0.0, 6.0, 300))[None, :]
        first = plant.simulate(u)  # simulate() resets without a load angle
        plant.reset()
        s = plant.state
        assert (s.theta_m[0], s.omega_m[0], s.omega_l[0], s.z[0], s.t) == (0.0,) * 5
        assert s.theta_l[0] == -7e-5 * math.sin(phase)  # the spring relaxed, as before
        # and a load angle of 0 is the same start, bit for bit
        plant.reset(load_angle=[0.0])
        again = plant.simulate(u, reset=False)
        assert np.array_equal(first.true_motor, again.true_motor)
        assert np.array_equal(first.true_load, again.true_load)
        assert np.array_equal(first.load, again.load)
    with pytest.raises(ValueError, match="load_angle"):
        plant.reset(load_angle=[0.0, 1.0])


# ----------------------------------------------------------------------------- no hilc_ros


def _project_module_file(name: str) -> Path | None:
    parts = name.split(".")
    base = ROOT / "src" / parts[0]
    if not base.is_dir():
        return None
    path = base.joinpath(*parts)
    if (path / "__init__.py").exists():
        return path / "__init__.py"
    return path.with_suffix(".py") if path.with_suffix(".py").exists() else None


def _imports(path: Path, module: str) -> set[str]:
    """Every module an import statement of ``path`` names (relative ones resolved)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            out.add(target)
            out.update(f"{target}.{alias.name}" for alias in node.names)  # submodules
    return out


def test_the_robot_imports_nothing_of_hilc_ros() -> None:
    """Walk the project modules joint_sim.robot imports, their packages' __init__ too."""
    seen: set[str] = set()
    todo = ["joint_sim.robot"]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]  # the packages run first
        path = _project_module_file(name)
        if path is not None:
            todo += [m for m in _imports(path, name) if _project_module_file(m) is not None]
    project = {m for m in seen if _project_module_file(m) is not None}
    assert {"joint_sim.robot_params", "joint_sim.plant", "hilc_core.realtime"} <= project
    assert not [m for m in project if m.split(".")[0] in ("hilc_ros", "hilc_experiment")]
    assert "joint_sim.node" not in project
    # and at run time (this test process has hilc_ros loaded already: a fresh one)
    code = (
        "import sys, joint_sim.robot\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'hilc_ros'))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    assert out.stdout.strip() == "[]"


# ----------------------------------------------------------------------------- configuration


def _write(path: Path, sections: dict[str, dict[str, Any]]) -> Path:
    path.write_text(yaml.safe_dump({k: {"ros__parameters": v} for k, v in sections.items()}))
    return path


def test_bad_values_exit_2_with_one_line_naming_the_parameter(tmp_path: Path) -> None:
    cases = [
        ({"emulated_robot": {"drop_rate": 2.0}}, "emulated_robot.drop_rate: expected a number"),
        (
            {"emulated_robot": {"motor_names": ["m1", "m2"], "load_names": ["l1", "l2"]}},
            "emulated_robot.motor_names: expected 1 name(s), one per joint name of /**, got 2",
        ),
    ]
    exe = str(find_executable("emulated_robot", "joint_sim"))
    jobs = [
        [exe, "--ros-args", "--params-file", str(_write(tmp_path / f"bad{i}.yaml", sections))]
        for i, (sections, _words) in enumerate(cases)
    ]
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(
            pool.map(
                lambda argv: subprocess.run(argv, capture_output=True, text=True, timeout=90),
                jobs,
            )
        )
    for (_sections, words), out in zip(cases, results, strict=True):
        lines = [line for line in out.stderr.splitlines() if line.strip()]
        assert out.returncode == 2, out.stderr
        assert len(lines) == 1, out.stderr
        assert lines[0].startswith("emulated_robot: invalid configuration: "), lines[0]
        assert words in lines[0], lines[0]
        assert "Traceback" not in out.stderr + out.stdout


@pytest.mark.parametrize(
    ("sections", "ros", "words"),
    [
        ({"emulated_robot": {"command_joints": ["joint1"]}}, [], "command_joints: expected motor"),
        ({"emulated_robot": {"update_rate": 333.3}}, [], "update_rate: expected a whole number"),
        ({"emulated_robot": {"drop_rat": 0.1}}, [], "emulated_robot.drop_rat: unknown parameter"),
        ({}, ["-p", "stamp_source:=gps"], "emulated_robot.stamp_source: expected one of grid"),
        ({}, ["-p", "joint_sim:torque_limit:=[-1.0]"], "joint_sim.torque_limit[0]: expected"),
        ({}, ["-p", "realtime.cpus:=[]"], "ROS cannot type an empty list"),
        ({}, ["-r", "__ns:=rig2"], "expected an absolute namespace"),
        ({}, ["-r", "__node:=x"], "the nodes keep ros2_control's names"),
    ],
)
def test_configuration_errors_in_process(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    sections: dict[str, dict[str, Any]],
    ros: list[str],
    words: str,
) -> None:
    path = _write(tmp_path / "cfg.yaml", {"/**": {}, **sections})
    assert main(["--ros-args", "--params-file", str(path), *ros]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith("emulated_robot: invalid configuration: "), err
    assert words in err, err


def test_help_exits_0_and_lists_the_parameters(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert "emulated_robot.command_latency (float, default 0.0)" in out


# ----------------------------------------------------------------------------- the process


@dataclass
class Recorded:
    """What the test node saw of the running robot."""

    #: (stamp [ns], names, positions, efforts, wall time at reception [ns])
    states: list[tuple[int, list[str], list[float], list[float], int]] = field(default_factory=list)
    truth_stamps: list[int] = field(default_factory=list)
    #: command value -> the stamp of the state it answered
    answered: dict[float, int] = field(default_factory=dict)
    log: str = ""
    parameters: dict[str, Any] = field(default_factory=dict)
    services: dict[str, list[str]] = field(default_factory=dict)


ROBOT_YAML = {
    "/**": {"joint_names": ["joint1"]},
    "emulated_robot": {"drop_rate": 0.02, "seed": 1},
}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory, support: Any) -> Recorded:
    tmp = tmp_path_factory.mktemp("robot")
    config = _write(tmp / "robot.yaml", ROBOT_YAML)
    got = Recorded()
    with support.ros.running_node("emulated_robot", config, tmp / "robot.log") as proc:
        client = support.ros.RosNode("test_robot", events=False)
        try:
            _exchange(client, got, proc)
        finally:
            client.close()
    got.log = proc.log()
    return got


def _exchange(client: Any, got: Recorded, proc: Any) -> None:
    from rcl_interfaces.srv import GetParameters
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    node = client.node
    qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Float64MultiArray, "/effort_controller/commands", qos)
    answering = [False]

    def on_state(msg: JointState) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        got.states.append(
            (stamp, list(msg.name), list(msg.position), list(msg.effort), time.time_ns())
        )
        if answering[0]:  # a distinct torque for each state answered
            value = 1e-4 * (len(got.answered) + 1)
            got.answered[value] = stamp
            pub.publish(Float64MultiArray(data=[value]))

    def on_truth(msg: JointState) -> None:
        got.truth_stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    node.create_subscription(JointState, "/joint_states", on_state, qos)
    node.create_subscription(JointState, "/emulated_robot/ground_truth", on_truth, qos)
    ready = client.spin_until(
        lambda: len(got.states) > 50 and pub.get_subscription_count() > 0, 60.0
    )
    assert ready, f"no /joint_states or no command subscriber:\n{proc.log()}"
    client.spin_for(0.3)  # let the command writer match the robot's reader (DDS: each way)
    answering[0] = True
    client.spin_for(1.5)
    answering[0] = False
    client.spin_for(0.2)  # the last answers come back
    for name, params in (
        ("/effort_controller", ["joints", "interface_name"]),
        ("/controller_manager", ["update_rate"]),
    ):
        cli = node.create_client(GetParameters, f"{name}/get_parameters")
        answer = client.call(cli, GetParameters.Request(names=params))
        assert answer is not None, f"{name}/get_parameters did not answer"
        for p, value in zip(params, answer.values, strict=True):
            got.parameters[f"{name}/{p}"] = (
                list(value.string_array_value) or value.string_value or value.integer_value
            )
    node_names = node.get_node_names_and_namespaces()
    for name, ns in node_names:
        if name in ("controller_manager", "joint_state_broadcaster", "effort_controller"):
            got.services[name] = [s for s, _ in node.get_service_names_and_types_by_node(name, ns)]


def test_joint_states_come_with_their_names_at_the_update_rate(recorded: Recorded) -> None:
    states = recorded.states
    assert len(states) > 1000
    assert all(names == ["joint1_motor", "joint1"] for _, names, *_rest in states)
    for stamp, _names, _pos, _eff, received in states:
        assert abs(received - stamp) < 1_000_000_000  # within a second of the wall clock
    stamps = np.array([s[0] for s in states])
    assert np.all(np.diff(stamps) > 0)
    assert statistics.median(np.diff(stamps).tolist()) == pytest.approx(1e9 / 1000.0, abs=1e3)
    # grid stamps: whole periods apart; drops leave gaps that the ground truth fills
    assert np.all(np.diff(stamps) % PERIOD == 0)
    truth = set(recorded.truth_stamps)
    # over the time both subscriptions were matched (they match one at a time)
    both = {s for s in stamps.tolist() if min(truth) <= s <= max(truth)}
    assert len(both) > 1000
    assert both <= truth
    assert len(truth - both) > 0  # drop_rate 0.02 over some 2000 cycles


def test_efforts_are_the_commands_two_cycles_after_the_state_they_answer(
    recorded: Recorded,
) -> None:
    answered = recorded.answered
    seen = 0
    for stamp, _names, _pos, efforts, _ in recorded.states:
        if efforts[0] == 0.0:
            continue
        assert efforts[0] in answered, efforts[0]  # exactly a torque that was commanded
        # sent after the state of cycle k: acts over [k+1, k+2], the effort of k+2 or later
        assert stamp - answered[efforts[0]] >= 2 * PERIOD
        seen += 1
    assert seen > 100, "too few answers came back"


def test_the_parameters_and_no_services_but_rcl_ones(recorded: Recorded) -> None:
    assert recorded.parameters["/effort_controller/joints"] == ["joint1_motor"]
    assert recorded.parameters["/effort_controller/interface_name"] == "effort"
    assert recorded.parameters["/controller_manager/update_rate"] == 1000
    assert set(recorded.services) == {
        "controller_manager",
        "joint_state_broadcaster",
        "effort_controller",
    }
    rcl = {
        "describe_parameters",
        "get_parameter_types",
        "get_parameters",
        "list_parameters",
        "set_parameters",
        "set_parameters_atomically",
        "get_type_description",
    }
    for name, services in recorded.services.items():
        assert {s.rsplit("/", 1)[-1] for s in services} <= rcl, (name, services)
        assert all(s.startswith(f"/{name}/") for s in services), services


def test_sigint_ends_it_with_a_summary(recorded: Recorded) -> None:
    # running_node asserted the exit code 0 on SIGINT
    assert "motor_disturbance forced off" in recorded.log
    line = next(line for line in recorded.log.splitlines() if "stopped:" in line)
    for word in ("cycles", "late", "dropped", "applied", "missing", "ignored", "max |torque|"):
        assert word in line, line
