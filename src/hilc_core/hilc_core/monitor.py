"""The divergence monitor: detect growth of the load error over trials, and what it did.

Theorem 1 guarantees monotonic convergence only where ``beta < 1`` (eqs. 20, 27); with a
nominal model off in an unlucky direction the reference ILC's ``beta_r`` exceeds 1 near the
loop's lightly damped pair and the error, after falling, grows again by up to ``beta_r``
per trial. The learner cannot compute ``beta_r`` for the unknown true plant, but it sees
the consequence: the load error rising trial after trial. :func:`growing` is that test;
:func:`hilc_core.ilc.update` acts on it (back to the best trial's arrays with Q_r
narrowed to the robust cutoff, or frozen there) and records a :class:`MonitorEvent`.

The test is deliberately slow to fire: the load error must have risen in each of the
last ``window`` trials *and* stand ``growth`` times above the best trial's. Near the
quantization floor the error fluctuates by a few per cent from trial to trial, which
neither condition alone would tell from growth.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

#: What the monitor can do; the last two are a trial the controller aborted
#: (:func:`hilc_core.ilc.skip_trial`).
ACTIONS = ("fallback", "freeze", "revert", "repeat")


@dataclass(frozen=True)
class MonitorEvent:
    """One action of the monitor.

    Attributes
    ----------
    trial_id
        The trial whose error completed the growth.
    action
        ``"fallback"`` (the best trial's arrays, Q_r narrowed) or ``"freeze"`` (the best
        trial's arrays, no more learning); for a trial the controller aborted, nothing
        learned from it and ``"revert"`` (the best completed trial's arrays next) or
        ``"repeat"`` (the same arrays again).
    load_rms
        That trial's load RMS, worst joint [rad] (NaN for an aborted trial).
    best_trial, best_rms
        The best trial so far and its load RMS, worst joint [rad].
    q_r_cutoff_hz
        The cutoff of Q_r from then on [Hz] (None without reference ILC).
    cause
        Why: ``"growth"`` (the load error rose), or the controller's reason for aborting.
    """

    trial_id: int
    action: str
    load_rms: float
    best_trial: int
    best_rms: float
    q_r_cutoff_hz: float | None
    cause: str = "growth"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> MonitorEvent:
        """Inverse of :meth:`to_dict`.

        Raises
        ------
        ValueError
            If a field is missing or malformed.
        """
        try:
            action = str(data["action"])
            if action not in ACTIONS:
                raise ValueError(f"action {action!r} is not one of {', '.join(ACTIONS)}")
            cutoff = data.get("q_r_cutoff_hz")
            return cls(
                trial_id=int(data["trial_id"]),
                action=action,
                load_rms=float(data["load_rms"]),
                best_trial=int(data["best_trial"]),
                best_rms=float(data["best_rms"]),
                q_r_cutoff_hz=None if cutoff is None else float(cutoff),
                cause=str(data.get("cause", "growth")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not a monitor event ({type(exc).__name__}: {exc})") from None

    def line(self) -> str:
        """One human-readable line."""
        if self.action in ("revert", "repeat"):
            then = (
                "the same arrays again"
                if self.action == "repeat"
                else "the initial run's arrays"
                if self.best_trial < 0
                else f"the arrays of trial {self.best_trial} (RMS {self.best_rms:.3g} rad)"
            )
            return (
                f"trial {self.trial_id} aborted ({self.cause}): nothing learned from it; "
                f"next: {then}"
            )
        cutoff = "" if self.q_r_cutoff_hz is None else f", Q_r {self.q_r_cutoff_hz:.2f} Hz"
        what = {
            "fallback": "back to the arrays of trial",
            "freeze": "frozen at the arrays of trial",
        }[self.action]
        return (
            f"divergence monitor: load RMS {self.load_rms:.3g} rad at trial {self.trial_id} "
            f"after rising trial after trial; {what} "
            f"{self.best_trial} (RMS {self.best_rms:.3g} rad){cutoff}"
        )


def growing(history: Sequence[float], window: int, growth: float) -> bool:
    """Whether a sequence of trial errors shows growth.

    Parameters
    ----------
    history
        Load RMS per trial (worst joint) [rad], oldest first, since the last action.
    window
        The last ``window`` trials must each be above the one before.
    growth
        And the last must be at least ``growth`` times the smallest of ``history``.

    Returns
    -------
    bool
        True if both hold.
    """
    if len(history) < window + 1:
        return False
    tail = list(history[-(window + 1) :])
    rising = all(b > a for a, b in itertools.pairwise(tail))
    return rising and tail[-1] >= growth * min(history)


__all__ = ["ACTIONS", "MonitorEvent", "growing"]
