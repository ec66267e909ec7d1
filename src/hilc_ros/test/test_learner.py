"""The learner: its persisted state, the ``learner`` node and the ``learner_replay`` CLI.

The node and CLI tests use the bags of the session's shared lockstep run
(the ``shared_run`` fixture) and bad bags derived from them: a bag without the load
topic, truncated bags (half the messages; a storage file cut in half), another trial's
bag. Each must give a clear error with the state unchanged and nothing published, and
the node must keep running and learn from the next good bag.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hilc_core.config import ParameterFile
from hilc_core.controller import FeedbackController
from hilc_core.gaps import GapPolicy
from hilc_core.ilc import (
    Feedforward,
    ILCParams,
    LearnerState,
    feedforward,
    initial_state,
    make_learner,
    update,
)
from hilc_core.metrics import TrialMetrics
from hilc_core.monitor import MonitorEvent
from hilc_core.params import CommonParams, TrajectoryParams
from hilc_core.runner import run_trial
from hilc_experiment.orchestrate import find_executable
from hilc_ros.bag import BagError, read_trial, write_trial
from hilc_ros.learner import LearnerParams, LearnerSession
from hilc_ros.learner.state import (
    STATE_FILE,
    StateError,
    StateLock,
    append_metrics,
    arrays_file,
    config_hash,
    load_state,
    read_metrics,
    reconcile_metrics,
    save_state,
)
from hilc_ros.protocol import names
from hilc_ros.protocol.network import configure_ros_network
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator

LOAD_TOPIC = "/" + names.LOAD_ENCODER
#: diagnostic_msgs/DiagnosticStatus levels.
OK, ERROR = 0, 2


def _env() -> dict[str, str]:
    """The environment of a child node: this session's domain, DDS on loopback."""
    return dict(configure_ros_network(env=dict(os.environ)))


# ---------------------------------------------------------------------------- state files
def _state(next_id: int, n: int = 5, seed: int = 0, ep1: bool = True) -> LearnerState:
    rng = np.random.default_rng(seed)
    return LearnerState(
        next_id,
        rng.standard_normal((2, n)),
        rng.standard_normal((2, n)),
        rng.random(2) if ep1 else None,
    )


def _metrics(trial_id: int) -> TrialMetrics:
    return TrialMetrics(
        trial_id=trial_id,
        load_rms=(1e-4 / 3, 2e-4),
        load_max=(3e-4, 4e-4),
        true_load_rms=None,
        true_load_max=None,
        ep_rms=(0.1, 0.2),
        gamma_u=(1.0, 1.0),
        gamma_r=(0.5, 0.5),
        counts={"samples_lost": 0, "commands_late": 0},
        source=f"/bags/trial_{trial_id}",
    )


def test_state_round_trip_is_exact(tmp_path: Path) -> None:
    for ep1 in (True, False):
        state = _state(3, ep1=ep1)
        d = tmp_path / f"ep1_{ep1}"
        save_state(
            d,
            state,
            config_hash="abc",
            setting="refilc_l",
            processed_bags=["/b/0", "/b/1", "/b/2"],
            last_metrics=_metrics(2),
        )
        got = load_state(d, "abc")
        assert got is not None
        assert got.state.next_trial_id == 3
        np.testing.assert_array_equal(got.state.r_q, state.r_q)
        np.testing.assert_array_equal(got.state.tau_nl, state.tau_nl)
        if ep1:
            np.testing.assert_array_equal(got.state.ep1_norm_sq, state.ep1_norm_sq)
        else:
            assert got.state.ep1_norm_sq is None
        assert got.processed_bags == ("/b/0", "/b/1", "/b/2")
        assert got.last_metrics == _metrics(2)
        # no temporary file is left behind by the atomic writes
        assert not [p for p in d.iterdir() if p.name.endswith(".tmp")]


