"""Benchmark: one between-trial learner update (both stages) against a lifted-matrix ILC.

hilc's update (:func:`hilc_core.ilc.update`, RefILC(L)+TrqILC(L), 4,300 samples) is
timed for 1 and 6 joints, alternately, with their ratio (issue 15: at most 2). The
baseline is what a user would otherwise write from a textbook: lifted (N x N) matrices
of the nominal models' impulse responses and a norm-optimal learning gain
``L = (G^T G + rho I)^-1 G^T`` (the plain inverse of the lifted P̂lu is numerically
singular: its ZOH zero at -4.3 makes G^-1 grow like 4.3^N), applied to the same trial
for both stages, with the same zero-phase Q. The baseline's matrix factorization is done
once outside the timed update (its cost is reported separately), which favours the
baseline.

Run: ``.venv/bin/python bench/bench_learner.py [--repeats 20] [--out bench/learner.json]``.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
from hilc_core.config import from_params
from hilc_core.ilc import ILCParams, TrialData, initial_state, make_learner, update
from hilc_core.inversion import RationalFilter
from hilc_core.models import joint_models
from hilc_core.params import CommonParams
from hilc_ros.protocol.network import configure_ros_network
from scipy import linalg


def _common(n_joints: int) -> CommonParams:
    base = CommonParams()
    rep = {
        "joint_names": [f"joint{i + 1}" for i in range(n_joints)],
        "model": {
            k: list(getattr(base.model, k)) * n_joints
            for k in ("gear_ratio", "jm", "jl", "kj", "dj", "dm", "dl")
        },
        "feedback": {
            k: list(getattr(base.feedback, k)) * n_joints
            for k in ("kp", "kv", "ki", "torque_limit")
        },
    }
    return from_params(CommonParams, rep)


def _trial(common: CommonParams, seed: int) -> TrialData:
    """A plausible trial: the desired motion plus a smooth error and quantization."""
    rng = np.random.default_rng(seed)
    learner = make_learner(common, ILCParams(setting="none"))
    n = common.n_samples
    count = 2 * np.pi / 144000
    load = learner.q_ld[:, :n] + 1e-4 * np.sin(np.linspace(0, 20, n))
    load = np.round(load / count) * count
    motor = (
        learner.q_md[:, :n] + 1e-3 * rng.standard_normal((common.n_joints, n)).cumsum(axis=1) / n
    )
    torque = 0.1 * rng.standard_normal((common.n_joints, n))
    return TrialData(0, motor, load, torque)


def _median_ms(fn: Any, repeats: int) -> tuple[float, list[float]]:
    fn()  # warm-up (imports, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times), times


class LiftedILC:
    """Textbook lifted-matrix two-stage update for one joint (the baseline)."""

    def __init__(self, common: CommonParams, rho: float = 1e-12) -> None:
        n = common.n_samples
        models = joint_models(common.model, common.dt, 0)
        impulse = np.zeros(n)
        impulse[0] = 1.0
        g_lu = RationalFilter.of_model(models.plu).apply(impulse, before="zero")
        g_mu = RationalFilter.of_model(models.pmu).apply(impulse, before="zero")
        t0 = time.perf_counter()
        self.g_lu = linalg.toeplitz(g_lu, np.zeros(n))
        self.g_mu = linalg.toeplitz(g_mu, np.zeros(n))
        gram = self.g_lu.T @ self.g_lu
        scale = float(np.trace(gram)) / n
        self.factor = linalg.cho_factor(gram + rho * scale * np.eye(n))
        self.setup_ms = 1e3 * (time.perf_counter() - t0)
        self.q = make_learner(common, ILCParams(setting="none")).qr

    def inverse_lu(self, y: np.ndarray) -> np.ndarray:
        """(G^T G + rho I)^-1 G^T y: the lifted, regularized P̂lu^-1."""
        return np.asarray(linalg.cho_solve(self.factor, self.g_lu.T @ y))

    def update(
        self, e: np.ndarray, mu: np.ndarray, q_l: np.ndarray, r: np.ndarray, tau: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. 32-33 with lifted matrices: L_r = P̂lu^-1 P̂mu, L_u = P̂lu^-1."""
        r_next = self.q.apply(r + 0.5 * self.inverse_lu(self.g_mu @ e))
        tau_next = self.q.apply(tau + (mu - self.inverse_lu(q_l)))
        return r_next, tau_next


