"""The experiment's report: plots a control engineer expects, results.json, and a README.

Pure presentation: everything here takes arrays and numbers the experiment measured and
writes files. Nothing is computed that the experiment did not measure, except the
quantization floor, which is one load-encoder count (uniform rounding error: RMS
``count / sqrt(12)``, max ``count / 2``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import matplotlib

matplotlib.use("Agg")  # no display: the report is files
import matplotlib.pyplot as plt
import numpy as np
from hilc_core.convergence import BetaCurves, UncertaintyResult
from hilc_core.ilc import Variant
from hilc_core.types import FloatArray
from matplotlib.figure import Figure

#: The paper's results after 10 iterations, measured from its figures (SCENARIO.md) [rad]:
#: case -> setting -> (max, RMS). These are the paper's numbers, shown beside ours.
PAPER = {
    "accurate": {
        "none": (9.1e-4, 3.4e-4),
        "refilc_l": (7.4e-5, 2.7e-5),
        "refilc_l+trqilc_m": (1.08e-4, 5.6e-5),
        "refilc_l+trqilc_l": (4.4e-5, 1.2e-5),
    },
    "model_error": {
        "none": (1.07e-3, 2.5e-4),
        "refilc_l": (1.65e-4, 5.7e-5),
        "refilc_l+trqilc_m": (4.7e-4, 1.23e-4),
        "refilc_l+trqilc_l": (1.23e-4, 3.8e-5),
    },
}

NAMES = {
    "none": "Initial run",
    "refilc_l": "RefILC(L)",
    "refilc_l+trqilc_m": "RefILC(L)+TrqILC(M)",
    "refilc_l+trqilc_l": "RefILC(L)+TrqILC(L)",
    "trqilc_m": "TrqILC(M)",
    "trqilc_l": "TrqILC(L)",
}
CASE_TITLES = {
    "accurate": "accurate nominal model",
    "model_error": "15 % model error",
    "identified": "identified nominal model",
}


@dataclass(frozen=True)
class Floor:
    """The load-encoder quantization floor [rad]."""

    count: float

    @property
    def rms(self) -> float:
        """RMS of a uniform rounding error of one count."""
        return self.count / math.sqrt(12.0)

    @property
    def max(self) -> float:
        """Largest rounding error: half a count."""
        return self.count / 2.0


@dataclass(frozen=True)
class SettingSeries:
    """Time series of one setting's run kept for the plots (joint 0).

    Attributes
    ----------
    t
        Time [s].
    load_error_first, load_error_last
        Load error through the encoder in trial 0 and in the last trial [rad].
    e_p
        Model-following error per trial, drift-free (``Ŝp e_p``, eqs. 21, 15) [rad],
        ``(n_trials, n_samples)``,
        or None without torque ILC.
    """

    t: FloatArray
    load_error_first: FloatArray
    load_error_last: FloatArray
    e_p: FloatArray | None


def worst(per_joint: Sequence[float]) -> float:
    """The worst joint's value of a per-joint figure (the report's tables and plots)."""
    return max(per_joint)


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_trajectory(t: FloatArray, q: FloatArray, v: FloatArray, a: FloatArray, path: Path) -> Path:
    """Fig. 4: the desired load trajectory, with its velocity and acceleration."""
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for ax, y, label in zip(
        axes,
        (q, v, a),
        ("position [rad]", "velocity [rad/s]", "acceleration [rad/s²]"),
        strict=True,
    ):
        ax.plot(t, y, lw=1.2)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_title("Desired load trajectory (Fig. 4)")
    axes[-1].set_xlabel("time [s]")
    return _save(fig, path)


def plot_load_errors(
    series: Mapping[str, SettingSeries], case: str, iterations: int, floor: Floor, path: Path
) -> Path:
    """Figs. 7 and 8(b): load error after ``iterations`` iterations, and the initial run."""
    fig, ax = plt.subplots(figsize=(8, 4.2))
    first = next(iter(series.values()))
    ax.plot(first.t, first.load_error_first, lw=0.8, color="0.6", label=NAMES["none"])
    for key, s in series.items():
        ax.plot(s.t, s.load_error_last, lw=0.9, label=f"{NAMES.get(key, key)} (iter. {iterations})")
    for sign in (-1, 1):
        ax.axhline(sign * floor.count, color="k", lw=0.6, ls=":")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("load position error [rad]")
    ax.set_title(f"Load-side error, {CASE_TITLES.get(case, case)} (dotted: ±1 encoder count)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_model_following(series: Mapping[str, SettingSeries], case: str, path: Path) -> Path:
    """Fig. 8(a): the model-following error e_p per iteration, for the torque-ILC settings."""
    with_ep = {k: s for k, s in series.items() if s.e_p is not None}
    fig, axes = plt.subplots(1, max(1, len(with_ep)), figsize=(11, 4), squeeze=False)
    for ax, (key, s) in zip(axes[0], with_ep.items(), strict=False):
        assert s.e_p is not None
        colors = plt.cm.viridis(np.linspace(0, 1, len(s.e_p)))
        for k, (ep, c) in enumerate(zip(s.e_p, colors, strict=True)):
            ax.plot(
                s.t,
                np.abs(ep) + 1e-16,
                color=c,
                lw=0.7,
                label=f"iter. {k}" if k in (0, len(s.e_p) - 1) else None,
            )
        ax.plot(
            s.t,
            np.abs(s.load_error_first) + 1e-16,
            color="0.6",
            lw=0.5,
            label="load error, initial run",
        )
        ax.set_yscale("log")
        ax.set_ylim(bottom=1e-8)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("|e_p| [rad]")
        ax.set_title(f"{NAMES.get(key, key)}")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(
        "Model-following error as the loop sees it, Ŝp (P̂u μ - q) (eqs. 21, 15), "
        f"{CASE_TITLES.get(case, case)}"
    )
    return _save(fig, path)


#: The per-trial counts of a real-time trial that the report shows (TrialQuality's names).
REALTIME_COUNTS = ("commands_late", "commands_missing", "samples_lost", "torque_repaired")


def plot_metrics(results: Mapping[str, Any], floor: Floor, path: Path) -> Path:
    """RMS and max load error per iteration, every setting and case (log scale); in real
    time a third row: the commands the plant did not apply and the samples lost, per trial."""
    cases = list(results["cases"])
    realtime = results.get("mode") == "realtime"
    rows = 3 if realtime else 2
    fig, axes = plt.subplots(
        rows, len(cases), figsize=(5.5 * len(cases), 3.5 * rows), squeeze=False, sharey="row"
    )
    for col, case in enumerate(cases):
        for key, run in settings(results["cases"][case]):
            its = [m["trial_id"] for m in run["iterations"]]
            for row, field in enumerate(("load_rms", "load_max")):
                axes[row][col].semilogy(
                    its,
                    [worst(m[field]) for m in run["iterations"]],
                    "o-",
                    ms=3,
                    label=NAMES.get(key, key),
                )
            if realtime:
                counts = [m.get("counts", {}) for m in run["iterations"]]
                bad = [c.get("commands_late", 0) + c.get("commands_missing", 0) for c in counts]
                lost = [c.get("samples_lost", 0) for c in counts]
                line = axes[2][col].plot(its, bad, "o-", ms=3, label=f"{NAMES.get(key, key)}")
                axes[2][col].plot(its, lost, "x:", ms=4, color=line[0].get_color())
        for row, (field, ref) in enumerate((("RMS", floor.rms), ("max", floor.max))):
            ax = axes[row][col]
            ax.axhline(ref, color="k", ls=":", lw=0.8, label=f"quantization floor ({field})")
            ax.set_title(f"{field} load error, {CASE_TITLES.get(case, case)}")
            ax.set_xlabel("iteration")
            ax.set_ylabel(f"{field} [rad] (load encoder)")
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=7)
        if realtime:
            ax = axes[2][col]
            ax.set_title("real time: commands late or missing (o), samples lost (x)", fontsize=10)
            ax.set_xlabel("iteration")
            ax.set_ylabel("samples per trial")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    return _save(fig, path)


def realtime_table(results: Mapping[str, Any]) -> str:
    """Markdown table: per case and setting, the real-time counts summed over the trials
    and those of the worst trial."""
    lines = [
        "| case | setting | trials | samples per trial | "
        + " | ".join(f"{k.replace('_', ' ')} (total / worst trial)" for k in REALTIME_COUNTS)
        + " |",
        "|---|---|---|---|" + "---|" * len(REALTIME_COUNTS),
    ]
    n = results.get("n_samples", 0)
    for case, case_data in results["cases"].items():
        for key, run in settings(case_data):
            counts = [m.get("counts", {}) for m in run["iterations"]]
            cells = []
            for name in REALTIME_COUNTS:
                values = [int(c.get(name, 0)) for c in counts]
                cells.append(f"{sum(values)} / {max(values, default=0)}")
            lines.append(
                f"| {CASE_TITLES.get(case, case)} | {NAMES.get(key, key)} | {len(counts)} | {n} | "
                + " | ".join(cells)
                + " |"
            )
    return "\n".join(lines)


def plot_sweep(sweep: Mapping[str, Sequence[Mapping[str, Any]]], floor: Floor, path: Path) -> Path:
    """Distribution over the sweep's directions, per setting: the final RMS and the worst
    RMS from the settled iteration on (results.json's ``sweep``)."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), sharey=True)
    keys = list(sweep)
    for ax, field, title in (
        (axes[0], "final_load_rms", "final RMS"),
        (axes[1], "worst_load_rms_settled", "worst RMS from iteration 5 on"),
    ):
        ax.boxplot([np.asarray([r[field] for r in sweep[k]]) for k in keys], showfliers=True)
        ax.set_xticks(range(1, len(keys) + 1), [NAMES.get(k, k) for k in keys], fontsize=8)
        ax.set_yscale("log")
        for factor, ls in ((1.0, ":"), (2.0, "--")):
            ax.axhline(
                factor * floor.rms, color="k", ls=ls, lw=0.8, label=f"{factor:g} x floor (RMS)"
            )
        ax.set_ylabel("RMS load error [rad]")
        ax.set_title(f"{title}, every sign combination of the model error", fontsize=10)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both")
    return _save(fig, path)


def plot_robustness(robustness: Mapping[str, Any], floor: Floor, path: Path) -> Path:
    """The robustness view: RMS load error per iteration over the long horizon, each
    setting (left) and RefILC(L)+TrqILC(L) under each gain rule (right); the divergence
    monitor's actions marked (x)."""
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), sharey=True)
    for ax, group, title in (
        (axes[0], robustness["settings"], "settings (configured learner)"),
        (axes[1], robustness["gain_rules"], "RefILC(L)+TrqILC(L), gain rules"),
    ):
        for label, run in group.items():
            rms = [worst(m["load_rms"]) for m in run["iterations"]]
            line = ax.semilogy(range(len(rms)), rms, "o-", ms=3, label=NAMES.get(label, label))
            for event in run.get("monitor_events", []):
                k = int(event["trial_id"])
                ax.plot(k, rms[k], "x", ms=10, mew=2, color=line[0].get_color())
        for factor, ls in ((1.0, ":"), (1.5, "-."), (2.0, "--")):
            ax.axhline(factor * floor.rms, color="k", ls=ls, lw=0.8, label=f"{factor:g} x floor")
        ax.set_xlabel("iteration")
        ax.set_ylabel("RMS load error [rad] (load encoder)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(
        f"Robustness view: {robustness['iterations']} iterations offline in the model "
        "error's direction (x: divergence monitor acted)"
    )
    return _save(fig, path)


