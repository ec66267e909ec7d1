"""The whole node graph: joint_sim, controller, recorder and learner as real processes.

* A lockstep run through the graph equals the offline runner (hilc_core.runner.run_setting
  around the same joint_sim.plant.JointSimulator) to 1e-9: lockstep is deterministic.
* Replaying the run's bags through ``learner_replay`` gives the node's updates to 1e-12.
* A learner killed (SIGKILL) after trial 2 and restarted continues from trial 3 with the
  results of an uninterrupted run.
* A node that cannot start fails the run with its name and its log; an invalid parameter
  of any node is refused before anything starts.
* A real-time run learns from every bag, and its error falls.
"""

from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hilc_core.config import ParameterFile
from hilc_core.ilc import make_learner
from hilc_core.runner import run_setting
from hilc_experiment.orchestrate import find_executable
from hilc_ros.learner import LearnerParams
from hilc_ros.learner.state import arrays_file, read_metrics
from hilc_ros.protocol import names

#: Fields of a trial's metrics, and how close the graph must be to the offline runner.
FIELDS = ("load_rms", "load_max", "true_load_rms", "true_load_max", "ep_rms", "gamma_u", "gamma_r")
OFFLINE_RTOL = 1e-9


def test_run_dir_holds_bags_state_metrics_and_logs(shared_run: Any, support: Any) -> None:
    shared = shared_run
    summary = shared.summary
    run_dir = summary.run_dir
    n = shared.iterations + 1
    assert summary.setting == shared.setting
    assert [t.trial_id for t in summary.trials] == list(range(n))
    assert len(summary.bags) == n
    assert all(Path(b).parent == run_dir / "bags" for b in summary.bags)
    assert (run_dir / "params.yaml").is_file()
    assert (run_dir / "learner" / "state.json").is_file()
    for node in ("joint_sim", "controller", "recorder", "learner"):
        assert (run_dir / "logs" / f"{node}.log").is_file()
    assert summary.exit_codes == {"joint_sim": 0, "controller": 0, "recorder": 0, "learner": 0}
    data = json.loads((run_dir / "metrics.json").read_text())
    assert data["complete"] is True
    assert data["setting"] == shared.setting
    assert data["config"] == str(shared.config.resolve())
    assert data["wall_time_s"] > 0
    assert [t["trial_id"] for t in data["trials"]] == list(range(n))
    jsonl = read_metrics(run_dir / "learner" / "metrics.jsonl")
    assert support.graph.metrics_values(jsonl) == support.graph.metrics_values(summary.metrics)
    # the progress line of a trial names its id, load RMS/max and wall time
    line = str(summary.trials[0])
    assert line.startswith("trial 0: load RMS ")
    assert "max" in line
    assert line.endswith(" s)")


def test_lockstep_graph_equals_offline_runner(shared_run: Any) -> None:
    """Per-iteration metrics of the node graph = run_setting on the same configuration."""
    from hilc_ros.bag import read_trial
    from joint_sim.params import SimParams
    from joint_sim.plant import JointSimulator

    shared = shared_run
    file = ParameterFile.read(shared.config)
    common, sim = file.node_config(names.JOINT_SIM, SimParams)
    _common, params = file.node_config(names.LEARNER, LearnerParams)
    assert _common == common
    learner = make_learner(common, params.ilc)
    # The node seeds its plant once (in the constructor) and resets it without a seed
    # before each trial, so the noise runs on from trial to trial: seed=None here does
    # the same with a plant built from the same configuration (seed included).
    offline = run_setting(
        JointSimulator(common, sim), learner, common.feedback, shared.iterations, keep_records=True
    )
    graph = shared.summary.metrics
    assert len(graph) == len(offline.metrics)
    for k, (g, o) in enumerate(zip(graph, offline.metrics, strict=True)):
        # first the raw signals, so that a difference is located (trial, signal, sample)
        rec = read_trial(shared.summary.bags[k], common.n_joints, common.n_samples, common.dt)
        for name in ("motor", "load", "torque"):
            got, want = getattr(rec.data, name), getattr(offline.records[k].data, name)
            bad = np.flatnonzero(~np.isclose(got, want, rtol=0, atol=1e-12).all(axis=0))
            assert not len(bad), f"trial {k} {name}: first differs at sample {bad[0]}"
        assert g.trial_id == o.trial_id == k
        for name in FIELDS:
            np.testing.assert_allclose(
                getattr(g, name), getattr(o, name), rtol=OFFLINE_RTOL, atol=0, err_msg=name
            )
    # learning happened: the run is not trivially equal (e.g. all zeros)
    assert graph[-1].load_rms[0] < graph[0].load_rms[0]


