"""Serialized (CDR) fast paths of the per-sample messages, for the 1 kHz hot paths.

rclpy converts every message between Python objects and C structures on publish and
take; for the small messages of the sample loop that conversion costs more than the
simulation step or the control law (about 19 us per JointState publish and 26 us per
Float64MultiArray take on the development machine, against 5 us and 3 us serialized).
These helpers build and parse the messages' serialized form directly:

* :class:`JointStateTemplate`: a message serialized once by
  rclpy with sentinel values, whose stamp and arrays are then patched in place;
* :func:`parse_float64_multiarray` / :func:`serialize_float64_multiarray`;
* :func:`exact`: a message's CDR without the bytes rclpy appends after it (bags);
* :func:`parse_joint_state` (stamp and positions) and :func:`parse_joint_state_named`
  (with the joint names); :func:`joint_state_stamp_ns` (the stamp alone, for a
  recorder).

Every helper is checked against rclpy's own (de)serialization when it is built (the
``self_check`` functions); on any mismatch, or a serialization other than plain CDR, the
callers fall back to ordinary messages.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import Any

from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .errors import MessageError
from .stamps import stamp_ns

_SEC, _NSEC = 0x1A2B3C4D, 0x0F1E2D3C


def _endian(data: bytes) -> str:
    """'<' or '>' for plain CDR (encapsulation 0x0001 / 0x0000); ValueError otherwise."""
    if data[0] != 0 or data[1] not in (0, 1) or len(data) < 4:
        raise ValueError(f"not plain CDR (encapsulation {data[:2].hex()})")
    return "<" if data[1] == 1 else ">"


def _align(offset: int, n: int) -> int:
    """Align ``offset`` (from the buffer start) to ``n`` relative to the CDR payload (byte 4)."""
    return 4 + (offset - 4 + n - 1) // n * n


def _find_once(data: bytes, needle: bytes, what: str) -> int:
    at = data.find(needle)
    if at < 0 or data.find(needle, at + 1) >= 0:
        raise ValueError(f"cannot locate the {what} in the serialized template")
    return at


class JointStateTemplate:
    """A serialized JointState with fixed names whose stamp and arrays change.

    Parameters
    ----------
    names
        Joint names (fixed).
    velocities, efforts
        Also carry a velocity (an effort) array of the same length.
    """

    def __init__(
        self, names: Sequence[str], *, velocities: bool = False, efforts: bool = False
    ) -> None:
        n = len(names)
        self.n = n
        self.velocities = velocities
        self.efforts = efforts
        pos = [1.0e-300 * (i + 3) for i in range(n)]
        vel = [1.0e-290 * (i + 5) for i in range(n)] if velocities else []
        eff = [1.0e-280 * (i + 7) for i in range(n)] if efforts else []
        msg = JointState(name=list(names), position=pos, velocity=vel, effort=eff)
        msg.header.stamp.sec = _SEC
        msg.header.stamp.nanosec = _NSEC
        data = serialize_message(msg)
        e = _endian(data)
        self._e = e
        self._stamp_at = _find_once(data, struct.pack(e + "iI", _SEC, _NSEC), "stamp")
        fmt = f"{e}{n}d"
        self._pos_at = _find_once(data, struct.pack(fmt, *pos), "positions")
        self._vel_at = _find_once(data, struct.pack(fmt, *vel), "velocities") if velocities else 0
        self._eff_at = _find_once(data, struct.pack(fmt, *eff), "efforts") if efforts else 0
        self._buf = bytearray(data)
        self._stamp = struct.Struct(e + "iI")
        self._array = struct.Struct(fmt)
        self.self_check(list(names))

    def render(
        self,
        ns: int,
        position: Sequence[float],
        velocity: Sequence[float] = (),
        effort: Sequence[float] = (),
    ) -> bytes:
        """The serialized message stamped ``ns`` [ns] with these arrays."""
        buf = self._buf
        self._stamp.pack_into(buf, self._stamp_at, ns // 1_000_000_000, ns % 1_000_000_000)
        self._array.pack_into(buf, self._pos_at, *position)
        if self.velocities:
            self._array.pack_into(buf, self._vel_at, *velocity)
        if self.efforts:
            self._array.pack_into(buf, self._eff_at, *effort)
        return bytes(buf)

    def self_check(self, names: list[str]) -> None:
        """Render test values and compare rclpy's deserialization; ValueError on mismatch."""
        pos = [0.125 * (i + 1) - 3.0 for i in range(self.n)]
        vel = [-7.5 * (i + 1) for i in range(self.n)] if self.velocities else []
        eff = [0.375 * (i + 1) for i in range(self.n)] if self.efforts else []
        msg = deserialize_message(self.render(12_345_678_901, pos, vel, eff), JointState)
        ok = (
            msg.header.stamp.sec == 12
            and msg.header.stamp.nanosec == 345_678_901
            and list(msg.name) == names
            and list(msg.position) == pos
            and list(msg.velocity) == vel
            and list(msg.effort) == eff
        )
        if not ok:
            raise ValueError("serialized JointState template does not round-trip")


