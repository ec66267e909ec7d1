"""A 6-joint arm of different joints (config/arm6.yaml) through the library and the graph.

With ``gain_scope: joint`` nothing couples the joints: the learner's filters, gains and
updates, the controller and the simulator act on each joint alone, so every joint of a
6-joint run must equal the one-joint run of that joint's parameters. Lockstep is
deterministic and the one-joint and batched paths compute the same operations on the
same numbers, so the comparison is exact (to the bag's float64, i.e. bit for bit) for
the signals, and to 1e-12 relative for the metrics (sums taken in another order).

* offline: :func:`hilc_core.runner.run_setting` around one 6-joint
  :class:`~joint_sim.plant.JointSimulator` against six one-joint runs;
* through the graph: joint_sim, controller, recorder and learner as processes in
  lockstep, two trials, against the same six one-joint offline runs.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hilc_core.config import ParameterFile
from hilc_core.ilc import make_learner
from hilc_core.metrics import TrialMetrics
from hilc_core.runner import RunResult, run_setting
from hilc_ros.learner import LearnerParams
from hilc_ros.protocol import names
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator

ARM6 = Path(__file__).resolve().parents[1] / "config" / "arm6.yaml"
N_JOINTS = 6
#: Metrics compared per joint (each a list, one entry per joint).
FIELDS = ("load_rms", "load_max", "true_load_rms", "true_load_max", "ep_rms", "gamma_u", "gamma_r")
#: Metrics are sums over a trial: the same numbers summed in the same order, but numpy's
#: pairwise summation over a (6, n) array and a (1, n) one may group them differently.
METRICS_RTOL = 1e-12
ITERATIONS = 1


def _one_joint(config: Path, joint: int, directory: Path) -> Path:
    """The parameter file of joint ``joint`` alone: every per-joint list cut to its entry."""
    data = ParameterFile.read(config).to_mapping()

    def cut(node: Any) -> Any:
        if isinstance(node, dict):
            return {k: cut(v) for k, v in node.items()}
        if isinstance(node, list) and len(node) == N_JOINTS:
            return [copy.deepcopy(node[joint])]
        return node

    one = {
        section: cut(body) for section, body in data.items() if section in ("/**", names.JOINT_SIM)
    }
    one.update({k: v for k, v in data.items() if k not in one})
    directory.mkdir(parents=True, exist_ok=True)
    return ParameterFile(one).write(directory / f"joint{joint + 1}.yaml")


def _offline(config: Path) -> tuple[RunResult, int]:
    file = ParameterFile.read(config)
    common, sim = file.node_config(names.JOINT_SIM, SimParams)
    _, learner_params = file.node_config(names.LEARNER, LearnerParams)
    learner = make_learner(common, learner_params.ilc)
    result = run_setting(
        JointSimulator(common, sim), learner, common.feedback, ITERATIONS, keep_records=True
    )
    return result, common.n_joints


def _assert_joint_equals(got: TrialMetrics, joint: int, want: TrialMetrics) -> None:
    for name in FIELDS:
        np.testing.assert_allclose(
            getattr(got, name)[joint],
            getattr(want, name)[0],
            rtol=METRICS_RTOL,
            atol=0,
            err_msg=f"trial {got.trial_id} joint {joint + 1}: {name}",
        )


@pytest.fixture
def arm6_short(short_config: Callable[..., Path], tmp_path: Path) -> Path:
    """config/arm6.yaml with the tests' short trial (one 0.1 rad move in 0.6 s)."""
    return short_config(tmp_path / "arm6", base=ARM6, name="arm6.yaml")


@pytest.fixture
def single_runs(arm6_short: Path, tmp_path: Path) -> list[RunResult]:
    """Each joint's one-joint offline run."""
    runs = []
    for j in range(N_JOINTS):
        result, n = _offline(_one_joint(arm6_short, j, tmp_path / "single"))
        assert n == 1
        runs.append(result)
    return runs


def test_the_joints_differ(single_runs: list[RunResult]) -> None:
    """Six different joints (not one joint six times): their trial-0 errors differ."""
    first = [r.metrics[0].load_rms[0] for r in single_runs]
    assert len({round(v / min(first), 3) for v in first}) == N_JOINTS, first


def test_six_joints_offline_equal_their_one_joint_runs(
    arm6_short: Path, single_runs: list[RunResult]
) -> None:
    six, n = _offline(arm6_short)
    assert n == N_JOINTS
    for k in range(ITERATIONS + 1):
        for j, single in enumerate(single_runs):
            for name in ("motor", "load", "torque"):
                got = getattr(six.records[k].data, name)[j]
                want = getattr(single.records[k].data, name)[0]
                np.testing.assert_array_equal(got, want, err_msg=f"trial {k} joint {j + 1} {name}")
            _assert_joint_equals(six.metrics[k], j, single.metrics[k])
    # learning happened on every joint
    assert np.all(np.asarray(six.metrics[-1].load_rms) < np.asarray(six.metrics[0].load_rms))


@pytest.mark.slow  # some 30 s: four node processes, two trials of six joints
def test_six_joints_through_the_graph_equal_their_one_joint_runs(
    arm6_short: Path, single_runs: list[RunResult], tmp_path: Path, support: Any
) -> None:
    from hilc_experiment.orchestrate import run_trials
    from hilc_ros.bag import read_trial

    summary = run_trials(
        arm6_short,
        "refilc_l+trqilc_l",
        ITERATIONS,
        tmp_path / "run",
        timeout_s=support.graph.STEP_TIMEOUT_S,
    )
    assert summary.exit_codes == {"joint_sim": 0, "controller": 0, "recorder": 0, "learner": 0}
    common, _ = ParameterFile.read(arm6_short).node_config(names.JOINT_SIM, SimParams)
    assert len(summary.metrics) == ITERATIONS + 1
    for k, metrics in enumerate(summary.metrics):
        rec = read_trial(summary.bags[k], N_JOINTS, common.n_samples, common.dt)
        for j, single in enumerate(single_runs):
            for name in ("motor", "load", "torque"):
                got = getattr(rec.data, name)[j]
                want = getattr(single.records[k].data, name)[0]
                np.testing.assert_array_equal(got, want, err_msg=f"trial {k} joint {j + 1} {name}")
            _assert_joint_equals(metrics, j, single.metrics[k])
    assert np.all(
        np.asarray(summary.metrics[-1].load_rms) < np.asarray(summary.metrics[0].load_rms)
    )
