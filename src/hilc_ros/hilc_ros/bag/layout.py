"""What a trial bag holds: its directory, its topics, its custom metadata.

One rosbag2 directory per trial, ``<output_dir>/trial_<id:03d>``, MCAP storage, metadata
version 9. Topics are recorded under their resolved names (``/joint_sim/motor_encoder``,
or ``/rig1/joint_sim/motor_encoder`` for a graph in namespace ``/rig1``); a reader finds
each protocol topic by its relative name under the bag's namespace (custom data
``hilc.namespace``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from ..protocol import names

#: Topics every trial bag records (ground truth is optional).
RECORDED_TOPICS: tuple[str, ...] = (
    names.MOTOR_ENCODER,
    names.LOAD_ENCODER,
    names.TORQUE_COMMAND,
    names.TRIAL_DONE,
    names.NEXT_TRIAL,
)
#: The per-sample signals a trial needs, each with one message per sample.
SAMPLE_TOPICS: tuple[str, ...] = (names.MOTOR_ENCODER, names.LOAD_ENCODER, names.TORQUE_COMMAND)

#: Keys of the bag's custom data (all values are strings, as rosbag2 requires).
KEY_TRIAL_ID = "hilc.trial_id"
KEY_DT = "hilc.dt"
KEY_N_SAMPLES = "hilc.n_samples"
KEY_JOINT_NAMES = "hilc.joint_names"
KEY_NAMESPACE = "hilc.namespace"
KEY_CLOSED_BY = "hilc.closed_by"
KEY_MISSING = "hilc.missing"
#: ``drive`` for a bag of a robot's drive (its own topics and stamps); absent: joint_sim's.
KEY_INTERFACE = "hilc.interface"
#: The drive's mapping (``drive`` of the ``/**`` section) as JSON, in a drive's bag.
KEY_DRIVE = "hilc.drive"
#: SHA-256 (hex) of the bag's storage file, written on close and verified by the reader.
KEY_SHA256 = "hilc.sha256"


def bag_path(output_dir: str | Path, trial_id: int) -> Path:
    """The bag directory of a trial: ``<output_dir>/trial_<id:03d>``."""
    return Path(output_dir) / f"trial_{trial_id:03d}"


def resolve(namespace: str, topic: str) -> str:
    """The resolved name of a relative protocol topic in ``namespace`` (``/`` or ``/rig1``)."""
    if topic.startswith("/"):
        return topic
    return f"{namespace.rstrip('/')}/{topic}"


def trial_custom_data(
    trial_id: int, dt: float, n_samples: int, joint_names: Sequence[str], namespace: str = "/"
) -> dict[str, str]:
    """The ``hilc.*`` custom data of a trial bag."""
    return {
        KEY_TRIAL_ID: str(trial_id),
        KEY_DT: repr(float(dt)),
        KEY_N_SAMPLES: str(n_samples),
        KEY_JOINT_NAMES: json.dumps(list(joint_names)),
        KEY_NAMESPACE: namespace,
    }


__all__ = [
    "KEY_CLOSED_BY",
    "KEY_DRIVE",
    "KEY_DT",
    "KEY_INTERFACE",
    "KEY_JOINT_NAMES",
    "KEY_MISSING",
    "KEY_NAMESPACE",
    "KEY_N_SAMPLES",
    "KEY_SHA256",
    "KEY_TRIAL_ID",
    "RECORDED_TOPICS",
    "SAMPLE_TOPICS",
    "bag_path",
    "resolve",
    "trial_custom_data",
]
