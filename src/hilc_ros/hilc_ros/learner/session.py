"""The learner without ROS: configuration, state, persistence, learning from bags.

bag -> :func:`hilc_ros.bag.read_trial` -> :func:`hilc_core.ilc.update` -> persisted state,
one metrics line. :class:`LearnerSession` is the ``learner`` node's whole behaviour;
``learner_replay`` drives the same session over bags from the command line.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hilc_core.ilc import (
    Diagnostics,
    Feedforward,
    Learner,
    LearnerState,
    feedforward,
    initial_state,
    make_learner,
    parse_setting,
    skip_trial,
    update,
)
from hilc_core.metrics import TrialMetrics, aborted_metrics, trial_metrics
from hilc_core.params import CommonParams
from hilc_core.types import FloatArray

from ..bag import GapsError, RecordedTrial, TrialAbortedError, read_trial
from .config import LearnerParams
from .state import (
    DEFAULT_METRICS_FILE,
    StateError,
    StateLock,
    append_metrics,
    config_hash,
    load_state,
    reconcile_metrics,
    save_state,
)

#: How far the arrays a trial ran with may be from those the learner made for it [rad,
#: N m]. They travel as float64 and are never recomputed, so any difference means the
#: trial ran with other arrays (a stale controller, another learner's state).
FEEDFORWARD_TOLERANCE = 1e-12


@dataclass(frozen=True)
class LearnStep:
    """The outcome of learning from one trial.

    Attributes
    ----------
    feedforward
        The next trial's arrays.
    state
        The new learner state.
    diagnostics
        What the update measured (None for an aborted trial: there was no update).
    metrics
        The trial's metrics (the metrics file's line).
    """

    feedforward: Feedforward
    state: LearnerState
    diagnostics: Diagnostics | None
    metrics: TrialMetrics


def learn_step(
    recorded: RecordedTrial,
    state: LearnerState,
    learner: Learner,
    bag: str = "",
    torque_limit: FloatArray | None = None,
) -> LearnStep:
    """Learn from one recorded trial: the one code path of the node and of the replay.

    Parameters
    ----------
    recorded
        The trial as :func:`hilc_ros.bag.read_trial` read it.
    state
        The learner state the trial ran with.
    learner
        The precomputed learner.
    bag
        Where the trial came from (recorded in the metrics).
    torque_limit
        The controller's limit per joint [N m]: the samples whose applied torque sits at
        it are counted as ``torque_limited`` in the metrics (when there are any).

    Returns
    -------
    LearnStep
        The next arrays, the new state, the diagnostics and the metrics.

    Raises
    ------
    ValueError
        If the trial is not the awaited one, ran with other arrays than the learner made
        for it, or its arrays are malformed (:func:`hilc_core.ilc.validate_trial`).
    """
    expected = feedforward(learner, state)
    ran = recorded.feedforward
    if ran.trial_id != expected.trial_id:
        raise ValueError(
            f"trial {recorded.trial_id}: ran with the arrays of trial {ran.trial_id}, "
            f"expected those of trial {expected.trial_id}"
        )
    for name, mine, theirs in (
        ("motor reference", expected.motor_reference, ran.motor_reference),
        ("feedforward torque", expected.torque, ran.torque),
    ):
        theirs = np.asarray(theirs, dtype=float)
        if theirs.shape != mine.shape:
            raise ValueError(
                f"trial {recorded.trial_id} {name}: expected shape {mine.shape}, "
                f"the trial ran with {theirs.shape}"
            )
        deviation = float(np.max(np.abs(theirs - mine)))
        if not deviation <= FEEDFORWARD_TOLERANCE:
            raise ValueError(
                f"trial {recorded.trial_id} {name}: the trial ran with other arrays than "
                f"the learner made for it (max deviation {deviation:.3g}): a bag recorded "
                "under another learner state, or arrays from another publisher"
            )
    ff, new_state, diag = update(recorded.data, state, learner)
    # Ground truth may lack samples (nothing learns from it): trial_metrics then gives no
    # true figures.
    counts = recorded.quality.counts()
    if torque_limit is not None:
        applied = np.abs(np.asarray(recorded.data.torque, dtype=float))
        limited = int(np.sum(applied >= np.asarray(torque_limit, dtype=float)[:, None]))
        if limited:
            counts["torque_limited"] = limited
    measured = trial_metrics(diag, learner, recorded.true_load, counts=counts, source=bag)
    return LearnStep(ff, new_state, diag, measured)


def _bag_key(path: str | Path) -> str:
    """The identity of a bag: its absolute path."""
    return str(Path(path).expanduser().resolve())


class LearnerSession:
    """The learner without ROS: configuration, state, persistence, learning from bags.

    Parameters
    ----------
    common
        The shared ``/**`` configuration (its ``model`` is the nominal model).
    params
        The learner's configuration.
    log
        Where progress and warnings go (the node's logger, or ``print``).

    Raises
    ------
    ConfigError
        If the configuration is invalid (e.g. Q does not roll off fast enough).
    StateError
        If ``state_dir`` holds a state of another configuration, a corrupt state, or is
        in use by another learner.
    """

    def __init__(
        self,
        common: CommonParams,
        params: LearnerParams,
        log: Callable[[str], None] = print,
    ) -> None:
        self.common = common
        self.params = params
        self.log = log
        self.setting = parse_setting(params.ilc.setting)
        self.learner = make_learner(common, params.ilc)
        self.config_hash = config_hash(common, params.ilc)
        self.state_dir = Path(params.state_dir).expanduser().resolve()
        self.metrics_file = (
            Path(params.metrics_file).expanduser().resolve()
            if params.metrics_file
            else self.state_dir / DEFAULT_METRICS_FILE
        )
        self._lock = StateLock(self.state_dir)
        try:
            persisted = load_state(self.state_dir, self.config_hash)
            if persisted is None:
                self.state = initial_state(self.learner)
                self.processed: list[str] = []
                self.log(
                    f"no state in {self.state_dir}: starting from the initial run "
                    f"({self.setting.name})"
                )
            else:
                self._check_shapes(persisted.state)
                self.state = persisted.state
                self.processed = list(persisted.processed_bags)
                if reconcile_metrics(self.metrics_file, persisted.last_metrics):
                    self.log(f"restored the last metrics line of {self.metrics_file}")
                self.log(
                    f"continuing from {self.state_dir}: awaiting trial "
                    f"{self.state.next_trial_id} ({self.setting.name}, "
                    f"{len(self.processed)} bag(s) learned from)"
                )
        except BaseException:
            self._lock.release()
            raise

    def _check_shapes(self, state: LearnerState) -> None:
        fresh = initial_state(self.learner)
        for name in ("r_q", "tau_nl"):
            got, shape = np.shape(getattr(state, name)), np.shape(getattr(fresh, name))
            if got != shape:
                raise StateError(
                    f"{self.state_dir}: {name} has shape {got}, this configuration expects "
                    f"{shape} (joints, samples); was it written by another hilc version?"
                )

    @property
    def next_trial_id(self) -> int:
        """The trial the current arrays are for."""
        return self.state.next_trial_id

    def feedforward(self) -> Feedforward:
        """The arrays of the awaited trial."""
        return feedforward(self.learner, self.state)

    def already_processed(self, bag: str | Path) -> bool:
        """True if the session has learned from this bag (same absolute path)."""
        return _bag_key(bag) in self.processed

    def read(self, bag: str | Path) -> RecordedTrial:
        """Read the awaited trial's bag.

        Raises
        ------
        BagError
            If the bag is unreadable, lacks a topic or samples, or is another trial's.
        """
        c = self.common
        return read_trial(
            Path(bag),
            c.n_joints,
            c.n_samples,
            c.dt,
            expected_trial_id=self.state.next_trial_id,
            gaps=self.params.gaps,
        )

    def process(self, bag: str | Path) -> LearnStep:
        """Learn from ``bag``, persist the new state, append the metrics line.

        The state only advances once it is persisted: on any error the session is exactly
        as before.

        Raises
        ------
        BagError, ValueError
            If the bag is not a valid recording of the awaited trial.
        OSError
            If the state cannot be written.
        """
        key = _bag_key(bag)
        try:
            recorded = self.read(key)
        except TrialAbortedError as aborted:
            if aborted.trial_id != self.state.next_trial_id:
                raise
            return self._skip(key, aborted.reason, aborted.sample, aborted.text)
        except GapsError as gaps:
            if self.common.interface != "drive":
                raise
            # A robot's trial whose drive or host lost more samples than the gap policy
            # repairs (a stall): nothing learned from it, the same arrays again; the run
            # goes on as after a lost drive.
            return self._skip(key, "gaps", None, str(gaps).split(": truncated bag: ")[-1])
        if recorded.quality.summary():
            self.log(f"trial {recorded.trial_id} ({key}): {recorded.quality.summary()}")
        limit = np.asarray(self.common.feedback.torque_limit, dtype=float)
        step = learn_step(recorded, self.state, self.learner, key, torque_limit=limit)
        self._commit(key, step)
        if step.diagnostics is not None and step.diagnostics.monitor is not None:
            self.log(step.diagnostics.monitor.line())
        if step.metrics.change_scale is not None:
            self.log(
                f"trial {step.metrics.trial_id}: the change bounds (max_reference_change "
                f"{self.learner.max_reference_change:g} rad, max_torque_change "
                f"{self.learner.max_torque_change:g} N m) scaled the update by "
                f"{'/'.join(f'{v:.3g}' for v in step.metrics.change_scale)}"
            )
        return step

    def _skip(self, key: str, reason: str, sample: int | None, text: str) -> LearnStep:
        """An aborted trial's bag (or, on a drive, one with too many samples lost): nothing
        learned; the next trial runs with good arrays.

        An error bound that was left makes the trial's arrays suspect: the next trial runs
        with the best completed trial's (:func:`hilc_core.ilc.skip_trial`); after a stop,
        a lost drive or lost samples it repeats the same arrays.
        """
        revert = reason in ("motor_error", "load_error")
        cause = reason or "aborted"
        if sample is not None:
            cause += f" at sample {sample}"
        if text:
            cause += f": {text}"
        trial_id = self.state.next_trial_id
        ff, state, event = skip_trial(self.learner, self.state, cause, revert)
        metrics = aborted_metrics(trial_id, self.common.n_joints, cause, event.action, source=key)
        step = LearnStep(ff, state, None, metrics)
        self._commit(key, step)
        self.log(event.line())
        return step

    def _commit(self, key: str, step: LearnStep) -> None:
        """Persist the step's state (the commit point), then its metrics line."""
        processed = [*self.processed, key]
        save_state(
            self.state_dir,
            step.state,
            config_hash=self.config_hash,
            setting=self.setting.key,
            processed_bags=processed,
            last_metrics=step.metrics,
        )
        self.state = step.state
        self.processed = processed
        append_metrics(self.metrics_file, step.metrics)

    def close(self) -> None:
        """Release the state directory."""
        self._lock.release()


__all__ = ["FEEDFORWARD_TOLERANCE", "LearnStep", "LearnerSession", "learn_step"]