def run(repeats: int) -> dict[str, Any]:
    """Time hilc's update for 1 and 6 joints and the lifted baseline for 1 joint.

    The 1- and 6-joint updates are timed alternately (1, 6, 1, 6, ...), so that the
    machine's drift (other jobs, clock changes) falls on both alike and their ratio is
    of the same moments.
    """
    results: dict[str, Any] = {}
    calls = {}
    for n_joints in (1, 6):
        common = _common(n_joints)
        learner = make_learner(common, ILCParams(setting="refilc_l+trqilc_l"))
        calls[n_joints] = functools.partial(
            update, _trial(common, seed=n_joints), initial_state(learner), learner
        )
        calls[n_joints]()  # warm-up (imports, caches)
    paired: dict[int, list[float]] = {1: [], 6: []}
    for _ in range(repeats):
        for n_joints, fn in calls.items():
            t0 = time.perf_counter()
            fn()
            paired[n_joints].append(1e3 * (time.perf_counter() - t0))
    for n_joints, values in paired.items():
        results[f"hilc_update_{n_joints}_joint_ms"] = {
            "median": statistics.median(values),
            "min": min(values),
            "max": max(values),
        }
    ratios = [six / one for one, six in zip(paired[1], paired[6], strict=True)]
    results["ratio_6_over_1_joint"] = {
        "of_medians": statistics.median(paired[6]) / statistics.median(paired[1]),
        "median_of_pairs": statistics.median(ratios),
    }
    common = _common(1)
    lifted = LiftedILC(common)
    trial = _trial(common, seed=1)
    learner = make_learner(common, ILCParams(setting="none"))
    n = common.n_samples
    e = learner.q_ld[0, :n] - trial.load[0]
    zeros = np.zeros(n)
    median, times = _median_ms(
        lambda: lifted.update(e, trial.torque[0], trial.load[0], zeros, zeros), max(3, repeats // 4)
    )
    results["lifted_update_1_joint_ms"] = {"median": median, "min": min(times), "max": max(times)}
    results["lifted_setup_1_joint_ms"] = lifted.setup_ms
    results["lifted_6_joint_estimate_ms"] = 6 * median
    results["ratio_lifted_over_hilc_1_joint"] = median / results["hilc_update_1_joint_ms"]["median"]
    results["goals"] = {
        "hilc_update_1_joint_ms_max": 20.0,
        "hilc_update_6_joint_ms_max": 100.0,
        "ratio_6_over_1_joint_max": 2.0,
        "met": results["hilc_update_1_joint_ms"]["median"] <= 20.0
        and results["hilc_update_6_joint_ms"]["median"] <= 100.0,
        "ratio_met": results["ratio_6_over_1_joint"]["of_medians"] <= 2.0,
    }
    return results


def main() -> int:
    """CLI."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("bench/learner.json"))
    args = parser.parse_args()
    configure_ros_network()
    results = run(args.repeats)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    h1 = results["hilc_update_1_joint_ms"]["median"]
    h6 = results["hilc_update_6_joint_ms"]["median"]
    lb = results["lifted_update_1_joint_ms"]["median"]
    print(f"{'learner update (both stages, 4300 samples)':48s} {'median ms':>10s}")
    print(f"{'hilc, 1 joint (goal <= 20 ms)':48s} {h1:10.2f}")
    print(f"{'hilc, 6 joints (goal <= 100 ms)':48s} {h6:10.2f}")
    ratio = results["ratio_6_over_1_joint"]["of_medians"]
    print(f"{'hilc, 6 joints / 1 joint, same run (goal <= 2)':48s} {ratio:10.2f}")
    print(f"{'lifted N x N baseline, 1 joint':48s} {lb:10.2f}  ({lb / h1:.1f}x hilc)")
    print(f"{'lifted baseline setup (once)':48s} {results['lifted_setup_1_joint_ms']:10.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
