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

import dataclasses
import json
import os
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
from hilc_ros.bag import BagError
from hilc_ros.protocol import names
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator

from . import report
from .bench import package_versions
from .config import HilcConfig, ModelErrorParams, default_config_path
from .orchestrate import MODES, RunError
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
    resume: bool = False,
    attach: str | None = None,
) -> list[Path]:
    from .orchestrate import WORKSTATION_NODES, run_trials

    run_dir.mkdir(parents=True, exist_ok=True)
    path = config.write(run_dir / "case.yaml", "the configuration of this case and setting")
    resume = resume and (run_dir / "metrics.json").exists()
    if resume and _finished(run_dir / "metrics.json", iterations):
        say("    finished before; its bags are read again")
    else:
        run_trials(
            path,
            setting,
            iterations,
            run_dir,
            mode=mode,
            progress=lambda line: say(f"    {line}"),
            timeout_s=timeout,
            resume=resume,
            namespace=attach or "/",
            start=None if attach is None else WORKSTATION_NODES,
        )
    bags = sorted((run_dir / "bags").glob("trial_*"))
    if len(bags) != iterations + 1:
        raise RuntimeError(f"{run_dir}: expected {iterations + 1} trial bags, found {len(bags)}")
    return bags


def _finished(metrics_json: Path, iterations: int) -> bool:
    """Whether a setting's run_trials finished all its trials (its metrics.json says so)."""
    try:
        meta = json.loads(metrics_json.read_text())
    except (OSError, ValueError):
        return False
    return (
        isinstance(meta, dict)
        and meta.get("complete") is True
        and meta.get("iterations") == iterations
    )


def _read_bags(bags: Sequence[Path], common: CommonParams) -> list[Recorded]:
    from hilc_ros.bag import read_trial

    out = []
    for i, path in enumerate(bags):
        rec = read_trial(path, common.n_joints, common.n_samples, common.dt, expected_trial_id=i)
        out.append(Recorded(rec.data, rec.true_load, rec.quality.counts(), str(path)))
    return out


#: The sweep's worst RMS is taken from this iteration on (the learning transient is over).
SWEEP_SETTLED_FROM = 5


def _sweep_one(
    args: tuple[str, str, dict[str, float], int],
) -> tuple[str, dict[str, float], list[float]]:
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
    return setting, direction, [max(m.load_rms) for m in result.metrics]


def run_sweep(
    config: Path, settings: Sequence[str], iterations: int, say: Callable[[str], None], workers: int
) -> dict[str, list[dict[str, Any]]]:
    """Per setting and sign combination of the model error (offline): the load RMS of
    every trial (worst joint), the final one, and the worst from iteration
    :data:`SWEEP_SETTLED_FROM` on."""
    loaded = HilcConfig.load(config)
    error = loaded.experiment.model_error
    # A parameter whose true value is 0 (dl) is 0 either way: directions that differ only
    # there give the same nominal model, and the same (deterministic) run.
    seen: set[str] = set()
    unique: list[dict[str, float]] = []
    keys: list[str] = []
    for d in sign_corners():
        key = repr(to_params(perturbed(loaded.sim.plant, error.magnitude, d)))
        keys.append(key)
        if key not in seen:
            seen.add(key)
            unique.append(d)
    jobs = [(str(config), s, d, iterations) for d in unique for s in settings]
    runs: dict[tuple[str, str], list[float]] = {}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for done, (setting, direction, rms) in enumerate(pool.map(_sweep_one, jobs), start=1):
            key = repr(to_params(perturbed(loaded.sim.plant, error.magnitude, direction)))
            runs[(setting, key)] = rms
            if done % 12 == 0 or done == len(jobs):
                say(f"  sweep: {done}/{len(jobs)} runs ({len(unique)} distinct nominal models)")
    settled = min(SWEEP_SETTLED_FROM, iterations)
    out: dict[str, list[dict[str, Any]]] = {s: [] for s in settings}
    for d, key in zip(sign_corners(), keys, strict=True):
        for setting in settings:
            rms = runs[(setting, key)]
            out[setting].append(
                {
                    "direction": d,
                    "final_load_rms": rms[-1],
                    "worst_load_rms_settled": max(rms[settled:]),
                    "load_rms": rms,
                }
            )
    return out