def robustness_lines(robustness: Mapping[str, Any], floor: Floor) -> list[str]:
    """Markdown table of the robustness view: per run, RMS at iteration 10, worst from
    iteration 5 on, final, in floors, and what the monitor did."""
    lines = [
        "| run | RMS at iteration 10 | worst RMS, iterations 5+ | final RMS | monitor |",
        "|---|---|---|---|---|",
    ]
    for group in ("settings", "gain_rules"):
        for label, run in robustness[group].items():
            rms = [worst(m["load_rms"]) for m in run["iterations"]]
            name = NAMES.get(label, label) if group == "settings" else f"gain rule: {label}"
            events = "; ".join(
                f"{e['action']} at {e['trial_id']} (to trial {e['best_trial']})"
                for e in run.get("monitor_events", [])
            )

            def cell(x: float) -> str:
                return f"{x:.2e} ({x / floor.rms:.2f} x)"

            it10 = cell(rms[10]) if len(rms) > 10 else "-"
            settled = cell(max(rms[5:])) if len(rms) > 5 else "-"
            lines.append(f"| {name} | {it10} | {settled} | {cell(rms[-1])} | {events or '-'} |")
    return lines


def without_nan(data: Any, where: str = "") -> tuple[Any, dict[str, str]]:
    """``data`` with every NaN or infinite number replaced by None, and where each was.

    JSON has no NaN; a number that came out NaN (a signal the bag lacked) is reported as
    null with a reason rather than ending the report.
    """
    found: dict[str, str] = {}

    def clean(x: Any, at: str) -> Any:
        if isinstance(x, float) and not math.isfinite(x):
            found[at] = f"not a finite number ({x}): a signal the trial lacked"
            return None
        if isinstance(x, Mapping):
            return {k: clean(v, f"{at}.{k}" if at else str(k)) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v, f"{at}[{i}]") for i, v in enumerate(x)]
        return x

    return clean(data, where), found


