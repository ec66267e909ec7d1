"""Torque-limit clipping reaches the learner's metrics (issue 15): the node path counts it.

A trial run offline with a limit below what the move needs, written as the recorder
writes it, and learned from by the learner session: the metrics count exactly the
samples whose applied torque sits at the configured limit, as the offline runner does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hilc_core.controller import make_controller
from hilc_core.runner import run_trial
from hilc_ros.bag import write_trial
from hilc_ros.learner import LearnerParams
from hilc_ros.learner.session import LearnerSession

from hilc_core import CommonParams, FeedbackParams, ILCParams, LinearPlant, TrajectoryParams

SHORT = TrajectoryParams(duration=0.6, move_starts=(0.05,), move_distances=(0.1,))


def test_clipped_samples_are_counted_in_the_metrics(tmp_path: Path) -> None:
    common = CommonParams(trajectory=SHORT, feedback=FeedbackParams(torque_limit=(0.2,)))
    params = LearnerParams(
        state_dir=str(tmp_path / "state"), ilc=ILCParams(start_ramp=0.04, extension=300)
    )
    session = LearnerSession(common, params, log=lambda _text: None)
    try:
        record = run_trial(
            LinearPlant(common.model, common.dt),
            make_controller(common.feedback, common.dt),
            session.feedforward(),
        )
        clipped = int(record.torque_limited.sum())
        assert clipped > 0
        assert clipped == int(np.sum(np.abs(record.data.torque) >= 0.2))
        bag = write_trial(
            tmp_path / "trial_0",
            record.data,
            record.feedforward,
            common.dt,
            common.joint_names,
            true_motor=record.true_load,
            true_load=record.true_load,
        )
        step = session.process(bag)
    finally:
        session.close()
    assert step.metrics.counts["torque_limited"] == clipped