def test_monitor_record_round_trips_and_format_1_is_refused(tmp_path: Path) -> None:
    """State format 2 keeps the divergence monitor's record exactly; a format-1 state (no
    record) is refused with a message that says so."""
    base = _state(6)
    rng = np.random.default_rng(1)
    event = MonitorEvent(5, "fallback", 3.2e-5, 2, 2.1e-5, 9.6)
    state = dataclasses.replace(
        base,
        history=(4e-4, 1.9e-4, 2.1e-5, 2.5e-5, 2.9e-5, 3.2e-5),
        since=6,
        best_trial=2,
        best_r_q=rng.standard_normal((2, 5)),
        best_tau_nl=rng.standard_normal((2, 5)),
        narrowed=True,
        events=(event,),
    )
    save_state(
        tmp_path, state, config_hash="abc", setting="x", processed_bags=[], last_metrics=None
    )
    got = load_state(tmp_path, "abc")
    assert got is not None
    for name in ("history", "since", "best_trial", "narrowed", "frozen", "events"):
        assert getattr(got.state, name) == getattr(state, name), name
    assert got.state.best_rms == 2.1e-5
    np.testing.assert_array_equal(got.state.best_r_q, state.best_r_q)
    np.testing.assert_array_equal(got.state.best_tau_nl, state.best_tau_nl)
    meta = json.loads((tmp_path / STATE_FILE).read_text())
    meta["format"] = 1
    del meta["monitor"]
    (tmp_path / STATE_FILE).write_text(json.dumps(meta))
    with pytest.raises(StateError, match=r"format 2, got 1 .*before the divergence monitor"):
        load_state(tmp_path, "abc")


def test_no_state_yet_is_none(tmp_path: Path) -> None:
    assert load_state(tmp_path, "abc") is None


def test_state_of_another_configuration_is_refused(tmp_path: Path) -> None:
    common = CommonParams()
    mine = config_hash(common, ILCParams())
    other = config_hash(common, ILCParams(q_cutoff_hz=20.0))
    assert mine != other
    assert config_hash(common, ILCParams()) == mine  # deterministic
    save_state(
        tmp_path, _state(1), config_hash=other, setting="x", processed_bags=[], last_metrics=None
    )
    with pytest.raises(StateError, match="another configuration") as err:
        load_state(tmp_path, mine)
    assert other in str(err.value)
    assert mine in str(err.value)


def test_corrupt_arrays_are_refused(tmp_path: Path) -> None:
    save_state(
        tmp_path, _state(2), config_hash="h", setting="x", processed_bags=[], last_metrics=None
    )
    npz = tmp_path / arrays_file(2)
    npz.write_bytes(npz.read_bytes()[:-10])
    with pytest.raises(StateError, match="SHA-256"):
        load_state(tmp_path, "h")


def test_a_new_state_commits_only_with_its_sidecar(tmp_path: Path) -> None:
    """Until state.json names the new arrays file, the old state is the state."""
    save_state(
        tmp_path, _state(1), config_hash="h", setting="x", processed_bags=[], last_metrics=None
    )
    committed = (tmp_path / STATE_FILE).read_bytes()
    save_state(
        tmp_path,
        _state(2, seed=1),
        config_hash="h",
        setting="x",
        processed_bags=[],
        last_metrics=None,
    )
    # a crash after the arrays file, before the sidecar: the sidecar still names state 1
    (tmp_path / STATE_FILE).write_bytes(committed)
    got = load_state(tmp_path, "h")
    assert got is not None
    assert got.state.next_trial_id == 1
    np.testing.assert_array_equal(got.state.r_q, _state(1).r_q)


def test_state_dir_is_used_by_one_learner_at_a_time(tmp_path: Path) -> None:
    first = StateLock(tmp_path)
    try:
        with pytest.raises(StateError, match="in use by another process"):
            StateLock(tmp_path)
    finally:
        first.release()
    second = StateLock(tmp_path)  # released: usable again
    second.release()