_U32_LE = struct.Struct("<I")
_U32_BE = struct.Struct(">I")
_ONE_DIM_LE = b"\x00\x01\x00\x00\x01\x00\x00\x00"


def parse_float64_multiarray(data: bytes) -> tuple[str, list[float]]:
    """(label of ``layout.dim[0]`` or "", data) of a serialized std_msgs/Float64MultiArray.

    Raises
    ------
    ValueError
        If the bytes are not a plain-CDR Float64MultiArray.
    """
    if data[:8] == _ONE_DIM_LE:  # the usual command: little endian, one dimension
        try:
            (length,) = _U32_LE.unpack_from(data, 8)
            o = 12 + length
            o += (-o) & 3  # align 4 (the payload starts at byte 4, a multiple of 4)
            (count,) = _U32_LE.unpack_from(data, o + 12)  # after size, stride, data_offset
            o += 16
            o += (4 - o) & 7  # align 8 relative to byte 4
            if o + 8 * count <= len(data):
                return (
                    data[12 : 12 + max(length - 1, 0)].decode(),
                    list(struct.unpack_from(f"<{count}d", data, o)),
                )
        except (struct.error, UnicodeDecodeError):
            pass  # the general parser below reports it
    try:
        e = _endian(data)
        (ndim,) = struct.unpack_from(e + "I", data, 4)
        o = 8
        label = ""
        for i in range(ndim):
            o = _align(o, 4)
            (length,) = struct.unpack_from(e + "I", data, o)
            o += 4
            if i == 0:
                label = data[o : o + max(length - 1, 0)].decode()
            o = _align(o + length, 4) + 8  # size, stride
        o = _align(o, 4) + 4  # data_offset
        o = _align(o, 4)
        (count,) = struct.unpack_from(e + "I", data, o)
        o += 4
        if count == 0:
            return label, []
        o = _align(o, 8)
        if o + 8 * count > len(data):
            raise ValueError("truncated data")
        return label, list(struct.unpack_from(f"{e}{count}d", data, o))
    except (struct.error, UnicodeDecodeError, IndexError) as exc:
        raise ValueError(f"not a serialized Float64MultiArray ({exc})") from None


def serialize_float64_multiarray(label: str, values: Sequence[float]) -> bytes:
    """A little-endian CDR std_msgs/Float64MultiArray with one dimension labelled ``label``."""
    n = len(values)
    raw = label.encode()
    out = bytearray(b"\x00\x01\x00\x00")
    out += struct.pack("<II", 1, len(raw) + 1) + raw + b"\x00"
    out += b"\x00" * (_align(len(out), 4) - len(out))
    out += struct.pack("<III", n, n, 0)  # size, stride, data_offset
    out += struct.pack("<I", n)
    if n:
        out += b"\x00" * (_align(len(out), 8) - len(out))
        out += struct.pack(f"<{n}d", *values)
    return bytes(out)


def parse_joint_state(data: bytes) -> tuple[int, list[float]]:
    """(stamp [ns], positions) of a serialized sensor_msgs/JointState.

    Raises
    ------
    ValueError
        If the bytes are not a plain-CDR JointState.
    """
    ns, _names, _at, arrays = _walk_joint_state(data, names=False)
    return ns, arrays[0]


def parse_joint_state_named(data: bytes) -> tuple[int, list[str], list[float]]:
    """(stamp [ns], joint names, positions) of a serialized sensor_msgs/JointState.

    Raises
    ------
    ValueError
        If the bytes are not a plain-CDR JointState.
    """
    ns, found, _at, arrays = _walk_joint_state(data, names=True)
    return ns, found, arrays[0]


def _walk_joint_state(
    data: bytes, names: bool
) -> tuple[int, list[str], tuple[int, int], list[list[float]]]:
    """(stamp [ns], names if ``names``, the name sequence's byte range, [position,
    velocity, effort]) of a serialized JointState: its one reader."""
    try:
        e = _endian(data)
        sec, nsec = struct.unpack_from(e + "iI", data, 4)
        o = 12
        (length,) = struct.unpack_from(e + "I", data, o)  # header.frame_id
        o = _align(o + 4 + length, 4)
        start = o
        (n_names,) = struct.unpack_from(e + "I", data, o)
        o += 4
        found: list[str] = []
        for _ in range(n_names):
            o = _align(o, 4)
            (length,) = struct.unpack_from(e + "I", data, o)
            o += 4
            if names:
                found.append(data[o : o + max(length - 1, 0)].decode())
            o += length
        at = (start, o)
        arrays: list[list[float]] = []
        for _ in range(3):
            o = _align(o, 4)
            (count,) = struct.unpack_from(e + "I", data, o)
            o += 4
            values: list[float] = []
            if count:
                o = _align(o, 8)
                values = list(struct.unpack_from(f"{e}{count}d", data, o))
                o += 8 * count
            arrays.append(values)
        return sec * 1_000_000_000 + nsec, found, at, arrays
    except (struct.error, IndexError, UnicodeDecodeError) as exc:
        raise ValueError(f"not a serialized JointState ({exc})") from None


