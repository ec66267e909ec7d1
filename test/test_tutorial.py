"""docs/tutorial_double_mass.py, run as a user runs it: a new plant to a converged feedforward.

Theorem 1 sets the expectation. The tutorial computes sup |beta_r| (eq. 20) for the true
load inertia 1.5 against the nominal 1; the reference ILC alone contracts the error in
Q's band by at least that factor per iteration, so after K iterations its RMS is at most
``beta^K`` of the first (twice that, for the finite trial's edges), down to what Q does
not pass. The hybrid settings' torque ILC fades with gamma_u (eq. 32), so for them only
a converged, non-growing error is asserted.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import control as ct
import numpy as np
import pytest
import yaml

from hilc_core import (
    CommonParams,
    LTIController,
    ModelParams,
    ParameterFile,
    from_params,
    joint_models,
    make_controller,
    nominal_models,
)

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "tutorial_double_mass.py"
ITERATIONS = 10


@pytest.fixture(scope="module")
def summary(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    out = tmp_path_factory.mktemp("tutorial")
    run = subprocess.run(
        [sys.executable, str(SCRIPT), str(out), "--iterations", str(ITERATIONS)],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    # the public API warns about nothing in the tutorial (saturation, roll-off, trajectory)
    assert "Warning" not in run.stderr, run.stderr
    png = out / "double_mass.png"
    assert png.stat().st_size > 10_000
    data: dict[str, object] = json.loads((out / "summary.json").read_text())
    return data


def test_user_code_is_at_most_30_lines() -> None:
    text = SCRIPT.read_text()
    block = re.search(r"# --- user code begins\n(.*?)# --- user code ends", text, re.S)
    assert block is not None
    lines = [
        line
        for line in block.group(1).splitlines()
        if line.strip() and not line.strip().startswith("#")
    ]
    assert 10 < len(lines) <= 30
    # through the public API only: no submodule import, no dataclasses.replace workaround
    assert "import hilc_core as hc" in block.group(1)
    assert not re.search(r"hilc_core\.\w+|replace\(", block.group(1))


def test_reference_ilc_converges_as_theorem_1_bounds(summary: dict[str, object]) -> None:
    settings = summary["settings"]
    assert isinstance(settings, dict)
    beta = summary["beta_r_sup"]
    assert isinstance(beta, float)
    assert summary["closed_loop_stable"] is True
    assert beta < 1.0
    rms = settings["refilc_l"]["true_load_rms"]
    assert len(rms) == ITERATIONS + 1
    assert rms[-1] <= 2.0 * beta**ITERATIONS * rms[0]


@pytest.mark.parametrize("key", ["refilc_l+trqilc_m", "refilc_l+trqilc_l"])
def test_hybrid_settings_converge_without_growth(summary: dict[str, object], key: str) -> None:
    settings = summary["settings"]
    assert isinstance(settings, dict)
    rms = settings[key]["true_load_rms"]
    assert rms[-1] < 1e-2 * rms[0]
    assert rms[-1] <= 1.2 * min(rms)
    assert settings[key]["gamma_u"][0] == pytest.approx(1.0)
    assert all(not counts for counts in settings[key]["counts"])  # no torque limit hit


def test_transfer_functions_give_the_parameters_result(summary: dict[str, object]) -> None:
    """P̂mu, P̂lu as LTI objects (ZOH-discretized by from_lti) equal the physical path."""
    settings = summary["settings"]
    tf = summary["transfer_functions"]
    assert isinstance(settings, dict)
    assert isinstance(tf, dict)
    assert tf["true_load_rms"] == pytest.approx(settings[tf["setting"]]["true_load_rms"], rel=1e-6)


def test_tutorial_yaml_is_the_tutorial_plant(tmp_path: Path) -> None:
    """The YAML of docs/TUTORIAL.md describes the script's models and controller."""
    doc = (SCRIPT.parent / "TUTORIAL.md").read_text()
    block = re.search(r"```yaml\n(.*?)```", doc, re.S)
    assert block is not None
    section = yaml.safe_load(block.group(1))["/**"]["ros__parameters"]
    section.pop("trajectory")  # names a CSV file of the reader's
    config = Path(__file__).resolve().parents[1] / "config" / "hilc.yaml"
    path = ParameterFile.read(config).updated({"/**": section}).write(tmp_path / "c.yaml")
    common = from_params(CommonParams, ParameterFile.read(path).section("/**"))
    one = (1.0,)
    dm = ModelParams(gear_ratio=one, jm=one, jl=one, kj=(100.0,), dj=one, dm=one, dl=one)
    (got,) = nominal_models(common)
    want = joint_models(dm, common.dt)
    f = np.linspace(0.05, 24.0, 100)
    for a, b in ((got.pmu, want.pmu), (got.plu, want.plu)):
        np.testing.assert_allclose(a.frequency_response(f), b.frequency_response(f), rtol=1e-7)
    controller = make_controller(common.feedback, common.dt)
    assert isinstance(controller, LTIController)
    s = ct.tf("s")
    pid = ct.c2d((10 + 10 / s) * (s + 1) / (0.02 * s + 1), common.dt, "tustin")
    z = np.exp(2j * np.pi * f * common.dt)
    np.testing.assert_allclose(controller.transfer_function()(z), pid(z), rtol=1e-9)
