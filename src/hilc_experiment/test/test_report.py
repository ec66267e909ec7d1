"""The report's figures: Fig. 6's analogue from the convergence analysis."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hilc_core.convergence import (
    UncertaintyResult,
    beta_curves,
    loop_response,
    uncertainty_analysis,
)
from hilc_core.ilc import Variant
from hilc_core.models import perturbed
from hilc_core.params import CommonParams
from hilc_core.qfilter import design_q
from hilc_experiment.report import plot_fig6
from matplotlib.figure import Figure

COMMON = CommonParams()
DT = COMMON.dt
NOMINAL = COMMON.model
#: 15 % off in a direction that moves the (anti-)resonances up (as the convergence tests)
TRUE_15 = perturbed(NOMINAL, 0.15, {"kj": 1.0, "jl": -1.0})
VARIANTS: tuple[Variant, ...] = ("L", "M")


@pytest.fixture(scope="module")
def grid50() -> dict[Variant, UncertaintyResult]:
    """A +-50 % grid (64 corners + 8 random plants), as Fig. 6."""
    return uncertainty_analysis(COMMON, magnitude=0.5, n_random=8)


def test_fig6_plot(grid50: dict[Variant, UncertaintyResult], tmp_path: Path) -> None:
    f = grid50["L"].freq_hz
    highlight = [
        (
            f"15 % ({v})",
            beta_curves(
                loop_response(TRUE_15, COMMON.feedback, DT, f),
                loop_response(NOMINAL, COMMON.feedback, DT, f),
                design_q(30.0, 4, DT).frequency_response(f),
                design_q(30.0, 4, DT).frequency_response(f),
                v,
            ),
        )
        for v in VARIANTS
    ]
    path = tmp_path / "fig6.png"
    fig = plot_fig6(
        grid50, highlight, q=design_q(30.0, 4, DT).frequency_response(f), path=path, dpi=50
    )
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 4
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for ax in fig.axes:
        assert ax.get_xscale() == "log"
        assert any(np.allclose(line.get_ydata(), 0.0) for line in ax.get_lines())  # 0 dB
        # the x axis is in rad/s: the grid's first frequency times 2 pi
        assert min(np.min(line.get_xdata()) for line in ax.get_lines()[:1]) == pytest.approx(
            2 * np.pi * f[0]
        )


def test_robustness_view_reports_the_runs_it_is_given(tmp_path: Path) -> None:
    """The robustness table and plots from real offline runs (accurate case, 11 trials):
    each row's cells are the run's own RMS at iteration 10, worst from 5 on, and final."""
    from hilc_experiment.config import HilcConfig, default_config_path
    from hilc_experiment.experiment import offline_run
    from hilc_experiment.report import Floor, plot_robustness, plot_sweep, robustness_lines

    config = HilcConfig.load(default_config_path())
    run = offline_run(config, "refilc_l", config.sim.plant, 10)
    rob = {"iterations": 10, "settings": {"refilc_l": run}, "gain_rules": {"paper": run}}
    floor = Floor(2 * np.pi / 144000)
    rms = [max(m["load_rms"]) for m in run["iterations"]]
    lines = robustness_lines(rob, floor)
    assert len(lines) == 4
    for row in lines[2:]:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1].startswith(f"{rms[10]:.2e}")
        assert cells[2].startswith(f"{max(rms[5:]):.2e}")
        assert cells[3].startswith(f"{rms[-1]:.2e}")
    assert plot_robustness(rob, floor, tmp_path / "r.png").stat().st_size > 10_000
    sweep = {"refilc_l": [{"final_load_rms": rms[-1], "worst_load_rms_settled": max(rms[5:])}]}
    assert plot_sweep(sweep, floor, tmp_path / "s.png").stat().st_size > 10_000


def test_results_table_gives_the_paper_where_it_has_a_value_and_the_identified_goal() -> None:
    """The identified case has no paper figures ("-", not "nan"); its goal is 1.1 x the
    accurate case's RMS, so a row just inside and a row just outside it are judged apart."""
    from hilc_experiment.report import PAPER, Floor, results_table

    def run(rms: float) -> dict[str, Any]:
        return {"iterations": [{"load_max": [2e-5], "load_rms": [rms]}]}

    results = {
        "cases": {
            "accurate": {"settings": {"refilc_l": run(1.3e-5), "refilc_l+trqilc_l": run(1.3e-5)}},
            "identified": {
                "settings": {
                    "refilc_l": run(1.099 * 1.3e-5),
                    "refilc_l+trqilc_l": run(1.101 * 1.3e-5),
                }
            },
        }
    }
    rows = results_table(results, Floor(4.363e-5)).splitlines()[2:]
    cells = [[c.strip() for c in row.strip("|").split("|")] for row in rows]
    p_max, p_rms = PAPER["accurate"]["refilc_l"]
    assert cells[0][2:4] == [f"{p_max:.2e}", f"{p_rms:.2e}"]
    identified = [c for c in cells if c[0] == "identified nominal model"]
    assert [c[2:4] for c in identified] == [["-", "-"], ["-", "-"]]
    assert [c[6] for c in identified] == ["yes", "no"]
