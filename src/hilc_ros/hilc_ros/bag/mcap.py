"""The MCAP storage of a trial bag: written as a stream that a crash leaves readable.

rosbags' MCAP writer keeps 1 MiB chunks in memory and writes the summary only on close,
with a chunk CRC of 0: a recorder killed mid-trial leaves a 0-byte file, and a byte
flipped inside a chunk goes unnoticed. :class:`McapStream` writes the same format
(https://mcap.dev/spec, profile ``ros2``, as rosbag2's MCAP storage does) so that:

* the header, the schemas and the channels are on disk before the first message;
* messages go into small chunks (:data:`CHUNK_BYTES`, :data:`CHUNK_AGE_S`), each
  written with its CRC-32 and message indexes and flushed to the kernel at once: a
  SIGKILL loses at most the chunk being filled;
* the file's SHA-256 is computed as it is written (:attr:`McapStream.sha256`), for the
  bag's metadata;
* each channel's metadata holds ``offered_qos_profiles`` and ``topic_type_hash``, the two
  keys rosbag2 Jazzy writes.

:func:`scan` reads any file of this format front to back without its summary: what a
crash left, every complete chunk, its CRC checked.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import math
import os
import struct
import time
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from .errors import BagError

MAGIC = b"\x89MCAP0\r\n"
#: A chunk is written once it holds this many bytes [B]: about 200 lockstep samples of a
#: joint, a fraction of a second of real time.
CHUNK_BYTES = 64 * 1024
#: ... or once its first message is this old [s], so that a slow trial loses little too.
CHUNK_AGE_S = 0.2

_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_CHUNK, _MESSAGE_INDEX, _CHUNK_INDEX, _STATISTICS = 0x06, 0x07, 0x08, 0x0B
_METADATA, _METADATA_INDEX, _SUMMARY_OFFSET, _DATA_END = 0x0C, 0x0D, 0x0E, 0x0F


def _string(value: str) -> bytes:
    raw = value.encode()
    return struct.pack("<I", len(raw)) + raw


def _map(items: Mapping[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in items.items())
    return struct.pack("<I", len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


@dataclass
class _Chunk:
    start: int = 2**64 - 1
    end: int = 0
    data: io.BytesIO = None  # type: ignore[assignment]
    index: dict[int, list[tuple[int, int]]] = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.data = io.BytesIO()
        self.index = {}


class McapStream:
    """One MCAP file written as a stream (see the module docstring).

    Parameters
    ----------
    path
        The file to create (it must not exist).
    library
        The header's library field.
    chunk_bytes
        Chunk size that triggers a write [B].
    chunk_age_s
        Age of a chunk's first message that triggers a write [s].

    Raises
    ------
    OSError
        If the file exists or cannot be written (a full disk included).
    """

    def __init__(
        self,
        path: Path,
        library: str,
        chunk_bytes: int = CHUNK_BYTES,
        chunk_age_s: float = CHUNK_AGE_S,
    ) -> None:
        self.path = path
        self._chunk_age_s = chunk_age_s
        self._chunk_due = math.inf
        self._file: BinaryIO = path.open("xb")
        self._hash = hashlib.sha256()
        self._offset = 0
        self._chunk_bytes = chunk_bytes
        self._chunk = _Chunk()
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}
        self._start, self._end = 2**64 - 1, 0
        self.closed = False
        self._emit(MAGIC + _record(_HEADER, _string("ros2") + _string(library)))

    def _emit(self, data: bytes) -> None:
        self._file.write(data)
        self._hash.update(data)
        self._offset += len(data)

    def add_schema(self, name: str, encoding: str, data: str) -> int:
        """Write a schema record; its id."""
        schema_id = len(self._schemas) + 1
        body = struct.pack("<H", schema_id) + _string(name) + _string(encoding) + _string(data)
        self._schemas.append(_record(_SCHEMA, body))
        self._emit(self._schemas[-1])
        return schema_id

    def add_channel(
        self, topic: str, schema_id: int, encoding: str, metadata: Mapping[str, str]
    ) -> int:
        """Write a channel record (and flush, so that a crash keeps it); its id."""
        channel_id = len(self._channels) + 1
        body = (
            struct.pack("<HH", channel_id, schema_id)
            + _string(topic)
            + _string(encoding)
            + _map(metadata)
        )
        self._channels.append(_record(_CHANNEL, body))
        self._counts[channel_id] = 0
        self._emit(self._channels[-1])
        self._file.flush()
        return channel_id

    def write(self, channel_id: int, log_time: int, data: bytes | memoryview) -> None:
        """Append one message; the chunk is written once it is full."""
        c = self._chunk
        if not c.index:
            self._chunk_due = time.monotonic() + self._chunk_age_s
        c.index.setdefault(channel_id, []).append((log_time, c.data.tell()))
        c.data.write(
            struct.pack("<BQHIQQ", _MESSAGE, 22 + len(data), channel_id, 0, log_time, log_time)
        )
        c.data.write(data)
        c.start, c.end = min(c.start, log_time), max(c.end, log_time)
        self._counts[channel_id] += 1
        if c.data.tell() >= self._chunk_bytes or time.monotonic() >= self._chunk_due:
            self.flush()

    def flush(self) -> None:
        """Write the pending chunk (CRC, message indexes) and hand it to the kernel."""
        c = self._chunk
        if not c.data.tell():
            return
        self._chunk = _Chunk()
        raw = c.data.getvalue()
        body = struct.pack("<QQQI", c.start, c.end, len(raw), zlib.crc32(raw)) + _string("")
        body += struct.pack("<Q", len(raw)) + raw
        chunk_start = self._offset
        chunk = _record(_CHUNK, body)
        indexes = bytearray()
        offsets = []
        for channel_id, entries in c.index.items():
            offsets.append(struct.pack("<HQ", channel_id, chunk_start + len(chunk) + len(indexes)))
            pairs = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
            indexes += _record(_MESSAGE_INDEX, struct.pack("<HI", channel_id, len(pairs)) + pairs)
        self._emit(chunk + bytes(indexes))
        self._file.flush()
        offset_map = b"".join(offsets)
        self._chunk_indexes.append(
            _record(
                _CHUNK_INDEX,
                struct.pack("<QQQQ", c.start, c.end, chunk_start, len(chunk))
                + struct.pack("<I", len(offset_map))
                + offset_map
                + struct.pack("<Q", len(indexes))
                + _string("")
                + struct.pack("<QQ", len(raw), len(raw)),
            )
        )
        self._start, self._end = min(self._start, c.start), max(self._end, c.end)

    @property
    def counts(self) -> dict[int, int]:
        """Messages written per channel id."""
        return dict(self._counts)

    @property
    def time_range(self) -> tuple[int, int]:
        """(first, last) log time written [ns] ((0, 0) before any message)."""
        self.flush()
        return (0, 0) if self._start > self._end else (self._start, self._end)

    def close(self, metadata: Mapping[str, str] | None = None) -> str:
        """Write the last chunk, the ``rosbag2`` metadata record, the summary and the
        footer; fsync; the file's SHA-256 (hex)."""
        self.flush()
        metadata_start = self._offset
        if metadata is not None:
            self._emit(_record(_METADATA, _string("rosbag2") + _map(metadata)))
        metadata_end = self._offset
        self._emit(_record(_DATA_END, struct.pack("<I", 0)))
        summary_start = self._offset
        groups: list[tuple[int, list[bytes]]] = [
            (_SCHEMA, self._schemas),
            (_CHANNEL, self._channels),
            (_CHUNK_INDEX, self._chunk_indexes),
        ]
        start, end = (0, 0) if self._start > self._end else (self._start, self._end)
        counts = b"".join(struct.pack("<HQ", k, v) for k, v in self._counts.items())
        statistics = _record(
            _STATISTICS,
            struct.pack(
                "<QHIIIIQQ",
                sum(self._counts.values()),
                len(self._schemas),
                len(self._channels),
                0,
                1 if metadata is not None else 0,
                len(self._chunk_indexes),
                start,
                end,
            )
            + struct.pack("<I", len(counts))
            + counts,
        )
        groups.append((_STATISTICS, [statistics]))
        if metadata is not None:
            index = struct.pack("<QQ", metadata_start, metadata_end - metadata_start)
            groups.append((_METADATA_INDEX, [_record(_METADATA_INDEX, index + _string("rosbag2"))]))
        offsets = []
        for opcode, group in groups:
            if group:
                at = self._offset
                self._emit(b"".join(group))
                offsets.append(struct.pack("<BQQ", opcode, at, self._offset - at))
        offset_start = self._offset
        self._emit(b"".join(_record(_SUMMARY_OFFSET, o) for o in offsets))
        self._emit(_record(_FOOTER, struct.pack("<QQI", summary_start, offset_start, 0)) + MAGIC)
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True
        return self._hash.hexdigest()

    def abort(self) -> None:
        """Close the file as it is (what was flushed stays readable by :func:`scan`)."""
        if not self.closed:
            self.closed = True
            # The chunk that did not fit is lost; the file holds the earlier ones.
            with contextlib.suppress(OSError):
                self._file.close()