def write_json(data: Mapping[str, Any], path: Path) -> Path:
    """Write ``data`` as indented JSON, atomically; NaN becomes null with a reason under
    ``nulls`` (which ``data``'s own ``nulls``, if any, joins).

    Raises
    ------
    OSError
        If it cannot be written (no temporary file is left).
    """
    clean, found = without_nan(data)
    if found:
        clean["nulls"] = {**(clean.get("nulls") or {}), **found}
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(json.dumps(clean, indent=2, allow_nan=False) + "\n")
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    return path


def settings(case_data: Mapping[str, Any]) -> list[tuple[str, Mapping[str, Any]]]:
    """The settings of a case that produced results (a failed one is null)."""
    return [(k, v) for k, v in case_data.get("settings", {}).items() if v is not None]


def _fmt(x: float) -> str:
    """A table's figure; NaN (a value the paper does not give) as "-"."""
    return "-" if math.isnan(x) else f"{x:.2e}"


def results_table(results: Mapping[str, Any], floor: Floor) -> str:
    """Markdown table: the paper's max/RMS beside this run's, after the last iteration."""
    lines = [
        "| case | setting | paper max | paper RMS | this run max | this run RMS | goal met |",
        "|---|---|---|---|---|---|---|",
    ]
    for case, case_data in results["cases"].items():
        initial = case_data.get("initial")
        rows: list[tuple[str, float | None, float | None]] = []
        if initial is not None:
            rows.append(("none", worst(initial["load_max"]), worst(initial["load_rms"])))
        for key, run in case_data["settings"].items():
            if run is None:
                rows.append((key, None, None))
                continue
            last = run["iterations"][-1]
            rows.append((key, worst(last["load_max"]), worst(last["load_rms"])))
        accurate = results["cases"].get("accurate", {}).get("settings", {})
        for key, mx, rms in rows:
            if mx is None or rms is None:
                lines.append(
                    f"| {CASE_TITLES.get(case, case)} | {NAMES.get(key, key)} | - | - | "
                    "failed (see below) | failed | - |"
                )
                continue
            p_max, p_rms = PAPER.get(case, {}).get(key, (math.nan, math.nan))
            reference = accurate.get(key) or None
            accurate_rms = worst(reference["iterations"][-1]["load_rms"]) if reference else None
            goal = goal_met(case, key, mx, rms, floor, accurate_rms)
            lines.append(
                f"| {CASE_TITLES.get(case, case)} | {NAMES.get(key, key)} | {_fmt(p_max)} | "
                f"{_fmt(p_rms)} | {_fmt(mx)} | {_fmt(rms)} | {goal} |"
            )
    return "\n".join(lines)


