"""``identify`` end to end: one identification trial through the node graph, its bag fitted.

The trial runs through the real nodes (joint_sim, controller, recorder; the arrays
published by the tool in the learner's place) in lockstep, so its bag holds exactly the
arrays of the same trial run offline around the same simulator
(:func:`hilc_core.runner.run_trial`): the identified model must be the offline one, bit
for bit. The goals of issue 17 are checked on it too, with the tolerance of a 2-period
run (the goals are for 7: the benchmark bench/bench_identify.py measures those). The
console script is run as a process on the recorded bag, and refuses, with exit code 2
and a message, what is not an identification trial.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hilc_core.config import ConfigError, ParameterFile
from hilc_core.controller import FeedbackController
from hilc_core.identification import IdentificationResult, IdentTrial, design_excitation, identify
from hilc_core.ilc import Feedforward
from hilc_core.runner import run_trial
from hilc_experiment.config import HilcConfig
from hilc_experiment.identify import (
    METADATA_FILE,
    identified_model,
    main,
    read_identification_trial,
    record,
)
from hilc_ros.bag import read_trial, write_trial
from joint_sim.plant import JointSimulator

ROOT = Path(__file__).resolve().parents[1]
#: Two measured periods instead of seven, a shorter stop: a 9 s trial.
SHORT = {"identification": {"excitation": {"periods": 2, "stop": 1.0}}}
#: The goals of issue 17, relative errors (dj, dm: 25 %; Jm, Jl, kj: 5 %).
GOALS = {"jm": 0.05, "jl": 0.05, "kj": 0.05, "dj": 0.25, "dm": 0.25}
STEP_TIMEOUT_S = 60.0


def _config(directory: Path) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    return (
        ParameterFile.read(ROOT / "config" / "hilc.yaml")
        .updated(SHORT)
        .write(directory / "ident.yaml")
    )


@pytest.fixture(scope="module")
def identified(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, HilcConfig, IdentificationResult, list[str]]:
    base = tmp_path_factory.mktemp("identify")
    path = _config(base)
    config = HilcConfig.load(path)
    lines: list[str] = []
    result = identified_model(
        config, base / "work", true=config.sim.plant, timeout_s=STEP_TIMEOUT_S, say=lines.append
    )
    return path, config, result, lines


def _bag(identified: tuple[Path, HilcConfig, IdentificationResult, list[str]]) -> Path:
    return Path(identified[2].sources[0])


@pytest.mark.ros
@pytest.mark.slow
def test_the_graph_trial_is_the_offline_trial(
    identified: tuple[Path, HilcConfig, IdentificationResult, list[str]],
) -> None:
    _, config, result, lines = identified
    common, sim = config.common, config.sim
    excitation = design_excitation(config.identification.excitation, common.dt)
    controller = FeedbackController.from_params(common.feedback, common.dt)
    offline = run_trial(
        JointSimulator(common, sim), controller, excitation.feedforward(0, 1), sim.seed
    )
    trial, names = read_identification_trial(_bag(identified))
    assert names == common.joint_names
    assert np.array_equal(trial.torque, offline.data.torque)
    assert np.array_equal(trial.motor, offline.data.motor)
    assert np.array_equal(trial.load, offline.data.load)
    assert np.array_equal(trial.excitation, excitation.feedforward(0, 1).torque)
    expected = identify([IdentTrial.of_record(excitation, offline)], common.model.gear_ratio)
    for got, want in zip(result.rows(sim.plant), expected.rows(sim.plant), strict=True):
        assert got.value == pytest.approx(want.value, rel=1e-12)
        assert got.ci95 == pytest.approx(want.ci95, rel=1e-12)
    # progress was reported while it ran
    assert any(line.startswith("  recording: sample") for line in lines)
    assert any("predicted with the /** model" in line for line in lines)


@pytest.mark.ros
@pytest.mark.slow
def test_goals_through_the_graph(
    identified: tuple[Path, HilcConfig, IdentificationResult, list[str]],
) -> None:
    # Two periods average less than the goals' seven (the intervals are wider by about
    # sqrt(7/2)), yet the offline errors of 7 periods (under 0.1 % for Jm, Jl, kj, dj,
    # about 1 % for dm; docs/IDENTIFICATION.md) leave the goals' 5 % and 25 % far away.
    _, config, result, _ = identified
    for row in result.rows(config.sim.plant):
        assert row.error is not None
        assert abs(row.error) <= GOALS[row.name], row
        assert row.inside, row


@pytest.mark.ros
@pytest.mark.slow
def test_outputs_and_the_bag(
    identified: tuple[Path, HilcConfig, IdentificationResult, list[str]], tmp_path: Path
) -> None:
    path, config, result, _ = identified
    bag = _bag(identified)
    work = bag.parents[2]
    # the bag is a trial bag like any other, with its excitation's metadata beside it
    n = design_excitation(config.identification.excitation, config.common.dt).n_samples
    recorded = read_trial(bag, 1, n, config.common.dt, expected_trial_id=0)
    assert recorded.alignment.n_missing == 0
    meta = json.loads((bag / METADATA_FILE).read_text())
    assert meta["n_samples"] == n
    assert meta["excitation"]["periods"] == 2
    params = ParameterFile.read(work / "record" / "params.yaml")
    assert params.section("/**")["trajectory"]["duration"] == pytest.approx(n * config.common.dt)
    data = json.loads((work / "identified.json").read_text())
    assert [p["inside"] for p in data["parameters"]] == [True] * 5
    assert (work / "frf_joint1.png").read_bytes()[:4] == b"\x89PNG"
    model = ParameterFile.read(work / "identified_model.yaml").section("/**")["model"]
    assert model["jm"] == [pytest.approx(result.model.jm[0], rel=5e-6)]
    # the console script fits the same bag to the same model
    out = tmp_path / "cli"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "hilc_experiment.identify",
            "fit",
            str(bag),
            "--config",
            str(path),
            "--out",
            str(out),
            "--sim-config",
            str(path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "true 0.0005313" in done.stdout
    assert json.loads((out / "identified.json").read_text()) == data


def _cli_fit(
    bag: Path, config: Path, out: Path, capsys: pytest.CaptureFixture[str]
) -> tuple[int, str]:
    """The console script's ``fit`` in this process: its exit code and stderr."""
    code = main(["fit", str(bag), "--config", str(config), "--out", str(out)])
    return code, capsys.readouterr().err


