"""Benchmark: issue 17's goals for the identified model, through the node graph.

1. ``identification``: one identification trial of the configured design (20 s) through
   the real nodes (``identify``'s :func:`hilc_experiment.identify.identified_model`:
   joint_sim, controller, recorder in lockstep), its bag fitted; every parameter against
   the simulator's true value, its 95 % interval, the goal (Jm, Jl, kj within 5 %, dj,
   dm within 25 %, every true value inside its interval); the wall time.
2. ``ilc``: each of the configured settings through the graph
   (:func:`hilc_experiment.orchestrate.run_trials`), once with the accurate nominal model
   (the simulator's plant) and once with the identified one; the goal: the identified
   case's final load RMS within 1.1 times the accurate case's. At the encoder floor the
   last iteration alone fluctuates from one iteration to the next, so the ratio of the
   means of the last five iterations is reported too.
3. Offline, on the same simulator (lockstep makes the graph's trial bit-identical to
   :func:`hilc_core.runner.run_trial` around it, which test/test_identify_graph.py checks):
   ``realizations``: the design with other random phases (the simulator has no random
   noise of its own), the spread of the errors against the reported standard errors and
   the coverage of the intervals; ``sensor_noise``: the same with joint_sim's encoder
   noise on (about half a count, seeded per run); ``torque_noise``: the linear plant
   with white motor torque noise instead of the simulator (a random input disturbance);
   ``operating_point``: the ramp speed against the bias of ``dm`` (friction's Stribeck
   slope adds to it).

``--quick``: 2 learning iterations instead of the configured ones, 6 realizations, 4
runs of each noise, 2 per speed. One run of each graph figure (minutes of lockstep trials): these
are single measurements; the offline figures are statistics over runs.

Run alone: ``.venv/bin/python bench/bench_identify.py [--quick] [--out FILE]``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from bench_ros import work_dir
from bench_simulator import CONFIG
from hilc_core.controller import FeedbackController
from hilc_core.identification import (
    FITTED,
    ExcitationParams,
    IdentTrial,
    design_excitation,
    identify,
)
from hilc_core.params import ModelParams
from hilc_core.runner import LinearPlant, Plant, run_trial
from hilc_experiment.bench import bench_parser, run_alone
from hilc_experiment.config import HilcConfig
from hilc_experiment.experiment import case_config
from hilc_experiment.identify import identified_model
from hilc_experiment.orchestrate import run_trials
from joint_sim.plant import JointSimulator

#: Issue 17's goals: the largest relative error of each parameter.
GOALS = {"jm": 0.05, "jl": 0.05, "kj": 0.05, "dj": 0.25, "dm": 0.25}
#: The ILC goal: identified final RMS at most this times the accurate case's.
ILC_RATIO = 1.1
#: Iterations averaged for the ratio of means (the floor fluctuates per iteration).
LAST = 5
#: Per-step timeout of the graph runs [s].
STEP_TIMEOUT_S = 120.0
#: Minimum motor speeds of the operating-point study [rad/s] (rounded up to odd lines:
#: 7.85, 11.0, 14.1).
SPEEDS = (7.0, 10.0, 13.0)
#: Standard deviation of the white motor torque noise of the ``torque_noise`` runs [N m]
#: (a random disturbance at the input, which no part of the simulator makes).
TORQUE_NOISE = 0.005


def _identification(config: HilcConfig, work: Path, say: Callable[[str], None]) -> dict[str, Any]:
    true = config.sim.plant
    start = time.monotonic()
    result = identified_model(
        config, work, true=true, timeout_s=STEP_TIMEOUT_S, say=lambda s: say(f"    {s}")
    )
    wall = time.monotonic() - start
    rows = [r.to_dict() for r in result.rows(true)]
    for r in rows:
        r["goal"] = GOALS[r["parameter"]]
        r["within_goal"] = abs(r["error"]) <= r["goal"]
    design = design_excitation(config.identification.excitation, config.common.dt)
    lti = result.joints[0].lti
    return {
        "trial_s": design.n_samples * config.common.dt,
        "wall_s": wall,
        "bag": result.sources[0],
        "parameters": rows,
        "all_within_goals": all(r["within_goal"] for r in rows),
        "all_inside": all(r["inside"] for r in rows),
        "chi2_red": result.joints[0].physical.chi2_red,
        "lti_p_value": None if lti is None else lti.p_value,
        "model": dataclasses.asdict(result.model),
    }


def _final(metrics: Sequence[Any]) -> tuple[float, float]:
    """Final load RMS (worst joint) and the mean of the last LAST iterations [rad]."""
    rms = [max(m.load_rms) for m in metrics]
    return rms[-1], float(np.mean(rms[-LAST:]))


def _ilc(
    config: HilcConfig,
    identified: ModelParams,
    iterations: int,
    work: Path,
    say: Callable[[str], None],
) -> dict[str, Any]:
    out: dict[str, Any] = {"iterations": iterations, "settings": {}}
    for setting in config.experiment.settings:
        row: dict[str, Any] = {}
        for case, nominal in (("accurate", config.sim.plant), ("identified", identified)):
            run_dir = work / case / setting
            run_dir.mkdir(parents=True, exist_ok=True)
            path = case_config(config, nominal, setting).write(run_dir / "case.yaml")
            start = time.monotonic()
            summary = run_trials(path, setting, iterations, run_dir, timeout_s=STEP_TIMEOUT_S)
            final, mean_last = _final(summary.metrics)
            row[case] = {
                "final_load_rms": final,
                "mean_last_load_rms": mean_last,
                "load_rms": [max(m.load_rms) for m in summary.metrics],
                "wall_s": time.monotonic() - start,
            }
            say(f"    {setting}, {case} model: final RMS {final:.3e} rad")
        row["ratio_final"] = row["identified"]["final_load_rms"] / row["accurate"]["final_load_rms"]
        row["ratio_mean_last"] = (
            row["identified"]["mean_last_load_rms"] / row["accurate"]["mean_last_load_rms"]
        )
        row["within_goal"] = row["ratio_final"] <= ILC_RATIO
        out["settings"][setting] = row
    out["all_within_goal"] = all(r["within_goal"] for r in out["settings"].values())
    return out


def _offline_fit(
    config: HilcConfig,
    params: ExcitationParams,
    seed: int | None = None,
    torque_noise: float = 0.0,
) -> dict[str, tuple[float, float, bool]]:
    """One offline identification: parameter -> (log error, rel. s.e., true inside).

    ``torque_noise`` > 0: on the linear plant of the simulator's true parameters, with
    white motor torque noise of that standard deviation [N m] (seeded by ``seed``), in
    place of the simulator.
    """
    common, sim = config.common, config.sim
    ex = design_excitation(params, common.dt)
    controller = FeedbackController.from_params(common.feedback, common.dt)
    plant: Plant = JointSimulator(common, sim)
    if torque_noise > 0.0:
        noise = np.random.default_rng(seed).normal(0.0, torque_noise, (1, ex.n_samples))
        plant = LinearPlant(sim.plant, common.dt, motor_disturbance=noise)
    record = run_trial(plant, controller, ex.feedforward(0, 1), seed)
    fit = (
        identify(
            [IdentTrial.of_record(ex, record)],
            common.model.gear_ratio,
            dataclasses.replace(config.identification.fit, general=False),
        )
        .joints[0]
        .physical
    )
    out = {}
    for p in FITTED:
        true = getattr(sim.plant, p)[0]
        lo, hi = fit.ci95[p]
        out[p] = (math.log(fit.values[p] / true), fit.rel_se[p], lo <= true <= hi)
    return out


def _statistics(runs: Sequence[dict[str, tuple[float, float, bool]]]) -> dict[str, Any]:
    out: dict[str, Any] = {"runs": len(runs)}
    for p in FITTED:
        err = np.array([r[p][0] for r in runs])
        se = np.array([r[p][1] for r in runs])
        out[p] = {
            "bias": float(np.mean(err)),
            "sd": float(np.std(err, ddof=1)) if len(runs) > 1 else 0.0,
            "mean_se": float(np.mean(se)),
            "rms_z": float(np.sqrt(np.mean((err / se) ** 2))),
            "coverage": float(np.mean([r[p][2] for r in runs])),
            "max_abs_error": float(np.max(np.abs(err))),
        }
    return out


def _offline(config: HilcConfig, quick: bool, say: Callable[[str], None]) -> dict[str, Any]:
    base = config.identification.excitation
    n_real, n_noise, n_speed = (6, 4, 2) if quick else (40, 20, 5)
    say(f"    {n_real} phase realizations")
    realizations = [
        _offline_fit(config, dataclasses.replace(base, seed=s)) for s in range(1, n_real + 1)
    ]
    say(f"    {n_noise} runs with encoder noise")
    noisy = config.updated({"joint_sim": {"noise": {"enabled": True}}})
    noise = [_offline_fit(noisy, dataclasses.replace(base, seed=s), seed=s) for s in range(n_noise)]
    say(f"    {n_noise} runs of the linear plant with white torque noise")
    torque = [
        _offline_fit(config, dataclasses.replace(base, seed=s), s, TORQUE_NOISE)
        for s in range(n_noise)
    ]
    say(f"    operating point: {n_speed} runs at each of {len(SPEEDS)} speeds")
    speeds = {}
    for v in SPEEDS:
        runs = [
            _offline_fit(config, dataclasses.replace(base, seed=100 + s, min_motor_velocity=v))
            for s in range(n_speed)
        ]
        ex = design_excitation(dataclasses.replace(base, min_motor_velocity=v), config.common.dt)
        speeds[f"{abs(ex.timeline.motor_velocity):.2f}"] = _statistics(runs)
    return {
        "realizations": _statistics(realizations),
        "sensor_noise": _statistics(noise),
        "torque_noise": {"std": TORQUE_NOISE, **_statistics(torque)},
        "operating_point": speeds,
    }


def run(
    quick: bool,
    workdir: Path | None = None,
    say: Callable[[str], None] = print,
    config_path: Path = CONFIG,
) -> dict[str, Any]:
    """The three sections (see the module's docstring); the results as JSON types."""
    config = HilcConfig.load(config_path)
    iterations = 2 if quick else config.experiment.iterations
    with work_dir(workdir, "identify") as work:
        say("  identification through the graph")
        ident = _identification(config, work / "identification", say)
        identified = ModelParams(**{k: tuple(v) for k, v in ident["model"].items()})
        say(f"  ILC through the graph, {iterations} iterations per setting")
        ilc = _ilc(config, identified, iterations, work / "ilc", say)
        say("  offline statistics")
        offline = _offline(config, quick, say)
    return {
        "shortened": quick,
        "config": str(config_path),
        "identification": ident,
        "ilc": ilc,
        **offline,
    }


def _print(results: dict[str, Any]) -> None:
    ident = results["identification"]
    print(f"identification: {ident['trial_s']:.0f} s trial, {ident['wall_s']:.1f} s wall")
    for r in ident["parameters"]:
        lo, hi = r["ci95"]
        print(
            f"  {r['parameter']:3s} {r['value']:.6g} (true {r['true']:.6g}): "
            f"{100 * r['error']:+.3f} %, 95 % CI [{lo:.6g}, {hi:.6g}] "
            f"{'inside' if r['inside'] else 'OUTSIDE'}, goal "
            f"{'met' if r['within_goal'] else 'MISSED'} (+-{100 * r['goal']:.0f} %)"
        )
    for setting, row in results["ilc"]["settings"].items():
        print(
            f"ILC {setting}: final RMS accurate {row['accurate']['final_load_rms']:.3e}, "
            f"identified {row['identified']['final_load_rms']:.3e} rad: ratio "
            f"{row['ratio_final']:.3f} ({'met' if row['within_goal'] else 'MISSED'}), "
            f"means of the last {LAST} {row['ratio_mean_last']:.3f}"
        )
    for section in ("realizations", "sensor_noise", "torque_noise"):
        stats = results[section]
        print(f"{section} ({stats['runs']} runs):")
        for p in FITTED:
            s = stats[p]
            print(
                f"  {p:3s} bias {100 * s['bias']:+.3f} %, sd {100 * s['sd']:.3f} %, mean s.e. "
                f"{100 * s['mean_se']:.3f} %, rms z {s['rms_z']:.2f}, coverage {s['coverage']:.3f}"
            )
    for speed, stats in results["operating_point"].items():
        s = stats["dm"]
        print(f"ramp {speed} rad/s: dm bias {100 * s['bias']:+.2f} % (sd {100 * s['sd']:.2f} %)")


def main(argv: Sequence[str] | None = None) -> int:
    """CLI."""
    args = bench_parser(__doc__, Path("bench/identify.json")).parse_args(argv)
    results = run_alone(run, args.quick, args.out, args.keep_dir)
    _print(results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
