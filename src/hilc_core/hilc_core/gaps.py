"""Holes in a recorded trial: which are repaired, how, and which refuse the trial.

A real-time trial can lack samples: an encoder sample the recorder never got, a torque
the plant reported for no sample. The learner needs complete arrays, and an ILC update
repeats whatever it is given, trial after trial, so a repair must be small and local.
The policy (docs/REALTIME.md#gaps):

* a hole of at most :attr:`GapPolicy.max_run` consecutive samples is filled by linear
  interpolation between its neighbours (the nearest value at either end of the trial);
  for a signal band-limited well below the Nyquist frequency, as the encoder angles and
  the applied torque of a 1 kHz loop are, the error of a 3-sample interpolation is of
  the order of the curvature times the gap squared, far below one encoder count;
* a signal may have at most :attr:`GapPolicy.max_fraction` of its samples repaired;
* anything longer, or more, refuses the trial with :class:`GapError`, which says where.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import param
from .types import BoolArray, FloatArray

__all__ = ["STRICT", "GapError", "GapPolicy", "Repair", "fill_gaps", "runs"]


class GapError(ValueError):
    """A signal has more or longer holes than the policy repairs."""


@dataclass(frozen=True)
class GapPolicy:
    """How many missing samples a signal may have repaired.

    Attributes
    ----------
    max_run
        Longest run of consecutive missing samples that is interpolated [samples].
    max_fraction
        Largest share of a signal's samples that may be repaired (0 to 1).
    """

    max_run: int = param(3, "longest run of consecutive missing samples repaired", lo=0)
    max_fraction: float = param(
        0.01, "largest share of a signal's samples that may be repaired", lo=0.0, hi=1.0
    )


#: Repair nothing: every hole refuses the trial.
STRICT = GapPolicy(max_run=0, max_fraction=0.0)


@dataclass(frozen=True)
class Repair:
    """What :func:`fill_gaps` did to one signal.

    Attributes
    ----------
    name
        The signal.
    repaired
        Indices of the samples filled in.
    longest_run
        The longest run of consecutive missing samples.
    """

    name: str
    repaired: tuple[int, ...] = ()
    longest_run: int = 0

    @property
    def count(self) -> int:
        """How many samples were filled in."""
        return len(self.repaired)


def runs(missing: BoolArray) -> list[tuple[int, int]]:
    """The runs of True in a 1-d mask, as ``(first index, length)`` pairs."""
    m = np.asarray(missing, dtype=bool)
    if not m.any():
        return []
    edges = np.diff(np.concatenate(([0], m.view(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    return [(int(s), int(e - s)) for s, e in zip(starts, ends, strict=True)]


def fill_gaps(
    values: FloatArray, known: BoolArray, policy: GapPolicy, name: str = "signal"
) -> tuple[FloatArray, Repair]:
    """Fill the unknown samples of a signal by linear interpolation, within ``policy``.

    Parameters
    ----------
    values
        The signal, ``(n_rows, n_samples)`` (rows: joints), any value where unknown.
    known
        ``(n_samples,)``: True where the column is known.
    policy
        How much may be repaired.
    name
        The signal's name for the report and the error message.

    Returns
    -------
    values, Repair
        A new array with the holes filled, and what was filled.

    Raises
    ------
    GapError
        If a run of unknown samples is longer than ``policy.max_run``, more than
        ``policy.max_fraction`` of the samples are unknown, or none is known.
    """
    x = np.array(values, dtype=float, copy=True)
    known = np.asarray(known, dtype=bool)
    n = known.size
    holes = runs(~known)
    if not holes:
        return x, Repair(name)
    missing = n - int(known.sum())
    if missing == n:
        raise GapError(f"{name} has none of its {n} samples")
    first, longest = max(holes, key=lambda run: run[1])
    has = (
        f"{name} has {n - missing} of {n} samples ({missing} missing, first missing sample "
        f"index {holes[0][0]})"
    )
    if longest > policy.max_run:
        raise GapError(
            f"{has}: {longest} consecutive from sample {first}, at most {policy.max_run} "
            "consecutive are repaired"
        )
    if missing > policy.max_fraction * n:
        raise GapError(
            f"{has}: {100.0 * missing / n:.2f} % of the samples, at most "
            f"{100.0 * policy.max_fraction:g} % are repaired"
        )
    t = np.arange(n)
    for row in x:
        row[~known] = np.interp(t[~known], t[known], row[known])
    return x, Repair(name, tuple(int(k) for k in t[~known]), longest)
