"""The trial window: how the controller tells the graph where a trial lies in a drive's stream.

A drive publishes samples continuously, stamped with its own clock; nothing on the wire says
which of them belong to a trial. The controller decides (it homes the joint, then sample 0
is the first drive sample after homing) and says so on ``controller/trial_window``
(``std_msgs/String``), one message per event, which the recorder bounds its bag with and
the orchestrator follows:

* ``trial=<id> event=start stamp=<ns>``: sample 0 is the drive sample stamped ``<ns>``;
* ``trial=<id> event=end samples=<n> stamp=<ns>``: the trial's last sample, ``n - 1``, is
  the drive sample stamped ``<ns>``;
* ``trial=<id> event=abort sample=<k> reason=<word> stamp=<ns>``: the controller ended the
  trial at sample ``k`` (``motor_error``, ``load_error``, ``stop``, ``watchdog``) and holds;
  nothing is learned from it;
* ``trial=<id> event=failed reason=<word>``: the trial never started (``homing``: the joint
  did not settle at the start in time; ``drive``: the drive is not what the mapping says).

An event may end with `` | <text>``, one line for people (the values that were out of
bounds, what did not settle), and, in a run, with the run's ``run=<token>`` field, as
every label does (:class:`hilc_ros.protocol.labels.RunToken`).
"""

from __future__ import annotations

from dataclasses import dataclass

from . import labels
from .errors import MessageError

START, END, ABORT, FAILED = "start", "end", "abort", "failed"
EVENTS = (START, END, ABORT, FAILED)
#: Why a trial was aborted or failed.
REASONS = ("motor_error", "load_error", "stop", "watchdog", "homing", "drive")
_TEXT = " | "


@dataclass(frozen=True)
class WindowEvent:
    """One ``controller/trial_window`` message.

    Attributes
    ----------
    trial_id
        The trial.
    event
        ``start``, ``end``, ``abort`` or ``failed``.
    stamp_ns
        The drive stamp it refers to [ns] (sample 0, the last sample, the sample of the
        abort), or None (``failed``).
    samples
        ``end``: the trial's samples; ``abort``: the sample at which it was ended; else None.
    reason
        ``abort``/``failed``: one of :data:`REASONS`; else "".
    text
        One line for people, or "".
    values
        Figures that go with it, as ``(name, value)`` pairs (``start``: ``homing_s``, the
        homing's time [s], ``motor_rms``, ``load_rms``, the deviation from the start state
        over the hold [rad]).
    """

    trial_id: int
    event: str
    stamp_ns: int | None = None
    samples: int | None = None
    reason: str = ""
    text: str = ""
    values: tuple[tuple[str, float], ...] = ()

    def label(self, token: labels.RunToken | None = None) -> str:
        """The message's text, signed with ``token``."""
        fields: dict[str, str] = {"event": self.event}
        if self.event == END and self.samples is not None:
            fields["samples"] = str(self.samples)
        if self.event == ABORT and self.samples is not None:
            fields["sample"] = str(self.samples)
        if self.reason:
            fields["reason"] = self.reason
        if self.stamp_ns is not None:
            fields["stamp"] = str(self.stamp_ns)
        fields.update((name, repr(float(value))) for name, value in self.values)
        text = labels.label(labels.TRIAL, self.trial_id, **fields)
        if self.text:
            text += _TEXT + " ".join(self.text.split())  # one line
        return text if token is None else token.sign(text)

    def value(self, name: str) -> float | None:
        """One of :attr:`values` by name, or None."""
        return next((v for k, v in self.values if k == name), None)

    def line(self) -> str:
        """One line for a log."""
        what = {
            START: f"trial {self.trial_id} started at drive stamp {self.stamp_ns}",
            END: f"trial {self.trial_id} ended after {self.samples} samples",
            ABORT: f"trial {self.trial_id} aborted at sample {self.samples} ({self.reason})",
            FAILED: f"trial {self.trial_id} did not start ({self.reason})",
        }[self.event]
        return f"{what}: {self.text}" if self.text else what


def parse_window(text: str, token: labels.RunToken | None = None) -> WindowEvent:
    """A ``controller/trial_window`` message's event.

    Raises
    ------
    MessageError
        If it is not one (or lacks ``token``'s field: a stranger's).
    """
    if token is not None:
        if not token.accepts(text):
            raise MessageError(
                f"{text[:80]!r}: expected this run's {labels.RUN}=<token> (a stranger's event)"
            )
        if not token.open:
            text = text[: -len(token.sign(""))]
    else:  # read back from a bag: whichever run signed it
        text = _unsigned(text)
    head, _, human = text.partition(_TEXT)
    trial = labels.required(head, labels.TRIAL, "trial window")
    fields = labels.parse(head)
    event = fields.get("event", "")
    if event not in EVENTS:
        raise MessageError(f"trial window: expected event={'|'.join(EVENTS)}, got {head!r}")

    def number(key: str) -> int | None:
        value = fields.get(key)
        if value is None:
            return None
        try:
            return int(value)
        except ValueError:
            raise MessageError(f"trial window: {key}={value!r} is not an integer") from None

    samples = number("samples") if event == END else number("sample")
    reason = fields.get("reason", "")
    if event in (ABORT, FAILED) and reason not in REASONS:
        raise MessageError(f"trial window: expected reason={'|'.join(REASONS)}, got {head!r}")
    values = []
    for key, value in fields.items():
        if key not in _FIELDS:
            try:
                values.append((key, float(value)))
            except ValueError:
                continue  # a field of a newer writer: ignored, as labels' are
    return WindowEvent(trial, event, number("stamp"), samples, reason, human, tuple(values))


_FIELDS = (labels.TRIAL, "event", "samples", "sample", "reason", "stamp")


def _unsigned(text: str) -> str:
    """``text`` without a trailing ``run=<token>`` field."""
    head, sep, last = text.rpartition(" ")
    if sep and last.startswith(labels.RUN + "=") and last[len(labels.RUN) + 1 :].isalnum():
        return head
    return text


def drive_status(ok: bool, text: str) -> str:
    """The text of a ``controller/drive_status`` message (unsigned)."""
    return ("ok" if ok else "error") + _TEXT + " ".join(text.split())


def parse_drive_status(text: str, token: labels.RunToken | None = None) -> tuple[bool, str]:
    """(ok, the line) of a ``controller/drive_status`` message.

    Raises
    ------
    MessageError
        If it is not one, or lacks ``token``'s field.
    """
    if token is not None:
        if not token.accepts(text):
            raise MessageError(f"{text[:80]!r}: not this run's drive status")
        if not token.open:
            text = text[: -len(token.sign(""))]
    head, sep, line = text.partition(_TEXT)
    if not sep or head not in ("ok", "error"):
        raise MessageError(f"drive status: expected 'ok | ...' or 'error | ...', got {text!r}")
    return head == "ok", line


__all__ = [
    "ABORT",
    "END",
    "EVENTS",
    "FAILED",
    "REASONS",
    "START",
    "WindowEvent",
    "drive_status",
    "parse_drive_status",
    "parse_window",
]
