"""Building blocks of a hardened 1 kHz loop that need no ROS: one implementation for the
controller's and joint_sim's real-time modes and for the emulated robot's drive loop.

* :class:`AbsoluteSleeper`: sleep to an absolute ``CLOCK_MONOTONIC`` deadline with
  ``clock_nanosleep(TIMER_ABSTIME)`` (through ctypes, which releases the GIL); never spins.
* :func:`configure_realtime`: SCHED_FIFO priority, CPU affinity, ``mlockall``, timer slack
  and a ``RLIMIT_RTTIME`` safety net, each applied where permitted; what could not be
  applied is reported (and warned about) and the loop runs with ordinary scheduling.
* :func:`gc_paused`: garbage collection off (and the heap frozen) during a trial,
  collected between trials.
* :class:`TickRecorder`: preallocated tick times and lateness, percentiles after the loop.
* :func:`allocation_probe`: net allocated blocks and GC-tracked allocations over a loop.
* :func:`die_with_parent`, :func:`orphaned`: a process an orchestrator started must not
  outlive it.

They are operating-system calls, not numerics, but they sit here, below every package
that runs a loop, because a drive's side (``joint_sim.robot``, the emulated ros2_control
robot) must import nothing of hilc_ros. ``hilc_ros.framework.realtime`` adds the ROS
parts (the executor-less sample wait, the companion node) and re-exports these.

Linux only (``clock_nanosleep``, ``sched_setscheduler``, ``mlockall``, ``prctl``).
Nothing here logs or allocates per tick: every method meant for the hot loop works on
preallocated state and creates only transient objects that reference counting frees at
once (small ints, floats), none tracked by the cyclic garbage collector.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import faulthandler
import gc
import os
import resource
import signal
import sys
import warnings
from array import array
from collections.abc import Callable, Iterator, Set
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "NS_PER_S",
    "PARENT_ENV",
    "AbsoluteSleeper",
    "RealtimeReport",
    "RealtimeWarning",
    "TickRecorder",
    "allocation_probe",
    "configure_realtime",
    "die_with_parent",
    "gc_paused",
    "orphaned",
    "unlock_memory",
]

NS_PER_S = 1_000_000_000
_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1
_EINTR = 4
_MCL_CURRENT = 1
_MCL_FUTURE = 2
_PR_SET_TIMERSLACK = 29

_libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_clock_nanosleep = _libc.clock_nanosleep
_clock_nanosleep.argtypes = [
    ctypes.c_int,
    ctypes.c_int,
    ctypes.POINTER(_Timespec),
    ctypes.c_void_p,
]
_clock_nanosleep.restype = ctypes.c_int


class RealtimeWarning(RuntimeWarning):
    """A real-time measure was requested but could not be applied."""


# ----------------------------------------------------------------------------- sleeping
class AbsoluteSleeper:
    """Sleep to absolute deadlines on ``CLOCK_MONOTONIC`` (``time.monotonic_ns`` time base).

    ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` wakes at the deadline itself, so
    neither the time spent computing the delay nor a preemption between reading the
    clock and going to sleep adds to the lateness, and an interrupted sleep (EINTR) is
    resumed to the same deadline. ctypes releases the GIL for the call: other threads run.

    Notes
    -----
    The timespec is preallocated; :meth:`sleep_until` allocates nothing that outlives it.
    """

    def __init__(self) -> None:
        self._ts = _Timespec()
        self._ref = ctypes.pointer(self._ts)

    def sleep_until(self, deadline_ns: int) -> int:
        """Sleep until ``deadline_ns`` (``time.monotonic_ns()`` time base).

        Parameters
        ----------
        deadline_ns
            Absolute deadline [ns]; a deadline in the past returns at once.

        Returns
        -------
        int
            0, or the error number of ``clock_nanosleep`` (never EINTR: it resumes).
        """
        ts = self._ts
        ts.tv_sec = deadline_ns // NS_PER_S
        ts.tv_nsec = deadline_ns % NS_PER_S
        rc = _clock_nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, self._ref, None)
        while rc == _EINTR:
            rc = _clock_nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, self._ref, None)
        return int(rc)


# ----------------------------------------------------------------------------- configuration
@dataclass
class RealtimeReport:
    """What :func:`configure_realtime` applied, and what it could not.

    Attributes
    ----------
    priority
        The SCHED_FIFO priority in force, or None (ordinary scheduling).
    cpus
        The CPU affinity in force (the whole machine if none was asked).
    memory_locked
        Whether ``mlockall(MCL_CURRENT | MCL_FUTURE)`` succeeded.
    timer_slack_ns
        The timer slack set, or None.
    rt_cpu_limit_s
        The ``RLIMIT_RTTIME`` soft limit set (a FIFO thread that runs this long without
        blocking gets SIGXCPU, twice as long SIGKILL), or None.
    threads
        How many threads the settings were applied to.
    problems
        One sentence per measure that was asked for and not applied.
    """

    priority: int | None = None
    cpus: frozenset[int] = frozenset()
    memory_locked: bool = False
    timer_slack_ns: int | None = None
    rt_cpu_limit_s: float | None = None
    threads: int = 0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True if every requested measure was applied."""
        return not self.problems

    def __str__(self) -> str:
        sched = f"SCHED_FIFO {self.priority}" if self.priority is not None else "SCHED_OTHER"
        text = (
            f"{sched}, CPUs {sorted(self.cpus)}, memory "
            f"{'locked' if self.memory_locked else 'not locked'}, timer slack "
            f"{self.timer_slack_ns if self.timer_slack_ns is not None else 'default'} ns, "
            f"RLIMIT_RTTIME {self.rt_cpu_limit_s if self.rt_cpu_limit_s else 'unlimited'} s, "
            f"{self.threads} thread(s)"
        )
        return text + ("; NOT APPLIED: " + "; ".join(self.problems) if self.problems else "")


def _thread_ids(scope: str) -> list[int]:
    if scope == "thread":
        return [0]  # 0: the calling thread (Linux: sched_* calls act on one thread)
    return [int(t) for t in os.listdir("/proc/self/task")]


def configure_realtime(
    priority: int | None = None,
    cpus: Set[int] | None = None,
    lock_memory: bool = False,
    *,
    scope: str = "process",
    timer_slack_ns: int | None = 1,
    rt_cpu_limit_s: float | None = 1.0,
    warn: Callable[[str], object] | None = None,
) -> RealtimeReport:
    """Apply the real-time measures that are permitted; report and warn about the rest.

    Call it before ``rclpy.init()`` with ``scope="process"`` to have every thread rclpy
    and the DDS start later inherit the policy and affinity (as ``chrt``/``taskset`` do),
    or from the loop thread with ``scope="thread"`` to raise that thread only.

    Parameters
    ----------
    priority
        SCHED_FIFO priority (1-99), or None for ordinary scheduling.
    cpus
        CPU affinity, or None to leave it.
    lock_memory
        ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault on the hot path after the
        first touch (needs CAP_IPC_LOCK or a large enough ``RLIMIT_MEMLOCK``).
    scope
        ``"process"``: every current thread (and, as they inherit, later ones);
        ``"thread"``: the calling thread only. mlockall and rlimits are per process.
    timer_slack_ns
        ``PR_SET_TIMERSLACK`` of the affected threads (the default slack of ordinary
        threads, 50 us, delays their wake-ups; FIFO threads have none). None leaves it.
    rt_cpu_limit_s
        With a priority: ``RLIMIT_RTTIME`` soft limit (hard = twice). A real-time thread
        that spins for this long without blocking is killed (SIGXCPU, then SIGKILL)
        instead of starving the machine. None leaves the limit.
    warn
        Called with one sentence per measure not applied (default: ``warnings.warn`` with
        :class:`RealtimeWarning`).

    Returns
    -------
    RealtimeReport
        What is in force.
    """
    if scope not in ("process", "thread"):
        raise ValueError(f"scope: expected 'process' or 'thread', got {scope!r}")
    report = RealtimeReport()
    tids = _thread_ids(scope)
    report.threads = len(tids)

    if priority is not None:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        if not lo <= priority <= hi:
            raise ValueError(f"priority: expected an integer in {lo}..{hi}, got {priority!r}")
        if rt_cpu_limit_s is not None:
            us = int(rt_cpu_limit_s * 1e6)
            try:
                resource.setrlimit(resource.RLIMIT_RTTIME, (us, 2 * us))
                report.rt_cpu_limit_s = rt_cpu_limit_s
                # The soft limit's SIGXCPU: every thread's traceback to stderr, so that
                # what ran without blocking is in the log before the hard limit kills
                with contextlib.suppress(ValueError, RuntimeError, OSError):
                    faulthandler.register(signal.SIGXCPU, all_threads=True)
            except (OSError, ValueError) as exc:
                report.problems.append(f"RLIMIT_RTTIME not set ({exc})")
        try:
            for tid in tids:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            report.priority = priority
        except OSError as exc:  # PermissionError without CAP_SYS_NICE / RLIMIT_RTPRIO
            report.problems.append(
                f"SCHED_FIFO {priority} not applied ({exc.strerror}: needs root, "
                "CAP_SYS_NICE or an RLIMIT_RTPRIO of at least the priority); "
                "running with ordinary scheduling"
            )
            for tid in tids:  # all or nothing
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    if cpus is not None:
        wanted = set(cpus)
        try:
            for tid in tids:
                os.sched_setaffinity(tid, wanted)
        except OSError as exc:
            report.problems.append(f"CPU affinity {sorted(wanted)} not applied ({exc.strerror})")
    report.cpus = frozenset(os.sched_getaffinity(0))
    if lock_memory:
        if _libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            report.memory_locked = True
        else:
            err = ctypes.get_errno()
            report.problems.append(
                f"mlockall failed ({os.strerror(err)}: needs CAP_IPC_LOCK or a larger "
                "RLIMIT_MEMLOCK); page faults may delay the loop"
            )
    if timer_slack_ns is not None:
        # prctl acts on the calling thread; other threads of the process keep theirs.
        if _libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(timer_slack_ns), 0, 0, 0) == 0:
            report.timer_slack_ns = timer_slack_ns
        else:
            report.problems.append(f"timer slack not set ({os.strerror(ctypes.get_errno())})")
    say = warn or (lambda text: warnings.warn(text, RealtimeWarning, stacklevel=3))
    for problem in report.problems:
        say(problem)
    return report


def unlock_memory() -> None:
    """``munlockall()``: undo :func:`configure_realtime`'s ``lock_memory``."""
    _libc.munlockall()


# ----------------------------------------------------------------------------- garbage collection
@contextmanager
def gc_paused(collect_before: bool = True, collect_after: bool = True) -> Iterator[None]:
    """Keep the cyclic garbage collector off the hot loop for the duration of a trial.

    On entry: a full collection, then ``gc.freeze()`` (survivors move to the permanent
    generation, which later collections skip) and ``gc.disable()``. On exit: unfreeze,
    re-enable (if it was enabled) and, with ``collect_after``, collect what the trial
    left, between trials. Reference counting still frees ordinary garbage at once; only
    reference cycles wait for the collection after the trial.

    Parameters
    ----------
    collect_before
        Run ``gc.collect()`` on entry. A full collection of a process with rclpy and
        numpy loaded takes tens of milliseconds: a loop that enters at a trial's first
        sample (the controller's) must have collected between trials instead.
    collect_after
        Run ``gc.collect()`` on exit.
    """
    was_enabled = gc.isenabled()
    if collect_before:
        gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()
        if collect_after:
            gc.collect()


# ----------------------------------------------------------------------------- statistics
class TickRecorder:
    """Preallocated record of a loop's tick times and lateness (ns, ``monotonic_ns``).

    Parameters
    ----------
    capacity
        Ticks stored at most.
    period_ns
        The nominal period (for overrun counts in :meth:`summary`).
    ring
        Keep the last ``capacity`` ticks (a loop that runs until shutdown); otherwise the
        first ``capacity`` (a trial), later ones counted but not stored.
    """

    def __init__(self, capacity: int, period_ns: int, ring: bool = False) -> None:
        self.capacity = capacity
        self.period_ns = period_ns
        self.ring = ring
        self._t = array("q", bytes(8 * capacity))
        self._late = array("q", bytes(8 * capacity))
        self.count = 0

    def record(self, now_ns: int, deadline_ns: int) -> None:
        """One tick at ``now_ns`` that was due at ``deadline_ns`` (no allocation kept)."""
        i = self.count
        if i < self.capacity:
            self._t[i] = now_ns
            self._late[i] = now_ns - deadline_ns
        elif self.ring:
            j = i % self.capacity
            self._t[j] = now_ns
            self._late[j] = now_ns - deadline_ns
        self.count = i + 1

    def reset(self) -> None:
        """Forget every tick (the buffers are kept)."""
        self.count = 0

    def _ordered(self, buf: array[int]) -> np.ndarray:
        data = np.frombuffer(buf, dtype=np.int64)
        if self.ring and self.count > self.capacity:
            return np.roll(data, -(self.count % self.capacity))
        return data[: min(self.count, self.capacity)].copy()

    def times_ns(self) -> np.ndarray:
        """The recorded tick times [ns], oldest first (a copy)."""
        return self._ordered(self._t)

    def lateness_ns(self) -> np.ndarray:
        """The recorded lateness [ns] (tick time minus its deadline), oldest first."""
        return self._ordered(self._late)

    def summary(self) -> dict[str, float | int]:
        """Tick period p50/p99/p99.9/max and lateness p50/p99/max [ms]; overruns.

        Called after the loop (allocates freely).
        """
        t = self.times_ns()
        out: dict[str, float | int] = {"ticks": self.count}
        if t.size >= 2:
            periods = np.diff(t) * 1e-6
            p50, p99, p999 = np.percentile(periods, [50.0, 99.0, 99.9])
            out.update(
                period_p50_ms=float(p50),
                period_p99_ms=float(p99),
                period_p99_9_ms=float(p999),
                period_max_ms=float(periods.max()),
                periods_over_2T=int(np.count_nonzero(periods > 2e-6 * self.period_ns)),
            )
        late = self.lateness_ns() * 1e-6
        if late.size:
            q50, q99 = np.percentile(late, [50.0, 99.0])
            out.update(
                late_p50_ms=float(q50), late_p99_ms=float(q99), late_max_ms=float(late.max())
            )
        return out


# ----------------------------------------------------------------------------- allocation check
@contextmanager
def allocation_probe(result: dict[str, int]) -> Iterator[None]:
    """Measure a block's net allocations: ``sys.getallocatedblocks`` and GC-tracked objects.

    Fills ``result`` with ``blocks`` (net change of allocated memory blocks) and
    ``gc_tracked`` (container objects allocated minus freed, from the GC's generation-0
    counter, measured with the collector disabled so that it does not reset).

    Parameters
    ----------
    result
        Dict filled in on exit.
    """
    was = gc.isenabled()
    gc.collect()
    gc.disable()
    g0 = gc.get_count()[0]
    b0 = sys.getallocatedblocks()
    try:
        yield
    finally:
        b1 = sys.getallocatedblocks()
        g1 = gc.get_count()[0]
        result["blocks"] = b1 - b0
        result["gc_tracked"] = g1 - g0
        if was:
            gc.enable()


# ----------------------------------------------------------------------------- the parent
#: The environment variable through which an orchestrator names itself to its nodes: a
#: node whose parent process is no longer that one stops (see :func:`orphaned`).
PARENT_ENV = "HILC_PARENT_PID"
#: prctl(2) option: the signal the calling process gets when its parent dies.
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """If an orchestrator started this process (``HILC_PARENT_PID``): SIGKILL when it dies.

    SIGKILL, not SIGTERM: a fresh-clone CI run left joint_sim and the recorder alive for
    minutes after their orchestrator's SIGKILL with SIGTERM (its handler only asks the spin
    to end, and their shutdown did not complete); an orphan must end for sure, and what it
    had recorded is safe without a clean close (flushed chunks, the bag marked open).

    ``PR_SET_PDEATHSIG`` (Linux; elsewhere :func:`orphaned` remains). Set by the node
    itself, after exec: the orchestrator's rclpy threads make Python code between fork and
    exec unsafe. A parent that died before this call is caught by the check that follows
    (the process is re-parented at once).
    """
    if not os.environ.get(PARENT_ENV):
        return
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def orphaned() -> bool:
    """Whether the orchestrator that started this process (``HILC_PARENT_PID``) is gone.

    A child whose parent dies is re-parented (to init or a subreaper), so its parent id
    changes; this complements ``PR_SET_PDEATHSIG`` for the instant between the fork and
    the node's start, and for platforms or wrappers (``ros2 run``) that lose it.
    """
    expected = os.environ.get(PARENT_ENV)
    return bool(expected) and str(os.getppid()) != expected