def test_metrics_lines_round_trip_and_reconcile(tmp_path: Path) -> None:
    path = tmp_path / "metrics.jsonl"
    append_metrics(path, _metrics(0))
    append_metrics(path, _metrics(1))
    assert read_metrics(path) == [_metrics(0), _metrics(1)]
    # a crash mid-write of trial 2's line: the partial line is cut, the state's copy restored
    with path.open("a") as f:
        f.write('{"trial_id": 2, "bag": "/b')
    assert read_metrics(path) == [_metrics(0), _metrics(1)]
    assert reconcile_metrics(path, _metrics(2))
    assert read_metrics(path) == [_metrics(0), _metrics(1), _metrics(2)]
    assert not reconcile_metrics(path, _metrics(2))  # already there: nothing appended
    assert len(path.read_text().splitlines()) == 3


# ---------------------------------------------------------------------------- the session
SHORT = TrajectoryParams(duration=0.6, move_starts=(0.05,), move_distances=(0.1,))


def _session_config(state_dir: Path) -> tuple[CommonParams, LearnerParams]:
    common = CommonParams(trajectory=SHORT)
    return common, LearnerParams(
        state_dir=str(state_dir), ilc=ILCParams(start_ramp=0.04, extension=300)
    )


def _run_and_write(session: LearnerSession, plant: JointSimulator, bag: Path, **kw: Any) -> Path:
    """Run the session's awaited trial offline and write its bag as the recorder would."""
    common = session.common
    controller = FeedbackController.from_params(common.feedback, common.dt)
    ff = session.feedforward()
    record = run_trial(plant, controller, ff)
    return write_trial(
        bag,
        record.data,
        kw.pop("feedforward", ff),
        common.dt,
        common.joint_names,
        true_motor=record.true_load,
        true_load=record.true_load,
        **kw,
    )


def test_session_equals_the_core_update_and_survives_a_restart(
    tmp_path: Path, support: Any
) -> None:
    """Learning from bags = hilc_core.ilc.update on the same arrays; a reopened session
    continues with the persisted state and refuses what it must refuse."""
    common, params = _session_config(tmp_path / "state")
    plant = JointSimulator(common, SimParams())
    session = LearnerSession(common, params, log=lambda _text: None)
    learner, state = session.learner, session.state
    try:
        for k in range(2):
            bag = _run_and_write(session, plant, tmp_path / f"trial_{k}")
            recorded = read_trial(bag, 1, common.n_samples, common.dt)
            ff, state, diag = update(recorded.data, state, learner)
            step = session.process(bag)
            np.testing.assert_array_equal(step.state.r_q, state.r_q)
            np.testing.assert_array_equal(step.state.tau_nl, state.tau_nl)
            np.testing.assert_array_equal(step.feedforward.torque, ff.torque)
            assert step.metrics.load_rms == tuple(diag.load_rms.tolist())
            assert step.metrics.counts == dict.fromkeys(recorded.quality.counts(), 0)
            true_error = learner.q_ld[:, : common.n_samples] - recorded.true_load
            assert step.metrics.true_load_max == tuple(np.max(np.abs(true_error), axis=-1).tolist())
        with pytest.raises(StateError, match="in use by another process"):
            LearnerSession(common, params)
    finally:
        session.close()
    reopened = LearnerSession(common, params, log=lambda _text: None)
    try:
        assert reopened.next_trial_id == 2
        np.testing.assert_array_equal(reopened.state.tau_nl, state.tau_nl)
        assert reopened.already_processed(tmp_path / "trial_1")
        # a trial that ran with other arrays than the learner made for it is refused
        ff = reopened.feedforward()
        stale = Feedforward(ff.trial_id, ff.motor_reference, ff.torque + 1e-6)
        bag = _run_and_write(reopened, plant, tmp_path / "stale", feedforward=stale)
        before = support.bags.dir_snapshot(tmp_path / "state")
        with pytest.raises(ValueError, match="other arrays than the learner made"):
            reopened.process(bag)
        assert support.bags.dir_snapshot(tmp_path / "state") == before
        assert reopened.next_trial_id == 2
    finally:
        reopened.close()
    # another configuration's learner refuses this state directory
    other = LearnerParams(state_dir=params.state_dir, ilc=ILCParams(setting="refilc_l"))
    with pytest.raises(StateError, match="another configuration"):
        LearnerSession(common, other)


