"""Labels: what a ``Float64MultiArray`` says about itself in ``layout.dim[0].label``.

A label is a space-separated list of ``key=value`` fields; the first names what the
array is for:

* ``sample=<k>``: a torque command answering encoder sample ``k`` of the trial;
* ``trial=<id>``: the arrays of trial ``id``;
* ``joint``: a plain per-joint command that answers no sample (the controller's
  watchdog, its zero torque on deactivation).

Further fields may follow the first; readers ignore the ones they do not know.
"""

from __future__ import annotations

from .errors import MessageError

SAMPLE = "sample"
TRIAL = "trial"
#: The label of a per-joint command that answers no sample.
PLAIN = "joint"


def label(key: str, value: int, **fields: str) -> str:
    """``key=value`` followed by any further ``name=value`` fields."""
    return " ".join([f"{key}={value}", *(f"{k}={v}" for k, v in fields.items())])


def parse(text: str) -> dict[str, str]:
    """Every ``key=value`` field of a label (bare words map to "")."""
    out: dict[str, str] = {}
    for part in text.split():
        key, _, value = part.partition("=")
        out[key] = value
    return out


def value(text: str, key: str) -> int | None:
    """The integer of field ``key`` if the label's first field is ``key=<integer>``.

    None for a label of another kind (e.g. :data:`PLAIN`) or a malformed number: a
    command without a sample answers no sample.
    """
    first = text.split(" ", 1)[0]
    if not first.startswith(key + "="):
        return None
    try:
        return int(first[len(key) + 1 :])
    except ValueError:
        return None


def required(text: str, key: str, what: str) -> int:
    """Like :func:`value`, but a label of another kind is a :class:`MessageError`."""
    found = value(text, key)
    if found is None:
        raise MessageError(f"{what}: expected a label '{key}=<integer>', got {text!r}")
    return found


__all__ = ["PLAIN", "SAMPLE", "TRIAL", "label", "parse", "required", "value"]
