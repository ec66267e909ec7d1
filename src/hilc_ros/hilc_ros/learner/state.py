"""The learner's persistence: its state between trials, and the metrics of every update.

Shared by the ``learner`` node and the ``learner_replay`` CLI, so that both write (and
refuse) exactly the same files.

Layout of a state directory
---------------------------
``state.json``
    The commit point: format version, ``next_trial_id``, the configuration hash, the
    setting, the name and SHA-256 of the arrays file, the bags already processed, and the
    metrics of the last update, and the divergence monitor's record (``monitor``: the load
    RMS history, the best trial, whether Q_r is narrowed or learning frozen, its events).
    Replaced atomically; whatever it names *is* the state.

Format versions: 1 (before the divergence monitor) is refused with a message saying so: its
configuration hash cannot match today's ILC parameters anyway, and a learner resumed
without its monitor's history would not know its best trial. 2 is the current one.
``state-<next_trial_id>.npz``
    The arrays (``r_q``, ``tau_nl``, ``ep1_norm_sq``, and the divergence monitor's
    ``best_r_q``, ``best_tau_nl``) and ids. Written (and fsynced)
    before the ``state.json`` that names it, under a name of its own, so that a crash at
    any instant leaves either the old or the new state, never a mix. Older files are kept:
    they are the learner's history, one per trial (a few hundred kB each).
``lock``
    ``flock``-ed while a learner uses the directory, so that two learners (a node and a
    replay, say) cannot interleave their updates. The kernel releases it when the process
    dies, even by SIGKILL.

The metrics file is JSON lines, one :class:`TrialMetrics` per update, appended and
fsynced after the state is committed. A crash between the two would lose the line;
``state.json`` keeps a copy of the last one and :func:`reconcile_metrics` restores it.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import numpy as np
from hilc_core.config import ConfigError, to_params
from hilc_core.ilc import ILCParams, LearnerState
from hilc_core.metrics import TrialMetrics
from hilc_core.monitor import MonitorEvent
from hilc_core.params import CommonParams

#: Version of the state files; bumped on any incompatible change of their content.
STATE_FORMAT = 2
STATE_FILE = "state.json"
LOCK_FILE = "lock"
DEFAULT_METRICS_FILE = "metrics.jsonl"


class StateError(ConfigError):
    """A persisted state cannot be used: another configuration, corrupt, or in use.

    A :class:`~hilc_core.config.ConfigError`, so that a node refusing its state exits as
    for any other invalid configuration (``hilc_ros.framework.EXIT_CONFIG``), with the message.
    """


def config_hash(common: CommonParams, ilc: ILCParams) -> str:
    """A short hash of everything that determines what the learned arrays mean.

    The whole ``/**`` section (trajectory, sampling, nominal model, feedback) and the ILC
    parameters; not the file locations. A state learned under one configuration is
    meaningless under another (another trajectory, another Q), so it is refused.
    """
    payload = {"format": STATE_FORMAT, "common": to_params(common), "ilc": to_params(ilc)}
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class PersistedState:
    """What :func:`load_state` returns.

    Attributes
    ----------
    state
        The learner state.
    config_hash
        The hash of the configuration it was learned under.
    processed_bags
        The bags already learned from, in order (absolute paths).
    last_metrics
        The metrics of the update that produced ``state``, or None for the initial state.
    """

    state: LearnerState
    config_hash: str
    processed_bags: tuple[str, ...]
    last_metrics: TrialMetrics | None


def _fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (the directory entry itself is data)."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def _atomic_file(path: Path, mode: str = "wb") -> Iterator[IO[Any]]:
    """Write ``path`` through a temporary file in the same directory, fsync, rename.

    Readers see the old content or the new, never a partial file; on an error the
    temporary file is removed and ``path`` is untouched.
    """
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def arrays_file(next_trial_id: int) -> str:
    """The name of the arrays file of the state awaiting trial ``next_trial_id``."""
    return f"state-{next_trial_id:06d}.npz"


def save_state(
    state_dir: Path,
    state: LearnerState,
    *,
    config_hash: str,
    setting: str,
    processed_bags: Sequence[str],
    last_metrics: TrialMetrics | None,
) -> Path:
    """Persist ``state`` atomically (see the module docstring for the layout).

    Returns
    -------
    Path
        The ``state.json`` written.

    Raises
    ------
    OSError
        If a file cannot be written; the previous state is then still the valid one.
    """
    state_dir.mkdir(parents=True, exist_ok=True)
    npz = state_dir / arrays_file(state.next_trial_id)
    has_ep1 = state.ep1_norm_sq is not None
    has_best = state.best_r_q is not None and state.best_tau_nl is not None
    with _atomic_file(npz) as f:
        np.savez(
            f,
            next_trial_id=np.int64(state.next_trial_id),
            r_q=np.asarray(state.r_q, dtype=np.float64),
            tau_nl=np.asarray(state.tau_nl, dtype=np.float64),
            has_ep1=np.bool_(has_ep1),
            ep1_norm_sq=np.asarray(state.ep1_norm_sq if has_ep1 else [], dtype=np.float64),
            has_best=np.bool_(has_best),
            best_r_q=np.asarray(state.best_r_q if has_best else [], dtype=np.float64),
            best_tau_nl=np.asarray(state.best_tau_nl if has_best else [], dtype=np.float64),
            config_hash=np.str_(config_hash),
        )
    sidecar = {
        "format": STATE_FORMAT,
        "next_trial_id": state.next_trial_id,
        "config_hash": config_hash,
        "setting": setting,
        "arrays": npz.name,
        "arrays_sha256": _sha256(npz),
        "processed_bags": list(processed_bags),
        "last_metrics": last_metrics.to_dict() if last_metrics is not None else None,
        "monitor": {
            "history": list(state.history),
            "since": state.since,
            "best_trial": state.best_trial,
            "narrowed": state.narrowed,
            "frozen": state.frozen,
            "events": [e.to_dict() for e in state.events],
        },
        "saved_at": datetime.now(UTC).isoformat(timespec="milliseconds"),
    }
    path = state_dir / STATE_FILE
    with _atomic_file(path, "w") as f:
        json.dump(sidecar, f, indent=2)
        f.write("\n")
    return path


def load_state(state_dir: Path, expected_hash: str) -> PersistedState | None:
    """The state persisted in ``state_dir``, or None if there is none yet.

    Raises
    ------
    StateError
        If the state was learned under another configuration (``expected_hash``
        differs), or its files are unreadable or do not match each other.
    """
    path = state_dir / STATE_FILE
    if not path.exists():
        return None
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise StateError(f"{path}: cannot read the learner state ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != STATE_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        why = (
            " (written before the divergence monitor, whose history it lacks); remove "
            f"{state_dir} to start learning from scratch"
            if got == 1
            else ""
        )
        raise StateError(f"{path}: expected learner state format {STATE_FORMAT}, got {got!r}{why}")
    if meta.get("config_hash") != expected_hash:
        raise StateError(
            f"{path}: this state was learned under another configuration (config hash "
            f"{meta.get('config_hash')}, setting {meta.get('setting')}); this configuration "
            f"has hash {expected_hash}. Use another state_dir, or remove {state_dir} to "
            "start learning from scratch."
        )
    npz = state_dir / str(meta.get("arrays"))
    try:
        digest = _sha256(npz)
    except OSError as exc:
        raise StateError(f"{path}: cannot read its arrays file {npz} ({exc.strerror})") from None
    if digest != meta.get("arrays_sha256"):
        raise StateError(f"{npz}: content does not match the SHA-256 recorded in {path}")
    monitor = meta.get("monitor")
    try:
        if not isinstance(monitor, dict):
            raise ValueError(f"expected a mapping, got {type(monitor).__name__}")
        history = tuple(float(v) for v in monitor["history"])
        since, best_trial = int(monitor["since"]), int(monitor["best_trial"])
        narrowed, frozen = bool(monitor["narrowed"]), bool(monitor["frozen"])
        events = tuple(MonitorEvent.from_dict(e) for e in monitor["events"])
    except (KeyError, TypeError, ValueError) as exc:
        raise StateError(f"{path}: malformed divergence monitor record ({exc})") from None
    with np.load(npz, allow_pickle=False) as data:
        next_id = int(data["next_trial_id"])
        if next_id != meta.get("next_trial_id") or str(data["config_hash"]) != expected_hash:
            raise StateError(f"{npz}: ids do not match {path}")
        has_best = bool(data["has_best"])
        state = LearnerState(
            next_trial_id=next_id,
            r_q=np.array(data["r_q"], dtype=np.float64),
            tau_nl=np.array(data["tau_nl"], dtype=np.float64),
            ep1_norm_sq=np.array(data["ep1_norm_sq"]) if bool(data["has_ep1"]) else None,
            history=history,
            since=since,
            best_trial=best_trial,
            best_r_q=np.array(data["best_r_q"], dtype=np.float64) if has_best else None,
            best_tau_nl=np.array(data["best_tau_nl"], dtype=np.float64) if has_best else None,
            narrowed=narrowed,
            frozen=frozen,
            events=events,
        )
    last = meta.get("last_metrics")
    return PersistedState(
        state=state,
        config_hash=expected_hash,
        processed_bags=tuple(meta.get("processed_bags", ())),
        last_metrics=TrialMetrics.from_dict(last) if last else None,
    )


class StateLock:
    """Exclusive use of a state directory by one learner process (``flock``).

    Raises
    ------
    StateError
        From the constructor, if another process holds the directory.
    """

    def __init__(self, state_dir: Path) -> None:
        state_dir.mkdir(parents=True, exist_ok=True)
        self.path = state_dir / LOCK_FILE
        self._fd: int | None = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self._fd, 64, 0).decode(errors="replace").strip()
            os.close(self._fd)
            self._fd = None
            raise StateError(
                f"{state_dir}: the learner state is in use by another process "
                f"(pid {holder or 'unknown'}); stop it, or use another state_dir"
            ) from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"{os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        """Release the directory (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def append_metrics(path: Path, metrics: TrialMetrics) -> None:
    """Append one JSON line to the metrics file and fsync it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        f.write(json.dumps(metrics.to_dict()) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_metrics(path: Path) -> list[TrialMetrics]:
    """Every line of a metrics file, in order (empty if the file does not exist).

    A last line cut short by a crash is ignored: it is the only line that can be partial,
    and :func:`reconcile_metrics` restores it from the state.
    """
    if not path.exists():
        return []
    lines = path.read_text().splitlines()
    out: list[TrialMetrics] = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            out.append(TrialMetrics.from_dict(json.loads(line)))
        except (ValueError, TypeError):
            if i == len(lines) - 1:
                break
            raise ValueError(f"{path}:{i + 1}: not a metrics record: {line[:80]!r}") from None
    return out


def reconcile_metrics(path: Path, last: TrialMetrics | None) -> bool:
    """Append the state's last metrics if a crash kept them out of the file.

    A partial last line (the crash hit mid-write) is cut off first, so that the file
    stays one complete record per line.

    Returns
    -------
    bool
        True if a line was appended.
    """
    if last is None:
        return False
    if path.exists():
        data = path.read_bytes()
        complete = data[: data.rfind(b"\n") + 1]
        if complete != data:
            with path.open("r+b") as f:
                f.truncate(len(complete))
                os.fsync(f.fileno())
    if any(m.trial_id == last.trial_id for m in read_metrics(path)):
        return False
    append_metrics(path, last)
    return True


__all__ = [
    "DEFAULT_METRICS_FILE",
    "LOCK_FILE",
    "STATE_FILE",
    "STATE_FORMAT",
    "PersistedState",
    "StateError",
    "StateLock",
    "append_metrics",
    "arrays_file",
    "config_hash",
    "load_state",
    "read_metrics",
    "reconcile_metrics",
    "save_state",
]