def test_the_learner_reads_each_bag_under_its_configured_gap_policy(tmp_path: Path) -> None:
    """``learner.gaps`` is the policy the session reads with: 12 single load samples
    missing of 600 (2 %) refuse the bag under the default (1 %), state untouched; a
    learner configured for 5 % learns from the same bag and counts the 12."""
    common, params = _session_config(tmp_path / "state")
    plant = JointSimulator(common, SimParams())
    holes = set(range(100, 580, 40))
    assert len(holes) == 12
    kept = [k for k in range(common.n_samples) if k not in holes]
    session = LearnerSession(common, params, log=lambda _text: None)
    try:
        bag = _run_and_write(
            session, plant, tmp_path / "trial_0", samples={names.LOAD_ENCODER: kept}
        )
        with pytest.raises(BagError, match=r"2\.00 % of the samples, at most 1 % are repaired"):
            session.process(bag)
        assert session.next_trial_id == 0
    finally:
        session.close()
    looser = dataclasses.replace(params, gaps=GapPolicy(max_fraction=0.05))
    session = LearnerSession(common, looser, log=lambda _text: None)
    try:
        step = session.process(bag)
        assert step.metrics.counts["samples_lost"] == 12
        assert session.next_trial_id == 1
    finally:
        session.close()


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="session")
def bad_bags(
    shared_run: Any, support: Any, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Path]:
    """Bad variants of trial 0's bag, each under a path of its own."""
    bags = shared_run.summary.bags
    d = tmp_path_factory.mktemp("bad_bags")
    return {
        "no load topic": support.bags.rewrite_bag(
            bags[0], d / "no_load", lambda topic, i, n: topic != LOAD_TOPIC
        ),
        "half the messages": support.bags.rewrite_bag(
            bags[0], d / "half", lambda topic, i, n: i < n // 2
        ),
        "storage file cut": support.bags.cut_storage_file(bags[0], d / "cut"),
        "another trial": support.bags.copy_bag(bags[1], d / "trial_1_copy"),
    }


#: What each bad bag's error must mention (besides the bag's path).
EXPECTED_ERROR = {
    "no load topic": "load_encoder",
    "half the messages": "sample",
    "storage file cut": "",
    "another trial": "trial",
}


def _learner_config(shared: Any) -> tuple[CommonParams, ILCParams]:
    common, params = ParameterFile.read(shared.config).node_config(names.LEARNER, LearnerParams)
    return common, params.ilc


