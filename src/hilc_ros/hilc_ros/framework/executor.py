"""The executor of a node and the loop that spins it."""

from __future__ import annotations

import os
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

from hilc_core.realtime import PARENT_ENV, die_with_parent, orphaned
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental.events_executor import EventsExecutor

#: How long one spin waits for work before checking for shutdown [s].
SPIN_TIMEOUT_S = 0.1
#: How often the parent is checked [s].
PARENT_CHECK_S = 0.5
#: Failed callbacks logged with their traceback; after that, one line per this many.
FAILURES_LOGGED = 5
FAILURES_EVERY = 100


def make_executor(hot_path: bool, context: Context | None = None) -> Executor:
    """The executor of a node: the one choice of the whole graph.

    ``hot_path`` nodes (a message per sample) get rclpy's EventsExecutor: it runs the
    callbacks in the spinning thread like the SingleThreadedExecutor, without rebuilding a
    wait set in Python on every iteration, and a lockstep round trip costs about a fifth.
    The others get the SingleThreadedExecutor, rclpy's stable one.
    """
    if hot_path:
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


class CallbackFailures:
    """Counts the callbacks that raised, and logs them without flooding the log."""

    def __init__(self) -> None:
        self.count = 0

    def report(self, node: Any, exc: BaseException) -> None:
        self.count += 1
        if self.count <= FAILURES_LOGGED:
            node.get_logger().error(
                f"a callback failed ({type(exc).__name__}: {exc}); the node goes on "
                f"(failure {self.count}):\n{traceback.format_exc()}"
            )
        elif self.count % FAILURES_EVERY == 0:
            node.get_logger().error(
                f"{self.count} callbacks failed so far; last: {type(exc).__name__}: {exc}"
            )


def failures_of(node: Any) -> CallbackFailures:
    """The node's failure counter (``node.callback_failures``), created on first use."""
    failures = getattr(node, "callback_failures", None)
    if not isinstance(failures, CallbackFailures):
        failures = CallbackFailures()
        node.callback_failures = failures
    return failures


def guarded(node: Any, callback: Callable[..., Any]) -> Callable[..., Any]:
    """``callback`` that reports an exception (:class:`CallbackFailures`) instead of
    raising it into the executor.

    Needed under the EventsExecutor: when a subscription's callback raises there, the
    messages that were already waiting on that subscription are not taken until another
    message arrives (measured: a burst of 6 with a raise at the second, the other 4
    delivered only by a later message; at the end of a trial, never). Caught inside the
    callback, the executor goes on taking them. (The SingleThreadedExecutor's wait set
    finds them again anyway.)
    """

    def call(*args: Any) -> Any:
        try:
            return callback(*args)
        except Exception as exc:
            failures_of(node).report(node, exc)
            return None

    return call


def spin(
    node: Any,
    executor: Executor,
    stop: threading.Event | None = None,
    after: Callable[[], object] | None = None,
) -> None:
    """Spin ``node`` until its context shuts down (or ``stop`` is set, or the
    orchestrator that started it is gone).

    The EventsExecutor's ``spin()`` does not deliver messages from other processes in
    this rclpy (7.1, pip wheels), and waits busily (it never sleeps), while ``spin_once``
    with a timeout does neither, hence the loop. ``after`` runs in this thread after every
    ``spin_once`` (a node's real-time trial runs there, outside any callback).

    A callback that raises does not end the node: one bad message (or rclpy failing to
    convert one, "Unable to convert ...", seen under heavy load) costs that message,
    which is logged and counted (``node.callback_failures``); ending the node would cost
    the trial and everything in flight.
    """
    die_with_parent()
    failures = failures_of(node)
    next_parent_check = time.monotonic()
    executor.add_node(node)
    try:
        while node.context.ok() and not (stop is not None and stop.is_set()):
            try:
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
            except ExternalShutdownException:
                raise
            except Exception as exc:
                if not node.context.ok():
                    raise
                failures.report(node, exc)
            if after is not None:
                after()
            now = time.monotonic()
            if now >= next_parent_check:
                next_parent_check = now + PARENT_CHECK_S
                if orphaned():
                    node.get_logger().error(
                        f"the orchestrator (pid {os.environ.get(PARENT_ENV)}) is gone; stopping"
                    )
                    break
    finally:
        executor.remove_node(node)


__all__ = [
    "PARENT_ENV",
    "SPIN_TIMEOUT_S",
    "CallbackFailures",
    "die_with_parent",
    "failures_of",
    "guarded",
    "make_executor",
    "orphaned",
    "spin",
]