class JointStateArrays:
    """A serialized JointState read in one pass: stamp, where its names are, every array.

    A drive's JointState carries the same names in every message; the hot path compares
    their bytes (:attr:`names_bytes`) with the ones it resolved the mapping against
    instead of decoding the strings at every sample.

    Attributes
    ----------
    stamp_ns
        ``header.stamp`` [ns].
    names_bytes
        The CDR of the ``name`` sequence (count and strings).
    position, velocity, effort
        The arrays (empty where the message has none).

    Raises
    ------
    ValueError
        If the bytes are not a plain-CDR JointState.
    """

    __slots__ = ("effort", "names_bytes", "position", "stamp_ns", "velocity")

    def __init__(self, data: bytes) -> None:
        self.stamp_ns, _names, (start, end), arrays = _walk_joint_state(data, names=False)
        self.names_bytes = data[start:end]
        self.position, self.velocity, self.effort = arrays

    def field(self, name: str) -> list[float]:
        """One of the arrays by its field name (``position``, ``velocity``, ``effort``)."""
        values: list[float] = getattr(self, name)
        return values

    @staticmethod
    def names_of(data: bytes) -> list[str]:
        """The joint names of a serialized JointState (decoded: off the hot path)."""
        return _walk_joint_state(data, names=True)[1]


def joint_state_stamp_ns(raw: bytes | memoryview) -> int:
    """``header.stamp`` [ns] of a serialized ``sensor_msgs/JointState``, without decoding it.

    The header is the message's first field, so the stamp (int32 sec, uint32 nanosec) sits
    right after the 4-byte CDR encapsulation header; reading 8 bytes costs far less than
    deserializing the message, which matters at several thousand messages per second.
    Unknown encapsulations are deserialized instead.
    """
    if len(raw) >= 12 and raw[0] == 0 and raw[1] in (0, 1):
        sec, nanosec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
        return stamp_ns(sec, nanosec)
    msg = deserialize_message(bytes(raw), JointState)
    return stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)


def _sequence_end(data: bytes, e: str, o: int, size: int) -> int:
    """The offset after a CDR sequence of ``size``-byte primitives starting at ``o``."""
    o = _align(o, 4)
    (count,) = struct.unpack_from(e + "I", data, o)
    o += 4
    if count:
        o = _align(o, size) + size * count
    return o


def _strings_end(data: bytes, e: str, o: int, count: int) -> int:
    for _ in range(count):
        o = _align(o, 4)
        (length,) = struct.unpack_from(e + "I", data, o)
        o += 4 + length
    return o


def _joint_state_end(data: bytes, e: str) -> int:
    # One function, no helpers: the recorder calls it for every sample it stores.
    u32 = _U32_LE.unpack_from if e == "<" else _U32_BE.unpack_from
    o = 12  # after the encapsulation and header.stamp; offsets relative to the buffer
    (length,) = u32(data, o)  # header.frame_id
    o += 4 + length
    o += (-o) & 3
    (count,) = u32(data, o)
    o += 4
    for _ in range(count):  # name[]
        o += (-o) & 3
        (length,) = u32(data, o)
        o += 4 + length
    for _ in range(3):  # position, velocity, effort
        o += (-o) & 3
        (count,) = u32(data, o)
        o += 4
        if count:
            o += (4 - o) & 7  # align 8 relative to the payload at byte 4
            o += 8 * count
    return int(o)


def _float64_multiarray_end(data: bytes, e: str) -> int:
    (ndim,) = struct.unpack_from(e + "I", data, 4)
    o = 8
    for _ in range(ndim):
        o = _strings_end(data, e, o, 1)
        o = _align(o, 4) + 8  # size, stride
    o = _align(o, 4) + 4  # data_offset
    return _sequence_end(data, e, o, 8)


#: The end of the CDR of each message type the recorder writes, from its start.
_ENDS: dict[str, Callable[[bytes, str], int]] = {
    "sensor_msgs/msg/JointState": _joint_state_end,
    "std_msgs/msg/Float64MultiArray": _float64_multiarray_end,
    "std_msgs/msg/UInt32": lambda data, e: 8,
    "std_msgs/msg/String": lambda data, e: _strings_end(data, e, 4, 1),
}


