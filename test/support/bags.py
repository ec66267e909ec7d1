"""Bags made faulty on purpose, and directory snapshots."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any


def rewrite_bag(
    src: Path,
    dst: Path,
    keep: Callable[[str, int, int], bool] = lambda topic, index, count: True,
) -> Path:
    """Copy a bag message by message (raw CDR), keeping those ``keep`` accepts.

    Parameters
    ----------
    src, dst
        Source and destination bag directories.
    keep
        ``keep(topic, index, count)``: the message's topic, its index among all messages
        (in log-time order) and the total number of messages.
    """
    from rosbags.rosbag2 import Reader, Writer

    with Reader(src) as reader:
        messages = list(reader.messages())
        connections = list(reader.connections)
        plugin = _storage_plugin(src)
        with Writer(dst, version=8, storage_plugin=plugin) as writer:
            out = {}
            for c in connections:
                out[c.id] = writer.add_connection(
                    c.topic,
                    c.msgtype,
                    msgdef=c.msgdef.data,
                    rihs01=c.digest,
                    serialization_format=c.ext.serialization_format,
                    offered_qos_profiles=c.ext.offered_qos_profiles,
                )
            for index, (conn, stamp, raw) in enumerate(messages):
                if keep(conn.topic, index, len(messages)):
                    writer.write(out[conn.id], stamp, raw)
    return dst


def _storage_plugin(bag: Path) -> Any:
    from rosbags.rosbag2 import StoragePlugin

    return StoragePlugin.MCAP if any(bag.glob("*.mcap")) else StoragePlugin.SQLITE3


def cut_storage_file(src: Path, dst: Path, fraction: float = 0.5) -> Path:
    """Copy a bag with its storage file cut to ``fraction`` of its bytes (a crash mid-write)."""
    shutil.copytree(src, dst)
    for f in dst.iterdir():
        if f.suffix in (".db3", ".mcap"):
            size = f.stat().st_size
            with f.open("r+b") as handle:
                handle.truncate(int(size * fraction))
    return dst


def copy_bag(src: Path, dst: Path) -> Path:
    """A copy of a bag under another path (another identity for the learner)."""
    shutil.copytree(src, dst)
    return dst


def dir_snapshot(directory: Path) -> dict[str, bytes]:
    """Every file's bytes under ``directory`` except the lock (to show nothing changed)."""
    if not directory.exists():
        return {}
    return {
        str(p.relative_to(directory)): p.read_bytes()
        for p in sorted(directory.rglob("*"))
        if p.is_file() and p.name != "lock"
    }
