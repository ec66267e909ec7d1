"""The figures of one trial: one record for the offline runner, the learner and the report.

A :class:`TrialMetrics` is what one trial and the update that followed it measured: the
load error through the load encoder (what the learner sees), the true load error where a
simulation provides it, the model-following error and the hybrid gains (eqs. 21, 32-33),
and counts of what the trial's data lacked. Per-joint values are tuples, one entry per
joint, so that a record is immutable and maps one to one onto JSON.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .ilc import Diagnostics, Learner
from .types import FloatArray


def _floats(values: Sequence[float] | FloatArray) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(values, dtype=float).ravel())


@dataclass(frozen=True)
class TrialMetrics:
    """The figures of one trial and of the update that followed it.

    Attributes
    ----------
    trial_id
        0 for the initial run, k for the k-th learning iteration.
    load_rms, load_max
        Load error ``q_ld - q_l`` through the load encoder, RMS and max abs, per joint [rad].
    true_load_rms, true_load_max
        The same for the true (unquantized) load angle, per joint [rad]; None where the
        trial has no ground truth (a real robot) or it is incomplete.
    ep_rms
        RMS of the model-following error per joint, in the drift-free form the feedback
        loop sees (``Ŝp e_p``, eq. 21 weighted by eq. 15: :mod:`hilc_core.following`)
        [rad]; 0 without torque ILC.
    gamma_u, gamma_r
        The gains of the update after this trial (eqs. 32-33), per joint.
    counts
        What the trial's data lacked or held twice, by name (e.g. ``missing_samples``);
        empty for a complete trial.
    source
        Where the trial came from (its bag), or "" offline.
    monitor
        What the divergence monitor did after this trial (``fallback``, ``freeze``; for an
        aborted trial ``revert`` or ``repeat``), or "" (:mod:`hilc_core.monitor`).
    aborted
        Why the controller aborted the trial (nothing was learned from it; its figures are
        NaN), or "" for a trial that completed.
    change_scale
        Per joint, the factor the change bounds scaled the update after this trial by
        (``ILCParams.max_reference_change``, ``max_torque_change``), or None where no
        bound bound.
    """

    trial_id: int
    load_rms: tuple[float, ...]
    load_max: tuple[float, ...]
    true_load_rms: tuple[float, ...] | None
    true_load_max: tuple[float, ...] | None
    ep_rms: tuple[float, ...]
    gamma_u: tuple[float, ...]
    gamma_r: tuple[float, ...]
    counts: Mapping[str, int] = field(default_factory=dict)
    source: str = ""
    monitor: str = ""
    aborted: str = ""
    change_scale: tuple[float, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (floats survive a round trip exactly: ``repr`` is exact)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple):
                value = list(value)
            elif isinstance(value, Mapping):
                value = dict(value)
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrialMetrics:
        """Inverse of :meth:`to_dict`; keys a newer writer added are ignored.

        Raises
        ------
        ValueError
            If a field is missing or has the wrong type.
        """
        try:
            return cls(
                trial_id=int(data["trial_id"]),
                load_rms=_floats(data["load_rms"]),
                load_max=_floats(data["load_max"]),
                true_load_rms=None
                if data.get("true_load_rms") is None
                else _floats(data["true_load_rms"]),
                true_load_max=None
                if data.get("true_load_max") is None
                else _floats(data["true_load_max"]),
                ep_rms=_floats(data["ep_rms"]),
                gamma_u=_floats(data["gamma_u"]),
                gamma_r=_floats(data["gamma_r"]),
                counts={str(k): int(v) for k, v in dict(data.get("counts") or {}).items()},
                source=str(data.get("source", "")),
                monitor=str(data.get("monitor", "")),
                aborted=str(data.get("aborted", "")),
                change_scale=None
                if data.get("change_scale") is None
                else _floats(data["change_scale"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not a trial metrics record ({type(exc).__name__}: {exc})") from None

    @property
    def finite(self) -> bool:
        """Whether every figure is a finite number (a NaN means a broken trial)."""
        values = [*self.load_rms, *self.load_max, *self.ep_rms, *self.gamma_u, *self.gamma_r]
        for extra in (self.true_load_rms, self.true_load_max):
            values += list(extra or ())
        return all(math.isfinite(v) for v in values)

    def line(self) -> str:
        """One human-readable line: the trial's load error and gains."""

        def fmt(values: Sequence[float] | None, unit: str = "") -> str:
            if values is None:
                return "n/a"
            return "/".join(f"{v:.4g}" for v in values) + unit

        truth = ""
        if self.true_load_rms is not None:
            truth = f", true RMS {fmt(self.true_load_rms, ' rad')}"
        gaps = "".join(f", {k} {v}" for k, v in self.counts.items() if v)
        if self.aborted:
            return f"trial {self.trial_id}: aborted ({self.aborted}), nothing learned{gaps}"
        monitor = f", divergence monitor: {self.monitor}" if self.monitor else ""
        if self.change_scale is not None:
            monitor += f", update scaled by {fmt(self.change_scale)} (change bound)"
        return (
            f"trial {self.trial_id}: load RMS {fmt(self.load_rms, ' rad')}, "
            f"max {fmt(self.load_max, ' rad')}{truth}, e_p RMS {fmt(self.ep_rms, ' rad')}, "
            f"gamma_u {fmt(self.gamma_u)}, gamma_r {fmt(self.gamma_r)}{gaps}{monitor}"
        )


