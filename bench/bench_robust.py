"""Issue 13's goals, offline around joint_sim's simulator (no ROS): robust learning under
model error.

``.venv/bin/python bench/bench_robust.py [--sweep] [--out bench/robust_results.json]``

1. The configured model error's direction (``experiment.model_error``), 30 iterations:
   every setting with the configured learner, and RefILC(L)+TrqILC(L) under each gain rule
   of :data:`hilc_experiment.experiment.GAIN_RULE_VARIANTS`, side by side.
2. The accurate case, 10 iterations, every setting.
3. With ``--sweep``: RefILC(L)+TrqILC(L) in all 64 sign directions, 30 iterations, one
   process (``--workers``).
4. The cost of the robust design (``convergence.robust_q`` over the declared set), median
   of repeats, beside one learner update.

Every figure is an RMS load error through the load encoder (worst joint), also given in
quantization floors (one count / sqrt 12). The goals (value, limit, met) are printed and
written with the figures.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

from hilc_core.convergence import robust_q
from hilc_core.models import perturbed
from hilc_experiment.config import HilcConfig, default_config_path
from hilc_experiment.experiment import (
    ROBUSTNESS_ITERATIONS,
    SWEEP_SETTLED_FROM,
    offline_run,
    run_robustness,
    run_sweep,
)
from hilc_experiment.report import PAPER
from hilc_ros.protocol.network import configure_ros_network

LL = "refilc_l+trqilc_l"


def _rms(run: dict[str, Any]) -> list[float]:
    return [max(m["load_rms"]) for m in run["iterations"]]


def run(config_path: Path, sweep: bool, workers: int) -> dict[str, Any]:
    """Measure; returns the record written as JSON."""
    config = HilcConfig.load(config_path)
    sim, exp = config.sim, config.experiment
    floor = 2 * 3.141592653589793 / sim.encoders.load_counts_per_rev[0] / 12**0.5
    out: dict[str, Any] = {"floor_rms": floor, "goals": []}

    def goal(name: str, value: float, limit: float) -> None:
        out["goals"].append({"goal": name, "value": value, "limit": limit, "met": value <= limit})

    t = time.monotonic()
    rob = run_robustness(config, exp.settings, print)
    out["robustness"] = rob
    out["robustness_wall_s"] = time.monotonic() - t
    ll = _rms(rob["settings"][LL])
    goal("15 % direction, RefILC(L)+TrqILC(L) at iteration 10 [floors]", ll[10] / floor, 1.5)
    goal(
        f"15 % direction, RefILC(L)+TrqILC(L), worst of iterations 5-{ROBUSTNESS_ITERATIONS} "
        "[floors]",
        max(ll[SWEEP_SETTLED_FROM:]) / floor,
        2.0,
    )
    run_ll = rob["settings"][LL]["iterations"]
    goal(
        "15 % direction, RefILC(L)+TrqILC(L): max RMS of e_p after trial 0 / initial load RMS",
        max(max(m["ep_rms"]) for m in run_ll[1:]) / max(run_ll[0]["load_rms"]),
        1.0,
    )

    out["accurate"] = {}
    for setting in exp.settings:
        print(f"accurate case, {setting}: 11 trials offline")
        r = offline_run(config, setting, sim.plant, 10)
        out["accurate"][setting] = r
        limit = max(PAPER["accurate"][setting][1], 1.1 * floor)
        goal(f"accurate, {setting} at iteration 10 [floors]", _rms(r)[10] / floor, limit / floor)

    if sweep:
        t = time.monotonic()
        res = run_sweep(config_path, [LL], ROBUSTNESS_ITERATIONS, print, workers)[LL]
        out["sweep"] = res
        out["sweep_wall_s"] = time.monotonic() - t
        worst = max(r["worst_load_rms_settled"] for r in res)
        n_ok = sum(r["worst_load_rms_settled"] <= 2 * floor for r in res)
        goal(
            "64 directions: worst RMS of iterations 5-30, worst direction [floors]",
            worst / floor,
            2.0,
        )
        out["sweep_directions_within_2x"] = n_ok

    error = exp.model_error
    nominal = perturbed(sim.plant, error.magnitude, error.direction())
    ilc = config.learner.ilc
    times = []
    for _ in range(3):
        robust_q.cache_clear()
        t = time.monotonic()
        robust_q(config.common, ilc, ilc.uncertainty, nominal_model=nominal)
        times.append(time.monotonic() - t)
    out["robust_q_s_median"] = statistics.median(times)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=None)
    parser.add_argument("--sweep", action="store_true", help="add the 64-direction sweep")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("bench/robust_results.json"))
    args = parser.parse_args()
    configure_ros_network()
    res = run(args.config or default_config_path(), args.sweep, args.workers)
    args.out.write_text(json.dumps(res, indent=1) + "\n")
    for g in res["goals"]:
        print(
            f"{'met' if g['met'] else 'NOT MET'}: {g['goal']}: {g['value']:.3g} "
            f"(limit {g['limit']:.3g})"
        )


if __name__ == "__main__":
    main()
