"""Labels: what a ``Float64MultiArray`` says about itself in ``layout.dim[0].label``.

A label is a space-separated list of ``key=value`` fields; the first names what the
array is for:

* ``sample=<k>``: a torque command answering encoder sample ``k`` of the trial;
* ``trial=<id>``: the arrays of trial ``id``;
* ``joint``: a plain per-joint command that answers no sample (the controller's
  watchdog, its zero torque on deactivation).

Further fields may follow the first; readers ignore the ones they do not know. In a run
started by the orchestrator every command and every trial's arrays end with ``run=<token>``,
the run's token (:class:`RunToken`, docs/SECURITY.md): a node acts only on what carries the
token of its own run.
"""

from __future__ import annotations

from .errors import MessageError

SAMPLE = "sample"
TRIAL = "trial"
#: The label of a per-joint command that answers no sample.
PLAIN = "joint"
#: The field that carries the run's token, always the label's last.
RUN = "run"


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


class RunToken:
    """The token of a run: signs the labels a node publishes, checks those it acts on.

    The orchestrator draws one per run (:meth:`new`) and gives it to every node as the
    ``run_token`` parameter. The empty token is an open graph (nodes started by hand):
    nothing is signed and every label is accepted, as before tokens existed.

    The token is the last field, so that checking it is one ``endswith`` on the label a
    hot-path node already has (no parsing, no allocation beyond the label itself).

    Parameters
    ----------
    token
        Letters and digits only (it must survive a label's split on spaces and ``=``).

    Raises
    ------
    ValueError
        If ``token`` holds anything but letters and digits.
    """

    __slots__ = ("_suffix", "token")

    def __init__(self, token: str = "") -> None:
        if token and not token.isalnum():
            raise ValueError(f"run token: expected letters and digits only, got {token!r}")
        self.token = token
        self._suffix = f" {RUN}={token}" if token else ""

    @classmethod
    def new(cls) -> RunToken:
        """A fresh random token (128 bits: no other run draws the same).

        It starts with a letter: rcl reads ``-p run_token:=<value>`` as YAML, where a
        token of digits alone, or digits and one ``e``, would become a number.
        """
        import secrets

        return cls("r" + secrets.token_hex(16))

    @property
    def open(self) -> bool:
        """Whether this is the open graph's empty token (every label accepted)."""
        return not self.token

    def sign(self, text: str) -> str:
        """``text`` with the run's field appended (unchanged for the open graph)."""
        return text + self._suffix

    def accepts(self, text: str) -> bool:
        """Whether ``text`` ends with this run's field (always, for the open graph)."""
        return text.endswith(self._suffix)

    def permitted(self, text: str) -> int | None:
        """The trial a ``trial=<id> run=<token>`` permit names, or None if not this run's."""
        return value(text, TRIAL) if self.accepts(text) else None

    def __repr__(self) -> str:
        return f"RunToken({self.token!r})"


__all__ = ["PLAIN", "RUN", "SAMPLE", "TRIAL", "RunToken", "label", "parse", "required", "value"]
