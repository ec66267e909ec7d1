"""The executor of a node and the loop that spins it."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.experimental.events_executor import EventsExecutor

#: How long one spin waits for work before checking for shutdown [s].
SPIN_TIMEOUT_S = 0.1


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


def spin(
    node: Any,
    executor: Executor,
    stop: threading.Event | None = None,
    after: Callable[[], object] | None = None,
) -> None:
    """Spin ``node`` until its context shuts down (or ``stop`` is set).

    The EventsExecutor's ``spin()`` does not deliver messages from other processes in
    this rclpy (7.1, pip wheels), and waits busily (it never sleeps), while ``spin_once``
    with a timeout does neither, hence the loop. ``after`` runs in this thread after every
    ``spin_once`` (a node's real-time trial runs there, outside any callback).
    """
    executor.add_node(node)
    try:
        while node.context.ok() and not (stop is not None and stop.is_set()):
            try:
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
            except RuntimeError as exc:
                # Seen under heavy load: the (experimental) EventsExecutor fails to hand
                # one callback's argument to Python. Losing that one dispatch is
                # recoverable (a timer ticks again; a lost lockstep answer ends the trial
                # by the simulator's timeout, which is reported); ending the node is not.
                if not str(exc).startswith("Unable to convert call argument"):
                    raise
                node.get_logger().error(f"executor dropped one callback: {exc}")
            if after is not None:
                after()
    finally:
        executor.remove_node(node)


__all__ = ["SPIN_TIMEOUT_S", "make_executor", "spin"]
