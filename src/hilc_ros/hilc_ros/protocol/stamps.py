"""Stamps and sample indices.

Sample ``k`` of a trial is stamped ``k * dt`` exactly, in integer nanoseconds: the stamp
*is* the sample index on the wire. It is the trial's own time (it starts at 0 with every
trial), not a clock: no node runs on simulation time, so there is no ``/clock`` and no
``use_sim_time``; the nodes' own stamps (diagnostics, logs) are system time.
"""

from __future__ import annotations

from builtin_interfaces.msg import Time

from .errors import MessageError

NS_PER_S = 1_000_000_000


def dt_ns(dt: float) -> int:
    """The sample period ``dt`` [s] in integer nanoseconds."""
    return round(dt * NS_PER_S)


def stamp_ns(sec: int, nanosec: int) -> int:
    """A ``builtin_interfaces/Time`` in integer nanoseconds."""
    return sec * NS_PER_S + nanosec


def stamp_of(k: int, period_ns: int) -> Time:
    """The stamp of sample ``k`` (``period_ns``: :func:`dt_ns`)."""
    sec, nanosec = divmod(k * period_ns, NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def sample_of_ns(ns: int, period_ns: int) -> int:
    """The sample index of a stamp [ns]; MessageError if it is off the sample grid."""
    k, rest = divmod(ns, period_ns)
    if rest:
        sec, nsec = divmod(ns, NS_PER_S)
        raise MessageError(
            f"stamp {sec}.{nsec:09d} s: expected a multiple of the sample "
            f"period {period_ns} ns, got a remainder of {rest} ns"
        )
    return int(k)


def sample_of(stamp: Time, period_ns: int) -> int:
    """The sample index of a stamp; MessageError if it is off the sample grid."""
    return sample_of_ns(stamp_ns(stamp.sec, stamp.nanosec), period_ns)


__all__ = ["NS_PER_S", "dt_ns", "sample_of", "sample_of_ns", "stamp_ns", "stamp_of"]
