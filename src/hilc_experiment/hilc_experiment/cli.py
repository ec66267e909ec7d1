"""The command line of the tools (run_trials, experiment, identify, learner_replay).

One helper for every tool, the same convention as the nodes'
(:mod:`hilc_ros.framework.cli`): a bad argument or configuration is exit code 2 and one
line on stderr naming the cause (what was expected, what was received); a run that failed
(a node died, a step timed out) is exit code 1 and one line; an interrupt is 130. No
traceback for any of them: a traceback is kept for what is a bug.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from hilc_core.config import ConfigError
from hilc_ros.framework.cli import EXIT_CONFIG, EXIT_FAILURE, OneLineParser, fail
from hilc_ros.protocol.network import configure_ros_network

from .orchestrate.processes import RunError

#: Exit code of an interrupted tool (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130


def tool_parser(prog: str, description: str, epilog: str = "") -> OneLineParser:
    """The argument parser of a tool: its errors are one line and exit code 2."""
    return OneLineParser(
        prog=prog,
        description=description,
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def _number(
    text: str, kind: type[int] | type[float], lo: float | None, hi: float | None, what: str
) -> float:
    try:
        value: float = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value != value or (lo is not None and value < lo) or (hi is not None and value > hi):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (``--workers``)."""
    return int(_number(text, int, 1, None, "an integer >= 1"))


def nonnegative_int(text: str) -> int:
    """An argparse type: an integer >= 0 (``--iterations``)."""
    return int(_number(text, int, 0, None, "an integer >= 0"))


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0 (``--timeout`` [s])."""
    value = _number(text, float, None, 1e9, "a number of seconds > 0")
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"expected a number of seconds > 0, got {text!r}")
    return value


def priority(text: str) -> int:
    """An argparse type: a SCHED_FIFO priority, 0 (ordinary scheduling) to 99."""
    return int(_number(text, int, 0, 99, "an integer in [0, 99]"))


def run_tool(
    prog: str,
    body: Callable[[], int | None],
    data_errors: tuple[type[Exception], ...] = (),
) -> int:
    """Run a tool's ``body`` with DDS kept on loopback; its exit code, every expected
    failure one line on stderr.

    Parameters
    ----------
    prog
        The tool's name (the first word of its messages).
    body
        The tool's work; returns its exit code (None: 0).
    data_errors
        Errors that mean bad input data (a bag that cannot be used): exit code 2, as a
        bad configuration.
    """
    # Before the body: it may start DDS, and what it spawns inherits the environment.
    configure_ros_network()
    try:
        return body() or 0
    except ConfigError as exc:
        return fail(prog, "invalid configuration", exc)
    except data_errors as exc:
        return fail(prog, "invalid input", exc)
    except RunError as exc:
        return fail(prog, "run failed", exc, EXIT_FAILURE)
    except KeyboardInterrupt:
        return fail(prog, "interrupted", "nodes stopped", EXIT_INTERRUPTED)


__all__ = [
    "EXIT_CONFIG",
    "EXIT_FAILURE",
    "EXIT_INTERRUPTED",
    "nonnegative_int",
    "positive_float",
    "positive_int",
    "priority",
    "run_tool",
    "tool_parser",
]
