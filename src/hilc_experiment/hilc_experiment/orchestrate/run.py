"""``run_trials``: an initial trial and N learning iterations through the node graph.

:func:`run_trials` starts the four nodes (``joint_sim``, ``controller``, ``recorder``,
``learner``) as processes with one effective parameter file, then drives the trial
protocol (:class:`~hilc_experiment.orchestrate.driver.Orchestrator`) trial after trial.
On the end, an error, a timeout or Ctrl-C the nodes are stopped (SIGINT, then SIGTERM,
then SIGKILL after grace periods) and their exit codes checked: a node that did not exit
cleanly is an error naming its log.

A run directory holds::

    params.yaml      the effective parameter file every node was started with
    bags/            one bag per trial (the recorder's output_dir)
    learner/         the learner's persisted state and metrics.jsonl (its state_dir)
    logs/            <node>.log: stdout and stderr of each node; ros/: rcl's log files
    metrics.json     the per-trial metrics as a list, plus setting, config, wall time
    set_aside/       bags a resumed run moved out of the way (never deleted)

An interrupted run (a node or run_trials itself killed, a full disk, a timeout) is
continued with ``run_trials --resume DIR`` (:func:`resume_run`): the learner continues from
its persisted state, every bag of a trial it has not learned from (a partial bag, or a
complete one whose update was lost) is moved to ``set_aside/``, and the run goes on from
the learner's next trial. In lockstep the result is bit-identical to an uninterrupted run
(without encoder noise: a restarted joint_sim starts its noise sequence again).

Across hosts (:mod:`.hosts`, docs/DEPLOYMENT.md), ``--write-params`` writes
``params.yaml`` (with the run's token) for the nodes another host starts, and
``--attach NAMESPACE`` drives the nodes already running there, starting only those named
by ``--start``.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilc_core.config import ConfigError
from hilc_core.ilc import parse_setting
from hilc_core.metrics import TrialMetrics
from hilc_ros.learner.state import DEFAULT_METRICS_FILE, config_hash, load_state, read_metrics
from hilc_ros.protocol import configure_ros_network, names

from ..config import HilcConfig, default_config_path
from .driver import DEFAULT_TIMEOUT_S, Orchestrator, write_summary
from .processes import NodeProcess, RunError

MODES = ("lockstep", "realtime", "drive")
#: What drives a drive run's trials: joint_sim's plant behind an emulated ros2_control
#: robot, or a real robot's drive that already runs.
ROBOTS = ("emulated", "external")
#: The emulated robot's executable (package joint_sim) and its ground truth's topic.
EMULATED_ROBOT = "emulated_robot"
EMULATED_TRUTH = "/emulated_robot/ground_truth"
#: The SCHED_FIFO priority of the controller in a drive run (the emulated robot's ten
#: above), unless the configuration gives one (where the privilege is missing: a warning,
#: ordinary scheduling).
DRIVE_PRIORITY = 50
#: The nodes a drive run starts (the drive takes joint_sim's place).
DRIVE_NODES = (names.CONTROLLER, names.RECORDER, names.LEARNER)


def effective_config(
    config: HilcConfig,
    setting: str,
    run_dir: Path,
    mode: str = "lockstep",
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> HilcConfig:
    """The configuration of a run: ``config``, then ``overrides``, then the run's own.

    Parameters
    ----------
    config
        The hilc configuration.
    setting
        The ILC setting (key or paper name).
    run_dir
        The run directory (bags, state and metrics go under it).
    mode
        ``lockstep`` or ``realtime`` (joint_sim's and the controller's ``mode``), or
        ``drive``: a robot's drive (``/** interface: drive``, the controller in real time).
    overrides
        Section name (``/**``, ``joint_sim``, ``controller``, ``recorder``, ``learner``)
        -> its parameters to change, nested or dotted
        (``{"learner": {"ilc.q_cutoff_hz": 20.0}}``).

    Returns
    -------
    HilcConfig
        Validated. The run's own values win over ``overrides``: the learner's
        ``ilc.setting``, state_dir, bag_dir and metrics_file, the recorder's output_dir, the
        mode.

    Raises
    ------
    ConfigError
        If the setting or mode is unknown, or any section is invalid (checked here, so that
        nothing starts with a bad file).
    """
    if mode not in MODES:
        raise ConfigError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    key = parse_setting(setting).key
    sim_mode = "realtime" if mode == "drive" else mode
    own: dict[str, Mapping[str, Any]] = {
        # the controller and the recorder must both be matched before sample 0
        names.JOINT_SIM: {"mode": sim_mode, "lockstep_subscribers": 2},
        names.CONTROLLER: {"mode": sim_mode},
        names.RECORDER: {"output_dir": str(run_dir / "bags")},
        names.LEARNER: {
            "state_dir": str(run_dir / "learner"),
            "bag_dir": str(run_dir / "bags"),
            "metrics_file": str(run_dir / "learner" / DEFAULT_METRICS_FILE),
            "ilc": {"setting": key},
        },
    }
    if mode == "drive":
        own["/**"] = {"interface": "drive"}
    merged = config.updated(overrides or {})
    if mode == "drive":
        # The drive's loop closes through this host's scheduler: on a loaded machine,
        # ordinary scheduling delays the controller by milliseconds, and the P-PI cascade
        # with a few milliseconds of delay in the loop oscillates in saturation (measured,
        # docs/ROBOT.md). SCHED_FIFO where permitted, a warning where not.
        # The emulated drive above the controller, as a controller manager is: it must
        # not wait for the controller's between-sample work (arrays, permits) on a core.
        for node, priority, default in (
            (names.CONTROLLER, merged.controller.realtime.priority, DRIVE_PRIORITY),
            (EMULATED_ROBOT, merged.robot.realtime.priority, DRIVE_PRIORITY + 10),
        ):
            if not priority:
                own[node] = {**own.get(node, {}), "realtime": {"priority": default}}
    return merged.updated(own)


def emulated_drive(config: HilcConfig) -> dict[str, Mapping[str, Any]]:
    """What a drive run on the emulated robot adds: the simulation's ground truth recorded
    (for the report's true figures; a real robot has none)."""
    if config.common.drive.truth_topic:
        return {}
    return {"/**": {"drive": {"truth_topic": EMULATED_TRUTH}}}


@dataclass(frozen=True)
class TrialReport:
    """One finished trial, as the progress callback receives it (``str()``: one line).

    Attributes
    ----------
    trial_id
        The trial.
    metrics
        The learner's metrics of the trial and its update.
    elapsed_s
        Wall time from the trial's start (the nodes ready, the plant reset) to the
        learner's next arrays [s].
    bag
        The trial's bag.
    """

    trial_id: int
    metrics: TrialMetrics
    elapsed_s: float
    bag: str
    homing_s: float | None = None

    def __str__(self) -> str:
        m = self.metrics
        homing = "" if self.homing_s is None else f", homing {self.homing_s:.2f} s"
        if m.aborted:
            return f"trial {self.trial_id}: ABORTED ({m.aborted}){homing} ({self.elapsed_s:.1f} s)"
        rms = "/".join(f"{v:.3e}" for v in m.load_rms)
        peak = "/".join(f"{v:.3e}" for v in m.load_max)
        gaps = "".join(f", {k.replace('_', ' ')} {v}" for k, v in m.counts.items() if v)
        return (
            f"trial {self.trial_id}: load RMS {rms} rad, max {peak} rad{gaps}{homing} "
            f"({self.elapsed_s:.1f} s)"
        )


@dataclass(frozen=True)
class RunSummary:
    """What :func:`run_trials` did.

    Attributes
    ----------
    run_dir
        The run directory.
    config
        The parameter file the run started from.
    params_file
        The effective parameter file (``run_dir/params.yaml``).
    setting
        The ILC setting's key (``refilc_l+trqilc_l``).
    mode
        ``lockstep`` or ``realtime``.
    iterations
        Learning iterations (trials 0 .. iterations were run).
    trials
        One report per trial, in order.
    bags
        The trials' bags, in order.
    state_dir
        The learner's state directory.
    metrics_file
        ``run_dir/metrics.json``.
    wall_time_s
        Wall time of the whole run, start of the nodes to their exit [s].
    exit_codes
        Exit code of each node process at the end (0: clean).
    """

    run_dir: Path
    config: Path
    params_file: Path
    setting: str
    mode: str
    iterations: int
    trials: tuple[TrialReport, ...]
    bags: tuple[Path, ...]
    state_dir: Path
    metrics_file: Path
    wall_time_s: float
    exit_codes: dict[str, int] = field(default_factory=dict)

    @property
    def metrics(self) -> tuple[TrialMetrics, ...]:
        """The learner's metrics of each trial, in order."""
        return tuple(t.metrics for t in self.trials)


def _summary_json(
    config: Path,
    setting: str,
    mode: str,
    iterations: int,
    trials: Sequence[TrialReport],
    wall_time_s: float,
    error: str | None,
    namespace: str = "/",
    resumed: Sequence[int] = (),
    running: bool = False,
    robot: str | None = None,
) -> dict[str, Any]:
    complete = error is None and len(trials) == iterations + 1
    return {
        "status": "running" if running else "complete" if complete else "failed",
        "setting": setting,
        "setting_name": parse_setting(setting).name,
        "config": str(config),
        "mode": mode,
        "namespace": namespace,
        **({"robot": robot} if robot is not None else {}),
        "iterations": iterations,
        "complete": complete,
        "error": error,
        "resumed_at": list(resumed),
        "wall_time_s": wall_time_s,
        "trials": [
            {
                **t.metrics.to_dict(),
                "elapsed_s": t.elapsed_s,
                "bag": t.bag,
                **({} if t.homing_s is None else {"homing_s": t.homing_s}),
            }
            for t in trials
        ],
    }


def _prepare_run_dir(run_dir: Path, attached: Sequence[str] = ()) -> None:
    # An attached learner started with this run's file has written its state already.
    checks = [("bags", "bags")]
    if names.LEARNER not in attached:
        checks.append(("learner/state.json", "a learner state"))
    for sub, what in checks:
        path = run_dir / sub
        if path.exists() and (path.is_file() or any(path.iterdir())):
            raise ConfigError(
                f"{run_dir}: already holds {what} ({path}); choose a new run directory, or "
                f"continue it with --resume {run_dir}"
            )
    for sub in ("bags", "learner", "logs"):
        (run_dir / sub).mkdir(parents=True, exist_ok=True)


def set_aside(run_dir: Path, bag: Path) -> Path:
    """Move a bag to ``run_dir/set_aside/`` under a name no other takes; the new path."""
    target_dir = run_dir / "set_aside"
    target_dir.mkdir(exist_ok=True)
    n = 0
    while (target := target_dir / f"{bag.name}.{n}").exists():
        n += 1
    try:
        os.replace(bag, target)
    except OSError as exc:
        if exc.errno != errno.EXDEV:
            raise
        shutil.move(bag, target)  # bags/ on another file system: copied, then removed
    return target


def _learned_until(run_config: HilcConfig, state_dir: Path) -> int:
    """The learner's next trial from its persisted state (0 without one)."""
    ilc = run_config.learner.ilc
    persisted = load_state(state_dir, config_hash(run_config.common, ilc))
    return 0 if persisted is None else persisted.state.next_trial_id


def _prepare_resume(run_dir: Path, next_trial: int) -> list[Path]:
    """Set aside every bag of a trial the learner has not learned from; what was moved."""
    moved = []
    for bag in sorted((run_dir / "bags").glob("trial_*")):
        try:
            trial = int(bag.name.removeprefix("trial_"))
        except ValueError:
            continue
        if trial >= next_trial:
            moved.append(set_aside(run_dir, bag))
    for sub in ("bags", "learner", "logs"):
        (run_dir / sub).mkdir(parents=True, exist_ok=True)
    return moved


def _previous_reports(run_dir: Path, metrics_jsonl: Path, next_trial: int) -> list[TrialReport]:
    """The trials an interrupted run finished (the learner's metrics), in order."""
    elapsed: dict[int, float] = {}
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        for t in json.loads((run_dir / "metrics.json").read_text())["trials"]:
            elapsed[int(t["trial_id"])] = float(t["elapsed_s"])
    last = {m.trial_id: m for m in read_metrics(metrics_jsonl)}
    missing = [i for i in range(next_trial) if i not in last]
    if missing:
        raise ConfigError(
            f"{metrics_jsonl}: no metrics of trial(s) {missing} although the learner's state "
            f"is at trial {next_trial}; the run directory is not one run_trials wrote"
        )
    return [TrialReport(i, last[i], elapsed.get(i, 0.0), last[i].source) for i in range(next_trial)]


def run_trials(
    config: Path,
    setting: str,
    iterations: int,
    run_dir: Path,
    mode: str = "lockstep",
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    progress: Callable[[TrialReport], None] | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    after_trial: Callable[[int, Orchestrator], None] | None = None,
    namespace: str = "/",
    resume: bool = False,
    start: Sequence[str] | None = None,
    robot: str = "emulated",
) -> RunSummary:
    """Run trial 0 and ``iterations`` learning iterations through the node graph.

    Parameters
    ----------
    config
        The hilc parameter file.
    setting
        The ILC setting (``refilc_l+trqilc_l`` or ``RefILC(L)+TrqILC(L)``).
    iterations
        Learning iterations; trials 0 .. ``iterations`` are run.
    run_dir
        The run directory (created; must not hold a previous run's bags or state).
    mode
        ``lockstep`` (deterministic), ``realtime`` or ``drive`` (a robot's drive in place of
        joint_sim: the controller homes the joint and makes each trial on the drive's stream,
        docs/ROBOT.md).
    overrides
        Section -> parameters to change (see :func:`effective_params`).
    progress
        Called after each trial with its :class:`TrialReport` (``str()`` is one line).
    timeout_s
        Longest wait for any one step [s].
    after_trial
        Called after each trial's update with the trial id and the orchestrator (e.g. to
        restart a node between trials).
    namespace
        The graph's namespace (``/``, or e.g. ``/rig1`` for one of several rigs).
    resume
        Continue the interrupted run in ``run_dir`` (see the module docstring) instead of
        refusing a directory that holds one; ``config`` must be the one it started with.
    start
        The nodes this run starts (default: all four). The others are *attached*: they
        already run in ``namespace``, on this host or another, started with this run's
        ``params.yaml`` as :func:`write_params` wrote it (whose run token this run uses);
        their parameters are checked before the first trial
        (:func:`hilc_experiment.orchestrate.hosts.check_attached`) and they are left
        running at the end.
    robot
        ``drive`` mode: ``emulated`` (joint_sim's plant behind an emulated ros2_control
        robot, started and stopped by the run) or ``external`` (a real robot's drive, which
        already runs; the run starts hilc's nodes only).

    Returns
    -------
    RunSummary
        What ran, the metrics of each trial, where everything is.

    Raises
    ------
    ConfigError
        If the configuration, setting or mode is invalid, or ``run_dir`` holds a run.
    RunError
        If a node died or exited non-zero, an attached node left the graph or runs with
        other parameters, a call was refused or a step timed out. The nodes are stopped
        first and ``run_dir/metrics.json`` records the trials done.
    """
    from .hosts import check_attached, with_token, written_token

    config = Path(config).resolve()
    run_dir = Path(run_dir).resolve()
    if iterations < 0:
        raise ConfigError(f"iterations: expected an integer >= 0, got {iterations}")
    key = parse_setting(setting).key
    if robot not in ROBOTS:
        raise ConfigError(f"robot: expected one of {', '.join(ROBOTS)}, got {robot!r}")
    loaded = HilcConfig.load(config)
    if mode == "drive" and robot == "emulated":
        overrides = {**emulated_drive(loaded), **(overrides or {})}
    run_config = effective_config(loaded, key, run_dir, mode, overrides)
    graph = DRIVE_NODES if mode == "drive" else names.NODES
    attached = () if start is None else tuple(n for n in graph if n not in start)
    token = None
    if attached:
        token = written_token(run_dir)
    metrics_jsonl = run_dir / "learner" / DEFAULT_METRICS_FILE
    summary_path = run_dir / "metrics.json"
    first = 0
    trials: list[TrialReport] = []
    if resume:
        if not (run_dir / "params.yaml").is_file():
            raise ConfigError(f"--resume {run_dir}: not a run directory (no params.yaml)")
        first = _learned_until(run_config, run_dir / "learner")
        trials = _previous_reports(run_dir, metrics_jsonl, min(first, iterations + 1))
        _prepare_resume(run_dir, first)
    else:
        _prepare_run_dir(run_dir, attached)
    params_file = run_dir / "params.yaml"
    header = f"effective parameters of this run (from {config})"
    if token is None:
        run_config.write(params_file, header)
    else:
        # The attached nodes were started with this file and its token (write_params), and
        # may be reading it now: it is replaced at once, never seen without its token.
        draft = run_config.write(run_dir / ".params.yaml.new", header)
        os.replace(with_token(draft, token), params_file)
    started = time.monotonic()
    error: str | None = None
    exit_codes: dict[str, int] = {}
    resumed = [first] if resume else []

    def summary(error: str | None, running: bool = False) -> dict[str, Any]:
        return _summary_json(
            config, key, mode, iterations, trials, time.monotonic() - started, error,
            namespace, resumed, running, robot if mode == "drive" else None,
        )  # fmt: skip

    # Written first, so that a run killed before its first trial can be resumed too.
    write_summary(summary_path, summary(None, running=first <= iterations))
    if first > iterations:
        return _run_summary(run_dir, config, params_file, key, mode, iterations, trials, 0.0, {})
    orchestrator = Orchestrator(
        run_dir,
        timeout_s,
        nodes=graph,
        n_samples=run_config.common.n_samples,
        namespace=namespace,
        attached=attached,
        token=token,
        robot=robot_process(run_dir, params_file, mode, robot),
    )
    try:
        with orchestrator:
            if attached:
                orchestrator.wait_active()
                check_attached(orchestrator, run_config)
            for i in range(first, iterations + 1):
                bag = orchestrator.run_trial(i)
                found = [m for m in read_metrics(metrics_jsonl) if m.trial_id == i]
                if not found:
                    where = f" in {metrics_jsonl}" if names.LEARNER in attached else ""
                    raise RunError(
                        f"the learner published trial {i + 1} but no metrics of {i}{where}"
                    )
                report = TrialReport(
                    i,
                    found[-1],
                    time.monotonic() - orchestrator.trial_started,
                    bag,
                    orchestrator.homing_time(i),
                )
                trials.append(report)
                if progress is not None:
                    progress(report)
                write_summary(summary_path, summary(None, running=True))
                if after_trial is not None:
                    after_trial(i, orchestrator)
            stopped = orchestrator.close()
        exit_codes = {name: code for name, (code, _how) in stopped.items()}
        problems = [
            orchestrator.process(name).describe_exit(code)
            + ("" if how in ("SIGINT", "exited") else f" (did not stop on SIGINT; sent {how})")
            for name, (code, how) in stopped.items()
            if code != 0 or how not in ("SIGINT", "exited")
        ]
        if problems:
            raise RunError("a node did not exit cleanly:\n" + "\n".join(problems))
    except BaseException as exc:
        error = "interrupted" if isinstance(exc, KeyboardInterrupt) else str(exc)
        raise
    finally:
        try:
            write_summary(summary_path, summary(error))
        except RunError as exc:
            if error is None:
                raise
            # The run's own error is the cause; the summary's is its consequence.
            print(f"run_trials: {exc}", file=sys.stderr)
    return _run_summary(
        run_dir,
        config,
        params_file,
        key,
        mode,
        iterations,
        trials,
        time.monotonic() - started,
        exit_codes,
    )


def robot_process(run_dir: Path, params_file: Path, mode: str, robot: str) -> NodeProcess | None:
    """The emulated robot of a drive run on it (None otherwise)."""
    if mode != "drive" or robot != "emulated":
        return None
    env = configure_ros_network(env=dict(os.environ))
    env["PYTHONUNBUFFERED"] = "1"
    env["ROS_LOG_DIR"] = str(run_dir / "logs" / "ros")
    return NodeProcess(EMULATED_ROBOT, params_file, run_dir / "logs" / f"{EMULATED_ROBOT}.log", env)


def _run_summary(
    run_dir: Path,
    config: Path,
    params_file: Path,
    key: str,
    mode: str,
    iterations: int,
    trials: Sequence[TrialReport],
    wall_time_s: float,
    exit_codes: dict[str, int],
) -> RunSummary:
    return RunSummary(
        run_dir=run_dir,
        config=config,
        params_file=params_file,
        setting=key,
        mode=mode,
        iterations=iterations,
        trials=tuple(trials),
        bags=tuple(Path(t.bag) for t in trials),
        state_dir=run_dir / "learner",
        metrics_file=run_dir / "metrics.json",
        wall_time_s=wall_time_s,
        exit_codes=exit_codes,
    )


def resume_run(
    run_dir: Path,
    progress: Callable[[TrialReport], None] | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    iterations: int | None = None,
) -> RunSummary:
    """Continue the interrupted run in ``run_dir`` (its ``metrics.json`` says what it was).

    Parameters
    ----------
    run_dir
        The run directory.
    progress, timeout_s
        As for :func:`run_trials`.
    iterations
        Learning iterations (default: the interrupted run's).

    Raises
    ------
    ConfigError
        If ``run_dir`` is not a run directory, or its learner state cannot be used.
    RunError
        As :func:`run_trials`.
    """
    run_dir = Path(run_dir).resolve()
    try:
        meta = json.loads((run_dir / "metrics.json").read_text())
        setting, mode = str(meta["setting"]), str(meta["mode"])
        total = int(meta["iterations"]) if iterations is None else iterations
        namespace = str(meta.get("namespace", "/"))
        robot = str(meta.get("robot", "emulated"))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(
            f"--resume {run_dir}: cannot read what the run was from its metrics.json ({exc})"
        ) from None
    # The run's effective file: the nodes and the learner's state were made with it.
    return run_trials(
        run_dir / "params.yaml",
        setting,
        total,
        run_dir,
        mode=mode,
        progress=progress,
        timeout_s=timeout_s,
        namespace=namespace,
        resume=True,
        robot=robot,
    )


def write_params(
    config: Path,
    setting: str,
    run_dir: Path,
    mode: str = "lockstep",
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> Path:
    """Write ``run_dir/params.yaml``, the file every node of a run starts with, and stop.

    For nodes another host starts (``run_trials --attach``): the file :func:`run_trials`
    writes for the same arguments, with a new run token in ``/**`` (``run_token``) that
    the attached run then uses, so that the nodes started with the file act on its
    commands, arrays and permits. Creates ``run_dir``.

    Raises
    ------
    ConfigError
        If the configuration, setting or mode is invalid.
    """
    from hilc_ros.protocol.labels import RunToken

    from .hosts import with_token

    config = Path(config).resolve()
    run_dir = Path(run_dir).resolve()
    key = parse_setting(setting).key
    run_config = effective_config(HilcConfig.load(config), key, run_dir, mode, overrides)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_config.write(
        run_dir / "params.yaml", f"effective parameters of this run (from {config})"
    )
    return with_token(path, RunToken.new().token)


def _priority_overrides(priority: int) -> dict[str, Mapping[str, Any]]:
    """The ``realtime.priority`` of the two nodes on the 1 kHz path (none if 0)."""
    if not priority:
        return {}
    return {
        node: {"realtime.priority": priority}
        for node in (names.JOINT_SIM, names.CONTROLLER, EMULATED_ROBOT)
    }


def main(argv: Sequence[str] | None = None) -> int:
    """The ``run_trials`` CLI; returns the exit code (2: bad configuration, 1: run failed)."""
    from ..cli import nonnegative_int, positive_float, priority, run_tool, tool_parser

    parser = tool_parser(
        "run_trials",
        "Run an initial trial and N learning iterations of one ILC setting through the "
        "hilc node graph (joint_sim, controller, recorder, learner as processes).",
        "The run directory receives params.yaml, bags/, learner/ (state, metrics.jsonl),\n"
        "logs/<node>.log and metrics.json.\n\n"
        "example:\n  run_trials --config config/hilc.yaml --setting refilc_l+trqilc_l "
        "--iterations 10 --run-dir runs/demo\n\n"
        "across hosts (docs/DEPLOYMENT.md):\n"
        "  run_trials --run-dir runs/demo --write-params   # then start the robot's nodes\n"
        "  run_trials --run-dir runs/demo --attach /rig1 --start recorder,learner",
    )
    parser.add_argument(
        "--config", type=Path, default=None, help="parameter file (default: the installed one)"
    )
    parser.add_argument("--setting", default="refilc_l+trqilc_l", help="ILC setting")
    parser.add_argument(
        "--iterations",
        type=nonnegative_int,
        default=None,
        help="learning iterations (default 10, or the resumed run's)",
    )
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--run-dir", type=Path, help="a new run directory")
    where.add_argument(
        "--resume",
        type=Path,
        metavar="DIR",
        help="continue the interrupted run in DIR (its setting, mode and parameters; "
        "partial bags are moved to DIR/set_aside/ and their trials run again)",
    )
    parser.add_argument(
        "--mode",
        choices=MODES,
        default="lockstep",
        help="lockstep (deterministic, joint_sim), realtime (joint_sim on the wall clock) or "
        "drive (a ros2_control drive in joint_sim's place: the controller homes the joint "
        "and makes the trials; docs/ROBOT.md)",
    )
    parser.add_argument(
        "--robot",
        choices=ROBOTS,
        default="emulated",
        help="drive mode: emulated (joint_sim's plant behind an emulated ros2_control "
        "robot, started by the run) or external (your robot's drive, already running)",
    )
    parser.add_argument(
        "--rt-priority",
        type=priority,
        default=0,
        metavar="N",
        help="realtime mode: SCHED_FIFO priority 1-99 of joint_sim and the controller "
        "(their realtime.priority; 0: ordinary scheduling; needs the privilege, else a "
        "warning)",
    )
    parser.add_argument(
        "--namespace", default="/", help="the graph's namespace, e.g. /rig1 (default /)"
    )
    parser.add_argument(
        "--attach",
        metavar="NAMESPACE",
        default=None,
        help="drive the graph already running in NAMESPACE (e.g. on another host), starting "
        "only the nodes of --start; the running nodes must use RUN_DIR/params.yaml as "
        "--write-params wrote it",
    )
    parser.add_argument(
        "--start",
        default="",
        metavar="NODES",
        help="with --attach: the nodes to start here, comma-separated (e.g. recorder,learner)",
    )
    parser.add_argument(
        "--write-params",
        action="store_true",
        help="write RUN_DIR/params.yaml (what each host's nodes start with), print the nodes' "
        "command lines and exit",
    )
    parser.add_argument(
        "--timeout",
        type=positive_float,
        default=DEFAULT_TIMEOUT_S,
        help="longest wait for a step [s]",
    )
    args = parser.parse_args(argv)

    def body() -> int:
        from .hosts import node_command, parse_nodes

        if args.start and args.attach is None:
            raise ConfigError("--start: only with --attach NAMESPACE (else every node starts)")
        if args.resume is not None and (args.attach is not None or args.write_params):
            raise ConfigError("--resume: not with --attach or --write-params")
        namespace = args.namespace if args.attach is None else args.attach
        if args.write_params:
            path = write_params(
                args.config or default_config_path(),
                args.setting,
                args.run_dir,
                mode=args.mode,
                overrides=_priority_overrides(args.rt_priority),
            )
            print(path)
            for name in names.NODES:
                print(" ".join(node_command(name, path, namespace)))
            return 0
        try:
            if args.resume is not None:
                summary = resume_run(
                    args.resume,
                    progress=lambda report: print(report, flush=True),
                    timeout_s=args.timeout,
                    iterations=args.iterations,
                )
            else:
                summary = run_trials(
                    args.config or default_config_path(),
                    args.setting,
                    10 if args.iterations is None else args.iterations,
                    args.run_dir,
                    mode=args.mode,
                    overrides=_priority_overrides(args.rt_priority),
                    progress=lambda report: print(report, flush=True),
                    timeout_s=args.timeout,
                    namespace=namespace,
                    start=None if args.attach is None else parse_nodes(args.start),
                    robot=args.robot,
                )
        except RunError as exc:
            where = args.resume or args.run_dir
            raise RunError(f"{exc}; continue with: run_trials --resume {where}") from None
        print(
            f"{summary.setting}: {len(summary.trials)} trials in {summary.wall_time_s:.1f} s; "
            f"results in {summary.run_dir}"
        )
        return 0

    return run_tool("run_trials", body)
