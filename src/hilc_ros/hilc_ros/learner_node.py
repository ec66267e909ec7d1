"""The ``learner`` node: a thin adapter from a trial's bag to the next trial's arrays.

bag -> :func:`hilc_ros.bag.read_trial` -> :func:`hilc_core.ilc.update` -> persisted state,
one metrics line -> ``/hilc/next_trial``. The numerics are all in :mod:`hilc_core.ilc`;
this module reads, checks, persists and publishes.

* On start it loads the state persisted in ``state_dir`` (a restarted learner continues
  where it stopped) or starts from :func:`hilc_core.ilc.initial_state`, and publishes the
  arrays of the awaited trial on ``/hilc/next_trial`` (RELIABLE, TRANSIENT_LOCAL, depth 1:
  a controller that starts later still gets them).
* On ``/hilc/trial_recorded`` (a bag path; subscribed TRANSIENT_LOCAL so that a learner
  started after the recorder still sees the last bag) it learns from the bag, unless it
  has already learned from that path (the latched message is delivered again to a
  restarted learner).
* A bad bag (missing topic, missing samples, another trial's bag, arrays the trial did
  not run with) is logged; the state stays as it was, nothing is published, the node
  keeps running, and the bag stays on disk to be replayed once fixed.

:class:`LearnerSession` is the node's whole behaviour without ROS; ``learner_replay``
(:mod:`hilc_ros.replay`) drives the same session over bags from the command line.
"""

from __future__ import annotations

import argparse
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from hilc_core.config import ConfigError
from hilc_core.ilc import (
    Diagnostics,
    Feedforward,
    Learner,
    LearnerState,
    feedforward,
    initial_state,
    make_learner,
    parse_setting,
    update,
)
from hilc_core.metrics import TrialMetrics, trial_metrics
from hilc_core.params import CommonParams, node_config

from .bag import BagError, RecordedTrial, read_trial
from .learner_state import (
    DEFAULT_METRICS_FILE,
    StateError,
    StateLock,
    append_metrics,
    config_hash,
    load_state,
    reconcile_metrics,
    save_state,
)
from .params import LearnerParams

NODE_NAME = "learner"
NEXT_TRIAL_TOPIC = "/hilc/next_trial"
TRIAL_RECORDED_TOPIC = "/hilc/trial_recorded"

#: How far the arrays a trial ran with may be from those the learner made for it [rad,
#: N m]. They travel as float64 and are never recomputed, so any difference means the
#: trial ran with other arrays (a stale controller, another learner's state).
FEEDFORWARD_TOLERANCE = 1e-12


def split_params(
    params: dict[str, Any], where: str = NODE_NAME
) -> tuple[CommonParams, LearnerParams]:
    """Validate the merged parameters of the learner (``/**`` plus its own section).

    Parameters
    ----------
    params
        Nested or dotted mapping, as :meth:`hilc_core.config.ParameterFile.node` gives it.
    where
        Prefix of the learner's parameters in error messages.

    Raises
    ------
    ConfigError
        Naming the parameter, what was expected and what was given.
    """
    return node_config(params, LearnerParams, where)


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
        What the update measured.
    metrics
        The trial's metrics (the metrics file's line).
    """

    feedforward: Feedforward
    state: LearnerState
    diagnostics: Diagnostics
    metrics: TrialMetrics


def _alignment_counts(recorded: RecordedTrial) -> tuple[int, int]:
    """Missing and duplicated samples over all per-sample topics of the bag."""
    report = recorded.alignment
    return report.n_missing, report.n_duplicated


def learn_step(
    recorded: RecordedTrial, state: LearnerState, learner: Learner, bag: str = ""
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
    missing, duplicated = _alignment_counts(recorded)
    # Ground truth may lack samples (nothing learns from it): trial_metrics then gives no
    # true figures.
    measured = trial_metrics(
        diag,
        learner,
        recorded.true_load,
        counts={"missing_samples": missing, "duplicated_samples": duplicated},
        source=bag,
    )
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
        recorded = self.read(key)
        missing, duplicated = _alignment_counts(recorded)
        if missing or duplicated:
            self.log(
                f"trial {recorded.trial_id}: {missing} missing and {duplicated} duplicated "
                f"sample(s) in {key}: {recorded.alignment.summary()}"
            )
        step = learn_step(recorded, self.state, self.learner, key)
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
        return step

    def close(self) -> None:
        """Release the state directory."""
        self._lock.release()


# ---------------------------------------------------------------------------- the node
DESCRIPTION = """\
The hilc learner: reads each trial's bag (/hilc/trial_recorded), runs the hybrid ILC
update of hilc_core, persists its state, and publishes the next trial's arrays on
/hilc/next_trial (latched)."""

EPILOG = """\
parameters (ros__parameters of the `learner` section; the nominal model is the /** one):
  state_dir      where the state is persisted (a restarted learner continues from it)
  metrics_file   JSON lines, one per update ('' = <state_dir>/metrics.jsonl)
  ilc.*          setting, q_cutoff_hz, q_order, start_ramp, extension, gain_scope

example:
  learner --ros-args --params-file config/hilc.yaml -p ilc.setting:=refilc_l+trqilc_l"""


def latched_qos() -> Any:
    """RELIABLE + TRANSIENT_LOCAL, depth 1: the newest message reaches late joiners."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=1,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def make_node() -> Any:
    """Build the learner node (rclpy must be initialized)."""
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray, String

    from .messages import pack_feedforward
    from .node_support import declare_common, declare_config

    class LearnerNode(Node):  # type: ignore[misc]
        """The learner on the node graph (see the module docstring)."""

        def __init__(self) -> None:
            super().__init__(NODE_NAME)
            common = declare_common(self)
            params = declare_config(self, LearnerParams)
            logger = self.get_logger()
            self.session = LearnerSession(common, params, log=logger.info)
            self._pub = self.create_publisher(Float64MultiArray, NEXT_TRIAL_TOPIC, latched_qos())
            self.create_subscription(String, TRIAL_RECORDED_TOPIC, self._on_recorded, latched_qos())
            self._publish(self.session.feedforward())

        def _publish(self, ff: Feedforward) -> None:
            self._pub.publish(pack_feedforward(ff))
            self.get_logger().info(f"published the arrays of trial {ff.trial_id}")

        def _on_recorded(self, msg: String) -> None:
            bag = msg.data
            session = self.session
            logger = self.get_logger()
            if session.already_processed(bag):
                logger.info(f"already learned from {bag}; ignored")
                return
            awaited = session.next_trial_id
            try:
                step = session.process(bag)
            except (BagError, ValueError, OSError) as exc:
                logger.error(
                    f"cannot learn from {bag}: {exc}. State unchanged (still awaiting trial "
                    f"{awaited}), nothing published; the bag is kept."
                )
                return
            except Exception:
                # A bug must not take the learner (and its state) down with it.
                logger.error(
                    f"unexpected error while learning from {bag}; state unchanged (still "
                    f"awaiting trial {awaited}):\n{traceback.format_exc()}"
                )
                return
            logger.info(step.metrics.line())
            self._publish(step.feedforward)

        def close(self) -> None:
            self.session.close()

    return LearnerNode()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the learner node; returns the exit code (2 on an invalid configuration)."""
    from .node_support import run_node

    def build(_args: argparse.Namespace) -> Any:
        try:
            return make_node()
        except ConfigError:
            raise
        except OSError as exc:
            raise ConfigError(f"{NODE_NAME}.state_dir: {exc}") from None

    return run_node(argv, NODE_NAME, DESCRIPTION, EPILOG, build)


if __name__ == "__main__":
    raise SystemExit(main())