def exact(data: bytes | memoryview, msgtype: str) -> bytes | memoryview:
    """The CDR of a message without the bytes rclpy appends after it.

    rclpy's ``serialize_message`` (and so what a subscription with ``raw=True`` receives
    from an rclpy publisher) can end a JointState with bytes beyond its CDR (8 after a
    60-byte message); rosbags' typestore refuses such a message ("CDR message size
    mismatch"), mcap_ros2 and rclpy ignore them. This cuts the message at the end of its
    last field. Types it does not know, and bytes it cannot walk, are returned unchanged.
    """
    end_of = _ENDS.get(msgtype)
    if end_of is None or len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        return data
    raw = bytes(data)
    try:
        end = end_of(raw, "<" if raw[1] == 1 else ">")
    except struct.error:
        return data
    return data[:end] if end < len(raw) else data


#: rclpy's (pybind11's) words for a conversion into Python objects that failed.
_CONVERSION_FAILURES = ("Unable to convert", "Unable to cast")


def deserialize(raw: bytes, msg_type: Any) -> Any:
    """``rclpy.serialization.deserialize_message``, surviving a failed conversion.

    The conversion of a message into Python objects runs Python code (the message's
    constructor); an exception raised there (a signal handler's, seen at shutdown) comes
    out of pybind11 as a TypeError "Unable to convert function return value". The bytes
    are still in hand, so the conversion is tried once more before giving up.

    Raises
    ------
    MessageError
        If the bytes are not a message of ``msg_type``.
    """
    for attempt in range(2):
        try:
            return deserialize_message(bytes(raw), msg_type)
        except (TypeError, RuntimeError) as exc:
            if attempt or not str(exc).startswith(_CONVERSION_FAILURES):
                raise MessageError(
                    f"cannot decode a {msg_type.__name__} ({type(exc).__name__}: {exc})"
                ) from None
    raise AssertionError("unreachable")


def self_check() -> None:
    """Compare the parsers and the serializer with rclpy; ValueError on any mismatch."""
    for label, values in (("sample=12", [0.5]), ("", []), ("joint", [1.0, -2.0, 3.5])):
        msg = Float64MultiArray(data=values)
        if label or values:
            msg.layout.dim = [MultiArrayDimension(label=label, size=len(values), stride=1)]
        if parse_float64_multiarray(serialize_message(msg)) != (label, values):
            raise ValueError("Float64MultiArray parser disagrees with rclpy")
        back = deserialize_message(serialize_float64_multiarray(label, values), Float64MultiArray)
        if (
            list(back.data) != values
            or (back.layout.dim[0].label if back.layout.dim else "") != label
        ):
            raise ValueError("Float64MultiArray serializer disagrees with rclpy")
    js = JointState(name=["a", "bcde"], position=[1.5, -2.25])
    js.header.stamp.sec, js.header.stamp.nanosec = 4, 5
    js.header.frame_id = "xyz"
    data = serialize_message(js)
    full = JointState(name=["m", "l"], position=[1.0, 2.0], velocity=[3.0, 4.0], effort=[5.0, 6.0])
    full.header.stamp.sec, full.header.stamp.nanosec = 7, 8
    read = JointStateArrays(serialize_message(full))
    if (
        read.stamp_ns != 7_000_000_008
        or (read.position, read.velocity, read.effort) != ([1.0, 2.0], [3.0, 4.0], [5.0, 6.0])
        or JointStateArrays.names_of(serialize_message(full)) != ["m", "l"]
    ):
        raise ValueError("JointState array reader disagrees with rclpy")
    if parse_joint_state(data) != (4_000_000_005, [1.5, -2.25]) or parse_joint_state_named(
        data
    ) != (4_000_000_005, ["a", "bcde"], [1.5, -2.25]):
        raise ValueError("JointState parser disagrees with rclpy")


def usable(warn: Callable[[str], object] | None = None) -> bool:
    """Whether the serialized helpers agree with rclpy here (:func:`self_check`).

    Parameters
    ----------
    warn
        Told why not (a logger's ``warning``), if given.
    """
    try:
        self_check()
    except ValueError as exc:
        if warn is not None:
            warn(f"serialized fast path off ({exc}); using messages")
        return False
    return True


__all__ = [
    "JointStateArrays",
    "JointStateTemplate",
    "deserialize",
    "exact",
    "joint_state_stamp_ns",
    "parse_float64_multiarray",
    "parse_joint_state",
    "parse_joint_state_named",
    "self_check",
    "serialize_float64_multiarray",
    "usable",
]
