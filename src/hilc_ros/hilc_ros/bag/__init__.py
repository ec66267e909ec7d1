"""Trial bags: one rosbag2 directory per trial (MCAP, metadata version 9), written and read.

* :mod:`.layout`: the directory, the recorded topics, the custom metadata;
* :mod:`.writer`: the recorder's :class:`TrialBagWriter`, and :func:`write_trial`;
* :mod:`.reader`: :func:`read_trial`, every signal aligned by sample index.
"""

from .errors import BagError
from .layout import (
    KEY_CLOSED_BY,
    KEY_DT,
    KEY_JOINT_NAMES,
    KEY_MISSING,
    KEY_N_SAMPLES,
    KEY_NAMESPACE,
    KEY_TRIAL_ID,
    RECORDED_TOPICS,
    SAMPLE_TOPICS,
    bag_path,
    resolve,
    trial_custom_data,
)
from .reader import AlignmentReport, RecordedTrial, TopicAlignment, read_metadata, read_trial
from .writer import (
    TrialBagWriter,
    encoder_cdr,
    feedforward_cdr,
    ground_truth_cdr,
    torque_cdr,
    trial_done_cdr,
    trial_done_stamp_ns,
    write_trial,
)

__all__ = [
    "KEY_CLOSED_BY",
    "KEY_DT",
    "KEY_JOINT_NAMES",
    "KEY_MISSING",
    "KEY_NAMESPACE",
    "KEY_N_SAMPLES",
    "KEY_TRIAL_ID",
    "RECORDED_TOPICS",
    "SAMPLE_TOPICS",
    "AlignmentReport",
    "BagError",
    "RecordedTrial",
    "TopicAlignment",
    "TrialBagWriter",
    "bag_path",
    "encoder_cdr",
    "feedforward_cdr",
    "ground_truth_cdr",
    "read_metadata",
    "read_trial",
    "resolve",
    "torque_cdr",
    "trial_custom_data",
    "trial_done_cdr",
    "trial_done_stamp_ns",
    "write_trial",
]
