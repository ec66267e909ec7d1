"""``identify``: the joint's nominal model identified through the node graph.

Two steps (the library is :mod:`hilc_core.identification`):

``identify record``
    One identification trial through the real nodes (``joint_sim``, ``controller``,
    ``recorder``; no learner): the excitation of the ``identification`` section
    (:func:`hilc_core.identification.design_excitation`) is checked against the limits
    with the ``/**`` model as prior, then published on ``learner/next_trial`` by this tool
    itself (the learner's message and QoS), and the trial, as long as the excitation
    (``trajectory.duration`` overridden), is recorded as a bag like any trial. The
    excitation's timeline, which the bag's custom data cannot hold (the recorder writes
    it), goes into ``identification.json`` inside the bag directory.
``identify fit BAG...``
    Reads the bags (:func:`hilc_ros.bag.read_trial`) and their ``identification.json``,
    refuses a trial in which the motor reversed, the torque saturated or the load left
    its range, fits (:func:`hilc_core.identification.identify`) and writes
    ``identified_model.yaml`` (the ``/**`` ``model:`` section), ``identified.json`` (the
    parameters with their intervals, against the simulator's true values when its
    configuration is given) and the plots ``frf_<joint>.png``, ``spectra_<joint>.png``.
``identify run``
    Both, in one run directory.

:func:`identified_model` is the library form of ``run``, for the main job's "identified"
case.

A run directory of ``record`` holds::

    params.yaml      the effective parameter file the nodes started with
    bags/trial_000/  the trial's bag, and identification.json in it
    logs/            <node>.log of each node
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from hilc_core.config import ConfigError, to_params
from hilc_core.identification import (
    Excitation,
    IdentificationError,
    IdentificationResult,
    IdentTrial,
    JointIdentification,
    SafetyReport,
    Timeline,
    design_excitation,
    identify,
    model_response,
    predict_trial,
    safety_report,
)
from hilc_core.models import joint_models
from hilc_core.params import ModelParams
from hilc_core.types import FloatArray
from hilc_ros.bag import KEY_DT, KEY_JOINT_NAMES, KEY_N_SAMPLES, BagError, read_metadata, read_trial
from hilc_ros.protocol import names, pack_feedforward
from hilc_ros.protocol.qos import topic_profile
from matplotlib.figure import Figure

from . import report
from .config import HilcConfig, default_config_path
from .orchestrate import DEFAULT_TIMEOUT_S, Orchestrator, RunError, effective_config
from .orchestrate.run import DRIVE_NODES, ROBOTS, emulated_drive, robot_process

#: The excitation's metadata, in the bag directory beside ``metadata.yaml``.
METADATA_FILE = "identification.json"
#: The nodes of an identification trial (no learner: this tool publishes the arrays).
NODES = (names.JOINT_SIM, names.CONTROLLER, names.RECORDER)
#: The trial id of the identification trial in its run directory.
TRIAL_ID = 0
#: Wall time between two progress lines while the trial runs [s].
PROGRESS_PERIOD_S = 2.0
#: The relative mismatch of the recorded ramp speed that marks another trial's arrays.
RAMP_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Recording:
    """What :func:`record` did.

    Attributes
    ----------
    run_dir
        The run directory.
    bag
        The trial's bag directory.
    metadata
        Its ``identification.json``.
    excitation
        The design that ran.
    predicted
        The safety check of the trial predicted with the ``/**`` model, per joint.
    wall_time_s
        Wall time from the start of the nodes to their exit [s].
    """

    run_dir: Path
    bag: Path
    metadata: Path
    excitation: Excitation
    predicted: tuple[SafetyReport, ...]
    wall_time_s: float


def identification_config(
    config: HilcConfig, excitation: Excitation, run_dir: Path, mode: str = "lockstep"
) -> HilcConfig:
    """The configuration of an identification run: ``config`` with the trial as long as
    the excitation, in ``mode`` (lockstep by default; ``drive``: on a robot's drive, the
    trial homed to as any), the bags under ``run_dir`` (see
    :func:`hilc_experiment.orchestrate.effective_config`).

    The excitation has no desired load trajectory, so a load-error bound
    (``controller.safety.max_load_error``) is off for it; the motor's stays.

    Raises
    ------
    ConfigError
        If the excitation's length is not a whole trial of the configured ``dt``.
    """
    dt = config.common.dt
    duration = excitation.n_samples * dt
    overrides: dict[str, Any] = {
        "/**": {"trajectory": {"duration": duration}},
        names.CONTROLLER: {"safety": {"max_load_error": 0.0}},
    }
    if mode == "drive":
        overrides = {**emulated_drive(config), **overrides}
        overrides["/**"] = {**emulated_drive(config).get("/**", {}), **overrides["/**"]}
    run = effective_config(config, "none", run_dir, mode, overrides)
    if run.common.n_samples != excitation.n_samples:
        raise ConfigError(
            f"identification.excitation: {excitation.n_samples} samples of {dt} s do not make "
            f"a trial (trajectory.duration {duration} s gives {run.common.n_samples})"
        )
    return run


def predict(config: HilcConfig, excitation: Excitation) -> tuple[SafetyReport, ...]:
    """The design's trial predicted with the ``/**`` model as prior, checked per joint."""
    common, ident = config.common, config.identification
    rec = predict_trial(excitation, common.model, common.feedback, ident.safety.prior_friction).data
    return tuple(
        safety_report(
            excitation.timeline,
            rec.torque[j],
            rec.motor[j],
            rec.load[j],
            ident.safety,
            common.feedback.torque_limit[j],
        )
        for j in range(common.n_joints)
    )


def _describe(report: SafetyReport) -> str:
    lo, hi = report.motor_speed_range
    return (
        f"peak torque {report.peak_torque:.2f} N m, motor speed {lo:.1f} to {hi:.1f} rad/s, "
        f"load {report.load_range[0]:.2f} to {report.load_range[1]:.2f} rad"
    )


class _Progress:
    """Progress lines while the trial runs: joint_sim's sample count from /diagnostics."""

    def __init__(
        self, orchestrator: Orchestrator, n_samples: int, dt: float, say: Callable[[str], None]
    ) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.n_samples, self.dt, self.say = n_samples, dt, say
        self.samples: int | None = None
        self.started: float | None = None
        node = orchestrator.ros.node
        self._subscription = node.create_subscription(
            DiagnosticArray,
            names.DIAGNOSTICS,
            self._on_diagnostics,
            topic_profile(names.DIAGNOSTICS),
        )
        self._timer = node.create_timer(PROGRESS_PERIOD_S, self._tick)

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if f"{names.JOINT_SIM}:" in status.name:
                values = {kv.key: kv.value for kv in status.values}
                if values.get("samples", "").isdigit():
                    self.samples = int(values["samples"])

    def _tick(self) -> None:
        if self.started is None:
            return
        k = self.samples if self.samples is not None else 0
        elapsed = time.monotonic() - self.started
        self.say(
            f"  recording: sample {k} of {self.n_samples} ({k * self.dt:.1f} of "
            f"{self.n_samples * self.dt:.1f} s of trial time), {elapsed:.0f} s"
        )


def record(
    config: HilcConfig,
    run_dir: Path,
    *,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    namespace: str = "/",
    say: Callable[[str], None] = print,
    mode: str = "lockstep",
    robot: str = "emulated",
) -> Recording:
    """Run one identification trial through the node graph and record it.

    Parameters
    ----------
    config
        The configuration (its ``identification`` section designs the trial; its ``/**``
        model is the prior the design is checked with).
    run_dir
        A new run directory (see the module's docstring).
    timeout_s
        Longest wait for any one step [s].
    namespace
        The graph's namespace.
    say
        Progress lines.
    mode
        ``lockstep`` (joint_sim) or ``drive`` (a robot's drive: the controller homes the
        joint to the excitation's start first, as for any trial).
    robot
        ``drive`` mode: ``emulated`` or ``external`` (see :func:`run_trials`).

    Returns
    -------
    Recording

    Raises
    ------
    ConfigError
        If the design is invalid, the prediction breaks a limit, or ``run_dir`` holds a
        trial already.
    RunError
        If a node died or did not exit cleanly, a call was refused or a step timed out.
    """
    run_dir = Path(run_dir).resolve()
    excitation = design_excitation(config.identification.excitation, config.common.dt)
    tl = excitation.timeline
    say(
        f"excitation: {len(excitation.lines)} lines from {excitation.frequencies[0]:g} to "
        f"{excitation.frequencies[-1]:g} Hz, {len(tl.detection)} detection lines, "
        f"{tl.periods} periods of {tl.period * tl.dt:g} s on a ramp at "
        f"{tl.motor_velocity:.2f} rad/s; {excitation.n_samples * tl.dt:g} s in all"
    )
    predicted = predict(config, excitation)
    for name, rep in zip(config.common.joint_names, predicted, strict=True):
        say(f"  predicted with the /** model, joint {name}: {_describe(rep)}")
        if not rep.ok:
            raise ConfigError(
                f"identification: the trial predicted with the /** model breaks a limit "
                f"(joint {name}): {'; '.join(rep.problems)}"
            )
    bags = run_dir / "bags"
    if bags.exists() and any(bags.iterdir()):
        raise ConfigError(f"{run_dir}: already holds bags ({bags}); choose a new run directory")
    for sub in ("bags", "logs"):
        (run_dir / sub).mkdir(parents=True, exist_ok=True)
    run_config = identification_config(config, excitation, run_dir, mode)
    params = run_config.write(
        run_dir / "params.yaml", "effective parameters of this identification run"
    )
    ff = excitation.feedforward(TRIAL_ID, config.common.n_joints)
    started = time.monotonic()
    nodes = tuple(n for n in DRIVE_NODES if n != names.LEARNER) if mode == "drive" else NODES
    say(f"starting {', '.join(nodes)} (logs in {run_dir / 'logs'})")
    orchestrator = Orchestrator(
        run_dir,
        timeout_s,
        nodes=nodes,
        n_samples=excitation.n_samples,
        namespace=namespace,
        robot=robot_process(run_dir, params, mode, robot),
    )
    with orchestrator:
        from std_msgs.msg import Float64MultiArray

        node = orchestrator.ros.node
        publisher = node.create_publisher(
            Float64MultiArray, names.NEXT_TRIAL, topic_profile(names.NEXT_TRIAL)
        )
        publisher.publish(pack_feedforward(ff, orchestrator.token))
        progress = _Progress(orchestrator, excitation.n_samples, tl.dt, say)
        orchestrator.wait_until_ready(TRIAL_ID)
        say(f"nodes active, the controller holds the excitation; trial {TRIAL_ID} starts")
        progress.started = time.monotonic()
        bag = Path(orchestrator.run_trial(TRIAL_ID, await_next=False))
        say(f"  recorded {bag} in {time.monotonic() - progress.started:.1f} s")
        # Beside the bag at once: a bag without its timeline cannot be identified from.
        metadata = report.write_json(
            {
                **tl.to_dict(),
                "trial_id": TRIAL_ID,
                "n_samples": excitation.n_samples,
                "joint_names": list(config.common.joint_names),
                "excitation": to_params(excitation.params),
                "design": excitation.summary(),
                "predicted": [r.to_dict() for r in predicted],
            },
            bag / METADATA_FILE,
        )
        stopped = orchestrator.close()
    failed = [
        orchestrator.process(name).describe_exit(code)
        for name, (code, _how) in stopped.items()
        if code != 0
    ]
    if failed:
        raise RunError("a node did not exit cleanly:\n" + "\n".join(failed))
    return Recording(run_dir, bag, metadata, excitation, predicted, time.monotonic() - started)


# ---------------------------------------------------------------------------- reading
def read_identification_trial(bag: Path) -> tuple[IdentTrial, tuple[str, ...]]:
    """An identification trial's bag and its ``identification.json``.

    Returns
    -------
    tuple
        The trial, and its joints' names.

    Raises
    ------
    IdentificationError
        If the metadata file is missing or invalid, belongs to another trial, or the
        recorded arrays are not its excitation.
    BagError
        If the bag is missing, unreadable, truncated or of another length.
    """
    bag = Path(bag)
    info = read_metadata(bag)
    path = bag / METADATA_FILE
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise IdentificationError(
            f"{bag}: not an identification trial, or its excitation's metadata is missing: "
            f"no {METADATA_FILE} in the bag directory (`identify record` writes it)"
        ) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise IdentificationError(f"{path}: cannot read the metadata ({exc})") from None
    if not isinstance(meta, dict):
        raise IdentificationError(f"{path}: expected a JSON object")
    timeline = Timeline.from_dict(meta, str(path))
    custom = {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}
    # The recorder's custom data says what the bag holds; the metadata file must agree.
    recorded = {
        "n_samples": custom.get(KEY_N_SAMPLES),
        "dt": custom.get(KEY_DT),
        "joint_names": custom.get(KEY_JOINT_NAMES),
    }
    try:
        n_samples = int(recorded["n_samples"] or meta["n_samples"])
        dt = float(recorded["dt"] or timeline.dt)
        names_text = recorded["joint_names"]
        joint_names = tuple(json.loads(names_text) if names_text else meta["joint_names"])
    except (KeyError, ValueError, TypeError) as exc:
        raise IdentificationError(
            f"{bag}: cannot tell the trial's length and joints ({exc})"
        ) from None
    if n_samples != meta.get("n_samples") or dt != timeline.dt:
        raise IdentificationError(
            f"{bag}: {METADATA_FILE} describes a trial of {meta.get('n_samples')} samples of "
            f"{timeline.dt} s, the bag holds {n_samples} of {dt} s: metadata of another trial"
        )
    rec = read_trial(bag, len(joint_names), n_samples, dt)
    if rec.trial_id != meta.get("trial_id"):
        raise IdentificationError(
            f"{bag}: holds trial {rec.trial_id}, {METADATA_FILE} describes trial "
            f"{meta.get('trial_id')}"
        )
    m = timeline.measured
    if m.stop <= n_samples:
        slope = np.diff(rec.feedforward.motor_reference[:, m], axis=1) / dt
        expected = timeline.motor_velocity
        if np.max(np.abs(slope - expected)) > RAMP_TOLERANCE * max(abs(expected), 1.0):
            raise IdentificationError(
                f"{bag}: not an identification trial: the recorded motor reference is not "
                f"the ramp at {expected:g} rad/s of its {METADATA_FILE}"
            )
    trial = IdentTrial(
        timeline,
        rec.data.torque,
        rec.data.motor,
        rec.data.load,
        rec.feedforward.torque,
        str(bag),
    )
    return trial, joint_names


def check_recorded(trial: IdentTrial, config: HilcConfig, joint_names: Sequence[str]) -> None:
    """Refuse a recorded trial that broke a limit (the linearization then does not hold).

    Raises
    ------
    IdentificationError
        Naming the bag, the joint and what went wrong.
    """
    limits = config.identification.safety
    for j, name in enumerate(joint_names):
        rep = trial.safety(j, limits, config.common.feedback.torque_limit[j])
        if not rep.ok:
            raise IdentificationError(
                f"{trial.source}: joint {name}: {'; '.join(rep.problems)} ({_describe(rep)}); "
                "not fitted"
            )


def fit_bags(bags: Sequence[Path], config: HilcConfig) -> IdentificationResult:
    """Identify the model from identification-trial bags (:func:`read_identification_trial`,
    :func:`check_recorded`, :func:`hilc_core.identification.identify`).

    Raises
    ------
    IdentificationError, BagError
        If a bag cannot be read or identified from; ConfigError if its joints are not the
        configuration's.
    """
    trials = []
    for bag in bags:
        trial, joint_names = read_identification_trial(Path(bag))
        if tuple(joint_names) != config.common.joint_names:
            raise ConfigError(
                f"{bag}: joints {list(joint_names)}, the configuration has "
                f"{list(config.common.joint_names)}"
            )
        check_recorded(trial, config, joint_names)
        trials.append(trial)
    return identify(
        trials,
        config.common.model.gear_ratio,
        config.identification.fit,
        config.common.joint_names,
    )


# ---------------------------------------------------------------------------- outputs
def _unwrapped_degrees(g: np.ndarray) -> FloatArray:
    return np.asarray(np.degrees(np.unwrap(np.angle(g))), dtype=float)


def plot_frf(
    joint: JointIdentification, path: Path, title: str, true: ModelParams | None = None
) -> Path:
    """Measured FRFs (2-sigma bands) against the fitted (and the true) responses.

    The measured phase is drawn as the fit's unwrapped phase plus the measured deviation
    from it: the noisy high lines of ``P_lu`` would otherwise unwrap onto other branches.
    """
    frf = joint.frf
    dense = np.geomspace(max(frf.freq[0] * 0.8, 0.1), frf.freq[-1] * 1.1, 1500)
    fitted = joint_models(joint.physical.model, frf.dt)
    curves: dict[str, tuple[np.ndarray, np.ndarray]] = {
        "physical fit": model_response(fitted, dense)
    }
    if joint.lti is not None:
        curves["general LTI fit"] = joint.lti.response(dense)
    if true is not None:
        curves["true plant"] = model_response(joint_models(true, frf.dt), dense)
    at_lines = model_response(fitted, frf.freq)
    fig = Figure(figsize=(12, 7.5))
    axes = fig.subplots(2, 2, sharex=True)
    for col, (i, name) in enumerate(((0, "P_mu (motor)"), (1, "P_lu (load)"))):
        g = (frf.pmu, frf.plu)[i]
        sd = np.sqrt((frf.var_pmu, frf.var_plu)[i])
        ax_m, ax_p = axes[0, col], axes[1, col]
        ax_m.fill_between(
            frf.freq,
            np.maximum(np.abs(g) - 2 * sd, np.abs(g) * 1e-3),
            np.abs(g) + 2 * sd,
            color="0.8",
            label="measured +- 2 sigma",
        )
        ax_m.loglog(frf.freq, np.abs(g), "k.", ms=4, label="measured")
        reference = _unwrapped_degrees(at_lines[i])
        ax_p.semilogx(frf.freq, reference + np.degrees(np.angle(g / at_lines[i])), "k.", ms=4)
        for k, (label, response) in enumerate(curves.items()):
            h = response[i]
            style = ("-", "--", ":")[k % 3]
            ax_m.loglog(dense, np.abs(h), style, lw=1.2, label=label)
            phase = _unwrapped_degrees(h)
            phase += 360.0 * np.round((reference[0] - np.interp(frf.freq[0], dense, phase)) / 360.0)
            ax_p.semilogx(dense, phase, style, lw=1.2)
        ax_m.set_title(name)
        ax_m.set_ylabel("|P| [rad/(N m)]")
        ax_p.set_ylabel("phase [deg]")
        ax_p.set_xlabel("frequency [Hz]")
        for ax in (ax_m, ax_p):
            ax.grid(True, which="both", alpha=0.3)
        ax_m.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_spectra(joint: JointIdentification, path: Path, title: str) -> Path:
    """Output spectra over all bins: excited lines, detection lines, the rest, and the
    standard error over periods (where the disturbances and distortions put power)."""
    sp = joint.frf.spectra
    f = sp["freq"]
    lines, det = sp["lines"], sp["detection"]
    other = np.setdiff1d(np.arange(1, len(f)), np.concatenate([lines, det]))
    fig = Figure(figsize=(11, 10))
    axes = fig.subplots(3, 1, sharex=True)
    for ax, key, label in zip(
        axes,
        ("U", "Ym", "Yl"),
        ("torque u [N m]", "motor angle [rad]", "load angle [rad]"),
        strict=True,
    ):
        x = np.abs(sp[key])
        ax.loglog(f[other], x[other], ".", color="tab:green", ms=2, alpha=0.5, label="unexcited")
        ax.loglog(f[lines], x[lines], "k.", ms=5, label="excited")
        ax.loglog(f[det], x[det], "o", color="tab:red", ms=5, label="detection lines")
        ax.loglog(
            f[1:], np.abs(sp["se_" + key])[1:], "-", lw=0.6, alpha=0.6, label="s.e. over periods"
        )
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xlim(f[1] * 0.8, min(f[-1], 4 * joint.frf.freq[-1]))
    axes[0].legend(fontsize=8, ncol=2)
    axes[0].set_title(title)
    axes[-1].set_xlabel("frequency [Hz]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def write_outputs(
    result: IdentificationResult, out: Path, true: ModelParams | None = None
) -> dict[str, Path]:
    """``identified_model.yaml``, ``identified.json`` and the plots, in ``out``; name ->
    path."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {"model": out / "identified_model.yaml", "json": out / "identified.json"}
    paths["model"].write_text(result.yaml())
    report.write_json(result.to_dict(true), paths["json"])
    for j, (name, joint) in enumerate(zip(result.joint_names, result.joints, strict=True)):
        truth = None if true is None else true.joint(j)
        paths[f"frf_{name}"] = plot_frf(joint, out / f"frf_{name}.png", f"joint {name}", truth)
        paths[f"spectra_{name}"] = plot_spectra(joint, out / f"spectra_{name}.png", f"joint {name}")
    return paths


def identified_model(
    config: HilcConfig,
    work_dir: Path,
    *,
    true: ModelParams | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    say: Callable[[str], None] = print,
    mode: str = "lockstep",
) -> IdentificationResult:
    """Record an identification trial through the graph and identify the model from it.

    ``work_dir/record`` is the run directory (:func:`record`); ``work_dir`` receives the
    outputs of :func:`write_outputs` (with ``true``, e.g. the simulator's plant, beside
    the identified values). The main job's "identified" case takes ``result.model`` as
    its nominal model and ``result.rows(true)`` for its report.

    Raises
    ------
    ConfigError, IdentificationError, BagError, RunError
        As :func:`record` and :func:`fit_bags`.
    """
    recording = record(config, Path(work_dir) / "record", timeout_s=timeout_s, say=say, mode=mode)
    result = fit_bags([recording.bag], config)
    write_outputs(result, Path(work_dir), true)
    return result


# ---------------------------------------------------------------------------- CLI
def _config(path: Path | None) -> HilcConfig:
    return HilcConfig.load(path or default_config_path())


def _fit_and_write(
    bags: Sequence[Path], config: HilcConfig, out: Path, sim_config: Path | None
) -> None:
    true = None if sim_config is None else HilcConfig.load(sim_config).sim.plant
    result = fit_bags(bags, config)
    paths = write_outputs(result, out, true)
    print(result.report(true))
    print(f"model section: {paths['model']}; parameters: {paths['json']}; plots in {out}")


def main(argv: Sequence[str] | None = None) -> int:
    """The ``identify`` console script; the exit code (2: bad configuration or data,
    1: the run failed, 130: interrupted)."""
    from .cli import positive_float, run_tool, tool_parser

    parser = tool_parser(
        "identify",
        "Identify the joint's nominal model (eqs. 34-40) from one closed-loop "
        "identification trial through the hilc node graph.",
        "examples:\n"
        "  identify record --config config/hilc.yaml --run-dir runs/ident\n"
        "  identify fit runs/ident/bags/trial_000 --config config/hilc.yaml "
        "--out runs/ident --sim-config config/hilc.yaml\n"
        "  identify run --config config/hilc.yaml --run-dir runs/ident",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    config_help = "parameter file (default: the installed one)"
    rec = sub.add_parser("record", help="run and record one identification trial")
    fit = sub.add_parser("fit", help="fit the model to identification-trial bags")
    both = sub.add_parser("run", help="record, then fit, in one run directory")
    for p in (rec, fit, both):
        p.add_argument("--config", type=Path, default=None, help=config_help)
    for p in (rec, both):
        p.add_argument("--run-dir", type=Path, required=True, help="a new run directory")
        p.add_argument(
            "--timeout",
            type=positive_float,
            default=DEFAULT_TIMEOUT_S,
            help="longest wait for a step [s]",
        )
        p.add_argument("--namespace", default="/", help="the graph's namespace (default /)")
        p.add_argument(
            "--mode",
            choices=("lockstep", "drive"),
            default="lockstep",
            help="lockstep (joint_sim) or drive (a ros2_control drive: homed first; docs/ROBOT.md)",
        )
        p.add_argument(
            "--robot",
            choices=ROBOTS,
            default="emulated",
            help="drive mode: emulated (started here) or external (your robot's drive)",
        )
    fit.add_argument("bags", nargs="+", type=Path, help="identification-trial bag directories")
    fit.add_argument("--out", type=Path, default=Path("."), help="output directory")
    for p in (fit, both):
        p.add_argument(
            "--sim-config",
            type=Path,
            default=None,
            help="a parameter file whose joint_sim plant is the truth (simulation only)",
        )
    args = parser.parse_args(argv)

    def body() -> None:
        config = _config(args.config)
        if args.command in ("record", "run"):
            recording = record(
                config,
                args.run_dir,
                timeout_s=args.timeout,
                namespace=args.namespace,
                say=lambda line: print(line, flush=True),
                mode=args.mode,
                robot=args.robot,
            )
            print(f"identification trial recorded: {recording.bag}")
            if args.command == "run":
                _fit_and_write([recording.bag], config, recording.run_dir, args.sim_config)
        else:
            _fit_and_write(args.bags, config, args.out, args.sim_config)

    return run_tool("identify", body, data_errors=(IdentificationError, BagError))


if __name__ == "__main__":
    sys.exit(main())


__all__ = [
    "METADATA_FILE",
    "NODES",
    "Recording",
    "check_recorded",
    "fit_bags",
    "identification_config",
    "identified_model",
    "main",
    "plot_frf",
    "plot_spectra",
    "predict",
    "read_identification_trial",
    "record",
    "write_outputs",
]
