"""Parameter files for tests: the project's, with a short trial."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hilc_core.config import ParameterFile

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "hilc.yaml"


def short_config(
    directory: Path,
    sections: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    duration: float = 0.6,
    name: str = "hilc.yaml",
    base: Path = CONFIG,
) -> Path:
    """config/hilc.yaml (or ``base``) with a short trial, and ``sections`` merged in.

    One +0.1 rad move at 0.05 s (the planner ends it at 0.45 s, then a dwell), the
    learner's start ramp shortened to end before the move and a shorter extension.

    Parameters
    ----------
    directory
        Where to write the file.
    sections
        Section name -> parameters to change (nested or dotted).
    duration
        Trial length [s].
    name
        The file's name.
    base
        The parameter file to start from (e.g. config/arm6.yaml).
    """
    changes: dict[str, Mapping[str, Any]] = {
        "/**": {
            "trajectory": {"duration": duration, "move_starts": [0.05], "move_distances": [0.1]}
        },
        "learner": {"ilc": {"start_ramp": 0.04, "extension": 300}},
    }
    file = ParameterFile.read(base).updated(changes).updated(sections or {})
    directory.mkdir(parents=True, exist_ok=True)
    return file.write(directory / name)