@pytest.mark.ros
@pytest.mark.slow
def test_what_is_not_an_identification_trial_is_refused(
    identified: tuple[Path, HilcConfig, IdentificationResult, list[str]],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path, config, _, _ = identified
    bag = _bag(identified)
    # the metadata missing
    bare = tmp_path / "bare"
    shutil.copytree(bag, bare)
    (bare / METADATA_FILE).unlink()
    code, err = _cli_fit(bare, path, tmp_path / "out", capsys)
    assert code == 2
    assert (
        f"not an identification trial, or its excitation's metadata is missing: no {METADATA_FILE}"
        in err
    )
    # an ordinary trial's arrays (no ramp, a non-periodic torque) with the metadata
    n = design_excitation(config.identification.excitation, config.common.dt).n_samples
    rec = read_trial(bag, 1, n, config.common.dt)
    for name, ff, message in (
        (
            "not_a_ramp",
            Feedforward(0, np.zeros((1, n)), rec.feedforward.torque),
            "the recorded motor reference is not the ramp",
        ),
        (
            "not_periodic",
            Feedforward(
                0, rec.feedforward.motor_reference, rec.feedforward.torque * np.linspace(1, 2, n)
            ),
            "the feedforward torque does not repeat every 2000 samples",
        ),
    ):
        other = tmp_path / name
        write_trial(other, rec.data, ff, config.common.dt, config.common.joint_names)
        shutil.copy(bag / METADATA_FILE, other / METADATA_FILE)
        code, err = _cli_fit(other, path, tmp_path / "out", capsys)
        assert code == 2
        assert message in err, err
    # the metadata of another trial length
    meta = json.loads((bag / METADATA_FILE).read_text())
    meta["n_samples"] = 4300
    (bare / METADATA_FILE).write_text(json.dumps(meta))
    code, err = _cli_fit(bare, path, tmp_path / "out", capsys)
    assert code == 2
    assert "metadata of another trial" in err
    # no bag at all
    code, err = _cli_fit(tmp_path / "nothing", path, tmp_path / "out", capsys)
    assert code == 2
    assert "no such bag directory" in err


def test_a_design_predicted_to_break_a_limit_starts_no_node(tmp_path: Path) -> None:
    # At rest the motor reverses every cycle: refused before any process starts.
    path = (
        ParameterFile.read(_config(tmp_path))
        .updated({"identification": {"excitation": {"min_motor_velocity": 0.0}}})
        .write(tmp_path / "rest.yaml")
    )
    with pytest.raises(
        ConfigError, match=r"predicted with the /\*\* model breaks a limit .*reversed"
    ):
        record(HilcConfig.load(path), tmp_path / "run", say=lambda line: None)
    assert not (tmp_path / "run").exists()