#: Iterations of the robustness view (offline, the configured model error's direction).
ROBUSTNESS_ITERATIONS = 30
#: The gain rules compared side by side in the robustness view: (label, ILC overrides).
GAIN_RULE_VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("paper", {"gain_rule": "paper"}),
    ("floored", {"gain_rule": "floored"}),
    ("fixed gamma_u = 1", {"gain_rule": "fixed", "gain_floor": 1.0}),
    ("floored, no monitor", {"gain_rule": "floored", "monitor": "off"}),
)


def offline_run(
    config: HilcConfig, setting: str, nominal: ModelParams, iterations: int, **ilc: Any
) -> dict[str, Any]:
    """One setting offline around joint_sim's simulator with the nominal model ``nominal``
    and the configured learner (``ilc`` overrides its parameters): the metrics of every
    trial and the divergence monitor's events, as results.json keeps them."""
    common, sim = config.common, config.sim
    params = dataclasses.replace(config.learner.ilc, setting=setting, **ilc)
    learner = make_learner(common, params, model=nominal)
    result = run_setting(
        JointSimulator(common, sim), learner, common.feedback, iterations, seed=sim.seed
    )
    return {
        "name": report.NAMES.get(setting, setting),
        "ilc": {k: v for k, v in to_params(params).items() if k != "setting"},
        "iterations": [m.to_dict() for m in result.metrics],
        "monitor_events": [e.to_dict() for e in result.final_state.events],
    }