def test_replay_of_the_bags_gives_the_nodes_updates(
    shared_run: Any, tmp_path: Path, support: Any
) -> None:
    shared = shared_run
    summary = shared.summary
    state_dir = tmp_path / "replay"
    out = subprocess.run(
        [
            str(find_executable("learner_replay", "hilc_experiment")),
            "--config",
            str(shared.config),
            "--state-dir",
            str(state_dir),
            *map(str, summary.bags),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert [ln.split(":")[0] for ln in out.stdout.splitlines() if ln.startswith("trial ")] == [
        f"trial {k}" for k in range(len(summary.bags))
    ]
    replayed = read_metrics(state_dir / "metrics.jsonl")
    values = support.graph.metrics_values
    for r, g in zip(values(replayed), values(summary.metrics), strict=True):
        assert r.keys() == g.keys()
        for key, value in g.items():
            if isinstance(value, list):
                np.testing.assert_allclose(r[key], value, rtol=0, atol=1e-12, err_msg=key)
            else:
                assert r[key] == value, key
    # the same next arrays after every trial (the node's state files vs the replay's)
    for k in range(1, len(summary.bags) + 1):
        with (
            np.load(summary.state_dir / arrays_file(k)) as node,
            np.load(state_dir / arrays_file(k)) as replay,
        ):
            for name in ("r_q", "tau_nl", "ep1_norm_sq"):
                np.testing.assert_allclose(
                    replay[name], node[name], rtol=0, atol=1e-12, err_msg=f"{name} after {k - 1}"
                )


def test_killed_learner_continues_where_it_stopped(
    shared_run: Any, tmp_path: Path, support: Any
) -> None:
    from hilc_experiment.orchestrate import Orchestrator, run_trials

    shared = shared_run
    restarted: list[int] = []

    def kill_after_trial_2(trial_id: int, orchestrator: Orchestrator) -> None:
        if trial_id == 2:
            restarted.append(orchestrator.restart("learner", signal.SIGKILL))

    summary = run_trials(
        shared.config,
        shared.setting,
        shared.iterations,
        tmp_path / "run",
        timeout_s=support.graph.STEP_TIMEOUT_S,
        after_trial=kill_after_trial_2,
    )
    assert restarted == [-signal.SIGKILL]
    log = (summary.run_dir / "logs" / "learner.log").read_text()
    assert "continuing from" in log
    assert "awaiting trial 3" in log
    assert [t.trial_id for t in summary.trials] == list(range(shared.iterations + 1))
    # identical results: every trial's metrics and the final state
    values = support.graph.metrics_values
    assert values(summary.metrics) == values(shared.summary.metrics)
    last = arrays_file(shared.iterations + 1)
    with (
        np.load(summary.state_dir / last) as resumed,
        np.load(shared.summary.state_dir / last) as uninterrupted,
    ):
        for name in ("r_q", "tau_nl", "ep1_norm_sq"):
            np.testing.assert_array_equal(resumed[name], uninterrupted[name], err_msg=name)
    # the restarted learner's metrics file has each trial exactly once
    ids = [m.trial_id for m in read_metrics(summary.state_dir / "metrics.jsonl")]
    assert ids == list(range(shared.iterations + 1))


def test_a_node_that_cannot_start_fails_the_run_naming_it(
    shared_run: Any, tmp_path: Path, support: Any
) -> None:
    from hilc_experiment.orchestrate import RunError, run_trials
    from hilc_ros.learner.state import StateLock

    run_dir = tmp_path / "run"
    # another process holds the learner's state directory: the learner cannot configure
    lock = StateLock(run_dir / "learner")
    try:
        with pytest.raises(RunError) as err:
            run_trials(
                shared_run.config,
                shared_run.setting,
                1,
                run_dir,
                timeout_s=support.graph.STEP_TIMEOUT_S,
            )
    finally:
        lock.release()
    message = str(err.value)
    assert "learner exited with code 2" in message
    assert str(run_dir / "logs" / "learner.log") in message
    assert "in use by another process" in message  # the log's tail says why
    data = json.loads((run_dir / "metrics.json").read_text())
    assert data["complete"] is False
    assert "learner" in data["error"]


def test_an_invalid_parameter_of_any_node_is_refused_before_anything_starts(
    shared_run: Any, tmp_path: Path
) -> None:
    from hilc_core.config import ConfigError
    from hilc_experiment.orchestrate import run_trials

    run_dir = tmp_path / "run"
    with pytest.raises(ConfigError, match=r"controller\.watchdog_timeout: expected a number"):
        run_trials(
            shared_run.config,
            shared_run.setting,
            1,
            run_dir,
            overrides={"controller": {"watchdog_timeout": 0.0}},
        )
    assert not (run_dir / "logs" / "controller.log").exists()  # no node was started


def test_run_dir_of_a_previous_run_is_refused(shared_run: Any) -> None:
    from hilc_core.config import ConfigError
    from hilc_experiment.orchestrate import run_trials

    with pytest.raises(ConfigError, match="already holds"):
        run_trials(shared_run.config, shared_run.setting, 1, shared_run.summary.run_dir)


def test_realtime_learning_accepts_every_bag_and_the_error_falls(
    tmp_path: Path, support: Any
) -> None:
    """Two learning iterations in real time (wall-clock 1 kHz, no lockstep): every bag is
    learned from (late and missing commands are counted, the plant's applied torque is
    learned), and the error falls. No timing is asserted.

    The two 1 kHz nodes run SCHED_FIFO where the test may ask for it, as a lab runs them:
    with ordinary scheduling on a loaded 2-core machine a third of the commands can miss
    their sample, a non-repeatable disturbance as large as the error the learning removes
    (docs/REALTIME.md).
    """
    from hilc_ros.bag import read_trial

    config = support.graph.graph_config(tmp_path / "config")
    common, _ = ParameterFile.read(config).node_config(names.LEARNER, LearnerParams)
    summary = run_trials_rt(config, tmp_path / "run", support)
    assert [t.trial_id for t in summary.trials] == [0, 1, 2]
    for trial in summary.trials:
        recorded = read_trial(trial.bag, common.n_joints, common.n_samples, common.dt)
        # the metrics carry the bag's counts, and the torque learned is what was applied
        assert dict(trial.metrics.counts) == recorded.quality.counts()
        assert recorded.quality.applied_from_efforts
        applied = recorded.commands[:, :-1] == recorded.data.torque[:, :-1]
        late_or_missing = recorded.quality.commands_late + recorded.quality.commands_missing
        assert int((~applied).sum()) <= late_or_missing
    rms = [t.metrics.true_load_rms[0] for t in summary.trials]
    assert rms[2] < rms[0], rms


def run_trials_rt(config: Path, run_dir: Path, support: Any) -> Any:
    """``run_trials --mode realtime`` for two iterations of the shared setting (SCHED_FIFO
    20 for joint_sim and the controller where permitted)."""
    from hilc_experiment.orchestrate import run_trials

    priority = 20 if support.ros.may_use_fifo(20) else 0
    hardening = {"realtime": {"priority": priority}}
    return run_trials(
        config,
        support.graph.SETTING,
        2,
        run_dir,
        mode="realtime",
        overrides={names.JOINT_SIM: hardening, names.CONTROLLER: hardening},
        timeout_s=support.graph.STEP_TIMEOUT_S,
    )
