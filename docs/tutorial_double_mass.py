"""Tutorial: a new plant through hilc_core's public API, to a converged feedforward offline.

The double-mass servo of IterativeLearningControl2.jl's documentation: motor and load
inertias Jm = Jl = 1 kg m^2 in the nominal model (the true load is Jl = 1.5), stiffness
k = 100 N m/rad, motor, transmission and load dampings 1 N m s/rad, no gear (N = 1),
sampled at 20 ms, under the PID (10 + 10/s)(s + 1) with a 1/(0.02 s + 1) filter on the
motor angle, tracking the load. docs/TUTORIAL.md walks through it.

Run: ``python docs/tutorial_double_mass.py OUT_DIR`` writes the plots and
``summary.json`` to OUT_DIR. The lines between the ``user code`` markers are all a user
writes; the rest of the file checks and plots what they computed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt


def main(argv: list[str] | None = None) -> int:
    """Run the tutorial; write plots and ``summary.json`` to the directory given."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="directory for the plots and summary.json")
    parser.add_argument("--iterations", type=int, default=10, help="learning iterations")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    iterations = args.iterations

    # --- user code begins
    import control as ct
    import numpy as np

    import hilc_core as hc

    dt = 0.02  # s
    one = (1.0,)
    nominal = hc.ModelParams(gear_ratio=one, jm=one, jl=one, kj=(100.0,), dj=one, dm=one, dl=one)
    true = hc.ModelParams(gear_ratio=one, jm=one, jl=(1.5,), kj=(100.0,), dj=one, dm=one, dl=one)
    s = ct.tf("s")
    pid = (10 + 10 / s) * (s + 1) / (0.02 * s + 1)  # C(s) on the motor angle error
    controller = hc.LTIController(pid, dt, method="tustin")  # any LTI, discretized at dt
    t = np.arange(0.0, 8.0, dt)
    x1, x2 = (np.clip((t - t0) / 2.0, 0.0, 1.0) for t0 in (1.0, 4.5))
    reference = x1**4 * (35 - 84 * x1 + 70 * x1**2 - 20 * x1**3)  # 1 rad, rest to rest
    reference -= x2**4 * (35 - 84 * x2 + 70 * x2**2 - 20 * x2**3)  # and back
    common = hc.CommonParams(dt=dt, model=nominal)
    den = [1.0, 4.0, 203.0, 200.0, 0.0]  # the same model as transfer functions (eqs. 34-35)
    pmu, plu = ct.tf([1.0, 2.0, 100.0], den), ct.tf([1.0, 100.0], den)  # or identified ones
    models = [hc.JointModels.from_lti(pmu, plu, dt)]  # P̂mu, P̂lu as LTI objects, ZOH at dt
    results = {}
    for key in ("refilc_l", "refilc_l+trqilc_m", "refilc_l+trqilc_l"):
        ilc = hc.ILCParams(setting=key, q_cutoff_hz=5.0, start_ramp=0.5)
        learner = hc.make_learner(common, ilc, reference=reference)  # models from parameters
        plant = hc.LinearPlant(true, dt)  # the true plant; any hc.Plant
        results[key] = hc.run_setting(plant, learner, controller, iterations, keep_records=True)
    tf_learner = hc.make_learner(common, ilc, models=models, reference=reference)
    tf_result = hc.run_setting(hc.LinearPlant(true, dt), tf_learner, controller, iterations)
    q = hc.design_q(5.0, 4, dt).frequency_response(f := np.linspace(0.01, 24.9, 2000))
    loops = [hc.lti_loop(hc.joint_models(p, dt), controller) for p in (true, nominal)]
    beta = hc.beta_curves(loops[0].response(f), loops[1].response(f), q, q, "L")  # eqs. 20, 27
    # --- user code ends

    summary: dict[str, Any] = {
        "settings": {
            key: {
                "true_load_rms": [m.true_load_rms[0] for m in r.metrics if m.true_load_rms],
                "gamma_u": [m.gamma_u[0] for m in r.metrics],
                "counts": [dict(m.counts) for m in r.metrics],
            }
            for key, r in results.items()
        },
        "transfer_functions": {
            "setting": tf_learner.setting.key,
            "true_load_rms": [m.true_load_rms[0] for m in tf_result.metrics if m.true_load_rms],
        },
        "beta_r_sup": float(np.max(beta.beta_r)),
        "beta_u_sup": float(np.max(beta.beta_u)),
        "closed_loop_stable": bool(loops[0].stable and loops[1].stable),
        "n_samples": learner.n_samples,
        "dt": dt,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    _plot(args.out, t, reference, results, f, beta)
    for key, entry in summary["settings"].items():
        rms = entry["true_load_rms"]
        print(f"{key:20s} true load RMS {rms[0]:.3g} -> {rms[-1]:.3g} rad after {iterations}")
    print(f"sup |beta_r| {summary['beta_r_sup']:.3f}, sup |beta_u| {summary['beta_u_sup']:.3f}")
    return 0


def _plot(out: Path, t: Any, reference: Any, results: dict[str, Any], f: Any, beta: Any) -> None:
    """The load error of the first and last trials, RMS per iteration, Theorem 1's betas."""
    import numpy as np

    fig, axes = plt.subplots(3, 1, figsize=(7.0, 9.0))
    for key, result in results.items():
        first, last = result.records[0], result.records[-1]
        for record, style in ((first, ":"), (last, "-")):
            error = np.abs(reference - record.true_load[0])
            axes[0].semilogy(t, error, style, label=f"{key}, trial {record.data.trial_id}")
        rms = [m.true_load_rms[0] for m in result.metrics]
        axes[1].semilogy(range(len(rms)), rms, "o-", label=key)
    axes[0].set(xlabel="t [s]", ylabel="|load error| [rad]", title="double-mass servo")
    axes[0].set_ylim(1e-9, 1.0)
    axes[0].legend(fontsize=6)
    axes[1].set(xlabel="trial", ylabel="true load RMS error [rad]")
    axes[1].legend(fontsize=7)
    axes[2].semilogx(f, 20 * _log10(beta.beta_r), label="|beta_r| (eq. 20), L")
    axes[2].semilogx(f, 20 * _log10(beta.beta_u), label="|beta_u| (eq. 27), L")
    axes[2].axhline(0.0, color="k", lw=0.5)
    axes[2].set_ylim(-80.0, 10.0)
    axes[2].set(xlabel="f [Hz]", ylabel="dB", title="Theorem 1: Jl = 1.5 true, 1 nominal")
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "double_mass.png", dpi=100)
    plt.close(fig)


def _log10(x: Any) -> Any:
    import numpy as np

    return np.log10(np.maximum(x, 1e-300))  # |beta| reaches 0 at Nyquist (Q's zero)


if __name__ == "__main__":
    sys.exit(main())
