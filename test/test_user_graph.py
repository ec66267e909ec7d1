"""A user's plant through the node graph, configured from YAML only (issue 15).

The tutorial's double-mass servo (docs/TUTORIAL.md) as a parameter file: a CSV desired
trajectory, P̂mu and P̂lu as transfer functions, the filtered PID as an LTI controller,
20 ms sampling; joint_sim simulates the true plant (Jl = 1.5, its nonlinear effects off,
quantized encoders). Lockstep is deterministic, so the graph must equal the offline runner
around the same simulator with the objects the same configuration builds (the node's
controller is the offline one), to the 1e-9 of test_graph.py; and it must learn.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hilc_experiment.orchestrate import run_trials
from hilc_ros.bag import read_trial
from hilc_ros.learner import LearnerParams
from hilc_ros.protocol import names
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator

from hilc_core import ParameterFile, make_controller, make_learner, run_setting

pytestmark = [pytest.mark.ros, pytest.mark.slow]  # about 30 s: four processes, 3 trials

CONFIG = Path(__file__).resolve().parents[1] / "config" / "hilc.yaml"
FIELDS = ("load_rms", "load_max", "true_load_rms", "true_load_max", "ep_rms", "gamma_u", "gamma_r")
ITERATIONS = 2
DT = 0.02
ONE = [1.0]


def _config(directory: Path) -> Path:
    t = np.arange(0.0, 6.0, DT)
    x = np.clip((t - 1.0) / 2.0, 0.0, 1.0)
    q = 0.5 * x**4 * (35 - 84 * x + 70 * x**2 - 20 * x**3)
    csv = directory / "double_mass.csv"
    csv.write_text(
        "t,joint1\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(t, q, strict=True))
    )
    physical = {"gear_ratio": ONE, "jm": ONE, "jl": ONE, "kj": [100.0], "dj": ONE}
    physical |= {"dm": ONE, "dl": ONE}
    common = {
        "dt": DT,
        "trajectory": {"source": "csv", "csv_path": str(csv)},
        "model": physical,
        "model_lti": {
            "pmu_num": [1.0, 2.0, 100.0],
            "pmu_den": [1.0, 4.0, 203.0, 200.0, 0.0],
            "plu_num": [1.0, 100.0],
            "plu_den": [1.0, 4.0, 203.0, 200.0, 0.0],
            "continuous": True,
        },
        "feedback": {
            "form": "lti",
            "num": [10.0, 20.0, 10.0],
            "den": [0.02, 1.0, 0.0],
            "continuous": True,
            "method": "tustin",
            "torque_limit": [1000.0],
        },
    }
    sim = {
        "plant": physical | {"jl": [1.5]},
        "torque_limit": [1000.0],
        "friction": {"enabled": False},
        "transmission_error": {"enabled": False},
        "motor_disturbance": {"enabled": False},
        "spring_rig": {"enabled": False},
    }
    learner = {"ilc": {"q_cutoff_hz": 5.0, "start_ramp": 0.5, "extension": 300}}
    sections = {"/**": common, names.JOINT_SIM: sim, names.LEARNER: learner}
    return ParameterFile.read(CONFIG).updated(sections).write(directory / "double_mass.yaml")


def test_double_mass_from_yaml_through_the_graph(tmp_path: Path) -> None:
    config = _config(tmp_path)
    summary = run_trials(config, "refilc_l", ITERATIONS, tmp_path / "run", timeout_s=60.0)
    file = ParameterFile.read(config)
    common, sim = file.node_config(names.JOINT_SIM, SimParams)
    _common, params = file.node_config(names.LEARNER, LearnerParams)
    assert common.n_samples == 300  # the CSV's samples (it starts at rest: no lead-in)
    learner = make_learner(
        common, params.ilc.__class__(**{**params.ilc.__dict__, "setting": "refilc_l"})
    )
    controller = make_controller(common.feedback, common.dt, common.n_joints)
    offline = run_setting(
        JointSimulator(common, sim), learner, controller, ITERATIONS, keep_records=True
    )
    graph = summary.metrics
    assert len(graph) == len(offline.metrics) == ITERATIONS + 1
    for k, (g, o) in enumerate(zip(graph, offline.metrics, strict=True)):
        rec = read_trial(summary.bags[k], common.n_joints, common.n_samples, common.dt)
        for name in ("motor", "load", "torque"):
            got, want = getattr(rec.data, name), getattr(offline.records[k].data, name)
            bad = np.flatnonzero(~np.isclose(got, want, rtol=0, atol=1e-12).all(axis=0))
            assert not len(bad), f"trial {k} {name}: first differs at sample {bad[0]}"
        for name in FIELDS:
            np.testing.assert_allclose(
                getattr(g, name), getattr(o, name), rtol=1e-9, atol=0, err_msg=name
            )
    # Theorem 1 (sup |beta_r| = 0.44 for this plant, docs/TUTORIAL.md): at least a factor
    # 0.44 per iteration, with a factor 2 for the trial's edges, down to the load
    # encoder's quantization (one count = 4.4e-5 rad, RMS count/sqrt(12) = 1.3e-5 rad)
    rms = [m.true_load_rms[0] for m in graph]
    assert rms[-1] <= max(2.0 * 0.44**ITERATIONS * rms[0], 2 * 1.3e-5), rms