def trial_metrics(
    diagnostics: Diagnostics,
    learner: Learner,
    true_load: FloatArray | None = None,
    *,
    counts: Mapping[str, int] | None = None,
    source: str = "",
) -> TrialMetrics:
    """The metrics of one trial from its update's diagnostics.

    Parameters
    ----------
    diagnostics
        What :func:`hilc_core.ilc.update` measured on the trial.
    learner
        The learner of the update (its desired load trajectory).
    true_load
        True load angle [rad], ``(n_joints, n_samples)``, or None. A true load with a
        non-finite sample (an incomplete ground truth) gives no true figures.
    counts
        Data-quality counts to keep with the record.
    source
        Where the trial came from.
    """
    true_rms = true_max = None
    if true_load is not None and np.isfinite(true_load).all():
        error = learner.q_ld[:, : learner.n_samples] - np.asarray(true_load, dtype=float)
        true_rms = _floats(np.sqrt(np.mean(error**2, axis=-1)))
        true_max = _floats(np.max(np.abs(error), axis=-1))
    return TrialMetrics(
        trial_id=diagnostics.trial_id,
        load_rms=_floats(diagnostics.load_rms),
        load_max=_floats(diagnostics.load_max),
        true_load_rms=true_rms,
        true_load_max=true_max,
        ep_rms=_floats(diagnostics.ep_rms),
        gamma_u=_floats(diagnostics.gamma_u),
        gamma_r=_floats(diagnostics.gamma_r),
        counts=dict(counts or {}),
        source=source,
        monitor=diagnostics.monitor.action if diagnostics.monitor is not None else "",
        change_scale=None
        if diagnostics.change_scale is None
        else _floats(diagnostics.change_scale),
    )


def aborted_metrics(
    trial_id: int,
    n_joints: int,
    cause: str,
    action: str,
    *,
    counts: Mapping[str, int] | None = None,
    source: str = "",
) -> TrialMetrics:
    """The record of a trial the controller aborted: no figures (NaN), the cause.

    Parameters
    ----------
    trial_id
        The trial.
    n_joints
        Joints (the NaN figures have one entry each).
    cause
        Why it was aborted.
    action
        What the learner did instead of learning (``revert`` or ``repeat``,
        :func:`hilc_core.ilc.skip_trial`).
    counts, source
        As for :func:`trial_metrics`.
    """
    nan = (math.nan,) * n_joints
    return TrialMetrics(
        trial_id=trial_id,
        load_rms=nan,
        load_max=nan,
        true_load_rms=None,
        true_load_max=None,
        ep_rms=nan,
        gamma_u=nan,
        gamma_r=nan,
        counts=dict(counts or {}),
        source=source,
        monitor=action,
        aborted=cause,
    )


__all__ = ["TrialMetrics", "aborted_metrics", "trial_metrics"]