def run_robustness(
    config: HilcConfig, settings: Sequence[str], say: Callable[[str], None]
) -> dict[str, Any]:
    """The robustness view: the configured model error's case over
    :data:`ROBUSTNESS_ITERATIONS` iterations offline, every setting with the configured
    learner, and RefILC(L)+TrqILC(L) under each gain rule of :data:`GAIN_RULE_VARIANTS`."""
    error = config.experiment.model_error
    nominal = perturbed(config.sim.plant, error.magnitude, error.direction())
    n = ROBUSTNESS_ITERATIONS
    out: dict[str, Any] = {"direction": error.direction(), "iterations": n, "settings": {}}
    for setting in settings:
        say(f"  {report.NAMES.get(setting, setting)}: {n + 1} trials offline")
        out["settings"][setting] = offline_run(config, setting, nominal, n)
    out["gain_rules"] = {}
    for label, overrides in GAIN_RULE_VARIANTS:
        say(f"  RefILC(L)+TrqILC(L), gain rule {label}: {n + 1} trials offline")
        out["gain_rules"][label] = offline_run(config, "refilc_l+trqilc_l", nominal, n, **overrides)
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
    resume: bool = False,
    attach: str | None = None,
) -> dict[str, Any]:
    """Run the experiment and write the report; returns results.json's content.

    Each setting's results are written to ``results.json`` as soon as they are measured.
    A setting (or the identification) that fails is null in ``results.json`` with its
    reason under ``nulls`` (as is any number that came out NaN), and in the README; the
    run goes on with the others. :func:`failures` lists what failed.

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
        ``lockstep``, ``realtime`` or ``drive`` (the emulated ros2_control robot in
        joint_sim's place, in real time: the accurate and the identified case; the model
        error case's comparison needs the lockstep plant's own disturbance, see
        docs/ROBOT.md).
    rt_priority
        Real time: SCHED_FIFO priority of joint_sim and the controller (0: ordinary).
    resume
        Continue the interrupted experiment in ``out``: finished settings are read from
        their bags, interrupted ones resumed (``run_trials --resume``), the others run.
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
    if mode not in MODES:
        raise ConfigError(f"--mode: expected one of {', '.join(MODES)}, got {mode!r}")
    out = Path(out)
    if resume:
        config, iterations, sweep, mode, rt_priority = _resumed_arguments(out)
    else:
        _save_arguments(out, config, iterations, sweep, mode, rt_priority)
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
    nulls: dict[str, str] = {}
    results: dict[str, Any] = {
        "schema": "hilc.results/2",
        "config": {"path": str(config), "parameters": loaded.file.to_mapping()},
        "mode": mode,
        "iterations": iterations,
        "n_samples": common.n_samples,
        "quantization_floor": {"count": floor.count, "rms": floor.rms, "max": floor.max},
        "cases": {},
        "nulls": nulls,
        "complete": False,
    }
    all_series: dict[str, dict[str, SettingSeries]] = {}
    case_list = cases(sim, exp.model_error)
    if mode == "drive":
        # On the drive: what a lab runs first, the model it has and the model it identifies
        case_list = [c for c in case_list if c.key == "accurate"]
    if exp.identified:
        from .identify import identified_model
        from .orchestrate import set_aside

        say("identification: the nominal model from joint_sim, through the node graph")
        if resume and (out / "identification").exists():
            # Deterministic in lockstep: recorded again, it gives the same model.
            set_aside(out, out / "identification")
        try:
            sim_mode = "realtime" if mode == "drive" else mode
            identification = identified_model(
                loaded.updated(
                    {names.JOINT_SIM: {"mode": sim_mode}, names.CONTROLLER: {"mode": sim_mode}}
                ),
                out / "identification",
                true=sim.plant,
                timeout_s=exp.trial_timeout,
                say=lambda line: say(f"  {line}"),
                mode="drive" if mode == "drive" else "lockstep",
            )
        except (RunError, BagError, ValueError, OSError) as exc:
            # IdentificationError is a ValueError.
            results["identification"] = None
            nulls["identification"] = f"the identification failed: {exc}"
            say(f"  FAILED: {exc}; the identified case is left out")
        else:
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
            try:
                bags = _ros_run(
                    case_config(loaded, case.nominal, setting),
                    setting,
                    iterations,
                    run_dir,
                    exp.trial_timeout * (iterations + 1),
                    say,
                    mode,
                    resume,
                    attach,
                )
                metrics, series = analyse_trials(
                    _read_bags(bags, common), common, ilc, case.nominal
                )
            except (RunError, BagError, RuntimeError, ValueError, OSError) as exc:
                case_data["settings"][setting] = None
                nulls[f"cases.{case.key}.settings.{setting}"] = (
                    f"{report.NAMES.get(setting, setting)} failed: {exc} "
                    f"(continue with: experiment --resume {out})"
                )
                say(f"    FAILED: {exc}")
                report.write_json(results, out / "results.json")
                continue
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
            case_data["initial"] = initial.to_dict()
            results["cases"][case.key] = case_data
            report.write_json(results, out / "results.json")
        if initial is None:
            case_data["initial"] = None
            nulls[f"cases.{case.key}.initial"] = "every setting of the case failed"
        results["cases"][case.key] = case_data

    if mode != "drive":  # offline, the same whatever drives the trials
        say(
            f"robustness view (offline, {ROBUSTNESS_ITERATIONS} iterations, "
            "the model error's direction)"
        )
        results["robustness"] = run_robustness(loaded, exp.settings, say)
    if sweep:
        say("robustness sweep (offline, every sign combination of the model error)")
        results["sweep"] = run_sweep(
            config, exp.settings, max(iterations, ROBUSTNESS_ITERATIONS), say, workers
        )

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
    results["package_versions"] = package_versions()
    results["wall_time_s"] = time.monotonic() - start
    results["complete"] = not failures(results)
    _write_report(out, results, all_series, common, floor, analyses)
    say(f"report written to {out}/ ({results['wall_time_s']:.0f} s)")
    return results


def failures(results: Mapping[str, Any]) -> dict[str, str]:
    """What failed (JSON path -> reason): the null settings and identification."""
    nulls: Mapping[str, str] = results.get("nulls") or {}
    return {k: v for k, v in nulls.items() if k == "identification" or ".settings." in k}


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
        if not s:
            continue
        report.plot_load_errors(
            s, case, results["iterations"], floor, out / f"load_error_{case}.png"
        )
        report.plot_model_following(s, case, out / f"model_following_{case}.png")
    report.plot_metrics(results, floor, out / "metrics_per_iteration.png")
    report.plot_fig6(analyses, path=out / "fig6_beta.png")
    if "robustness" in results:
        report.plot_robustness(results["robustness"], floor, out / "robustness.png")
    if "sweep" in results:
        report.plot_sweep(results["sweep"], floor, out / "sweep_final_rms.png")
    report.write_json(results, out / "results.json")
    report.write_readme(results, floor, out / "README.md")


#: What an experiment started with, for ``--resume`` (in the report directory).
ARGUMENTS_FILE = "experiment_arguments.json"
CONFIG_COPY = "experiment_config.yaml"


def _save_arguments(
    out: Path, config: Path, iterations: int | None, sweep: bool, mode: str, rt_priority: int
) -> None:
    from .orchestrate import write_summary

    loaded = HilcConfig.load(config)  # a bad file leaves no report directory behind
    out.mkdir(parents=True, exist_ok=True)
    copy = out / CONFIG_COPY
    loaded.file.write(copy)
    write_summary(
        out / ARGUMENTS_FILE,
        {
            "config": str(Path(config).resolve()),
            "config_copy": CONFIG_COPY,
            "iterations": iterations,
            "sweep": sweep,
            "mode": mode,
            "rt_priority": rt_priority,
        },
    )


def _resumed_arguments(out: Path) -> tuple[Path, int | None, bool, str, int]:
    try:
        args = json.loads((out / ARGUMENTS_FILE).read_text())
        return (
            out / str(args["config_copy"]),
            None if args["iterations"] is None else int(args["iterations"]),
            bool(args["sweep"]),
            str(args["mode"]),
            int(args["rt_priority"]),
        )
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(
            f"--resume {out}: not an experiment's report directory (cannot read "
            f"{ARGUMENTS_FILE}: {exc})"
        ) from None


def main(argv: Sequence[str] | None = None) -> int:
    """``experiment``: the README's first command."""
    from .cli import nonnegative_int, positive_int, priority, run_tool, tool_parser

    parser = tool_parser(
        "experiment",
        "Reproduce the paper's experiment through the hilc ROS 2 node graph and write a "
        "report: plots, results.json and README.md.",
        "Examples:\n  experiment --config config/hilc.yaml --out report --sweep\n"
        "  experiment --mode realtime --rt-priority 50 --out report_rt",
    )
    parser.add_argument(
        "--config", type=Path, default=None, help="parameter file (default: the installed one)"
    )
    parser.add_argument("--out", type=Path, default=Path("report"), help="report directory")
    parser.add_argument(
        "--resume",
        type=Path,
        metavar="DIR",
        default=None,
        help="continue the interrupted experiment whose report directory is DIR (with the "
        "arguments and parameters it started with)",
    )
    parser.add_argument(
        "--iterations", type=nonnegative_int, default=None, help="override experiment.iterations"
    )
    parser.add_argument(
        "--sweep", action="store_true", help="add the robustness sweep over every sign combination"
    )
    parser.add_argument(
        "--workers", type=positive_int, default=os.cpu_count() or 1, help="sweep processes"
    )
    parser.add_argument(
        "--mode",
        choices=MODES,
        default="lockstep",
        help="lockstep (deterministic, the default), realtime (wall-clock 1 kHz) or drive "
        "(the emulated ros2_control robot: the accurate and the identified case)",
    )
    parser.add_argument(
        "--rt-priority",
        type=priority,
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

    def body() -> int:
        results = run_experiment(
            args.config or default_config_path(),
            args.resume or args.out,
            args.iterations,
            args.sweep,
            workers=args.workers,
            mode=args.mode,
            rt_priority=args.rt_priority,
            resume=args.resume is not None,
            attach=args.attach,
        )
        failed = failures(results)
        if failed:
            print(
                f"experiment: {len(failed)} part(s) failed, the rest is reported:\n"
                + "\n".join(f"  {k}: {v}" for k, v in failed.items()),
                file=sys.stderr,
            )
            return 1
        return 0

    return run_tool("experiment", body, data_errors=_data_errors())


def _data_errors() -> tuple[type[Exception], ...]:
    """What a bag or an identification refused raises: bad input, not a bug."""
    from hilc_core.identification import IdentificationError
    from hilc_ros.bag import BagError

    return (BagError, IdentificationError)
