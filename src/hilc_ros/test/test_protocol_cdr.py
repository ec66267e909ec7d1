"""The serialized fast paths agree with rclpy's own (de)serialization."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hilc_ros.protocol import cdr
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

pytestmark = pytest.mark.ros


def test_self_check_passes_on_this_middleware() -> None:
    cdr.self_check()


@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize(("velocities", "efforts"), [(True, False), (False, True), (True, True)])
def test_joint_state_template_round_trips(n: int, velocities: bool, efforts: bool) -> None:
    rng = np.random.default_rng(n)
    names = [f"j{i}/motor" for i in range(n)]
    template = cdr.JointStateTemplate(names, velocities=velocities, efforts=efforts)
    for _ in range(20):
        ns = int(rng.integers(0, 10**12))
        pos = rng.standard_normal(n).tolist()
        vel = (1e3 * rng.standard_normal(n)).tolist() if velocities else []
        eff = rng.standard_normal(n).tolist() if efforts else []
        msg = deserialize_message(template.render(ns, pos, vel, eff), JointState)
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == ns
        assert list(msg.name) == names
        assert list(msg.position) == pos  # bit for bit
        assert list(msg.velocity) == vel
        assert list(msg.effort) == eff
        # and the parser reads back what rclpy writes (efforts after the positions)
        ref = JointState(name=names, position=pos, effort=eff)
        ref.header.stamp.sec, ref.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        assert cdr.parse_joint_state(serialize_message(ref)) == (ns, pos)


@pytest.mark.parametrize(
    ("labels", "values"),
    [
        (["sample=0"], [0.25]),
        (["sample=4299"], [1.0, -2.0, math.inf]),
        (["joint", "extra"], [math.nan]),
        ([], []),
        (["x" * 13], list(np.linspace(-1, 1, 7))),
    ],
)
def test_float64_multiarray_parser_and_serializer(labels: list[str], values: list[float]) -> None:
    msg = Float64MultiArray(data=values)
    msg.layout.dim = [MultiArrayDimension(label=lab, size=len(values), stride=1) for lab in labels]
    label, got = cdr.parse_float64_multiarray(serialize_message(msg))
    assert label == (labels[0] if labels else "")
    assert np.array_equal(np.array(got), np.array(values), equal_nan=True)
    if len(labels) <= 1:
        back = deserialize_message(
            cdr.serialize_float64_multiarray(label, values), Float64MultiArray
        )
        assert np.array_equal(np.array(back.data), np.array(values), equal_nan=True)
        assert (back.layout.dim[0].label if back.layout.dim else "") == label


@pytest.mark.parametrize(
    "data", [b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00\x01\x00\x00\x00\xff\xff", b"\x07\x00xx"]
)
def test_malformed_bytes_are_a_value_error(data: bytes) -> None:
    with pytest.raises(ValueError, match=r"Float64MultiArray|CDR"):
        cdr.parse_float64_multiarray(data)


@pytest.mark.parametrize(
    ("frame_id", "names", "positions"),
    [
        ("", [], []),
        ("", ["joint1"], [0.5]),
        ("w", ["a", "bc", "def", "ghij"], [1.0, -2.0, 3.5, 1e-300]),
        ("world_frame", [], [math.pi, -math.e]),
        ("xyz", ["motor/joint1", "motor/joint2"], [0.0, -0.0]),
    ],
)
def test_joint_state_parser_reads_what_rclpy_writes(
    frame_id: str, names: list[str], positions: list[float]
) -> None:
    msg = JointState(name=names, position=positions)
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = 4299, 999_999_999
    data = serialize_message(msg)
    ns = 4299 * 1_000_000_000 + 999_999_999
    assert cdr.parse_joint_state_named(data) == (ns, names, positions)
    assert cdr.parse_joint_state(data) == (ns, positions)


def test_joint_state_parser_refuses_truncated_bytes() -> None:
    msg = JointState(name=["joint1"], position=[0.5])
    data = serialize_message(msg)
    # the CDR ends with the (empty) velocity and effort sequences' counts after the
    # position; rclpy's buffer may run past that end
    end = data.index(struct.pack("<d", 0.5)) + 8 + 4 + 4
    for cut in (3, 11, 20, end - 28, end - 9, end - 1):
        with pytest.raises(ValueError, match=r"JointState|CDR"):
            cdr.parse_joint_state_named(data[:cut])
    assert cdr.parse_joint_state_named(data[:end]) == (0, ["joint1"], [0.5])