def goal_met(
    case: str,
    key: str,
    load_max: float,
    load_rms: float,
    floor: Floor,
    accurate_rms: float | None = None,
) -> str:
    """The issue's goal for a row, as 'yes'/'no'/'-' (no goal for this row).

    Accurate model: every learning setting's max and RMS at or below the larger of the
    paper's value and 1.1 x the quantization floor. Model error: RefILC(L)+TrqILC(L)'s RMS
    within 1.5 x the floor. Identified model: each setting's RMS within 1.1 x the accurate
    case's (``accurate_rms``).
    """
    if key == "none":
        return "-"
    if case == "identified":
        return "-" if accurate_rms is None else ("yes" if load_rms <= 1.1 * accurate_rms else "no")
    if case == "accurate":
        p_max, p_rms = PAPER["accurate"].get(key, (0.0, 0.0))
        ok = load_max <= max(p_max, 1.1 * floor.max) and load_rms <= max(p_rms, 1.1 * floor.rms)
        return "yes" if ok else "no"
    if case == "model_error" and key == "refilc_l+trqilc_l":
        return "yes" if load_rms <= 1.5 * floor.rms else "no"
    return "-"


def identification_section(identification: Mapping[str, Any]) -> str:
    """Markdown: the identified parameters beside the simulator's true ones (issue 17)."""
    lines = [
        "## Identified model (one identification trial through the graph, docs/IDENTIFICATION.md)",
        "",
        "| joint | parameter | identified | 95 % interval | true | error | true inside |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in identification["parameters"]:
        lo, hi = row["ci95"]
        error = "-" if row["error"] is None else f"{100.0 * row['error']:+.2f} %"
        true = "-" if row["true"] is None else f"{row['true']:.4g}"
        inside = {True: "yes", False: "no", None: "-"}[row["inside"]]
        lines.append(
            f"| {row['joint']} | {row['parameter']} [{row['unit']}] | {row['value']:.4g} | "
            f"{lo:.4g} .. {hi:.4g} | {true} | {error} | {inside} |"
        )
    return "\n".join(lines)


def ranking(results: Mapping[str, Any], case: str) -> list[str]:
    """Settings of a case ordered by final RMS load error, best first."""
    runs = dict(settings(results["cases"][case]))
    return sorted(runs, key=lambda k: worst(runs[k]["iterations"][-1]["load_rms"]))


def _nulls_section(results: Mapping[str, Any]) -> list[str]:
    """What failed or came out NaN, each with its reason (nothing if all went well)."""
    nulls: Mapping[str, str] = results.get("nulls") or {}
    if not nulls:
        return []
    return [
        "## Incomplete: what failed (null in results.json, with the reason)",
        "",
        *(f"- `{where}`: {why}" for where, why in nulls.items()),
        "",
    ]


def write_readme(results: Mapping[str, Any], floor: Floor, path: Path) -> Path:
    """The report's README: the paper's table beside this run's, and what it measured.

    The figures and the verdicts are generated from ``results``; the discussion of why
    the simulation and the paper differ, with its evidence, is in ``docs/RESULTS.md``
    (written from a committed run, since evidence needs reading, not templating).
    """
    lines = [
        "# hilc report: the paper's experiment through the ROS 2 node graph",
        "",
        f"Initial run plus {results['iterations']} iterations per setting, "
        f"{results.get('mode', 'lockstep')}, measured through the load encoder (one count = "
        f"{floor.count:.3e} rad; quantization floor RMS {floor.rms:.3e}, max {floor.max:.3e} rad).",
        f"Wall time {results.get('wall_time_s', math.nan):.0f} s.",
        "",
        *_nulls_section(results),
        "## After the last iteration, beside the paper (SCENARIO.md, measured from its figures)",
        "",
        results_table(results, floor),
        "",
        "Goals (issue 6): accurate model, every setting at or below the larger of the paper's "
        "value and 1.1 x the floor; 15 % error, RefILC(L)+TrqILC(L) RMS within 1.5 x the floor. "
        "(Issue 17) identified model: every setting's RMS within 1.1 x the accurate case's.",
        "",
        "## Ranking of the three settings (final RMS, best first)",
        "",
    ]
    if results.get("mode") == "realtime":
        lines[-2:-2] = [
            "## Real time: what each trial lacked (docs/REALTIME.md#gaps)",
            "",
            "Commands late: recorded but not applied by the plant (it held the torque before); "
            "missing: no command answered the sample; samples lost: encoder samples the "
            "recorder did not get (interpolated); torque repaired: applied torques neither "
            "reported nor recorded (interpolated). Every trial's counts are in results.json "
            "(`counts` of each iteration) and in `metrics_per_iteration.png`.",
            "",
            realtime_table(results),
            "",
        ]
    paper_rank = {
        "accurate": "all three about equal (near the encoder resolution)",
        "model_error": "RefILC(L)+TrqILC(L), RefILC(L), RefILC(L)+TrqILC(M)",
    }
    for case in results["cases"]:
        order = ", ".join(NAMES.get(k, k) for k in ranking(results, case))
        lines.append(
            f"- {CASE_TITLES.get(case, case)}: {order} (paper: {paper_rank.get(case, '-')})"
        )
    if "identification" in results:
        lines += ["", identification_section(results["identification"])]
    conv = results.get("convergence", {})
    if conv:
        lines += [
            "",
            "## Convergence condition (Theorem 1, +-50 % parametric uncertainty, Fig. 6)",
            "",
        ]
        for variant, c in conv.items():
            lines.append(
                f"- nominal model ({variant}): sup |beta_r| = {c['sup_beta_r']:.3g}, "
                f"sup |beta_u| = {c['sup_beta_u']:.3g}; condition holds everywhere: {c['holds']}"
            )
    if "robustness" in results:
        rob = results["robustness"]
        lines += [
            "",
            f"## Robustness view: {rob['iterations']} iterations in the model error's direction "
            "(offline)",
            "",
            "Goals (issue 13): RefILC(L)+TrqILC(L) within 1.5 x the floor at iteration 10, and "
            "within 2 x from iteration 5 to 30. `robustness.png` shows every iteration.",
            "",
            *robustness_lines(rob, floor),
        ]
    if "sweep" in results:
        lines += ["", "## Robustness sweep (every sign combination of the model error)", ""]
        for key, runs in results["sweep"].items():
            values = np.array([r["final_load_rms"] for r in runs])
            settled = np.array([r.get("worst_load_rms_settled", np.nan) for r in runs])
            lines.append(
                f"- {NAMES.get(key, key)}: final RMS median {np.median(values):.2e}, "
                f"worst {values.max():.2e} rad; worst RMS from iteration 5 on: median "
                f"{np.median(settled):.2e}, worst {np.max(settled):.2e} rad; within 2 x "
                f"the floor from iteration 5 on in {int(np.sum(settled <= 2 * floor.rms))} of "
                f"{len(values)} directions"
            )
    lines += ["", "## Plots", ""]
    lines += _plot_lines(path.parent)
    lines += [
        "",
        "`results.json` holds every number (schema in the top-level README). Why the simulation "
        "and the paper differ, with evidence: `docs/RESULTS.md`.",
        "",
    ]
    path.write_text("\n".join(lines))
    return path


#: The report's plots (glob patterns in the report directory) and what each shows.
PLOTS: tuple[tuple[str, str], ...] = (
    ("fig4_trajectory.png", "the desired load trajectory (Fig. 4)"),
    (
        "load_error_*.png",
        "load error after the last iteration and in the initial run (Figs. 7, 8b)",
    ),
    (
        "model_following_*.png",
        "|e_p| per iteration in the drift-free form the feedback loop sees, beside the "
        "initial run's load error (Fig. 8a)",
    ),
    ("robustness.png", "RMS per iteration over the robustness view's iterations"),
    ("sweep_final_rms.png", "the final RMS of every sign combination of the sweep"),
    ("metrics_per_iteration.png", "RMS and max load error per iteration"),
    ("fig6_beta.png", "|beta_r|, |beta_u| with +-50 % uncertainty (Fig. 6)"),
    (
        "identification/*.png",
        "the identified case's measured and fitted frequency responses (frf), and the "
        "excitation's spectra (docs/IDENTIFICATION.md)",
    ),
)


def _plot_lines(directory: Path) -> list[str]:
    """One line per kind of plot the report directory holds (none it lacks)."""
    lines = []
    for pattern, meaning in PLOTS:
        found = sorted(p.relative_to(directory).as_posix() for p in directory.glob(pattern))
        if found:
            lines.append(f"- {', '.join(f'`{f}`' for f in found)}: {meaning}")
    return lines


def _db(x: FloatArray, floor_db: float) -> FloatArray:
    """``20 log10 |x|`` [dB], clipped below at ``floor_db`` (exact zeros included)."""
    mag = np.maximum(np.abs(np.asarray(x, dtype=float)), 10.0 ** (floor_db / 20.0))
    return np.asarray(20.0 * np.log10(mag), dtype=float)


FrequencyUnit = Literal["rad/s", "Hz"]


def plot_fig6(
    results: Mapping[Variant, UncertaintyResult],
    highlight: Sequence[tuple[str, BetaCurves]] = (),
    q: FloatArray | None = None,
    units: FrequencyUnit = "rad/s",
    floor_db: float = -300.0,
    path: str | Path | None = None,
    dpi: float = 120.0,
) -> Figure:
    """The analogue of Fig. 6: ``|beta_r|`` and ``|beta_u|`` [dB] over frequency.

    One row per variant (``P̂u = P̂lu``: load-side model; ``P̂mu``: motor-side model),
    columns ``beta_r`` (eq. 20) and ``beta_u`` (eq. 27). Each panel shows the band
    between the best and the worst sample of the uncertainty grid, the worst-case
    envelope, the 0 dB line (Theorem 1's bound) and, for ``beta_r``, the worst case of
    the approximation eq. 31. The curve of the nominal plant itself (true = nominal) is
    identically zero (``-inf`` dB: the learning filter inverts it exactly) and so is
    not drawn; ``highlight`` adds the curves of chosen true plants instead (e.g. the
    15 % case), and ``q`` the Q filter's magnitude (the rate of an ILC that does not
    learn, ``L = 0``) for reference.

    Parameters
    ----------
    results
        Variant -> grid result (:func:`uncertainty_analysis`), on common frequencies.
    highlight
        ``(label, curves)`` pairs, drawn on the row of ``curves.variant``.
    q
        ``Q(e^jwT)`` at the results' frequencies, or None.
    units
        Frequency axis: ``"rad/s"`` (as the paper) or ``"Hz"``; log scale either way.
    floor_db
        Values below this [dB] are drawn at it.
    path
        If given, the figure is saved there (PNG by the suffix).
    dpi
        Resolution of the saved file [dots per inch].

    Returns
    -------
    matplotlib.figure.Figure
        The figure (Agg canvas, no display needed).
    """
    variants = list(results)
    fig = Figure(figsize=(11.0, 3.6 * max(len(variants), 1)))
    axes = fig.subplots(max(len(variants), 1), 2, squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.08, top=0.95, wspace=0.2, hspace=0.35)
    scale = 2.0 * np.pi if units == "rad/s" else 1.0
    names = {"L": "load-side model P̂lu", "M": "motor-side model P̂mu"}
    for row, variant in enumerate(variants):
        res = results[variant]
        x = res.freq_hz * scale
        panels = (
            ("reference ILC: |beta_r| (eq. 20)", res.best_beta_r, res.beta_r),
            ("torque ILC: |beta_u| (eq. 27)", res.best_beta_u, res.beta_u),
        )
        for col, (title, best, worst) in enumerate(panels):
            ax = axes[row][col]
            label = f"+-{100 * res.magnitude:g} % grid ({res.n_samples} plants)"
            ax.fill_between(
                x,
                _db(best, floor_db),
                _db(worst, floor_db),
                color="C0",
                alpha=0.25,
                label=f"{label}: band",
            )
            ax.semilogx(x, _db(worst, floor_db), color="C0", lw=1.5, label="worst case")
            if col == 0:
                ax.semilogx(
                    x,
                    _db(res.beta_r_approx, floor_db),
                    color="C2",
                    ls="--",
                    lw=1.0,
                    label="worst case of eq. 31",
                )
            for k, (text, curve) in enumerate(h for h in highlight if h[1].variant == variant):
                values = curve.beta_r if col == 0 else curve.beta_u
                ax.semilogx(
                    curve.freq_hz * scale,
                    _db(values, floor_db),
                    color=f"C{3 + k}",
                    lw=1.0,
                    label=text,
                )
            if q is not None:
                ax.semilogx(x, _db(q, floor_db), color="0.5", ls=":", lw=1.0, label="|Q|")
            ax.axhline(0.0, color="k", lw=0.8, label="0 dB")
            ax.set_title(f"{title}, {names[variant]}", fontsize=9)
            ax.set_xlabel(f"frequency [{units}]")
            ax.set_ylabel("magnitude [dB]")
            ax.grid(True, which="major", alpha=0.3)
            ax.legend(fontsize=7, loc="lower left")
    if path is not None:
        fig.savefig(Path(path), dpi=dpi)
    return fig