# ---------------------------------------------------------------------------- the node
def test_node_refuses_bad_bags_keeps_state_and_keeps_running(
    shared_run: Any,
    bad_bags: dict[str, Path],
    tmp_path: Path,
    support: Any,
) -> None:
    shared = shared_run
    from hilc_experiment.orchestrate import NodeProcess, stop_processes

    state_dir = tmp_path / "state"
    params = support.graph.learner_config(tmp_path / "cfg", state_dir)
    log = tmp_path / "learner.log"
    node = NodeProcess("learner", params, log, _env())
    probe = support.graph.Probe()
    try:
        node.start()
        # The first array follows the node's start-up (imports, the learner's design).
        first = probe.spin_until(
            lambda: len(probe.next_trials) == 1, timeout=support.ros.STARTUP_TIMEOUT
        )
        assert first, node.log_tail()
        assert probe.next_trials[0].trial_id == 0
        before = support.bags.dir_snapshot(state_dir)
        for what, bag in bad_bags.items():
            probe.announce(bag)
            assert probe.wait_for_log(log, f"cannot learn from {bag}"), (what, node.log_tail())
            line = next(x for x in log.read_text().splitlines() if f"cannot learn from {bag}" in x)
            assert EXPECTED_ERROR[what] in line, (what, line)
            assert "State unchanged (still awaiting trial 0)" in line
            probe.spin_for(0.3)
            assert node.poll() is None, f"{what}: the learner died:\n{node.log_tail()}"
            assert len(probe.next_trials) == 1, f"{what}: the learner published"
            assert support.bags.dir_snapshot(state_dir) == before, f"{what}: the state changed"
            # the learner says so on /diagnostics: ERROR (it cannot do its job), with why
            assert probe.spin_until(
                lambda bag=bag: (
                    probe.learner_status is not None
                    and probe.learner_status[0] == ERROR
                    and str(bag) in probe.learner_status[1]
                )
            ), (what, probe.learner_status)

        # the genuine bag of trial 0 is learned from: next_trial 1, the run's own arrays
        good = shared.summary.bags[0]
        probe.announce(good)
        assert probe.spin_until(lambda: len(probe.next_trials) == 2), node.log_tail()
        published = probe.next_trials[1]
        assert published.trial_id == 1
        assert probe.spin_until(lambda: probe.learner_status == (OK, "awaiting trial 1"))
        common, _ilc = _learner_config(shared)
        ran = read_trial(
            shared.summary.bags[1], common.n_joints, common.n_samples, common.dt
        ).feedforward
        np.testing.assert_allclose(
            published.motor_reference, ran.motor_reference, rtol=0, atol=1e-12
        )
        np.testing.assert_allclose(published.torque, ran.torque, rtol=0, atol=1e-12)

        # the same path again: already learned from, ignored
        probe.announce(good)
        assert probe.wait_for_log(log, f"already learned from {Path(good).resolve()}")
        probe.spin_for(0.3)
        assert len(probe.next_trials) == 2
    finally:
        probe.close()
        codes = stop_processes([node])
    assert codes["learner"] == (0, "SIGINT"), node.log_tail()


def _learner_refuses(params: Path) -> subprocess.CompletedProcess[str]:
    """Start the learner node with ``params``; it must exit with the configuration code."""
    out = subprocess.run(
        [str(find_executable("learner")), "--ros-args", "--params-file", str(params)],
        capture_output=True,
        text=True,
        timeout=60,
        env=_env(),
    )
    assert out.returncode == 2, out.stdout + out.stderr
    return out


def test_invalid_learner_parameter_exits_naming_it(tmp_path: Path, support: Any) -> None:
    params = support.graph.learner_config(tmp_path / "cfg", tmp_path / "state", ilc={"q_order": 0})
    out = _learner_refuses(params)
    assert "ilc.q_order" in out.stderr
    assert "expected an integer in [1, 12], got 0" in out.stderr


def test_state_of_another_setting_makes_the_node_exit(
    shared_run: Any, tmp_path: Path, support: Any
) -> None:
    state_dir = tmp_path / "state"
    shutil.copytree(shared_run.summary.state_dir, state_dir)
    params = support.graph.learner_config(tmp_path / "cfg", state_dir, ilc={"setting": "refilc_l"})
    out = _learner_refuses(params)
    assert "learned under another configuration" in out.stderr
    assert "refilc_l+trqilc_l" in out.stderr  # the setting the state was learned with


# ---------------------------------------------------------------------------- the CLI
@dataclass(frozen=True)
class Replayed:
    """Exit code and output of one ``learner_replay`` run."""

    returncode: int
    stdout: str
    stderr: str


