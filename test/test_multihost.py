"""The graph across hosts: hosts as network namespaces, real processes (issue 16).

A lab (``support.netns``) of two hosts on a bridge that lives in its own namespace:
"robot" runs joint_sim and the controller, "workstation" runs the orchestrator
(``run_trials --attach NS --start recorder,learner``), which starts the recorder and the
learner there. The robot's nodes start with the file ``run_trials --write-params`` wrote.
Discovery is the deployment guide's: LOCALHOST range plus ``ROS_STATIC_PEERS``.

* lockstep is deterministic, so a two-host run must equal its one-host run to 1e-12:
  metrics, and the bags' samples and commands. Two rigs run at once on one domain, rig A
  in the root namespace (equal to the session's shared run), rig B under /rig2 with
  another seed and setting (equal to its own one-host run): crosstalk would change both;
* an attached node started with other parameters than the run's is refused, by name;
* a real-time run across the hosts completes and the learner accepts every bag;
* during all of it, no RTPS frame (nor a join of the RTPS group, nor a frame to the RTPS
  ports) leaves by the machine's external interfaces, while the lab's bridge carries the
  RTPS traffic between the hosts (the control: the capture works and DDS did cross).

Everything skips, with the reason, where network namespaces cannot be made.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.ros

ITERATIONS = 1
#: Longest wait for a whole rig run (two short trials, node start-up on a loaded machine) [s].
RUN_TIMEOUT_S = 240.0
#: Relative tolerance of "equal" (lockstep is deterministic: the goal of the issue).
RTOL = 1e-12
#: Rig B: another seed and setting than the shared run's, so that crosstalk shows.
RIG_B = {"seed": 11, "setting": "refilc_l"}


@dataclass
class Capture:
    """The module's two captures: the machine's external interfaces, the lab's bridge."""

    outside: Any
    inside: Any
    external: list[str]


@pytest.fixture(scope="module")
def lab(support: ModuleType) -> Iterator[Any]:
    reason = support.netns.not_permitted()
    if reason is not None:
        pytest.skip(reason)
    support.netns.remove_stale()
    with support.netns.Lab(["robot", "ws"]) as made:
        yield made


@pytest.fixture(scope="module")
def capture(lab: Any, support: ModuleType) -> Iterator[Capture]:
    sn = support.sniff
    external = sn.up_external_interfaces()
    if not external:
        pytest.skip("needs a non-loopback interface that is UP (nothing could leak otherwise)")
    with (
        sn.Sniffer(external) as outside,
        sn.Sniffer(list(lab.ports.values()), netns=lab.bridge_ns) as inside,
    ):
        yield Capture(outside, inside, external)


