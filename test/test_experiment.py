"""The main job end to end on a shortened trajectory: real nodes, real bags, the report.

results.json must be complete, and its numbers must be the ones the bags give when
recomputed here independently (from the recorded encoders and ground truth, not through
the experiment's own analysis), and the ones the learner node logged while it ran.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from hilc_core.config import ParameterFile
from hilc_core.params import TrajectoryParams
from hilc_core.trajectory import desired_load
from hilc_experiment.experiment import run_experiment
from hilc_ros.bag import read_trial

ROOT = Path(__file__).resolve().parents[1]
ITERATIONS = 1
SETTINGS = ["refilc_l", "refilc_l+trqilc_m", "refilc_l+trqilc_l"]
TRAJECTORY = {"duration": 1.0, "move_starts": [0.1], "move_distances": [0.2]}


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    tmp = tmp_path_factory.mktemp("experiment")
    data = ParameterFile.read(ROOT / "config" / "hilc.yaml").to_mapping()
    data["/**"]["ros__parameters"]["trajectory"].update(TRAJECTORY)
    data.setdefault("experiment", {"ros__parameters": {}})["ros__parameters"].update(
        {"iterations": ITERATIONS, "settings": SETTINGS}
    )
    # a 9 s identification trial (two measured periods) for the identified case
    data["identification"]["ros__parameters"]["excitation"].update({"periods": 2, "stop": 1.0})
    config = tmp / "short.yaml"
    config.write_text(yaml.safe_dump(data))
    out = tmp / "report"
    lines: list[str] = []
    results = run_experiment(config, out, say=lines.append)
    assert any("report written" in line for line in lines)  # progress was shown
    return out, results


@pytest.mark.slow
@pytest.mark.ros
def test_results_json_is_complete(experiment: tuple[Path, dict]) -> None:
    out, results = experiment
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk == json.loads(json.dumps(results))
    assert on_disk["schema"] == "hilc.results/2"
    assert set(on_disk["cases"]) == {"accurate", "model_error", "identified"}
    # the identified case's nominal model is the identification's, beside the truth
    params = {(r["joint"], r["parameter"]): r for r in on_disk["identification"]["parameters"]}
    nominal = on_disk["cases"]["identified"]["nominal_model"]
    for name in ("jm", "jl", "kj", "dj", "dm"):
        row = params[("joint1", name)]
        assert nominal[name] == [row["value"]]
        assert (
            row["true"]
            == on_disk["config"]["parameters"]["joint_sim"]["ros__parameters"]["plant"][name][0]
        )
    fields = {
        "trial_id", "load_rms", "load_max", "true_load_rms", "true_load_max",
        "ep_rms", "gamma_u", "gamma_r", "counts", "source", "monitor", "aborted",
        "change_scale",
    }  # fmt: skip
    for case in on_disk["cases"].values():
        assert set(case["settings"]) == set(SETTINGS)
        assert set(case["initial"]) == fields
        for run in case["settings"].values():
            assert [m["trial_id"] for m in run["iterations"]] == list(range(ITERATIONS + 1))
            for m in run["iterations"]:
                assert set(m) == fields
                assert m["aborted"] == ""
                assert m["change_scale"] is None  # no change bound is configured
                figures = [
                    v
                    for k, v in m.items()
                    if k
                    not in ("trial_id", "counts", "source", "monitor", "aborted", "change_scale")
                ]
                assert all(math.isfinite(x) for v in figures for x in v)
    for key in ("config", "package_versions", "wall_time_s", "convergence", "quantization_floor"):
        assert key in on_disk
    # the robustness view: every setting and gain rule over its 30 iterations, offline
    rob = on_disk["robustness"]
    for group in ("settings", "gain_rules"):
        for run in rob[group].values():
            assert [m["trial_id"] for m in run["iterations"]] == list(range(rob["iterations"] + 1))
    assert set(rob["settings"]) == set(SETTINGS)
    assert on_disk["package_versions"]["rosbags"] != "not installed"
    for name in (
        "README.md", "fig4_trajectory.png", "load_error_accurate.png",
        "load_error_model_error.png", "model_following_accurate.png",
        "metrics_per_iteration.png", "fig6_beta.png",
    ):  # fmt: skip
        path = out / name
        assert path.stat().st_size > 0, name
        if name.endswith(".png"):
            assert path.read_bytes()[:4] == b"\x89PNG"
    readme = (out / "README.md").read_text()
    assert "| accurate nominal model | RefILC(L)+TrqILC(L) |" in readme
    assert "| identified nominal model | RefILC(L)+TrqILC(L) |" in readme
    assert "## Identified model" in readme
    assert (out / "identification" / "frf_joint1.png").read_bytes()[:4] == b"\x89PNG"
    # the README names exactly the plots the report holds
    plots = readme.split("## Plots", 1)[1].split("`results.json`", 1)[0]
    named = set(re.findall(r"`([^`]+\.png)`", plots))
    held = {p.relative_to(out).as_posix() for p in [*out.glob("*.png"), *out.glob("*/*.png")]}
    assert named == held


@pytest.mark.slow
@pytest.mark.ros
def test_results_match_the_bags_they_came_from(experiment: tuple[Path, dict]) -> None:
    _, results = experiment
    params = TrajectoryParams(duration=1.0, move_starts=(0.1,), move_distances=(0.2,))
    q_ld = desired_load(params, 1e-3, 1)[0]
    n = len(q_ld)
    for case in results["cases"].values():
        for run in case["settings"].values():
            bags = sorted((Path(run["run_dir"]) / "bags").glob("trial_*"))
            assert len(bags) == ITERATIONS + 1
            logged = [
                json.loads(line)
                for line in (Path(run["run_dir"]) / "learner" / "metrics.jsonl")
                .read_text()
                .splitlines()
            ]
            for i, (bag, m) in enumerate(zip(bags, run["iterations"], strict=True)):
                rec = read_trial(bag, 1, n, 1e-3, expected_trial_id=i)
                error = q_ld - rec.data.load[0]
                assert m["load_rms"][0] == pytest.approx(np.sqrt(np.mean(error**2)), rel=1e-12)
                assert m["load_max"][0] == pytest.approx(np.max(np.abs(error)), rel=1e-12)
                assert rec.true_load is not None
                true_error = q_ld - rec.true_load[0]
                assert m["true_load_rms"][0] == pytest.approx(
                    np.sqrt(np.mean(true_error**2)), rel=1e-12
                )
                # the learner node measured the same trial the same way while it ran
                node = next(x for x in logged if x["trial_id"] == i)
                assert node["load_rms"][0] == pytest.approx(m["load_rms"][0], rel=1e-12)
                assert node["gamma_u"][0] == pytest.approx(m["gamma_u"][0], rel=1e-12)
        # the initial run does not depend on the setting: every setting's trial 0 is the same
        firsts = {run["iterations"][0]["load_rms"][0] for run in case["settings"].values()}
        assert max(firsts) == pytest.approx(min(firsts), rel=1e-12)


def test_a_failed_setting_and_a_nan_are_null_with_a_reason(tmp_path: Path) -> None:
    """results.json and the README say what failed and why; the rest is reported."""
    from hilc_experiment import report

    good = {
        "trial_id": 1, "load_rms": [2e-5], "load_max": [5e-5], "true_load_rms": [math.nan],
        "true_load_max": None, "ep_rms": [0.0], "gamma_u": [1.0], "gamma_r": [1.0],
        "counts": {}, "source": "b",
    }  # fmt: skip
    results = {
        "iterations": 1,
        "mode": "lockstep",
        "wall_time_s": 1.0,
        "cases": {
            "accurate": {
                "initial": {**good, "trial_id": 0},
                "settings": {
                    "refilc_l": {"name": "RefILC(L)", "iterations": [good]},
                    "refilc_l+trqilc_l": None,
                },
            }
        },
        "nulls": {"cases.accurate.settings.refilc_l+trqilc_l": "RefILC(L)+TrqILC(L) failed: X"},
    }
    path = report.write_json(results, tmp_path / "results.json")
    on_disk = json.loads(path.read_text())
    assert on_disk["cases"]["accurate"]["settings"]["refilc_l+trqilc_l"] is None
    assert on_disk["cases"]["accurate"]["settings"]["refilc_l"]["iterations"][0][
        "true_load_rms"
    ] == [None]
    nulls = on_disk["nulls"]
    assert nulls["cases.accurate.settings.refilc_l+trqilc_l"].endswith("failed: X")
    assert (
        "not a finite number"
        in nulls["cases.accurate.settings.refilc_l.iterations[0].true_load_rms[0]"]
    )
    assert not list(tmp_path.glob(".*.tmp"))
    floor = report.Floor(2 * math.pi / 144_000)
    readme = report.write_readme(on_disk, floor, tmp_path / "README.md").read_text()
    assert "## Incomplete: what failed" in readme
    assert "RefILC(L)+TrqILC(L) failed: X" in readme
    assert "| accurate nominal model | RefILC(L)+TrqILC(L) | - | - | failed" in readme
    assert report.ranking(on_disk, "accurate") == ["refilc_l"]