def _replay(capsys: pytest.CaptureFixture[str], *argv: str | Path) -> Replayed:
    """``learner_replay`` run in-process: its ``main`` is the console script's, and the
    process start (seconds of imports) is paid once, not per bag. The console script
    itself runs in test_graph's replay test."""
    from hilc_experiment.replay import main

    capsys.readouterr()
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return Replayed(code, out.out, out.err)


def _replay_bags(
    capsys: pytest.CaptureFixture[str], config: Path, state_dir: Path, *bags: Path
) -> Replayed:
    return _replay(capsys, "--config", config, "--state-dir", state_dir, *bags)


def test_replay_refuses_bad_bags_with_the_message(
    shared_run: Any,
    bad_bags: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    for what, bag in bad_bags.items():
        state_dir = tmp_path / what.replace(" ", "_")
        out = _replay_bags(capsys, shared_run.config, state_dir, bag)
        assert out.returncode == 1, (what, out.stdout, out.stderr)
        assert f"learner_replay: {bag}:" in out.stderr, (what, out.stderr)
        assert EXPECTED_ERROR[what] in out.stderr, (what, out.stderr)
        assert "state unchanged: still awaiting trial 0" in out.stderr
        assert not (state_dir / STATE_FILE).exists(), what


def test_replay_stops_at_a_bad_bag_keeping_the_good_ones(
    shared_run: Any,
    bad_bags: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    shared = shared_run
    bags = shared.summary.bags
    state_dir = tmp_path / "state"
    out = _replay_bags(
        capsys, shared.config, state_dir, bags[0], bad_bags["storage file cut"], bags[1]
    )
    assert out.returncode == 1
    assert "still awaiting trial 1" in out.stderr
    common, ilc = _learner_config(shared)
    persisted = load_state(state_dir, config_hash(common, ilc))
    assert persisted is not None
    assert persisted.state.next_trial_id == 1
    assert [m.trial_id for m in read_metrics(state_dir / "metrics.jsonl")] == [0]
    # resumed with the same bags: trial 0 is skipped, trial 1 learned
    out = _replay_bags(capsys, shared.config, state_dir, bags[0], bags[1])
    assert out.returncode == 0, out.stderr
    assert "already learned from; skipped" in out.stdout
    assert [m.trial_id for m in read_metrics(state_dir / "metrics.jsonl")] == [0, 1]


def test_replay_needs_a_valid_configuration(
    shared_run: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = shared_run.summary.bags[0]
    out = _replay(capsys, "--config", shared_run.config, "--set", "ilc.setting=bogus", bag)
    assert out.returncode == 2
    assert "ilc.setting" in out.stderr
    assert "bogus" in out.stderr
    out = _replay(capsys, "--config", tmp_path / "missing.yaml", bag)
    assert out.returncode == 2
    assert "missing.yaml: cannot read parameter file" in out.stderr


def test_feedforward_of_the_persisted_states_matches_the_bags(shared_run: Any) -> None:
    """Each persisted state's arrays are what the next trial ran with (recorded in its bag)."""
    shared = shared_run
    common, ilc = _learner_config(shared)
    learner = make_learner(common, ilc)
    state_dir = shared.summary.state_dir
    for k, bag in enumerate(shared.summary.bags):
        if k == 0:
            state = initial_state(learner)  # never persisted: nothing learned yet
        else:
            with np.load(state_dir / arrays_file(k)) as data:
                state = LearnerState(k, data["r_q"], data["tau_nl"], None)
        ran = read_trial(bag, common.n_joints, common.n_samples, common.dt).feedforward
        mine = feedforward(learner, state)
        assert ran.trial_id == k
        np.testing.assert_array_equal(ran.motor_reference, mine.motor_reference)
        np.testing.assert_array_equal(ran.torque, mine.torque)
    meta = json.loads((state_dir / "state.json").read_text())
    assert meta["next_trial_id"] == len(shared.summary.bags)
    assert meta["processed_bags"] == [str(Path(b).resolve()) for b in shared.summary.bags]