class Rig:
    """One rig across the lab: its robot nodes and its orchestrator, as processes."""

    def __init__(
        self,
        lab: Any,
        support: ModuleType,
        base: Path,
        config: Path,
        setting: str,
        namespace: str = "/",
        mode: str = "lockstep",
        extra: tuple[str, ...] = (),
    ) -> None:
        from hilc_experiment.orchestrate import find_executable

        self.lab, self.run_dir, self.namespace = lab, base / "run", namespace
        run_trials = str(find_executable("run_trials"))
        common = [
            "--config", str(config), "--setting", setting, "--run-dir", str(self.run_dir),
            "--mode", mode, *extra,
        ]  # fmt: skip
        written = subprocess.run(
            lab.command("ws", [run_trials, *common, "--namespace", namespace, "--write-params"]),
            env=lab.env("ws"),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert written.returncode == 0, written.stderr
        lines = written.stdout.splitlines()
        self.params = Path(lines[0])
        assert self.params == self.run_dir / "params.yaml", written.stdout
        # the printed command lines name the file and the namespace
        assert all(str(self.params) in line for line in lines[1:5]), written.stdout
        ns = [] if namespace == "/" else ["-r", f"__ns:={namespace}"]
        logs = base / "robot_logs"
        self.robot = {
            name: lab.popen(
                "robot",
                [str(find_executable(name)), "--ros-args", "--params-file", str(self.params), *ns],
                logs / f"{name}.log",
            )
            for name in ("joint_sim", "controller")
        }
        self.log = base / "run_trials.log"
        attach = ["--attach", namespace, "--start", "recorder,learner", "--timeout", "90"]
        self.orchestrator = lab.popen(
            "ws",
            [run_trials, *common, "--iterations", str(ITERATIONS), *attach],
            self.log,
        )

    def finish(self) -> list[dict[str, Any]]:
        """Wait for the orchestrator, stop the robot's nodes (cleanly); the trials' metrics."""
        try:
            code = self.orchestrator.wait(timeout=RUN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            code = None
        logs = {n: self.log.parent / "robot_logs" / f"{n}.log" for n in self.robot}
        stopped = {}
        for name, proc in self.robot.items():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            try:
                stopped[name] = proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                stopped[name] = proc.wait(timeout=10)
        report = f"run_trials:\n{self.log.read_text(errors='replace')[-3000:]}"
        for name, path in logs.items():
            report += f"\n{name}:\n{path.read_text(errors='replace')[-1500:]}"
        assert code == 0, f"run_trials exited with {code}\n{report}"
        assert stopped == {"joint_sim": 0, "controller": 0}, f"{stopped}\n{report}"
        summary = json.loads((self.run_dir / "metrics.json").read_text())
        assert summary["complete"], summary["error"]
        return list(summary["trials"])


def _numbers(record: dict[str, Any]) -> dict[str, Any]:
    """A trial's results: its metrics but where it ran and the transport's own events.

    ``duplicated_samples`` counts the lockstep samples joint_sim sent again because an
    answer was not back within ``lockstep_resend`` (a writer matched late on a loaded
    host): counted, answered with the same command, learned once; the results are the
    same, the count is the host's.
    """
    out = {k: v for k, v in record.items() if k not in ("source", "bag", "elapsed_s")}
    if isinstance(out.get("counts"), dict):
        out["counts"] = {k: v for k, v in out["counts"].items() if k != "duplicated_samples"}
    return out


def assert_close(got: Any, want: Any, where: str = "") -> None:
    """Equal to RTOL, recursively (None and NaN equal themselves)."""
    if isinstance(want, dict):
        assert isinstance(got, dict), f"{where}: {got!r}"
        assert set(got) == set(want), f"{where}: {got} != {want}"
        for key in want:
            assert_close(got[key], want[key], f"{where}.{key}")
    elif isinstance(want, (list, tuple)):
        assert isinstance(got, (list, tuple)), f"{where}: {got!r}"
        assert len(got) == len(want), f"{where}: {got} != {want}"
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert_close(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and isinstance(got, (float, int)):
        same = (math.isnan(want) and math.isnan(got)) or math.isclose(
            got, want, rel_tol=RTOL, abs_tol=0.0
        )
        assert same, f"{where}: {got!r} != {want!r}"
    else:
        assert got == want, f"{where}: {got!r} != {want!r}"


def assert_bags_equal(got: list[dict[str, Any]], want: list[Any], config: Path) -> None:
    """The trials' bags hold the same samples and commands (to RTOL)."""
    from hilc_core.config import ParameterFile
    from hilc_ros.bag import read_trial
    from hilc_ros.learner import LearnerParams

    common, _ = ParameterFile.read(config).node_config("learner", LearnerParams)
    for mine, theirs in zip(got, want, strict=True):
        a = read_trial(Path(mine["bag"]), common.n_joints, common.n_samples, common.dt)
        b = read_trial(Path(theirs), common.n_joints, common.n_samples, common.dt)
        for field in ("motor", "load", "torque"):
            np.testing.assert_allclose(
                getattr(a.data, field), getattr(b.data, field), rtol=RTOL, atol=0, err_msg=field
            )
        np.testing.assert_allclose(a.commands, b.commands, rtol=RTOL, atol=0)


def _rig_b_config(support: ModuleType, directory: Path) -> Path:
    config = support.graph.graph_config(directory)
    from hilc_core.config import ParameterFile

    sections = {
        "joint_sim": {"seed": RIG_B["seed"]},
        "learner": {"ilc": {"setting": RIG_B["setting"]}},
    }
    return ParameterFile.read(config).updated(sections).write(config)


@pytest.fixture(scope="module")
def rig_b_solo(support: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> Any:
    """Rig B's one-host run (the root namespace, every node started by run_trials)."""
    from hilc_experiment.orchestrate import run_trials

    base = tmp_path_factory.mktemp("rig_b_solo")
    config = _rig_b_config(support, base / "config")
    return run_trials(
        config, RIG_B["setting"], ITERATIONS, base / "run", timeout_s=support.graph.STEP_TIMEOUT_S
    )


def test_attached_node_with_other_parameters_is_refused(
    support: ModuleType, tmp_path: Path
) -> None:
    """run_trials --attach checks what the running nodes were started with.

    joint_sim runs under a namespace of its own with a file that differs from the run's
    in its seed and mode; the orchestrator names both (and the seed it reports proves that
    the node got its section of the file inside a namespace: the /**/<node> form).
    """
    from hilc_experiment.config import HilcConfig
    from hilc_experiment.orchestrate import (
        Orchestrator,
        RunError,
        check_attached,
        effective_config,
        write_params,
    )
    from hilc_experiment.orchestrate.hosts import with_token, written_token

    config = support.graph.graph_config(tmp_path / "config")
    run = tmp_path / "run"
    write_params(config, support.graph.SETTING, run)
    token = written_token(run)
    run_config = effective_config(HilcConfig.load(config), support.graph.SETTING, run)
    other = with_token(
        run_config.updated({"joint_sim": {"seed": 3, "mode": "realtime"}}).write(
            tmp_path / "other.yaml"
        ),
        token,
    )
    ns = f"/attach_{os.getpid()}"
    log = tmp_path / "joint_sim.log"
    with support.ros.running_node("joint_sim", other, log, args=["-r", f"__ns:={ns}"]):
        orchestrator = Orchestrator(
            tmp_path / "run",
            30.0,
            nodes=("joint_sim",),
            namespace=ns,
            attached=("joint_sim",),
            token=token,
        )
        with orchestrator:
            assert orchestrator.processes == {}  # nothing started
            orchestrator.wait_active()
            with pytest.raises(RunError) as refused:
                check_attached(orchestrator, run_config)
    message = str(refused.value)
    assert "joint_sim.seed = 3, expected 7" in message, message
    assert "joint_sim.mode = 'realtime', expected 'lockstep'" in message, message
    # equal, so not named: the token (both from the run's file), the matching count
    assert "run_token" not in message, message
    assert "joint_sim.lockstep_subscribers" not in message, message


@pytest.mark.slow
def test_two_hosts_two_rigs_lockstep_equal_their_one_host_runs(
    lab: Any,
    capture: Capture,
    shared_run: Any,
    rig_b_solo: Any,
    support: ModuleType,
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    """Rig A in the root namespace (the shared run's configuration) and rig B under /rig2
    (another seed and setting), at once, each across the two hosts."""
    base = tmp_path_factory.mktemp("two_rigs")
    config_b = _rig_b_config(support, base / "config_b")
    rigs = [
        Rig(lab, support, base / "rig_a", shared_run.config, shared_run.setting, "/"),
        Rig(lab, support, base / "rig_b", config_b, str(RIG_B["setting"]), "/rig2"),
    ]
    results = [rig.finish() for rig in rigs]
    solos = [shared_run.summary.trials[: ITERATIONS + 1], rig_b_solo.trials]
    for trials, solo, config in zip(results, solos, (shared_run.config, config_b), strict=True):
        assert [t["trial_id"] for t in trials] == [0, 1]
        assert_close(
            [_numbers(t) for t in trials],
            [_numbers(m) for m in support.graph.metrics_values(t.metrics for t in solo)],
        )
        assert_bags_equal(trials, [t.bag for t in solo], config)
    # the two rigs did differ: equal results would not show an absence of crosstalk
    assert results[0][1]["load_rms"] != results[1][1]["load_rms"]


@pytest.mark.slow
def test_two_hosts_realtime_completes(
    lab: Any,
    capture: Capture,
    shared_run: Any,
    support: ModuleType,
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    base = tmp_path_factory.mktemp("two_hosts_rt")
    priority = 20 if support.ros.may_use_fifo(20) else 0
    rig = Rig(
        lab,
        support,
        base,
        shared_run.config,
        shared_run.setting,
        mode="realtime",
        extra=("--rt-priority", str(priority)),
    )
    trials = rig.finish()
    # run_trials completes only when the learner learned from every bag (a refused bag
    # ends it with an error): two trials, each with the plant's whole trial
    from hilc_core.config import ParameterFile
    from hilc_ros.bag import read_trial
    from hilc_ros.learner import LearnerParams

    assert [t["trial_id"] for t in trials] == [0, 1]
    common, _ = ParameterFile.read(shared_run.config).node_config("learner", LearnerParams)
    for trial in trials:
        # the gap policy accepts the bag (read_trial raises otherwise), and the metrics
        # carry its counts
        recorded = read_trial(Path(trial["bag"]), common.n_joints, common.n_samples, common.dt)
        assert trial["counts"] == recorded.quality.counts()
        assert math.isfinite(trial["load_rms"][0])


@pytest.mark.slow
def test_no_rtps_on_the_external_interface(capture: Capture, support: ModuleType) -> None:
    """Runs last (file order): the captures have seen every run of the module."""
    time.sleep(0.3)  # frames in flight
    frames = list(capture.outside.frames)
    leaks = support.sniff.dds_frames_out(frames, capture.external, int(os.environ["ROS_DOMAIN_ID"]))
    between_hosts = [f for f in capture.inside.frames if f.is_rtps]
    assert len(between_hosts) > 1000, "the lab's bridge carried no RTPS: the capture proves nothing"
    dropped = {
        k: v
        for k, v in {**capture.outside.count_drops(), **capture.inside.count_drops()}.items()
        if v
    }
    assert not dropped, f"the capture dropped frames, it is incomplete: {dropped}"
    assert not leaks, f"{len(leaks)} DDS frame(s) on {capture.external}:\n" + "\n".join(
        str(f) for f in leaks[:20]
    )
