"""Message adapters: arrays <-> standard ROS 2 messages (docs/PROTOCOL.md).

The only module that knows message layouts. Everything here converts; nothing computes.

* ``/hilc/next_trial`` (``std_msgs/Float64MultiArray``): a ``[signal, joint, sample]``
  array, signal 0 the motor reference ``qmd_bar`` [rad], signal 1 the feedforward torque
  ``tau_ff`` [N m]; ``layout.dim[0].label`` is ``trial=<id>``.
* ``/hilc/torque_command`` (``std_msgs/Float64MultiArray``): one torque per joint [N m];
  in lockstep ``layout.dim[0].label`` is ``sample=<k>``, the encoder sample it answers.
* Stamps: sample k is stamped ``k * dt`` exactly, in integer nanoseconds.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from hilc_core.ilc import Feedforward
from numpy.typing import NDArray
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

TRIAL_LABEL = "trial="
SAMPLE_LABEL = "sample="


class MessageError(ValueError):
    """A message does not have the layout this protocol expects."""


def sample_period_ns(dt: float) -> int:
    """The sample period in integer nanoseconds (stamps are exact multiples of it)."""
    return round(dt * 1e9)


def stamp_of(k: int, period_ns: int) -> Time:
    """The stamp of sample ``k``."""
    ns = k * period_ns
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def sample_of(stamp: Time, period_ns: int) -> int:
    """The sample index of a stamp; raises MessageError if it is not on the sample grid."""
    return sample_of_ns(stamp.sec * 1_000_000_000 + stamp.nanosec, period_ns)


def sample_of_ns(ns: int, period_ns: int) -> int:
    """The sample index of a stamp in nanoseconds; MessageError if off the sample grid."""
    k, rest = divmod(ns, period_ns)
    if rest:
        sec, nsec = divmod(ns, 1_000_000_000)
        raise MessageError(
            f"stamp {sec}.{nsec:09d} s: expected a multiple of the sample "
            f"period {period_ns} ns, got a remainder of {rest} ns"
        )
    return int(k)


def pack_feedforward(ff: Feedforward) -> Float64MultiArray:
    """``/hilc/next_trial`` message of a trial's arrays."""
    n_joints, n = ff.motor_reference.shape
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=f"{TRIAL_LABEL}{ff.trial_id}", size=2, stride=2 * n_joints * n),
        MultiArrayDimension(label="joint", size=n_joints, stride=n_joints * n),
        MultiArrayDimension(label="sample", size=n, stride=n),
    ]
    msg.layout.data_offset = 0
    msg.data = np.concatenate([ff.motor_reference.ravel(), ff.torque.ravel()]).tolist()
    return msg


def unpack_feedforward(
    msg: Float64MultiArray, n_joints: int | None = None, n_samples: int | None = None
) -> Feedforward:
    """A trial's arrays from a ``/hilc/next_trial`` message.

    Raises
    ------
    MessageError
        If the layout, the sizes (when given) or the values are not as expected.
    """
    dims = list(msg.layout.dim)
    labels = [d.label for d in dims]
    if len(dims) != 3 or not labels[0].startswith(TRIAL_LABEL) or labels[1:] != ["joint", "sample"]:
        raise MessageError(
            f"next_trial: expected dims ['trial=<id>', 'joint', 'sample'], got {labels}"
        )
    try:
        trial_id = int(labels[0][len(TRIAL_LABEL) :])
    except ValueError:
        raise MessageError(f"next_trial: expected 'trial=<integer>', got {labels[0]!r}") from None
    signals, joints, samples = (d.size for d in dims)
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
    """A preallocated ``/hilc/torque_command`` message for ``n_joints`` joints."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label="joint", size=n_joints, stride=n_joints)]
    msg.data = [0.0] * n_joints
    return msg


def set_torque(msg: Float64MultiArray, torque: NDArray[np.float64], sample: int | None) -> None:
    """Fill a torque message in place; ``sample`` labels the answered encoder sample."""
    msg.data = torque.tolist()
    msg.layout.dim[0].label = "joint" if sample is None else f"{SAMPLE_LABEL}{sample}"


def answered_sample(msg: Float64MultiArray) -> int | None:
    """The encoder sample a torque command answers, or None for a plain command."""
    if not msg.layout.dim:
        return None
    label = msg.layout.dim[0].label
    if not label.startswith(SAMPLE_LABEL):
        return None
    try:
        return int(label[len(SAMPLE_LABEL) :])
    except ValueError:
        return None
