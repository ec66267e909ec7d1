"""Message adapters: arrays <-> the protocol's standard ROS 2 messages.

Everything here converts; nothing computes. The serialized fast paths of the per-sample
messages are in :mod:`hilc_ros.protocol.cdr`; both agree (tested).

* ``learner/next_trial`` (``std_msgs/Float64MultiArray``): a ``[signal, joint, sample]``
  array, signal 0 the motor reference ``qmd_bar`` [rad], signal 1 the feedforward torque
  ``tau_ff`` [N m]; ``layout.dim[0].label`` is ``trial=<id>``.
* ``controller/torque_command`` (``std_msgs/Float64MultiArray``, as ros2_control's
  effort controllers take it): one torque per joint [N m]; ``layout.dim[0].label`` is
  ``sample=<k>``, the encoder sample it answers, or ``joint`` for a command that answers
  none.
* Encoders (``sensor_msgs/JointState``): names ``<joint>/motor`` or ``<joint>/load``,
  positions [rad], stamped with the sample (:mod:`hilc_ros.protocol.stamps`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from hilc_core.ilc import Feedforward
from hilc_core.types import FloatArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from . import labels
from .errors import MessageError
from .stamps import stamp_of


def pack_feedforward(ff: Feedforward, token: labels.RunToken | None = None) -> Float64MultiArray:
    """The ``learner/next_trial`` message of a trial's arrays, signed with ``token``."""
    n_joints, n = ff.motor_reference.shape
    text = labels.label(labels.TRIAL, ff.trial_id)
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(
            label=text if token is None else token.sign(text), size=2, stride=2 * n_joints * n
        ),
        MultiArrayDimension(label="joint", size=n_joints, stride=n_joints * n),
        MultiArrayDimension(label="sample", size=n, stride=n),
    ]
    msg.layout.data_offset = 0
    msg.data = np.concatenate([ff.motor_reference.ravel(), ff.torque.ravel()]).tolist()
    return msg


def feedforward_trial_id(msg: Float64MultiArray, token: labels.RunToken | None = None) -> int:
    """The trial id of a ``learner/next_trial`` message, its layout checked, its data not.

    Raises
    ------
    MessageError
        If the layout is not the protocol's, or the label lacks ``token`` (a stranger's).
    """
    dims = list(msg.layout.dim)
    names = [d.label for d in dims]
    if len(dims) != 3 or names[1:] != ["joint", "sample"]:
        raise MessageError(
            f"next_trial: expected dims ['trial=<id>', 'joint', 'sample'], got {names}"
        )
    if token is not None and not token.accepts(names[0]):
        raise MessageError(
            f"next_trial: expected the label to end with this run's {labels.RUN}=<token>, "
            f"got {names[0]!r} (not this run's learner)"
        )
    return labels.required(names[0], labels.TRIAL, "next_trial")


def unpack_feedforward(
    msg: Float64MultiArray,
    n_joints: int | None = None,
    n_samples: int | None = None,
    token: labels.RunToken | None = None,
) -> Feedforward:
    """A trial's arrays from a ``learner/next_trial`` message.

    Raises
    ------
    MessageError
        If the layout, the sizes (when given) or the values are not as expected, or the
        label lacks ``token`` (when given).
    """
    trial_id = feedforward_trial_id(msg, token)
    signals, joints, samples = (d.size for d in msg.layout.dim)
    if signals != 2:
        raise MessageError(f"next_trial: expected 2 signals, got {signals}")
    if n_joints is not None and joints != n_joints:
        raise MessageError(f"next_trial {trial_id}: expected {n_joints} joint(s), got {joints}")
    if n_samples is not None and samples != n_samples:
        raise MessageError(
            f"next_trial {trial_id}: expected {n_samples} samples per trial, got {samples}"
        )
    data = np.asarray(msg.data, dtype=float)
    if data.size != 2 * joints * samples or msg.layout.data_offset != 0:
        raise MessageError(
            f"next_trial {trial_id}: expected {2 * joints * samples} values at offset 0, "
            f"got {data.size} at offset {msg.layout.data_offset}"
        )
    if not np.all(np.isfinite(data)):
        raise MessageError(f"next_trial {trial_id}: expected finite values, got NaN or inf")
    arrays = data.reshape(2, joints, samples)
    return Feedforward(trial_id, arrays[0].copy(), arrays[1].copy())


def torque_message(n_joints: int) -> Float64MultiArray:
    """A preallocated ``controller/torque_command`` message for ``n_joints`` joints."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=labels.PLAIN, size=n_joints, stride=n_joints)]
    msg.data = [0.0] * n_joints
    return msg


def command_label_of(sample: int | None, trial_id: int | None = None) -> str:
    """The label of a torque command: ``sample=<k> trial=<id>`` (the trial whose arrays
    computed it, when there are any), or :data:`labels.PLAIN` when it answers no sample."""
    if sample is None:
        return labels.PLAIN
    if trial_id is None:
        return labels.label(labels.SAMPLE, sample)
    return labels.label(labels.SAMPLE, sample, trial=str(trial_id))


def set_torque(msg: Float64MultiArray, torque: FloatArray, label: str) -> None:
    """Fill a torque command in place, labelled ``label`` (:func:`command_label_of`)."""
    msg.data = torque.tolist()
    msg.layout.dim[0].label = label


def command_label(msg: Float64MultiArray) -> str:
    """The label of a torque command ("" without dimensions)."""
    return msg.layout.dim[0].label if msg.layout.dim else ""


def answered_sample(msg: Float64MultiArray) -> int | None:
    """The encoder sample a torque command answers, or None for a plain command."""
    return labels.value(command_label(msg), labels.SAMPLE)


def encoder_message(
    k: int,
    positions: Sequence[float] | FloatArray,
    names: Sequence[str],
    period_ns: int,
    efforts: Sequence[float] | FloatArray | None = None,
) -> JointState:
    """An encoder (``sensor_msgs/JointState``) message of sample ``k``.

    ``efforts`` (motor side): the torque applied over the interval that ends at sample k
    [N m] (docs/PROTOCOL.md#applied-torque).
    """
    msg = JointState()
    msg.header.stamp = stamp_of(k, period_ns)
    msg.name = list(names)
    msg.position = [float(x) for x in positions]
    if efforts is not None:
        msg.effort = [float(x) for x in efforts]
    return msg


__all__ = [
    "answered_sample",
    "command_label",
    "command_label_of",
    "encoder_message",
    "feedforward_trial_id",
    "pack_feedforward",
    "set_torque",
    "torque_message",
    "unpack_feedforward",
]