@dataclass(frozen=True)
class Scanned:
    """What :func:`scan` found in an MCAP file.

    Attributes
    ----------
    channels
        Channel id -> (topic, message encoding, schema name).
    channel_metadata
        Channel id -> the channel's metadata (``offered_qos_profiles``,
        ``topic_type_hash``).
    complete
        Whether the file ends with a footer (it was closed).
    chunks
        Complete chunks read.
    """

    channels: dict[int, tuple[str, str, str]]
    complete: bool
    chunks: int
    channel_metadata: dict[int, dict[str, str]]


def scan(path: Path) -> tuple[Scanned, list[tuple[int, int, bytes]]]:
    """Every message of an MCAP file read front to back, without its summary.

    For a file a crash cut short: the records are read until the first one that is
    incomplete; every chunk's CRC is checked (a chunk whose CRC is 0 is not).

    Returns
    -------
    tuple
        What was found, and the messages as (channel id, log time [ns], data), in file
        order.

    Raises
    ------
    BagError
        If the file is not MCAP, or a complete chunk fails its CRC.
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise BagError(f"{path}: cannot read the storage file ({exc.strerror or exc})") from None
    if not data.startswith(MAGIC):
        raise BagError(f"{path}: not an MCAP file (magic {data[:8]!r})")
    try:
        return _scan(path, data)
    except (struct.error, UnicodeDecodeError) as exc:
        raise BagError(f"{path}: a record is corrupt ({type(exc).__name__}: {exc})") from None


def _scan(path: Path, data: bytes) -> tuple[Scanned, list[tuple[int, int, bytes]]]:
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}
    channel_metadata: dict[int, dict[str, str]] = {}
    messages: list[tuple[int, int, bytes]] = []
    complete = False
    n_chunks = 0
    o = len(MAGIC)
    while o + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, o)
        body_at = o + 9
        if body_at + length > len(data):
            break  # cut short here
        body = data[body_at : body_at + length]
        o = body_at + length
        if opcode == _FOOTER:
            complete = True
            break
        if opcode == _SCHEMA:
            (sid,) = struct.unpack_from("<H", body)
            schemas[sid] = _read_string(body, 2)[0]
        elif opcode == _CHANNEL:
            cid, sid = struct.unpack_from("<HH", body)
            topic, at = _read_string(body, 4)
            encoding, at = _read_string(body, at)
            channels[cid] = (topic, encoding, schemas.get(sid, ""))
            channel_metadata[cid] = _read_map(body, at)
        elif opcode == _CHUNK:
            _s, _e, size, crc = struct.unpack_from("<QQQI", body)
            compression, at = _read_string(body, 28)
            (n,) = struct.unpack_from("<Q", body, at)
            raw = body[at + 8 : at + 8 + n]
            if compression:
                raise BagError(f"{path}: compressed chunk ({compression}) not supported")
            if len(raw) != size or (crc and zlib.crc32(raw) != crc):
                raise BagError(f"{path}: chunk {n_chunks} fails its CRC (the file is corrupt)")
            messages.extend(_chunk_messages(path, raw, channels))
            n_chunks += 1
        elif opcode == _MESSAGE:
            messages.extend(_chunk_messages(path, _record(_MESSAGE, body), channels))
    return Scanned(channels, complete, n_chunks, channel_metadata), messages


def _read_string(body: bytes, at: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", body, at)
    return body[at + 4 : at + 4 + n].decode(), at + 4 + n


def _read_map(body: bytes, at: int) -> dict[str, str]:
    (n,) = struct.unpack_from("<I", body, at)
    end, at, out = at + 4 + n, at + 4, {}
    while at < end:
        key, at = _read_string(body, at)
        out[key], at = _read_string(body, at)
    return out


def _chunk_messages(
    path: Path, raw: bytes, channels: Mapping[int, object]
) -> Iterator[tuple[int, int, bytes]]:
    o = 0
    while o < len(raw):
        opcode, length = struct.unpack_from("<BQ", raw, o)
        body = raw[o + 9 : o + 9 + length]
        o += 9 + length
        if opcode == _MESSAGE:
            cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", body)
            if cid not in channels:
                raise BagError(f"{path}: a message of unknown channel {cid}")
            yield cid, log_time, body[22:]


__all__ = ["CHUNK_AGE_S", "CHUNK_BYTES", "MAGIC", "McapStream", "Scanned", "scan"]
