"""The main job: the paper's experiment through the ROS 2 node graph, and its report.

Three cases (the nominal model accurate, 15 % off in the dynamic parameters, and
identified from joint_sim through the graph: :func:`hilc_experiment.identify.identified_model`)
times the paper's three settings, each an initial run plus ``iterations`` learning iterations, run
through the real nodes (:func:`hilc_experiment.orchestrate.run_trials`), in lockstep (the
default: deterministic) or in real time (``--mode realtime``: wall-clock 1 kHz; each
trial's late and missing commands and lost samples are counted beside its errors). Every
number of the report is then measured from the recorded bags: the learner's update is
replayed over them (the same :func:`hilc_core.ilc.update` the learner node ran), which
gives the model-following error and the gains, and the ground-truth topic gives the true
load error beside the encoder's.

``--sweep`` adds the robustness comparison over every sign combination of the model
error, offline (:func:`hilc_core.runner.run_setting` around the same
:class:`joint_sim.plant.JointSimulator` the node wraps; lockstep makes the two identical,
which the integration tests check).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import os
import platform
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from hilc_core.config import ConfigError, to_params
from hilc_core.convergence import UncertaintyResult, uncertainty_analysis
from hilc_core.ilc import ILCParams, TrialData, Variant, initial_state, make_learner, update
from hilc_core.metrics import TrialMetrics, trial_metrics
from hilc_core.models import perturbed, sign_corners
from hilc_core.params import CommonParams, ModelParams
from hilc_core.runner import run_setting
from hilc_core.trajectory import plan
from hilc_ros.protocol import configure_ros_network, names
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator

from . import report
from .config import HilcConfig, ModelErrorParams, default_config_path
from .report import Floor, SettingSeries


@dataclass(frozen=True)
class Case:
    """One nominal model the learner uses while the plant stays the same."""

    key: str
    title: str
    nominal: ModelParams


def cases(sim: SimParams, error: ModelErrorParams) -> list[Case]:
    """The accurate case (nominal = the simulator's true parameters) and the error case."""
    return [
        Case("accurate", "accurate nominal model", sim.plant),
        Case(
            "model_error",
            f"{error.magnitude:.0%} model error",
            perturbed(sim.plant, error.magnitude, error.direction()),
        ),
    ]


def case_config(config: HilcConfig, nominal: ModelParams, setting: str) -> HilcConfig:
    """The configuration of one case and setting: the nominal model of the case in
    ``/**`` and the setting in the learner's section."""
    return config.updated(
        {"/**": {"model": to_params(nominal)}, names.LEARNER: {"ilc": {"setting": setting}}}
    )


@dataclass(frozen=True)
class Recorded:
    """One trial as the report needs it from its bag."""

    data: TrialData
    true_load: np.ndarray | None
    counts: Mapping[str, int]
    source: str = ""


def analyse_trials(
    trials: Sequence[Recorded],
    common: CommonParams,
    ilc: ILCParams,
    nominal: ModelParams,
) -> tuple[list[TrialMetrics], SettingSeries]:
    """Replay the learner over recorded trials and measure each one.

    Parameters
    ----------
    trials
        The recorded trials in trial order, starting at trial 0.
    common, ilc, nominal
        The configuration the learner ran with.
    """
    learner = make_learner(common, ilc, model=nominal)
    state = initial_state(learner)
    n = learner.n_samples
    out: list[TrialMetrics] = []
    e_p: list[np.ndarray] = []
    first = last = np.zeros(n)
    for trial in trials:
        _, state, diag = update(trial.data, state, learner)
        out.append(
            trial_metrics(diag, learner, trial.true_load, counts=trial.counts, source=trial.source)
        )
        e_p.append(diag.e_p[0])
        if trial.data.trial_id == 0:
            first = diag.load_error[0]
        last = diag.load_error[0]
    t = np.arange(n, dtype=float) * common.dt
    series = SettingSeries(t, first, last, np.array(e_p) if learner.setting.torque else None)
    return out, series


def _ros_run(
    config: HilcConfig,
    setting: str,
    iterations: int,
    run_dir: Path,
    timeout: float,
    say: Callable[[str], None],
    mode: str = "lockstep",
    attach: str | None = None,
) -> list[Path]:
    from .orchestrate import WORKSTATION_NODES, run_trials

    run_dir.mkdir(parents=True, exist_ok=True)
    path = config.write(run_dir / "case.yaml", "the configuration of this case and setting")
    run_trials(
        path,
        setting,
        iterations,
        run_dir,
        mode=mode,
        progress=lambda line: say(f"    {line}"),
        timeout_s=timeout,
        namespace=attach or "/",
        start=None if attach is None else WORKSTATION_NODES,
    )
    bags = sorted((run_dir / "bags").glob("trial_*"))
    if len(bags) != iterations + 1:
        raise RuntimeError(f"{run_dir}: expected {iterations + 1} trial bags, found {len(bags)}")
    return bags


def _read_bags(bags: Sequence[Path], common: CommonParams) -> list[Recorded]:
    from hilc_ros.bag import read_trial

    out = []
    for i, path in enumerate(bags):
        rec = read_trial(path, common.n_joints, common.n_samples, common.dt, expected_trial_id=i)
        out.append(Recorded(rec.data, rec.true_load, rec.quality.counts(), str(path)))
    return out


def _package_versions() -> dict[str, str]:
    names = (
        "numpy",
        "scipy",
        "control",
        "rosbags",
        "matplotlib",
        "pyyaml",
        "ros-jazzy-rclpy",
        "hilc_core",
        "joint_sim",
        "hilc_ros",
        "hilc_experiment",
    )
    versions = {}
    for name in names:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    versions["python"] = platform.python_version()
    return versions


def _sweep_one(
    args: tuple[str, str, dict[str, float], int],
) -> tuple[str, dict[str, float], float]:
    config_path, setting, direction, iterations = args
    config = HilcConfig.load(config_path)
    common, sim = config.common, config.sim
    error = config.experiment.model_error
    nominal = perturbed(sim.plant, error.magnitude, direction)
    ilc = dataclasses.replace(config.learner.ilc, setting=setting)
    learner = make_learner(common, ilc, model=nominal)
    result = run_setting(
        JointSimulator(common, sim), learner, common.feedback, iterations, seed=sim.seed
    )
    return setting, direction, max(result.metrics[-1].load_rms)


def run_sweep(
    config: Path, settings: Sequence[str], iterations: int, say: Callable[[str], None], workers: int
) -> dict[str, list[dict[str, Any]]]:
    """Final RMS per setting for every sign combination of the model error (offline)."""
    jobs = [(str(config), s, d, iterations) for d in sign_corners() for s in settings]
    out: dict[str, list[dict[str, Any]]] = {s: [] for s in settings}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for done, (setting, direction, rms) in enumerate(pool.map(_sweep_one, jobs), start=1):
            out[setting].append({"direction": direction, "final_load_rms": rms})
            if done % 12 == 0 or done == len(jobs):
                say(f"  sweep: {done}/{len(jobs)} runs")
    return out


def run_experiment(
    config: Path,
    out: Path,
    iterations: int | None = None,
    sweep: bool = False,
    say: Callable[[str], None] = print,
    workers: int = 2,
    mode: str = "lockstep",
    rt_priority: int = 0,
    attach: str | None = None,
) -> dict[str, Any]:
    """Run the experiment and write the report; returns results.json's content.

    Parameters
    ----------
    config
        The parameter file.
    out
        The report directory.
    iterations
        Learning iterations per setting (default: the file's ``experiment.iterations``).
    sweep
        Add the offline robustness sweep.
    say
        Progress lines.
    workers
        Processes of the sweep.
    mode
        ``lockstep`` or ``realtime``.
    rt_priority
        Real time: SCHED_FIFO priority of joint_sim and the controller (0: ordinary).
    attach
        The namespace of a robot whose joint_sim and controller already run (on another
        host, docs/DEPLOYMENT.md); every run starts only the recorder and the learner and
        drives them (``run_trials --attach``). None: every run starts all four nodes.

    Raises
    ------
    ConfigError
        If the configuration or an argument is invalid.
    """
    start = time.monotonic()
    if mode not in ("lockstep", "realtime"):
        raise ConfigError(f"--mode: expected lockstep or realtime, got {mode!r}")
    loaded = HilcConfig.load(config)
    if rt_priority:
        loaded = loaded.updated(
            {
                node: {"realtime": {"priority": rt_priority}}
                for node in (names.JOINT_SIM, names.CONTROLLER)
            }
        )
    common, sim, exp = loaded.common, loaded.sim, loaded.experiment
    if attach is not None and exp.identified:
        # Its 20 s trial needs joint_sim and the controller started with its own file.
        raise ConfigError(
            "--attach: the identification trial cannot use the robot's running nodes; set "
            "experiment.identified: false (or run identify with the robot's nodes started "
            "from its parameter file first)"
        )
    iterations = exp.iterations if iterations is None else iterations
    ilc_base = loaded.learner.ilc
    floor = Floor(2 * np.pi / sim.encoders.load_counts_per_rev[0])
    out.mkdir(parents=True, exist_ok=True)
    runs = out / "runs"
    results: dict[str, Any] = {
        "schema": "hilc.results/2",
        "config": {"path": str(config), "parameters": loaded.file.to_mapping()},
        "mode": mode,
        "iterations": iterations,
        "n_samples": common.n_samples,
        "quantization_floor": {"count": floor.count, "rms": floor.rms, "max": floor.max},
        "cases": {},
    }
    all_series: dict[str, dict[str, SettingSeries]] = {}
    case_list = cases(sim, exp.model_error)
    if exp.identified:
        from .identify import identified_model

        say("identification: the nominal model from joint_sim, through the node graph")
        identification = identified_model(
            loaded.updated({names.JOINT_SIM: {"mode": mode}, names.CONTROLLER: {"mode": mode}}),
            out / "identification",
            true=sim.plant,
            timeout_s=exp.trial_timeout,
            say=lambda line: say(f"  {line}"),
        )
        results["identification"] = identification.to_dict(sim.plant)
        case_list.append(Case("identified", "identified nominal model", identification.model))
    for case in case_list:
        say(f"case: {case.title}")
        case_data: dict[str, Any] = {
            "title": case.title,
            "nominal_model": to_params(case.nominal),
            "settings": {},
        }
        all_series[case.key] = {}
        initial: TrialMetrics | None = None
        for setting in exp.settings:
            say(
                f"  {report.NAMES.get(setting, setting)}: "
                f"{iterations + 1} trials through the node graph"
            )
            ilc = dataclasses.replace(ilc_base, setting=setting)
            run_dir = runs / case.key / setting
            bags = _ros_run(
                case_config(loaded, case.nominal, setting),
                setting,
                iterations,
                run_dir,
                exp.trial_timeout * (iterations + 1),
                say,
                mode,
                attach,
            )
            metrics, series = analyse_trials(_read_bags(bags, common), common, ilc, case.nominal)
            case_data["settings"][setting] = {
                "name": report.NAMES.get(setting, setting),
                "run_dir": str(run_dir),
                "iterations": [m.to_dict() for m in metrics],
            }
            all_series[case.key][setting] = series
            initial = initial or metrics[0]
            say(
                f"    final: RMS {max(metrics[-1].load_rms):.2e} rad, "
                f"max {max(metrics[-1].load_max):.2e} rad "
                f"(initial RMS {max(metrics[0].load_rms):.2e}; worst joint)"
            )
        assert initial is not None
        case_data["initial"] = initial.to_dict()
        results["cases"][case.key] = case_data

    if sweep:
        say("robustness sweep (offline, every sign combination of the model error)")
        results["sweep"] = run_sweep(config, exp.settings, iterations, say, workers)

    say("convergence analysis (Fig. 6)")
    analyses = uncertainty_analysis(common, ilc_base, nominal_model=sim.plant)
    results["convergence"] = {
        v: {
            "magnitude": a.magnitude,
            "n_true_plants": a.n_samples,
            "sup_beta_r": float(np.max(a.sup_beta_r)),
            "sup_beta_u": float(np.max(a.sup_beta_u)),
            "sup_beta_r_eq31": float(np.max(a.sup_beta_r_approx)),
            "fraction_beta_r_below_1": float(np.mean(a.holds_r)),
            "fraction_beta_u_below_1": float(np.mean(a.holds_u)),
            "holds": bool(a.holds),
        }
        for v, a in analyses.items()
    }
    results["package_versions"] = _package_versions()
    results["wall_time_s"] = time.monotonic() - start
    _write_report(out, results, all_series, common, floor, analyses)
    say(f"report written to {out}/ ({results['wall_time_s']:.0f} s)")
    return results


def _write_report(
    out: Path,
    results: dict[str, Any],
    series: Mapping[str, Mapping[str, SettingSeries]],
    common: CommonParams,
    floor: Floor,
    analyses: Mapping[Variant, UncertaintyResult],
) -> None:
    traj = plan(common.trajectory, common.dt)
    report.plot_trajectory(
        traj.t, traj.position, traj.velocity, traj.acceleration, out / "fig4_trajectory.png"
    )
    for case, s in series.items():
        report.plot_load_errors(
            s, case, results["iterations"], floor, out / f"load_error_{case}.png"
        )
        report.plot_model_following(s, case, out / f"model_following_{case}.png")
    report.plot_metrics(results, floor, out / "metrics_per_iteration.png")
    report.plot_fig6(analyses, path=out / "fig6_beta.png")
    if "sweep" in results:
        report.plot_sweep(
            {k: [r["final_load_rms"] for r in v] for k, v in results["sweep"].items()},
            floor,
            out / "sweep_final_rms.png",
        )
    report.write_json(results, out / "results.json")
    report.write_readme(results, floor, out / "README.md")


def main(argv: Sequence[str] | None = None) -> int:
    """``experiment``: the README's first command."""
    parser = argparse.ArgumentParser(
        prog="experiment",
        description=(
            "Reproduce the paper's experiment through the hilc ROS 2 node graph and write a "
            "report: plots, results.json and README.md."
        ),
        epilog=(
            "Examples:\n  experiment --config config/hilc.yaml --out report --sweep\n"
            "  experiment --mode realtime --rt-priority 50 --out report_rt"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--config", type=Path, default=None, help="parameter file (default: the installed one)"
    )
    parser.add_argument("--out", type=Path, default=Path("report"), help="report directory")
    parser.add_argument(
        "--iterations", type=int, default=None, help="override experiment.iterations"
    )
    parser.add_argument(
        "--sweep", action="store_true", help="add the robustness sweep over every sign combination"
    )
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="sweep processes")
    parser.add_argument(
        "--mode",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep (deterministic, the default) or realtime (wall-clock 1 kHz)",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="realtime: SCHED_FIFO priority 1-99 of joint_sim and the controller (0: "
        "ordinary scheduling; needs the privilege, else a warning)",
    )
    parser.add_argument(
        "--attach",
        metavar="NAMESPACE",
        default=None,
        help="drive the joint_sim and controller already running in NAMESPACE (e.g. on the "
        "robot's computer, started with run_trials --write-params' file); start only the "
        "recorder and the learner here (docs/DEPLOYMENT.md)",
    )
    args = parser.parse_args(argv)
    configure_ros_network()
    try:
        if args.workers < 1:
            raise ConfigError(f"--workers: expected an integer >= 1, got {args.workers}")
        run_experiment(
            args.config or default_config_path(),
            args.out,
            args.iterations,
            args.sweep,
            workers=args.workers,
            mode=args.mode,
            rt_priority=args.rt_priority,
            attach=args.attach,
        )
    except ConfigError as exc:
        print(f"experiment: invalid configuration: {exc}", file=sys.stderr)
        return 2
    return 0
